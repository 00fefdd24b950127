"""``fourws/RowTracking-v0``: follow one irregularly curved crop row (the paper's first experiment).

:class:`RowTrackingTask` is the task, batched over N robots; :class:`RowTrackingEnv`
(one robot) and :class:`RowTrackingVectorEnv` (N robots) serve it through Gymnasium.
``fourws/RowTracking-v1`` (:class:`RowTrackingV1Task` and its two envs) is the same
task under field conditions (:class:`fourws.envs.config.RowTrackingV1Config`).
"""

from __future__ import annotations

import math
from typing import Any, cast

import numpy as np

from fourws.envs.config import RowTrackingConfig, RowTrackingV1Config
from fourws.envs.task import ObsBlock, Task, TaskEnv, TaskVectorEnv
from fourws.perception.detector import DetectorConfig
from fourws.perception.sensors import make_cameras
from fourws.sim.field import Field, load_layout, sample_field
from fourws.sim.kinematics import _SYMMETRIC, body_twist
from fourws.sim.world import World

__all__ = ["RowTrackingEnv", "RowTrackingTask", "RowTrackingV1Env", "RowTrackingV1Task", "RowTrackingV1VectorEnv",
           "RowTrackingVectorEnv"]

_HISTORY = 3


class RowTrackingTask(Task):
    """The ``RowTracking-v0`` task for N robots (see :class:`RowTrackingEnv`)."""

    config_cls = RowTrackingConfig

    def __init__(self, cfg: RowTrackingConfig, n: int) -> None:
        super().__init__(cfg, n)
        self.world = World(cfg.robot, cfg.dt, n, record_paths=n == 1, conditions=cfg.conditions)
        self.detector = DetectorConfig()
        self.layout = load_layout(cfg.layout)
        self.cameras = make_cameras(cfg.camera_mode, cfg.cameras[:1], self.detector, n, lines=True,
                                    px_per_m=cfg.px_per_m, photometric=cfg.photometric, noise=cfg.camera_noise)
        self.goal = np.zeros((n, 2))
        self.err_hist = np.zeros((n, _HISTORY + 1))  # signed row offsets, px, newest first
        self.act_hist = np.zeros((n, _HISTORY))
        self.detected = np.zeros(n, dtype=bool)
        self.errors = np.zeros((n, cfg.max_steps))  # track error of every step so far, px
        self._mode = np.full(n, _SYMMETRIC, dtype=np.int64)

    # --- description --------------------------------------------------------------

    @classmethod
    def obs_blocks(cls, cfg: RowTrackingConfig) -> list[ObsBlock]:
        e = float(DetectorConfig().default_error)
        return [
            ObsBlock("row_offset", 1, f"signed offset of the detected row centre from the image centre, px / {e:g} "
                                      "(0 when nothing is detected)", e, "px", lambda t, k: t.err_hist[k, :1]),
            ObsBlock("row_detected", 1, "1 if the front camera detects a row, else 0",
                     value=lambda t, k: t.detected[k, None].astype(np.float64)),
            ObsBlock("prev_row_offsets", _HISTORY, f"the previous offsets, newest first, px / {e:g}", e, "px",
                     lambda t, k: t.err_hist[k, 1:]),
            ObsBlock("prev_actions", _HISTORY, "previous actions, newest first, in [-1, 1]",
                     value=lambda t, k: t.act_hist[k]),
            ObsBlock("steer", 4, "commanded steering angles, rad / (pi/2)", math.pi / 2, "rad",
                     lambda t, k: t.world.cmd_angles[k]),
            ObsBlock("goal_remaining", 1, "remaining distance to the goal along the row direction, m / start_distance",
                     cfg.start_distance, "m", lambda t, k: (t.goal[k, 0] - t.world.pose[k, 0])[:, None]),
        ]

    @classmethod
    def action_description(cls, cfg: RowTrackingConfig) -> dict[str, Any]:
        return {
            "names": ["yaw_rate"],
            "meaning": ("yaw rate action * omega_max rad/s in symmetric 4WS at the constant forward speed. "
                        "The environment clips it to [-1, 1]."),
            "control_period_s": cfg.dt,
            "forward_speed_m_per_s": cfg.forward_speed,
            "yaw_rate_rad_per_s_per_unit": cfg.omega_max,
        }

    @classmethod
    def summarise(cls, episodes: list[dict[str, Any]]) -> dict[str, float]:
        """The paper's row-tracking table: success rate; path length (m) and time (s) as
        means over the successful iterations (over all if none succeeded); the track
        error's mean and standard deviation (px), taken within each iteration and
        averaged over all; plants damaged per iteration."""
        if not episodes:
            return {"iterations": 0}
        ok = [e for e in episodes if e["success"]] or episodes

        def mean(key: str, rows: list[dict[str, Any]]) -> float:
            return float(np.mean([e[key] for e in rows]))

        return {
            "iterations": len(episodes),
            "success_rate": mean("success", episodes),
            "path_length": mean("path_length", ok),
            "time": mean("time", ok),
            "mean_track_error": mean("mean_track_error", episodes),
            "std_track_error": mean("std_track_error", episodes),
            "mean_plants_damaged": mean("plants_damaged", episodes),
        }

    # --- episodes -----------------------------------------------------------------

    def start(self, i: int, rng: np.random.Generator, sensor_rng: np.random.Generator | None = None,
              options: dict[str, Any] | None = None) -> None:
        cfg = self.config
        field = sample_field(self.layout, rng)
        xy = np.asarray(field.rows[0].coords)
        # Start at the row's first plant, goal start_distance (Euclidean) further along.
        x0 = float(field.plant_xy[:, 0].min())
        start = np.array([x0, np.interp(x0, xy[:, 0], xy[:, 1])])
        xs = np.linspace(x0, xy[-1, 0], 4000)
        pts = np.column_stack([xs, np.interp(xs, xy[:, 0], xy[:, 1])])
        far = np.hypot(*(pts - start).T) >= cfg.start_distance
        if not far.any():
            raise ValueError(f"layout {self.layout.name!r}: row shorter than start_distance={cfg.start_distance} m")
        self.goal[i] = pts[np.argmax(far)]
        tangent = math.atan2(pts[10, 1] - pts[0, 1], pts[10, 0] - pts[0, 0])
        lateral = rng.uniform(-cfg.spawn_offset, cfg.spawn_offset)
        start = start + lateral * np.array([-math.sin(tangent), math.cos(tangent)])
        heading = tangent + rng.uniform(-cfg.spawn_heading_noise, cfg.spawn_heading_noise)
        self.world.place(i, field, np.array([start[0], start[1], heading]), rng=rng)
        self.cameras.set_field(i, field, sensor_rng)
        self.act_hist[i] = 0.0
        self._stale.append(i)

    def _offsets(self, pose: np.ndarray, idx: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Signed offset (px) of the row centre from the image centre (0 if none), and detected."""
        seen = self.cameras.measure(pose, idx)
        detected = seen.detected[:, 0]
        offset = np.where(detected, seen.centre_u[:, 0] - self.detector.centre_u, 0.0)
        return offset, detected

    def _first_readings(self, idx: np.ndarray) -> None:
        offset, self.detected[idx] = self._offsets(self.world.pose[idx], idx)
        self.err_hist[idx] = offset[:, None]

    # --- stepping -----------------------------------------------------------------

    def step(self, actions: np.ndarray) -> dict[str, np.ndarray]:
        """Advance every robot by one control period (``actions`` (N,) in [-1, 1]).

        Returns (N,) arrays ``reward``, ``terminated``, ``truncated``, ``is_success``,
        ``track_error`` (px) and ``detected``.
        """
        self.refresh()
        cfg = self.config
        world = self.world
        a = np.clip(actions, -1.0, 1.0)
        new_damage = world.step(self._mode, body_twist(cfg.forward_speed, a * cfg.omega_max, self._mode,
                                                       cfg.robot.geometry))
        offset, self.detected = self._offsets(world.pose)
        error = np.where(self.detected, np.abs(offset), self.detector.default_error)
        self.errors[np.arange(self.n), np.minimum(world.steps, cfg.max_steps) - 1] = error
        self.err_hist[:, 1:] = self.err_hist[:, :-1]
        self.err_hist[:, 0] = offset
        self.act_hist[:, 1:] = self.act_hist[:, :-1]
        self.act_hist[:, 0] = a

        reward = (error < cfg.cam_error_threshold).astype(np.float64) - 1.0
        crossed = world.pose[:, 0] >= self.goal[:, 0]
        success = crossed & (np.hypot(*(world.pose[:, :2] - self.goal).T) <= cfg.goal_tolerance)
        row_distance = np.array([cast(Field, world.fields[i]).distance_to_row(world.pose[i: i + 1, :2])[0]
                                 for i in range(self.n)])
        lost = row_distance > cfg.max_row_distance
        if cfg.contact_terminates:
            lost = lost | (new_damage > 0)
            success = success & ~lost
        terminated = crossed | lost
        truncated = (world.steps >= cfg.max_steps) & ~terminated
        # Losing the row costs the -1 per step it would have collected until truncation,
        # so ending an episode early never pays.
        reward = reward + np.where(success, cfg.goal_reward, np.where(lost, -(cfg.max_steps - world.steps), 0.0))
        return {"reward": reward, "terminated": terminated, "truncated": truncated, "is_success": success,
                "track_error": error, "detected": self.detected.copy(), "plants_damaged": world.damaged.sum(axis=1)}

    def episode_metrics(self, i: int) -> dict[str, Any]:
        """End-of-episode metrics of robot ``i``: success, path length (m), time (s),
        steps, mean and standard deviation of the track error (px), plants damaged."""
        w = self.world
        steps = int(w.steps[i])
        errs = self.errors[i, :steps]
        damaged = w.plants_damaged(i)
        success = bool(w.pose[i, 0] >= self.goal[i, 0]
                       and np.hypot(*(w.pose[i, :2] - self.goal[i])) <= self.config.goal_tolerance
                       and not (self.config.contact_terminates and damaged))
        return {"success": success, "path_length": float(w.distance[i]), "time": steps * self.config.dt,
                "steps": steps, "mean_track_error": float(errs.mean()), "std_track_error": float(errs.std()),
                "plants_damaged": damaged}

    def reset_info(self, i: int) -> dict[str, Any]:
        return {"goal": self.goal[i].copy()}

    def overlays(self, i: int) -> dict[str, Any]:
        return {"goal": self.goal[i]}


class RowTrackingEnv(TaskEnv):
    """Drive along a curved crop row with symmetric 4WS at constant speed, steering by camera.

    The paper's "Crop Row Tracking using DRL": one irregularly curved row
    (``curved_row``), the front camera only, symmetric 4WS at constant forward speed,
    start 9 m from the goal. Options: :class:`fourws.envs.config.RowTrackingConfig`.

    **Action** ``Box(-1, 1, (1,), float32)``: yaw rate ``action * omega_max`` rad/s
    (clipped to [-1, 1]; NaN or a wrong shape raises ValueError).

    **Observation** ``Box(-1, 1, (13,), float32)``, built from
    :meth:`RowTrackingTask.obs_blocks` (the table in docs/environments.md).

    **Reward** +1 when the track error is below ``cam_error_threshold`` (40 px), -1 per
    step, +10 when the goal is reached (the paper's terms).

    **Episode end** terminated when the robot crosses the goal line (success if it is
    within ``goal_tolerance`` of the goal) or strays farther than ``max_row_distance``
    from the row; losing the row costs the -1 per step it would have collected until
    truncation, so ending an episode early never pays. Truncated after ``max_steps``.
    ``info["episode_metrics"]`` at the end: success, path length, time, mean and
    standard deviation of the track error.

    **Version history** v0: first release, the paper's experiment (kept unchanged); v1
    (:class:`RowTrackingV1Env`): the same under field conditions.
    """

    task_cls = RowTrackingTask

    @property
    def path(self) -> np.ndarray:
        """(T, 2) positions of the robot centre so far, m."""
        return np.array(self.world.paths[0])

    @property
    def errors(self) -> np.ndarray:
        """(T,) track errors so far, px."""
        return cast(RowTrackingTask, self.task).errors[0, : int(self.world.steps[0])].copy()


class RowTrackingVectorEnv(TaskVectorEnv):
    """N ``RowTracking-v0`` robots in one batch (see :class:`fourws.envs.task.TaskVectorEnv`)."""

    task_cls = RowTrackingTask


class RowTrackingV1Task(RowTrackingTask):
    """The ``RowTracking-v1`` task: :class:`RowTrackingTask` with :class:`fourws.envs.config.RowTrackingV1Config`."""

    config_cls = RowTrackingV1Config


class RowTrackingV1Env(RowTrackingEnv):
    """The curved row under field conditions (``fourws/RowTracking-v1``).

    ``RowTracking-v0``'s task, spaces and rewards with the defaults of
    :class:`fourws.envs.config.RowTrackingV1Config`: wheel-plant contact ends the
    episode as a failure (priced like losing the row), wheel slip, steering lag and a
    one-step command delay, a noisy geometric camera, and the ``curved_row_v1`` row with
    gaps, weeds and per-episode lighting in image mode.
    """

    task_cls = RowTrackingV1Task


class RowTrackingV1VectorEnv(TaskVectorEnv):
    """N ``RowTracking-v1`` robots in one batch (see :class:`fourws.envs.task.TaskVectorEnv`)."""

    task_cls = RowTrackingV1Task
