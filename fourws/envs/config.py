"""Configuration of the fourws environments: one frozen dataclass per environment.

Every option is a keyword of ``gymnasium.make("fourws/CropRowNav-v0", **kwargs)``; the
units and the mapping from the paper's action table to physical units are in
docs/environments.md.
"""

from __future__ import annotations

import dataclasses
import math
import os
from dataclasses import dataclass, field, fields
from typing import Any, cast

from fourws.perception.camera import CameraConfig, default_cameras
from fourws.perception.sensors import IMAGE_MATCHED_NOISE, IMAGE_MATCHED_RUNS, CameraNoise
from fourws.sim.conditions import ActuatorModel, Conditions, OdometryModel, SlipModel
from fourws.sim.robot import RobotConfig
from fourws.sim.validation import ConfigError, check_bool, check_choice, check_int, check_real

__all__ = ["CAMERA_MODES", "MAX_PX_PER_M", "NavConfig", "NavV1Config", "NavV2Config", "NavV3Config", "RewardWeights",
           "RowTrackingConfig", "RowTrackingV1Config", "make_config"]

CAMERA_MODES = ("geometric", "image")

MAX_PX_PER_M = 400.0
"""Largest ``px_per_m`` (resolution of the top-down field image in image mode): the image
of a field grows with its square, and 400 px/m already makes a 20 m x 20 m field 64 Mpx."""


@dataclass(frozen=True)
class RewardWeights:
    """Multipliers of the paper's reward terms (1 reproduces the paper) and extras.

    ``damage`` is fourws's own crop-damage penalty per newly damaged plant; the paper
    has none, so it defaults to 0.
    """

    dist: float = 1.0
    ctrl: float = 1.0
    cam: float = 1.0
    wp: float = 1.0
    goal: float = 1.0
    time: float = 1.0
    damage: float = 0.0

    def __post_init__(self) -> None:
        for f in fields(self):
            check_real(f"RewardWeights.{f.name}", getattr(self, f.name))


def _check_common(cfg: NavConfig | RowTrackingConfig) -> None:
    if not isinstance(cfg.layout, (str, os.PathLike)):
        raise ValueError(f"{type(cfg).__name__}.layout must be a layout name or a path, got {cfg.layout!r}")
    name = type(cfg).__name__
    check_choice(f"{name}.camera_mode", cfg.camera_mode, CAMERA_MODES)
    if not isinstance(cfg.robot, RobotConfig):
        raise ValueError(f"{type(cfg).__name__}.robot must be a fourws.sim.robot.RobotConfig")
    object.__setattr__(cfg, "cameras", tuple(cfg.cameras))
    if not cfg.cameras or not all(isinstance(c, CameraConfig) for c in cfg.cameras):
        raise ValueError(f"{type(cfg).__name__}.cameras must be a non-empty tuple of fourws.perception.camera.CameraConfig")
    check_int(f"{name}.max_steps", cfg.max_steps, low=1)
    check_bool(f"{name}.photometric", cfg.photometric)
    check_real(f"{name}.px_per_m", cfg.px_per_m, positive=True)
    if cfg.px_per_m > MAX_PX_PER_M:
        raise ConfigError(f"{name}.px_per_m must be at most {MAX_PX_PER_M:g} (MAX_PX_PER_M: the field image grows "
                          f"with its square), got {cfg.px_per_m!r}")


def _check_optional_models(cfg: Any) -> None:
    """``cfg.conditions`` and ``cfg.camera_noise`` are their model classes or None."""
    for name, cls in (("conditions", Conditions), ("camera_noise", CameraNoise)):
        value = getattr(cfg, name)
        if value is not None and not isinstance(value, cls):
            raise ConfigError(f"{type(cfg).__name__}.{name} must be a {cls.__name__} or None, "
                              f"got {type(value).__name__}")


def _check_positive(cfg: Any, *names: str) -> None:
    """Each named option of ``cfg`` must be a finite number > 0."""
    for name in names:
        check_real(f"{type(cfg).__name__}.{name}", getattr(cfg, name), positive=True)


@dataclass(frozen=True)
class NavConfig:
    """Options of ``fourws/CropRowNav-v0`` (the paper's multi-row navigation).

    Attributes:
        layout: shipped layout name (``fourws.sim.field.list_layouts()``) or a TOML path.
        camera_mode: ``"geometric"`` (track error from the true row geometry) or
            ``"image"`` (render both camera images and run the Hough detector).
        dt: control period, s.
        speed_scale: paper speed units to m/s. The paper's symmetric-4WS speed is
            3.0; with 0.1 the robot drives at 0.3 m/s, so a 5 m route takes about
            17 s (the paper's mean: 4.93 m in 17.3 s) and 80-90 steps of 0.2 s.
        v_x: the paper's symmetric-4WS forward speed magnitude, paper units.
        omega_symmetric: yaw rate at action +-1 in symmetric 4WS, rad/s. The paper's
            table has 1 at v_x = 3, where ``|omega| t / 2`` stays well below ``|v_x|``
            and the centre of rotation outside the robot; at 0.3 m/s, 0.5 rad/s keeps
            that regime (0.19 < 0.3 m/s), so no inner wheel has to reverse and flip.
        omega_other: command at action +-1 in zero turn (yaw rate, rad/s) and in
            lateral movement (wheel angular velocity, rad/s); the paper's x3 scaling.
        zero_turn_threshold: heading error from the row direction above which the
            steering rule picks zero turn, rad.
        max_steps: truncation after this many steps (paper: 500).
        goal_tolerance: goal reached within this Euclidean distance, m (paper: 0.3).
        waypoint_tolerance: a waypoint is reached within this Manhattan distance, m (0.3).
        max_waypoint_distance: the episode fails once the Manhattan distance to the
            current waypoint reaches this, m (paper: 1.5).
        waypoint_spacing: spacing of planned waypoints along a leg, m.
        lateral_clearance: the planner keeps lateral legs at least this far (m,
            longitudinally) from every crop section. 0.6 leaves the wheels 0.19 m clear
            of the outermost leaves even with a 0.35 rad heading error.
        goal_reward: +reward at the goal and -reward on failure or truncation (100).
        waypoint_reward: shared by the route's waypoints, each gets this / n_wp (100).
        cam_error_threshold: track error (px) at or below which r_cam = +1 (40).
        action_history: how many previous actions the observation records.
        spawn_heading_noise: the spawn heading is the row direction (forwards or
            backwards at random) plus a uniform offset within +-this, rad.
        min_goal_distance: the goal is at least this Manhattan distance from the
            start, m (it sets the mean route length: the paper's mean is 4.93 m).
        field_pool: 0 samples a new field every episode (the paper's randomisation);
            k > 0 samples k fields once (from ``pool_seed``) and draws each episode's
            field from them, which makes resets much cheaper for fast training.
        episode_pool: 0 draws every episode afresh; k > 0 draws k complete episodes
            (field, start, goal, route) once from ``pool_seed`` and starts each episode
            as one of them, so a reset costs almost nothing (for the fastest training;
            the agent then sees only those k episodes).
        pool_seed: seed of the field and episode pools.
        robot: robot geometry and actuators.
        cameras: the front and rear cameras (:mod:`fourws.perception.camera`), front first.
        reward: weights of the reward terms.
        px_per_m: resolution of the top-down field image in image mode, px/m.
        photometric: randomise brightness and noise of camera images (image mode).
        contact_terminates: any wheel-plant contact ends the episode as a failure
            (the ``damage`` reward, ``-reward.damage`` per plant, is its penalty).
        lateral_over_crops: the steering rule may pick lateral movement with a wheel
            over a crop section (the paper forbids it: it damages crops); False picks
            symmetric 4WS there instead.
        observe_next_mode: the observation's mode one-hot is the configuration the next
            action will be applied in; False: the one the last action was applied in.
        random_headland_heading: starts in the non-crop area get a uniformly random
            heading instead of the row direction +- ``spawn_heading_noise``.
        conditions: field conditions of the world (slip, actuators, odometry drift;
            :mod:`fourws.sim.conditions`), or None. With odometry drift the agent, the
            steering rule and the waypoints see the estimated pose, which the cameras
            re-anchor across the rows whenever they see one.
        row_anchoring: with odometry drift, re-anchor the estimate across the rows
            to every row point the cameras see (:class:`fourws.perception.sensors.RowAnchors`);
            False leaves the agent with dead reckoning and the raw track errors.
        anchor_gate: with re-anchoring, a sighting farther than this across from the
            nearest mapped row is rejected as a false reading (m; innovation gating);
            None accepts every sighting.
        blind_cameras: the cameras see nothing (an ablation, ``fourws eval --ablate
            track_error``): every reading is the detector's "nothing seen", so neither the
            observation nor the re-anchoring gets anything from them. They still run and
            draw their noise, so the episodes drawn are the same; only what they see is lost.
        camera_noise: error model of the geometric cameras (dropouts, centre noise;
            :class:`fourws.perception.sensors.CameraNoise`), or None.
    """

    layout: str | os.PathLike = "potato"
    camera_mode: str = "geometric"
    dt: float = 0.2
    speed_scale: float = 0.1
    v_x: float = 3.0
    omega_symmetric: float = 0.5
    omega_other: float = 3.0
    zero_turn_threshold: float = 0.35
    max_steps: int = 500
    goal_tolerance: float = 0.3
    waypoint_tolerance: float = 0.3
    max_waypoint_distance: float = 1.5
    waypoint_spacing: float = 0.5
    lateral_clearance: float = 0.6
    goal_reward: float = 100.0
    waypoint_reward: float = 100.0
    cam_error_threshold: float = 40.0
    action_history: int = 3
    spawn_heading_noise: float = 0.25
    min_goal_distance: float = 1.0
    field_pool: int = 0
    episode_pool: int = 0
    pool_seed: int = 0
    robot: RobotConfig = field(default_factory=RobotConfig)
    cameras: tuple[CameraConfig, ...] = field(default_factory=default_cameras)
    reward: RewardWeights = field(default_factory=RewardWeights)
    px_per_m: float = 100.0
    photometric: bool = False
    contact_terminates: bool = False
    lateral_over_crops: bool = True
    observe_next_mode: bool = False
    random_headland_heading: bool = False
    conditions: Conditions | None = None
    row_anchoring: bool = True
    anchor_gate: float | None = None
    blind_cameras: bool = False
    camera_noise: CameraNoise | None = None

    def __post_init__(self) -> None:
        _check_common(self)
        for name in ("contact_terminates", "lateral_over_crops", "observe_next_mode", "random_headland_heading",
                     "row_anchoring", "blind_cameras"):
            check_bool(f"{type(self).__name__}.{name}", getattr(self, name))
        _check_optional_models(self)
        _check_positive(
            self, "dt", "speed_scale", "v_x", "omega_symmetric", "omega_other", "zero_turn_threshold",
            "goal_tolerance", "waypoint_tolerance", "max_waypoint_distance", "waypoint_spacing", "lateral_clearance",
            "goal_reward", "waypoint_reward", "cam_error_threshold", "min_goal_distance",
        )
        if self.waypoint_tolerance >= self.max_waypoint_distance:
            raise ValueError("NavConfig.waypoint_tolerance must be smaller than max_waypoint_distance")
        for name in ("action_history", "field_pool", "episode_pool", "pool_seed"):
            check_int(f"NavConfig.{name}", getattr(self, name), low=0)
        check_real("NavConfig.spawn_heading_noise", self.spawn_heading_noise, low=0.0, high=math.pi,
                   hint="0..pi rad")
        if self.anchor_gate is not None:
            check_real("NavConfig.anchor_gate", self.anchor_gate, positive=True, hint="m, or None")
        if not isinstance(self.reward, RewardWeights):
            raise ValueError("NavConfig.reward must be a RewardWeights")

    @property
    def forward_speed(self) -> float:
        """Symmetric-4WS forward speed, m/s."""
        return self.v_x * self.speed_scale


@dataclass(frozen=True)
class NavV1Config(NavConfig):
    """Options of ``fourws/CropRowNav-v1``: :class:`NavConfig` with the v1 defaults.

    Crop-safe navigation under field conditions (docs/environments.md, version
    history): the paper-scale ``potato_v1`` field (weeds, missing plants, per-episode
    lighting), any wheel-plant contact a failure at -100 per plant, no lateral
    movement over crop sections, the next mode observed, random headland headings,
    slip, actuator lag and delay, drifting odometry re-anchored by the cameras, and
    noisy geometric cameras (photometric randomisation in image mode).
    """

    layout: str | os.PathLike = "potato_v1"
    photometric: bool = True
    # Calibrated to the paper's mean route of 4.93 m on the potato field (docs/results.md).
    min_goal_distance: float = 2.4
    reward: RewardWeights = field(default_factory=lambda: RewardWeights(damage=100.0))
    contact_terminates: bool = True
    lateral_over_crops: bool = False
    observe_next_mode: bool = True
    random_headland_heading: bool = True
    conditions: Conditions | None = field(default_factory=Conditions)
    camera_noise: CameraNoise | None = field(default_factory=CameraNoise)


@dataclass(frozen=True)
class NavV2Config(NavV1Config):
    """Options of ``fourws/CropRowNav-v2``: :class:`NavV1Config` with the image-matched
    camera errors and a re-anchoring that rejects gross readings.

    The geometric cameras make the errors the image pipeline was measured to make on
    ``potato_v1`` (:data:`fourws.perception.sensors.IMAGE_MATCHED_NOISE`): few missed
    rows, but detections anywhere in the crop and rows reported where none is visible.
    Re-anchored on every sighting, as in v1, such readings leave the estimate worse than
    dead reckoning; ``anchor_gate`` rejects those farther than 0.2 m from a row. In image
    mode the detector makes its own errors, and the gate applies as well.
    """

    camera_noise: CameraNoise | None = field(default_factory=lambda: IMAGE_MATCHED_NOISE)
    # About the 95th percentile of dead reckoning's error across the rows (18 cm,
    # docs/conditions.md): an estimate that drifted as far as dead reckoning does is still
    # re-anchored, and most gross readings, up to half a row spacing off, are not.
    anchor_gate: float | None = 0.2


@dataclass(frozen=True)
class NavV3Config(NavV2Config):
    """Options of ``fourws/CropRowNav-v3``: :class:`NavV2Config` whose camera errors come in
    runs, as the image detector's do (:data:`fourws.perception.sensors.IMAGE_MATCHED_RUNS`).

    The errors' overall rates are v2's; what changes is that a camera repeats its previous
    error with probability 0.5 (a gross reading at the same column, a missed row missed
    again), so a wrong reading is no longer an isolated step a policy can learn to skip.
    """

    camera_noise: CameraNoise | None = field(default_factory=lambda: IMAGE_MATCHED_RUNS)


@dataclass(frozen=True)
class RowTrackingConfig:
    """Options of ``fourws/RowTracking-v0`` (the paper's single curved row experiment).

    Attributes:
        layout: a single-row layout (default ``curved_row``).
        camera_mode: ``"geometric"`` or ``"image"``; only the front camera is used.
        dt: control period, s.
        forward_speed: constant symmetric-4WS speed, m/s (9 m in about 28 s as in the paper).
        omega_max: yaw rate at action +-1, rad/s; 0.5 keeps ``omega t / 2`` below the
            forward speed (no inner wheel reverses) and is twice the yaw rate the
            tightest bend of ``curved_row`` needs.
        start_distance: the robot starts this far before the goal, m (paper: 9).
        goal_tolerance: goal reached within this distance, m.
        max_steps: truncation, steps.
        cam_error_threshold: reward +1 when the track error is below this, px (paper: 40).
        goal_reward: reward at the goal (paper: +10).
        max_row_distance: the episode fails when the robot centre is farther than this
            from the row, m (the row is lost for good).
        spawn_offset: the start is offset laterally within +-this from the row, m, and
            the heading within +-``spawn_heading_noise`` rad.
        spawn_heading_noise: see above, rad.
        robot: robot geometry and actuators.
        cameras: the cameras, front first; only the front camera is used.
        px_per_m: top-down image resolution in image mode, px/m.
        photometric: randomise camera images (image mode).
        contact_terminates: any wheel-plant contact ends the episode as a failure
            (priced like losing the row).
        conditions: field conditions of the world (:mod:`fourws.sim.conditions`), or
            None; the task observes only the camera, so odometry drift has no effect.
        camera_noise: error model of the geometric camera, or None.
    """

    layout: str | os.PathLike = "curved_row"
    camera_mode: str = "geometric"
    dt: float = 0.2
    forward_speed: float = 0.32
    omega_max: float = 0.5
    start_distance: float = 9.0
    goal_tolerance: float = 0.3
    max_steps: int = 400
    cam_error_threshold: float = 40.0
    goal_reward: float = 10.0
    max_row_distance: float = 0.6
    spawn_offset: float = 0.05
    spawn_heading_noise: float = 0.1
    robot: RobotConfig = field(default_factory=RobotConfig)
    cameras: tuple[CameraConfig, ...] = field(default_factory=default_cameras)
    px_per_m: float = 100.0
    photometric: bool = False
    contact_terminates: bool = False
    conditions: Conditions | None = None
    camera_noise: CameraNoise | None = None

    def __post_init__(self) -> None:
        _check_common(self)
        _check_optional_models(self)
        check_bool("RowTrackingConfig.contact_terminates", self.contact_terminates)
        _check_positive(
            self, "dt", "forward_speed", "omega_max", "start_distance", "goal_tolerance",
            "cam_error_threshold", "goal_reward", "max_row_distance",
        )
        for name in ("spawn_offset", "spawn_heading_noise"):
            check_real(f"RowTrackingConfig.{name}", getattr(self, name), low=0.0)


_NESTED: dict[str, type] = {"reward": RewardWeights, "conditions": Conditions, "camera_noise": CameraNoise,
                            "slip": SlipModel, "actuators": ActuatorModel, "odometry": OdometryModel}


def _nested(name: str, base: Any, value: dict[str, Any]) -> Any:
    """A nested option given as a dict (JSON on the command line): its keys replace
    those of ``base`` (the default or the given config's), recursively; a model that is
    None (off) starts from its defaults."""
    cls = _NESTED.get(name.rsplit(".", 1)[-1])
    if cls is None:
        raise ConfigError(f"{name} cannot be given as a dict")
    if base is None:
        base = cls()
    valid = {f.name for f in fields(cls)}
    unknown = sorted(set(value) - valid)
    if unknown:
        raise ConfigError(f"unknown {name} option(s) {unknown}; valid options: {sorted(valid)}")
    items = {k: _nested(f"{name}.{k}", getattr(base, k), v) if isinstance(v, dict) else
             tuple(v) if isinstance(v, list) else v for k, v in value.items()}
    return dataclasses.replace(base, **items)


@dataclass(frozen=True)
class RowTrackingV1Config(RowTrackingConfig):
    """Options of ``fourws/RowTracking-v1``: :class:`RowTrackingConfig` with the v1 defaults.

    The effects of ``CropRowNav-v1`` that apply to following one row: the ``curved_row_v1``
    field (gaps, weeds, lighting), wheel-plant contact a failure, wheel slip and actuator
    lag and delay (no odometry: the task observes only the camera), a noisy geometric
    camera and photometric randomisation in image mode.
    """

    layout: str | os.PathLike = "curved_row_v1"
    photometric: bool = True
    contact_terminates: bool = True
    conditions: Conditions | None = field(default_factory=lambda: Conditions(odometry=None))
    camera_noise: CameraNoise | None = field(default_factory=CameraNoise)


def make_config(cls: type, config: Any = None, **kwargs: Any) -> Any:
    """Build a config of type ``cls`` from an instance and/or keyword overrides.

    Unknown keywords raise a ValueError that lists the valid ones, so a typo in
    ``gymnasium.make(..., **kwargs)`` is not silently ignored. ``reward``,
    ``conditions`` (and its models) and ``camera_noise`` may be dicts, which change the
    named entries of the default (or of ``config``'s).
    """
    valid = {f.name for f in fields(cls)}
    unknown = sorted(set(kwargs) - valid)
    if unknown:
        raise ValueError(f"unknown {cls.__name__} option(s) {unknown}; valid options: {sorted(valid)}")
    base = config if config is not None else cls()
    for name, value in list(kwargs.items()):
        if isinstance(value, dict):
            kwargs[name] = _nested(f"{cls.__name__}.{name}", getattr(base, name), value)
    if config is None:
        return cls(**kwargs)
    if not isinstance(config, cls):
        raise ValueError(f"config must be a {cls.__name__}, got {type(config).__name__}")
    return dataclasses.replace(cast(Any, config), **kwargs)  # (config: an instance of the dataclass cls)
