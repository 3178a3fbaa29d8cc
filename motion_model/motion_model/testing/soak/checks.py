"""The soak's limit checks: every plan the server sends, read back from its message.

ROS-free (the messages are read, not imported): a ``trajectory_msgs/JointTrajectory`` is
checked against the URDF's joint limits at its points (:func:`beyond_limits`) and between
them as a controller interpolates it (:func:`interpolated_peaks`); a
``trajectory_msgs/MultiDOFJointTrajectory`` of the hand against the server's speed and
acceleration bounds (:func:`hand_beyond_limits`).
"""

from __future__ import annotations

import math
from typing import Any, Sequence, Tuple

from motion_model import robot
from motion_model.nodes._common import joint_trajectory_arrays
import numpy as np

__all__ = ['joint_trajectory_from_msg', 'beyond_limits', 'hand_beyond_limits',
           'interpolated_peaks', 'SPLINE_TOLERANCE_RAD', 'SPLINE_TOLERANCE_RATIO']

#: A spline sample beyond a position limit by more than this [rad], or beyond a speed limit by
#: more than this fraction of it, is a violation; below, it is the rounding of the message's
#: doubles and of the spline's evaluation.
SPLINE_TOLERANCE_RAD = 1e-9
SPLINE_TOLERANCE_RATIO = 1e-6


def joint_trajectory_from_msg(msg: Any, joint_names: Sequence[str]) -> robot.JointTrajectory:
    """Return a JointTrajectory message's points as arrays in `joint_names` order, checked.

    Parameters
    ----------
    msg : trajectory_msgs.msg.JointTrajectory
        Its joints in any order; velocities and accelerations on every point or on none.
    joint_names : sequence of str
        The chain's joints: the columns of the result.

    Returns
    -------
    motion_model.robot.JointTrajectory
        ``times_from_start`` (k,) [s], positions (k, n) [rad], velocities and accelerations
        (k, n) or None where the message has none.

    Raises
    ------
    motion_model.robot.TrajectoryError
        What a JointTrajectoryController would refuse the message for (see
        :func:`motion_model.robot.validate_trajectory`).
    """
    return robot.validate_trajectory(joint_names, *joint_trajectory_arrays(msg))


def beyond_limits(msg: Any, kinematics: Any) -> Tuple[int, str]:
    """Return how many points of a JointTrajectory break the chain's limits, and which.

    Parameters
    ----------
    msg : trajectory_msgs.msg.JointTrajectory
        As sent; its joints in any order, velocities and accelerations optional.
    kinematics : motion_model.robot.Kinematics
        The arm's chain: joint names and the URDF's position and velocity limits (and
        acceleration limits where given).

    Returns
    -------
    tuple of (int, str)
        The points beyond a limit (counted per joint and limit broken: see
        :func:`motion_model.robot.check_limits`; every point when the trajectory cannot be
        read against the chain) and a text naming them; ``(0, '')`` when all are within.
    """
    names = tuple(kinematics.joint_names)
    try:
        trajectory = joint_trajectory_from_msg(msg, names)
    except robot.TrajectoryError as error:
        return len(msg.points), f'unreadable trajectory: {error}'
    # What the message leaves out is not sent: it cannot be beyond a limit.
    zeros = np.zeros_like(trajectory.positions)
    plan = robot.JointPlan(
        names, trajectory.times_from_start, trajectory.positions,
        zeros if trajectory.velocities is None else trajectory.velocities,
        zeros if trajectory.accelerations is None else trajectory.accelerations)
    violations = robot.check_limits(plan, kinematics.limits)
    return sum(v.samples for v in violations), '; '.join(str(v) for v in violations)


def hand_beyond_limits(msg: Any, max_velocity: float, max_acceleration: float
                       ) -> Tuple[int, str]:
    """Return how many points of a MultiDOFJointTrajectory break the hand's limits, and which.

    Parameters
    ----------
    msg : trajectory_msgs.msg.MultiDOFJointTrajectory
        The hand's plan as the server sends it on ``cartesian_trajectory``.
    max_velocity, max_acceleration : float
        The server's ``max_velocity`` [m/s] and ``max_acceleration`` [m/s^2], bounds of the
        norms; 0: none.

    Returns
    -------
    tuple of (int, str)
        The points whose speed or acceleration norm is beyond its limit (one count per point
        and limit) and a text with the worst of each; ``(0, '')`` when all are within.
    """
    count, texts = 0, []
    for name, limit, field in (('speed', max_velocity, 'velocities'),
                               ('acceleration', max_acceleration, 'accelerations')):
        if not limit > 0.0:
            continue
        norms = np.array([math.sqrt(v.linear.x ** 2 + v.linear.y ** 2 + v.linear.z ** 2)
                          for p in msg.points for v in getattr(p, field)[:1]])
        over = ~(norms <= limit)
        if np.any(over):
            count += int(np.count_nonzero(over))
            texts.append(f'hand {name} {float(np.nanmax(norms)):.4g} beyond its limit {limit:g} '
                         f'at {int(np.count_nonzero(over))} points')
    return count, '; '.join(texts)


def interpolated_peaks(msg: Any, kinematics: Any, step_s: float = 0.002
                       ) -> Tuple[float, float] | None:
    """Return the peaks of a JointTrajectory as a controller interpolates it between its points.

    The points through :class:`motion_model.robot.JointTrajectoryFollower` (quintic splines
    with velocities and accelerations, as a JointTrajectoryController), from its first point
    (no splice onto an arm's state), sampled every `step_s` seconds.

    Returns
    -------
    tuple of (float, float) or None
        The largest position excursion beyond the limits [rad] (<= 0: within), and the largest
        speed as a fraction of its joint's limit (<= 1: within); None when the trajectory
        cannot be read against the chain.
    """
    names = tuple(kinematics.joint_names)
    try:
        trajectory = joint_trajectory_from_msg(msg, names)
        times = trajectory.times_from_start - trajectory.times_from_start[0]
        follower = robot.JointTrajectoryFollower(names)
        first = tuple(v[0] for v in trajectory[1:] if v is not None)
        follower.set_trajectory(0.0, times, trajectory.positions, trajectory.velocities,
                                trajectory.accelerations, 0.0, first)
        samples = [follower.sample(t)[:2] for t in np.arange(0.0, times[-1] + step_s, step_s)]
    except robot.RobotError:
        return None
    limits = kinematics.limits
    q = np.array([s[0] for s in samples])
    qd = np.array([s[1] for s in samples])
    excursion = float(np.max(np.maximum(q - limits.upper, limits.lower - q)))
    return excursion, float(np.max(np.abs(qd) / limits.velocity))
