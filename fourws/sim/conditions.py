"""Field conditions: wheel-soil slip, steering-actuator lag and delay, drifting odometry.

Three physical effects the ``-v0`` world leaves out, each a frozen, validated parameter
dataclass (SI units) that can be switched off (``None`` in :class:`Conditions`, or
``enabled=False``), and one batched state, :class:`ConditionState`, that
:class:`fourws.sim.world.World` owns when it is built with ``conditions=``:

* :class:`SlipModel`, an extended kinematic model with sliding in the spirit of Lenain,
  Thuilot, Cariou & Martinet (ICRA 2006) and Wang & Low (IROS 2006). Each wheel has a
  longitudinal slip ratio ``s`` (its contact point rolls at ``(1 - s) R omega``) and a
  side-slip angle ``beta`` (the contact velocity is turned by ``beta`` from the wheel's
  rolling direction). The body twist is the least-squares rigid motion of the slipped
  contact velocities (:func:`slipped_wheel_states`, then the forward kinematics).
* :class:`ActuatorModel`: a delay of whole control steps on the wheel command (the
  command of step t acts at step t + 1), then steering joints that follow the delayed
  target as a first-order lag of time constant ``tau`` under the existing rate and
  joint limits (:func:`lag_target`).
* :class:`OdometryModel`: an estimated pose integrated from the measured twist, the
  realised twist with a per-episode scale bias and per-step multiplicative and additive
  Gaussian noise, and :meth:`ConditionState.anchor`, which re-anchors its component
  across the rows to a row point a crop-row camera sees.

Per-robot, per-episode parameters are drawn by :meth:`ConditionState.sample` from a
Generator the caller passes (never global randomness); each robot also gets its own
noise stream spawned from that Generator, so robot i of a batch equals a world of one
robot bit for bit. Defaults and their sources are in docs/conditions.md.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from fourws.sim.robot import integrate_pose
from fourws.sim.validation import ConfigError, check_bool, check_int, check_real

__all__ = [
    "ActuatorModel",
    "ConditionState",
    "Conditions",
    "NoiseStreams",
    "OdometryModel",
    "SlipModel",
    "lag_target",
    "slipped_wheel_states",
]

# Steps of odometry noise drawn at once per robot (amortises the per-robot Generators).
_NOISE_BLOCK = 256


def _check_range(name: str, value: object, *, low: float, high: float, high_open: bool = False,
                 unit: str = "") -> tuple[float, float]:
    if not isinstance(value, tuple) or len(value) != 2:
        raise ConfigError(f"{name} must be a (low, high) tuple{unit}, got {value!r}")
    lo = check_real(f"{name}[0]", value[0], low=low, high=high, high_open=high_open)
    hi = check_real(f"{name}[1]", value[1], low=low, high=high, high_open=high_open)
    if lo > hi:
        raise ConfigError(f"{name} must have low <= high, got {value!r}")
    return lo, hi


def _check_triple(name: str, value: object) -> None:
    if not isinstance(value, tuple) or len(value) != 3:
        raise ConfigError(f"{name} must be a (v_x, v_y, omega) tuple, got {value!r}")
    for k, v in enumerate(value):
        check_real(f"{name}[{k}]", v, low=0.0)


@dataclass(frozen=True)
class SlipModel:
    """Wheel-soil slip: per-wheel slip ratio and per-axle (or per-wheel) side-slip angle.

    Drawn once per episode and robot, uniformly in the given ranges (``low == high``
    fixes the value). Sources and the reasoning behind the defaults: docs/conditions.md.

    Attributes:
        enabled: False switches slip off (the no-slip world).
        slip_ratio: (low, high) longitudinal slip ratio ``s`` of each wheel, in [0, 1):
            the contact point rolls at ``(1 - s) R omega``. Default (0.05, 0.15).
        sideslip: (low, high) side-slip angle ``beta``, rad, within (-pi/2, pi/2): the
            contact velocity is the rolling velocity turned by ``beta`` (counter-clockwise
            positive). Default +-2 deg.
        per_axle: one side-slip angle per axle (front wheels 1, 2 share one, rear wheels
            3, 4 another), as in the extended kinematic model; False draws one per wheel.
    """

    enabled: bool = True
    slip_ratio: tuple[float, float] = (0.05, 0.15)
    sideslip: tuple[float, float] = (-math.radians(2.0), math.radians(2.0))
    per_axle: bool = True

    def __post_init__(self) -> None:
        check_bool("SlipModel.enabled", self.enabled)
        _check_range("SlipModel.slip_ratio", self.slip_ratio, low=0.0, high=1.0, high_open=True)
        _check_range("SlipModel.sideslip", self.sideslip, low=-math.pi / 2, high=math.pi / 2, unit=", rad")
        if abs(self.sideslip[0]) >= math.pi / 2 or abs(self.sideslip[1]) >= math.pi / 2:
            raise ConfigError(f"SlipModel.sideslip must lie within (-pi/2, pi/2), got {self.sideslip!r}")
        check_bool("SlipModel.per_axle", self.per_axle)


@dataclass(frozen=True)
class ActuatorModel:
    """Steering-joint lag and wheel-command delay.

    Attributes:
        enabled: False switches both effects off.
        steer_time_constant: (low, high) first-order time constant ``tau`` of the
            steering joints, s, drawn per episode and robot (all four joints share it);
            0 means no lag. Default (0.15, 0.3) s.
        delay_steps: whole control steps between a wheel command (angles and speeds)
            and its action; 1 (default): the command of step t acts at step t + 1.
    """

    enabled: bool = True
    steer_time_constant: tuple[float, float] = (0.15, 0.3)
    delay_steps: int = 1

    def __post_init__(self) -> None:
        check_bool("ActuatorModel.enabled", self.enabled)
        _check_range("ActuatorModel.steer_time_constant", self.steer_time_constant, low=0.0, high=60.0,
                     unit=", s")
        check_int("ActuatorModel.delay_steps", self.delay_steps, low=0, high=50)


@dataclass(frozen=True)
class OdometryModel:
    """Odometry with drift: the measured twist is the realised twist with errors.

    Per component k of the twist (v_x, v_y, omega) and step:
    ``measured_k = twist_k (1 + b_k + m_k e1) + a_k e2`` with ``e1, e2 ~ N(0, 1)`` drawn
    every step and the scale bias ``b_k ~ N(0, bias_k^2)`` drawn once per episode.

    Attributes:
        enabled: False: the estimated pose is the true pose.
        scale_bias: (v_x, v_y, omega) standard deviations of the per-episode scale bias,
            fractions. Default (0.05, 0.05, 0.03).
        scale_noise: (v_x, v_y, omega) standard deviations of the per-step multiplicative
            noise, fractions. Default (0.05, 0.05, 0.05).
        additive_noise: (v_x, v_y, omega) standard deviations of the per-step additive
            noise, m/s, m/s, rad/s. Default (0.002, 0.002, 0.005).
    """

    enabled: bool = True
    scale_bias: tuple[float, float, float] = (0.05, 0.05, 0.03)
    scale_noise: tuple[float, float, float] = (0.05, 0.05, 0.05)
    additive_noise: tuple[float, float, float] = (0.002, 0.002, 0.005)

    def __post_init__(self) -> None:
        check_bool("OdometryModel.enabled", self.enabled)
        for name in ("scale_bias", "scale_noise", "additive_noise"):
            _check_triple(f"OdometryModel.{name}", getattr(self, name))


@dataclass(frozen=True)
class Conditions:
    """The field conditions of a world; each model ``None`` (or ``enabled=False``) is off.

    ``Conditions()`` has every model on with its defaults; :meth:`off` has none, and a
    world built with it behaves bit for bit as one built without conditions.
    """

    slip: SlipModel | None = field(default_factory=SlipModel)
    actuators: ActuatorModel | None = field(default_factory=ActuatorModel)
    odometry: OdometryModel | None = field(default_factory=OdometryModel)

    def __post_init__(self) -> None:
        for name, cls in (("slip", SlipModel), ("actuators", ActuatorModel), ("odometry", OdometryModel)):
            value = getattr(self, name)
            if value is not None and not isinstance(value, cls):
                raise ConfigError(f"Conditions.{name} must be a {cls.__name__} or None, got {type(value).__name__}")

    @classmethod
    def off(cls) -> Conditions:
        """Every model off."""
        return cls(slip=None, actuators=None, odometry=None)

    def _active(self, name: str):
        model = getattr(self, name)
        return model if model is not None and model.enabled else None

    @property
    def any_active(self) -> bool:
        """Whether any model is switched on."""
        return any(self._active(n) is not None for n in ("slip", "actuators", "odometry"))


class NoiseStreams:
    """Per-robot streams of standard normal noise for N robots, drawn in blocks.

    Robot ``i``'s noise comes only from the Generator given to :meth:`seed` for it, so
    robot i of a batch gets the same numbers as a batch of one; drawing ``block`` steps
    at once amortises the per-robot Generators over steps.

    Args:
        n: number of robots.
        width: numbers per robot and step.
        what: what the noise is for (named in the error when a robot was never seeded).
        block: steps drawn at once per robot.
    """

    def __init__(self, n: int, width: int, what: str, block: int = _NOISE_BLOCK) -> None:
        self.width, self.what, self.block = width, what, block
        self._rngs: list[np.random.Generator | None] = [None] * n
        self._noise = np.zeros((n, block, width))
        self._index = np.full(n, block, dtype=np.int64)
        self._rows = np.arange(n)

    def seed(self, i: int, rng: np.random.Generator) -> None:
        """Robot ``i``'s noise comes from here on from ``rng`` (its block is refilled)."""
        self._rngs[i] = rng
        self._index[i] = self.block

    def draw(self, idx: np.ndarray | None = None) -> np.ndarray:
        """(N, width) standard normal numbers, the next step of every robot's stream, or
        (len(idx), width) of robots ``idx`` only (the others' streams do not advance)."""
        rows = self._rows if idx is None else np.asarray(idx)
        for i in rows[self._index[rows] >= self.block]:
            rng = self._rngs[i]
            if rng is None:
                raise ConfigError(f"robot {i}: {self.what} needs a noise Generator first")
            self._noise[i] = rng.standard_normal((self.block, self.width))
            self._index[i] = 0
        e = self._noise[rows, self._index[rows]]
        self._index[rows] += 1
        return e


def slipped_wheel_states(angles: np.ndarray, speeds: np.ndarray, slip_ratio: np.ndarray,
                         sideslip: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Effective (angle, speed) of slipping wheels, for the forward kinematics.

    A wheel at steering angle ``delta`` spinning at ``omega`` with slip ratio ``s`` and
    side-slip angle ``beta`` has the contact velocity
    ``(1 - s) R omega (cos(delta + beta), sin(delta + beta))``: the state
    ``(delta + beta, (1 - s) omega)`` of a wheel that does not slip. All arrays (N, 4).
    """
    return angles + sideslip, speeds * (1.0 - slip_ratio)


def lag_target(steer: np.ndarray, target: np.ndarray, alpha: np.ndarray, limit: float) -> np.ndarray:
    """Where a first-order steering lag would take the joints in one step.

    The joint obeys ``tau dtheta/dt = u - theta`` towards the target ``u`` (clipped to the
    joint limit); over a step ``dt`` with the target held, exactly
    ``theta + (u - theta) alpha``, ``alpha = 1 - exp(-dt / tau)``. ``alpha`` (N, 1) or
    (N, 4); where it is 1 (no lag) the target comes back unchanged. The rate limit is
    applied afterwards by :func:`fourws.sim.robot.steer_towards`.
    """
    u = np.clip(target, -limit, limit)
    return np.where(alpha >= 1.0, u, steer + (u - steer) * alpha)


class ConditionState:
    """Per-robot condition parameters and state for N robots (leading axis N).

    Built by :class:`fourws.sim.world.World`; attributes (read them):

    * ``slip_ratio``, ``sideslip`` (N, 4): this episode's slip per wheel (0 when off);
    * ``steer_tau`` (N,) s and ``steer_alpha`` (N, 1): the steering lag;
    * ``estimated_pose`` (N, 3): the odometry estimate (m, m, rad);
    * ``odometry_bias`` (N, 3): this episode's scale bias.
    """

    def __init__(self, conditions: Conditions, n: int, dt: float) -> None:
        if not isinstance(conditions, Conditions):
            raise ConfigError(f"conditions must be a fourws.sim.conditions.Conditions, got {type(conditions).__name__}")
        self.conditions = conditions
        self.n = n
        self.dt = dt
        self.slip: SlipModel | None = conditions._active("slip")
        self.actuators: ActuatorModel | None = conditions._active("actuators")
        self.odometry: OdometryModel | None = conditions._active("odometry")
        self.slip_ratio = np.zeros((n, 4))
        self.sideslip = np.zeros((n, 4))
        self.steer_tau = np.zeros(n)
        self.steer_alpha = np.ones((n, 1))
        self.delay = self.actuators.delay_steps if self.actuators is not None else 0
        # Pending wheel commands, oldest first: ``delay`` (N, 4) angle and speed arrays.
        self._pending_angles = [np.zeros((n, 4)) for _ in range(self.delay)]
        self._pending_speeds = [np.zeros((n, 4)) for _ in range(self.delay)]
        self.estimated_pose = np.zeros((n, 3))
        self.odometry_bias = np.zeros((n, 3))
        self._noise = NoiseStreams(n, 6, "odometry noise (World.place(..., rng=Generator))")
        if self.odometry is not None:
            self._scale_noise = np.array(self.odometry.scale_noise)
            self._additive_noise = np.array(self.odometry.additive_noise)
        self.sampled = np.zeros(n, dtype=bool)

    # --- per episode ----------------------------------------------------------------

    def sample(self, i: int, rng: np.random.Generator) -> None:
        """Draw robot ``i``'s parameters for a new episode from ``rng``.

        Draws, in this order and only for the active models: slip ratios (4), side-slip
        angles (2 per axle, or 4), the steering time constant (1), the odometry scale
        bias (3) and one integer that seeds the robot's own odometry noise stream.
        """
        if not isinstance(rng, np.random.Generator):
            raise ConfigError(f"rng must be a numpy.random.Generator, got {type(rng).__name__}")
        if self.slip is not None:
            self.slip_ratio[i] = rng.uniform(*self.slip.slip_ratio, size=4)
            if self.slip.per_axle:
                front, rear = rng.uniform(*self.slip.sideslip, size=2)
                self.sideslip[i] = (front, front, rear, rear)  # wheels 1, 2 front; 3, 4 rear
            else:
                self.sideslip[i] = rng.uniform(*self.slip.sideslip, size=4)
        if self.actuators is not None:
            tau = float(rng.uniform(*self.actuators.steer_time_constant))
            self.steer_tau[i] = tau
            self.steer_alpha[i] = 1.0 if tau == 0.0 else -math.expm1(-self.dt / tau)
        if self.odometry is not None:
            self.odometry_bias[i] = rng.normal(0.0, 1.0, size=3) * np.array(self.odometry.scale_bias)
            self._noise.seed(i, np.random.default_rng(int(rng.integers(2**63))))
        self.sampled[i] = True

    def reset(self, i: int, pose: np.ndarray) -> None:
        """Start robot ``i``'s episode at ``pose``: no pending commands, estimate = ``pose``."""
        for a, v in zip(self._pending_angles, self._pending_speeds):
            a[i] = 0.0
            v[i] = 0.0
        self.estimated_pose[i] = pose

    # --- per step ---------------------------------------------------------------------

    def delayed(self, angles: np.ndarray, speeds: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Queue this step's wheel command; return the one that acts now (``delay`` steps old)."""
        if self.delay == 0:
            return angles, speeds
        out_a, out_s = self._pending_angles.pop(0), self._pending_speeds.pop(0)
        # Copies: the caller may change its arrays after the step.
        self._pending_angles.append(np.array(angles, dtype=float))
        self._pending_speeds.append(np.array(speeds, dtype=float))
        return out_a, out_s

    def update_odometry(self, twist: np.ndarray, dt: float) -> None:
        """Integrate the measured twist of the realised ``twist`` (N, 3) into the estimate."""
        if self.odometry is None:
            return
        e = self._noise.draw()
        measured = twist * (1.0 + self.odometry_bias + self._scale_noise * e[:, :3]) + self._additive_noise * e[:, 3:]
        self.estimated_pose = integrate_pose(self.estimated_pose, measured, dt)

    # --- re-anchoring -----------------------------------------------------------------

    def anchor(self, idx: np.ndarray, body_points: np.ndarray, seen: np.ndarray, seg_start: np.ndarray,
               seg_end: np.ndarray, gain: tuple[float, float] = (1.0, 1.0),
               gate: float = math.inf) -> np.ndarray:
        """Re-anchor the estimates of robots ``idx`` to the row points their cameras see.

        A camera that detects a crop row sees a point of that row's centreline, at
        ``body_points[:, c]`` (k, C, 2), m, in the robot's body frame, where ``seen``
        (k, C) is True. The robot does not know which row it is: it takes the row
        segment nearest to where its estimated pose puts the point (``seg_start``,
        ``seg_end`` (k, M, 2), m: each robot's rows as segments; zero-length padding is
        ignored), and the point's signed distance from that segment is the estimate's
        error across the row. One point fixes that lateral error only; two points at
        different distances along the row (front and rear camera) also fix the
        heading: with residuals ``r_c`` at along-row lever arms ``l_c`` the estimate is
        off by ``e + l_c d`` with ``d = (r_0 - r_1) / (l_0 - l_1)`` its heading error.
        Progress along the rows is never corrected: points on a row say nothing about
        it. A point mistaken for the neighbouring row (an estimate off by more than
        half a row spacing) anchors the robot to the wrong row, as it would a real one.
        ``gain`` = (lateral, heading) in (0, 1]: the fraction of each error removed,
        a complementary filter that averages noisy sightings over about 1 / gain steps.
        ``gate`` (m): a sighting farther than this from the nearest row
        is rejected as a false reading (innovation gating); infinite accepts all.

        Returns the (k, C) sightings used (``seen`` after the gate).
        """
        est = self.estimated_pose
        k, n_cams = seen.shape
        c, s = np.cos(est[idx, 2])[:, None], np.sin(est[idx, 2])[:, None]
        bx, by = body_points[..., 0], body_points[..., 1]
        offset = np.stack((c * bx - s * by, s * bx + c * by), axis=-1)  # (k, C, 2) body point, world axes
        q = est[idx, None, :2] + offset
        d = seg_end[:, None] - seg_start[:, None]  # (k, 1, M, 2)
        length2 = (d * d).sum(-1)
        rel = q[:, :, None, :] - seg_start[:, None]  # (k, C, M, 2)
        t = np.clip((rel * d).sum(-1) / np.maximum(length2, 1e-18), 0.0, 1.0)
        gap = rel - t[..., None] * d
        dist2 = np.where(length2 > 0.0, (gap * gap).sum(-1), np.inf)
        best = np.argmin(dist2, axis=-1)  # (k, C)
        rows = np.arange(k)[:, None]
        direction = d[rows, 0, best] / np.sqrt(length2[rows, 0, best])[..., None]
        normal = np.stack((-direction[..., 1], direction[..., 0]), axis=-1)
        residual = (rel[rows, np.arange(n_cams), best] * normal).sum(-1)
        seen = seen & (np.abs(residual) <= gate)
        residual = np.where(seen, residual, 0.0)
        lever = (offset * direction).sum(-1)
        # Two sightings far enough apart along the row: lateral error and heading error.
        pair = (seen.sum(axis=1) >= 2) & (np.abs(lever[:, 0] - lever[:, -1]) > 0.2) if n_cams > 1 else \
            np.zeros(k, dtype=bool)
        spread = np.where(pair, lever[:, 0] - lever[:, -1], 1.0)
        heading_error = np.where(pair, (residual[:, 0] - residual[:, -1]) / spread, 0.0)
        count = np.maximum(seen.sum(axis=1), 1)
        lateral = np.where(pair, residual[:, 0] - lever[:, 0] * heading_error, residual.sum(axis=1) / count)
        first = np.argmax(seen, axis=1)
        shift_normal = normal[np.arange(k), first]
        est[idx, :2] -= (gain[0] * lateral)[:, None] * shift_normal
        est[idx, 2] = np.mod(est[idx, 2] - gain[1] * heading_error + math.pi, 2.0 * math.pi) - math.pi
        return seen
