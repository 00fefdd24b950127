"""One spec per environment: everything fourws knows about an environment id, in one place.

An :class:`EnvSpec` names the environment's task class (which holds its config class,
observation blocks, action description and episode summary) and its single and vector
entry points. Code that needs to know about an environment (training, evaluation,
export, the docs) asks its spec instead of comparing ids. The task modules are imported
only when a spec is used, so registering the environments stays cheap.
"""

from __future__ import annotations

import importlib
from dataclasses import dataclass
from typing import Any

__all__ = ["SPECS", "EnvSpec", "get_spec", "observation_table"]


def _load(ref: str) -> Any:
    """The object a ``"module:name"`` reference names, importing its module."""
    module, name = ref.split(":")
    return getattr(importlib.import_module(module), name)


@dataclass(frozen=True)
class EnvSpec:
    """An environment of fourws.

    Attributes:
        id: the Gymnasium id, e.g. ``"fourws/CropRowNav-v0"``.
        task: ``"module:Class"`` of its :class:`fourws.envs.task.Task`.
        entry_point: ``"module:Class"`` of the single environment.
        vector_entry_point: ``"module:Class"`` of the native vector environment.
        summary: one line for tables and help texts.
        max_episode_steps: the episode limit of the default config (its ``max_steps``),
            registered with Gymnasium as the spec's ``max_episode_steps``; an env made
            with ``max_steps=N`` truncates at N (see :func:`fourws.envs.register_envs`).
        default_policy: the shipped policy (``fourws/policies/NAME.zip``) that
            ``--policy default`` names.
        baselines: the policies that need no file (``"pd"``, ``"heuristic"``, ...).
    """

    id: str
    task: str
    entry_point: str
    vector_entry_point: str
    summary: str
    max_episode_steps: int
    default_policy: str
    baselines: tuple[str, ...]

    @property
    def task_cls(self) -> Any:
        """The task class (imported on first use)."""
        return _load(self.task)

    @property
    def config_cls(self) -> type:
        """The frozen dataclass of the environment's options."""
        return self.task_cls.config_cls

    def make_vector(self, num_envs: int, **kwargs: Any) -> Any:
        """The native vector environment of ``num_envs`` robots with options ``kwargs``."""
        return _load(self.vector_entry_point)(num_envs=num_envs, **kwargs)

    def make_config(self, config: Any = None, **kwargs: Any) -> Any:
        """The environment's config from an instance and/or keyword options (unknown ones raise)."""
        from fourws.envs.config import make_config

        return make_config(self.config_cls, config, **kwargs)

    def obs_blocks(self, config: Any = None) -> list[Any]:
        """The observation blocks (:class:`fourws.envs.task.ObsBlock`) for ``config`` (default options if None)."""
        return self.task_cls.obs_blocks(config if config is not None else self.make_config())

    def action_description(self, config: Any = None) -> dict[str, Any]:
        """What an action in [-1, 1] does, in physical units, for ``config``."""
        return self.task_cls.action_description(config if config is not None else self.make_config())

    def summarise(self, episodes: list[dict[str, Any]]) -> dict[str, float]:
        """The summary table of a list of ``info["episode_metrics"]`` dicts."""
        return self.task_cls.summarise(episodes)


SPECS: dict[str, EnvSpec] = {
    spec.id: spec
    for spec in (
        EnvSpec(
            id="fourws/CropRowNav-v0",
            task="fourws.envs.nav:NavTask",
            entry_point="fourws.envs.nav:CropRowNavEnv",
            vector_entry_point="fourws.envs.nav:CropRowNavVectorEnv",
            summary="the paper's multi-row navigation",
            max_episode_steps=500,
            default_policy="ppo_croprownav",
            baselines=("pd", "heuristic", "random"),
        ),
        EnvSpec(
            id="fourws/CropRowNav-v1",
            task="fourws.envs.nav:NavV1Task",
            entry_point="fourws.envs.nav:CropRowNavV1Env",
            vector_entry_point="fourws.envs.nav:CropRowNavV1VectorEnv",
            summary="crop-safe navigation under field conditions",
            max_episode_steps=500,
            default_policy="ppo_croprownav_v1",
            baselines=("pd", "heuristic", "random"),
        ),
        EnvSpec(
            id="fourws/CropRowNav-v2",
            task="fourws.envs.nav:NavV2Task",
            entry_point="fourws.envs.nav:CropRowNavV2Env",
            vector_entry_point="fourws.envs.nav:CropRowNavV2VectorEnv",
            summary="v1 with the image pipeline's camera errors, gated",
            max_episode_steps=500,
            default_policy="ppo_croprownav_v2",
            baselines=("pd", "heuristic", "random"),
        ),
        EnvSpec(
            id="fourws/CropRowNav-v3",
            task="fourws.envs.nav:NavV3Task",
            entry_point="fourws.envs.nav:CropRowNavV3Env",
            vector_entry_point="fourws.envs.nav:CropRowNavV3VectorEnv",
            summary="v2 whose camera errors come in runs, as the detector's do",
            max_episode_steps=500,
            default_policy="ppo_croprownav_v3",
            baselines=("pd", "heuristic", "random"),
        ),
        EnvSpec(
            id="fourws/RowTracking-v0",
            task="fourws.envs.row_tracking:RowTrackingTask",
            entry_point="fourws.envs.row_tracking:RowTrackingEnv",
            vector_entry_point="fourws.envs.row_tracking:RowTrackingVectorEnv",
            summary="the paper's single curved row",
            max_episode_steps=400,
            default_policy="ppo_rowtracking",
            baselines=("p", "random"),
        ),
        EnvSpec(
            id="fourws/RowTracking-v1",
            task="fourws.envs.row_tracking:RowTrackingV1Task",
            entry_point="fourws.envs.row_tracking:RowTrackingV1Env",
            vector_entry_point="fourws.envs.row_tracking:RowTrackingV1VectorEnv",
            summary="the single curved row under field conditions",
            max_episode_steps=400,
            default_policy="ppo_rowtracking_v1",
            baselines=("p", "random"),
        ),
    )
}


def get_spec(env_id: str) -> EnvSpec:
    """The spec of a fourws environment id (``"fourws.envs:"`` prefixes are accepted).

    Raises:
        ValueError: ``env_id`` is not a fourws environment; the message lists them.
    """
    plain = env_id.split(":", 1)[-1] if isinstance(env_id, str) else env_id
    try:
        return SPECS[plain]
    except (KeyError, TypeError):
        raise ValueError(f"{env_id!r} is not a fourws environment; known: {sorted(SPECS)}") from None


def observation_table(env_id: str, config: Any = None) -> str:
    """The observation of ``env_id`` as a Markdown table (docs/environments.md shows these)."""
    lines = ["| index | name | meaning | scale |", "|---|---|---|---|"]
    offset = 0
    for block in get_spec(env_id).obs_blocks(config):
        index = f"{offset}" if block.size == 1 else f"{offset}–{offset + block.size - 1}"
        scale = "–" if block.scale is None else f"{block.scale:.4g} {block.unit}"
        lines.append(f"| {index} | `{block.name}` | {block.meaning} | {scale} |")
        offset += block.size
    return "\n".join(lines)
