"""The `phase_segmenter` node: live phase detection on a pose stream, for checking recordings.

A thin adapter over :class:`motion_model.core.segmentation.PhaseStateMachine`, the same state
machine `motion-model train` runs offline over a bag (`segment_recording`), so what this node
shows while a demonstration is recorded is what training will cut from the bag.

Subscribes
    `pose_topic` (geometry_msgs/PoseStamped; sensor-data QoS, or reliable with a deep queue
    when `pose_reliable` is set, for a lossless replay) and `events`
    (motion_model_interfaces/WorldEvent, reliable).
Publishes
    `phase` (motion_model_interfaces/PhaseEvent: START and END of each phase with its
    conditions; reliable, transient local, depth 10, so a late joiner sees the latest
    boundaries and an END is never overwritten by the START that follows it) and `segment`
    (motion_model_interfaces/Segment: each finished demonstration with its samples and
    conditions; reliable).

Times are the poses' header stamps (the receive time for an unstamped pose). A world event is
fed with the first pose stamped at or after the event, as the offline segmentation does; an
event whose time no pose reaches within `event_timeout_s` of its arrival (clocks that disagree)
is fed with the next pose.
"""

from __future__ import annotations

from collections import deque
import math
from typing import Any

from geometry_msgs.msg import PoseStamped
from motion_model.core.segmentation import (Boundary, END, PhaseStateMachine, SampleError,
                                            Segment, TaskSpec)
from motion_model.nodes._common import declare_parameters, default_task_file, Param, PHASE_QOS
from motion_model.nodes._common import pose_to_array, RELIABLE
from motion_model.nodes._spin import run_node
from motion_model_interfaces.msg import PhaseEvent, Segment as SegmentMsg, WorldEvent
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.time import Time

__all__ = ['PhaseSegmenterNode', 'main']

PARAMETERS: tuple[Param, ...] = (
    Param('task_file', '', "Task file (YAML); '': the installed package's "
          'config/juggling_task.yaml.', read_only=True),
    Param('pose_topic', 'tracker/pose_1', 'PoseStamped topic of the hand.', read_only=True),
    Param('pose_reliable', False, 'Subscribe the poses reliably with a 1000-deep queue (for a '
          'lossless replay) instead of with sensor-data QoS.', read_only=True),
    Param('frame_id', '', "Frame of the published conditions and positions; '': the task "
          "file's frame.", read_only=True),
    Param('synchronise', True, "Cyclic task: wait for the last phase's end before the first "
          'phase, so only whole phases are reported.', read_only=True),
    Param('publish_invalid', False, 'Also publish segments that are not demonstrations of their '
          'phase (a timeout, a drop); their END phase event is always published.'),
    Param('event_timeout_s', 0.5, 'Feed a world event with the next pose once it has waited '
          'this long for a pose stamped after it [s].', (0.0, 60.0)),
)
# A lossless replay (`ros2 bag play`, a test): a reliable queue deep enough for bursts.
# Live poses: best effort like the sensor-data profile, but a deep queue, so a busy moment
# (a segment being published) delays poses instead of losing them; a lost pose can move a
# boundary and a segment's samples.
_LIVE_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.BEST_EFFORT,
                       durability=DurabilityPolicy.VOLATILE, history=HistoryPolicy.KEEP_LAST)
_REPLAY_QOS = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE,
                         history=HistoryPolicy.KEEP_LAST)


class PhaseSegmenterNode(Node):
    """Cut a live pose stream into the task's phases; publish boundaries and segments."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('phase_segmenter', **kwargs)
        declare_parameters(self, PARAMETERS)

        path = str(self.get_parameter('task_file').value) or default_task_file()
        self._spec = TaskSpec.load(path)
        self._machine = PhaseStateMachine(
            self._spec, synchronise=bool(self.get_parameter('synchronise').value)
            if self._spec.cyclic else False)
        self._frame_id = str(self.get_parameter('frame_id').value) or self._spec.frame
        # Times fed to the machine are stamps minus this epoch [s] (whole seconds).
        self._epoch: int | None = None
        self._last_time = -math.inf
        # World events waiting for their pose: (time since the epoch, arrival, name) [s].
        self._pending: deque[tuple[float, float, str]] = deque()

        self._phase_pub = self.create_publisher(PhaseEvent, 'phase', PHASE_QOS)
        self._segment_pub = self.create_publisher(SegmentMsg, 'segment', RELIABLE)
        pose_topic = str(self.get_parameter('pose_topic').value)
        qos = _REPLAY_QOS if self.get_parameter('pose_reliable').value else _LIVE_QOS
        self.create_subscription(PoseStamped, pose_topic, self._on_pose, qos)
        self.create_subscription(WorldEvent, 'events', self._on_event, RELIABLE)
        self.get_logger().info(
            f'segmenting {self.resolve_topic_name(pose_topic)} into the phases '
            f'{", ".join(self._spec.phase_names)} of task {self._spec.name!r} from {path}')

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _relative(self, stamp: Any) -> float:
        """Return `stamp` minus the epoch [s], from integer nanoseconds.

        The absolute stamp as a float64 has only 0.2 us resolution, which is enough to move a
        criterion by a sample; relative to the epoch it keeps the nanoseconds.
        """
        if self._epoch is None:
            self._epoch = int(stamp.sec)
        return ((int(stamp.sec) - self._epoch) * 10 ** 9 + int(stamp.nanosec)) * 1e-9

    def _stamp_of(self, msg: Any) -> Any:
        stamp = msg.header.stamp
        return stamp if stamp.sec != 0 or stamp.nanosec != 0 else self.get_clock().now().to_msg()

    def _on_event(self, msg: WorldEvent) -> None:
        self._pending.append((self._relative(self._stamp_of(msg)), self._now(), msg.name))

    def _on_pose(self, msg: PoseStamped) -> None:
        if msg.header.frame_id and msg.header.frame_id != self._frame_id:
            self.get_logger().warning(
                f'poses are in frame {msg.header.frame_id!r}, the task in {self._frame_id!r}: '
                'conditions and criteria are read as if they were the same frame',
                once=True)
        now = self._now()
        t = self._relative(self._stamp_of(msg))
        if t <= self._last_time:
            stamp = self._stamp_of(msg)
            self.get_logger().warning(
                f'pose stamped {stamp.sec}.{stamp.nanosec:09d} s is not after the previous one: '
                'ignored', throttle_duration_sec=5.0)
            return
        timeout = float(self.get_parameter('event_timeout_s').value)
        due = [e for e in self._pending if e[0] <= t + 1e-9 or now - e[1] >= timeout]
        for event in due:
            self._pending.remove(event)
        try:
            outputs = self._machine.update(t, pose_to_array(msg), [e[2] for e in due])
        except SampleError as exc:
            self.get_logger().warning(f'pose ignored: {exc}', throttle_duration_sec=5.0)
            return
        self._last_time = t
        for output in outputs:
            if isinstance(output, Boundary):
                self._publish_boundary(output)
            elif isinstance(output, Segment):
                self._publish_segment(output)

    def _stamp(self, t: float) -> Any:
        epoch = self._epoch if self._epoch is not None else 0
        return Time(nanoseconds=epoch * 10 ** 9 + int(round(t * 1e9))).to_msg()

    def _publish_boundary(self, boundary: Boundary) -> None:
        msg = PhaseEvent(phase=boundary.phase, segment_index=boundary.index,
                         kind=PhaseEvent.END if boundary.kind == END else PhaseEvent.START,
                         reason=boundary.reason, condition_names=list(boundary.condition_names),
                         conditions=[float(v) for v in boundary.conditions])
        msg.header.stamp = self._stamp(boundary.time)
        msg.header.frame_id = self._frame_id
        self._phase_pub.publish(msg)
        if boundary.kind == END:
            self.get_logger().info(
                f'{boundary.phase} #{boundary.index} ended ({boundary.reason}'
                f'{"" if boundary.valid else ", not a demonstration"})')

    def _publish_segment(self, segment: Segment) -> None:
        if not segment.valid and not self.get_parameter('publish_invalid').value:
            return
        msg = SegmentMsg(phase=segment.phase, segment_index=segment.index,
                         reason=segment.reason, duration=segment.duration,
                         variable_names=list(segment.variable_names),
                         time=(segment.times - segment.times[0]).tolist(),
                         positions=segment.positions.ravel().tolist(),
                         condition_names=list(segment.condition_names),
                         conditions=segment.conditions.tolist())
        msg.header.stamp = self._stamp(float(segment.times[0]))
        msg.header.frame_id = self._frame_id
        self._segment_pub.publish(msg)


def main(args: list[str] | None = None) -> None:
    """Run the phase_segmenter node (console script `phase_segmenter`)."""
    run_node(PhaseSegmenterNode, args)


if __name__ == '__main__':
    main()
