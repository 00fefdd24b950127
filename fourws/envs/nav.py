"""``fourws/CropRowNav-v0`` (the paper's navigation of a 4WIS4WID robot through crop rows),
``fourws/CropRowNav-v1`` (the same under field conditions, where crops matter) and
``fourws/CropRowNav-v2`` (v1 with geometric cameras that err as the image pipeline does, and
gated re-anchoring) and ``fourws/CropRowNav-v3`` (v2 whose camera errors come in runs, as
the detector's do).

:class:`NavTask` is the task, batched over N robots; :class:`CropRowNavEnv` (one robot)
and :class:`CropRowNavVectorEnv` (N robots) serve it through Gymnasium, and the V1 (V2, V3)
classes serve it with :class:`fourws.envs.config.NavV1Config`'s (``NavV2Config``'s, ``NavV3Config``'s) defaults: every
difference between the versions is an option of the config. Episodes are drawn per
robot by :func:`sample_episode` from that robot's own generator.

Step order: the steering rule's configuration (chosen after the previous step) ->
world step (inverse kinematics, actuators, field conditions, exact motion, crop
contact, odometry) -> camera readings (and, with drifting odometry, re-anchoring of the
estimate) -> waypoint progress on the estimated pose -> success, loss and contact on the
true pose -> reward -> the steering rule for the next step -> observation.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any, cast

import numpy as np

from fourws.envs.config import NavConfig, NavV1Config, NavV2Config, NavV3Config
from fourws.envs.task import ObsBlock, Task, TaskEnv, TaskVectorEnv
from fourws.perception.detector import DetectorConfig
from fourws.perception.sensors import CameraReadings, RowAnchors, make_cameras
from fourws.sim.cache import PerFieldCache
from fourws.sim.conditions import ConditionState
from fourws.sim.field import Field, Layout, load_layout, sample_field
from fourws.sim.kinematics import _LATERAL, _SYMMETRIC, _ZERO_TURN, body_twist
from fourws.sim.planning import LaneGrid, Route, advance_waypoints, manhattan_distance, target_waypoint
from fourws.sim.robot import wheel_contact_points
from fourws.sim.world import World

__all__ = ["CropRowNavEnv", "CropRowNavV1Env", "CropRowNavV1VectorEnv", "CropRowNavV2Env", "CropRowNavV2VectorEnv",
           "CropRowNavV3Env", "CropRowNavV3VectorEnv", "CropRowNavVectorEnv", "Episode", "NavTask", "NavV1Task", "NavV2Task", "NavV3Task", "max_wheel_speed", "sample_episode",
           "steering_rule"]

#: Observations are positions divided by this (m) and clipped to [-1, 1].
POSITION_SCALE = 5.0

# Spawns that fail (touching a plant, unplannable) are redrawn; this many tries is far
# more than any shipped layout needs, and a layout that exhausts it is broken.
_MAX_SPAWN_TRIES = 200


def max_wheel_speed(cfg: NavConfig) -> float:
    """The largest wheel speed (rad/s) any action can command under ``cfg``; scales the observation."""
    g = cfg.robot.geometry
    # Written as the shipped policy was trained with, so the scaling is bit-identical.
    fwd = cfg.forward_speed + cfg.omega_symmetric * math.hypot(g.track, g.wheelbase) / 2
    turn = cfg.omega_other * math.hypot(g.track, g.wheelbase) / 2
    return max(fwd, turn) / g.wheel_radius + cfg.omega_other


@dataclass(frozen=True, eq=False)
class Episode:
    """Everything drawn at the start of one episode for one robot."""

    field: Field
    start: np.ndarray  # (3,) pose, m, m, rad
    goal: np.ndarray  # (2,) m
    route: Route


def _point_on_row(field: Field, row: int, x: float) -> np.ndarray:
    """The point of row ``row``'s centreline at longitudinal position ``x`` (m)."""
    # Row centrelines run towards +x, so y is a function of x along them.
    xy = field.row_coords[row]
    return np.array([x, np.interp(x, xy[:, 0], xy[:, 1])])


def _row_x_range(field: Field, row: int) -> tuple[float, float]:
    xmin, _, xmax, _ = field.section_bounds[row]
    return xmin, xmax


def _spawn_ok(field: Field, pose: np.ndarray, cfg: NavConfig) -> bool:
    contacts = wheel_contact_points(pose[None], cfg.robot.geometry)
    return not field.discs_touch_plants(contacts, cfg.robot.geometry.wheel_width / 2).any()


def sample_episode(
    cfg: NavConfig, rng: np.random.Generator, field: Field | None = None, grid: LaneGrid | None = None
) -> Episode:
    """Draw one episode: field (unless given), start pose touching no plant, goal, route.

    The start is, with equal probability, on a lane inside a crop section (between
    crop rows for the wheels, straddling one with the body) or anywhere in the
    non-crop area (headlands and side margins), with the row direction (either way)
    +- ``cfg.spawn_heading_noise`` as heading, or in the non-crop area a uniformly
    random one with ``cfg.random_headland_heading``. The goal is on a random row inside
    its crop section, at least ``cfg.min_goal_distance`` (Manhattan, m) from the start. ``grid`` is the
    field's planning grid, if the caller keeps one per field.
    """
    if field is None:
        field = sample_field(load_layout(cfg.layout), rng)
    if grid is None:
        grid = LaneGrid(field, cfg.lateral_clearance)
    n_rows = len(field.rows)
    xmin, ymin, xmax, ymax = field.bounds
    for _ in range(_MAX_SPAWN_TRIES):
        heading = (math.pi if rng.random() < 0.5 else 0.0) + rng.uniform(-cfg.spawn_heading_noise, cfg.spawn_heading_noise)
        if rng.random() < 0.5:
            row = int(rng.integers(n_rows))
            lo, hi = _row_x_range(field, row)
            xy = _point_on_row(field, row, rng.uniform(lo, hi))
        else:
            xy = np.array([rng.uniform(xmin, xmax), rng.uniform(ymin, ymax)])
            if not field.in_non_crop(xy):
                continue
            if cfg.random_headland_heading:
                heading = rng.uniform(-math.pi, math.pi)
        goal_row = int(rng.integers(n_rows))
        lo, hi = _row_x_range(field, goal_row)
        goal = _point_on_row(field, goal_row, rng.uniform(lo, hi))
        if manhattan_distance(xy, goal) < cfg.min_goal_distance:
            continue
        start = np.array([xy[0], xy[1], math.remainder(heading, 2 * math.pi)])
        if not _spawn_ok(field, start, cfg):
            continue
        try:
            route = grid.plan(xy, goal, spacing=cfg.waypoint_spacing)
        except ValueError:
            continue
        return Episode(field=field, start=start, goal=goal, route=route)
    raise RuntimeError(
        f"could not draw a valid start and goal on layout {cfg.layout!r} in {_MAX_SPAWN_TRIES} tries; "
        "check that its headlands leave room for the robot"
    )


def steering_rule(
    pose: np.ndarray, target: np.ndarray, threshold: float, no_lateral: np.ndarray | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """The paper's choice of steering configuration from the orientation to the waypoint.

    * heading more than ``threshold`` (rad) away from the row direction (either way
      along the rows): zero turn, to square the robot up;
    * otherwise, waypoint mostly along the rows ("vertical"): symmetric 4WS, driving
      forwards if the waypoint is ahead of the robot and backwards if it is behind;
    * otherwise ("horizontal"): lateral movement, unless ``no_lateral``, where
      symmetric 4WS takes its place (the paper forbids lateral movement over crops).

    Args:
        pose: (N, 3) poses.
        target: (N, 2) waypoints, m.
        threshold: heading-error threshold, rad.
        no_lateral: (N,) bool, optional: robots that must not move laterally.

    Returns:
        ``(mode, direction)``: (N,) int SteeringMode and (N,) +-1 driving direction.
    """
    psi = pose[:, 2]
    # Heading error to the nearest row direction (0 or pi), folded into [-pi/2, pi/2).
    err = np.mod(psi + math.pi / 2, math.pi) - math.pi / 2
    d = target - pose[:, :2]
    along = np.abs(d[:, 0]) >= np.abs(d[:, 1])
    if no_lateral is not None:
        along = along | no_lateral
    mode = np.where(
        np.abs(err) > threshold,
        _ZERO_TURN,
        np.where(along, _SYMMETRIC, _LATERAL),
    ).astype(np.int64)
    ahead = np.cos(psi) * d[:, 0] + np.sin(psi) * d[:, 1]
    direction = np.where(ahead >= 0, 1.0, -1.0)
    return mode, direction


def _to_body(pose: np.ndarray, xy: np.ndarray) -> np.ndarray:
    d = xy - pose[:, :2]
    c, s = np.cos(pose[:, 2]), np.sin(pose[:, 2])
    return np.stack((c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]), axis=1)


def _target(t: NavTask, k: Any) -> np.ndarray:
    # The step leaves every robot's current waypoint behind for the observation that
    # follows it (two blocks read it); a restarted robot invalidates it.
    if t._targets is not None and isinstance(k, slice):
        return t._targets
    return target_waypoint(t.wps[k], t.n_wp[k], t.wp_idx[k])


class NavTask(Task):
    """The crop-row navigation task for N robots (see the module docstring and docs/environments.md).

    ``anchors`` is the :class:`fourws.perception.sensors.RowAnchors` that re-anchors the
    drifting odometry to the rows the cameras see, or None (no drift, or
    ``row_anchoring=False``).
    """

    config_cls = NavConfig

    def __init__(self, cfg: NavConfig, n: int) -> None:
        super().__init__(cfg, n)
        self.world = World(cfg.robot, cfg.dt, n, record_paths=n == 1, conditions=cfg.conditions)
        self.detector = DetectorConfig()
        self.default_error = float(self.detector.default_error)
        if len(cfg.cameras) < 2:
            raise ValueError("CropRowNav needs two cameras (front, rear) in NavConfig.cameras")
        cache = 2 * (n + cfg.field_pool + cfg.episode_pool) + 16
        c = self.world.condition_state
        # With drifting odometry the cameras' row points re-anchor the estimate (None: no anchoring).
        anchoring = cfg.row_anchoring and not cfg.blind_cameras and c is not None and c.odometry is not None
        self.cameras = make_cameras(cfg.camera_mode, cfg.cameras[:2], self.detector, n, px_per_m=cfg.px_per_m,
                                    photometric=cfg.photometric, cache_size=cache, lines=anchoring,
                                    noise=cfg.camera_noise)
        gate = math.inf if cfg.anchor_gate is None else cfg.anchor_gate
        self.anchors = RowAnchors(cfg.cameras[:2], self.detector, n, cache, gate=gate) if anchoring else None
        # The steering configuration and driving direction the next step applies.
        self.rule_mode = np.full(n, _SYMMETRIC, dtype=np.int64)
        self.rule_direction = np.ones(n)
        self._crop_box = np.zeros((n, 4))  # (xmin, ymin, xmax, ymax) of all crop sections, m
        self.episodes: list[Episode | None] = [None] * n
        self.prev_actions = np.zeros((n, cfg.action_history))
        self.last_action = np.zeros(n)
        self.wps = np.zeros((n, 1, 2))
        self.n_wp = np.ones(n, dtype=np.int64)
        self.wp_idx = np.zeros(n, dtype=np.int64)
        self.goal = np.zeros((n, 2))
        self.centre = np.zeros((n, 2))
        self.route_length = np.zeros(n)
        self.track_error = np.full((n, 2), self.default_error)
        self.error_sum = np.zeros(n)
        self.reward_sums = {k: np.zeros(n) for k in ("dist", "ctrl", "cam", "wp", "goal", "time", "damage")}
        self.max_wheel_speed = max_wheel_speed(cfg)
        self.layout: Layout = load_layout(cfg.layout)
        self._targets: np.ndarray | None = None  # (N, 2) current waypoints after the last step
        # Planning grids, built once per field (pooled fields recur).
        self._grid = PerFieldCache(lambda f: LaneGrid(f, cfg.lateral_clearance),
                                   2 * (n + cfg.field_pool + cfg.episode_pool) + 16)
        self.pool: list[Field] = []
        if cfg.field_pool:
            pool_rng = np.random.default_rng(cfg.pool_seed)
            self.pool = [sample_field(self.layout, pool_rng) for _ in range(cfg.field_pool)]
        self.episode_pool: list[Episode] = []
        if cfg.episode_pool:
            pool_rng = np.random.default_rng([cfg.pool_seed, 1])
            self.episode_pool = [self._draw_episode(pool_rng) for _ in range(cfg.episode_pool)]

    # --- description --------------------------------------------------------------

    @classmethod
    def obs_blocks(cls, cfg: NavConfig) -> list[ObsBlock]:
        e = float(DetectorConfig().default_error)
        d = cfg.max_waypoint_distance
        return [
            ObsBlock("robot_xy", 2, f"robot position relative to the field centre, m / {POSITION_SCALE}",
                     POSITION_SCALE, "m", lambda t, k: t.world.estimated_pose[k, :2] - t.centre[k]),
            ObsBlock("robot_heading", 2, "cos psi, sin psi of the robot heading", value=lambda t, k: np.concatenate(
                (np.cos(t.world.estimated_pose[k, 2:3]), np.sin(t.world.estimated_pose[k, 2:3])), axis=1)),
            ObsBlock("goal_body", 2, f"goal position in the robot body frame, m / {POSITION_SCALE}", POSITION_SCALE,
                     "m", lambda t, k: _to_body(t.world.estimated_pose[k], t.goal[k])),
            ObsBlock("track_error", 2, f"front and rear camera track error, px / default error ({e:g} px)", e, "px",
                     lambda t, k: t.track_error[k], blind=1.0, sensor_off={"blind_cameras": True}),
            ObsBlock("prev_actions", cfg.action_history, "previous actions, newest first, in [-1, 1]",
                     value=lambda t, k: t.prev_actions[k]),
            ObsBlock("waypoint_body", 2, "current waypoint in the body frame, m / max_waypoint_distance", d, "m",
                     lambda t, k: _to_body(t.world.estimated_pose[k], _target(t, k))),
            ObsBlock("waypoint_manhattan", 1, "Manhattan distance to the waypoint, m / max_waypoint_distance", d, "m",
                     lambda t, k: manhattan_distance(t.world.estimated_pose[k, :2], _target(t, k))[:, None]),
            ObsBlock("steer", 4, "commanded steering angles, rad / (pi/2)", math.pi / 2, "rad",
                     lambda t, k: t.world.cmd_angles[k]),
            ObsBlock("wheel_speed", 4, "commanded wheel speeds, rad/s / max wheel speed", max_wheel_speed(cfg),
                     "rad/s", lambda t, k: t.world.cmd_speeds[k]),
            ObsBlock("mode", 3, "steering configuration one-hot: symmetric, zero turn, lateral; of the next step"
                     if cfg.observe_next_mode else "steering configuration one-hot: symmetric, zero turn, lateral",
                     value=lambda t, k: ((t.rule_mode if cfg.observe_next_mode else t.world.mode)[k, None]
                                         == np.arange(3)).astype(np.float64)),
        ]

    @classmethod
    def action_description(cls, cfg: NavConfig) -> dict[str, Any]:
        r = cfg.robot.geometry.wheel_radius
        return {
            "names": ["omega"],
            "meaning": ("one angular-velocity command; the steering configuration is chosen each step by the "
                        "steering rule from the orientation towards the current waypoint, and the action then "
                        "scales that configuration's command (see modes). The environment clips it to [-1, 1]."),
            "control_period_s": cfg.dt,
            "steering_rule": {
                "zero_turn_threshold_rad": cfg.zero_turn_threshold,
                "rule": ("heading more than zero_turn_threshold_rad from the row direction: zero turn; else "
                         "waypoint mostly along the rows: symmetric (forwards if it is ahead, else backwards); "
                         "else lateral (fourws.envs.nav.steering_rule)"),
            },
            "modes": {
                "symmetric": {"index": 0, "forward_speed_m_per_s": cfg.forward_speed,
                              "yaw_rate_rad_per_s_per_unit": cfg.omega_symmetric,
                              "meaning": "drive at +-forward_speed (towards the waypoint), yaw rate action * "
                                         "omega_symmetric rad/s"},
                "zero_turn": {"index": 1, "forward_speed_m_per_s": 0.0,
                              "yaw_rate_rad_per_s_per_unit": cfg.omega_other,
                              "meaning": "turn in place at yaw rate action * omega_other rad/s"},
                "lateral": {"index": 2, "wheel_speed_rad_per_s_per_unit": cfg.omega_other,
                            "lateral_speed_m_per_s_per_unit": cfg.omega_other * r,
                            "meaning": "wheels at 90 deg, wheel speed action * omega_other rad/s, moving left "
                                       "at action * omega_other * wheel_radius m/s"},
            },
        }

    @classmethod
    def summarise(cls, episodes: list[dict[str, Any]]) -> dict[str, float]:
        """The paper's table: success rate; distance, Manhattan distance and time are means
        over the successful episodes (as in the paper); plants damaged and track error
        are means over all episodes. Safe success: the goal reached without damaging
        any plant."""
        ok = [e for e in episodes if e["success"]]

        def mean(key: str, rows: list[dict[str, Any]]) -> float:
            return float(np.mean([e[key] for e in rows])) if rows else math.nan

        safe = sum(1 for e in ok if e["plants_damaged"] == 0)
        return {
            "episodes": len(episodes),
            "successes": len(ok),
            "success_rate": len(ok) / len(episodes) if episodes else math.nan,
            "safe_successes": safe,
            "safe_success_rate": safe / len(episodes) if episodes else math.nan,
            "mean_distance_travelled": mean("distance_travelled", ok),
            "mean_manhattan_distance": mean("manhattan_distance", ok),
            "mean_time": mean("time", ok),
            "mean_plants_damaged": mean("plants_damaged", episodes),
            "mean_track_error": mean("mean_track_error", episodes),
        }

    # --- episodes -----------------------------------------------------------------

    def _draw_episode(self, rng: np.random.Generator) -> Episode:
        field = self.pool[int(rng.integers(len(self.pool)))] if self.pool else sample_field(self.layout, rng)
        return sample_episode(self.config, rng, field, self._grid(field))

    reset_options = ("start", "goal")

    def start(self, i: int, rng: np.random.Generator, sensor_rng: np.random.Generator | None = None,
              options: dict[str, Any] | None = None) -> None:
        """Start robot ``i`` on an episode drawn from ``rng``.

        ``options`` may fix the start pose (``"start"``: x m, y m, psi rad) and/or the
        goal (``"goal"``: x m, y m) of the drawn episode; the route is then planned
        between them on the drawn field (ValueError if the planner finds none). A given
        start is not checked for plant contact: it is the caller's choice.
        """
        ep = (self.episode_pool[int(rng.integers(len(self.episode_pool)))] if self.episode_pool
              else self._draw_episode(rng))
        if options:
            ep = self._with_options(ep, options)
        self.start_episode(i, ep, sensor_rng, rng)

    def _with_options(self, ep: Episode, options: dict[str, Any]) -> Episode:
        start, goal = ep.start, ep.goal
        if options.get("start") is not None:
            start = np.asarray(options["start"], dtype=np.float64)
            if start.shape != (3,) or not np.isfinite(start).all():
                raise ValueError(f"reset option 'start' must be a finite (x m, y m, psi rad), got {options['start']!r}")
        if options.get("goal") is not None:
            goal = np.asarray(options["goal"], dtype=np.float64)
            if goal.shape != (2,) or not np.isfinite(goal).all():
                raise ValueError(f"reset option 'goal' must be a finite (x m, y m), got {options['goal']!r}")
        try:
            route = self._grid(ep.field).plan(start[:2], goal, spacing=self.config.waypoint_spacing)
        except ValueError as exc:
            raise ValueError(f"reset options: no route from {start[:2].tolist()} to {goal.tolist()} "
                             f"on this field: {exc}") from None
        return Episode(field=ep.field, start=start.copy(), goal=goal.copy(), route=route)

    def start_episode(self, i: int, ep: Episode, sensor_rng: np.random.Generator | None = None,
                      rng: np.random.Generator | None = None) -> None:
        """Start robot ``i`` on a given episode (used by :meth:`start` and scripted scenarios).

        ``rng`` draws the episode's field conditions (needed when the config has any);
        ``sensor_rng`` the camera textures and noise.
        """
        self.episodes[i] = ep
        self._targets = None
        self.world.place(i, ep.field, ep.start, rng=rng)
        self.cameras.set_field(i, ep.field, sensor_rng)
        if self.anchors is not None:
            self.anchors.set_field(i, ep.field)
        # A wheel is over the crops when its contact patch (a disc of half the tyre
        # width) overlaps the box around all crop sections.
        b, r = ep.field.section_bounds, self.world.robot.geometry.wheel_width / 2
        self._crop_box[i] = (b[:, 0].min() - r, b[:, 1].min() - r, b[:, 2].max() + r, b[:, 3].max() + r)
        k = ep.route.n_wp
        if k > self.wps.shape[1]:
            # Routes vary in length; the padded waypoint array grows when needed.
            grown = np.repeat(self.wps[:, -1:], k, axis=1)
            grown[:, : self.wps.shape[1]] = self.wps
            self.wps = grown
        self.prev_actions[i] = 0.0
        self.last_action[i] = 0.0
        self.wps[i] = ep.route.padded(self.wps.shape[1])
        self.n_wp[i] = k
        self.wp_idx[i] = 0
        self.goal[i] = ep.goal
        xmin, ymin, xmax, ymax = ep.field.bounds
        self.centre[i] = ((xmin + xmax) / 2, (ymin + ymax) / 2)
        self.route_length[i] = ep.route.manhattan_length
        self.error_sum[i] = 0.0
        for v in self.reward_sums.values():
            v[i] = 0.0
        self._stale.append(i)

    def _measure(self, idx: np.ndarray | None = None) -> CameraReadings:
        """What the cameras of all robots, or of robots ``idx``, see now."""
        pose = self.world.pose if idx is None else self.world.pose[idx]
        readings = self.cameras.measure(pose, idx)
        # Blinded after measuring: the cameras' noise streams advance as with sight.
        return readings.blinded(self.default_error) if self.config.blind_cameras else readings

    def _first_readings(self, idx: np.ndarray) -> None:
        readings = self._measure(idx)
        self.track_error[idx] = readings.error
        if self.anchors is not None:  # (anchoring implies a condition state)
            self.anchors.anchor(cast(ConditionState, self.world.condition_state), readings, idx)
        self._update_rule(idx)

    def _update_rule(self, k: Any) -> None:
        """The steering rule for robots ``k`` at their estimated pose and current waypoint,
        which the next step applies (and the observation may show)."""
        cfg = self.config
        pose = self.world.estimated_pose[k]
        no_lateral = None
        if not cfg.lateral_over_crops:
            # Judged on the true wheel positions: an interlock on what the wheels are over.
            wheels = wheel_contact_points(self.world.pose[k], cfg.robot.geometry)
            box = self._crop_box[k, None, :]
            no_lateral = ((box[..., 0] <= wheels[..., 0]) & (wheels[..., 0] <= box[..., 2])
                          & (box[..., 1] <= wheels[..., 1]) & (wheels[..., 1] <= box[..., 3])).any(axis=1)
        self.rule_mode[k], self.rule_direction[k] = steering_rule(pose, _target(self, k), cfg.zero_turn_threshold,
                                                                  cast("np.ndarray | None", no_lateral))

    # --- stepping -----------------------------------------------------------------

    def step(self, actions: np.ndarray) -> dict[str, np.ndarray]:
        """Advance every robot by one control period (``actions`` (N,) in [-1, 1]).

        Returns (N,) arrays: ``reward``, ``terminated``, ``truncated``, ``is_success``,
        one ``r_<term>`` per reward term, ``mode``, ``waypoint_index``,
        ``manhattan_to_waypoint`` (m), ``plants_damaged``, and (N, 2) ``track_error`` (px).
        """
        self.refresh()
        cfg = self.config
        world = self.world
        a = np.clip(actions, -1.0, 1.0)
        mode, direction = self.rule_mode.copy(), self.rule_direction.copy()
        omega = np.where(mode == _SYMMETRIC, cfg.omega_symmetric, cfg.omega_other) * a
        new_damage = world.step(mode, body_twist(direction * cfg.forward_speed, omega, mode, cfg.robot.geometry))

        readings = self._measure()
        self.track_error = readings.error
        self.error_sum += self.track_error.min(axis=1)
        if self.anchors is not None:  # (anchoring implies a condition state)
            self.anchors.anchor(cast(ConditionState, world.condition_state), readings)

        # The robot follows its route by its estimated pose; success, loss and crop
        # contact are judged on the true one (the same without odometry drift).
        drifting = world.estimated_pose is not world.pose
        xy, true_xy = world.estimated_pose[:, :2], world.pose[:, :2]
        self.wp_idx, consumed = advance_waypoints(self.wps, self.n_wp, self.wp_idx, xy, cfg.waypoint_tolerance)
        targets = target_waypoint(self.wps, self.n_wp, self.wp_idx)
        md = manhattan_distance(xy, targets)
        # Slices are new objects every time: whether the estimate is the truth is asked of the arrays.
        true_md = manhattan_distance(true_xy, targets) if drifting else md
        contact = new_damage > 0 if cfg.contact_terminates else np.zeros(self.n, dtype=bool)
        success = (np.hypot(*(true_xy - self.goal).T) <= cfg.goal_tolerance) & ~contact
        # The goal is the last waypoint: reaching it (Euclidean tolerance) also pays the
        # shares of waypoints still open, so a finished route always pays the full 100.
        consumed = consumed + np.where(success, self.n_wp - self.wp_idx, 0)
        self.wp_idx = np.where(success, self.n_wp, self.wp_idx)
        # At the goal the index moves past the last waypoint, which stays the target.
        self._targets = target_waypoint(self.wps, self.n_wp, self.wp_idx) if success.any() else targets
        lost = (true_md >= cfg.max_waypoint_distance) & ~success & ~contact
        terminated = success | lost | contact
        truncated = (world.steps >= cfg.max_steps) & ~terminated

        w = cfg.reward
        terms = {
            "dist": -np.minimum(md / cfg.max_waypoint_distance, 1.0),
            "ctrl": -np.abs(a - self.last_action) / 2.0,
            "cam": ((self.track_error[:, 0] <= cfg.cam_error_threshold)
                    | (self.track_error[:, 1] <= cfg.cam_error_threshold)).astype(np.float64),
            "wp": consumed * (cfg.waypoint_reward / self.n_wp),
            "goal": np.where(success, cfg.goal_reward, np.where(lost | truncated, -cfg.goal_reward, 0.0)),
            "time": np.full(self.n, -1.0),
            "damage": -new_damage.astype(np.float64),
        }
        reward = sum(getattr(w, k) * v for k, v in terms.items())
        for k, v in terms.items():
            self.reward_sums[k] += v
        if cfg.action_history:
            self.prev_actions[:, 1:] = self.prev_actions[:, :-1]
            self.prev_actions[:, 0] = a
        self.last_action = a
        self._update_rule(slice(None))
        out = {f"r_{k}": v for k, v in terms.items()}
        # Copies: starting a new episode overwrites these arrays' rows in place.
        out.update(reward=reward, terminated=terminated, truncated=truncated, is_success=success,
                   mode=world.mode.copy(), waypoint_index=self.wp_idx.copy(), manhattan_to_waypoint=md,
                   track_error=self.track_error.copy(), plants_damaged=world.damaged.sum(axis=1))
        return out

    def episode_metrics(self, i: int) -> dict[str, Any]:
        """End-of-episode metrics of robot ``i``: success, distance travelled (m), route
        Manhattan distance (m), time (s), steps, plants damaged, mean track error (px)
        and the return of every reward term."""
        w = self.world
        steps = int(w.steps[i])
        return {
            "success": bool(np.hypot(*(w.pose[i, :2] - self.goal[i])) <= self.config.goal_tolerance
                            and not (self.config.contact_terminates and w.plants_damaged(i) > 0)),
            "distance_travelled": float(w.distance[i]),
            "manhattan_distance": float(self.route_length[i]),
            "time": steps * self.config.dt,
            "steps": steps,
            "plants_damaged": w.plants_damaged(i),
            "mean_track_error": float(self.error_sum[i] / max(steps, 1)),
            **{f"return_{k}": float(v[i]) for k, v in self.reward_sums.items()},
        }

    def reset_info(self, i: int) -> dict[str, Any]:
        self.refresh()
        return {"n_wp": int(self.n_wp[i]), "manhattan_distance": float(self.route_length[i]),
                "track_error": self.track_error[i].copy()}

    def overlays(self, i: int) -> dict[str, Any]:
        return {"waypoints": self.wps[i, self.wp_idx[i]: self.n_wp[i]], "goal": self.goal[i]}


class CropRowNavEnv(TaskEnv):
    """Navigate a 4WIS4WID robot to a goal inside a crop field along Manhattan waypoints.

    The paper's multi-row navigation task (Baby, Gohil & Bhattacharya, "Training Setup").
    Every option is a field of :class:`fourws.envs.config.NavConfig`, passed as keyword
    arguments (``gymnasium.make("fourws/CropRowNav-v0", layout="maize")``) or as
    ``config=NavConfig(...)``.

    **Action space** ``Box(-1, 1, (1,), float32)``: the angular-velocity command. The
    steering configuration is chosen by the paper's rule from the orientation towards
    the current waypoint (:func:`steering_rule`); the action then means

    | configuration | v_x                   | action +-1 means                                |
    |---------------|-----------------------|-------------------------------------------------|
    | symmetric 4WS | +-v_x * speed_scale   | yaw rate +-omega_symmetric rad/s                |
    | zero turn     | 0                     | yaw rate +-omega_other rad/s                    |
    | lateral       | 0                     | wheel speed +-omega_other rad/s (v_y = omega R) |

    Out-of-range actions are clipped to [-1, 1]; NaN or a wrong shape raises ValueError.

    **Observation space** ``Box(-1, 1, (25,), float32)`` with the default 3-action
    history, built from :meth:`NavTask.obs_blocks` (the table in docs/environments.md).

    **Reward** the paper's ``r_dist + r_ctrl + r_cam + r_wp + r_goal + r_time``
    (weights in ``NavConfig.reward``); ``info`` carries each term as ``r_<name>``.

    **Episode end** terminated at the goal (Euclidean distance <= 0.3 m, +100) or when
    the Manhattan distance to the current waypoint reaches 1.5 m (-100); truncated after
    500 steps (-100). At the end ``info["episode_metrics"]`` holds success, distance
    travelled, route Manhattan distance, time, plants damaged and mean track error.

    **Version history** v0: first release, the paper's task (kept unchanged); v1
    (:class:`CropRowNavV1Env`): crop-safe navigation under field conditions.
    """

    task_cls = NavTask


class CropRowNavVectorEnv(TaskVectorEnv):
    """N ``CropRowNav-v0`` robots in one batch, geometric or image cameras.

    Reached with ``gymnasium.make_vec("fourws/CropRowNav-v0", num_envs=N,
    vectorization_mode="vector_entry_point")``; see :class:`fourws.envs.task.TaskVectorEnv`.
    """

    task_cls = NavTask


class NavV1Task(NavTask):
    """The ``CropRowNav-v1`` task: :class:`NavTask` with :class:`fourws.envs.config.NavV1Config`."""

    config_cls = NavV1Config


class CropRowNavV1Env(TaskEnv):
    """Crop-safe navigation under field conditions (``fourws/CropRowNav-v1``).

    The ``CropRowNav-v0`` task and spaces with the v1 defaults of
    :class:`fourws.envs.config.NavV1Config`: any wheel-plant contact ends the episode
    (-100 per plant), no lateral movement over crop sections, the observed mode is the
    next step's, the agent sees its drifting odometry estimate (re-anchored by the
    cameras), and slip, actuator lag and delay, noisy cameras, weeds, missing plants and
    lighting change per episode. docs/environments.md has the version history.
    """

    task_cls = NavV1Task


class CropRowNavV1VectorEnv(TaskVectorEnv):
    """N ``CropRowNav-v1`` robots in one batch (see :class:`fourws.envs.task.TaskVectorEnv`)."""

    task_cls = NavV1Task


class NavV2Task(NavTask):
    """The ``CropRowNav-v2`` task: :class:`NavTask` with :class:`fourws.envs.config.NavV2Config`."""

    config_cls = NavV2Config


class CropRowNavV2Env(TaskEnv):
    """``fourws/CropRowNav-v1`` whose cameras err as the image pipeline does (``fourws/CropRowNav-v2``).

    :class:`fourws.envs.config.NavV2Config`: the geometric cameras miss few rows but
    report rows anywhere in the crop, and rows where none is visible, at the rates
    measured for the image detector on ``potato_v1``, and the estimate is re-anchored
    only by sightings within 0.2 m of a row (docs/environments.md, version history).
    """

    task_cls = NavV2Task


class CropRowNavV2VectorEnv(TaskVectorEnv):
    """N ``CropRowNav-v2`` robots in one batch (see :class:`fourws.envs.task.TaskVectorEnv`)."""

    task_cls = NavV2Task


class NavV3Task(NavTask):
    """The ``CropRowNav-v3`` task: :class:`NavTask` with :class:`fourws.envs.config.NavV3Config`."""

    config_cls = NavV3Config


class CropRowNavV3Env(TaskEnv):
    """``fourws/CropRowNav-v2`` whose camera errors come in runs (``fourws/CropRowNav-v3``).

    :class:`fourws.envs.config.NavV3Config`: the errors of v2 at v2's overall rates, but a
    camera repeats its previous error with probability 0.5, as the image detector was
    measured to (docs/environments.md, version history).
    """

    task_cls = NavV3Task


class CropRowNavV3VectorEnv(TaskVectorEnv):
    """N ``CropRowNav-v3`` robots in one batch (see :class:`fourws.envs.task.TaskVectorEnv`)."""

    task_cls = NavV3Task
