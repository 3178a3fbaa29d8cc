"""
Joint plans checked against the joint limits, and re-timed to fit them.

A :class:`JointPlan` comes from :func:`~motion_model.robot.differential_ik.to_joint_trajectory`
(a Cartesian plan of the hand through the arm's kinematics). :func:`check_limits` lists every
limit it breaks; :func:`retime` slows it down uniformly until its velocities, accelerations and
torques fit, or refuses it. Nothing outside a limit passes these functions silently.

"""

from __future__ import annotations

import math
from typing import List, NamedTuple, Tuple

from motion_model.robot.errors import LimitError, ParameterError
from motion_model.robot.kinematics import JointLimits, Kinematics
import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ['JointPlan', 'Violation', 'joint_torques', 'check_limits', 'require_within', 'retime',
           'plan_times', 'plan_samples']

FloatArray = NDArray[np.float64]


class JointPlan(NamedTuple):
    """
    A joint trajectory on a time grid.

    Attributes
    ----------
    joint_names : tuple of str
        Column order of the arrays.
    times : ndarray, shape (k,)
        Sample times [s], increasing (the Cartesian plan's own clock).
    positions, velocities, accelerations : ndarray, shape (k, n)
        Joint positions [rad], velocities [rad/s], accelerations [rad/s^2].
    manipulability : ndarray, shape (k,), optional
        Per sample, how fast the hand can move along its weakest task direction with every
        joint at its speed limit [m/s] (see :mod:`~motion_model.robot.differential_ik`): how
        close the plan gets to a singularity. None when not computed.

    """

    joint_names: Tuple[str, ...]
    times: FloatArray
    positions: FloatArray
    velocities: FloatArray
    accelerations: FloatArray
    manipulability: FloatArray | None = None

    def tail(self, first: int) -> 'JointPlan':
        """
        Return the samples from index ``first`` on (what a replan sends from its hand-off).

        Parameters
        ----------
        first : int
            Index of the first sample kept, 0 <= first < k.

        Returns
        -------
        JointPlan
            Views of the same read-only arrays.

        """
        k = int(np.shape(self.times)[0])
        if not 0 <= first < k:
            raise ParameterError(f'first: expected a sample index 0 .. {k - 1}, got {first}')
        return JointPlan(self.joint_names, self.times[first:], self.positions[first:],
                         self.velocities[first:], self.accelerations[first:],
                         None if self.manipulability is None else self.manipulability[first:])


class Violation(NamedTuple):
    """
    The worst breach of one limit of one joint along a plan.

    Attributes
    ----------
    joint : str
        Joint name.
    quantity : str
        ``'position'``, ``'velocity'``, ``'acceleration'`` or ``'effort'``.
    time : float
        When the worst breach occurs [s] (the plan's clock).
    value : float
        The value there (signed; NaN when it is not finite).
    limit : float
        The limit it breaks (signed: the lower or upper position limit, +-speed limit).
    samples : int
        How many samples break this limit.

    """

    joint: str
    quantity: str
    time: float
    value: float
    limit: float
    samples: int

    def __str__(self) -> str:
        """Say which joint broke which limit when, by how much."""
        unit = {'position': 'rad', 'velocity': 'rad/s', 'acceleration': 'rad/s^2',
                'effort': 'N m'}[self.quantity]
        if not math.isfinite(self.value):
            return (f'joint {self.joint!r}: {self.quantity} is {self.value} at t={self.time:.4f}'
                    f' s ({self.samples} samples not finite)')
        side = 'above' if self.value > self.limit else 'below'
        return (f'joint {self.joint!r}: {self.quantity} {self.value:.6g} {unit} at '
                f't={self.time:.4f} s is {side} its limit {self.limit:.6g} {unit} '
                f'({self.samples} of the samples)')


def plan_samples(value: ArrayLike, k: int, columns: int, name: str) -> FloatArray:
    array = np.asarray(value, dtype=float)
    if array.shape != (k, columns):
        raise ParameterError(f'{name}: expected shape ({k}, {columns}), got {array.shape}')
    if not np.all(np.isfinite(array)):
        row = int(np.argwhere(~np.isfinite(array))[0, 0])
        raise ParameterError(f'{name}: sample {row} is not finite: {array[row].tolist()}')
    return array


def plan_times(value: ArrayLike) -> FloatArray:
    times = np.array(value, dtype=float)      # a copy: the plan's arrays become read-only
    if times.ndim != 1 or times.size == 0:
        raise ParameterError(f'times: expected shape (k,) with k >= 1, got {times.shape}')
    if not np.all(np.isfinite(times)):
        raise ParameterError(f'times: expected finite values, got {times.tolist()}')
    steps = np.diff(times)
    if np.any(steps <= 0.0):
        i = int(np.argmax(steps <= 0.0))
        raise ParameterError(f'times: not increasing: sample {i + 1} at {times[i + 1]} s '
                             f'after sample {i} at {times[i]} s')
    return times


def _check_plan(plan: JointPlan, limits: JointLimits) -> None:
    n = len(plan.joint_names)
    if limits.size != n:
        raise ParameterError(f'limits for {limits.size} joints, the plan has {n} '
                             f'({", ".join(plan.joint_names)})')
    k = np.shape(plan.times)[0] if np.ndim(plan.times) == 1 else -1
    for name in ('positions', 'velocities', 'accelerations'):
        shape = np.shape(getattr(plan, name))
        if shape != (k, n):
            raise ParameterError(f'plan.{name}: expected shape ({k}, {n}), got {shape}')


def _worst(plan: JointPlan, j: int, quantity: str, values: FloatArray, limit: float,
           over: NDArray[np.bool_], excess: FloatArray) -> Violation:
    i = int(np.argmax(np.where(over, excess, -np.inf)))
    return Violation(plan.joint_names[j], quantity, float(plan.times[i]), float(values[i]),
                     float(limit), int(np.count_nonzero(over)))


def joint_torques(kinematics: Kinematics, plan: JointPlan) -> Tuple[FloatArray, FloatArray]:
    """
    Rigid-body joint torques along a plan, split into gravity and motion.

    Parameters
    ----------
    kinematics : Kinematics
        The chain, whose URDF inertias are used (no joint friction).
    plan : JointPlan
        A plan in ``kinematics.joint_names`` order, finite.

    Returns
    -------
    gravity : ndarray, shape (k, n)
        Torques that hold each sample's positions at rest [N m].
    motion : ndarray, shape (k, n)
        The rest: inertial, Coriolis and centrifugal torques [N m]. They scale by
        ``1 / scale^2`` when the plan is slowed down by ``scale``; gravity does not.

    """
    if tuple(plan.joint_names) != kinematics.joint_names:
        raise ParameterError(f'plan joints {list(plan.joint_names)} differ from the chain '
                             f'joints {list(kinematics.joint_names)}')
    positions, velocities, accelerations = (
        np.ascontiguousarray(getattr(plan, name), dtype=float)
        for name in ('positions', 'velocities', 'accelerations'))
    k, n = positions.shape
    for name, values in (('positions', positions), ('velocities', velocities),
                         ('accelerations', accelerations)):
        if values.shape != (k, n) or not np.all(np.isfinite(values)):
            raise ParameterError(f'plan.{name}: expected finite values of shape ({k}, {n})')
    gravity = np.empty((k, n))
    total = np.empty((k, n))
    zero = np.zeros(n)
    rnea = kinematics._rnea          # checked above: the unchecked call, once per sample
    for i in range(k):
        gravity[i] = rnea(positions[i], zero, zero)
        total[i] = rnea(positions[i], velocities[i], accelerations[i])
    return gravity, total - gravity


def check_limits(plan: JointPlan, limits: JointLimits,
                 kinematics: Kinematics | None = None) -> List[Violation]:
    """
    Every limit the plan breaks: position, velocity, acceleration where limited, effort.

    Comparisons are exact (no tolerance); a value that is not finite breaks every limit.

    Parameters
    ----------
    plan : JointPlan
        The plan.
    limits : JointLimits
        Limits in the plan's joint order.
    kinematics : Kinematics, optional
        When given, the rigid-body torques (:func:`joint_torques`) are checked against the
        effort limits too.

    Returns
    -------
    list of Violation
        One per joint and limit broken (the worst sample), by joint then quantity; empty
        when the plan is within all limits.

    """
    _check_plan(plan, limits)
    violations: List[Violation] = []
    checks: List[Tuple[str, FloatArray, FloatArray, FloatArray]] = [
        ('position', np.asarray(plan.positions, dtype=float), limits.lower, limits.upper),
        ('velocity', np.asarray(plan.velocities, dtype=float), -limits.velocity,
         limits.velocity)]
    if limits.acceleration is not None:
        checks.append(('acceleration', np.asarray(plan.accelerations, dtype=float),
                       -limits.acceleration, limits.acceleration))
    if kinematics is not None:
        finite = all(np.isfinite(np.asarray(getattr(plan, name), dtype=float)).all()
                     for name in ('positions', 'velocities', 'accelerations'))
        if finite:
            gravity, motion = joint_torques(kinematics, plan)
            torques = gravity + motion
        else:
            torques = np.full(np.shape(plan.positions), math.nan)
        checks.append(('effort', torques, -limits.effort, limits.effort))
    for j in range(len(plan.joint_names)):
        for quantity, values, lower, upper in checks:
            column = values[:, j]
            bad = ~np.isfinite(column)
            if np.any(bad):
                i = int(np.argmax(bad))
                violations.append(Violation(plan.joint_names[j], quantity,
                                            float(plan.times[i]), float(column[i]),
                                            float(upper[j]), int(np.count_nonzero(bad))))
                continue
            for limit, excess in ((lower[j], lower[j] - column), (upper[j], column - upper[j])):
                over = excess > 0.0
                if np.any(over):
                    violations.append(_worst(plan, j, quantity, column, limit, over, excess))
    return violations


def require_within(plan: JointPlan, limits: JointLimits,
                   kinematics: Kinematics | None = None) -> None:
    """
    Raise :class:`LimitError` listing every limit the plan breaks (see :func:`check_limits`).

    Raises
    ------
    LimitError
        With ``violations``; the message names joint, time, value and limit of each.

    """
    violations = check_limits(plan, limits, kinematics)
    if violations:
        raise LimitError('joint plan outside the limits: '
                         + '; '.join(str(v) for v in violations), violations)


def _needed_scale(plan: JointPlan, limits: JointLimits,
                  kinematics: Kinematics | None) -> Tuple[float, str]:
    """Return the smallest time scale that fits speed, acceleration and effort, and why."""
    names = plan.joint_names
    speed = np.max(np.abs(plan.velocities), axis=0) / limits.velocity
    scale, reason = 1.0, 'within the limits'
    j = int(np.argmax(speed))
    if speed[j] > scale:
        scale = float(speed[j])
        reason = (f'joint {names[j]!r} speed {np.max(np.abs(plan.velocities[:, j])):.6g} '
                  f'rad/s, limit {limits.velocity[j]:.6g} rad/s')
    if limits.acceleration is not None:
        accel = np.max(np.abs(plan.accelerations), axis=0) / limits.acceleration
        j = int(np.argmax(accel))
        if math.sqrt(accel[j]) > scale:
            scale = math.sqrt(float(accel[j]))
            reason = (f'joint {names[j]!r} acceleration '
                      f'{np.max(np.abs(plan.accelerations[:, j])):.6g} rad/s^2, limit '
                      f'{limits.acceleration[j]:.6g} rad/s^2')
    if kinematics is not None:
        # tau(scale) = gravity + motion / scale^2: the smallest scale that brings every sample
        # within +-effort, where gravity alone already is (checked by the caller).
        gravity, motion = joint_torques(kinematics, plan)
        effort = limits.effort
        with np.errstate(divide='ignore', invalid='ignore'):
            room = np.where(motion > 0.0, effort - gravity, effort + gravity)
            needed = np.where(motion == 0.0, 0.0, np.abs(motion) / room)
        i, c = (int(index) for index in np.unravel_index(int(np.argmax(needed)), needed.shape))
        if math.sqrt(float(needed[i, c])) > scale:
            scale = math.sqrt(float(needed[i, c]))
            reason = (f'joint {names[c]!r} torque {gravity[i, c] + motion[i, c]:.6g} N m at '
                      f't={plan.times[i]:.4f} s, limit {effort[c]:.6g} N m')
    return scale, reason


def _gravity_violations(plan: JointPlan, limits: JointLimits,
                        kinematics: Kinematics) -> List[Violation]:
    """Return the effort limits that gravity alone breaks (no retiming helps there)."""
    gravity, _ = joint_torques(kinematics, plan)
    found = []
    for j, name in enumerate(plan.joint_names):
        over = np.abs(gravity[:, j]) > limits.effort[j]
        if over.any():
            i = int(np.argmax(np.where(over, np.abs(gravity[:, j]), -np.inf)))
            limit = math.copysign(float(limits.effort[j]), float(gravity[i, j]))
            found.append(Violation(name, 'effort', float(plan.times[i]), float(gravity[i, j]),
                                   limit, int(np.count_nonzero(over))))
    return found


def _scaled(plan: JointPlan, scale: float) -> JointPlan:
    t0 = plan.times[0]
    arrays = (t0 + (plan.times - t0) * scale, np.array(plan.positions, dtype=float),
              plan.velocities / scale, plan.accelerations / (scale * scale))
    for array in arrays:
        array.setflags(write=False)
    return JointPlan(plan.joint_names, *arrays, manipulability=plan.manipulability)


def retime(plan: JointPlan, limits: JointLimits, max_scale: float,
           kinematics: Kinematics | None = None) -> Tuple[JointPlan, float]:
    """
    Slow a plan down uniformly until its velocities (and accelerations) fit the limits.

    Times stretch by ``scale`` about the first sample (``t0 + scale (t - t0)``), velocities
    divide by ``scale``, accelerations by ``scale^2``; positions and the path stay. The scale is
    the smallest that fits (a plan already within the limits comes back unchanged with scale
    1.0): at it the binding joint meets its limit to rounding. The plan's first and last
    velocities shrink with it, which the caller must accept at the hand-offs to other plans.

    Parameters
    ----------
    plan : JointPlan
        The plan.
    limits : JointLimits
        Limits in the plan's joint order; acceleration limits apply where given.
    max_scale : float
        Largest accepted stretch (>= 1).
    kinematics : Kinematics, optional
        When given, the effort limits apply too: the motion part of the rigid-body torques
        shrinks with ``1 / scale^2``, gravity's does not.

    Returns
    -------
    plan : JointPlan
        The retimed plan, within all limits.
    scale : float
        The stretch applied (1.0: none needed).

    Raises
    ------
    LimitError
        When a position is outside its limits or not finite, or gravity alone needs more
        than an effort limit (no retiming changes those), or the needed scale exceeds
        ``max_scale``; the message names the binding joint.

    """
    if not (math.isfinite(max_scale) and max_scale >= 1.0):
        raise ParameterError(f'max_scale: expected a finite value >= 1, got {max_scale}')
    violations = check_limits(plan, limits, kinematics)
    fixed = [v for v in violations
             if v.quantity == 'position' or not math.isfinite(v.value)]
    if kinematics is not None and not fixed:
        fixed = _gravity_violations(plan, limits, kinematics)
    if fixed:
        raise LimitError('joint plan outside the limits, which no retiming changes: '
                         + '; '.join(str(v) for v in fixed), fixed)
    if not violations:
        return plan, 1.0
    scale, reason = _needed_scale(plan, limits, kinematics)
    if scale > max_scale:
        raise LimitError(f'joint plan needs {scale:.4g} times its duration to stay within '
                         f'the limits ({reason}), more than max_scale {max_scale:.4g}: '
                         + '; '.join(str(v) for v in violations), violations)
    # Dividing by the exact ratio can land an ulp above the limit (the torques, recomputed,
    # a few more): step the scale up by a few ulps, then by growing margins up to 1e-10.
    for attempt in range(12):
        retimed = _scaled(plan, scale)
        if not check_limits(retimed, limits, kinematics):
            return retimed, scale
        scale *= 1.0 + 2.0 ** (-52 + 2 * attempt)
    remaining = check_limits(retimed, limits, kinematics)
    raise LimitError('retimed plan still outside the limits: '
                     + '; '.join(str(v) for v in remaining), remaining)
