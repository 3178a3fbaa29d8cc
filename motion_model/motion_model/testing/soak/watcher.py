"""The soak's node: what it counts and checks on the loop's topics, and what it sends.

A node in an rclpy context of its own (:class:`Watcher`): it subscribes ``phase``, ``events``,
``joint_trajectory`` and ``cartesian_trajectory`` (every plan checked against the limits on
arrival, :mod:`motion_model.testing.soak.checks`), ``ee_pose`` and the recording's tracker pose
(only counted); it publishes ``target`` and ``tracking_error``, calls ``~/load_model`` and is
the ``~/execute_task`` client that :class:`motion_model.testing.soak.goals.Goals` sends goals
with.
"""

from __future__ import annotations

import math
import pathlib
from typing import Any, Callable, Dict, List, Sequence, Tuple

from geometry_msgs.msg import PointStamped, PoseStamped, Vector3Stamped
from motion_model.nodes._common import PHASE_QOS, RELIABLE
from motion_model.testing.soak.checks import (beyond_limits, hand_beyond_limits,
                                              interpolated_peaks, SPLINE_TOLERANCE_RAD,
                                              SPLINE_TOLERANCE_RATIO)
from motion_model.testing.soak.schedule import Fault
from motion_model_interfaces.action import ExecuteTask
from motion_model_interfaces.msg import PhaseEvent, WorldEvent
from motion_model_interfaces.srv import LoadModel
import rclpy
from rclpy.action import ActionClient
from rclpy.client import Client
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import qos_profile_sensor_data
from trajectory_msgs.msg import JointTrajectory, MultiDOFJointTrajectory

__all__ = ['Watcher']


class Watcher:
    """The soak's node, in a context of its own: what it counts, checks, sends and asks.

    Subscribes ``phase``, ``events``, ``joint_trajectory`` (every point checked against the
    URDF's limits on arrival), ``cartesian_trajectory`` (against the hand's), ``ee_pose`` and
    the recording's tracker pose on `tracker_topic` (only their arrivals); publishes
    ``target`` and ``tracking_error``; the client of ``~/execute_task`` and ``~/load_model``.
    It keeps counts and times only: a 30-minute soak must not grow here. `clock` gives the
    seconds since the run started.
    """

    def __init__(self, domain: int, kinematics: Any, clock: Callable[[], float],
                 last_phase: str, cycle_reasons: Sequence[str],
                 hand_limits: Tuple[float, float], tracker_topic: str) -> None:
        self.clock = clock      # seconds since the run started
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node('soak_watcher', context=self.context)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self.kinematics = kinematics
        self.hand_limits = hand_limits
        self.catches: List[float] = []
        self.tosses: List[float] = []
        self.cycles: List[float] = []
        self.counts = {'toss': 0, 'catch': 0, 'drop': 0}
        self.phase_running = False
        self.last_mark = 0.0
        self.tracker_poses = 0
        self.ee_poses = 0
        self.tracker_waiting: List[Fault] = []
        self.limits: Dict[str, Any] = {
            'messages': 0, 'points': 0, 'points_beyond': 0, 'messages_beyond': 0,
            'hand_messages': 0, 'hand_limits': list(hand_limits),
            'examples': [], 'interpolated_beyond_messages': 0,
            'interpolated_excursion_rad': -math.inf, 'interpolated_speed_ratio': 0.0}
        # A cycle is over when its last phase ends by one of its criteria (not 'stopped').
        self._last_phase = last_phase
        self._cycle_reasons = frozenset(cycle_reasons)
        self.end_reasons: Dict[str, int] = {}
        node = self.node
        node.create_subscription(PhaseEvent, 'phase', self._on_phase, PHASE_QOS)
        node.create_subscription(WorldEvent, 'events', self._on_event, RELIABLE)
        node.create_subscription(JointTrajectory, 'joint_trajectory', self._on_trajectory,
                                 RELIABLE)
        node.create_subscription(MultiDOFJointTrajectory, 'cartesian_trajectory',
                                 self._on_hand_trajectory, RELIABLE)
        node.create_subscription(PoseStamped, tracker_topic, self._on_tracker_pose,
                                 qos_profile_sensor_data, raw=True)
        # Only counted (raw: nothing deserialized): when the arm reports again after a fault.
        node.create_subscription(PoseStamped, 'ee_pose', self._on_ee_pose,
                                 qos_profile_sensor_data, raw=True)
        self._target_pub = node.create_publisher(PointStamped, 'target', RELIABLE)
        self._error_pub = node.create_publisher(Vector3Stamped, 'tracking_error', RELIABLE)
        self.action: ActionClient = ActionClient(node, ExecuteTask,
                                                 '/trajectory_server/execute_task')
        self.goal_type = ExecuteTask.Goal
        self._load_model: Client = node.create_client(LoadModel, '/trajectory_server/load_model')

    def spin(self, seconds: float = 0.02) -> None:
        """Handle what arrived, for at most `seconds`."""
        self.executor.spin_once(timeout_sec=seconds)

    def close(self) -> None:
        """Destroy the node and shut its context down."""
        self.executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()

    def publish_target(self, x: float, z: float) -> None:
        """Publish a catch target ``[x, z]`` [m] in the world frame."""
        msg = PointStamped()
        msg.header.frame_id = 'world'       # stamp zero: keep the planned end time
        msg.point.x, msg.point.z = float(x), float(z)
        self._target_pub.publish(msg)

    def publish_tracking_error(self, x: float, z: float) -> None:
        """Publish a tracking error ``[x, z]`` [m] stamped now."""
        msg = Vector3Stamped()
        msg.header.frame_id = 'world'
        msg.header.stamp = self.node.get_clock().now().to_msg()
        msg.vector.x, msg.vector.z = float(x), float(z)
        self._error_pub.publish(msg)

    def load_model(self, path: pathlib.Path) -> Any:
        """Ask the server to load a model file; return the future of its answer."""
        return self._load_model.call_async(LoadModel.Request(path=str(path)))

    def loop_ready(self) -> bool:
        """Tell whether world, arm and server are up and connected."""
        node = self.node
        return (self.action.server_is_ready() and self._load_model.service_is_ready()
                and node.count_subscribers('ee_pose') >= 2            # world, server
                and node.count_publishers('ee_pose') >= 1             # arm
                and node.count_subscribers('joint_trajectory') >= 2   # arm, this node
                and node.count_subscribers('target') >= 1             # server
                and node.count_subscribers('phase') >= 2)             # world, this node

    def _on_phase(self, msg: PhaseEvent) -> None:
        start = msg.kind == PhaseEvent.START
        self.phase_running = start
        self.last_mark = self.clock()
        if not start and msg.phase == self._last_phase:
            self.end_reasons[msg.reason] = self.end_reasons.get(msg.reason, 0) + 1
            if msg.reason in self._cycle_reasons:
                self.cycles.append(self.clock())

    def _on_event(self, msg: WorldEvent) -> None:
        if msg.name in self.counts:
            self.counts[msg.name] += 1
        if msg.name == 'catch':
            self.catches.append(self.clock())
        elif msg.name == 'toss':
            self.tosses.append(self.clock())

    def _on_ee_pose(self, data: bytes) -> None:
        self.ee_poses += 1

    def _on_tracker_pose(self, data: bytes) -> None:
        self.tracker_poses += 1
        if self.tracker_waiting:
            now = self.clock()
            for fault in [f for f in self.tracker_waiting if f.ended_s <= now]:
                fault.resume_tracker_s = now - fault.ended_s
                self.tracker_waiting.remove(fault)

    def _on_trajectory(self, msg: JointTrajectory) -> None:
        self.limits['messages'] += 1
        self.limits['points'] += len(msg.points)
        points, text = beyond_limits(msg, self.kinematics)
        if points:
            self._beyond(points, text)
        # What a controller's spline between the points reaches: the server checks it too (at
        # its controller_rate_hz), so a trajectory beyond the limits here fails the soak.
        peaks = interpolated_peaks(msg, self.kinematics)
        if peaks is not None:
            limits = self.limits
            limits['interpolated_excursion_rad'] = max(limits['interpolated_excursion_rad'],
                                                       peaks[0])
            limits['interpolated_speed_ratio'] = max(limits['interpolated_speed_ratio'],
                                                     peaks[1])
            if peaks[0] > SPLINE_TOLERANCE_RAD or peaks[1] > 1.0 + SPLINE_TOLERANCE_RATIO:
                limits['interpolated_beyond_messages'] += 1

    def _on_hand_trajectory(self, msg: MultiDOFJointTrajectory) -> None:
        self.limits['hand_messages'] += 1
        points, text = hand_beyond_limits(msg, *self.hand_limits)
        if points:
            self._beyond(points, text)

    def _beyond(self, points: int, text: str) -> None:
        self.limits['points_beyond'] += points
        self.limits['messages_beyond'] += 1
        if len(self.limits['examples']) < 5:
            self.limits['examples'].append(text)
