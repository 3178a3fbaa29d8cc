"""Real arms from their URDFs (example-robot-data): pose kinematics, redundancy, continuous joints.

The Franka Panda (7 joints), the UR5 (6), the Kinova Jaco 2 (6, three of them continuous), the
xArm7 and the SO-101 (5 in the chain): kinematics against finite differences, and the
second-order differential inverse kinematics of a minimum-jerk reach with the hand's
orientation held: exact on the task, velocities and accelerations the derivatives of the
positions, the self-motion settling on the rest posture instead of drifting over 100 cycles,
and the singularity guard naming where a plan gets too close.
"""

import math

from motion_model.core.rotations import angle_between, rotation_matrix, rotation_vector
from motion_model.robot import (ChainError, check_limits, Kinematics, LimitError, Orientation,
                                Redundancy, retime, RobotError, to_joint_trajectory,
                                UnreachableError)
from motion_model.robot.descriptions import example_robot_data
from motion_model.robot.errors import URDFError
import numpy as np
from numpy.testing import assert_allclose
import pytest

# name: (URDF under example-robot-data's robots/, base link, tip link, a posture in reach)
ARMS = {
    'panda': ('panda_description/urdf/panda.urdf', 'panda_link0', 'panda_hand_tcp',
              [0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785]),
    'ur5': ('ur_description/urdf/ur5_robot.urdf', 'base_link', 'tool0',
            [0.0, -1.57, 1.57, -1.57, -1.57, 0.0]),
    'jaco': ('kinova_description/robots/kinova.urdf', 'j2s6s200_link_base',
             'j2s6s200_end_effector', [0.0, 2.9, 1.3, -2.07, 1.4, 0.0]),
    'xarm7': ('xarm_description/urdf/xarm7.urdf', 'link_base', 'link_eef',
              [0.0, -0.3, 0.0, 0.8, 0.0, 1.1, 0.0]),
    'so101': ('so_arm_description/urdf/so101.urdf', 'base_link', 'gripper_frame_link',
              [0.0, -0.5, 0.6, 0.6, 0.0]),
}


@pytest.fixture(scope='module', params=sorted(ARMS))
def arm(request):
    path, base, tip, posture = ARMS[request.param]
    return request.param, Kinematics.from_urdf(example_robot_data(path), base, tip), \
        np.array(posture)


def minimum_jerk(p0, p1, duration, rate_hz=200.0):
    t = np.arange(round(duration * rate_hz) + 1) / rate_hz
    s = t / duration
    d = np.asarray(p1, dtype=float) - p0
    return (t, p0 + np.outer(10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5, d),
            np.outer((30 * s ** 2 - 60 * s ** 3 + 30 * s ** 4) / duration, d),
            np.outer((60 * s - 180 * s ** 2 + 120 * s ** 3) / duration ** 2, d))


def test_a_missing_description_is_an_error_that_says_what_is_missing():
    with pytest.raises(URDFError, match='example-robot-data 6.0.0 has no nothing/robot.urdf'):
        example_robot_data('nothing/robot.urdf')


def test_the_jacobians_are_the_derivatives_of_the_pose(arm):
    _, kin, q = arm
    rng = np.random.default_rng(0)
    q = q + rng.uniform(-0.1, 0.1, q.shape)
    position, rotation, jacobian = kin.pose_jacobian(q)
    assert_allclose(kin.forward(q), position)
    step = 1e-6
    for j in range(kin.size):
        dq = np.zeros(kin.size)
        dq[j] = step
        p_plus, r_plus = kin.forward_pose(q + dq)
        p_minus, r_minus = kin.forward_pose(q - dq)
        assert_allclose((p_plus - p_minus) / (2 * step), jacobian[:3, j], atol=1e-7)
        turn = (rotation_vector(r_plus @ rotation.T) - rotation_vector(r_minus @ rotation.T))
        assert_allclose(turn / (2 * step), jacobian[3:, j], atol=1e-7)
    # Jdot qd: the derivative of J qd along the motion (a = J qdd + Jdot qd with qdd = 0).
    qd = rng.uniform(-0.5, 0.5, q.shape)
    h = 1e-6
    numeric = (kin.pose_jacobian(q + h * qd)[2] - kin.pose_jacobian(q - h * qd)[2]) @ qd / (2 * h)
    assert_allclose(kin.spatial_jacobian_dot_qd(q, qd), numeric, atol=1e-6)


def test_forward_dynamics_inverts_inverse_dynamics(arm):
    _, kin, q = arm
    rng = np.random.default_rng(1)
    qd, qdd = rng.uniform(-1, 1, q.shape), rng.uniform(-2, 2, q.shape)
    tau = kin.inverse_dynamics(q, qd, qdd)
    assert_allclose(kin.forward_dynamics(q, qd, tau), qdd, atol=1e-8)


def test_continuous_joints_have_no_position_limits_and_turn_past_pi():
    path, base, tip, posture = ARMS['jaco']
    kin = Kinematics.from_urdf(example_robot_data(path), base, tip)
    continuous = [name for name, bounded in zip(kin.joint_names, kin.limits.bounded)
                  if not bounded]
    assert continuous == ['j2s6s200_joint_1', 'j2s6s200_joint_4', 'j2s6s200_joint_6']
    assert np.all(np.isinf(kin.limits.lower[~kin.limits.bounded]))
    # Turn the hand 300 degrees about its own axis, position held: the last (continuous)
    # joint winds past pi, unwrapped, without a jump.
    q0 = np.array(posture)
    p0, r0, jacobian = kin.pose_jacobian(q0)
    axis = jacobian[3:, 5] / np.linalg.norm(jacobian[3:, 5])      # the last joint's axis
    t = np.arange(201) / 100.0
    s = t / 2.0
    angle = math.radians(300.0) * (10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5)
    rate = math.radians(300.0) * (30 * s ** 2 - 60 * s ** 3 + 30 * s ** 4) / 2.0
    curve = math.radians(300.0) * (60 * s - 180 * s ** 2 + 120 * s ** 3) / 4.0
    rotations = rotation_matrix(np.outer(angle, axis)) @ r0
    zero = np.zeros((t.size, 3))
    orientation = Orientation(rotations, np.outer(rate, axis), np.outer(curve, axis))
    plan = to_joint_trajectory(kin, t, np.tile(p0, (t.size, 1)), zero, zero, q0,
                               orientation=orientation)
    assert abs(plan.positions[-1, 5] - plan.positions[0, 5]) > math.pi
    assert np.max(np.abs(np.diff(plan.positions, axis=0))) < 0.05
    for q, rotation in zip(plan.positions[::20], rotations[::20]):
        assert angle_between(kin.forward_pose(q)[1], rotation) < 1e-8


@pytest.mark.parametrize('name', ['panda', 'ur5', 'xarm7'])
def test_a_reach_with_the_orientation_held_is_exact_and_smooth(name):
    path, base, tip, posture = ARMS[name]
    kin = Kinematics.from_urdf(example_robot_data(path), base, tip)
    q0 = np.array(posture)
    p0, r0 = kin.forward_pose(q0)
    t, x, v, a = minimum_jerk(p0, p0 + [0.15, 0.1, 0.15], 0.8)      # 25 cm in 0.8 s
    plan = to_joint_trajectory(kin, t, x, v, a, q0, orientation=Orientation.held(r0, t.size))
    for q, qd, qdd, position, velocity, acceleration in zip(
            plan.positions, plan.velocities, plan.accelerations, x, v, a):
        p, r, jacobian = kin.pose_jacobian(q)
        assert_allclose(p, position, atol=1e-9)
        assert angle_between(r, r0) < 1e-9
        assert_allclose(jacobian @ qd, np.concatenate((velocity, np.zeros(3))), atol=1e-9)
        assert_allclose(jacobian @ qdd + kin.spatial_jacobian_dot_qd(q, qd),
                        np.concatenate((acceleration, np.zeros(3))), atol=1e-6)
    qd_numeric = np.gradient(plan.positions, t, axis=0)[1:-1]
    qdd_numeric = np.gradient(plan.velocities, t, axis=0)[1:-1]
    assert_allclose(plan.velocities[1:-1], qd_numeric, atol=2e-3 * np.abs(plan.velocities).max())
    assert_allclose(plan.accelerations[1:-1], qdd_numeric,
                    atol=2e-2 * np.abs(plan.accelerations).max())
    assert check_limits(plan, kin.limits) == []
    assert plan.manipulability.min() > 0.05


def test_the_same_plan_gives_the_same_joints_and_the_self_motion_settles():
    path, base, tip, rest = ARMS['panda']
    kin = Kinematics.from_urdf(example_robot_data(path), base, tip)
    rest = np.array(rest)
    start = rest + np.array([0.3, 0.1, -0.3, 0.1, 0.2, -0.1, 0.2])    # off the rest posture
    p0, r0 = kin.forward_pose(start)
    out, back = minimum_jerk(p0, p0 + [0.15, 0.05, 0.1], 0.6), \
        minimum_jerk(p0 + [0.15, 0.05, 0.1], p0, 0.6)
    redundancy = Redundancy(rest_posture=rest)
    orientation = Orientation.held(r0, out[0].size)
    first = to_joint_trajectory(kin, *out, start, orientation=orientation,
                                redundancy=redundancy)
    again = to_joint_trajectory(kin, *out, start, orientation=orientation,
                                redundancy=redundancy)
    assert np.array_equal(first.positions, again.positions)
    assert np.array_equal(first.accelerations, again.accelerations)
    q, qd = start, np.zeros(7)
    starts = []
    for _ in range(100):
        for leg in (out, back):
            plan = to_joint_trajectory(kin, *leg, q, qd, orientation=orientation,
                                       redundancy=redundancy)
            q, qd = plan.positions[-1], plan.velocities[-1]
        starts.append(q)
    change = np.linalg.norm(np.diff(starts, axis=0), axis=1)
    # The self-motion settles in the first cycles (towards the rest posture, within the one
    # dimension the pose leaves free); from then on every cycle starts where the one before.
    assert change[0] > 1e-2
    assert np.all(change[20:] < 1e-8)
    assert np.linalg.norm(starts[-1] - rest) < np.linalg.norm(start - rest)
    assert_allclose(kin.forward(starts[-1]), p0, atol=1e-9)


def test_a_plan_through_a_wrist_singularity_is_refused_saying_where():
    path, base, tip, _ = ARMS['ur5']
    kin = Kinematics.from_urdf(example_robot_data(path), base, tip)
    # wrist_2 = 0 aligns the first and last wrist axes: the wrist is singular there.
    q0 = np.array([0.0, -1.57, 1.57, -1.57, 0.3, 0.0])
    p0, r0 = kin.forward_pose(q0)
    target_q = np.array([0.0, -1.57, 1.57, -1.57, -0.3, 0.0])
    p1, r1 = kin.forward_pose(target_q)
    t, x, v, a = minimum_jerk(p0, p1, 1.0)
    turn = rotation_vector(r1 @ r0.T)
    s = t / 1.0
    shape = 10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5
    rate = 30 * s ** 2 - 60 * s ** 3 + 30 * s ** 4
    curve = 60 * s - 180 * s ** 2 + 120 * s ** 3
    orientation = Orientation(rotation_matrix(np.outer(shape, turn)) @ r0, np.outer(rate, turn),
                              np.outer(curve, turn))
    with pytest.raises(RobotError, match=r'at t=0\.\d+ s the chain is (near a singularity|'
                                         r'singular) at q=.*weakest direction.*below the guard'):
        to_joint_trajectory(kin, t, x, v, a, q0, orientation=orientation)


def test_the_posture_pull_keeps_a_joint_out_of_its_limit_margin():
    path, base, tip, rest = ARMS['panda']
    kin = Kinematics.from_urdf(example_robot_data(path), base, tip)
    q0 = np.array(rest)
    q0[0] = 2.6            # panda_joint1 near its upper limit 2.8973, in the 10 % margin
    p0, r0 = kin.forward_pose(q0)
    t, x, v, a = minimum_jerk(p0, p0, 2.0)          # the hand holds still for 2 s
    held = Orientation.held(r0, t.size)
    free = to_joint_trajectory(kin, t, x, v, a, q0, orientation=held,
                               redundancy=Redundancy(rest_posture=q0, limit_margin=0.0))
    pulled = to_joint_trajectory(kin, t, x, v, a, q0, orientation=held,
                                 redundancy=Redundancy(rest_posture=q0))
    assert np.allclose(free.positions, q0, atol=1e-9)          # no pull: nothing moves
    assert pulled.positions[-1, 0] < 2.6 - 0.02                 # moved away from the limit
    assert_allclose([kin.forward(q) for q in pulled.positions], x, atol=1e-9)


def test_a_plan_too_fast_for_the_panda_is_retimed_to_its_velocity_limits():
    path, base, tip, rest = ARMS['panda']
    kin = Kinematics.from_urdf(example_robot_data(path), base, tip)
    q0 = np.array(rest)
    p0, r0 = kin.forward_pose(q0)
    t, x, v, a = minimum_jerk(p0, p0 + [0.15, 0.1, 0.15], 0.3)      # 25 cm in 0.3 s
    plan = to_joint_trajectory(kin, t, x, v, a, q0, orientation=Orientation.held(r0, t.size))
    assert any(v.quantity == 'velocity' for v in check_limits(plan, kin.limits))
    retimed, scale = retime(plan, kin.limits, 4.0)
    assert 1.0 < scale < 4.0
    assert check_limits(retimed, kin.limits) == []
    assert np.isclose(np.max(np.abs(retimed.velocities) / kin.limits.velocity), 1.0)
    with pytest.raises(LimitError, match='needs .* times its duration'):
        retime(plan, kin.limits, 1.05)


def test_out_of_reach_and_bad_chains_are_named():
    path, base, tip, rest = ARMS['panda']
    kin = Kinematics.from_urdf(example_robot_data(path), base, tip)
    q0 = np.array(rest)
    p0, _ = kin.forward_pose(q0)
    t, x, v, a = minimum_jerk(p0, p0 + [1.5, 0.0, 0.0], 1.0)
    with pytest.raises(UnreachableError, match=r'at t=0\.\d+ s \(sample \d+ of 201\): point '
                                               r'.* m out of reach of the chain panda_link0'):
        to_joint_trajectory(kin, t, x, v, a, q0)
    with pytest.raises(ChainError, match="tip_link 'panda_gripper' is not a link"):
        Kinematics.from_urdf(example_robot_data(path), base, 'panda_gripper')
