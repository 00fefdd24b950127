"""Gymnasium environments of fourws, registered under the ``fourws/`` namespace.

Each environment is described once, by its :class:`fourws.envs.spec.EnvSpec` in
:data:`fourws.envs.spec.SPECS`: ``fourws/CropRowNav-v0`` (the paper's multi-row
navigation, :mod:`fourws.envs.nav`) with its field-condition versions ``-v1``,
``-v2`` and ``-v3``, and ``fourws/RowTracking-v0`` (the paper's single curved row,
:mod:`fourws.envs.row_tracking`) with ``-v1``, each with a single and a native vector
entry point (docs/environments.md, version history).

Gymnasium 1.x has no plugin mechanism (the ``gymnasium.envs`` entry-point group of gym
0.26 and Gymnasium 0.x was removed in 1.0): an id is known once the module that
registers it was imported. ``import fourws`` (or ``import fourws.envs``) registers the
environments; a process that imports only gymnasium, such as a SubprocVecEnv worker or
an SB3 algorithm given a string, asks for ``"fourws:fourws/CropRowNav-v0"``, which
imports fourws first (Gymnasium's ``module:id`` form).

The episode limit is registered as Gymnasium's ``max_episode_steps`` (500 and 400, the
configs' ``max_steps`` defaults), so ``gymnasium.spec(id).max_episode_steps`` and
``env.spec.max_episode_steps`` report it. The environments truncate by themselves at
``max_steps``; the :class:`gymnasium.wrappers.TimeLimit` that ``gymnasium.make`` adds
at ``max_episode_steps`` can only end an episode earlier, never later:

* ``gymnasium.make(id)`` and ``gymnasium.make(id, max_steps=N)`` with N at most the
  default truncate at ``max_steps``, exactly as before (the env truncates first, with
  its ``episode_metrics``).
* A longer episode through ``gymnasium.make`` needs both: ``max_steps=N,
  max_episode_steps=N`` (or ``max_episode_steps=-1``, no TimeLimit).
* The native vector env (``gymnasium.make_vec(id, vectorization_mode="vector_entry_point")``)
  has no TimeLimit: ``max_steps=N`` or ``max_episode_steps=N`` sets its limit.
"""

from __future__ import annotations

import functools
import warnings
from collections.abc import Callable
from typing import Any

import gymnasium as gym

from fourws.envs.spec import SPECS, get_spec

__all__ = ["ENV_IDS", "register_envs", "vector_entry_point"]

ENV_IDS = tuple(SPECS)


def _vector_env(env_id: str, num_envs: int, max_episode_steps: int | None = None, **kwargs: Any) -> Any:
    """The native vector env of ``env_id``; Gymnasium's ``max_episode_steps`` sets ``max_steps``.

    ``gymnasium.make_vec`` passes the registered ``max_episode_steps`` to the vector entry
    point unless the caller gave one; an explicit ``max_steps`` wins over that default.

    Raises:
        ValueError: ``max_steps`` and a non-default ``max_episode_steps`` disagree.
    """
    spec = get_spec(env_id)
    if max_episode_steps is not None and max_episode_steps != -1:
        if "max_steps" not in kwargs:
            kwargs["max_steps"] = max_episode_steps
        elif max_episode_steps != spec.max_episode_steps and kwargs["max_steps"] != max_episode_steps:
            raise ValueError(f"{env_id}: max_steps={kwargs['max_steps']} and max_episode_steps={max_episode_steps} "
                             "disagree; give one of them")
    return spec.make_vector(num_envs, **kwargs)


def vector_entry_point(env_id: str) -> Callable[..., Any]:
    """Gymnasium's vector entry point of ``env_id``: the native vector env, with
    ``max_episode_steps`` mapped to ``max_steps`` (see :func:`register_envs`)."""
    return functools.partial(_vector_env, env_id)


def register_envs() -> None:
    """Register the fourws environments with Gymnasium; calling it again is harmless.

    Each id gets its spec's single entry point, a vector entry point that maps
    ``max_episode_steps`` to ``max_steps`` and the spec's ``max_episode_steps``.
    """
    # Gymnasium calls every version below the newest "out of date"; fourws keeps each
    # version unchanged beside the newer ones on purpose (-v0 is the paper's
    # reproduction), so that warning would mislead.
    warnings.filterwarnings("ignore", message=r"(?s).*The environment fourws/\S+-v\d+ is out of date",
                            category=DeprecationWarning)
    for env_id, spec in SPECS.items():
        if env_id not in gym.registry:
            gym.register(id=env_id, entry_point=spec.entry_point, vector_entry_point=vector_entry_point(env_id),
                         max_episode_steps=spec.max_episode_steps, disable_env_checker=False)


register_envs()
