"""The `arm_sim` node: a simulated planar two-link arm behind a joint trajectory controller.

A thin adapter over :class:`motion_model.sim.arm.PlanarArm` (joint PD loops with torque, speed
and position limits, first-order actuator lag) and, in trajectory mode,
:class:`motion_model.robot.JointTrajectoryFollower` (interpolation as ros2_control's
JointTrajectoryController does it: quintic with accelerations, cubic with velocities).  The
geometry and the joint limits come from the arm's URDF, the one the trajectory_server plans
with.  A timer at `rate_hz` advances the arm by the ROS time elapsed since the previous tick
(in sub-steps of `internal_step_s`), so the simulation keeps pace with the clock however the
timer jitters.

Subscribes (`input_mode` `trajectory`, the default)
    `joint_trajectory` (trajectory_msgs/JointTrajectory, reliable): a trajectory replaces the
    rest of the current one from its header stamp (zero: on arrival), as a JTC's
    `~/joint_trajectory`; one that arrives after its stamp goes on from the first point still
    ahead (its points keep their times).  The arm tracks the interpolated reference with its PD
    loop plus the computed-torque feed-forward of the reference (M qdd + c + g of the arm's own
    model).  A
    trajectory it cannot follow (joint names that do not match, no points, times unsorted or
    negative, a value not finite, a point with the wrong number of values) is refused with a
    warning naming the problem, and the arm keeps what it had.
Action (trajectory mode, where control_msgs is installed)
    `~/follow_joint_trajectory` (control_msgs/FollowJointTrajectory): the same, as a goal; a
    bad trajectory is rejected, a newer trajectory (goal or topic) aborts the goal it
    replaces, and the goal succeeds when its last point's time has passed.
Subscribes (`input_mode` `stream`)
    `setpoint` (geometry_msgs/PoseStamped) and `setpoint_velocity` (geometry_msgs/TwistStamped,
    optional velocity feed-forward), both best effort: they match reliable and sensor-data
    publishers, and only the latest one matters.  Between two setpoint messages the desired
    position is the last setpoint extrapolated with the last setpoint velocity from the
    setpoint's stamp to the state's time (at most `max_extrapolation_s` either way), so the
    transport delay does not count as lag.  The stream carries no acceleration: as a Cartesian
    controller following a pose and twist stream, the arm differences successive setpoint
    velocities by their stamps, low-passed (`acceleration_filter_s`), and feeds the reference's
    inverse dynamics forward (`use_acceleration_feedforward`), as trajectory mode does with the
    plan's accelerations; with the PD loop alone the hand overshoots a toss's speed as the toss
    decelerates.  An unreachable setpoint is clamped into the workspace (a throttled warning
    says so).
Publishes, at `rate_hz`, all with the same stamp (the simulated time of the state)
    `joint_states` (sensor_msgs/JointState: shoulder and elbow position [rad], velocity
    [rad/s], applied torque [N m]), `ee_pose` (geometry_msgs/PoseStamped, the hand) and, once a
    trajectory or setpoint has arrived, `tracking_error` (geometry_msgs/Vector3Stamped: desired
    minus actual hand position [m], the desired one being the interpolated reference at the
    state's time). They are RELIABLE with depth 10 (keep-last, so a slow reader never stalls
    the arm): a reliable publisher is matched by reliable and best-effort subscribers alike,
    which a sensor-data publisher is not, and on one machine the reliability costs nothing.
"""

from __future__ import annotations

import importlib
import math
from typing import Any

from geometry_msgs.msg import PoseStamped, TwistStamped, Vector3Stamped
from motion_model import robot
from motion_model.nodes._common import chosen, declare_parameters, fed, joint_trajectory_arrays
from motion_model.nodes._common import Param, RELIABLE, run_node, stamp_to_seconds
from motion_model.nodes._common import STREAM_IN, twist_to_array
from motion_model.sim.arm import ArmParams, PlanarArm, StreamAcceleration
from motion_model.sim.errors import ParameterError
import numpy as np
from rcl_interfaces.msg import SetParametersResult
from rclpy.action import ActionServer, CancelResponse, GoalResponse
from rclpy.node import Node
from rclpy.task import Future
from sensor_msgs.msg import JointState
from trajectory_msgs.msg import JointTrajectory

__all__ = ['ArmSimNode', 'main']

# FollowJointTrajectory.Result.INVALID_GOAL (the action's own constant; control_msgs is optional).
_INVALID_GOAL = -1

_DEFAULTS = ArmParams()
_ARM = 'ArmParams'
# The rows that feed ArmParams (a (0, 0) gain pair means "from bandwidth_hz") are computed once:
# a change needs a restart.  The geometry and the joint limits are not among them: they come
# from the URDF.
INPUT_MODE = Param('input_mode', 'trajectory', "'trajectory': follow joint_trajectory (and the "
                   "follow_joint_trajectory action) as a JointTrajectoryController; 'stream': "
                   'follow setpoint and setpoint_velocity.', read_only=True,
                   choices=('trajectory', 'stream'))
PARAMETERS: tuple[Param, ...] = (
    Param('link_masses', list(_DEFAULTS.link_masses), 'Masses of the two links, uniform rods '
          "[kg] (as the URDF's inertials).", read_only=True, feeds=_ARM),
    Param('tip_mass', _DEFAULTS.tip_mass, 'Point mass of the hand at the end of link 2 [kg].',
          read_only=True, feeds=_ARM),
    Param('viscous_friction', list(_DEFAULTS.viscous_friction),
          'Joint viscous friction [N m s/rad].', read_only=True, feeds=_ARM),
    Param('actuator_time_constant_s', _DEFAULTS.actuator_time_constant_s,
          'First-order lag from commanded to applied torque [s].', read_only=True, feeds=_ARM),
    Param('bandwidth_hz', _DEFAULTS.bandwidth_hz, 'Natural frequency of the joint PD loops '
          '[Hz]; sets kp and kd unless given.', read_only=True, feeds=_ARM),
    Param('damping_ratio', _DEFAULTS.damping_ratio, 'Damping ratio of the joint PD loops.',
          read_only=True, feeds=_ARM),
    Param('kp', [0.0, 0.0], 'Proportional gains [N m/rad]; [0, 0]: from bandwidth_hz.',
          read_only=True, feeds=_ARM),
    Param('kd', [0.0, 0.0], 'Derivative gains [N m s/rad]; [0, 0]: from bandwidth_hz.',
          read_only=True, feeds=_ARM),
    Param('gravity_compensation', _DEFAULTS.gravity_compensation, "Add the model's gravity "
          'torque to the joint command (stream mode without use_acceleration_feedforward; '
          'trajectory mode and that feed-forward feed the whole inverse dynamics forward).',
          read_only=True, feeds=_ARM),
    Param('elbow', _DEFAULTS.elbow, "Inverse-kinematics branch: 'up' or 'down'.",
          read_only=True, feeds=_ARM),
    Param('internal_step_s', _DEFAULTS.internal_step_s, 'Largest integration sub-step [s].',
          read_only=True, feeds=_ARM),
    Param('initial_position', list(_DEFAULTS.initial_position),
          'Hand position [x, z] at rest at start [m].', read_only=True, feeds=_ARM),
    INPUT_MODE,
    Param('robot_description', '', "The arm's URDF as XML text; '': read "
          'robot_description_file.', read_only=True),
    Param('robot_description_file', '', "The arm's URDF file when robot_description is ''; '': "
          "the installed package's urdf/planar_arm.urdf.", read_only=True),
    Param('base_link', 'base_link', 'URDF link of frame_id (the shoulder).', read_only=True),
    Param('tip_link', 'hand', 'URDF link of the hand.', read_only=True),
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
    Param('max_step_s', 0.1, 'Longest time one tick simulates [s]: after a longer stall the '
          'simulation falls behind the clock instead of jumping.', (1e-4, 10.0)),
)


def urdf_geometry(kinematics: robot.Kinematics) -> dict[str, tuple[float, float]]:
    """Return the ArmParams geometry and limits of a planar two-link chain read from a URDF.

    Raises
    ------
    ParameterError
        When the chain is not a planar two-joint arm in the x-z plane (naming what differs).
    """
    names = tuple(kinematics.joint_names)
    if names != PlanarArm.joint_names:
        raise ParameterError(f'arm_sim simulates a planar arm with joints '
                             f'{list(PlanarArm.joint_names)}; the URDF chain has {list(names)}')
    stretched = kinematics.forward([0.0, 0.0])
    bent = kinematics.forward([0.0, math.pi / 2])
    l1, l2 = float(bent[0]), float(bent[2])
    if not (abs(stretched[0] - (l1 + l2)) < 1e-9 and abs(stretched[1]) < 1e-9
            and abs(bent[1]) < 1e-9 and l1 > 0.0 and l2 > 0.0):
        raise ParameterError(
            'the URDF chain is not a planar arm in the x-z plane turning from +x towards +z: '
            f'hand at {stretched.tolist()} m at q = 0, {bent.tolist()} m at q = (0, pi/2)')
    limits = kinematics.limits
    pair = lambda values: (float(values[0]), float(values[1]))  # noqa: E731
    return {'link_lengths': (l1, l2), 'joint_lower': pair(limits.lower),
            'joint_upper': pair(limits.upper), 'velocity_limits': pair(limits.velocity),
            'torque_limits': pair(limits.effort)}


class ArmSimNode(Node):
    """The simulated arm: trajectories (or setpoints) in, joint states, hand pose, error out."""

    def __init__(self, **kwargs: Any) -> None:
        super().__init__('arm_sim', **kwargs)
        declare_parameters(self, PARAMETERS)
        mode = chosen(self, INPUT_MODE)
        self._stream = mode == 'stream'
        self._arm = PlanarArm(self._arm_params())
        self._frame_id = str(self.get_parameter('frame_id').value)
        # Parameters read once: the tick must not pay for get_parameter 250 times a second.
        self._use_velocity = bool(self.get_parameter('use_velocity_feedforward').value)
        self._max_ahead = float(self.get_parameter('max_extrapolation_s').value)
        self._max_step = float(self.get_parameter('max_step_s').value)
        self._use_acceleration = bool(self.get_parameter('use_acceleration_feedforward').value)
        # Velocities further apart than the extrapolation bridges are not differenced.
        self._acceleration = StreamAcceleration(
            float(self.get_parameter('acceleration_filter_s').value), self._max_ahead)
        self.add_on_set_parameters_callback(self._on_set_parameters)
        self._setpoint: np.ndarray | None = None     # [x, z] [m]
        self._setpoint_time = 0.0                    # time the setpoint is for [s]
        self._velocity = np.zeros(2)                 # [vx, vz] [m/s]
        self._velocity_time = -math.inf
        self._last_tick: float | None = None
        self._clamp_count = 0
        self._follower = robot.JointTrajectoryFollower(self._arm.joint_names,
                                                       self._arm.joint_positions)
        self._following = False      # a trajectory arrived: tracking_error is published
        self._goal: _Goal | None = None

        self._joint_pub = self.create_publisher(JointState, 'joint_states', RELIABLE)
        self._pose_pub = self.create_publisher(PoseStamped, 'ee_pose', RELIABLE)
        self._error_pub = self.create_publisher(Vector3Stamped, 'tracking_error', RELIABLE)
        # Reused every tick: a publish serialises at once, so one message object each suffices.
        self._joint_msg = JointState(name=list(self._arm.joint_names))
        self._pose_msg = PoseStamped()
        self._pose_msg.header.frame_id = self._frame_id
        self._pose_msg.pose.orientation.w = 1.0
        self._error_msg = Vector3Stamped()
        self._error_msg.header.frame_id = self._frame_id
        if self._stream:
            self.create_subscription(PoseStamped, 'setpoint', self._on_setpoint, STREAM_IN)
            self.create_subscription(TwistStamped, 'setpoint_velocity', self._on_velocity,
                                     STREAM_IN)
        else:
            self.create_subscription(JointTrajectory, 'joint_trajectory', self._on_trajectory,
                                     RELIABLE)
            self._action_server = self._follow_joint_trajectory_server()
        rate = float(self.get_parameter('rate_hz').value)
        self.create_timer(1.0 / rate, self._on_timer)
        p = self._arm.params
        self.get_logger().info(
            f'arm ready ({mode} input): links {list(p.link_lengths)} m from the URDF, kp '
            f'{np.round(self._arm.kp, 1).tolist()} N m/rad, kd '
            f'{np.round(self._arm.kd, 2).tolist()} N m s/rad, actuator lag '
            f'{p.actuator_time_constant_s} s, hand at {list(p.initial_position)} m, {rate:g} Hz')

    def _arm_params(self) -> ArmParams:
        """Build ArmParams from the URDF and the declared parameters (ArmParams checks them)."""
        text = str(self.get_parameter('robot_description').value)
        path = str(self.get_parameter('robot_description_file').value)
        kinematics = robot.Kinematics.from_urdf(
            text or path or str(robot.planar_arm_urdf()),
            str(self.get_parameter('base_link').value), str(self.get_parameter('tip_link').value))
        values: dict[str, Any] = dict(urdf_geometry(kinematics))
        for name, value in fed(PARAMETERS, _ARM, {
                p.name: self.get_parameter(p.name).value for p in PARAMETERS}).items():
            if isinstance(value, (list, tuple)) or hasattr(value, 'tolist'):
                value = tuple(float(v) for v in value)
            values[name] = value
        for gain in ('kp', 'kd'):
            if all(v == 0.0 for v in values[gain]):
                values[gain] = None
        return ArmParams(**values)

    def _on_set_parameters(self, params: list[Any]) -> SetParametersResult:
        for param in params:
            if param.name == 'use_velocity_feedforward':
                self._use_velocity = bool(param.value)
            elif param.name == 'use_acceleration_feedforward':
                self._use_acceleration = bool(param.value)
            elif param.name == 'max_extrapolation_s':
                self._max_ahead = float(param.value)
                self._acceleration.max_gap_s = self._max_ahead
            elif param.name == 'max_step_s':
                self._max_step = float(param.value)
        return SetParametersResult(successful=True)

    def _now(self) -> float:
        return self.get_clock().now().nanoseconds * 1e-9

    # -- trajectory input -------------------------------------------------------------------
    def _follow_joint_trajectory_server(self) -> ActionServer | None:
        try:
            action = importlib.import_module('control_msgs.action').FollowJointTrajectory
        except ImportError as error:
            self.get_logger().info(
                f'no ~/follow_joint_trajectory action: control_msgs is not installed ({error});'
                ' the joint_trajectory topic works without it')
            return None
        self._fjt = action
        return ActionServer(self, action, '~/follow_joint_trajectory', self._execute_goal,
                            goal_callback=self._on_goal,
                            cancel_callback=lambda _: CancelResponse.ACCEPT)

    def _set_trajectory(self, msg: JointTrajectory) -> str | None:
        """Follow a trajectory message; return why it was refused (None: taken)."""
        stamp = msg.header.stamp
        now = self._arm_time()
        try:
            trajectory = robot.validate_trajectory(self._arm.joint_names,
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
                now=now, current_state=(self._arm.joint_positions, self._arm.joint_velocities))
        except robot.RobotError as error:
            return str(error)
        self._following = True
        if self._goal is not None:
            self._goal.finish(False, 'replaced by a newer trajectory')
        return None

    def _on_trajectory(self, msg: JointTrajectory) -> None:
        refused = self._set_trajectory(msg)
        if refused is not None:
            self.get_logger().warning(f'joint_trajectory refused, keeping the trajectory the arm'
                                      f' had: {refused}')

    def _on_goal(self, goal: Any) -> GoalResponse:
        # The trajectory is checked on acceptance, as a JTC does: a bad one is rejected.
        try:
            names, times, positions, _, _ = joint_trajectory_arrays(goal.trajectory)
            robot.validate_trajectory(self._arm.joint_names, names, times, positions)
        except robot.RobotError as error:
            self.get_logger().warning(f'follow_joint_trajectory goal rejected: {error}')
            return GoalResponse.REJECT
        return GoalResponse.ACCEPT

    async def _execute_goal(self, handle: Any) -> Any:
        result = self._fjt.Result()
        refused = self._set_trajectory(handle.request.trajectory)
        if refused is not None:
            handle.abort()
            result.error_code, result.error_string = _INVALID_GOAL, refused
            return result
        goal = _Goal(self._follower.end_time or 0.0)
        self._goal = goal
        try:
            ok, message = await goal.done
        finally:
            if self._goal is goal:
                self._goal = None
        result.error_string = message
        if handle.is_cancel_requested:
            handle.canceled()
        elif ok:
            handle.succeed()
        else:
            result.error_code = _INVALID_GOAL
            handle.abort()
        return result

    def _arm_time(self) -> float:
        """Return the time of the arm's state [s] (the last tick's, or now before the first)."""
        return self._last_tick if self._last_tick is not None else self._now()

    # -- stream input -----------------------------------------------------------------------
    def _on_setpoint(self, msg: PoseStamped) -> None:
        position = msg.pose.position
        self._setpoint = np.array([position.x, position.z])
        # The stamp says when the hand should be there; extrapolating from it (rather than from
        # the arrival) takes the transport delay out of the tracking (1-8 ms here: centimetres
        # at the toss's 4 m/s). An unstamped setpoint is for the moment it arrives.
        self._setpoint_time = self._stamp_time(msg.header.stamp)

    def _on_velocity(self, msg: TwistStamped) -> None:
        self._velocity = twist_to_array(msg)[[0, 2]]
        self._velocity_time = self._now()
        # By the stamps, not the arrivals: the transport's jitter would be acceleration.
        self._acceleration.update(self._stamp_time(msg.header.stamp), self._velocity)

    def _stamp_time(self, stamp: Any) -> float:
        """Return a header stamp in seconds; an unstamped message is for now."""
        return stamp_to_seconds(stamp) if stamp.sec or stamp.nanosec else self._now()

    def _desired(self, t: float) -> tuple[np.ndarray, np.ndarray | None, np.ndarray | None]:
        """Return the desired position at `t` [s], the feed-forward velocity and acceleration."""
        if self._setpoint is None:
            return self._arm.ee_position, None, None
        max_ahead = self._max_ahead
        fresh = self._use_velocity and t - self._velocity_time <= max_ahead
        if not fresh:
            return self._setpoint, None, None
        ahead = min(max(-max_ahead, t - self._setpoint_time), max_ahead)
        acceleration = self._acceleration.acceleration if self._use_acceleration else None
        return self._setpoint + self._velocity * ahead, self._velocity, acceleration

    # -- the tick ---------------------------------------------------------------------------
    def _on_timer(self) -> None:
        now = self.get_clock().now()
        t = now.nanoseconds * 1e-9
        if self._last_tick is None:
            self._last_tick = t
            self._publish(now)
            return
        dt = min(t - self._last_tick, self._max_step)
        self._last_tick = t
        if dt <= 0.0:
            return
        if self._stream:
            desired, velocity, acceleration = self._desired(t)
            self._arm.step(dt, desired, velocity, acceleration)
            if self._arm.setpoint_clamped:
                self._clamp_count += 1
                self.get_logger().warning(
                    f'setpoint {np.round(desired, 4).tolist()} m is outside the reach or the '
                    f'joint limits: clamped ({self._clamp_count} times so far)',
                    throttle_duration_sec=1.0)
        else:
            # The reference is the clock's; after a stall longer than max_step_s the simulation
            # covers only the last max_step_s of it.
            base = t - dt
            sample = self._follower.sample
            self._arm.track(dt, lambda s: sample(base + s))
            if self._arm.setpoint_clamped:
                self.get_logger().warning('the joint trajectory leaves the joint limits: '
                                          'clamped', throttle_duration_sec=1.0)
            goal = self._goal
            if goal is not None and t >= goal.end_time:
                goal.finish(True, '')
        self._publish(now)

    def _publish(self, now: Any) -> None:
        # A topic nobody reads is not published: the messages are volatile (a reader that
        # joins later would not get them anyway), and serialising three messages 250 times a
        # second was most of an idle arm's CPU.
        arm = self._arm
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
            x, z = arm.ee_position.tolist()
            pose = self._pose_msg
            pose.header.stamp = stamp
            position = pose.pose.position
            position.x, position.z = x, z
            self._pose_pub.publish(pose)
        if (self._setpoint is not None or self._following) \
                and self._error_pub.get_subscription_count():
            stamp = now.to_msg() if stamp is None else stamp
            ex, ez = arm.tracking_error.tolist()
            error = self._error_msg
            error.header.stamp = stamp
            vector = error.vector
            vector.x, vector.z = ex, ez
            self._error_pub.publish(error)


class _Goal:
    """A FollowJointTrajectory goal being executed: done when its end passes or it is replaced."""

    def __init__(self, end_time: float) -> None:
        """Wait for the trajectory's end at ``end_time`` [s]."""
        self.end_time = end_time
        self.done: Future = Future()

    def finish(self, ok: bool, message: str) -> None:
        """Resolve the goal (once): success, or why not."""
        if not self.done.done():
            self.done.set_result((ok, message))


def main(args: list[str] | None = None) -> None:
    """Run the arm_sim node (console script `arm_sim`)."""
    run_node(ArmSimNode, args)


if __name__ == '__main__':
    main()
