"""The JTC-style follower: exact at the points, C1 / C2 at the knots, replacement; validation."""

import math

from motion_model.robot import (JointState, JointTrajectoryFollower, spline_at, spline_samples,
                                TrajectoryError, validate_trajectory)
import numpy as np
from numpy.testing import assert_allclose
import pytest

NAMES = ('shoulder', 'elbow')


def random_points(seed, k=6):
    rng = np.random.default_rng(seed)
    times = np.cumsum(rng.uniform(0.05, 0.3, k))
    return (times, rng.uniform(-2.0, 2.0, (k, 2)), rng.uniform(-3.0, 3.0, (k, 2)),
            rng.uniform(-20.0, 20.0, (k, 2)))


def follower_with(times, q, qd=None, qdd=None, start=5.0, now=4.0, state=None):
    follower = JointTrajectoryFollower(NAMES)
    used = follower.set_trajectory(start, times, q, qd, qdd, now=now,
                                   current_state=state if state is not None else q[0] * 0.5)
    assert used == start
    return follower


@pytest.mark.parametrize('degree', [1, 3, 5])
def test_points_are_met_exactly(degree):
    times, q, qd, qdd = random_points(degree)
    follower = follower_with(times, q, qd if degree > 1 else None, qdd if degree == 5 else None)
    for i, t in enumerate(times):
        position, velocity, acceleration = follower.sample(5.0 + t)
        assert_allclose(position, q[i], atol=1e-12)
        if degree > 1:
            assert_allclose(velocity, qd[i], atol=1e-12)
        if degree == 5:
            assert_allclose(acceleration, qdd[i], atol=1e-12)
    # The end of every segment reaches the next point too (not only the start of the next).
    for i, t in enumerate(times[1:], start=1):
        assert_allclose(follower.sample(5.0 + t - 1e-9)[0], q[i], atol=1e-7)


def jumps(follower, knots, eps=1e-7):
    """Largest jump of q, qd, qdd across the knots."""
    left = np.array([follower.sample(t - eps) for t in knots])
    right = np.array([follower.sample(t + eps) for t in knots])
    return np.max(np.abs(left - right), axis=(0, 2))


def test_quintic_is_c2_cubic_c1_linear_c0():
    times, q, qd, qdd = random_points(7)
    knots = 5.0 + times[1:-1]
    quintic = jumps(follower_with(times, q, qd, qdd), knots)
    cubic = jumps(follower_with(times, q, qd), knots)
    linear = jumps(follower_with(times, q), knots)
    assert np.all(quintic < [1e-5, 1e-4, 1e-2])
    assert np.all(cubic[:2] < [1e-5, 1e-4]) and cubic[2] > 1.0      # qdd jumps: cubic
    assert linear[0] < 1e-5 and linear[1] > 0.1                      # qd jumps: linear


@pytest.mark.parametrize('degree', [3, 5])
def test_velocity_and_acceleration_are_the_derivatives(degree):
    times, q, qd, qdd = random_points(11)
    follower = follower_with(times, q, qd, qdd if degree == 5 else None)
    h = 1e-6
    for t in np.linspace(5.0 + times[0] + 0.01, 5.0 + times[-1] - 0.01, 37):
        position, velocity, acceleration = follower.sample(t)
        assert_allclose(velocity, (follower.sample(t + h)[0] - follower.sample(t - h)[0])
                        / (2 * h), atol=1e-5)
        assert_allclose(acceleration, (follower.sample(t + h)[1] - follower.sample(t - h)[1])
                        / (2 * h), atol=1e-3)


def test_linear_segments():
    follower = follower_with(np.array([0.0, 1.0]), np.array([[0.0, 1.0], [2.0, -1.0]]))
    position, velocity, acceleration = follower.sample(5.25)
    assert_allclose(position, [0.5, 0.5])
    assert_allclose(velocity, [2.0, -2.0])
    assert_allclose(acceleration, [0.0, 0.0])


def test_last_point_is_held_after_the_end():
    times, q, qd, qdd = random_points(3)
    follower = follower_with(times, q, qd, qdd)
    assert follower.end_time == 5.0 + times[-1]
    assert_allclose(follower.sample(follower.end_time)[1], qd[-1], atol=1e-9)
    for t in (follower.end_time + 1e-9, follower.end_time + 100.0):
        position, velocity, acceleration = follower.sample(t)
        assert_allclose(position, q[-1], atol=0)
        assert np.all(velocity == 0.0) and np.all(acceleration == 0.0)


def test_first_point_later_than_the_start_is_reached_from_the_current_state():
    times, q, qd, qdd = random_points(5)
    state = JointState([0.1, -0.2], [0.5, 0.4], [3.0, -2.0])
    follower = JointTrajectoryFollower(NAMES)
    start = follower.set_trajectory(0.0, times, q, qd, qdd, now=2.0, current_state=state)
    assert start == 2.0 == follower.start_time
    position, velocity, acceleration = follower.sample(2.0)
    assert_allclose(position, state.positions, atol=1e-15)
    assert_allclose(velocity, state.velocities, atol=1e-15)
    assert_allclose(acceleration, state.accelerations, atol=1e-15)
    assert_allclose(follower.sample(2.0 + times[0])[0], q[0], atol=1e-12)
    assert np.all(jumps(follower, [2.0 + times[0]]) < [1e-5, 1e-4, 1e-2])


def test_start_time_zero_or_past_means_now():
    times, q, _, _ = random_points(2)
    follower = JointTrajectoryFollower(NAMES, initial_positions=[0.0, 0.0])
    assert follower.set_trajectory(0.0, times, q, None, None, now=7.5, current_state=q[0]) == 7.5
    assert follower.set_trajectory(3.0, times, q, None, None, now=8.0, current_state=q[0]) == 8.0
    assert_allclose(follower.sample(8.0 + times[2])[0], q[2], atol=1e-12)


def test_a_new_trajectory_replaces_the_rest_from_its_start_time():
    times, q, qd, qdd = random_points(8)
    follower = follower_with(times, q, qd, qdd, start=1.0, now=1.0)
    old = {t: follower.sample(t) for t in np.linspace(1.0, 1.0 + times[-1], 50)}
    handoff = 1.0 + 0.5 * (times[2] + times[3])
    new_times, new_q, new_qd, new_qdd = random_points(9, k=4)
    # Sent at 1.2 s for a start in the future: the old trajectory runs until then.
    follower.set_trajectory(handoff, new_times, new_q, new_qd, new_qdd, now=1.2,
                            current_state=np.zeros(2))
    for t, (position, velocity, acceleration) in old.items():
        if 1.2 <= t < handoff:          # before now: forgotten
            got = follower.sample(t)
            assert_allclose(got[0], position, atol=0)
            assert_allclose(got[2], acceleration, atol=0)
    # At the hand-off the new one takes over without a jump in q, qd or qdd ...
    assert np.all(jumps(follower, [handoff], eps=1e-8) < [1e-5, 1e-4, 1e-2])
    # ... and then follows its own points; the old points after the hand-off are gone.
    for i, t in enumerate(new_times):
        assert_allclose(follower.sample(handoff + t)[0], new_q[i], atol=1e-12)
    assert follower.end_time == handoff + new_times[-1]
    assert_allclose(follower.sample(1e3)[0], new_q[-1], atol=0)


def test_a_future_start_without_a_trajectory_holds_the_current_positions():
    follower = JointTrajectoryFollower(NAMES)
    follower.set_trajectory(3.0, [0.5], [[1.0, 1.0]], [[0.0, 0.0]], None, now=1.0,
                            current_state=JointState([0.2, 0.3], [1.0, 1.0]))
    for t in (1.0, 2.0, 3.0):
        position, velocity, _ = follower.sample(t)
        assert_allclose(position, [0.2, 0.3], atol=1e-15)
        assert np.all(velocity == 0.0)
    assert_allclose(follower.sample(3.25)[0], [0.6, 0.65], atol=1e-12)   # cubic midpoint
    assert_allclose(follower.sample(3.5)[0], [1.0, 1.0], atol=1e-12)


def test_without_a_current_state_it_starts_from_its_own_reference():
    follower = JointTrajectoryFollower(NAMES, initial_positions=[0.4, -0.4])
    assert_allclose(follower.sample(-100.0)[0], [0.4, -0.4])
    follower.set_trajectory(0.0, [1.0], [[0.0, 0.0]], None, None, now=10.0)
    assert_allclose(follower.sample(10.0)[0], [0.4, -0.4], atol=1e-15)
    assert_allclose(follower.sample(10.5)[0], [0.2, -0.2], atol=1e-12)


def test_follower_refusals():
    follower = JointTrajectoryFollower(NAMES)
    with pytest.raises(TrajectoryError, match='no trajectory yet and no initial_positions'):
        follower.sample(0.0)
    with pytest.raises(TrajectoryError, match='no current_state and no trajectory'):
        follower.set_trajectory(0.0, [1.0], [[0.0, 0.0]], None, None, now=1.0)
    with pytest.raises(TrajectoryError, match='current_state positions: expected 2 values'):
        follower.set_trajectory(0.0, [1.0], [[0.0, 0.0]], None, None, now=1.0, current_state=[0.0])
    with pytest.raises(TrajectoryError, match='start_time nan and now 1.0: expected finite'):
        follower.set_trajectory(math.nan, [1.0], [[0.0, 0.0]], None, None, 1.0, [0, 0])
    with pytest.raises(TrajectoryError, match="positions: point 0, joint 'elbow' is inf"):
        follower.set_trajectory(0.0, [1.0], [[0.0, math.inf]], None, None, 1.0, [0, 0])
    with pytest.raises(TrajectoryError, match='joint_names: expected distinct names'):
        JointTrajectoryFollower(['a', 'a'])
    follower = JointTrajectoryFollower(NAMES, initial_positions=[0.0, 0.0])
    with pytest.raises(TrajectoryError, match='sample: time nan is not finite'):
        follower.sample(math.nan)


def test_old_segments_are_dropped():
    follower = JointTrajectoryFollower(NAMES, initial_positions=[0.0, 0.0])
    times, q, qd, qdd = random_points(4, k=50)
    for now in range(60):
        follower.set_trajectory(0.0, times, q, qd, qdd, now=float(now))
    assert len(follower._starts) <= 52     # the current trajectory, its lead-in, its hold


# -- validation -----------------------------------------------------------------------------
def test_validate_reorders_to_the_expected_joints():
    checked = validate_trajectory(NAMES, ['elbow', 'shoulder'], [0.0, 0.5],
                                  [[1.0, 2.0], [3.0, 4.0]], [[0.1, 0.2], [0.3, 0.4]],
                                  [[], []])
    assert_allclose(checked.times_from_start, [0.0, 0.5])
    assert_allclose(checked.positions, [[2.0, 1.0], [4.0, 3.0]])
    assert_allclose(checked.velocities, [[0.2, 0.1], [0.4, 0.3]])
    assert checked.accelerations is None


BAD = [
    ({'names': ['shoulder', 'shoulder']}, "joint names: 'shoulder' given twice"),
    ({'names': ['shoulder', 'wrist']}, r"joint names: unknown joint 'wrist' \(expected "
                                       r'shoulder, elbow\)'),
    ({'names': ['shoulder']}, r"joint names: 'elbow' missing \(expected shoulder, elbow\)"),
    ({'names': []}, r"joint names: 'shoulder', 'elbow' missing"),
    ({'times': []}, 'trajectory has no points'),
    ({'times': [0.1, 0.1]}, r'times_from_start repeated: point 1 at 0.1 s after point 0'),
    ({'times': [0.2, 0.1]}, r'times_from_start not increasing: point 1 at 0.1 s after'),
    ({'times': [-0.1, 0.1]}, r'times_from_start: point 0 at -0.1 s, expected >= 0'),
    ({'times': [0.1, math.nan]}, r'times_from_start: point 1 is nan'),
    ({'times': [[0.1, 0.2]]}, r'times_from_start: expected shape \(k,\)'),
    ({'positions': [[0.0, 0.0]]}, 'positions: 1 points, times_from_start has 2'),
    ({'positions': [[0.0, 0.0], [0.0]]}, r'positions: point 1 has 1 values, expected 2 '
                                         r'\(one per joint name\)'),
    ({'positions': [[0.0, 0.0], [0.0, math.nan]]}, "positions: point 1, joint 'elbow' is nan"),
    ({'positions': None}, 'positions: none given; every point needs 2'),
    ({'positions': np.array([[0.0, 0.0], [0.0, -np.inf]])},
     "positions: point 1, joint 'elbow' is -inf"),
    ({'positions': [[0.0, 0.0], ['a', 0.0]]}, 'positions: point 1 is not a list of numbers'),
    ({'velocities': [[0.0, 0.0], []]}, r'velocities: point 1 has 0 values, expected 2 '
                                       r'\(one per joint name, or none\)'),
    ({'velocities': [[0.0, math.inf], [0.0, 0.0]]}, "velocities: point 0, joint 'elbow' is "
                                                    'inf'),
    ({'accelerations': [[0.0, 0.0], [0.0, 0.0]]}, 'accelerations given without velocities'),
    ({'velocities': [[0.0, 0.0], [0.0, 0.0]], 'accelerations': [[0.0, 0.0]]},
     'accelerations: 1 points, times_from_start has 2'),
]


@pytest.mark.parametrize('change, message', BAD)
def test_every_bad_trajectory_is_refused_with_its_reason(change, message):
    arguments = {'names': list(NAMES), 'times': [0.1, 0.2],
                 'positions': [[0.0, 0.0], [1.0, 1.0]], 'velocities': None,
                 'accelerations': None}
    arguments.update(change)
    with pytest.raises(TrajectoryError, match=message):
        validate_trajectory(NAMES, arguments['names'], arguments['times'],
                            arguments['positions'], arguments['velocities'],
                            arguments['accelerations'])


def test_spline_samples_are_what_the_follower_plays_between_the_points():
    rng = np.random.default_rng(3)
    times = np.cumsum(rng.uniform(0.01, 0.03, 12))
    q, qd, qdd = (rng.uniform(-1.0, 1.0, (12, 3)) for _ in range(3))
    follower = JointTrajectoryFollower(('a', 'b', 'c'), initial_positions=q[0])
    follower.set_trajectory(5.0, times - times[0], q, qd, qdd, now=5.0)
    t, position, rate, curve = spline_samples(times, q, qd, qdd, 1000.0)
    assert t[0] == times[0] and t[-1] == times[-1]
    assert np.all(np.isin(times, t))            # every point's time is a sample
    assert np.max(np.diff(t)) <= 1e-3 + 1e-12
    for i in range(0, t.shape[0], 7):
        expected = follower.sample(5.0 + t[i] - times[0])
        assert_allclose(position[i], expected[0], atol=1e-9)
        assert_allclose(rate[i], expected[1], atol=1e-7)
        assert_allclose(curve[i], expected[2], atol=1e-5)
    with pytest.raises(TrajectoryError, match='expected k >= 2 times'):
        spline_samples(times[:1], q[:1], qd[:1], qdd[:1], 1000.0)
    # At times of one's own choosing (the server's plan rows): the same spline.
    at = np.sort(rng.uniform(times[0], times[-1], 40))
    position, rate, curve = spline_at(times, q, qd, qdd, at)
    assert position.shape == rate.shape == curve.shape == (40, 3)
    for i, when in enumerate(at):
        expected = follower.sample(5.0 + when - times[0])
        assert_allclose(position[i], expected[0], atol=1e-9)
        assert_allclose(rate[i], expected[1], atol=1e-7)
        assert_allclose(curve[i], expected[2], atol=1e-5)
    with pytest.raises(TrajectoryError, match='spline_at: expected k >= 2 times'):
        spline_at(times, q[:5], qd, qdd, at)
