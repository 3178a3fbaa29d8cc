"""The nodes' shared pieces without DDS: parameter tables, messages <-> arrays, the server's stats.

Messages are plain Python objects: nothing here calls rclpy.init or makes a node.
"""

import dataclasses
import math

from builtin_interfaces.msg import Duration, Time
from diagnostic_msgs.msg import DiagnosticStatus
from motion_model import robot
from motion_model.core.execution import (ExecutorConfig, FinishedNotice, PhaseNotice,
                                         RefusedNotice, TargetNotice)
from motion_model.nodes import _server_parameters as server_parameters
from motion_model.nodes._common import (chosen, fed, feeding, joint_trajectory_arrays, Param,
                                        PHASE_QOS, stamped_xyz, STREAM_IN)
from motion_model.nodes._messages import duration_msg, Epoch, ServerMessages
from motion_model.nodes._server_diagnostics import ServerStats
from motion_model_interfaces.msg import PhaseEvent
import numpy as np
from numpy.testing import assert_allclose
import pytest
from rcl_interfaces.msg import ParameterType
from rclpy.qos import DurabilityPolicy, ReliabilityPolicy
from trajectory_msgs.msg import JointTrajectory, JointTrajectoryPoint

TABLE = (
    Param('rate', 50.0, 'Rate [Hz].', (1.0, 100.0), read_only=True, feeds='Settings'),
    Param('gain', 2, 'Gain.', (0, 10), feeds='Settings'),
    Param('mode', 'a', 'Mode.', choices=('a', 'b')),
    Param('names', [''], 'Names.'),
)


class _Node:
    """What chosen() reads of a node: get_parameter(name).value."""

    def __init__(self, **values):
        self._values = values

    def get_parameter(self, name):
        return type('Parameter', (), {'value': self._values[name]})()


def test_a_row_gives_its_descriptor():
    rate, gain, mode, names = (p.descriptor() for p in TABLE)
    assert rate.read_only and rate.description == 'Rate [Hz].'
    assert [(r.from_value, r.to_value, r.step) for r in rate.floating_point_range] \
        == [(1.0, 100.0, 0.0)] and not rate.integer_range
    assert [(r.from_value, r.to_value) for r in gain.integer_range] == [(0, 10)]
    assert not gain.floating_point_range and not gain.read_only
    assert mode.additional_constraints == "one of 'a', 'b'"
    assert not names.floating_point_range and not names.integer_range
    # The type is the default's (rclpy infers it at declaration): the descriptor leaves it.
    assert names.type == ParameterType.PARAMETER_NOT_SET


def test_a_choice_is_checked_against_its_row():
    assert chosen(_Node(mode='b'), TABLE[2]) == 'b'
    with pytest.raises(ValueError, match=r"mode must be one of a, b, got 'c'"):
        chosen(_Node(mode='c'), TABLE[2])


def test_the_rows_that_feed_a_settings_object():
    values = {'rate': 60.0, 'gain': 3, 'mode': 'a', 'other': 1}
    assert feeding(TABLE, 'Settings') == ('rate', 'gain')
    assert fed(TABLE, 'Settings', values) == {'rate': 60.0, 'gain': 3}
    assert fed(TABLE, 'Settings', values, writable_only=True) == {'gain': 3}
    assert fed(TABLE, 'Nothing', values) == {}


def test_the_server_table_feeds_executor_config():
    table = server_parameters.PARAMETERS
    assert len({p.name for p in table}) == len(table)
    # The server derives executes_trajectories from output_mode (not stream), which it owns.
    fields = {f.name for f in dataclasses.fields(ExecutorConfig)} - {'executes_trajectories'}
    feeding_names = set(feeding(table, server_parameters.EXECUTOR))
    assert feeding_names == fields        # every other field has its parameter, and only those
    defaults = {p.name: p.default for p in table}
    config = ExecutorConfig(**fed(table, server_parameters.EXECUTOR, defaults))
    assert config.rate_hz == 200.0 and config.handoff_lead_s == 0.05
    # Taken at configure only (the executor's grid and its random draws): the rest may change.
    assert set(fed(table, server_parameters.EXECUTOR, defaults, writable_only=True)) \
        == fields - {'rate_hz', 'seed', 'max_time_scale'}
    # Each declared range lies within what ExecutorConfig accepts: the one validation is its.
    for p in table:
        if p.feeds == server_parameters.EXECUTOR and p.bounds is not None:
            for value in p.bounds:
                ExecutorConfig(**{**fed(table, server_parameters.EXECUTOR, defaults),
                                  p.name: value, 'pose_silence_stop_s': 0.0,
                                  'tracking_error_stop_m': 0.0})
    assert server_parameters.OUTPUT_MODE in table
    # The joint space's settings: every row that feeds them names a field, and its bounds pass.
    settings = {f.name for f in dataclasses.fields(robot.JointSpaceSettings)}
    joint_space = set(feeding(table, server_parameters.JOINT_SPACE))
    assert joint_space and joint_space <= settings
    for p in table:
        if p.feeds == server_parameters.JOINT_SPACE and p.bounds is not None:
            for value in p.bounds:
                robot.JointSpaceSettings(**{p.name: value})


def test_the_shared_qos_profiles():
    assert STREAM_IN.reliability == ReliabilityPolicy.BEST_EFFORT and STREAM_IN.depth == 10
    assert PHASE_QOS.reliability == ReliabilityPolicy.RELIABLE
    assert PHASE_QOS.durability == DurabilityPolicy.TRANSIENT_LOCAL and PHASE_QOS.depth == 10


def _trajectory(names, points):
    msg = JointTrajectory(joint_names=names)
    msg.points = [JointTrajectoryPoint(positions=q, velocities=qd, accelerations=qdd,
                                       time_from_start=duration_msg(t))
                  for t, q, qd, qdd in points]
    return msg


def test_a_joint_trajectory_as_arrays():
    msg = _trajectory(['elbow', 'shoulder'], [(0.0, [1.0, 2.0], [], []),
                                              (0.5, [1.5, 2.5], [], [])])
    arrays = joint_trajectory_arrays(msg)
    assert arrays.joint_names == ['elbow', 'shoulder']
    assert arrays.times_from_start == [0.0, 0.5]
    assert arrays.positions == [[1.0, 2.0], [1.5, 2.5]]
    assert arrays.velocities is None and arrays.accelerations is None     # left out
    checked = robot.validate_trajectory(('shoulder', 'elbow'), *arrays)
    assert_allclose(checked.positions, [[2.0, 1.0], [2.5, 1.5]])
    full = joint_trajectory_arrays(_trajectory(['a'], [(0.25, [1.0], [0.5], [0.1])]))
    assert full.velocities == [[0.5]] and full.accelerations == [[0.1]]
    # One point with velocities and one without: kept as given, for the check to refuse.
    ragged = _trajectory(['a'], [(0.0, [1.0], [0.5], []), (0.1, [1.0], [], [])])
    with pytest.raises(robot.TrajectoryError):
        robot.validate_trajectory(('a',), *joint_trajectory_arrays(ragged))


def test_the_epoch_keeps_nanoseconds():
    epoch = Epoch(1_700_000_123_456_789_012)
    assert epoch.ns == 1_700_000_123_000_000_000
    stamp = Time()
    epoch.stamp(0.456789012, stamp)
    assert (stamp.sec, stamp.nanosec) == (1_700_000_123, 456_789_012)
    assert epoch.time_of(stamp) == pytest.approx(0.456789012, abs=1e-12)
    assert epoch.time_of(Time()) is None            # unset
    assert duration_msg(1.9999999999) == Duration(sec=2, nanosec=0)
    assert duration_msg(0.02) == Duration(sec=0, nanosec=20_000_000)


def _messages():
    return ServerMessages('world', 'hand', Epoch(5 * 10 ** 9))


def test_trajectories_start_at_the_first_row():
    times = np.array([1.0, 1.02, 1.04])
    positions = np.arange(9.0).reshape(3, 3)
    joint = robot.JointPlan(('shoulder', 'elbow'), times, np.ones((3, 2)), np.zeros((3, 2)),
                            np.zeros((3, 2)))
    cartesian, joints = _messages().trajectories(times, positions, positions + 1, positions + 2,
                                                 joint)
    assert (cartesian.header.stamp.sec, cartesian.header.stamp.nanosec) == (6, 0)
    assert cartesian.header.frame_id == 'world' and cartesian.joint_names == ['hand']
    assert [p.time_from_start.nanosec for p in cartesian.points] == [0, 20_000_000, 40_000_000]
    last = cartesian.points[-1]
    assert (last.transforms[0].translation.x, last.velocities[0].linear.y,
            last.accelerations[0].linear.z) == (6.0, 8.0, 10.0)
    assert joints.joint_names == ['shoulder', 'elbow'] and joints.header.stamp.sec == 6
    assert [list(p.positions) for p in joints.points] == [[1.0, 1.0]] * 3
    assert _messages().trajectories(times, positions, positions, positions, None)[1] is None


def test_holds_are_one_point_at_rest():
    cartesian, joints = _messages().holds(2.5, 0.02, np.array([0.1, 0.0, 0.3]),
                                          ['shoulder', 'elbow'], np.array([0.5, -0.5]))
    for msg in (cartesian, joints):
        assert (msg.header.stamp.sec, msg.header.stamp.nanosec) == (7, 500_000_000)
        assert len(msg.points) == 1 and msg.points[0].time_from_start.nanosec == 20_000_000
    assert cartesian.points[0].transforms[0].translation.z == 0.3
    assert cartesian.points[0].velocities[0].linear.x == 0.0
    assert list(joints.points[0].positions) == [0.5, -0.5]
    assert list(joints.points[0].velocities) == [0.0, 0.0]
    assert _messages().holds(2.5, 0.02, np.zeros(3), [], None)[1] is None


def test_setpoints_reuse_their_messages_and_a_hold_has_zero_velocity():
    messages = _messages()
    pose, twist = messages.setpoint(1.5, np.array([0.1, 0.2, 0.3]), np.array([1.0, 2.0, 3.0]))
    assert pose.pose.position.z == 0.3 and twist.twist.linear.y == 2.0
    assert twist.header.stamp == pose.header.stamp and pose.header.stamp.sec == 6
    again, still = messages.setpoint(1.6, np.zeros(3), None)
    assert again is pose and still is twist
    assert (still.twist.linear.x, still.twist.linear.y, still.twist.linear.z) == (0.0, 0.0, 0.0)


def test_paths_and_phases():
    path = _messages().path(np.array([0.0, 0.5]), np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 2.0]]))
    assert [p.header.stamp.nanosec for p in path.poses] == [0, 500_000_000]
    assert path.poses[1].pose.position.z == 2.0 and path.poses[1].pose.orientation.w == 1.0
    notice = PhaseNotice('end', 'toss', 3, 0.25, 'acceleration', ('end.x', 'end.z'),
                         np.array([0.4, np.inf]))
    event = _messages().phase(notice)
    assert event.kind == PhaseEvent.END and event.phase == 'toss' and event.segment_index == 3
    assert event.conditions[0] == 0.4 and math.isnan(event.conditions[1])
    assert event.header.stamp.nanosec == 250_000_000


def test_server_stats_count_and_report():
    stats = ServerStats()
    stats.tick(0.0, 0.005)
    stats.tick(0.005, 0.005)
    stats.tick(0.020, 0.005)            # 15 ms after the last: more than a period late
    assert stats.tick_overruns == 1
    stats.finished(FinishedNotice(1.0, False, 'safe stop: ee_pose silent', 0, 2, safe_stop=True))
    stats.finished(FinishedNotice(2.0, False, 'refused', 0, 0, refused=True))
    assert (stats.safe_stops, stats.limit_refusals) == (1, 1)
    status = stats.status(3.0, 'active', 'joint_trajectory', True, 'm.json', None, 0, False, 2)
    assert status.level == DiagnosticStatus.ERROR and status.message == 'safe stop: ee_pose silent'
    stats.replans = 10
    running = stats.status(5.0, 'active', 'joint_trajectory', True, 'm.json', 'toss', 1, False, 3)
    assert running.level == DiagnosticStatus.OK and running.message == 'active: running toss'
    values = {v.key: v.value for v in running.values}
    assert values['replans_per_s'] == '5.00' and values['phase'] == 'toss'
    assert values['model_loaded'] == 'true' and values['cycle'] == '1'
    empty = ServerStats().status(0.0, 'inactive', 'x', True, None, None, 4, True, 0)
    assert empty.level == DiagnosticStatus.WARN and empty.message == 'no model loaded'
    waiting = ServerStats().status(0.0, 'active', 'x', True, '', None, 4, True, 0)
    assert waiting.message == 'active: waiting for the arm'
    assert {v.key: v.value for v in waiting.values}['cycle'] == '0'


@pytest.mark.parametrize('frame_id', ['', 'w', 'world', 'abcdefg', 'abcdefgh', 'base_link/ü'])
def test_a_serialized_stamped_message_is_read_without_rclpy_building_it(frame_id):
    from geometry_msgs.msg import PointStamped, PoseStamped, Vector3Stamped
    from rclpy.serialization import serialize_message

    pose = PoseStamped()
    pose.header.stamp.sec, pose.header.stamp.nanosec = 1_798_000_000, 123_456_789
    pose.header.frame_id = frame_id
    pose.pose.position.x, pose.pose.position.y, pose.pose.position.z = 0.5, -0.25, 1e-9
    pose.pose.orientation.w = 1.0
    point = PointStamped(header=pose.header)
    point.point.x, point.point.y, point.point.z = 1.0, 2.0, -3.0
    vector = Vector3Stamped(header=pose.header)
    vector.vector.x, vector.vector.y, vector.vector.z = math.inf, -0.0, 7.5
    for msg, xyz in ((pose, (0.5, -0.25, 1e-9)), (point, (1.0, 2.0, -3.0)),
                     (vector, (math.inf, -0.0, 7.5))):
        read = stamped_xyz(serialize_message(msg), type(msg))
        # Alignment of the doubles after a frame id of any length, exactly.
        assert (read.x, read.y, read.z) == xyz
        assert read.frame_id == frame_id
        assert (read.stamp.sec, read.stamp.nanosec) == (1_798_000_000, 123_456_789)


def test_a_serialized_message_in_another_encoding_is_deserialized():
    import struct

    from geometry_msgs.msg import PoseStamped

    # Big-endian CDR (encapsulation 0x0000), as another middleware may send it.
    data = b'\x00\x00\x00\x00' + struct.pack('>iII', 5, 7, 6) + b'world\x00'
    data += b'\x00' * ((4 - len(data)) % 8)
    data += struct.pack('>7d', 0.5, 0.0, -0.1, 0.0, 0.0, 0.0, 1.0)
    read = stamped_xyz(data, PoseStamped)
    assert (read.stamp.sec, read.stamp.nanosec, read.frame_id) == (5, 7, 'world')
    assert (read.x, read.y, read.z) == (0.5, 0.0, -0.1)


def test_server_stats_count_refused_phases_and_targets():
    stats = ServerStats()
    stats.refused(RefusedNotice('catch', 1.0, 2, "joint 'shoulder': speed"))
    stats.target(TargetNotice(1.5, (2.0, 0.0, 0.0), 'target [2.0, 0.0, 0.0] m is outside'))
    stats.target(TargetNotice(1.6, (0.4, 0.0, -0.1), 'the landed ball', stale=True))
    values = {v.key: v.value for v in stats.status(
        2.0, 'active', 'joint_trajectory', True, 'm.json', 'toss', 3, False, 1).values}
    assert values['phases_refused'] == '1' and values['limit_refusals'] == '1'
    assert values['last_refusal'] == "catch: joint 'shoulder': speed"
    assert values['targets_refused'] == '1' and values['stale_targets'] == '1'
    assert values['last_target_refusal'] == 'target [2.0, 0.0, 0.0] m is outside'
