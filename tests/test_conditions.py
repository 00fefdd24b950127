"""Field conditions (fourws.sim.conditions) and their hooks in fourws.sim.world, against hand-derived truth."""

import math

import numpy as np
import pytest

from fourws.sim.conditions import ActuatorModel, Conditions, OdometryModel, SlipModel, lag_target
from fourws.sim.field import load_layout, sample_field
from fourws.sim.kinematics import SteeringMode, body_twist
from fourws.sim.robot import RobotConfig
from fourws.sim.validation import ConfigError
from fourws.sim.world import World

SYM, ZT, LAT = int(SteeringMode.SYMMETRIC), int(SteeringMode.ZERO_TURN), int(SteeringMode.LATERAL)
INSTANT = RobotConfig(steer_rate=math.inf)
DT = 0.2


@pytest.fixture(scope="module")
def field():
    return sample_field(load_layout("potato"), np.random.default_rng(3))


def far_pose(field, dx=0.0, psi=0.0):
    xmin, ymin, _, _ = field.bounds
    return np.array([xmin - 5.0 + dx, ymin - 5.0, psi])


def fixed_slip(s=0.0, beta=0.0):
    return SlipModel(slip_ratio=(s, s), sideslip=(beta, beta))


def no_noise():
    return OdometryModel(scale_bias=(0.0, 0.0, 0.0), scale_noise=(0.0, 0.0, 0.0), additive_noise=(0.0, 0.0, 0.0))


def drive(world, field, commands, seed=0, poses=None):
    """Place every robot (Generators seed + i), then step through ``commands`` [(mode, twist)]."""
    for i in range(world.n):
        world.place(i, field, far_pose(field, 3.0 * i) if poses is None else poses[i],
                    rng=np.random.default_rng(seed + i))
    out = []
    for mode, twist in commands:
        world.step(mode, twist)
        out.append((world.pose.copy(), world.steer.copy(), world.estimated_pose.copy()))
    return out


def mixed_commands(n, steps=40, seed=5):
    rng = np.random.default_rng(seed)
    cmds = []
    for k in range(steps):
        mode = np.full(n, (SYM, ZT, LAT)[(k // 12) % 3])
        cmds.append((mode, body_twist(0.3, rng.uniform(-0.4, 0.4, n), mode, RobotConfig().geometry)))
    return cmds


# --- parameters ---------------------------------------------------------------------------


@pytest.mark.parametrize("make", [
    lambda: SlipModel(slip_ratio=(0.1, 1.0)),
    lambda: SlipModel(slip_ratio=(0.3, 0.1)),
    lambda: SlipModel(sideslip=(-2.0, 0.0)),
    lambda: SlipModel(slip_ratio=0.1),
    lambda: ActuatorModel(steer_time_constant=(-0.1, 0.2)),
    lambda: ActuatorModel(delay_steps=-1),
    lambda: ActuatorModel(delay_steps=1.5),
    lambda: OdometryModel(scale_noise=(0.1, -0.1, 0.0)),
    lambda: OdometryModel(additive_noise=(0.1, 0.1)),
    lambda: Conditions(slip=ActuatorModel()),
])
def test_invalid_parameters_are_refused(make):
    with pytest.raises(ConfigError):
        make()


def test_place_needs_a_generator_and_world_refuses_other_conditions(field):
    world = World(INSTANT, DT, 1, conditions=Conditions())
    with pytest.raises(ConfigError, match="rng"):
        world.place(0, field, far_pose(field))
    with pytest.raises(ConfigError):
        World(INSTANT, DT, 1, conditions="mud")


# --- everything off, or zero ---------------------------------------------------------------


@pytest.mark.parametrize("conditions", [
    Conditions.off(),
    Conditions(slip=SlipModel(enabled=False), actuators=ActuatorModel(enabled=False),
               odometry=OdometryModel(enabled=False)),
])
def test_conditions_off_is_the_plain_world_bit_for_bit(field, conditions):
    cmds = mixed_commands(3)
    plain = World(RobotConfig(), DT, 3)
    off = World(RobotConfig(), DT, 3, conditions=conditions)
    assert off.condition_state is None
    for i in range(3):
        plain.place(i, field, far_pose(field, 3.0 * i))
    got = drive(off, field, cmds)
    for (mode, twist), (pose, steer, est) in zip(cmds, got):
        plain.step(mode, twist)
        assert plain.pose.tobytes() == pose.tobytes() and plain.steer.tobytes() == steer.tobytes()
        assert est.tobytes() == pose.tobytes()


def test_zero_slip_zero_lag_no_delay_reproduce_the_no_slip_world_exactly(field):
    cmds = mixed_commands(3)
    plain = World(RobotConfig(), DT, 3)
    zero = World(RobotConfig(), DT, 3, conditions=Conditions(
        slip=fixed_slip(0.0, 0.0), actuators=ActuatorModel(steer_time_constant=(0.0, 0.0), delay_steps=0),
        odometry=no_noise()))
    for i in range(3):
        plain.place(i, field, far_pose(field, 3.0 * i))
    got = drive(zero, field, cmds)
    for (mode, twist), (pose, steer, est) in zip(cmds, got):
        plain.step(mode, twist)
        np.testing.assert_array_equal(pose, plain.pose)
        np.testing.assert_array_equal(steer, plain.steer)
        np.testing.assert_array_equal(est, plain.pose)  # odometry without noise: the true pose


# --- slip ----------------------------------------------------------------------------------


@pytest.mark.parametrize("s", [0.05, 0.2, 0.5])
def test_longitudinal_slip_scales_a_straight_drive_by_one_minus_s(field, s):
    mode = np.array([SYM])
    twist = body_twist(0.3, 0.0, mode, INSTANT.geometry)
    world = World(INSTANT, DT, 1, conditions=Conditions(slip=fixed_slip(s), actuators=None, odometry=None))
    start = far_pose(field)
    drive(world, field, [(mode, twist)] * 10, poses=[start])
    # 10 steps of 0.2 s at 0.3 m/s without slip: 0.6 m along +x.
    np.testing.assert_allclose(world.pose[0], start + [(1.0 - s) * 0.6, 0.0, 0.0], rtol=0, atol=1e-12)
    assert world.distance[0] == pytest.approx((1.0 - s) * 0.6, rel=1e-12)
    np.testing.assert_allclose(world.twist[0], [(1.0 - s) * 0.3, 0.0, 0.0], atol=1e-15)


@pytest.mark.parametrize("beta_deg", [-5.0, 3.0, 10.0])
def test_sideslip_on_all_wheels_turns_the_velocity_by_beta(field, beta_deg):
    # Every contact velocity is (v cos b, v sin b): their least-squares rigid motion is that
    # translation, with no rotation (the moments cancel over the symmetric wheel layout).
    beta = math.radians(beta_deg)
    mode = np.array([SYM])
    twist = body_twist(0.3, 0.0, mode, INSTANT.geometry)
    world = World(INSTANT, DT, 1, conditions=Conditions(slip=fixed_slip(0.0, beta), actuators=None, odometry=None))
    start = far_pose(field, psi=0.4)
    drive(world, field, [(mode, twist)] * 10, poses=[start])
    np.testing.assert_allclose(world.twist[0], [0.3 * math.cos(beta), 0.3 * math.sin(beta), 0.0], atol=1e-15)
    travel = 0.6 * np.array([math.cos(0.4 + beta), math.sin(0.4 + beta)])
    np.testing.assert_allclose(world.pose[0], [*(start[:2] + travel), 0.4], atol=1e-12)


def test_sideslip_per_axle_and_slip_per_wheel_are_drawn_in_range():
    world = World(INSTANT, DT, 50, conditions=Conditions())
    for i in range(50):
        world.sample_conditions(i, np.random.default_rng(i))
    c = world.condition_state
    assert np.all((c.slip_ratio >= 0.0) & (c.slip_ratio <= 0.2))
    assert np.all(np.abs(c.sideslip) <= math.radians(3.0))
    np.testing.assert_array_equal(c.sideslip[:, 0], c.sideslip[:, 1])  # front axle
    np.testing.assert_array_equal(c.sideslip[:, 2], c.sideslip[:, 3])  # rear axle
    assert np.all((c.steer_tau >= 0.1) & (c.steer_tau <= 0.3))
    assert len(np.unique(c.slip_ratio)) == 200  # per wheel, per robot


# --- actuators -----------------------------------------------------------------------------


def test_steering_lag_follows_one_minus_exp_within_the_rate_limit(field):
    # Lateral movement commands 90 deg on every joint. Rate pi rad/s, dt 0.2 s: at most
    # 0.628 rad a step; with tau = 1 s the first lag step is (pi/2)(1 - e^-0.2) = 0.285 rad,
    # within the rate, so theta_k = (pi/2)(1 - exp(-k dt / tau)) for every step k.
    tau = 1.0
    robot = RobotConfig()
    world = World(robot, DT, 1, conditions=Conditions(
        slip=None, actuators=ActuatorModel(steer_time_constant=(tau, tau), delay_steps=0), odometry=None))
    mode = np.array([LAT])
    twist = body_twist(0.0, 2.0, mode, robot.geometry)
    got = drive(world, field, [(mode, twist)] * 15)
    for k, (_, steer, _) in enumerate(got, start=1):
        np.testing.assert_allclose(steer[0], math.pi / 2 * (1.0 - math.exp(-k * DT / tau)), rtol=0, atol=1e-12)


def test_steering_lag_is_capped_by_the_rate_limit(field):
    # tau = 0.1 s: the lag would move (pi/2)(1 - e^-2) = 1.358 rad in the first step, but
    # the rate limit (1 rad/s, 0.2 rad a step) holds each step to 0.2 rad until the lag's
    # own step (pi/2 - theta)(1 - e^-2) falls below it.
    tau, rate = 0.1, 1.0
    robot = RobotConfig(steer_rate=rate)
    world = World(robot, DT, 1, conditions=Conditions(
        slip=None, actuators=ActuatorModel(steer_time_constant=(tau, tau), delay_steps=0), odometry=None))
    mode = np.array([LAT])
    got = drive(world, field, [(mode, body_twist(0.0, 2.0, mode, robot.geometry))] * 12)
    theta, a = 0.0, 1.0 - math.exp(-DT / tau)
    for _, steer, _ in got:
        theta += min((math.pi / 2 - theta) * a, rate * DT)
        np.testing.assert_allclose(steer[0], theta, rtol=0, atol=1e-12)
    assert got[0][1][0, 0] == pytest.approx(0.2, abs=1e-15)


def test_lag_target_without_lag_is_the_clipped_target():
    steer = np.array([[0.1, -0.2, 0.3, 0.0]])
    target = np.array([[0.5, -2.0, 0.3, 1.0]])
    np.testing.assert_array_equal(lag_target(steer, target, np.ones((1, 1)), 1.5), np.clip(target, -1.5, 1.5))


def test_one_step_delay_shifts_the_command_by_one_step(field):
    cmds = mixed_commands(2, steps=30)
    delayed = World(RobotConfig(), DT, 2, conditions=Conditions(
        slip=None, actuators=ActuatorModel(steer_time_constant=(0.0, 0.0), delay_steps=1), odometry=None))
    plain = World(RobotConfig(), DT, 2)
    for i in range(2):
        plain.place(i, field, far_pose(field, 3.0 * i))
    got = drive(delayed, field, cmds)
    # The first step acts on the pending still command: nothing moves.
    np.testing.assert_array_equal(got[0][0], plain.pose)
    np.testing.assert_array_equal(got[0][1], plain.steer)
    for (mode, twist), (pose, steer, _) in zip(cmds[:-1], got[1:]):
        plain.step(mode, twist)
        np.testing.assert_array_equal(pose, plain.pose)
        np.testing.assert_array_equal(steer, plain.steer)


# --- odometry ------------------------------------------------------------------------------


def test_odometry_without_noise_equals_the_true_pose_under_slip_and_lag(field):
    world = World(RobotConfig(), DT, 3, conditions=Conditions(odometry=no_noise()))
    for pose, _, est in drive(world, field, mixed_commands(3)):
        np.testing.assert_array_equal(est, pose)


def test_noisy_odometry_is_seeded_and_drifts_more_with_distance(field):
    n, steps = 200, 150
    mode = np.full(n, SYM)
    twist = body_twist(0.3, 0.0, mode, INSTANT.geometry)
    runs = []
    for _ in range(2):
        world = World(INSTANT, DT, n, conditions=Conditions(slip=None, actuators=None))
        runs.append(drive(world, field, [(mode, twist)] * steps, seed=100))
    for (p1, _, e1), (p2, _, e2) in zip(*runs):
        assert e1.tobytes() == e2.tobytes() and p1.tobytes() == p2.tobytes()
    err = [np.sqrt(np.mean(np.sum((e[:, :2] - p[:, :2]) ** 2, axis=1))) for p, _, e in runs[0]]
    assert 0.0 < err[9] < err[49] < err[149]
    # The true poses are unaffected by the estimate.
    np.testing.assert_allclose(runs[0][-1][0][:, 0] - runs[0][0][0][:, 0], 0.3 * DT * (steps - 1), atol=1e-9)
    # A different seed gives a different estimate.
    other = World(INSTANT, DT, n, conditions=Conditions(slip=None, actuators=None))
    assert drive(other, field, [(mode, twist)] * 3, seed=7)[-1][2].tobytes() != runs[0][2][2].tobytes()


def _rows_along(theta, origin, spacing=0.75):
    """Two parallel row segments along ``theta`` through ``origin`` and ``spacing`` to its
    left, plus a zero-length padding segment; (1, 3, 2) starts and ends."""
    t, nrm = np.array([math.cos(theta), math.sin(theta)]), np.array([-math.sin(theta), math.cos(theta)])
    start = np.stack([origin - 5 * t, origin + spacing * nrm - 5 * t, np.full(2, 1e6)])[None]
    end = np.stack([origin + 5 * t, origin + spacing * nrm + 5 * t, np.full(2, 1e6)])[None]
    return start, end, t, nrm


def _body(pose, world_offset):
    """A world-axes offset from the robot, in the body frame of ``pose``."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    return np.array([c * world_offset[0] + s * world_offset[1], -s * world_offset[0] + c * world_offset[1]])


def test_anchor_moves_the_estimate_across_the_nearest_row_only(field):
    world = World(INSTANT, DT, 2, conditions=Conditions(slip=None, actuators=None))
    drive(world, field, [(np.full(2, SYM), body_twist(0.3, 0.1, np.full(2, SYM), INSTANT.geometry))] * 20)
    c = world.condition_state
    before = c.estimated_pose.copy()
    theta = math.radians(30.0)
    origin = before[1, :2] + np.array([-math.sin(theta), math.cos(theta)]) * 0.1  # row one: 0.1 m left
    start, end, t, nrm = _rows_along(theta, origin)
    # One camera sees a row point 0.3 m ahead of and 0.25 m right of the robot (world axes
    # along the row): in truth 0.25 m left of a row, while the estimate says 0.1 m right of
    # row one, the nearest. A gain of 0.5 removes half of that 0.35 m error.
    seen_offset = 0.3 * t - 0.25 * nrm
    body = _body(before[1], seen_offset)[None, None]
    c.anchor(np.array([1]), body, np.array([[True]]), start, end, gain=(0.5, 1.0))
    after = world.estimated_pose
    # The seen point was 0.35 m right of row one; now 0.175 m, and the estimate is 0.075 m
    # left of it (half way to the true 0.25 m).
    assert (after[1, :2] + seen_offset - origin) @ nrm == pytest.approx(-0.175, abs=1e-12)
    assert (after[1, :2] - origin) @ nrm == pytest.approx(0.075, abs=1e-12)
    assert (after[1, :2] - origin) @ t == pytest.approx((before[1, :2] - origin) @ t, abs=1e-12)
    assert after[1, 2] == before[1, 2]  # one point says nothing about the heading
    np.testing.assert_array_equal(after[0], before[0])


def test_anchor_gate_rejects_sightings_farther_from_a_row_than_the_gate(field):
    # The sighting of the test above is 0.35 m right of row one: a 0.3 m gate rejects it
    # and leaves the estimate as it was; a 0.4 m gate applies it exactly as no gate does.
    theta = math.radians(30.0)
    results = {}
    for gate in (0.3, 0.4, math.inf):
        world = World(INSTANT, DT, 2, conditions=Conditions(slip=None, actuators=None))
        drive(world, field, [(np.full(2, SYM), body_twist(0.3, 0.1, np.full(2, SYM), INSTANT.geometry))] * 20)
        c = world.condition_state
        before = c.estimated_pose.copy()
        origin = before[1, :2] + np.array([-math.sin(theta), math.cos(theta)]) * 0.1
        start, end, t, nrm = _rows_along(theta, origin)
        body = _body(before[1], 0.3 * t - 0.25 * nrm)[None, None]
        used = c.anchor(np.array([1]), body, np.array([[True]]), start, end, gain=(0.5, 1.0), gate=gate)
        results[gate] = (used, before, c.estimated_pose.copy())
    used, before, after = results[0.3]
    assert not used.any()
    np.testing.assert_array_equal(after, before)
    assert results[0.4][0].all()
    np.testing.assert_array_equal(results[0.4][2], results[math.inf][2])
    assert not np.array_equal(results[0.4][2], results[0.4][1])


def test_anchor_with_front_and_rear_points_fixes_the_heading_too(field):
    world = World(INSTANT, DT, 1, conditions=Conditions(slip=None, actuators=None))
    world.place(0, field, np.array([1.0, 2.0, 0.25]), rng=np.random.default_rng(0))
    c = world.condition_state
    theta = 0.25  # the rows' direction; the robot straddles row one, aligned with it
    truth = np.array([1.0, 2.0, theta])
    start, end, t, nrm = _rows_along(theta, truth[:2])
    # The cameras see row one 1.0 m ahead and 1.0 m behind along the true heading.
    ahead = np.array([math.cos(truth[2]), math.sin(truth[2])])
    bodies = np.stack([_body(truth, 1.0 * ahead), _body(truth, -1.0 * ahead)])
    for p in (ahead, -ahead):  # both points lie on row one in truth
        assert (truth[:2] + p - start[0, 0]) @ nrm == pytest.approx(0.0, abs=1e-12)
    # The estimate is 4 cm off across the rows and 0.03 rad off in heading.
    c.estimated_pose[0] = truth + np.array([*(0.04 * nrm), 0.03])
    c.anchor(np.array([0]), bodies[None], np.array([[True, True]]), start, end)
    est = c.estimated_pose[0]
    assert est[2] == pytest.approx(truth[2], abs=1e-3)
    assert (est[:2] - truth[:2]) @ nrm == pytest.approx(0.0, abs=2e-3)


# --- batching ------------------------------------------------------------------------------


@pytest.mark.parametrize("n", [5, 40])  # 40 takes the column path of the forward kinematics
def test_robot_i_of_a_batch_equals_a_world_of_one(field, n):
    cmds = mixed_commands(n, steps=30)
    batch = World(RobotConfig(), DT, n, conditions=Conditions())
    got = drive(batch, field, cmds, seed=20)
    for i in (0, n // 2, n - 1):
        single = World(RobotConfig(), DT, 1, conditions=Conditions())
        single.place(0, field, far_pose(field, 3.0 * i), rng=np.random.default_rng(20 + i))
        for (mode, twist), (pose, steer, est) in zip(cmds, got):
            single.step(mode[i:i + 1], twist[i:i + 1])
            assert single.pose[0].tobytes() == pose[i].tobytes()
            assert single.steer[0].tobytes() == steer[i].tobytes()
            assert single.estimated_pose[0].tobytes() == est[i].tobytes()
