"""The `arm_sim` node: a simulated arm of any URDF behind a joint trajectory controller.

A thin adapter over :class:`motion_model.sim.serial_arm.SerialArm` (the URDF's rigid-body
dynamics, its velocity and effort limits, joint PD loops with feed-forward, actuator lag) and, in
trajectory mode, :class:`motion_model.robot.JointTrajectoryFollower` (interpolation as
ros2_control's JointTrajectoryController does it: quintic with accelerations). The URDF comes as
the trajectory_server's does (:mod:`motion_model.nodes._robot_description`): the planar arm of
``urdf/planar_arm.urdf``, a Franka Panda or a UR5 alike. A timer at `rate_hz` advances the arm by
the ROS time elapsed since the previous tick, all of it, in sub-steps of `internal_step_s`: a
starved process publishes late, but the arm does not fall behind the clock.

The hand's pose is published in `frame_id` (the task frame), where `base_pose` puts the base
link; setpoints are read in it. The node's page (docs/nodes/arm_sim.md) lists what each topic
carries.
"""

from __future__ import annotations

import math
from typing import Any

from geometry_msgs.msg import PoseStamped, TwistStamped, Vector3Stamped
from motion_model import robot
from motion_model.core.rotations import matrix_to_quaternion, quaternion_to_matrix
from motion_model.nodes._arm_action import TrajectoryGoals
from motion_model.nodes._common import chosen, declare_parameters, fed, joint_trajectory_arrays
from motion_model.nodes._common import Param, RELIABLE, stamp_to_seconds
from motion_model.nodes._common import STREAM_IN, twist_to_array
from motion_model.nodes._robot_description import DESCRIPTION_PARAMETERS, RobotDescription
from motion_model.nodes._spin import run_node
from motion_model.robot.joint_space import base_transform
from motion_model.sim.errors import ParameterError
from motion_model.sim.serial_arm import SerialArm, SerialArmParams, StreamAcceleration
import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.node import Node
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

__all__ = ['ArmSimNode', 'main']

_DEFAULTS = SerialArmParams()
_ARM = 'SerialArmParams'
INPUT_MODE = Param('input_mode', 'trajectory', "'trajectory': follow joint_trajectory (and the "
                   "follow_joint_trajectory action) as a JointTrajectoryController; 'stream': "
                   'follow setpoint and setpoint_velocity.', read_only=True,
                   choices=('trajectory', 'stream'))
TRACK_ORIENTATION = Param('track_orientation', 'auto', "Stream mode: follow the setpoints' "
                          "orientation too; 'auto': on a chain of six joints or more.",
                          read_only=True, choices=('auto', 'true', 'false'))
PARAMETERS: tuple[Param, ...] = DESCRIPTION_PARAMETERS + (
    INPUT_MODE,
    Param('initial_joint_positions', [0.0], 'The joints at rest at start [rad]; [0.0] or []: '
          "the middle of each joint's range (0 for a continuous joint); with initial_position "
          'the seed of its inverse kinematics.', read_only=True),
    Param('initial_position', [0.0], 'The hand at rest at start, [x, y, z] in frame_id [m] '
          '(the joints from the inverse kinematics, seeded at initial_joint_positions, the '
          "hand's orientation theirs); [0.0] or []: initial_joint_positions as they are.",
          read_only=True),
    Param('base_pose', [0.0] * 6, 'Pose of base_link in frame_id, [x, y, z, roll, pitch, yaw] '
          '[m, rad] (as a static transform gives it).', read_only=True),
    Param('actuator_time_constant_s', _DEFAULTS.actuator_time_constant_s,
          'First-order lag from commanded to applied torque [s].', (0.0, 1.0), read_only=True,
          feeds=_ARM),
    Param('bandwidth_hz', _DEFAULTS.bandwidth_hz, 'Natural frequency of the joint PD loops '
          "[Hz] (with each joint's own inertia at the start); sets kp and kd unless given.",
          (0.01, 1000.0), read_only=True, feeds=_ARM),
    Param('damping_ratio', _DEFAULTS.damping_ratio, 'Damping ratio of the joint PD loops.',
          (0.01, 10.0), read_only=True, feeds=_ARM),
    Param('kp', [0.0], 'Proportional gains per joint [N m/rad]; [0.0] or []: from '
          'bandwidth_hz.', read_only=True, feeds=_ARM),
    Param('kd', [0.0], 'Derivative gains per joint [N m s/rad]; [0.0] or []: from '
          'bandwidth_hz.', read_only=True, feeds=_ARM),
    Param('gravity_compensation', _DEFAULTS.gravity_compensation, "Add the model's gravity "
          'torque to the joint command where no feed-forward is given.', read_only=True,
          feeds=_ARM),
    Param('internal_step_s', _DEFAULTS.internal_step_s, 'Largest integration sub-step [s].',
          (1e-5, 0.1), read_only=True, feeds=_ARM),
    TRACK_ORIENTATION,
    Param('rate_hz', 250.0, 'Simulation and publishing rate [Hz].', (1.0, 5000.0),
          read_only=True),
    Param('frame_id', 'world', 'Frame of `ee_pose` and `tracking_error`; setpoints are read in '
          'it.', read_only=True),
    Param('use_velocity_feedforward', True, 'Stream mode: use `setpoint_velocity` as '
          'feed-forward and to extrapolate between setpoints.'),
    Param('use_acceleration_feedforward', True, 'Stream mode: feed forward the acceleration '
          "estimated from successive `setpoint_velocity` messages by their stamps (the arm's "
          'inverse dynamics, as in trajectory mode); needs use_velocity_feedforward.'),
    Param('acceleration_filter_s', 0.005, 'Stream mode: time constant of the low-pass on that '
          'acceleration estimate [s]; 0: the raw differences.', (0.0, 1.0), read_only=True),
    Param('max_extrapolation_s', 0.05, 'Stream mode: extrapolate a setpoint with its velocity '
          'for at most this long [s].', (0.0, 1.0)),
)


def _listed(value: Any) -> list[float]:
    """Return a list parameter's values; [] for the unset default ([0.0] or [])."""
    values = [float(v) for v in value]
    return [] if values in ([], [0.0]) else values


class ArmSimNode(Node):
    """The simulated arm: trajectories (or setpoints) in, joint states, hand pose, error out."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('arm_sim', **kwargs)
        declare_parameters(self, PARAMETERS)
        self._stream = chosen(self, INPUT_MODE) == 'stream'
        self._frame_id = str(self.get_parameter('frame_id').value)
        self._rotation, self._translation = base_transform(
            list(self.get_parameter('base_pose').value))
        # Parameters read once: the tick must not pay for get_parameter 250 times a second.
        self._use_velocity = bool(self.get_parameter('use_velocity_feedforward').value)
        self._max_ahead = float(self.get_parameter('max_extrapolation_s').value)
        self._use_acceleration = bool(self.get_parameter('use_acceleration_feedforward').value)
        # Velocities further apart than the extrapolation bridges are not differenced.
        self._acceleration = StreamAcceleration(
            float(self.get_parameter('acceleration_filter_s').value), self._max_ahead)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._setpoint: np.ndarray | None = None     # [x, y, z] in the base frame [m]
        self._setpoint_rotation: np.ndarray | None = None
        self._setpoint_time = 0.0                    # time the setpoint is for [s]
        self._velocity = np.zeros(3)                 # in the base frame [m/s]
        self._velocity_time = -math.inf
        self._last_tick: float | None = None
        self._clamp_count = 0
        self._following = False      # a trajectory arrived: tracking_error is published
        self._goals: TrajectoryGoals | None = None   # the action, in trajectory mode
        self._arm: SerialArm | None = None
        self._joint_pub = self.create_publisher(JointState, 'joint_states', RELIABLE)
        self._pose_pub = self.create_publisher(PoseStamped, 'ee_pose', RELIABLE)
        self._error_pub = self.create_publisher(Vector3Stamped, 'tracking_error', RELIABLE)
        # Reused every tick: a publish serialises at once, so one message object each suffices.
        self._pose_msg = PoseStamped()
        self._pose_msg.header.frame_id = self._frame_id
        self._error_msg = Vector3Stamped()
        self._error_msg.header.frame_id = self._frame_id
        self._description = RobotDescription(self, self._build)
        if self._description.text is not None:
            self._build()
        else:
            self.get_logger().warning(f'{self._description.waiting_for}: the arm starts when '
                                      'it arrives')

    def _build(self) -> None:
        """Make the arm from the URDF; subscribe to its input and start its clock."""
        try:
            kinematics = self._description.kinematics()
            self._arm = arm = SerialArm(kinematics, self._start(kinematics), self._params())
        except (robot.RobotError, ParameterError) as error:
            # The arm is the process's one purpose: without it, say why and stop.
            self.get_logger().error(f'no arm: {error}')
            raise SystemExit(1) from None
        self._follower = robot.JointTrajectoryFollower(arm.joint_names, arm.joint_positions)
        self._joint_msg = JointState(name=list(arm.joint_names))
        if self._stream:
            self.create_subscription(PoseStamped, 'setpoint', self._on_setpoint, STREAM_IN)
            self.create_subscription(TwistStamped, 'setpoint_velocity', self._on_velocity,
                                     STREAM_IN)
        else:
            self.create_subscription(JointTrajectory, 'joint_trajectory', self._on_trajectory,
                                     RELIABLE)
            self._goals = TrajectoryGoals(self, arm.joint_names, self._set_trajectory,
                                          lambda: self._follower.end_time)
        rate = float(self.get_parameter('rate_hz').value)
        self.create_timer(1.0 / rate, self._on_timer)
        self.get_logger().info(
            f"arm ready ({'stream' if self._stream else 'trajectory'} input) from "
            f'{self._description.source}: {kinematics.base_link} -> {kinematics.tip_link}, '
            f'joints {", ".join(arm.joint_names)}, kp {np.round(arm.kp, 1).tolist()} N m/rad, '
            f'kd {np.round(arm.kd, 2).tolist()} N m s/rad, hand at '
            f'{np.round(self._in_task(arm.ee_position), 4).tolist()} m, {rate:g} Hz')

    def _start(self, kinematics: robot.Kinematics) -> np.ndarray:
        """Return the start joints: as given, or solved for the initial hand position."""
        limits = kinematics.limits
        given = _listed(self.get_parameter('initial_joint_positions').value)
        if given:
            if len(given) != kinematics.size:
                raise ParameterError(f'initial_joint_positions: {len(given)} values, the chain '
                                     f'has {kinematics.size} joints '
                                     f'({", ".join(kinematics.joint_names)})')
            seed = np.array(given)
        else:
            seed = np.where(limits.bounded, 0.5 * (limits.lower + limits.upper), 0.0)
        hand = _listed(self.get_parameter('initial_position').value)
        if not hand:
            return seed
        if len(hand) != 3:
            raise ParameterError(f'initial_position: expected [x, y, z] [m], got {hand}')
        target = self._rotation.T @ (np.array(hand) - self._translation)
        rotation = kinematics.forward_pose(seed)[1] if kinematics.size >= 6 else None
        return kinematics.inverse(target, seed, rotation=rotation)

    def _params(self) -> SerialArmParams:
        """Build SerialArmParams from the declared parameters (SerialArmParams checks them)."""
        values: dict[str, Any] = fed(PARAMETERS, _ARM, {
            p.name: self.get_parameter(p.name).value for p in PARAMETERS})
        for gain in ('kp', 'kd'):
            listed = _listed(values[gain])
            values[gain] = tuple(listed) if listed else None
        tracked = chosen(self, TRACK_ORIENTATION)
        values['track_orientation'] = None if tracked == 'auto' else tracked == 'true'
        return SerialArmParams(**values)

    def _on_set_parameters(self, params: list[Any]) -> SetParametersResult:
        for param in params:
            if param.name == 'use_velocity_feedforward':
                self._use_velocity = bool(param.value)
            elif param.name == 'use_acceleration_feedforward':
                self._use_acceleration = bool(param.value)
            elif param.name == 'max_extrapolation_s':
                self._max_ahead = float(param.value)
                self._acceleration.max_gap_s = self._max_ahead
        return SetParametersResult(successful=True)

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    def _in_task(self, point: np.ndarray) -> np.ndarray:
        return self._rotation @ point + self._translation

    # -- trajectory input -------------------------------------------------------------------
    def _set_trajectory(self, msg: JointTrajectory) -> str | None:
        """Follow a trajectory message; return why it was refused (None: taken)."""
        arm = self._arm
        assert arm is not None          # the subscriptions come with the arm
        stamp = msg.header.stamp
        now = self._arm_time()
        try:
            trajectory = robot.validate_trajectory(arm.joint_names,
                                                   *joint_trajectory_arrays(msg))
            start = stamp_to_seconds(stamp) if stamp.sec or stamp.nanosec else now
            offsets, keep = trajectory.times_from_start, slice(None)
            if start < now:
                # Late (it applied from its stamp on): as a JTC, go from where the arm is to
                # the first point still ahead, so the points keep their times.
                offsets = offsets - (now - start)
                ahead = np.nonzero(offsets > 0.0)[0]
                keep = slice(int(ahead[0]), None) if ahead.size else slice(-1, None)
                offsets = np.maximum(offsets[keep], 0.0)
                start = now
            self._follower.set_trajectory(
                start, offsets, trajectory.positions[keep],
                None if trajectory.velocities is None else trajectory.velocities[keep],
                None if trajectory.accelerations is None else trajectory.accelerations[keep],
                now=now, current_state=(arm.joint_positions, arm.joint_velocities))
        except robot.RobotError as error:
            return str(error)
        self._following = True
        if self._goals is not None:
            self._goals.replaced()
        return None

    def _on_trajectory(self, msg: JointTrajectory) -> None:
        refused = self._set_trajectory(msg)
        if refused is not None:
            self.get_logger().warning(f'joint_trajectory refused, keeping the trajectory the arm'
                                      f' had: {refused}')

    def _arm_time(self) -> float:
        """Return the time of the arm's state [s] (the last tick's, or now before the first)."""
        return self._last_tick if self._last_tick is not None else self._now()

    # -- stream input -----------------------------------------------------------------------
    def _on_setpoint(self, msg: PoseStamped) -> None:
        p, q = msg.pose.position, msg.pose.orientation
        self._setpoint = self._rotation.T @ (np.array([p.x, p.y, p.z]) - self._translation)
        quaternion = np.array([q.x, q.y, q.z, q.w])
        # An unset orientation (all zeros) asks for none: the arm keeps its own.
        self._setpoint_rotation = (self._rotation.T @ quaternion_to_matrix(quaternion)
                                   if np.linalg.norm(quaternion) > 0.5 else None)
        # The stamp says when the hand should be there; extrapolating from it (rather than from
        # the arrival) takes the transport delay out of the tracking.
        self._setpoint_time = self._stamp_time(msg.header.stamp)

    def _on_velocity(self, msg: TwistStamped) -> None:
        self._velocity = self._rotation.T @ twist_to_array(msg)
        self._velocity_time = self._now()
        # By the stamps, not the arrivals: the transport's jitter would be acceleration.
        self._acceleration.update(self._stamp_time(msg.header.stamp), self._velocity)

    def _stamp_time(self, stamp: Any) -> float:
        """Return a header stamp in seconds; an unstamped message is for now."""
        return stamp_to_seconds(stamp) if stamp.sec or stamp.nanosec else self._now()

    def _desired(self, t: float, hand: np.ndarray
                 ) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        """Return the desired position at `t` [s], the feed-forward velocity and acceleration."""
        if self._setpoint is None:
            return hand, None, None
        max_ahead = self._max_ahead
        fresh = self._use_velocity and t - self._velocity_time <= max_ahead
        if not fresh:
            return self._setpoint, None, None
        ahead = min(max(-max_ahead, t - self._setpoint_time), max_ahead)
        acceleration = self._acceleration.acceleration if self._use_acceleration else None
        return self._setpoint + self._velocity * ahead, self._velocity, acceleration

    # -- the tick ---------------------------------------------------------------------------
    def _on_timer(self) -> None:
        arm = self._arm
        assert arm is not None
        now = self.get_clock().now()
        t = now.nanoseconds * 1e-9
        if self._last_tick is None:
            self._last_tick = t
            self._publish(arm, now)
            return
        # All the time since the last tick, however long the process was starved: a real
        # controller runs on its own thread, so load is latency here, not lag.
        dt = t - self._last_tick
        self._last_tick = t
        if dt <= 0.0:
            return
        if self._stream:
            desired, velocity, acceleration = self._desired(t, arm.ee_position)
            arm.step(dt, desired, velocity, acceleration, self._setpoint_rotation)
            if arm.setpoint_clamped:
                self._clamp_count += 1
                self.get_logger().warning(
                    f'setpoint {np.round(self._in_task(desired), 4).tolist()} m is outside the '
                    f'reach or the joint limits: clamped to the nearest reachable point '
                    f'({self._clamp_count} times so far)',
                    throttle_duration_sec=1.0)
        else:
            base = t - dt
            sample = self._follower.sample
            arm.track(dt, lambda s: sample(base + s))
            if arm.setpoint_clamped:
                self.get_logger().warning('the joint trajectory leaves the joint limits: '
                                          f'clamped ({arm.clamp_detail})',
                                          throttle_duration_sec=1.0)
            if self._goals is not None:
                self._goals.tick(t)
        self._publish(arm, now)

    def _publish(self, arm: SerialArm, now: Any) -> None:
        # A topic nobody reads is not published: the messages are volatile (a reader that
        # joins later would not get them anyway), and serialising three messages 250 times a
        # second was most of an idle arm's CPU.
        stamp = now.to_msg() if self._joint_pub.get_subscription_count() else None
        if stamp is not None:
            joints = self._joint_msg
            joints.header.stamp = stamp
            joints.position = arm.joint_positions.tolist()
            joints.velocity = arm.joint_velocities.tolist()
            joints.effort = arm.joint_torques.tolist()
            self._joint_pub.publish(joints)
        if self._pose_pub.get_subscription_count():
            stamp = now.to_msg() if stamp is None else stamp
            position, axes = arm.ee_pose
            pose = self._pose_msg
            pose.header.stamp = stamp
            p = pose.pose.position
            p.x, p.y, p.z = self._in_task(position).tolist()
            q = pose.pose.orientation
            q.x, q.y, q.z, q.w = matrix_to_quaternion(self._rotation @ axes).tolist()
            self._pose_pub.publish(pose)
        if (self._setpoint is not None or self._following) \
                and self._error_pub.get_subscription_count():
            stamp = now.to_msg() if stamp is None else stamp
            error = self._error_msg
            error.header.stamp = stamp
            vector = error.vector
            vector.x, vector.y, vector.z = (self._rotation @ arm.tracking_error).tolist()
            self._error_pub.publish(error)


def main(args: list[str] | None = None) -> None:
    """Run the arm_sim node (console script `arm_sim`)."""
    run_node(ArmSimNode, args)


if __name__ == '__main__':
    main()
