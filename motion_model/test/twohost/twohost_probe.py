"""The robot PC's view of the two-host loop: an rclpy node that records it, as JSON.

Runs on the robot PC (``ip netns exec NS python twohost_probe.py --out FILE ...``) beside the
server and the arm. It records the world's ``target`` (from the sensing PC, across the link),
the server's ``cartesian_trajectory``, ``joint_trajectory`` and ``phase``, the world's
``events`` (across the link), how many ``ee_pose`` the arm sent, its ``tracking_error``, and
the tracker's poses (across the link). It waits until every node of both hosts is in its
graph and each of its readers is matched, sends the server an ExecuteTask goal of
``--cycles``, and writes its record when the result comes (exit 0) or after ``--timeout``
(exit 2).

Each target and trajectory carries the DDS sample's source timestamp (when its publisher
wrote it, on the publisher's host) and reception timestamp (when DDS received it here), so
the delays it shows are the publishers' and the link's, not this probe's wait for a core. The
two hosts share the machine's clock here; on two real machines the difference of two such
timestamps is only as good as their clock synchronisation (docs/two-hosts.md). The arrival
times in this process (``time.monotonic()``) order what this probe saw.
"""

import argparse
import json
import math
import signal
import sys
import time

now = time.monotonic


def _stamp_ns(stamp):
    return int(stamp.sec) * 10 ** 9 + int(stamp.nanosec)


def _dds_times(info):
    """Return the sample's [source, reception] timestamps [ns] (publisher's, this host's)."""
    return [int(info['source_timestamp']), int(info['received_timestamp'])]


def run(args):
    """Record a run of ``--cycles`` (see the module's docstring); return the exit code."""
    import rclpy
    from geometry_msgs.msg import PointStamped, PoseStamped, Vector3Stamped
    from motion_model.nodes._common import SENSOR
    from motion_model.nodes.phase_segmenter import PHASE_QOS
    from motion_model_interfaces.action import ExecuteTask
    from motion_model_interfaces.msg import PhaseEvent, WorldEvent
    from rclpy.action import ActionClient
    from rclpy.qos import QoSProfile, ReliabilityPolicy
    from trajectory_msgs.msg import JointTrajectory, MultiDOFJointTrajectory

    stop = []
    signal.signal(signal.SIGINT, lambda *_: stop.append(True))
    signal.signal(signal.SIGTERM, lambda *_: stop.append(True))
    node = rclpy.create_node('twohost_probe')
    record = {'target': [], 'cartesian': [], 'joint': [], 'phase': [], 'events': [],
              'tracking_error': [], 'ee_pose': 0, 'tracker': [0, None, None]}
    deep = QoSProfile(depth=1000, reliability=ReliabilityPolicy.RELIABLE)

    def write(code, **extra):
        record.update(extra, exit=code)
        with open(args.out, 'w') as out:
            json.dump(record, out)
        return code

    def spin(seconds):
        end = now() + seconds
        while not stop and now() < end:
            rclpy.spin_once(node, timeout_sec=min(0.05, max(0.0, end - now())))

    def on_target(msg, info):
        record['target'].append([now(), msg.point.x, msg.point.y, msg.point.z,
                                 _stamp_ns(msg.header.stamp), *_dds_times(info)])

    def on_cartesian(msg, info):
        end = msg.points[-1].transforms[0].translation if msg.points else None
        record['cartesian'].append([now(), _stamp_ns(msg.header.stamp), len(msg.points),
                                    *([end.x, end.y, end.z] if end else [math.nan] * 3),
                                    *_dds_times(info)])

    def on_joint(msg, info):
        record['joint'].append([now(), _stamp_ns(msg.header.stamp), len(msg.points),
                                *_dds_times(info)])

    def on_pose(_):
        record['ee_pose'] += 1

    def on_tracker(_):
        tracker = record['tracker']
        tracker[0] += 1
        tracker[2] = now()
        tracker[1] = tracker[1] or tracker[2]

    node.create_subscription(MultiDOFJointTrajectory, 'cartesian_trajectory', on_cartesian,
                             deep)
    # The server's own QoS for targets: reliable, volatile (no latched history).
    readers = [
        node.create_subscription(PointStamped, 'target', on_target, deep),
        node.create_subscription(JointTrajectory, 'joint_trajectory', on_joint, deep),
        node.create_subscription(PhaseEvent, 'phase', lambda m: record['phase'].append(
            [now(), 'start' if m.kind == PhaseEvent.START else 'end', m.phase,
             _stamp_ns(m.header.stamp)]), PHASE_QOS),
        node.create_subscription(WorldEvent, 'events', lambda m: record['events'].append(
            [now(), m.name, _stamp_ns(m.header.stamp)]), deep),
        node.create_subscription(PoseStamped, 'ee_pose', on_pose, SENSOR),
        node.create_subscription(Vector3Stamped, 'tracking_error', lambda m: record[
            'tracking_error'].append(math.sqrt(m.vector.x ** 2 + m.vector.y ** 2
                                               + m.vector.z ** 2)), SENSOR),
        node.create_subscription(PoseStamped, 'tracker/pose_1', on_tracker, SENSOR)]
    # Subscribers of each topic once every node of both hosts is up, this probe included.
    subscribers = {'ee_pose': 3, 'joint_trajectory': 2, 'target': 2, 'events': 2, 'phase': 2,
                   'tracking_error': 2, 'tracker/pose_1': 2}
    client = ActionClient(node, ExecuteTask, '/trajectory_server/execute_task')
    started = now()

    def connected():
        # Each reader matched in DDS (its own count), not only a writer in the graph: the graph
        # can know of one before DDS has matched it, and over the lossy link this probe once
        # missed the first cycle's 'toss' and 'catch' that way.
        return client.server_is_ready() and all(
            reader.get_publisher_count() >= 1 for reader in readers) and all(
            node.count_subscribers(topic) >= n for topic, n in subscribers.items())

    while not stop and not connected():
        if now() - started > args.timeout:
            return write(2, error='the nodes of both hosts did not connect')
        spin(0.05)
    record['connected_s'] = now() - started
    spin(1.0)   # for the nodes to match each other as they matched this probe
    goal = client.send_goal_async(ExecuteTask.Goal(cycles=args.cycles))
    deadline = now() + args.timeout
    while not stop and not goal.done() and now() < deadline:
        spin(0.05)
    if not goal.done() or not goal.result().accepted:
        return write(2, error='the goal was not accepted')
    record['run_started'] = now()
    result = goal.result().get_result_async()
    while not stop and not result.done() and now() < deadline:
        spin(0.05)
    if not result.done():
        return write(2, error=f'no result after {args.timeout:.0f} s')
    record['run_ended'] = now()
    spin(0.3)   # the last events and phases
    outcome = result.result().result
    node.destroy_node()
    return write(0, outcome={
        'success': bool(outcome.success), 'message': outcome.message,
        'cycles_completed': int(outcome.cycles_completed), 'replans': int(outcome.replans)})


def main(argv=None):
    """Record the robot PC's view of a run; return the exit code."""
    import rclpy
    from rclpy.signals import SignalHandlerOptions

    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--out', required=True)
    parser.add_argument('--cycles', type=int, default=3)
    parser.add_argument('--timeout', type=float, default=90.0)
    args = parser.parse_args(argv)
    rclpy.init(signal_handler_options=SignalHandlerOptions.NO)
    try:
        return run(args)
    finally:
        rclpy.try_shutdown()


if __name__ == '__main__':
    sys.exit(main())
