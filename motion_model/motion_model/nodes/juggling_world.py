"""The `juggling_world` node: the ball of the one-ball juggling task, as a ROS node.

A thin adapter over :class:`motion_model.sim.world.JugglingWorld`. The hand is whatever
publishes `ee_pose` (the simulated arm, or a tracker remapped onto it); the world is stepped
with each hand pose at the pose's stamp. The hand's velocity and acceleration (the toss
criterion, the release velocity) are estimated by the causal differentiator of the task file
(`task_file`), the one the virtual performer's world, the segmenter and the trajectory server
see the hand through, so a toss is judged alike everywhere (`use_task_filter` false: the
world's own low-pass differences at `filter_cutoff_hz`).

Subscribes
    `ee_pose` (geometry_msgs/PoseStamped, best effort: matches reliable and sensor-data
    publishers), `phase` (motion_model_interfaces/PhaseEvent, reliable, transient local: a
    toss end published while the world was still being discovered still arrives).
Publishes
    `events` (motion_model_interfaces/WorldEvent, reliable: toss, catch, drop), `ball`
    (geometry_msgs/PointStamped once per step of world time, 1 / `rate_hz`, reliable depth 100,
    so reliable and best-effort subscribers both match), `target` (geometry_msgs/PointStamped,
    latched: where the flying ball crosses the catch height; the header stamp is the predicted
    arrival time; published at the toss, whenever the prediction moves by more than
    `target_tolerance` (looked at once per step), and at least every `target_period_s` while
    the ball flies, since a listener may get the first target before the toss event that
    tells it the ball flies). With `ball_observation_noise_m` > 0 the target is not the exact
    crossing but the prediction of a simulated camera
    (:class:`motion_model.sim.ball_observer.BallObserver`: the ball seen once per step with
    noise, a ballistic least-squares fit), which moves as the ball flies.

The phases the trajectory server (or the segmenter) reports on `phase` shape the world's
rules (:mod:`motion_model.sim.world_rules`: the fallback release at the END of `toss_phase`,
the criterion armed only within it, a dropped ball back in the hand at its START). Hand poses
and phase events are applied in the order of their stamps, `sync_delay_s` after them, so a
boundary that arrives after later poses (a loaded machine) still acts at its own time; the
world's outputs are stamped with the times they happened. A phase event stamped more than
`max_phase_age_s` ago (a late joiner's history) is ignored.

World time is the hand's stamps, or while no hand pose comes (`hand_timeout_s`) the wall
clock, and the flight is exact (ballistic) over any interval. A node starved of CPU catches up
when it runs again, an instant at a time and in steps of at most 1 / `rate_hz` without hand
poses, sampling the ball (its `ball` message, the camera's view, the target's update) once
per step of world time: its outputs come late, but at their own times and all of them.
"""

from __future__ import annotations

import math
from typing import Any

from geometry_msgs.msg import PointStamped, PoseStamped
from motion_model.core.segmentation import CausalDifferentiator, TaskSpec
from motion_model.nodes._common import declare_parameters, default_task_file, fed, feeding
from motion_model.nodes._common import LATCHED
from motion_model.nodes._common import Param, PHASE_QOS, point_msg, point_stamped, stamped_xyz
from motion_model.nodes._common import RELIABLE, STREAM_IN
from motion_model.nodes._spin import run_node
from motion_model.sim.ball_observer import BallObserver
from motion_model.sim.errors import SimError
from motion_model.sim.world import (ball_state, BallState, CatchTarget, GRAVITY, JugglingWorld,
                                    WorldParams)
from motion_model.sim.world_rules import hand_differentiator, Happening, PhaseRules
from motion_model.sim.world_rules import WorldTimeline
from motion_model_interfaces.msg import PhaseEvent, WorldEvent
import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.time import Time

__all__ = ['JugglingWorldNode', 'main']

_WORLD, _RULES = 'WorldParams', 'PhaseRules'
# A world held up longer than this many steps publishes the ball's flight only from then on.
_MAX_FILLED_STEPS = 1000
# The ball: reliable, and deep enough for the samples a world held up for a second catches up
# with in one go (a reliable writer drops its oldest unacknowledged sample when it is full).
_BALL_QOS = QoSProfile(depth=100, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.VOLATILE, history=HistoryPolicy.KEEP_LAST)
# The rows that feed WorldParams and PhaseRules set their fields of the same names.
PARAMETERS: tuple[Param, ...] = (
    Param('catch_radius', 0.05, 'The descending ball is caught when the hand is this close [m].',
          (1e-3, 1.0), feeds=_WORLD),
    Param('catch_height', -0.14, 'Height at which the catch target is predicted [m]: where the '
          'demonstrations caught (the mean end.z of the catch phase); NaN: the '
          "hand's current height, which moves the target with every move of the hand.",
          feeds=_WORLD),
    Param('floor_z', -0.5, 'The flying ball is dropped below this height [m].',
          (-100.0, 100.0), feeds=_WORLD),
    Param('toss_acceleration_threshold', -12.0, "Toss criterion: release when the hand's "
          'vertical acceleration falls below this [m/s^2] (negative).', (-1000.0, -1e-3),
          feeds=_WORLD),
    Param('min_toss_duration_s', 0.05, 'Debounce: the criterion counts only this long after the '
          'upward motion started [s].', (0.0, 10.0), feeds=_WORLD),
    Param('toss_start_velocity', 0.05, 'Upward hand speed that starts the toss clock [m/s].',
          (-10.0, 10.0), feeds=_WORLD),
    Param('min_release_velocity_z', 0.3, 'The criterion also needs at least this upward hand '
          'speed [m/s].', (0.0, 100.0), feeds=_WORLD),
    Param('reset_delay_s', 1.0, 'After a drop the ball is back in the hand after this delay '
          '[s].', (0.0, 3600.0), feeds=_WORLD),
    # Its change needs a new JugglingWorld (the world's estimators are built with it).
    Param('filter_cutoff_hz', 25.0, 'With use_task_filter false: cut-off of the low-pass on the '
          "hand's differenced velocity and acceleration [Hz].", (0.1, 1000.0), read_only=True,
          feeds=_WORLD),
    Param('gravity', GRAVITY, "The ball's acceleration along -z [m/s^2]: Earth's, or a "
          "retargeted task's (the demo's robots scale it with the task's accelerations).",
          (0.01, 100.0), read_only=True, feeds=_WORLD),
    Param('rate_hz', 100.0, "The world's steps per second of world time [Hz]: the `ball` "
          'topic, the simulated camera and the flight without hand poses (integrated in such '
          'steps, also when the node was held up) go at this rate.', (1.0, 2000.0),
          read_only=True),
    Param('frame_id', 'world', 'Frame of `ball`, `target` and `events` (the hand poses are read '
          'in it).', read_only=True),
    Param('ball_observation_noise_m', 0.0, '0: the catch target is exact. > 0: it is '
          'predicted, like a camera would, from the ball seen at rate_hz with this much '
          'Gaussian noise per axis [m]: off by centimetres just after the toss, converging as '
          'the ball flies.', (0.0, 1.0), read_only=True),
    Param('ball_observation_seed', 0, 'Seed of the observation noise.', read_only=True),
    Param('use_task_filter', True, "Estimate the hand's velocity and acceleration with the task "
          "file's causal differentiator; false: low-pass differences at filter_cutoff_hz.",
          read_only=True),
    Param('task_file', '', "Task file whose `filter` settings estimate the hand's motion; '': "
          "the installed package's config/juggling_task.yaml.", read_only=True),
    Param('hand_outlier_gate', False, "Keep the task filter's tracker-glitch gate (for a tracked "
          'human hand); false: no gate (a simulated hand).', read_only=True),
    Param('toss_phase', 'toss', 'Name of the phase whose end releases the ball if the criterion '
          'has not fired.', feeds=_RULES),
    Param('release_on_phase_end', True, 'Release the ball at the end of `toss_phase` when it is '
          'still in the hand.', feeds=_RULES),
    Param('criterion_only_in_toss_phase', True, 'Once phase events arrive, the acceleration '
          'criterion releases the ball only once per `toss_phase`, between its START and its '
          'END.', feeds=_RULES),
    Param('sync_delay_s', 0.05, 'Hand poses and phase events are applied in stamp order this '
          'long after their stamp, so a phase boundary that arrives late still acts at its time '
          '[s].', (0.0, 1.0)),
    Param('max_phase_age_s', 0.5, 'A phase event stamped longer ago than this is ignored [s].',
          (0.0, 60.0)),
    Param('hand_timeout_s', 0.1, 'Without a hand pose for this long, the flight goes on with '
          'the hand where it was last seen [s].', (1e-3, 60.0)),
    Param('target_period_s', 0.05, 'While the ball flies, republish `target` at least this '
          'often [s] (0: only when it moves).', (0.0, 10.0)),
    Param('target_tolerance', 1e-3, 'Republish `target` when the prediction moves more than '
          'this [m] (or its arrival time by more than this many seconds).', (0.0, 1.0)),
)


class JugglingWorldNode(Node):
    """The juggling world: ball flight, toss/catch/drop events and the catch target."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('juggling_world', **kwargs)
        declare_parameters(self, PARAMETERS)
        self._world = JugglingWorld(self._world_params({}))
        noise = float(self.get_parameter('ball_observation_noise_m').value)
        self._observer = (BallObserver(noise, seed=int(
            self.get_parameter('ball_observation_seed').value),
            gravity=self._world.params.gravity) if noise > 0.0 else None)
        differentiator: CausalDifferentiator | None = None
        if self.get_parameter('use_task_filter').value:
            path = str(self.get_parameter('task_file').value) or default_task_file()
            differentiator = hand_differentiator(
                TaskSpec.load(path).filter_spec,
                bool(self.get_parameter('hand_outlier_gate').value))
        self._timeline = WorldTimeline(self._world, self._phase_rules(), differentiator)
        self._frame_id = str(self.get_parameter('frame_id').value)
        # World time is ROS time minus this epoch [s] (whole seconds), computed from integer
        # nanoseconds: an absolute time as a float64 resolves only 0.2 us.
        self._epoch = self.get_clock().now().nanoseconds // 10 ** 9
        self._last_pose_time = -math.inf   # world time at which the last hand pose arrived [s]
        self._last_target: CatchTarget | None = None
        self._last_target_sent = -math.inf   # when it was published (node time) [s]
        # The world's step [s]: the ball is sampled (published, seen by the camera) once per
        # step of world time, and a flight without hand poses is integrated in such steps, so
        # that a starved node catches up late but complete.
        self._step_s = 1.0 / float(self.get_parameter('rate_hz').value)
        self._next_sample = -math.inf        # world time of the next ball sample [s]

        self._events_pub = self.create_publisher(WorldEvent, 'events', RELIABLE)
        self._ball_pub = self.create_publisher(PointStamped, 'ball', _BALL_QOS)
        self._target_pub = self.create_publisher(PointStamped, 'target', LATCHED)
        # Serialized (raw): at the arm's rate the node reads the stamp and the position only.
        self.create_subscription(PoseStamped, 'ee_pose', self._on_hand, STREAM_IN, raw=True)
        # Reliable, transient local: a toss end published before discovery completed arrives.
        self.create_subscription(PhaseEvent, 'phase', self._on_phase, PHASE_QOS)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        rate = float(self.get_parameter('rate_hz').value)
        self.create_timer(1.0 / rate, self._on_timer)
        world = self._world.params
        self.get_logger().info(
            f'juggling world ready: catch radius {world.catch_radius:.4g} m, floor '
            f'{world.floor_z:.4g} m, toss below {world.toss_acceleration_threshold:.4g} m/s^2, '
            f'gravity {world.gravity:.4g} m/s^2, {rate:g} Hz')

    # -- parameters -------------------------------------------------------------------------
    def _world_params(self, overrides: dict[str, float]) -> WorldParams:
        """Build WorldParams from the declared parameters, with `overrides` applied."""
        values = {name: float(overrides.get(name, self.get_parameter(name).value))
                  for name in feeding(PARAMETERS, _WORLD)}
        height = values.pop('catch_height')
        return WorldParams(catch_height=None if math.isnan(height) else height, **values)

    def _phase_rules(self, overrides: dict[str, Any] | None = None) -> PhaseRules:
        """Build the phase rules from the declared parameters, with `overrides` applied."""
        values = {name: (overrides or {}).get(name, self.get_parameter(name).value)
                  for name in feeding(PARAMETERS, _RULES)}
        return PhaseRules(toss_phase=str(values['toss_phase']),
                          release_on_phase_end=bool(values['release_on_phase_end']),
                          criterion_only_in_toss_phase=bool(
                              values['criterion_only_in_toss_phase']))

    def _on_set_parameters(self, params: list[Any]) -> SetParametersResult:
        changes = fed(PARAMETERS, _WORLD, {p.name: p.value for p in params})
        try:
            new = self._world_params(changes) if changes else None
        except SimError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        # The world and the rules read their parameters at every step: a change applies from
        # the next one.
        if new is not None:
            self._world.params = new
        rule_changes = fed(PARAMETERS, _RULES, {p.name: p.value for p in params})
        if rule_changes:
            self._timeline.rules = self._phase_rules(rule_changes)
        return SetParametersResult(successful=True)

    # -- time -------------------------------------------------------------------------------
    def _world_time(self, stamp: Any) -> float:
        return ((int(stamp.sec) - self._epoch) * 10 ** 9 + int(stamp.nanosec)) * 1e-9

    def _stamp(self, world_time: float) -> Any:
        return Time(nanoseconds=self._epoch * 10 ** 9 + int(round(world_time * 1e9))).to_msg()

    def _now(self) -> float:
        return (self.get_clock().now().nanoseconds - self._epoch * 10 ** 9) * 1e-9

    # -- callbacks --------------------------------------------------------------------------
    def _on_hand(self, data: bytes) -> None:
        pose = stamped_xyz(data, PoseStamped)
        stamped = pose.stamp.sec != 0 or pose.stamp.nanosec != 0
        now = self._now()
        t = self._world_time(pose.stamp) if stamped else now
        self._last_pose_time = now
        self._timeline.add_hand(t, np.array((pose.x, pose.y, pose.z)))
        self._advance(now)

    def _on_phase(self, msg: PhaseEvent) -> None:
        stamped = msg.header.stamp.sec != 0 or msg.header.stamp.nanosec != 0
        now = self._now()
        t = self._world_time(msg.header.stamp) if stamped else now
        if now - t > float(self.get_parameter('max_phase_age_s').value):
            return   # a late joiner's history
        self._timeline.add_phase(t, msg.phase, msg.kind == PhaseEvent.START)
        self._advance(now)

    def _on_timer(self) -> None:
        now = self._now()
        self._advance(now)
        world = self._world
        horizon = now - float(self.get_parameter('sync_delay_s').value)
        if (world.state is BallState.FLYING and world.time is not None
                and not self._timeline.pending
                and now - self._last_pose_time
                > float(self.get_parameter('hand_timeout_s').value)):
            # No hand poses: the ball still falls (and drops), the hand stays where it was,
            # over the time that passed, a step at a time.
            while world.time < horizon and world.state is BallState.FLYING:
                self._publish(self._timeline.step(min(world.time + self._step_s, horizon),
                                                  world.hand_position, still=True))
                self._sample_ball()

    def _sample_ball(self) -> None:
        """Publish the ball (and show it to the camera) once per step of world time.

        Sampled at the first instant at or after each step's time; when the world jumped over
        steps (no hand poses meanwhile, a node held up), the ball's flight at the steps it
        jumped over, exact from the release, comes first.
        """
        world = self._world
        now = world.time
        if now is None or now < self._next_sample:
            return
        step = self._step_s
        last_step = math.floor(now / step) * step
        release = world.last_release
        if world.state is BallState.FLYING and release is not None:
            t = max(self._next_sample, math.ceil(release.time / step) * step)
            for _ in range(_MAX_FILLED_STEPS):
                if t >= last_step - 1e-9:
                    break
                position, _ = ball_state(release.position, release.velocity, t - release.time,
                                         world.params.gravity)
                self._show_ball(t, position)
                t += step
        self._show_ball(now, world.ball_position)
        self._next_sample = last_step + step
        if world.state is BallState.FLYING:
            self._update_target(periodic=True)

    def _show_ball(self, t: float, position: np.ndarray) -> None:
        """Publish the ball at world time `t` [s]; the camera sees it if it flies."""
        self._ball_pub.publish(point_stamped(self._stamp(t), self._frame_id, position))
        observer = self._observer
        if observer is not None and self._world.state is BallState.FLYING and (
                observer.last_time is None or t > observer.last_time):
            observer.observe(t, position)

    # -- the time line ------------------------------------------------------------------------
    def _advance(self, now: float) -> None:
        """Apply the queued poses and phase boundaries older than `sync_delay_s`, in time order.

        A phase boundary is stamped when the server decided it; holding the poses back a little
        lets a boundary that arrives after later poses still take effect at its own time, so the
        fallback release throws with the hand's velocity at the end of the toss, not at the
        moment the message got through.  One instant at a time, the ball sampled after each: a
        node that was starved applies what queued up meanwhile, and the ball's samples and the
        camera's view of it come late, but at their own times.  `now`: node time [s].
        """
        horizon = now - float(self.get_parameter('sync_delay_s').value)
        timeline = self._timeline
        while True:
            due = timeline.next_time
            if due is None or due > horizon:
                return
            self._publish(timeline.advance(due))
            self._sample_ball()

    def _publish(self, happened: list[Happening]) -> None:
        """Publish and log what the time line did; a toss, catch or drop updates the target.

        (Between events the target follows the ball's samples, :meth:`_sample_ball`.)
        """
        for item in happened:
            if item.error is not None:
                self.get_logger().warning(f'hand pose ignored: {item.error}')
            elif item.reset:
                self.get_logger().info('toss phase started: the dropped ball is back in the hand')
                continue
            event = item.event
            if event is None:
                continue
            if item.fallback:
                self.get_logger().info(
                    'toss phase ended before the acceleration criterion fired: released the '
                    f"ball with the hand's velocity {np.round(event.velocity, 3).tolist()} m/s "
                    f'(fallback release {self._timeline.fallback_releases})')
            self._publish_event(event)
        if happened:
            self._update_target()

    def _publish_event(self, event: Any) -> None:
        msg = WorldEvent(name=event.name, position=point_msg(event.position))
        msg.header.stamp = self._stamp(event.time)
        msg.header.frame_id = self._frame_id
        msg.velocity.x, msg.velocity.z = float(event.velocity[0]), float(event.velocity[1])
        self._events_pub.publish(msg)
        if event.name == 'toss':
            self._last_target = None   # a new flight: its first prediction is always sent
            if self._observer is not None:
                self._observer.reset()
        self.get_logger().info(
            f'{event.name} at t={event.time + self._epoch:.3f} s, ball at '
            f'{np.round(event.position, 3).tolist()} m')

    def _update_target(self, periodic: bool = False) -> None:
        """Publish the catch target if it moved by more than `target_tolerance`.

        With `periodic`, publish it anyway once `target_period_s` has passed since the last
        one: the target and the toss event travel on different topics, so a listener may get
        the first target before it knows the ball flies.
        """
        target = self._catch_target()
        if target is None:
            return
        last = self._last_target
        tolerance = float(self.get_parameter('target_tolerance').value)
        period = float(self.get_parameter('target_period_s').value)
        now = self._now()
        due = periodic and period > 0.0 and now - self._last_target_sent >= period
        if (last is not None and not due
                and float(np.max(np.abs(target.point - last.point))) <= tolerance
                and abs(target.time - last.time) <= tolerance):
            return
        self._last_target = target
        self._last_target_sent = now
        self._target_pub.publish(point_stamped(self._stamp(target.time), self._frame_id,
                                               target.point))

    def _catch_target(self) -> CatchTarget | None:
        """Return the catch point: the world's exact one, or the observer's prediction."""
        world = self._world
        if self._observer is None or world.state is not BallState.FLYING:
            return world.catch_target()
        return self._observer.catch_target(world.catch_height)


def main(args: list[str] | None = None) -> None:
    """Run the juggling_world node (console script `juggling_world`)."""
    run_node(JugglingWorldNode, args)


if __name__ == '__main__':
    main()
