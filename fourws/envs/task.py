"""Tasks over the world, and the Gymnasium envs that serve any task, single or batched.

A :class:`Task` owns a :class:`fourws.sim.world.World` of N robots and a camera sensor
(:mod:`fourws.perception.sensors`) and defines, batched over the robots, what an
episode is: how one starts, the observation (built from its :class:`ObsBlock` list, so
its description and its construction are one), the reward and the episode end.

:class:`TaskEnv` is a task of one robot behind ``gymnasium.Env``; :class:`TaskVectorEnv`
is a task of N robots behind ``gymnasium.vector.VectorEnv``. Both run the same task
code, and robot i of a vector env seeded with ``seed`` replays exactly the single env
seeded with ``seed + i`` for the same actions.

Every robot has two random streams made from its seed: the episode stream (fields,
starts, goals) and the sensor stream (image textures, photometric noise), so camera
modes and rendering never change which episodes are drawn.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any, ClassVar, cast

import gymnasium as gym
import numpy as np
from gymnasium.vector import AutoresetMode, VectorEnv
from gymnasium.vector.utils import batch_space

from fourws.envs.config import make_config
from fourws.sim.validation import check_int

if TYPE_CHECKING:
    from fourws.viz.render import EnvView

__all__ = ["ABLATE_SCOPES", "MAX_NUM_ENVS", "ObsBlock", "Task", "TaskEnv", "TaskVectorEnv", "check_actions",
           "sensor_stream"]

MAX_NUM_ENVS = 65536
"""Most robots one vector env simulates (``num_envs``). Every robot's state, field and
observation are held in arrays sized by ``num_envs`` and a reset samples a field per robot,
so memory and reset time grow with it; 65536 is far beyond any training run (8-64) while
keeping a mistyped count from exhausting memory."""


ABLATE_SCOPES = ("sensor", "input")
"""What an ablation of an observation block blinds (``fourws eval --ablate-scope``): the
sensor behind it, wherever the environment uses its readings (:attr:`ObsBlock.sensor_off`),
or only the policy's input."""


@dataclass(frozen=True)
class ObsBlock:
    """One block of a flat observation vector, and how to compute it.

    Its entries are ``clip(value / scale, -1, 1)`` with the value in ``unit``; ``scale``
    and ``unit`` are None where the entries are not a scaled physical quantity
    (cos/sin, one-hot, flags, actions), and then the value is used as it is.

    Attributes:
        name: short identifier.
        size: number of entries.
        meaning: what the entries are (for the docs and exported metadata).
        scale: divisor of the value, or None.
        unit: unit of the value before scaling, or None.
        value: ``value(task, k) -> (len(k), size)`` for robots ``k`` (an index array or
            ``slice(None)``); not part of the description.
        blind: the observation entry that carries no information, which an ablation
            puts in place of the block (``fourws eval --ablate NAME``): 0 unless stated,
            1 for the track errors (the detector's "nothing seen" error).
        sensor_off: environment options that switch off the sensor behind the block,
            which an ablation sets too unless it blinds the policy's input only (the
            cameras, for the track errors: they also re-anchor the odometry); empty
            where the block is the only use of what it reads.
    """

    name: str
    size: int
    meaning: str
    scale: float | None = None
    unit: str | None = None
    value: Callable[[Any, Any], np.ndarray] | None = field(default=None, repr=False, compare=False)
    blind: float = 0.0
    sensor_off: Mapping[str, Any] = field(default_factory=dict, compare=False)

    def describe(self) -> dict[str, Any]:
        """The block as plain data: name, size, meaning, scale, unit."""
        return {"name": self.name, "size": self.size, "meaning": self.meaning, "scale": self.scale,
                "unit": self.unit}


def check_actions(action: Any, n: int) -> np.ndarray:
    """Validate actions for ``n`` robots: (n,) float64 in [-1, 1] after clipping.

    Accepts shape (n,), (n, 1) or, for ``n = 1``, a scalar, of real numbers (bools,
    ints, floats). Complex numbers, strings, objects, NaN/inf or another shape raise a
    ValueError; out-of-range values are clipped (documented behaviour).
    """
    raw = np.asarray(action)
    if raw.dtype.kind not in "biuf":
        raise ValueError(f"action must be real numbers, got {raw.dtype} ({action!r})"[:200])
    a = raw.astype(np.float64)
    if a.shape not in ((n,), (n, 1)) and not (n == 1 and a.shape == ()):
        raise ValueError(f"action must have shape ({n}, 1) or ({n},), got {a.shape}")
    a = a.reshape(n)
    if not np.isfinite(a).all():
        raise ValueError(f"action contains NaN or inf: {a}")
    return np.clip(a, -1.0, 1.0)


def sensor_stream(episode_rng: np.random.Generator) -> np.random.Generator:
    """A sensor stream independent of ``episode_rng``, made from its seed.

    Spawning from the seed sequence leaves the episode stream's state untouched, so the
    episodes drawn are the same whether or not a sensor draws noise.
    """
    return np.random.default_rng(cast(np.random.SeedSequence, episode_rng.bit_generator.seed_seq).spawn(1)[0])


class Task:
    """Base of the batched tasks (crop-row navigation, row tracking).

    Subclasses set :attr:`config_cls` and implement :meth:`obs_blocks`,
    :meth:`action_description`, :meth:`summarise`, :meth:`start`, :meth:`step`,
    :meth:`episode_metrics` and the info hooks. ``self.world`` and ``self.cameras`` are
    theirs to build.
    """

    config_cls: ClassVar[type]
    #: The task's own ``reset(options=...)`` keys (see :meth:`start`).
    reset_options: ClassVar[tuple[str, ...]] = ()

    def __init__(self, config: Any, n: int) -> None:
        self.config = config
        self.n = n
        self.blocks = self.obs_blocks(config)
        missing = [b.name for b in self.blocks if b.value is None]
        if missing:
            raise ValueError(f"{type(self).__name__}: observation blocks without a value function: {missing}")
        # (value function, scale) of each block, checked once here rather than every step.
        self._block_values: list[tuple[Callable[[Any, Any], np.ndarray], float | None]] = [
            (cast("Callable[[Any, Any], np.ndarray]", b.value), b.scale) for b in self.blocks]
        # Robots started since the last measurement: their first camera readings are
        # taken together, in one batched call, before the next observation or step.
        self._stale: list[int] = []

    # --- description (class-level: needs only the config) ---------------------------

    @classmethod
    def obs_blocks(cls, config: Any) -> list[ObsBlock]:
        """The blocks of the observation for ``config``, in order."""
        raise NotImplementedError

    @classmethod
    def obs_size(cls, config: Any) -> int:
        """Length of the flat observation vector for ``config``."""
        return sum(block.size for block in cls.obs_blocks(config))

    @classmethod
    def action_description(cls, config: Any) -> dict[str, Any]:
        """What an action in [-1, 1] makes the robot do, in physical units."""
        raise NotImplementedError

    @classmethod
    def summarise(cls, episodes: list[dict[str, Any]]) -> dict[str, float]:
        """Summary table of a list of ``episode_metrics`` dicts (an evaluation)."""
        raise NotImplementedError

    # --- episodes -----------------------------------------------------------------

    def start(self, i: int, rng: np.random.Generator, sensor_rng: np.random.Generator,
              options: dict[str, Any] | None = None) -> None:
        """Start a new episode for robot ``i`` drawn from ``rng``; ``options`` are the
        :attr:`reset_options` the caller chose (validated by :meth:`check_options`)."""
        raise NotImplementedError

    @classmethod
    def check_options(cls, options: dict[str, Any] | None, extra: tuple[str, ...] = ()) -> dict[str, Any]:
        """``options`` without unknown keys (ValueError naming them and the valid ones)."""
        options = dict(options or {})
        unknown = sorted(set(options) - set(cls.reset_options) - set(extra))
        if unknown:
            raise ValueError(f"unknown reset option(s) {unknown}; valid: {sorted((*cls.reset_options, *extra))}")
        return {k: v for k, v in options.items() if k in cls.reset_options}

    def refresh(self) -> None:
        """Take the first camera readings of the robots started since the last call."""
        if self._stale:
            idx = np.array(self._stale)
            self._stale = []
            self._first_readings(idx)

    def _first_readings(self, idx: np.ndarray) -> None:
        raise NotImplementedError

    def step(self, actions: np.ndarray) -> dict[str, np.ndarray]:
        """Advance every robot by one control period.

        Returns (N,) arrays: ``reward``, ``terminated``, ``truncated``, ``is_success``
        and the task's own per-step info entries.
        """
        raise NotImplementedError

    def observe(self, idx: np.ndarray | None = None) -> np.ndarray:
        """(N, obs_size) float32 observations in [-1, 1], or those of robots ``idx``."""
        self.refresh()
        k = slice(None) if idx is None else idx
        parts = [value(self, k) if scale is None else value(self, k) / scale for value, scale in self._block_values]
        return np.clip(np.concatenate(parts, axis=1), -1.0, 1.0).astype(np.float32)

    def episode_metrics(self, i: int) -> dict[str, Any]:
        """End-of-episode metrics of robot ``i``."""
        raise NotImplementedError

    def reset_info(self, i: int) -> dict[str, Any]:
        """The ``info`` of ``reset()`` for robot ``i``."""
        return {}

    # --- drawing ------------------------------------------------------------------

    def overlays(self, i: int) -> dict[str, Any]:
        """What a top-down frame of robot ``i`` shows besides the robot: waypoints, goal."""
        return {}


class TaskEnv(gym.Env):
    """One robot of a :class:`Task` as a ``gymnasium.Env``.

    Subclasses set :attr:`task_cls`; every option is a field of its config class,
    passed as keyword arguments or as ``config=``.
    """

    task_cls: ClassVar[type[Task]]
    metadata = {"render_modes": ["human", "rgb_array"], "render_fps": 5}

    def __init__(self, render_mode: str | None = None, config: Any = None, **kwargs: Any) -> None:
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.config = make_config(self.task_cls.config_cls, config, **kwargs)
        self.render_mode = render_mode
        self.task = self.task_cls(self.config, 1)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.observation_space = gym.spaces.Box(-1.0, 1.0, (self.task_cls.obs_size(self.config),), np.float32)
        self._sensor_rng: np.random.Generator | None = None
        self._started = False
        self._ended = False
        self._view: EnvView | None = None

    @property
    def world(self):
        """The task's :class:`fourws.sim.world.World` (one robot)."""
        return self.task.world

    def reset(self, *, seed: int | None = None, options: dict | None = None) -> tuple[np.ndarray, dict]:
        task_options = self.task_cls.check_options(options)
        super().reset(seed=seed)
        if seed is not None or self._sensor_rng is None:
            self._sensor_rng = sensor_stream(self.np_random)
        self.task.start(0, self.np_random, self._sensor_rng, task_options)
        self._started = True
        self._ended = False
        obs = self.task.observe()[0]
        return obs, self.task.reset_info(0)

    def step(self, action: Any) -> tuple[np.ndarray, float, bool, bool, dict]:
        """One control period. Raises RuntimeError before the first ``reset()`` and after
        the episode has ended (terminated or truncated) until the next ``reset()``, as
        Gymnasium's API requires of callers; a bad action raises ValueError."""
        if not self._started:
            raise RuntimeError("call reset() before step()")
        if self._ended:
            raise RuntimeError("the episode has ended (terminated or truncated): call reset() before step()")
        out = self.task.step(check_actions(action, 1))
        terminated, truncated = bool(out.pop("terminated")[0]), bool(out.pop("truncated")[0])
        self._ended = terminated or truncated
        reward = float(out.pop("reward")[0])
        info: dict[str, Any] = {k: (v[0].copy() if v.ndim > 1 else v[0].item()) for k, v in out.items()}
        if terminated or truncated:
            info["episode_metrics"] = self.task.episode_metrics(0)
        if self.render_mode == "human":
            self.render()
        return self.task.observe()[0], reward, terminated, truncated, info

    def render(self) -> np.ndarray | None:
        if self.render_mode is None:
            gym.logger.warn("render() called without a render_mode; pass render_mode='rgb_array' or 'human'")
            return None
        if not self._started:
            return None
        from fourws.viz.render import EnvView

        if self._view is None:
            self._view = EnvView(self.task, self.metadata["render_fps"])
        frame = self._view.frame(0, cameras=True)
        if self.render_mode == "human":
            self._view.show(frame)
            return None
        return frame

    def close(self) -> None:
        if self._view is not None:
            self._view.close()
            self._view = None


class TaskVectorEnv(VectorEnv):
    """N robots of a :class:`Task` as a native ``gymnasium.vector.VectorEnv``.

    Autoreset mode ``SAME_STEP``: when robot i's episode ends, the returned observation
    is already the first of its next episode; the last observation and the episode's
    info are in ``info["final_obs"][i]`` and ``info["final_info"]`` (masked by
    ``info["_final_obs"]``), as in :class:`gymnasium.vector.SyncVectorEnv`.

    Autoreset mode ``NEXT_STEP`` (Gymnasium's other mode, which its stateful vector
    wrappers such as ``NormalizeObservation`` require): the step on which robot i's
    episode ends returns its last observation, reward and flags as they are (no
    ``final_obs``); on the next step robot i's action is ignored and it starts its next
    episode, returning that episode's first observation with reward 0 and
    terminated = truncated = False (its per-step info entries are 0 on that step), as in
    :class:`gymnasium.vector.SyncVectorEnv`.

    With ``autoreset_mode=AutoresetMode.DISABLED`` an ended robot is not restarted (its
    further steps mean nothing) until ``reset(seed=..., options={"reset_mask": mask})``
    restarts the robots of the (N,) bool ``mask``, re-seeded from ``seed`` (an int gives
    robot i ``seed + i``); evaluation runs this way.

    ``num_envs`` (the number of robots) is an int in ``1..MAX_NUM_ENVS`` (65536).
    """

    task_cls: ClassVar[type[Task]]
    metadata = {"render_modes": ["rgb_array"], "render_fps": 5, "autoreset_mode": AutoresetMode.SAME_STEP}

    def __init__(self, num_envs: int = 1, render_mode: str | None = None, config: Any = None,
                 autoreset_mode: AutoresetMode | str = AutoresetMode.SAME_STEP, **kwargs: Any) -> None:
        modes = (AutoresetMode.SAME_STEP, AutoresetMode.NEXT_STEP, AutoresetMode.DISABLED)
        try:
            autoreset_mode = AutoresetMode(autoreset_mode)
        except ValueError:
            autoreset_mode = None  # type: ignore[assignment]  # not a mode: rejected just below
        if autoreset_mode not in modes:
            raise ValueError(f"autoreset_mode must be one of {[m.value for m in modes]}")
        self.metadata = {**self.metadata, "autoreset_mode": autoreset_mode}
        num_envs = check_int("num_envs", num_envs, low=1, high=MAX_NUM_ENVS, hint="MAX_NUM_ENVS")
        if render_mode is not None and render_mode not in self.metadata["render_modes"]:
            raise ValueError(f"render_mode must be one of {self.metadata['render_modes']} or None, got {render_mode!r}")
        self.config = make_config(self.task_cls.config_cls, config, **kwargs)
        self.num_envs = num_envs
        self.render_mode = render_mode
        self.task = self.task_cls(self.config, num_envs)
        self.single_action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
        self.single_observation_space = gym.spaces.Box(-1.0, 1.0, (self.task_cls.obs_size(self.config),), np.float32)
        self.action_space = batch_space(self.single_action_space, num_envs)
        self.observation_space = batch_space(self.single_observation_space, num_envs)
        self._rngs: list[np.random.Generator | None] = [None] * num_envs
        self._sensor_rngs: list[np.random.Generator | None] = [None] * num_envs
        self._started = False
        self._view: EnvView | None = None
        # NEXT_STEP: the robots whose episode ended on the last step, restarted on the next.
        self._autoreset = np.zeros(num_envs, dtype=bool)

    @property
    def world(self):
        """The task's :class:`fourws.sim.world.World` (N robots)."""
        return self.task.world

    def reset(self, *, seed: int | list[int | None] | None = None, options: dict | None = None):
        """Reset every robot (or those of ``options["reset_mask"]``); robot i is seeded
        with ``seed + i`` (or ``seed[i]``)."""
        n = self.num_envs
        task_options = self.task_cls.check_options(options, extra=("reset_mask",))
        mask = np.ones(n, dtype=bool)
        if options and "reset_mask" in options:
            mask = np.asarray(options["reset_mask"], dtype=bool)
            if mask.shape != (n,):
                raise ValueError(f"options['reset_mask'] must have shape ({n},), got {mask.shape}")
            if not self._started and not mask.all():
                raise ValueError("the first reset() must reset every robot")
        if seed is None:
            seeds: list[int | None] = [None] * n
        elif isinstance(seed, (int, np.integer)):
            seeds = [int(seed) + i for i in range(n)]
        else:
            seeds = list(seed)
            if len(seeds) != n:
                raise ValueError(f"seed list has {len(seeds)} entries, expected num_envs={n}")
        ended = np.flatnonzero(mask)
        for i in ended:
            if seeds[i] is not None or self._rngs[i] is None:
                # Same construction as gymnasium.utils.seeding.np_random, which Env.reset uses.
                self._rngs[i] = gym.utils.seeding.np_random(seeds[i])[0]
                self._sensor_rngs[i] = sensor_stream(cast(np.random.Generator, self._rngs[i]))
            # (Both streams of robot i are set from here on.)
            self.task.start(
                int(i), cast(np.random.Generator, self._rngs[i]), cast(np.random.Generator, self._sensor_rngs[i]),
                task_options,
            )
        self._autoreset[mask] = False
        self._started = True
        return self.task.observe(), {}

    def step(self, actions: Any):
        if not self._started:
            raise RuntimeError("call reset() before step()")
        task = self.task
        actions = check_actions(actions, self.num_envs)
        if self.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP and self._autoreset.any():
            return self._step_next(actions)
        infos: dict[str, Any] = task.step(actions)
        reward, terminated, truncated = infos.pop("reward"), infos.pop("terminated"), infos.pop("truncated")
        done = terminated | truncated
        obs = task.observe()
        if self.metadata["autoreset_mode"] is AutoresetMode.NEXT_STEP:
            self._autoreset = done.copy()
            if done.any():  # what the single env's last info adds, masked as SyncVectorEnv masks it
                infos["episode_metrics"], infos["_episode_metrics"] = self._metric_columns(done), done
        if done.any() and self.metadata["autoreset_mode"] is AutoresetMode.SAME_STEP:
            ended = np.flatnonzero(done)
            final_obs = np.full(self.num_envs, None, dtype=object)
            columns = self._metric_columns(done)
            for i in ended:
                final_obs[i] = obs[i].copy()
                task.start(
                    int(i), cast(np.random.Generator, self._rngs[i]), cast(np.random.Generator, self._sensor_rngs[i])
                )
            obs[ended] = task.observe(ended)  # the first observations of the new episodes
            # What the single env's last info holds: the step's entries and the metrics.
            final_info: dict[str, Any] = {}
            for k, v in infos.items():
                final_info[k], final_info[f"_{k}"] = v, done
            final_info["episode_metrics"], final_info["_episode_metrics"] = columns, done
            infos["final_obs"], infos["_final_obs"] = final_obs, done
            infos["final_info"], infos["_final_info"] = final_info, done
        return obs, reward, terminated, truncated, infos

    def _metric_columns(self, done: np.ndarray) -> dict[str, np.ndarray]:
        """The ``episode_metrics`` of the robots of (N,) bool ``done`` as (N,) columns (0 elsewhere)."""
        ended = np.flatnonzero(done)
        metrics = [self.task.episode_metrics(int(i)) for i in ended]
        columns = {k: np.zeros(self.num_envs, dtype=type(v)) for k, v in metrics[0].items()}
        for i, m in zip(ended, metrics):
            for k, v in m.items():
                columns[k][i] = v
        return columns

    def _step_next(self, actions: np.ndarray):
        """A NEXT_STEP step with robots to restart: the others step, the ended ones start anew.

        The task steps every robot together, so the ended ones are stepped too; their
        random streams are put back as they were before that step, so their next
        episode is the one a single env's ``reset()`` would draw.
        """
        task, reset = self.task, np.flatnonzero(self._autoreset)
        # (Robots that ran an episode have both streams.)
        states = [
            (
                cast(np.random.Generator, self._rngs[i]).bit_generator.state,
                cast(np.random.Generator, self._sensor_rngs[i]).bit_generator.state,
            )
            for i in reset
        ]
        # Copies: the restarted robots' rows are overwritten below, and a task may return its own arrays.
        infos: dict[str, Any] = {k: np.array(v) for k, v in task.step(actions).items()}
        reward, terminated, truncated = infos.pop("reward"), infos.pop("terminated"), infos.pop("truncated")
        for i, (state, sensor_state) in zip(reset, states):
            cast(np.random.Generator, self._rngs[i]).bit_generator.state = state
            cast(np.random.Generator, self._sensor_rngs[i]).bit_generator.state = sensor_state
            task.start(
                int(i), cast(np.random.Generator, self._rngs[i]), cast(np.random.Generator, self._sensor_rngs[i])
            )
        reward[reset], terminated[reset], truncated[reset] = 0.0, False, False
        for v in infos.values():
            v[reset] = 0
        done = terminated | truncated
        self._autoreset = done
        if done.any():
            infos["episode_metrics"], infos["_episode_metrics"] = self._metric_columns(done), done
        return task.observe(), reward, terminated, truncated, infos

    # VectorEnv.render is typed as a tuple of frames; this one returns robot 0's frame.
    def render(self) -> np.ndarray | None:  # type: ignore[override]
        """Top-down view of robot 0 (``render_mode="rgb_array"``)."""
        if self.render_mode != "rgb_array" or not self._started:
            return None
        from fourws.viz.render import EnvView

        if self._view is None:
            self._view = EnvView(self.task, self.metadata["render_fps"])
        return self._view.frame(0, cameras=False)

    def close_extras(self, **kwargs: Any) -> None:
        if self._view is not None:
            self._view.close()
            self._view = None
