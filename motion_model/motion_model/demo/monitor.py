"""The demo's monitor: records what the summary, the metrics and the pictures need, drives the run.

It subscribes only what it reports: the hand (``ee_pose``), the desired path (in trajectory
mode the server's ``cartesian_trajectory``, where a later message replaces the rest of the
previous one from its first point's time; in stream mode ``setpoint``), the arm's
``tracking_error`` and ``joint_states`` (for the GIF), the ``ball``, the ``phase`` marks and
the world's ``events``. The
:class:`Recorder` serves both modes: on the :class:`Monitor`'s node, in a context of its own
watching the processes, or on one more node of the lockstep simulation's executor.
"""

from __future__ import annotations

import math
import time
from typing import Any, Callable, Dict, List, Tuple

from geometry_msgs.msg import PointStamped, PoseStamped, Vector3Stamped
from motion_model.demo.run_log import EventMark, PhaseMark, RunLog, series
from motion_model.nodes._common import stamped_xyz
from motion_model.nodes._spin import default_executor
from motion_model_interfaces.action import ExecuteTask
from motion_model_interfaces.msg import PhaseEvent, WorldEvent
import numpy as np
import rclpy
from rclpy.action import ActionClient
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import JointState
from std_msgs.msg import Header
from trajectory_msgs.msg import MultiDOFJointTrajectory

__all__ = ['Recorder', 'Monitor']

# The recorded streams: topic -> RunLog field.
_STREAMS = {'ee_pose': 'ee', 'setpoint': 'setpoint', 'tracking_error': 'tracking_error',
            'ball': 'ball'}


class Recorder:
    """Subscriptions on `node` that record the run, and the client of ``~/execute_task``.

    Parameters
    ----------
    node : rclpy.node.Node
        The node to subscribe on (its executor spins the callbacks).
    mode : {'trajectory', 'stream'}
        How the server sends the plan: the desired path comes from ``cartesian_trajectory`` or
        from ``setpoint``.
    """

    def __init__(self, node: Node, mode: str = 'trajectory', needs_ball: bool = True) -> None:
        if mode not in ('trajectory', 'stream'):
            raise ValueError(f"mode: expected 'trajectory' or 'stream', got {mode!r}")
        self.mode = mode
        self.needs_ball = needs_ball

        self.node = node
        # Streams: best effort (a slow monitor must never hold up the loop); marks: reliable.
        stream = QoSProfile(depth=200, reliability=ReliabilityPolicy.BEST_EFFORT)
        marks = QoSProfile(depth=200, reliability=ReliabilityPolicy.RELIABLE)
        self.samples: Dict[str, List[Tuple[float, float, float]]] = {t: [] for t in _STREAMS}
        self.phases: List[Tuple[float, str, str, str]] = []
        self.events: List[Tuple[float, str, Tuple[float, float], Tuple[float, float]]] = []
        self.last_mark = time.monotonic()
        self._kinds = {PhaseEvent.START: 'start', PhaseEvent.END: 'end'}
        sub = node.create_subscription
        # The streams serialized (raw): the recorder keeps a stamp and two numbers of each.
        sub(PoseStamped, 'ee_pose', self._recorder('ee_pose', PoseStamped), stream, raw=True)
        if mode == 'stream':
            sub(PoseStamped, 'setpoint', self._recorder('setpoint', PoseStamped), stream,
                raw=True)
        else:
            sub(MultiDOFJointTrajectory, 'cartesian_trajectory', self._on_plan, marks)
        sub(Vector3Stamped, 'tracking_error', self._recorder('tracking_error', Vector3Stamped),
            stream, raw=True)
        sub(PointStamped, 'ball', self._recorder('ball', PointStamped), stream, raw=True)
        self.joint_rows: List[Tuple[float, ...]] = []
        sub(JointState, 'joint_states', self._on_joints, stream)
        sub(PhaseEvent, 'phase', self._on_phase, marks)
        sub(WorldEvent, 'events', self._on_event, marks)
        self.action: ActionClient = ActionClient(node, ExecuteTask,
                                                 '/trajectory_server/execute_task')
        self.goal_type = ExecuteTask.Goal

    def _recorder(self, topic: str, msg_type: Any) -> Callable[[bytes], None]:
        rows = self.samples[topic]

        def record(data: bytes) -> None:
            sample = stamped_xyz(data, msg_type)
            rows.append((sample.stamp.sec + 1e-9 * sample.stamp.nanosec, sample.x, sample.z))
        return record

    def _on_joints(self, msg: JointState) -> None:
        self.joint_rows.append((self._time(msg.header), *msg.position))

    def _on_plan(self, msg: MultiDOFJointTrajectory) -> None:
        """Record a Cartesian plan: it replaces the rest of the previous one from its start."""
        if not msg.points:
            return
        start = self._time(msg.header)
        rows = self.samples['setpoint']
        keep = len(rows)
        while keep > 0 and rows[keep - 1][0] >= start:
            keep -= 1
        del rows[keep:]
        for point in msg.points:
            offset = point.time_from_start
            xyz = point.transforms[0].translation
            rows.append((start + offset.sec + 1e-9 * offset.nanosec, xyz.x, xyz.z))

    @staticmethod
    def _time(header: Header) -> float:
        return float(header.stamp.sec) + 1e-9 * float(header.stamp.nanosec)

    def _on_phase(self, msg: PhaseEvent) -> None:
        self.phases.append((self._time(msg.header), msg.phase, self._kinds.get(msg.kind, '?'),
                            msg.reason))
        self.last_mark = time.monotonic()

    def _on_event(self, msg: WorldEvent) -> None:
        self.events.append((self._time(msg.header), msg.name,
                            (msg.position.x, msg.position.z), (msg.velocity.x, msg.velocity.z)))

    def ready(self) -> bool:
        """Tell whether world, arm and server are up and connected to each other."""
        graph = self.node
        return (self.action.server_is_ready()
                and graph.count_subscribers('ee_pose') >= 3      # world, server, monitor
                and (graph.count_subscribers('joint_trajectory') >= 1   # the arm, or
                     if self.mode == 'trajectory'
                     else graph.count_subscribers('setpoint') >= 2)  # arm, monitor
                and graph.count_subscribers('events') >= 2       # server, monitor
                and graph.count_subscribers('target') >= 1       # server
                and graph.count_subscribers('phase') >= 2        # world, monitor
                and bool(self.samples['ee_pose'])
                and (bool(self.samples['ball']) or not self.needs_ball))

    def log(self, since: float = -math.inf) -> RunLog:
        """Return what was recorded from time ``since`` on [s] as a :class:`RunLog`."""
        def xz(topic: str) -> Any:
            rows = self.samples[topic]
            # Samples arrive nearly in time order: find the window from the end.
            first = len(rows)
            while first > 0 and rows[first - 1][0] >= since:
                first -= 1
            array = np.asarray(rows[first:], dtype=float).reshape(-1, 3)
            return series(array[:, 0], array[:, 1:], topic)

        joint_rows = [row for row in self.joint_rows if row[0] >= since]
        joints = np.asarray(joint_rows, dtype=float).reshape(len(joint_rows), -1)
        return RunLog(ee=xz('ee_pose'), setpoint=xz('setpoint'),
                      tracking_error=xz('tracking_error'), ball=xz('ball'),
                      joints=series(joints[:, 0], joints[:, 1:], 'joints') if joint_rows
                      else RunLog().joints,
                      phases=[PhaseMark(t, p, k, r) for t, p, k, r in self.phases
                              if k in ('start', 'end') and t >= since],
                      events=[EventMark(t, n, np.array(p), np.array(v))
                              for t, n, p, v in self.events if t >= since])


class Monitor:
    """The demo's own node, in a context of its own, recording the run (:class:`Recorder`)."""

    def __init__(self, domain: int, mode: str) -> None:
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.node = rclpy.create_node('juggling_demo_monitor', context=self.context)
        # The nodes' executor (rclpy's EventsExecutor where it exists): the monitor takes some
        # 700 messages a second, and the SingleThreadedExecutor rebuilt its wait set for each,
        # most of the monitor's CPU time.  The monitor has no coroutine callbacks (the reason
        # the trajectory_server does not use it).
        self.executor = default_executor(self.context)
        self.executor.add_node(self.node)
        self.recorder = Recorder(self.node, mode)

    def spin(self, seconds: float = 0.05) -> None:
        """Handle what arrives during ``seconds``.

        All of it, not one callback: the caller's checks (the children alive, the cycles
        finished) then run 20 times a second instead of once per message.
        """
        end = time.monotonic() + seconds
        remaining = seconds
        while remaining > 0.0:
            self.executor.spin_once(timeout_sec=remaining)
            remaining = end - time.monotonic()

    def close(self) -> None:
        """Destroy the node and shut the context down."""
        self.executor.shutdown()
        self.node.destroy_node()
        self.context.try_shutdown()
