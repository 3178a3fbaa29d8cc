"""The server's joint space without ROS: the rows sent, the check, the re-timing, seed and hold."""

from motion_model.core.execution_types import PlanVerdict, PlanView
from motion_model.robot import (ChainError, JointSpace, ParameterError, planar_arm_urdf, retime,
                                to_joint_trajectory, trajectory_rows)
from motion_model.robot.joint_space import RETIME_MARGIN
from motion_model.sim.arm import inverse_kinematics
import numpy as np
from numpy.testing import assert_allclose, assert_array_equal
import pytest

LENGTHS = (0.50, 0.45)
P0, P1 = np.array([0.30, 0.0, -0.20]), np.array([0.65, 0.0, 0.25])
UP = inverse_kinematics(P0[[0, 2]], LENGTHS, 'up')
DOWN = inverse_kinematics(P0[[0, 2]], LENGTHS, 'down')


def plan_view(p0=P0, p1=P1, duration=0.4, t0=0.0, handoff=0, rate_hz=200.0):
    """Return a minimum-jerk line of the hand as the executor's PlanView, rows at `rate_hz`."""
    t = np.arange(round(duration * rate_hz) + 1) / rate_hz
    s = t / duration
    d = np.asarray(p1, dtype=float) - p0
    x = p0 + np.outer(10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5, d)
    v = np.outer((30 * s ** 2 - 60 * s ** 3 + 30 * s ** 4) / duration, d)
    a = np.outer((60 * s - 180 * s ** 2 + 120 * s ** 3) / duration ** 2, d)
    return PlanView('reach', t0 + t, x, v, s, 0, duration, np.zeros((8, 3)), np.zeros(4), a,
                    handoff, False)


def joint_space(max_time_scale=4.0, rate_hz=50.0, joint_names=()):
    return JointSpace(str(planar_arm_urdf()), 'base_link', 'hand', joint_names, max_time_scale,
                      rate_hz)


def test_rows_from_the_hand_off_every_kth_and_the_last():
    plan = plan_view()                              # 81 rows at 200 Hz
    assert_array_equal(trajectory_rows(plan, 50.0), np.arange(0, 81, 4))
    late = plan._replace(handoff=3)
    assert_array_equal(trajectory_rows(late, 50.0), [*range(3, 81, 4), 80])
    assert_array_equal(trajectory_rows(plan, 1000.0), np.arange(81))    # at most every row
    single = plan_view(duration=0.005)._replace(times=np.array([1.0]), handoff=0)
    assert_array_equal(trajectory_rows(single, 50.0), [0])


def test_a_plan_within_the_limits_passes_once(arm):
    joints = joint_space()
    plan = plan_view()
    assert joints.joint_names == ('shoulder', 'elbow')
    assert joints.take_checked() is None
    assert joints.check(plan) == PlanVerdict(True)
    joint = joints.take_checked()
    rows = trajectory_rows(plan, 50.0)
    assert_array_equal(joint.times, plan.times[rows])
    for q, position in zip(joint.positions, plan.positions[rows]):
        assert_allclose(arm.forward(q), position, atol=1e-7)
    assert joints.take_checked() is None            # sent once


def test_only_the_rows_from_the_hand_off_are_checked():
    # The rows before the hand-off are what the arm already has: out of reach there (2 m away)
    # does not matter, out of reach after it does.
    plan = plan_view(handoff=40)
    far = plan.positions.copy()
    far[:40] = [2.0, 0.0, 0.0]
    assert joint_space().check(plan._replace(positions=far)).ok
    far[60] = [2.0, 0.0, 0.0]
    verdict = joint_space().check(plan._replace(positions=far))
    assert not verdict.ok and verdict.scale == 1.0 and 'out of reach' in verdict.reason


def test_a_fast_plan_gets_the_re_timing_that_passes(arm):
    fast = plan_view(duration=0.1)
    joints = joint_space()
    verdict = joints.check(fast)
    assert not verdict.ok
    assert "joint 'shoulder': velocity" in verdict.reason
    assert 'above its limit 10 rad/s' in verdict.reason
    rows = trajectory_rows(fast, 50.0)
    plain = to_joint_trajectory(arm, fast.times[rows], fast.positions[rows],
                                fast.velocities[rows], fast.accelerations[rows], np.zeros(2))
    _, needed = retime(plain, arm.limits, 4.0)
    assert 1.0 < needed < 4.0
    assert verdict.scale == pytest.approx(needed * RETIME_MARGIN, rel=1e-12)
    assert joints.take_checked() is None            # a refused plan is never sent
    # The same rows slowed down by that scale pass (the margin covers the rounding).
    every_row = joint_space(rate_hz=1000.0)
    scale = every_row.check(fast).scale
    assert every_row.check(plan_view(duration=0.1 * scale, rate_hz=200.0 / scale)).ok
    assert not every_row.check(plan_view(duration=0.1 * scale / RETIME_MARGIN ** 2,
                                         rate_hz=200.0 * RETIME_MARGIN ** 2 / scale)).ok


def test_beyond_the_largest_re_timing_the_plan_is_refused():
    verdict = joint_space(max_time_scale=1.2).check(plan_view(duration=0.1))
    assert not verdict.ok and verdict.scale == 1.0
    assert 'not re-timed' in verdict.reason and "joint 'elbow'" in verdict.reason


def test_a_refused_check_drops_the_plan_that_passed_before():
    joints = joint_space()
    assert joints.check(plan_view()).ok
    assert not joints.check(plan_view(duration=0.1)).ok
    assert joints.take_checked() is None


def test_the_first_plan_starts_where_the_arm_is():
    joints = joint_space()
    joints.set_seed(['elbow', 'shoulder', 'wrist'], [DOWN[1] - 0.05, DOWN[0] + 0.05, 9.0])
    assert joints.check(plan_view()).ok
    assert_allclose(joints.take_checked().positions[0], DOWN, atol=1e-7)
    joints = joint_space()
    joints.set_seed(['shoulder', 'elbow'], UP + 0.05)
    assert joints.check(plan_view()).ok
    assert_allclose(joints.take_checked().positions[0], UP, atol=1e-7)


def test_a_later_plan_starts_where_the_plan_sent_has_the_joints():
    joints = joint_space()
    joints.set_seed(['shoulder', 'elbow'], DOWN)
    assert joints.check(plan_view()).ok
    sent = joints.take_checked()
    # The arm's joints are no seed any more once a plan went out: a replan handing off at row
    # 40 (t = 0.2 s) starts on the sent plan's branch, where it has the joints then.
    joints.set_seed(['shoulder', 'elbow'], UP)
    replan = plan_view(handoff=40)
    assert joints.check(replan).ok
    tail = joints.take_checked()
    k = int(np.searchsorted(sent.times, 0.2 - 1e-9))
    assert_allclose(tail.positions[0], sent.positions[k], atol=1e-7)
    assert tail.positions[0][1] > 0.0              # elbow down, as sent
    # A plan that starts before the plan sent (a new run) starts from the arm again.
    assert joints.check(plan_view(t0=-1.0)).ok
    assert joints.take_checked().positions[0][1] < 0.0     # elbow up, the arm's


def test_joint_states_without_a_chain_joint_are_refused():
    joints = joint_space()
    joints.set_seed(['shoulder', 'elbow'], DOWN)
    with pytest.raises(ParameterError, match=r"joint states of \['shoulder'\], expected "
                       r"\['shoulder', 'elbow'\]"):
        joints.set_seed(['shoulder'], [0.1])
    with pytest.raises(ParameterError, match='joint states of'):
        joints.set_seed(['shoulder', 'elbow'], [0.1])
    assert joints.check(plan_view()).ok             # the seed before them is kept
    assert joints.take_checked().positions[0][1] > 0.0


def test_the_hold_is_where_the_plan_sent_has_the_joints():
    joints = joint_space()
    assert joints.hold(0.1) is None                 # nothing sent yet
    assert joints.check(plan_view(t0=10.0)).ok
    assert joints.hold(10.1) is None                # checked, not yet sent
    sent = joints.take_checked()
    assert_allclose(joints.hold(sent.times[3]), sent.positions[3], atol=0)
    middle = 0.5 * (sent.times[3] + sent.times[4])
    assert_allclose(joints.hold(middle), 0.5 * (sent.positions[3] + sent.positions[4]),
                    atol=1e-15)
    assert_allclose(joints.hold(99.0), sent.positions[-1], atol=0)
    assert_allclose(joints.hold(0.0), sent.positions[0], atol=0)


def test_joint_order_and_chain_from_the_urdf():
    joints = joint_space(joint_names=['elbow', 'shoulder'])
    assert joints.joint_names == ('elbow', 'shoulder')
    assert joints.check(plan_view()).ok
    assert_allclose(joints.take_checked().positions[0], UP[::-1], atol=1e-7)
    with pytest.raises(ChainError, match='wrist'):
        joint_space(joint_names=['shoulder', 'wrist'])
