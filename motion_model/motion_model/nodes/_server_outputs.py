"""What the trajectory_server sends: the arm's trajectories and holds, setpoints, paths, phases.

:class:`ArmOutputs` owns the server's lifecycle publishers (silent unless the node is active),
the arm's joint space and the optional FollowJointTrajectory client, and publishes what the
executor planned; the messages come from :mod:`motion_model.nodes._messages`.
"""

from __future__ import annotations

from collections.abc import Callable

from geometry_msgs.msg import PoseStamped, TwistStamped
from motion_model import robot
from motion_model.core.errors import ModelError
from motion_model.core.execution import PhaseNotice, Setpoint, TaskExecutor
from motion_model.nodes._common import LATCHED, PHASE_QOS, RELIABLE
from motion_model.nodes._follow_joint_trajectory import FollowJointTrajectoryClient
from motion_model.nodes._messages import ServerMessages
from motion_model.nodes._robot_description import RobotDescription
from motion_model.robot import JointSpace, trajectory_rows
from motion_model_interfaces.msg import PhaseEvent
from nav_msgs.msg import Path
import numpy as np
from rclpy.lifecycle import LifecycleNode
from trajectory_msgs.msg import JointTrajectory, MultiDOFJointTrajectory

__all__ = ['ArmOutputs', 'joint_space']

# Building a message per pose costs ~20 us in Python: a path has at most this many.
_PATH_POSES = 200


def joint_space(node: LifecycleNode, description: RobotDescription,
                max_time_scale: float, trajectory_rate_hz: float) -> JointSpace:
    """Return the arm's joint space from its URDF and the node's parameters.

    Raises
    ------
    motion_model.robot.RobotError
        No description, or one that cannot be read, lacks the chain or does not fit the
        settings (the message names what is wrong).
    """
    param = node.get_parameter
    limits = [float(v) for v in param('acceleration_limits').value]
    kinematics = description.kinematics(None if limits in ([], [0.0]) else limits)
    rest = [float(v) for v in param('rest_posture').value]
    redundancy = robot.Redundancy(
        rest_posture=None if rest in ([], [0.0]) else np.array(rest),
        posture_gain=float(param('posture_gain').value),
        singularity_guard_mps=float(param('singularity_guard_mps').value))
    if redundancy.rest_posture is not None and redundancy.rest_posture.shape != (
            kinematics.size,):
        raise robot.ParameterError(f'rest_posture: {len(rest)} values, the chain has '
                                   f'{kinematics.size} joints')
    settings = robot.JointSpaceSettings(
        max_time_scale=max_time_scale, rate_hz=trajectory_rate_hz,
        controller_rate_hz=float(param('controller_rate_hz').value),
        orientation=str(param('orientation').value),
        fixed_orientation=tuple(float(v) for v in param('orientation_quaternion').value),
        base_pose=tuple(float(v) for v in param('base_pose').value),
        check_effort=bool(param('check_effort').value), redundancy=redundancy)
    joints = JointSpace(kinematics, settings)
    node.get_logger().info(
        f"joint space from {description.source}: {', '.join(joints.joint_names)} "
        f'({kinematics.base_link} -> {kinematics.tip_link}), orientation '
        f'{joints.orientation_mode}, solved at the points sent, every row and the spline at '
        f'{settings.controller_rate_hz:g} Hz')
    return joints


class ArmOutputs:
    """The server's outputs to the arm (and to whoever watches the plan).

    Parameters
    ----------
    node : LifecycleNode
        The server: it owns the publishers.
    messages : ServerMessages
        The message builders (frame, tip link, clock).
    stream : bool
        Also send the setpoint stream (``output_mode`` ``stream``).
    trajectory_rate_hz : float
        Points per second of the trajectories sent [Hz]; the hold's point is one period ahead.
    publish_band : bool
        Publish the plan's predictive band beside its path.
    follow_joint_trajectory_action : str
        The controller's FollowJointTrajectory action ('' for none).
    on_controller_failure : callable
        Called with the controller's message when it refuses or aborts a trajectory goal.
    """

    def __init__(self, node: LifecycleNode, messages: ServerMessages, stream: bool,
                 trajectory_rate_hz: float, publish_band: bool,
                 follow_joint_trajectory_action: str,
                 on_controller_failure: Callable[[str], None]) -> None:
        self._node = node
        self._messages = messages
        self.stream = stream
        self._trajectory_rate = trajectory_rate_hz
        self._publish_band = publish_band
        #: The arm's joint space (from configure on; None: no joint trajectories).
        self.joints: JointSpace | None = None
        self._path_dirty = False
        if stream:
            self._setpoint_pub = node.create_lifecycle_publisher(PoseStamped, 'setpoint',
                                                                 RELIABLE)
            self._velocity_pub = node.create_lifecycle_publisher(
                TwistStamped, 'setpoint_velocity', RELIABLE)
        self._joint_pub = node.create_lifecycle_publisher(JointTrajectory, 'joint_trajectory',
                                                          RELIABLE)
        self._cartesian_pub = node.create_lifecycle_publisher(MultiDOFJointTrajectory,
                                                              'cartesian_trajectory', RELIABLE)
        self.fjt = FollowJointTrajectoryClient.create(node, follow_joint_trajectory_action,
                                                      on_controller_failure)
        self._path_pub = node.create_lifecycle_publisher(Path, 'planned_path', LATCHED)
        # Always there, so the node's topics do not depend on a setting; silent unless on.
        self._band_pubs = (node.create_lifecycle_publisher(Path, 'planned_band_lower', LATCHED),
                           node.create_lifecycle_publisher(Path, 'planned_band_upper', LATCHED))
        self._phase_pub = node.create_lifecycle_publisher(PhaseEvent, 'phase', PHASE_QOS)

    # -- the arm ----------------------------------------------------------------------------
    def listens(self) -> bool:
        """Tell whether an arm listens to what is sent (the action server or a subscriber)."""
        if self.fjt is not None:
            return self.fjt.ready()
        if self.stream:
            return self._setpoint_pub.get_subscription_count() > 0
        return self._joint_pub.get_subscription_count() > 0

    def listener(self) -> str:
        """Say what :meth:`listens` waits for."""
        if self.fjt is not None:
            return f'action server {self.fjt.name}'
        return f"subscriber on {'setpoint' if self.stream else 'joint_trajectory'}"

    def answered(self) -> bool:
        """Tell whether the controller answered the latest goal (True without an action)."""
        return self.fjt is None or self.fjt.answered()

    @property
    def hardware_id(self) -> str:
        """Return what the arm is reached through, for /diagnostics."""
        return self.fjt.name if self.fjt is not None else self._joint_pub.topic_name

    def plan(self, executor: TaskExecutor) -> None:
        """Send the running plan from its hand-off on: the hand and the arm's joints."""
        plan = executor.plan()
        if plan is None or executor.phase is None:
            return
        rows = trajectory_rows(plan, self._trajectory_rate)
        checked = None if self.joints is None else self.joints.take_checked()
        cartesian, joints = self._messages.trajectories(
            plan.times[rows], plan.positions[rows], plan.velocities[rows],
            plan.accelerations[rows], None if checked is None else checked.points,
            None if checked is None else checked.rotations[rows - plan.handoff])
        self._cartesian_pub.publish(cartesian)
        self._send_joints(joints)

    def hold(self, executor: TaskExecutor, t: float) -> None:
        """Send the arm the last setpoint with zero velocity (after a stop, at deactivate).

        A one-point trajectory one trajectory period ahead: where the last plan sent has the
        joints (the hand) now, so that the controller stops there instead of executing the rest
        of that plan.  In stream mode also the hold setpoint (the tick goes on sending it while
        the node is active).  Sent after a safe stop, a cancel and a controller failure (the
        hold goes to the action server too: one that rejects every goal rejects it as well, and
        says so once more).
        """
        hold = executor.hold
        if hold is None:
            return      # nothing was ever sent
        joints = self.joints
        rotation = None if joints is None else joints.rotation_at(t)
        if self.stream:
            self._publish_setpoint(t, hold, None, rotation)
        q = None if joints is None else joints.hold(t)
        cartesian, joint = self._messages.holds(
            t, 1.0 / self._trajectory_rate, hold,
            [] if joints is None else list(joints.joint_names), q, rotation)
        self._cartesian_pub.publish(cartesian)
        self._send_joints(joint)

    def setpoint(self, setpoint: Setpoint) -> None:
        """Publish a tick's setpoint in stream mode, stamped when its row applies."""
        if self.stream:
            # Stamped when its row applies, not when the tick ran: the arm extrapolates from
            # there.
            # The hand's axes as the checked plan has them at that row: a pose controller
            # then ends on the joints the check passed.
            rotation = None if self.joints is None else self.joints.rotation_at(setpoint.time)
            self._publish_setpoint(setpoint.time, setpoint.position, setpoint.velocity,
                                   rotation)

    def _publish_setpoint(self, t: float, position: np.ndarray, velocity: np.ndarray | None,
                          rotation: np.ndarray | None = None) -> None:
        pose, twist = self._messages.setpoint(t, position, velocity, rotation)
        self._setpoint_pub.publish(pose)
        self._velocity_pub.publish(twist)

    def _send_joints(self, msg: JointTrajectory | None) -> None:
        if msg is None:
            return
        self._joint_pub.publish(msg)
        if self.fjt is not None:
            self.fjt.send(msg)

    # -- viewers ----------------------------------------------------------------------------
    def plan_changed(self) -> None:
        """Say that the plan changed: the next :meth:`path` publishes it."""
        self._path_dirty = True

    def phase(self, notice: PhaseNotice) -> None:
        """Publish a phase's start or end."""
        self._phase_pub.publish(self._messages.phase(notice))

    def path(self, executor: TaskExecutor) -> None:
        """Publish the running plan's path and band if the plan changed since the last time."""
        if not self._path_dirty:
            return
        self._path_dirty = False
        plan = executor.plan()
        if plan is None:
            return
        times, positions = plan.times, plan.positions
        rows = np.arange(0, times.shape[0], -(-times.shape[0] // _PATH_POSES))
        if rows[-1] != times.shape[0] - 1:
            rows = np.append(rows, times.shape[0] - 1)
        self._path_pub.publish(self._messages.path(times[rows], positions[rows]))
        if not self._publish_band:
            return
        try:
            half = executor.plan_band()
        except ModelError as error:
            self._node.get_logger().warning(f'{plan.phase}: no band to publish: {error}',
                                            throttle_duration_sec=10.0)
            return
        if half is None:
            return
        lower, upper = self._band_pubs
        lower.publish(self._messages.path(times[rows], positions[rows] - half[rows]))
        upper.publish(self._messages.path(times[rows], positions[rows] + half[rows]))
