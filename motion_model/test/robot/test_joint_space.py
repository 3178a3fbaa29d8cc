"""The server's joint space without ROS: the rows sent, the check, the re-timing, seed and hold."""

import re

from motion_model.core.execution_types import PlanVerdict, PlanView
from motion_model.core.rotations import angle_between, quaternion_to_matrix
from motion_model.robot import (ChainError, Kinematics, ParameterError, planar_arm_urdf, retime,
                                to_joint_trajectory)
from motion_model.robot.descriptions import example_robot_data
from motion_model.robot.joint_space import (base_transform, JointSpace, JointSpaceSettings,
                                            RETIME_MARGIN, trajectory_rows)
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


def joint_space(max_time_scale=4.0, rate_hz=50.0, joint_names=(), **settings):
    kinematics = Kinematics.from_urdf(planar_arm_urdf(), 'base_link', 'hand',
                                      list(joint_names) or None)
    return JointSpace(kinematics, JointSpaceSettings(max_time_scale=max_time_scale,
                                                     rate_hz=rate_hz, **settings))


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
    checked = joints.take_checked()
    joint = checked.points
    rows = trajectory_rows(plan, 50.0)
    assert_array_equal(joint.times, plan.times[rows])
    for q, position in zip(joint.positions, plan.positions[rows]):
        assert_allclose(arm.forward(q), position, atol=1e-7)
    assert_array_equal(checked.rows.times, plan.times)          # every row, for a stream
    for q, position in zip(checked.rows.positions, plan.positions):
        assert_allclose(arm.forward(q), position, atol=1e-7)
    assert joints.take_checked() is None            # sent once


def test_points_too_sparse_for_the_motion_are_refused_where_the_spline_strays():
    # The joints are solved at the points; between them the arm plays the spline, which must
    # keep the hand on the plan: at 20 Hz it does, at 10 Hz it strays 0.12 mm half way.
    assert joint_space(rate_hz=20.0).check(plan_view()).ok
    joints = joint_space(rate_hz=10.0)
    verdict = joints.check(plan_view())
    assert not verdict.ok and verdict.scale == 1.0
    assert re.search(r'at t=0\.1500 s the spline a controller plays between the points leaves '
                     r'the plan by 0\.1[0-9]+ mm \(at most 0\.1 mm\).*trajectory_rate_hz 10 Hz',
                     verdict.reason), verdict.reason
    assert joints.take_checked() is None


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
    plain = to_joint_trajectory(arm, fast.times, fast.positions, fast.velocities,
                                fast.accelerations, np.zeros(2))
    _, needed = retime(plain, arm.limits, 4.0, arm)
    assert 1.0 < needed < 4.0
    # Its rows are the spline through the points, 20 ms apart, which the joints of every row
    # solved differ from by 1e-4 of the peak speed in a plan this fast (0.1 s).
    assert verdict.scale == pytest.approx(needed * RETIME_MARGIN, rel=1e-3)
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
    assert_allclose(joints.take_checked().points.positions[0], DOWN, atol=1e-7)
    joints = joint_space()
    joints.set_seed(['shoulder', 'elbow'], UP + 0.05)
    assert joints.check(plan_view()).ok
    assert_allclose(joints.take_checked().points.positions[0], UP, atol=1e-7)


def test_a_later_plan_starts_where_the_plan_sent_has_the_joints():
    joints = joint_space()
    joints.set_seed(['shoulder', 'elbow'], DOWN)
    assert joints.check(plan_view()).ok
    sent = joints.take_checked().rows
    # The arm's joints are no seed any more once a plan went out: a replan handing off at row
    # 40 (t = 0.2 s) starts on the sent plan's branch, where it has the joints then.
    joints.set_seed(['shoulder', 'elbow'], UP)
    replan = plan_view(handoff=40)
    assert joints.check(replan).ok
    tail = joints.take_checked().rows
    k = int(np.searchsorted(sent.times, 0.2 - 1e-9))
    assert_allclose(tail.positions[0], sent.positions[k], atol=1e-7)
    assert tail.positions[0][1] > 0.0              # elbow down, as sent
    # A plan that starts before the plan sent (a new run) starts from the arm again.
    assert joints.check(plan_view(t0=-1.0)).ok
    assert joints.take_checked().points.positions[0][1] < 0.0     # elbow up, the arm's


def test_joint_states_without_a_chain_joint_are_refused():
    joints = joint_space()
    joints.set_seed(['shoulder', 'elbow'], DOWN)
    with pytest.raises(ParameterError, match=r"joint states of \['shoulder'\], expected "
                       r"\['shoulder', 'elbow'\]"):
        joints.set_seed(['shoulder'], [0.1])
    with pytest.raises(ParameterError, match='joint states of'):
        joints.set_seed(['shoulder', 'elbow'], [0.1])
    assert joints.check(plan_view()).ok             # the seed before them is kept
    assert joints.take_checked().points.positions[0][1] > 0.0


def test_the_hold_is_where_the_plan_sent_has_the_joints():
    joints = joint_space()
    assert joints.hold(0.1) is None                 # nothing sent yet
    assert joints.check(plan_view(t0=10.0)).ok
    assert joints.hold(10.1) is None                # checked, not yet sent
    checked = joints.take_checked()
    sent, rows = checked.points, checked.rows
    # At a point, the point; between points, the controller's quintic, which the rows between
    # them are sampled from.
    assert_allclose(joints.hold(sent.times[3]), sent.positions[3], atol=1e-12)
    for k in (5, 13, 14, 15):
        assert_allclose(joints.hold(rows.times[k]), rows.positions[k], atol=2e-6)
    assert_allclose(joints.hold(99.0), sent.positions[-1], atol=0)
    assert_allclose(joints.hold(0.0), sent.positions[0], atol=0)


def test_joint_order_and_chain_from_the_urdf():
    joints = joint_space(joint_names=['elbow', 'shoulder'])
    assert joints.joint_names == ('elbow', 'shoulder')
    assert joints.check(plan_view()).ok
    assert_allclose(joints.take_checked().points.positions[0], UP[::-1], atol=1e-7)
    with pytest.raises(ChainError, match='wrist'):
        joint_space(joint_names=['shoulder', 'wrist'])


PANDA_REST = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])


def panda_space(**settings):
    kinematics = Kinematics.from_urdf(example_robot_data('panda_description/urdf/panda.urdf'),
                                      'panda_link0', 'panda_hand_tcp')
    joints = JointSpace(kinematics, JointSpaceSettings(**settings))
    joints.set_seed(list(joints.joint_names), PANDA_REST)
    return kinematics, joints


def test_a_panda_holds_the_orientation_its_hand_had_when_the_run_started():
    kinematics, joints = panda_space()
    assert joints.orientation_mode == 'hold'                     # auto, on 7 joints
    p0, r0 = kinematics.forward_pose(PANDA_REST)
    joints.start_run()
    assert joints.check(plan_view(p0, p0 + [0.1, 0.1, 0.1], duration=0.8)).ok
    first = joints.take_checked()
    # The next phase of the run starts where the first ended, with the same orientation,
    # whatever the arm reports meanwhile.
    joints.set_seed(list(joints.joint_names), PANDA_REST + 0.2)
    assert joints.check(plan_view(p0 + [0.1, 0.1, 0.1], p0, duration=0.8, t0=0.8)).ok
    second = joints.take_checked()
    assert_allclose(second.rows.positions[0], first.rows.positions[-1], atol=1e-7)
    for q in np.vstack((first.rows.positions, second.rows.positions)):
        assert angle_between(kinematics.forward_pose(q)[1], r0) < 1e-8
    assert_allclose(second.rotations, np.broadcast_to(r0, second.rotations.shape), atol=1e-8)
    # A new run takes the orientation the hand has then.
    joints.start_run()
    assert joints.check(plan_view(*[kinematics.forward(PANDA_REST + 0.2)] * 2, t0=5.0)).ok
    turned = kinematics.forward_pose(PANDA_REST + 0.2)[1]
    assert angle_between(kinematics.forward_pose(
        joints.take_checked().rows.positions[-1])[1], turned) < 1e-8


def test_the_task_frame_is_placed_by_the_base_pose_and_a_fixed_orientation_is_kept():
    base_pose = (0.3, -0.2, 0.5, 0.0, 0.0, np.pi / 2)     # the robot turned 90 deg about z
    rotation, translation = base_transform(base_pose)
    kinematics, joints = panda_space(base_pose=base_pose, orientation='fixed',
                                     fixed_orientation=(1.0, 0.0, 0.0, 0.0))
    p0, _ = kinematics.forward_pose(PANDA_REST)
    start = rotation @ p0 + translation                  # the same point in the task frame
    joints.start_run()
    verdict = joints.check(plan_view(start, start + [0.0, 0.1, 0.0], duration=0.8))
    assert verdict.ok, verdict.reason
    checked = joints.take_checked()
    wanted = quaternion_to_matrix([1.0, 0.0, 0.0, 0.0])  # hand axes in the task frame
    for q, rotation_task in zip(checked.rows.positions, checked.rotations):
        position, axes = kinematics.forward_pose(q)
        assert angle_between(rotation @ axes, wanted) < 1e-8
        assert angle_between(rotation_task, wanted) < 1e-8
    end = checked.rows.positions[-1]
    assert_allclose(rotation @ kinematics.forward(end) + translation, start + [0.0, 0.1, 0.0],
                    atol=1e-9)


def test_a_breach_between_the_points_is_caught_in_the_controllers_spline(arm):
    # The planar arm's hand waves at 3 Hz near its folded elbow (the elbow's limit 3.0 rad):
    # every row stays 0.05 rad inside it; points half a second apart do not carry the wave,
    # and the spline a controller plays between them swings past the limit.
    q0 = np.array([0.3, 2.9])
    p0 = arm.forward(q0)
    direction = arm.jacobian(q0) @ [0.0, 1.0]
    direction /= np.linalg.norm(direction)
    t = np.arange(401) / 200.0
    w = 2 * np.pi * 3.0
    plan = PlanView('wave', t, p0 + np.outer(0.02 * np.sin(w * t), direction),
                    np.outer(0.02 * w * np.cos(w * t), direction), t / 2.0, 0, 2.0,
                    np.zeros((8, 3)), np.zeros(4),
                    np.outer(-0.02 * w * w * np.sin(w * t), direction), 0, False)
    every_row = joint_space(rate_hz=200.0)
    every_row.set_seed(['shoulder', 'elbow'], q0)
    assert every_row.check(plan).ok                  # the rows, and a spline through all of them
    assert np.max(every_row.take_checked().rows.positions[:, 1]) < 2.96
    coarse = joint_space(rate_hz=2.0)
    coarse.set_seed(['shoulder', 'elbow'], q0)
    verdict = coarse.check(plan)
    assert not verdict.ok
    assert ("between the points, as a controller at 1000 Hz plays them: joint 'elbow': "
            'position') in verdict.reason
    assert 'above its limit 3 rad' in verdict.reason
    assert coarse.take_checked() is None


def test_a_planar_arm_cannot_hold_an_orientation_and_bad_settings_are_named():
    with pytest.raises(ParameterError, match="orientation 'hold': the chain base_link -> hand "
                                             'has 2 joints, too few'):
        joint_space(orientation='hold')
    assert joint_space().orientation_mode == 'free'
    with pytest.raises(ParameterError, match='base_pose: expected'):
        JointSpaceSettings(base_pose=(0.0, 1.0))
    with pytest.raises(ParameterError, match='orientation: expected one of auto, hold'):
        JointSpaceSettings(orientation='sideways')
    with pytest.raises(ParameterError, match='a unit quaternion'):
        JointSpaceSettings(fixed_orientation=(0.0, 0.0, 0.0, 0.0))


def test_the_stream_takes_the_planned_orientation_of_the_row_nearest_its_time():
    kinematics, joints = panda_space(orientation='free')
    assert joints.rotation_at(0.0) is None                     # nothing sent yet
    p0 = kinematics.forward(PANDA_REST)
    joints.start_run()
    assert joints.check(plan_view(p0, p0 + [0.1, 0.0, 0.1], duration=0.8, t0=2.0)).ok
    sent = joints.take_checked()
    for k in (0, 37, sent.rows.times.shape[0] - 1):
        axes = kinematics.forward_pose(sent.rows.positions[k])[1]
        assert_allclose(joints.rotation_at(sent.rows.times[k] + 0.001), axes, atol=1e-12)
    assert_allclose(joints.rotation_at(0.0), sent.rotations[0])
    assert_allclose(joints.rotation_at(99.0), sent.rotations[-1])
