"""juggling_world as its own process: a scripted hand tosses, catches, drops, and falls back."""

import math
import time

from geometry_msgs.msg import PointStamped, PoseStamped
from motion_model.nodes._common import LATCHED, PHASE_QOS, point_to_array, pose_stamped
from motion_model.nodes._common import RELIABLE, stamp_to_seconds
from motion_model.sim.world import ball_state
import numpy as np
import pytest
from rclpy.duration import Duration
from ros_harness import config_file, RosProcess, spin_once, TopicCollector, wait_for

pytestmark = pytest.mark.timeout(60)

CATCH_HEIGHT = 0.2
START = np.array([0.3, CATCH_HEIGHT])


def _toss(t, start, duration=0.3, peak_speed=2.5, sideways=-0.15):
    """Hand path of a toss: a half-sine velocity burst up (and to the side), then still."""
    s = min(t, duration) / duration
    up = peak_speed * duration / math.pi * (1.0 - math.cos(math.pi * s))
    side = sideways * 0.5 * (1.0 - math.cos(math.pi * s))
    return start + np.array([side, up])


class Hand:
    """Publish scripted hand poses on `ee_pose` as fast as the loop runs (about 200 Hz)."""

    def __init__(self, node):
        self.node = node
        self.pub = node.create_publisher(PoseStamped, 'ee_pose', RELIABLE)
        self.position = START.copy()

    def move(self, path, duration, until=lambda: False, period=0.005, at=None):
        """Follow `path(t)` (t from 0 [s]) for `duration` [s] or until `until()` holds.

        `at`: (time [s], callable) to call once, mid-motion, at that time.
        """
        clock = self.node.get_clock()
        start = clock.now()
        while True:
            now = clock.now()
            # The position at the stamp's own time, so the world sees a consistent motion.
            t = (now - start).nanoseconds * 1e-9
            if t > duration or until():
                return
            if at is not None and t >= at[0]:
                at[1]()
                at = None
            self.position = np.asarray(path(t), dtype=float)
            self.pub.publish(pose_stamped(now.to_msg(), 'world', self.position))
            end = time.monotonic() + period
            while time.monotonic() < end:
                spin_once(self.node, max(0.0, end - time.monotonic()))

    def hold(self, duration, until=lambda: False):
        here = self.position.copy()
        self.move(lambda t: here, duration, until)


def test_toss_catch_drop_and_fallback_release(domain_id, ros_node, tmp_path):
    from motion_model_interfaces.msg import PhaseEvent, WorldEvent

    events = TopicCollector(ros_node, WorldEvent, 'events')
    balls = TopicCollector(ros_node, PointStamped, 'ball')
    targets = TopicCollector(ros_node, PointStamped, 'target', qos=LATCHED)
    phase_pub = ros_node.create_publisher(PhaseEvent, 'phase', PHASE_QOS)
    names = lambda: [e.name for e in events.messages]  # noqa: E731
    hand = Hand(ros_node)
    # The exact catch target (no simulated camera noise), to compare with the ballistics.
    params = {'catch_height': CATCH_HEIGHT, 'floor_z': -0.3, 'reset_delay_s': 30.0,
              'ball_observation_noise_m': 0.0}

    def phase(name, kind, age_s=0.0):
        msg = PhaseEvent(phase=name, kind=kind)
        msg.header.stamp = (ros_node.get_clock().now() - Duration(seconds=age_s)).to_msg()
        phase_pub.publish(msg)

    with RosProcess('juggling_world', domain_id, tmp_path,
                    params_file=config_file('juggling_world.yaml'), params=params) as world:
        hand.hold(20.0, until=lambda: len(balls.messages) > 5)
        wait_for(ros_node, lambda: len(balls.messages) > 5, 5.0, 'ball positions', [world])
        # The ball sits in the still hand: no event.
        assert names() == []
        assert point_to_array(balls.messages[-1]) == pytest.approx([*START[:1], 0, START[1]])

        # 1. Toss by the acceleration criterion, then wait at the predicted catch point.
        hand.move(lambda t: _toss(t, START), 0.3)
        hand.hold(1.0, until=lambda: targets.messages)
        wait_for(ros_node, lambda: 'toss' in names() and targets.messages, 2.0,
                 'a toss event and a catch target', [world])
        toss = events.messages[0]
        assert toss.name == 'toss'
        assert toss.velocity.z > 1.0, 'released with the upward speed of the hand'
        assert toss.velocity.x < 0.0, 'and with its sideways speed'
        target = targets.messages[-1]
        assert target.point.z == pytest.approx(CATCH_HEIGHT)
        release = np.array([toss.position.x, toss.position.z])
        velocity = np.array([toss.velocity.x, toss.velocity.z])
        arrival = stamp_to_seconds(target.header.stamp) - stamp_to_seconds(toss.header.stamp)
        expected, _ = ball_state(release, velocity, arrival)
        # Stamps are absolute seconds: float64 resolves them to about 0.2 us, i.e. 1 um here.
        np.testing.assert_allclose([target.point.x, target.point.z], expected, atol=1e-5)
        catch_point = np.array([target.point.x, CATCH_HEIGHT])
        origin = hand.position.copy()
        hand.move(lambda t: origin + (catch_point - origin) * min(1.0, t / 0.1), 2.0,
                  until=lambda: 'catch' in names())
        wait_for(ros_node, lambda: 'catch' in names(), 2.0, 'a catch event', [world])
        catch = events.messages[names().index('catch')]
        assert np.hypot(catch.position.x - catch_point[0],
                        catch.position.z - catch_point[1]) <= 0.05 + 1e-9
        assert catch.velocity.z < 0.0, 'caught while descending'
        assert stamp_to_seconds(catch.header.stamp) == pytest.approx(
            stamp_to_seconds(target.header.stamp), abs=0.05)
        # The ball topic followed the parabola between toss and catch.
        t_toss, t_catch = (stamp_to_seconds(m.header.stamp) for m in (toss, catch))
        flying = [m for m in balls.messages
                  if t_toss + 0.02 < stamp_to_seconds(m.header.stamp) < t_catch - 0.02]
        assert len(flying) > 10
        for msg in flying:
            p, _ = ball_state(release, velocity, stamp_to_seconds(msg.header.stamp) - t_toss)
            assert [msg.point.x, msg.point.z] == pytest.approx(p, abs=1e-5)

        # 2. Toss again and walk away: the ball drops below the floor, and lies there until the
        # next toss phase starts.
        start = hand.position.copy()
        hand.move(lambda t: _toss(t, start), 0.3)
        hand.move(lambda t: start + [0.5 * min(1.0, t / 0.1), 0.0], 3.0,
                  until=lambda: 'drop' in names())
        wait_for(ros_node, lambda: 'drop' in names(), 2.0, 'a drop event', [world])
        assert names() == ['toss', 'catch', 'toss', 'drop']
        assert events.messages[-1].position.z == pytest.approx(-0.3)
        hand.hold(0.3)
        assert balls.messages[-1].point.z == pytest.approx(-0.3)
        phase('toss', PhaseEvent.START)
        hand.hold(0.3)
        assert point_to_array(balls.messages[-1]) == pytest.approx(
            [hand.position[0], 0.0, hand.position[1]])
        assert 'the dropped ball is back in the hand' in world.output()

        # 3. A slow upward motion never fires the criterion; the toss phase's end releases it
        # (unless that end is old news) with the hand's velocity at the end's stamp, even when
        # the message comes in after the hand has stopped.
        start = hand.position.copy()
        phase('toss', PhaseEvent.END, age_s=2.0)

        def toss_phase_ended_30_ms_ago():
            assert names() == ['toss', 'catch', 'toss', 'drop']
            phase('toss', PhaseEvent.END, age_s=0.03)

        # The ball leaves the stopped hand slowly and falls back into it.
        hand.move(lambda t: start + [0.0, 0.2 * min(t, 0.3)], 1.3,
                  until=lambda: len(names()) > 5, at=(0.33, toss_phase_ended_30_ms_ago))
        wait_for(ros_node, lambda: len(names()) > 5, 2.0, 'the fallback toss', [world])
        assert names()[4:] == ['toss', 'catch']
        assert events.messages[4].velocity.z == pytest.approx(0.2, abs=0.05)
        assert 'fallback release' in world.output()

        # 4. Outside the toss phase a throwing motion throws nothing; inside it, it throws.
        phase('return', PhaseEvent.START)
        start = hand.position.copy()
        hand.move(lambda t: _toss(t, start, sideways=0.0), 0.6)
        assert len(names()) == 6
        phase('toss', PhaseEvent.START)
        hand.move(lambda t: _toss(t, start, sideways=0.0), 0.6, until=lambda: len(names()) > 6)
        wait_for(ros_node, lambda: len(names()) > 6, 2.0, 'a toss in the toss phase', [world])
        assert names()[6] == 'toss'
        assert events.messages[6].velocity.z > 1.0


def test_a_world_held_up_publishes_late_but_keeps_the_ball_on_time(
        domain_id, ros_node, tmp_path):
    """SIGSTOP the world for 0.4 s mid-flight: the ball's samples and its drop keep their times."""
    import os
    import signal

    from motion_model.sim.world import time_to_height
    from motion_model_interfaces.msg import WorldEvent
    from rclpy.qos import QoSProfile, ReliabilityPolicy

    events = TopicCollector(ros_node, WorldEvent, 'events')
    names = lambda: [e.name for e in events.messages]  # noqa: E731
    balls = []      # (stamp [s], received [s, ROS time], [x, z])

    def on_ball(msg):
        balls.append((stamp_to_seconds(msg.header.stamp),
                      ros_node.get_clock().now().nanoseconds * 1e-9, (msg.point.x, msg.point.z)))
    ball_sub = ros_node.create_subscription(PointStamped, 'ball', on_ball, QoSProfile(
        depth=1000, reliability=ReliabilityPolicy.RELIABLE))
    hand = Hand(ros_node)
    params = {'catch_height': CATCH_HEIGHT, 'floor_z': -0.3, 'reset_delay_s': 30.0,
              'ball_observation_noise_m': 0.0}
    with RosProcess('juggling_world', domain_id, tmp_path,
                    params_file=config_file('juggling_world.yaml'), params=params) as world:
        hand.hold(20.0, until=lambda: len(balls) > 5)
        wait_for(ros_node, lambda: len(balls) > 5, 5.0, 'ball positions', [world])
        hand.move(lambda t: _toss(t, START), 0.3)
        start = hand.position.copy()

        def hold_up():
            os.kill(world.proc.pid, signal.SIGSTOP)
            hand.move(lambda t: start + [0.5 * min(1.0, t / 0.1), 0.0], 0.4)
            os.kill(world.proc.pid, signal.SIGCONT)
        hand.move(lambda t: start, 0.5, until=lambda: 'toss' in names())
        wait_for(ros_node, lambda: 'toss' in names(), 2.0, 'the toss', [world])
        hold_up()
        hand.move(lambda t: start + [0.5, 0.0], 3.0, until=lambda: 'drop' in names())
        wait_for(ros_node, lambda: 'drop' in names(), 2.0, 'the drop', [world])
        spin_for_balls = time.monotonic() + 0.3
        while time.monotonic() < spin_for_balls:
            spin_once(ros_node, 0.05)
    ros_node.destroy_subscription(ball_sub)
    toss, drop = events.messages[names().index('toss')], events.messages[names().index('drop')]
    t_toss, t_drop = stamp_to_seconds(toss.header.stamp), stamp_to_seconds(drop.header.stamp)
    release = np.array([toss.position.x, toss.position.z])
    velocity = np.array([toss.velocity.x, toss.velocity.z])
    # Not slowed down: the ball reaches the floor when ballistics says, held up or not.
    assert t_drop - t_toss == pytest.approx(time_to_height(release, velocity, -0.3), abs=2e-3)
    # Late, but every step of the flight is there (a sample at the first hand pose after each
    # 10 ms step, or computed for the steps the world was held up in), where ballistics puts
    # the ball.
    flight = sorted(b for b in balls if t_toss < b[0] < t_drop)
    stamps = np.array([b[0] for b in flight])
    assert stamps.size > 30 and np.diff(stamps).max() <= 0.025, np.diff(stamps).max()
    for stamp, _, xz in flight:
        expected, _ = ball_state(release, velocity, stamp - t_toss)
        assert list(xz) == pytest.approx(expected, abs=1e-5)
    assert max(received - stamp for stamp, received, _ in flight) > 0.3
