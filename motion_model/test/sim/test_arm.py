"""Tests of the planar arm: kinematics, the PD loop, its limits, toss tracking, a full juggle."""

import math

from motion_model.sim.arm import (
    ArmParams, forward_kinematics, inverse_kinematics, jacobian, PlanarArm)
from motion_model.sim.errors import ParameterError, UnreachableError
from motion_model.sim.serial_arm import StreamAcceleration
from motion_model.sim.world import BallState, JugglingWorld, WorldParams
import numpy as np
from numpy.testing import assert_allclose
import pytest

LENGTHS = ArmParams().link_lengths


def workspace_grid(n=15):
    """Return points (n*n, 2) covering the juggling workspace x in [0.2, 0.7], z in +-0.35."""
    xs, zs = np.meshgrid(np.linspace(0.2, 0.7, n), np.linspace(-0.35, 0.35, n))
    return np.column_stack([xs.ravel(), zs.ravel()])


def minimum_jerk(p0, p1, duration, t):
    """Return position and velocity (2,) of a rest-to-rest minimum-jerk motion."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    s = min(max(t / duration, 0.0), 1.0)
    return (p0 + (p1 - p0) * (10 * s**3 - 15 * s**4 + 6 * s**5),
            (p1 - p0) * (30 * s**2 - 60 * s**3 + 30 * s**4) / duration)


# -- kinematics -------------------------------------------------------------------------------
@pytest.mark.parametrize('elbow', ['up', 'down'])
def test_ik_round_trip_over_the_workspace(elbow):
    for point in workspace_grid():
        q = inverse_kinematics(point, LENGTHS, elbow)
        assert_allclose(forward_kinematics(q, LENGTHS), point, atol=1e-9, rtol=0.0)
        assert (q[1] <= 0.0) if elbow == 'up' else (q[1] >= 0.0)


def test_elbow_up_puts_the_elbow_above_the_hand_line():
    point = np.array([0.5, 0.0])
    for elbow, sign in (('up', 1.0), ('down', -1.0)):
        q = inverse_kinematics(point, LENGTHS, elbow)
        elbow_point = LENGTHS[0] * np.array([math.cos(q[0]), math.sin(q[0])])
        assert sign * elbow_point[1] > 0.05


def test_workspace_is_well_inside_the_reach():
    arm = PlanarArm()
    for point in workspace_grid():
        q = arm.inverse_kinematics(point)
        # Far from both singularities (stretched: sin q2 = 0, folded: |q2| = pi).
        assert abs(math.sin(q[1])) > 0.3
        assert np.all(q > arm.params.joint_lower) and np.all(q < arm.params.joint_upper)


def test_unreachable_points_raise_clear_errors():
    with pytest.raises(UnreachableError, match=r'radius 1\.0000 m is outside the reach'):
        inverse_kinematics([1.0, 0.0], LENGTHS)
    with pytest.raises(UnreachableError, match='outside the reach'):
        inverse_kinematics([0.01, 0.0], LENGTHS)
    arm = PlanarArm(ArmParams(joint_lower=(-1.0, -3.0), joint_upper=(1.0, 3.0)))
    with pytest.raises(UnreachableError, match='outside the limits'):
        arm.inverse_kinematics([-0.5, 0.0])  # behind the shoulder: needs q1 near pi
    with pytest.raises(ParameterError, match="elbow: expected 'up' or 'down'"):
        inverse_kinematics([0.5, 0.0], LENGTHS, 'sideways')


def test_jacobian_matches_finite_differences():
    rng = np.random.default_rng(0)
    for q in rng.uniform(-2.5, 2.5, size=(20, 2)):
        numeric = np.empty((2, 2))
        for j in range(2):
            dq = np.zeros(2)
            dq[j] = 1e-6
            numeric[:, j] = (forward_kinematics(q + dq, LENGTHS)
                             - forward_kinematics(q - dq, LENGTHS)) / 2e-6
        assert_allclose(jacobian(q, LENGTHS), numeric, atol=1e-8)


def test_dynamics_match_energy_computed_link_by_link():
    arm = PlanarArm()
    p = arm.params
    (m1, m_rod), m_tip, (l1, l2) = p.link_masses, p.tip_mass, p.link_lengths

    def points(q):
        """Return the rod centres and the tip (3, 2) at q."""
        elbow = l1 * np.array([math.cos(q[0]), math.sin(q[0])])
        tip = forward_kinematics(q, LENGTHS)
        return np.array([elbow / 2, (elbow + tip) / 2, tip])

    def potential(q):
        return 9.81 * points(q)[:, 1] @ np.array([m1, m_rod, m_tip])

    rng = np.random.default_rng(0)
    for q, qd in zip(rng.uniform(-3.0, 3.0, size=(10, 2)), rng.normal(size=(10, 2))):
        m = arm.mass_matrix(q)
        assert_allclose(m, m.T)
        assert np.all(np.linalg.eigvalsh(m) > 0.0)
        # Kinetic energy: point velocities by differentiation, plus the rods' spin.
        v = (points(q + 1e-7 * qd) - points(q - 1e-7 * qd)) / 2e-7
        spin = m1 * l1**2 / 12 * qd[0] ** 2 + m_rod * l2**2 / 12 * (qd[0] + qd[1]) ** 2
        kinetic = 0.5 * (np.array([m1, m_rod, m_tip]) @ np.sum(v * v, axis=1) + spin)
        assert 0.5 * qd @ m @ qd == pytest.approx(kinetic, rel=1e-6)
        numeric = [(potential(q + d) - potential(q - d)) / 2e-6
                   for d in (np.array([1e-6, 0.0]), np.array([0.0, 1e-6]))]
        assert_allclose(arm.gravity_torque(q), numeric, atol=1e-6)


def test_inverse_dynamics_is_the_lagrangian_and_what_the_simulation_integrates():
    arm = PlanarArm(ArmParams(viscous_friction=(0.0, 0.0), actuator_time_constant_s=0.0))
    rng = np.random.default_rng(1)
    for q, qd, qdd in zip(rng.uniform(-3.0, 3.0, size=(10, 2)), rng.normal(size=(10, 2)),
                          rng.normal(size=(10, 2))):
        # Coriolis and centrifugal torques from the Lagrangian: dM/dt qd - d(qd'M qd / 2)/dq.
        eps = 1e-6
        m_dot = (arm.mass_matrix(q + eps * qd) - arm.mass_matrix(q - eps * qd)) / (2 * eps)
        grad = [(qd @ arm.mass_matrix(q + d) @ qd - qd @ arm.mass_matrix(q - d) @ qd)
                / (4 * eps) for d in (np.array([eps, 0.0]), np.array([0.0, eps]))]
        coriolis = m_dot @ qd - np.array(grad)
        expected = arm.mass_matrix(q) @ qdd + coriolis + arm.gravity_torque(q)
        torque = arm.inverse_dynamics(q, qd, qdd)
        assert_allclose(torque, expected, atol=1e-6)
        # The integrator's acceleration for that torque (no PD error, no lag) is qdd.
        arm._q, arm._qd = q.copy(), qd.copy()
        arm._substep(1e-9, q, qd, tuple(torque))
        assert_allclose(arm._qdd, qdd, atol=1e-5)


def _track_min_jerk(arm, q1, duration, with_acceleration=True):
    """Track a minimum-jerk joint move to q1 at 250 Hz; return the worst joint lag [rad]."""
    q0 = arm.joint_positions

    def reference(t):
        s = min(max(t / duration, 0.0), 1.0)
        shape = 10 * s**3 - 15 * s**4 + 6 * s**5
        rate = (30 * s**2 - 60 * s**3 + 30 * s**4) / duration
        accel = (60 * s - 180 * s**2 + 120 * s**3) / duration**2 if with_acceleration else 0.0
        return q0 + (q1 - q0) * shape, (q1 - q0) * rate, (q1 - q0) * accel

    worst, t, dt = 0.0, 0.0, 0.004
    while t < duration + 0.2:
        arm.track(dt, lambda s, t=t: reference(t + s))
        t += dt
        worst = max(worst, float(np.max(np.abs(arm.joint_positions - reference(t)[0]))))
        assert_allclose(arm.tracking_error, arm.setpoint - arm.ee_position)
        assert_allclose(arm.setpoint, forward_kinematics(reference(t)[0], LENGTHS))
    return worst


def test_track_follows_a_joint_trajectory_with_computed_torque_feedforward():
    arm = PlanarArm()
    q1 = arm.joint_positions + np.array([0.6, -0.8])
    worst = _track_min_jerk(arm, q1, 0.5)
    # Peak joint speeds 2.25 rad/s: the lag is mostly the integrator's 1 ms sub-step (2.3 mrad).
    assert worst < 3.2e-3, worst
    assert_allclose(arm.joint_positions, q1, atol=1e-4)
    assert not arm.setpoint_clamped
    # Without the acceleration term of the feed-forward the PD loop lags more.
    assert _track_min_jerk(PlanarArm(), q1, 0.5, with_acceleration=False) > 1.2 * worst
    # A reference beyond a joint limit is clamped into it, and said so.
    arm = PlanarArm(ArmParams(joint_upper=(math.pi, -2.0)))
    _track_min_jerk(arm, arm.joint_positions + np.array([0.0, 0.5]), 0.5)
    assert arm.setpoint_clamped and arm.joint_positions[1] <= -2.0 + 1e-9


# -- the PD loop ------------------------------------------------------------------------------
def test_arm_at_rest_stays_at_rest():
    arm = PlanarArm()
    start = arm.ee_position
    for _ in range(200):
        arm.step(0.005, start)
    assert_allclose(arm.ee_position, start, atol=1e-9)
    assert np.linalg.norm(arm.joint_velocities) < 1e-9


def test_converges_to_a_step_setpoint():
    arm = PlanarArm()
    target = np.array([0.35, 0.2])
    for _ in range(200):  # 1 s
        arm.step(0.005, target)
    assert np.linalg.norm(arm.tracking_error) < 1e-6
    assert np.linalg.norm(arm.joint_velocities) < 1e-4
    assert_allclose(arm.joint_positions, arm.inverse_kinematics(target), atol=1e-6)


def test_limits_are_respected_and_active_on_a_large_step():
    params = ArmParams(velocity_limits=(2.0, 2.0), torque_limits=(30.0, 15.0))
    arm = PlanarArm(params)
    peak_speed, peak_torque = np.zeros(2), np.zeros(2)
    for _ in range(300):
        arm.step(0.005, (0.25, 0.3))
        peak_speed = np.maximum(peak_speed, np.abs(arm.joint_velocities))
        peak_torque = np.maximum(peak_torque, np.abs(arm.joint_torques))
    assert np.all(peak_speed <= np.array(params.velocity_limits) + 1e-12)
    assert np.all(peak_torque <= np.array(params.torque_limits) + 1e-12)
    # The step is large enough that both limits were reached on the shoulder.
    assert peak_speed[0] == pytest.approx(2.0)
    assert peak_torque[0] == pytest.approx(30.0, rel=1e-3)
    assert np.linalg.norm(arm.tracking_error) < 1e-5


def test_joint_position_limits_stop_the_joint():
    arm = PlanarArm(ArmParams(joint_lower=(-0.5, -3.0), joint_upper=(1.5, 3.0)))
    for _ in range(200):
        arm.step(0.005, (0.2, 0.6))  # needs a shoulder angle of 2.03 rad
        assert arm.joint_positions[0] <= 1.5
    assert arm.setpoint_clamped
    assert arm.joint_positions[0] == pytest.approx(1.5, abs=1e-6)


def test_unreachable_setpoint_is_clamped_into_the_reach():
    arm = PlanarArm()
    for _ in range(300):
        arm.step(0.005, (2.0, 0.0))
    assert arm.setpoint_clamped
    assert np.linalg.norm(arm.ee_position) == pytest.approx(sum(LENGTHS) - 1e-3, abs=1e-5)
    assert_allclose(arm.tracking_error, [2.0 - arm.ee_position[0], -arm.ee_position[1]])
    arm.step(0.005, (0.5, 0.0))
    assert not arm.setpoint_clamped


def test_step_accepts_any_dt_and_rejects_bad_input():
    arm = PlanarArm()
    arm.step(0.0037, (0.45, 0.01))
    arm.step(0.25, (0.45, 0.02), (0.0, 0.0))
    assert arm.time == pytest.approx(0.2537)
    with pytest.raises(ParameterError, match='dt: expected a duration > 0'):
        arm.step(0.0, (0.45, 0.0))
    with pytest.raises(ParameterError, match='setpoint_xz: expected finite'):
        arm.step(0.005, (math.nan, 0.0))
    with pytest.raises(ParameterError, match='ArmParams.torque_limits'):
        ArmParams(torque_limits=(80.0, -1.0))


def track_circle(arm, rate_hz, use_velocity):
    """Follow a 1 Hz circle of radius 0.1 m for 2 s; return the error norms after 1 s [m]."""
    centre, radius, w = np.array([0.45, 0.0]), 0.1, 2 * math.pi
    arm.reset(centre + [radius, 0.0])
    errors = []
    n = int(2 * rate_hz)
    for k in range(1, n + 1):
        t = k / rate_hz
        point = centre + radius * np.array([math.cos(w * t), math.sin(w * t)])
        velocity = radius * w * np.array([-math.sin(w * t), math.cos(w * t)])
        arm.step(1.0 / rate_hz, point, velocity if use_velocity else None)
        if k > n // 2:
            errors.append(np.linalg.norm(arm.tracking_error))
    return np.array(errors)


@pytest.mark.parametrize('rate_hz, use_velocity', [(200.0, True), (200.0, False),
                                                   (1000.0, True), (50.0, True)])
def test_tracks_a_1hz_circle_with_bounded_error(rate_hz, use_velocity):
    errors = track_circle(PlanarArm(), rate_hz, use_velocity)
    # 0.63 m/s along the circle: a real but small lag.
    assert errors.max() < 2e-3
    assert errors.mean() > 1e-4


def test_softer_gains_track_worse():
    stiff = track_circle(PlanarArm(), 200.0, True).max()
    soft = track_circle(PlanarArm(ArmParams(bandwidth_hz=4.0)), 200.0, True).max()
    assert soft > 3 * stiff


# -- tossing and juggling ---------------------------------------------------------------------
TOSS_START, TOSS_END, TOSS_DURATION = np.array([0.50, -0.15]), np.array([0.47, 0.15]), 0.22


def test_tracks_a_juggling_toss_with_millimetre_lag():
    arm = PlanarArm()
    arm.reset(TOSS_START)
    rate = 200.0
    errors, speeds = [], []
    for k in range(1, int(0.4 * rate)):
        point, velocity = minimum_jerk(TOSS_START, TOSS_END, TOSS_DURATION, k / rate)
        arm.step(1.0 / rate, point, velocity)
        errors.append(np.linalg.norm(arm.tracking_error))
        speeds.append(np.linalg.norm(velocity))
        assert np.all(np.abs(arm.joint_velocities) <= arm.params.velocity_limits)
    assert max(speeds) > 2.4  # a real toss speed
    assert 1e-3 < max(errors) < 1e-2  # a few millimetres of lag: real, not fatal
    assert errors[-1] < 1e-3  # settled at the end


def _toss_velocity_error(acceleration):
    """Follow the toss as a 200 Hz pose and twist stream; return the worst hand speed error.

    `acceleration`: a StreamAcceleration fed the stream's stamped velocities for the
    feed-forward, or None (velocity feed-forward only).
    """
    arm = PlanarArm()
    arm.reset(TOSS_START)
    rate = 200.0
    worst = 0.0
    for k in range(1, int(0.4 * rate)):
        point, velocity = minimum_jerk(TOSS_START, TOSS_END, TOSS_DURATION, k / rate)
        if acceleration is not None:
            acceleration.update(k / rate, velocity)
        arm.step(1.0 / rate, point, velocity,
                 None if acceleration is None else acceleration.acceleration)
        worst = max(worst, float(np.linalg.norm(arm.ee_velocity - velocity)))
    return worst


def test_a_toss_stream_with_its_acceleration_fed_forward_keeps_the_hand_speed():
    # Without it the PD loop lags while the hand speeds up and overshoots the speed while it
    # slows down (by about the jerk over the loop's squared bandwidth): at a release, the
    # ball would leave too fast (the demo's stream mode: +8.7 % on the planned speed).
    without = _toss_velocity_error(None)
    assert without > 0.12, without
    # The acceleration from successive velocities by their stamps, raw or low-passed.
    for time_constant in (0.0, 0.005):
        with_it = _toss_velocity_error(StreamAcceleration(time_constant, 0.05, size=2))
        assert with_it < 0.5 * without, (time_constant, with_it, without)


def test_stream_acceleration_differences_velocities_by_their_stamps():
    raw = StreamAcceleration(0.0, 0.05, size=2)
    assert_allclose(raw.acceleration, [0.0, 0.0])
    for k in range(5):
        raw.update(1.0 + 0.005 * k, [0.0, 2.0 + 0.05 * k])     # 10 m/s^2 up
    assert_allclose(raw.acceleration, [0.0, 10.0], atol=1e-9)
    raw.update(1.02, [0.0, 99.0])       # a stamp seen before: ignored
    assert_allclose(raw.acceleration, [0.0, 10.0], atol=1e-9)
    # The low-pass converges to a steady acceleration, and lags a change.
    smooth = StreamAcceleration(0.005, 0.05, size=2)
    smooth.update(1.0, [0.0, 0.0])
    smooth.update(1.005, [0.05, 0.0])
    assert 0.0 < smooth.acceleration[0] < 10.0
    for k in range(2, 40):
        smooth.update(1.0 + 0.005 * k, [0.05 * k, 0.0])
    assert_allclose(smooth.acceleration, [10.0, 0.0], atol=1e-6)
    # A gap longer than max_gap_s (or a stamp back in time) starts afresh at zero.
    smooth.update(1.3, [5.0, 0.0])
    assert_allclose(smooth.acceleration, [0.0, 0.0])
    smooth.update(1.305, [5.05, 0.0])
    assert smooth.acceleration[0] > 0.0
    smooth.update(1.2, [0.0, 0.0])
    assert_allclose(smooth.acceleration, [0.0, 0.0])
    with pytest.raises(ParameterError, match='time_constant_s'):
        StreamAcceleration(-1.0, 0.05, size=2)


def test_arm_in_the_loop_tosses_and_catches():
    """Twice: the arm tosses (released on its acceleration), reaches, catches and returns."""
    arm = PlanarArm()
    arm.reset(TOSS_START)
    world = JugglingWorld(WorldParams(catch_height=-0.1))
    rate = 200.0
    dt, t = 1.0 / rate, 0.0
    names = []

    def run(point, velocity):
        nonlocal t
        arm.step(dt, point, velocity)
        t += dt
        events = world.step(t, arm.ee_position, arm.ee_velocity, arm.ee_acceleration)
        names.extend(e.name for e in events)
        return events

    for _ in range(2):
        t0 = t
        events = []
        while not any(e.name == 'toss' for e in events) and t < t0 + 1.0:
            events = run(*minimum_jerk(TOSS_START, TOSS_END, TOSS_DURATION, t - t0 + dt))
        release = world.last_release
        assert release is not None and release.velocity[1] > 2.0
        target = world.catch_target()
        assert target is not None
        assert 0.2 < target.point[0] < 0.7  # the catch stays in the workspace
        reach_from, t0 = arm.setpoint, t
        duration = 0.7 * (target.time - t)
        while world.state is BallState.FLYING and t < target.time + 0.5:
            run(*minimum_jerk(reach_from, target.point, duration, t - t0 + dt))
        assert world.state is BallState.CAUGHT
        # Back to the start, as the task's return phase does, and settle there.
        return_from, t0 = arm.setpoint, t
        while t < t0 + 0.8:
            run(*minimum_jerk(return_from, TOSS_START, 0.6, t - t0 + dt))
    assert names == ['toss', 'catch', 'toss', 'catch']
