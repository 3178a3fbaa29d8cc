"""The trajectory_server's messages from its plans: trajectories, holds, setpoints, paths, phases.

:class:`ServerMessages` builds each message the server publishes from the executor's arrays,
stamped on the server's clock: executor times are seconds since a whole-second epoch
(:class:`Epoch`), so that a float64 keeps the nanoseconds of a ROS stamp.
"""

from __future__ import annotations

import array
import math
from typing import Any

from builtin_interfaces.msg import Duration
from geometry_msgs.msg import Point, PoseStamped, Transform, Twist, TwistStamped
from motion_model.core.execution import PhaseNotice
from motion_model.core.requests import GenerateResult
from motion_model.core.rotations import matrix_to_quaternion
from motion_model.robot import JointPlan
from motion_model_interfaces.msg import PhaseEvent
from motion_model_interfaces.srv import GenerateTrajectory
from nav_msgs.msg import Path
import numpy as np
from trajectory_msgs.msg import (JointTrajectory, JointTrajectoryPoint, MultiDOFJointTrajectory,
                                 MultiDOFJointTrajectoryPoint)

__all__ = ['Epoch', 'ServerMessages', 'doubles', 'duration_msg', 'generated']


def doubles(values: np.ndarray) -> array.array:
    """Return an array row-major as the array.array a float64[] field takes without a copy loop."""
    return array.array('d', np.ascontiguousarray(values, dtype=float).tobytes())


def duration_msg(seconds: float) -> Duration:
    """Return `seconds` [s] as a builtin_interfaces/Duration, to the nanosecond."""
    ns = int(round(seconds * 1e9))
    return Duration(sec=ns // 10 ** 9, nanosec=ns % 10 ** 9)


def generated(response: GenerateTrajectory.Response,
              result: GenerateResult) -> GenerateTrajectory.Response:
    """Fill a GenerateTrajectory response with a result: success, arrays row-major."""
    response.success = True
    response.message = result.message
    response.variable_names = list(result.variable_names)
    response.conditions_used = doubles(result.conditions)
    response.duration = float(result.duration)
    for field in ('time', 'positions', 'velocities', 'positions_std', 'coefficients'):
        setattr(response, field, doubles(getattr(result, field)))
    return response


class Epoch:
    """Executor time [s]: ROS time since a whole second, so float64 keeps nanoseconds."""

    def __init__(self, now_ns: int) -> None:
        self.ns = (now_ns // 10 ** 9) * 10 ** 9

    def seconds(self, ns: int) -> float:
        """Return ROS time `ns` [ns] as executor time [s]."""
        return (ns - self.ns) * 1e-9

    def time_of(self, stamp: Any) -> float | None:
        """Return a header stamp as executor time [s], or None for an unset (zero) stamp."""
        if stamp.sec == 0 and stamp.nanosec == 0:
            return None
        return self.seconds(int(stamp.sec) * 10 ** 9 + int(stamp.nanosec))

    def stamp(self, t: float, msg_stamp: Any) -> None:
        """Set a header stamp in place to executor time `t` [s]."""
        ns = self.ns + int(round(t * 1e9))
        msg_stamp.sec, msg_stamp.nanosec = divmod(ns, 10 ** 9)


class ServerMessages:
    """The server's messages in `frame_id`, the hand's trajectory for joint `tip_link`.

    The setpoint stream reuses one PoseStamped and one TwistStamped (a publish serialises at
    once): publish them before the next call.
    """

    def __init__(self, frame_id: str, tip_link: str, epoch: Epoch) -> None:
        self.frame_id = frame_id
        self.tip_link = tip_link
        self.epoch = epoch
        self._pose = PoseStamped()
        self._pose.header.frame_id = frame_id
        self._pose.pose.orientation.w = 1.0
        self._twist = TwistStamped()
        self._twist.header.frame_id = frame_id

    def trajectories(self, times: np.ndarray, positions: np.ndarray, velocities: np.ndarray,
                     accelerations: np.ndarray, joint: JointPlan | None,
                     rotations: np.ndarray | None = None
                     ) -> tuple[MultiDOFJointTrajectory, JointTrajectory | None]:
        """Return the hand's plan rows and their joint plan as trajectory messages.

        Parameters
        ----------
        times : ndarray, shape (k,)
            Executor times of the rows [s]: the header stamp is the first, each point's
            ``time_from_start`` counts from there.
        positions, velocities, accelerations : ndarray, shape (k, 3)
            The hand's [m], [m/s], [m/s^2].
        joint : JointPlan or None
            The same rows in joint space (k points), or None: no joint trajectory.
        rotations : ndarray, shape (k, 3, 3), optional
            The hand's planned axes in frame_id at the rows (None: the identity).
        """
        start = float(times[0])
        offsets = [duration_msg(s) for s in (times - start).tolist()]
        cartesian = self._cartesian(start)
        quaternions = (np.tile([0.0, 0.0, 0.0, 1.0], (times.shape[0], 1)) if rotations is None
                       else matrix_to_quaternion(rotations))
        points = []
        for offset, p, v, a, q in zip(offsets, positions.tolist(), velocities.tolist(),
                                      accelerations.tolist(), quaternions.tolist()):
            transform, velocity, acceleration = Transform(), Twist(), Twist()
            tr, lv, la = transform.translation, velocity.linear, acceleration.linear
            tr.x, tr.y, tr.z = p
            r = transform.rotation
            r.x, r.y, r.z, r.w = q
            lv.x, lv.y, lv.z = v
            la.x, la.y, la.z = a
            points.append(MultiDOFJointTrajectoryPoint(
                transforms=[transform], velocities=[velocity], accelerations=[acceleration],
                time_from_start=offset))
        cartesian.points = points
        if joint is None:
            return cartesian, None
        msg = JointTrajectory()
        self.epoch.stamp(start, msg.header.stamp)
        msg.joint_names = list(joint.joint_names)
        msg.points = [JointTrajectoryPoint(positions=q, velocities=qd, accelerations=qdd,
                                           time_from_start=offset)
                      for offset, q, qd, qdd in zip(
                          offsets, np.asarray(joint.positions).tolist(),
                          np.asarray(joint.velocities).tolist(),
                          np.asarray(joint.accelerations).tolist())]
        return cartesian, msg

    def holds(self, t: float, ahead_s: float, position: np.ndarray, joint_names: list[str],
              joints: np.ndarray | None, rotation: np.ndarray | None = None
              ) -> tuple[MultiDOFJointTrajectory, JointTrajectory | None]:
        """Return one-point trajectories that stop the hand at `position` and the joints there.

        Stamped `t` [s], the point `ahead_s` later, zero velocity and acceleration, the hand's
        axes `rotation` (3, 3) (None: the identity); the joint one only with `joints` [rad]
        (None: no joint trajectory).
        """
        offset = duration_msg(ahead_s)
        cartesian = self._cartesian(t)
        transform = Transform()
        transform.translation.x, transform.translation.y, transform.translation.z = \
            position.tolist()
        if rotation is not None:
            r = transform.rotation
            r.x, r.y, r.z, r.w = matrix_to_quaternion(rotation).tolist()
        cartesian.points = [MultiDOFJointTrajectoryPoint(
            transforms=[transform], velocities=[Twist()], accelerations=[Twist()],
            time_from_start=offset)]
        if joints is None:
            return cartesian, None
        msg = JointTrajectory()
        self.epoch.stamp(t, msg.header.stamp)
        msg.joint_names = list(joint_names)
        zero = [0.0] * joints.shape[0]
        msg.points = [JointTrajectoryPoint(positions=joints.tolist(), velocities=zero,
                                           accelerations=zero, time_from_start=offset)]
        return cartesian, msg

    def setpoint(self, t: float, position: np.ndarray, velocity: np.ndarray | None,
                 rotation: np.ndarray | None = None) -> tuple[PoseStamped, TwistStamped]:
        """Return the setpoint at `position` [m] and its velocity [m/s] (None: zero), at `t`.

        With `rotation` (3, 3), the hand's planned axes; None: the identity orientation.
        """
        pose = self._pose
        self.epoch.stamp(t, pose.header.stamp)
        p = pose.pose.position
        p.x, p.y, p.z = position.tolist()
        q = pose.pose.orientation
        q.x, q.y, q.z, q.w = ((0.0, 0.0, 0.0, 1.0) if rotation is None
                              else matrix_to_quaternion(rotation).tolist())
        twist = self._twist
        twist.header.stamp = pose.header.stamp
        linear = twist.twist.linear
        if velocity is None:
            linear.x = linear.y = linear.z = 0.0
        else:
            linear.x, linear.y, linear.z = velocity.tolist()
        return pose, twist

    def path(self, times: np.ndarray, positions: np.ndarray) -> Path:
        """Return a nav_msgs/Path through `positions` (k, 3) [m] stamped at `times` (k,) [s]."""
        path = Path()
        path.header.frame_id = self.frame_id
        self.epoch.stamp(float(times[0]), path.header.stamp)
        poses = []
        for t, (x, y, z) in zip(times.tolist(), positions.tolist()):
            pose = PoseStamped()
            pose.header.frame_id = self.frame_id
            self.epoch.stamp(t, pose.header.stamp)
            pose.pose.position = Point(x=x, y=y, z=z)
            pose.pose.orientation.w = 1.0
            poses.append(pose)
        path.poses = poses
        return path

    def phase(self, notice: PhaseNotice) -> PhaseEvent:
        """Return a phase's start or end as a PhaseEvent (a condition not finite as NaN)."""
        msg = PhaseEvent(phase=notice.phase, segment_index=notice.segment_index,
                         reason=notice.reason, condition_names=list(notice.condition_names),
                         conditions=[float(v) if math.isfinite(v) else math.nan
                                     for v in notice.conditions])
        msg.kind = PhaseEvent.START if notice.kind == 'start' else PhaseEvent.END
        msg.header.frame_id = self.frame_id
        self.epoch.stamp(notice.time, msg.header.stamp)
        return msg

    def _cartesian(self, t: float) -> MultiDOFJointTrajectory:
        msg = MultiDOFJointTrajectory()
        msg.header.frame_id = self.frame_id
        self.epoch.stamp(t, msg.header.stamp)
        msg.joint_names = [self.tip_link]
        return msg
