"""phase_segmenter as its own process: live segmentation equals the offline segmentation.

A virtual performer's recording is replayed as a live pose stream (and its world events);
the node's phase events and segments must be exactly what `segment_recording` and the state
machine give offline on the same samples.
"""

import math
import time

from geometry_msgs.msg import PoseStamped
from motion_model.core.segmentation import (Boundary, END, PhaseStateMachine,
                                            segment_recording, TaskSpec)
from motion_model.nodes._common import PHASE_QOS, point_msg, pose_stamped, stamp_to_seconds
from motion_model.sim.demonstrator import VirtualDemonstrator
import numpy as np
import pytest
from rclpy.qos import QoSProfile, ReliabilityPolicy
from ros_harness import config_file, RosProcess, spin_once, TopicCollector, wait_for

pytestmark = pytest.mark.timeout(90)

SPEED = 2.0          # replay faster than real time: the node sees the recording's stamps
EVENT_LEAD_S = 0.05  # events are published this far (recording time) ahead of their time


def _replay(node, recording, base):
    """Publish the recording's poses and events as if live, stamped base + t [s]."""
    from motion_model_interfaces.msg import WorldEvent

    # A keep-last writer drops what the reader has not acknowledged yet: keep every sample.
    lossless = QoSProfile(depth=len(recording.times), reliability=ReliabilityPolicy.RELIABLE)
    poses = node.create_publisher(PoseStamped, 'tracker/pose_1', lossless)
    events = node.create_publisher(WorldEvent, 'events', lossless)
    wait_for(node, lambda: poses.get_subscription_count() and events.get_subscription_count(),
             10.0, 'the segmenter to subscribe')
    pending = sorted(recording.events, key=lambda e: e[0])
    start = time.monotonic()
    for t, position in zip(recording.times, recording.positions):
        while pending and pending[0][0] <= t + EVENT_LEAD_S:
            event_time, name, where, velocity = pending.pop(0)
            msg = WorldEvent(name=name, position=point_msg(where))
            msg.header.stamp = _stamp(base, event_time)
            events.publish(msg)
        while time.monotonic() - start < t / SPEED:
            spin_once(node, 0.001)
        poses.publish(pose_stamped(_stamp(base, t), 'world', position))


def _stamp(base, t):
    """Return the stamp base + t [s], exact to the nanosecond (base: whole seconds)."""
    from builtin_interfaces.msg import Time

    nanoseconds = int(round(t * 1e9))
    return Time(sec=base + nanoseconds // 10 ** 9, nanosec=nanoseconds % 10 ** 9)


def _same(a, b):
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return a.shape == b.shape and bool(np.all((np.isnan(a) & np.isnan(b))
                                              | (np.abs(a - b) <= 1e-9)))


def test_live_segmentation_matches_the_offline_one(domain_id, ros_node, tmp_path):
    from motion_model_interfaces.msg import PhaseEvent, Segment

    recording = VirtualDemonstrator(seed=3).juggle(2)
    spec = TaskSpec.load(config_file('juggling_task.yaml'))
    expected = [s for s in segment_recording(spec, recording.times, recording.positions,
                                             recording.events) if s.valid]
    assert len(expected) >= 8
    # The boundaries, from the same machine fed the same way segment_recording feeds it.
    machine = PhaseStateMachine(spec)
    boundaries, events = [], sorted(recording.events, key=lambda e: e[0])
    for t, position in zip(recording.times, recording.positions):
        due = [e[1] for e in events if e[0] <= t + 1e-9]
        events = [e for e in events if e[0] > t + 1e-9]
        boundaries += [o for o in machine.update(t, position, due) if isinstance(o, Boundary)]

    phases = TopicCollector(ros_node, PhaseEvent, 'phase', qos=PHASE_QOS)
    segments = TopicCollector(ros_node, Segment, 'segment')
    base = math.floor(time.time()) + 1
    with RosProcess('phase_segmenter', domain_id, tmp_path,
                    params_file=config_file('phase_segmenter.yaml'),
                    params={'task_file': config_file('juggling_task.yaml'),
                            'pose_reliable': True}) as node:
        _replay(ros_node, recording, base)
        wait_for(ros_node, lambda: len(phases.messages) >= len(boundaries), 10.0,
                 f'{len(boundaries)} phase events', [node])
        wait_for(ros_node, lambda: len(segments.messages) >= len(expected), 5.0,
                 f'{len(expected)} segments', [node])

    assert len(phases.messages) == len(boundaries)
    for msg, boundary in zip(phases.messages, boundaries):
        assert (msg.phase, msg.kind == PhaseEvent.END, msg.segment_index, msg.reason) == \
            (boundary.phase, boundary.kind == END, boundary.index, boundary.reason)
        assert stamp_to_seconds(msg.header.stamp) == pytest.approx(base + boundary.time,
                                                                   abs=1e-6)
        assert list(msg.condition_names) == list(boundary.condition_names)
        assert _same(msg.conditions, boundary.conditions), (msg.conditions,
                                                            boundary.conditions)
        assert msg.header.frame_id == 'world'

    assert len(segments.messages) == len(expected)
    for msg, segment in zip(segments.messages, expected):
        assert (msg.phase, msg.segment_index, msg.reason) == \
            (segment.phase, segment.index, segment.reason)
        assert list(msg.variable_names) == ['x', 'z']
        assert list(msg.condition_names) == list(segment.condition_names)
        np.testing.assert_allclose(msg.conditions, segment.conditions, atol=1e-12)
        np.testing.assert_allclose(msg.time, segment.times - segment.times[0], atol=1e-6)
        np.testing.assert_allclose(np.reshape(msg.positions, (-1, 2)), segment.positions,
                                   atol=1e-12)
        assert msg.duration == pytest.approx(segment.duration, abs=1e-6)
        assert stamp_to_seconds(msg.header.stamp) == pytest.approx(base + segment.times[0],
                                                                   abs=1e-6)
