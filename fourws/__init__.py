"""fourws: crop-row navigation for four-wheel-independent-steering robots.

Importing this package is cheap: it never imports torch, stable-baselines3 or
matplotlib.pyplot. Environments are registered with Gymnasium on import.
"""

__version__ = "0.1.0"

from fourws.envs import register_envs as _register_envs

_register_envs()
