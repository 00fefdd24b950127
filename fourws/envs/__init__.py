"""Gymnasium environments of fourws, registered under the ``fourws/`` namespace.

* ``fourws/CropRowNav-v0``: the paper's multi-row navigation (single env
  :class:`fourws.envs.crop_row_nav.CropRowNavEnv`, native vector env
  :class:`fourws.envs.vector.CropRowNavVectorEnv`).
* ``fourws/RowTracking-v0``: the paper's single curved row experiment
  (:class:`fourws.envs.row_tracking.RowTrackingEnv`).

Entry points are strings, so worker processes (SubprocVecEnv, Ray) that import only
gymnasium can build the environments: ``gymnasium.make("fourws.envs:fourws/CropRowNav-v0")``
imports this module, which registers them, as does ``import fourws``.
"""

from __future__ import annotations

import gymnasium as gym

__all__ = ["ENV_IDS", "register_envs"]

ENV_IDS = ("fourws/CropRowNav-v0", "fourws/RowTracking-v0")

_SPECS = {
    "fourws/CropRowNav-v0": {
        "entry_point": "fourws.envs.crop_row_nav:CropRowNavEnv",
        "vector_entry_point": "fourws.envs.vector:CropRowNavVectorEnv",
    },
    "fourws/RowTracking-v0": {"entry_point": "fourws.envs.row_tracking:RowTrackingEnv"},
}


def register_envs() -> None:
    """Register the fourws environments with Gymnasium; calling it again is harmless."""
    for env_id, spec in _SPECS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, disable_env_checker=False, **spec)


register_envs()
