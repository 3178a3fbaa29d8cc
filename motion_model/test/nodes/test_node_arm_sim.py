"""arm_sim as its own process: it follows joint trajectories (or a setpoint stream) and reports."""

import math
import time

from builtin_interfaces.msg import Duration, Time
from geometry_msgs.msg import PoseStamped, TwistStamped, Vector3Stamped
from motion_model.nodes._common import pose_stamped, pose_to_array, RELIABLE, stamp_to_seconds
from motion_model.nodes._common import twist_stamped, vector3_to_array
from motion_model.sim.arm import forward_kinematics
import numpy as np
import pytest
from ros_harness import config_file, RosProcess, spin_for, spin_once, TopicCollector, wait_for
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint
import yaml

pytestmark = pytest.mark.timeout(60)

with open(config_file('arm_sim.yaml')) as _file:
    # The planar arm's hand [x, z] (y = 0 in its plane).
    HOME = np.array(yaml.safe_load(_file)['/arm_sim']['ros__parameters']['initial_position'])[
        [0, 2]]
GOAL = np.array([0.45, 0.2])
DURATION = 0.8


def _min_jerk(t):
    """Position [m] and velocity [m/s] of a minimum-jerk move from HOME to GOAL at `t` [s]."""
    s = float(np.clip(t / DURATION, 0.0, 1.0))
    shape = 10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5
    rate = (30 * s ** 2 - 60 * s ** 3 + 30 * s ** 4) / DURATION if 0.0 < t < DURATION else 0.0
    return HOME + (GOAL - HOME) * shape, (GOAL - HOME) * rate


def _key(msg):
    return msg.header.stamp.sec, msg.header.stamp.nanosec


def _by_stamp(collector):
    return {_key(m): m for m in collector.messages}


class _Setpoints:
    """The setpoint stream of one test: its two publishers, made once, matched once."""

    def __init__(self, node):
        self.node = node
        self.pose_pub = node.create_publisher(PoseStamped, 'setpoint', RELIABLE)
        self.velocity_pub = node.create_publisher(TwistStamped, 'setpoint_velocity', RELIABLE)
        # New publishers reach the arm only once discovery has matched them, which on a loaded
        # machine can take longer than a step's whole stream: what went before would be lost.
        wait_for(node, lambda: self.pose_pub.get_subscription_count()
                 and self.velocity_pub.get_subscription_count(), 10.0,
                 'the arm to hear the setpoints')

    def stream(self, duration, setpoint):
        """Publish `setpoint(t)` -> (position, velocity) at 200 Hz for `duration` [s]; give t0."""
        node = self.node
        start = time.monotonic()
        t0 = stamp_to_seconds(node.get_clock().now().to_msg())
        while (t := time.monotonic() - start) < duration:
            position, velocity = setpoint(t)
            stamp = node.get_clock().now().to_msg()
            self.velocity_pub.publish(twist_stamped(stamp, 'world', velocity))
            self.pose_pub.publish(pose_stamped(stamp, 'world', position))
            end = time.monotonic() + 0.005
            while time.monotonic() < end:
                spin_once(node, max(0.0, end - time.monotonic()))
        return t0


def test_stream_mode_the_arm_follows_a_setpoint_stream(domain_id, ros_node, tmp_path):
    poses = TopicCollector(ros_node, PoseStamped, 'ee_pose')
    errors = TopicCollector(ros_node, Vector3Stamped, 'tracking_error')
    joints = TopicCollector(ros_node, JointState, 'joint_states')
    with RosProcess('arm_sim', domain_id, tmp_path, params_file=config_file('arm_sim.yaml'),
                    params={'input_mode': 'stream'}) as arm:
        wait_for(ros_node, lambda: len(poses.messages) > 20, 10.0, 'ee_pose', [arm])
        # At rest where the parameters put it, and no error before a setpoint arrived.
        np.testing.assert_allclose(pose_to_array(poses.messages[-1]), [HOME[0], 0, HOME[1]],
                                   atol=1e-6)
        assert errors.messages == []
        setpoints = _Setpoints(ros_node)
        first = len(poses.messages)
        t0 = setpoints.stream(DURATION + 1.0, _min_jerk)
        wait_for(ros_node, lambda: errors.messages, 2.0, 'tracking_error', [arm])

        moving = [m for m in poses.messages[first:]
                  if t0 + 0.1 < stamp_to_seconds(m.header.stamp) < t0 + DURATION - 0.1]
        assert len(moving) > 50
        # Converged: the hand rests on the final setpoint.
        np.testing.assert_allclose(pose_to_array(poses.messages[-1]), [GOAL[0], 0, GOAL[1]],
                                   atol=1e-3)

        pose_at, error_at = _by_stamp(poses), _by_stamp(errors)
        shared = sorted(set(pose_at) & set(error_at))
        assert len(shared) > 100
        held, during = [], []
        for key in shared:
            t = key[0] + 1e-9 * key[1]
            actual = pose_to_array(pose_at[key])[[0, 2]]
            error = vector3_to_array(error_at[key])
            assert error[1] == 0.0, 'the arm moves in the x-z plane'
            if t > t0 + DURATION + 0.1:
                held.append((error[[0, 2]], GOAL - actual))
            elif t0 + 0.1 < t < t0 + DURATION - 0.1:
                during.append((error[[0, 2]], actual, _min_jerk(t - t0)[0]))
        # Holding: desired minus actual, exactly.
        assert len(held) > 20
        for error, expected in held:
            np.testing.assert_allclose(error, expected, atol=1e-12)
        # Moving: actual + error is the commanded path (to the few milliseconds between the
        # test's clock and the arm's).
        plus = np.array([np.linalg.norm(a + e - p) for e, a, p in during])
        assert np.median(plus) < 3e-3

        # joint_states and ee_pose describe the same arm at the same instants.
        joint_at = _by_stamp(joints)
        common = sorted(set(joint_at) & set(pose_at))
        assert len(common) > 100
        for key in common[::10]:
            msg = joint_at[key]
            assert list(msg.name) == ['shoulder', 'elbow']
            np.testing.assert_allclose(forward_kinematics(msg.position, (0.5, 0.45)),
                                       pose_to_array(pose_at[key])[[0, 2]], atol=1e-9)

        # A step of the setpoint: the arm needs time to get there (the dynamics are real), and
        # the error is the setpoint minus the hand, sign included.
        step = np.array([0.40, 0.15])
        first = len(poses.messages)
        setpoints.stream(0.5, lambda t: (step, np.zeros(2)))
        # The arm holds the last setpoint; on a loaded machine its last poses come late.
        wait_for(ros_node, lambda: np.linalg.norm(
            pose_to_array(poses.messages[-1])[[0, 2]] - step) < 1e-3, 5.0, 'the hand at the step',
            [arm])
        pose_at, error_at = _by_stamp(poses), _by_stamp(errors)
        after = [key for key in (_key(m) for m in poses.messages[first:]) if key in error_at]
        samples = [(vector3_to_array(error_at[k])[[0, 2]], pose_to_array(pose_at[k])[[0, 2]])
                   for k in after]
        jumped = [(e, a) for e, a in samples if np.linalg.norm(a - GOAL) > 1e-4]
        assert len(jumped) > 10
        assert np.linalg.norm(jumped[0][0]) > 0.01, 'the hand cannot jump with the setpoint'
        for error, actual in jumped:
            np.testing.assert_allclose(error, step - actual, atol=1e-12)
        np.testing.assert_allclose(samples[-1][1], step, atol=1e-3)

        # An unreachable setpoint is clamped into the reach, with a warning.
        far = np.array([2.0, 0.0])
        setpoints.stream(0.6, lambda t: (far, np.zeros(2)))
        reach = np.linalg.norm(pose_to_array(poses.messages[-1]))
        assert 0.9 < reach < 0.95
        wait_for(ros_node, lambda: 'clamped' in arm.output(), 2.0, 'the clamp warning', [arm])


# -- trajectory mode (the default): a JointTrajectoryController ----------------------------------
def _joint_move(q0, q1, duration, rate_hz=50.0):
    """Return times [s] and positions, velocities, accelerations (k, 2) of a min-jerk move."""
    times = np.arange(0.0, duration + 1e-9, 1.0 / rate_hz)
    s = times / duration
    shape = 10 * s ** 3 - 15 * s ** 4 + 6 * s ** 5
    rate = (30 * s ** 2 - 60 * s ** 3 + 30 * s ** 4) / duration
    accel = (60 * s - 180 * s ** 2 + 120 * s ** 3) / duration ** 2
    delta = np.asarray(q1) - np.asarray(q0)
    return (times, q0 + np.outer(shape, delta), np.outer(rate, delta), np.outer(accel, delta))


def _trajectory(stamp, names, times, positions, velocities=None, accelerations=None):
    msg = JointTrajectory()
    msg.header.stamp = stamp
    msg.joint_names = list(names)
    for k, t in enumerate(times):
        point = JointTrajectoryPoint()
        point.time_from_start = Duration(sec=int(t), nanosec=int(round((t % 1) * 1e9)))
        point.positions = [float(v) for v in positions[k]]
        if velocities is not None:
            point.velocities = [float(v) for v in velocities[k]]
        if accelerations is not None:
            point.accelerations = [float(v) for v in accelerations[k]]
        msg.points.append(point)
    return msg


def _later(node, seconds):
    t = node.get_clock().now().nanoseconds + int(seconds * 1e9)
    return Time(sec=t // 10 ** 9, nanosec=t % 10 ** 9)


def test_the_arm_follows_a_joint_trajectory_as_planned(domain_id, ros_node, tmp_path):
    poses = TopicCollector(ros_node, PoseStamped, 'ee_pose')
    errors = TopicCollector(ros_node, Vector3Stamped, 'tracking_error')
    joints = TopicCollector(ros_node, JointState, 'joint_states')
    pub = ros_node.create_publisher(JointTrajectory, 'joint_trajectory', RELIABLE)
    with RosProcess('arm_sim', domain_id, tmp_path,
                    params_file=config_file('arm_sim.yaml')) as arm:
        wait_for(ros_node, lambda: len(joints.messages) > 20
                 and ros_node.count_subscribers('joint_trajectory') > 0, 10.0, 'the arm', [arm])
        spin_for(ros_node, 0.3)
        assert errors.messages == [], 'no tracking error before a trajectory'
        q0 = np.array(joints.messages[-1].position)
        q1 = q0 + np.array([0.5, -0.6])
        times, q, qd, qdd = _joint_move(q0, q1, DURATION)
        stamp = _later(ros_node, 0.2)
        pub.publish(_trajectory(stamp, ['shoulder', 'elbow'], times, q, qd, qdd))
        t0 = stamp_to_seconds(stamp)
        wait_for(ros_node, lambda: joints.messages and stamp_to_seconds(
            joints.messages[-1].header.stamp) > t0 + DURATION + 0.3, 10.0, 'the move', [arm])
    # Still until the start, then along the plan: the points are reached at their times.
    samples = [(stamp_to_seconds(m.header.stamp), np.array(m.position)) for m in joints.messages]
    before = [p for t, p in samples if t < t0 - 0.02]
    assert before and np.allclose(before[-1], q0, atol=1e-4)
    lag = []
    for t, position in samples:
        if t0 <= t <= t0 + DURATION:
            lag.append(np.max(np.abs(position - np.array(
                [np.interp(t - t0, times, q[:, j]) for j in range(2)]))))
    assert len(lag) > 100
    # Peak joint speed 1.4 rad/s; the feed-forward keeps the arm within a few milliradians.
    assert max(lag) < 5e-3, max(lag)
    np.testing.assert_allclose(samples[-1][1], q1, atol=1e-3)
    # tracking_error: the interpolated reference (in Cartesian space) minus the hand.
    error = np.array([np.linalg.norm(vector3_to_array(m)) for m in errors.messages
                      if t0 <= stamp_to_seconds(m.header.stamp) <= t0 + DURATION])
    assert error.size > 100 and error.max() < 5e-3, error.max()
    np.testing.assert_allclose(pose_to_array(poses.messages[-1])[[0, 2]],
                               forward_kinematics(q1, (0.5, 0.45)), atol=1e-3)


BAD = [
    ('wrong joint names', {'names': ['shoulder', 'wrist']}, 'wrist'),
    ('a joint missing', {'names': ['shoulder']}, 'elbow'),
    ('no points', {'times': []}, 'no points'),
    ('unsorted times', {'times': [0.0, 0.2, 0.1]}, 'time'),
    ('a NaN position', {'nan': True}, "joint 'shoulder' is nan"),
    ('a point with one value too few', {'short': True}, 'values'),
]


@pytest.mark.parametrize('what, change, reason', BAD, ids=[b[0] for b in BAD])
def test_a_bad_trajectory_is_refused_with_its_reason(domain_id, ros_node, tmp_path, what,
                                                     change, reason):
    joints = TopicCollector(ros_node, JointState, 'joint_states')
    pub = ros_node.create_publisher(JointTrajectory, 'joint_trajectory', RELIABLE)
    with RosProcess('arm_sim', domain_id, tmp_path,
                    params_file=config_file('arm_sim.yaml')) as arm:
        wait_for(ros_node, lambda: len(joints.messages) > 5
                 and ros_node.count_subscribers('joint_trajectory') > 0, 10.0, 'the arm', [arm])
        spin_for(ros_node, 0.3)
        q0 = np.array(joints.messages[-1].position)
        times = change.get('times', [0.0, 0.1, 0.2])
        positions = [q0 + 0.1 * k for k in range(len(times))]
        if change.get('nan'):
            positions[1] = np.array([math.nan, 0.0])
        msg = _trajectory(_later(ros_node, 0.05), change.get('names', ['shoulder', 'elbow']),
                          times, positions)
        if change.get('short'):
            msg.points[2].positions = [float(q0[0])]
        pub.publish(msg)
        wait_for(ros_node, lambda: 'joint_trajectory refused' in arm.output(), 5.0,
                 'the refusal', [arm])
        spin_for(ros_node, 0.5)
        line = next(x for x in arm.output().splitlines() if 'joint_trajectory refused' in x)
        assert reason in line, line
        # The arm kept what it had: holding still where it was.
        np.testing.assert_allclose(joints.messages[-1].position, q0, atol=1e-6)
