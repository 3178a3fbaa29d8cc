"""
A Cartesian plan of the hand turned into joint space: second-order differential kinematics.

:func:`to_joint_trajectory` walks the plan sample by sample. At each sample the joints' state
``(q, qd)``, carried from the sample before, is projected onto the task (the hand's position,
and its orientation when one is planned): ``q`` by Newton steps, ``qd`` by replacing its task
part; the joint accelerations are then

    qdd = D [ J_s^+ (a_s - Jdot qd) + N u_dd ],    J_s = W J D,

where ``D = diag(velocity limits)`` makes the pseudo-inverse the velocity-limit-weighted least
norm (every joint's speed counted as a fraction of its limit), ``W`` weighs angular rows by
``orientation_length_m`` so that every row is in metres, ``N`` projects onto the null space of
``J_s`` and ``u_dd`` pulls the null-space motion towards a rest posture and away from the joint
limits, damped. The state then integrates to the next sample. A redundant arm (a 7-joint Panda
holding the hand's position and orientation, a 6-joint arm holding its position) therefore
gets one repeatable joint path, with continuous velocities, and its self-motion settles on the
rest posture instead of drifting from cycle to cycle. A chain with fewer joints than the task
has rows (the planar arm in its plane) gets the least-squares solution, and a plan with a part
out of the chain's reach is refused.

The singular values of ``J_s`` are the hand's speeds along its principal directions with every
joint at its speed limit [m/s]; the smallest one is each sample's manipulability, kept in the
plan, and below ``singularity_guard_mps`` the plan is refused with the time and configuration
where it gets too close to a singularity.

"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import NamedTuple

from motion_model.robot.errors import ParameterError, RobotError, UnreachableError
from motion_model.robot.joint_plan import JointPlan, plan_samples, plan_times
from motion_model.robot.kinematics import Kinematics
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy.linalg import lapack

__all__ = ['Orientation', 'Redundancy', 'to_joint_trajectory', 'BRANCH_JUMP_RAD']

FloatArray = NDArray[np.float64]

#: Largest joint step [rad] that the velocities at its two ends do not account for (by the
#: trapezoidal rule: dt^3 q''' / 12, some 1e-5 rad on a 200 Hz grid); more means the solution
#: jumped to another branch between two samples.
BRANCH_JUMP_RAD = 0.1
#: Newton steps at most per sample to put the joints back on the task (one suffices on a
#: smooth plan: the state carried from the sample before is off by dt^3 q''' / 6).
_NEWTON_STEPS = 6


class Orientation(NamedTuple):
    """
    The hand's planned orientation along a plan, in ``base_link``.

    Attributes
    ----------
    rotations : ndarray, shape (k, 3, 3)
        The tip link's axes at each sample (columns).
    angular_velocities : ndarray, shape (k, 3)
        [rad/s].
    angular_accelerations : ndarray, shape (k, 3)
        [rad/s^2].

    """

    rotations: FloatArray
    angular_velocities: FloatArray
    angular_accelerations: FloatArray

    @classmethod
    def held(cls, rotation: ArrayLike, k: int) -> Orientation:
        """Return a constant orientation ``rotation`` (3, 3) for ``k`` samples."""
        axes = np.asarray(rotation, dtype=float)
        if axes.shape != (3, 3) or not np.all(np.isfinite(axes)):
            raise ParameterError(f'rotation: expected a finite 3 x 3 matrix, got {axes.shape}')
        zero = np.zeros((k, 3))
        return cls(np.broadcast_to(axes, (k, 3, 3)), zero, zero)


@dataclass(frozen=True)
class Redundancy:
    """
    How the joints use the freedom the task leaves them, and how close to singular they may go.

    Attributes
    ----------
    rest_posture : ndarray, shape (n,), optional
        Joint positions the self-motion pulls towards [rad]; None: the plan's first joints.
    posture_gain : float
        Rate of that pull [1/s]: a joint 0.1 rad from its rest position is asked to move back
        at ``0.1 * posture_gain`` rad/s (in the null space only).
    limit_margin : float
        Fraction of a joint's range near each limit where the pull away from it begins.
    limit_gain : float
        Rate of the pull out of the margin [1/s].
    null_damping : float
        How fast the null-space velocity follows what the pulls ask [1/s].
    singularity_guard_mps : float
        A sample whose weakest task direction the hand can move along at less than this,
        every joint at its speed limit, is refused [m/s].
    orientation_length_m : float
        Metres of position error that a radian of orientation error weighs as [m/rad].

    """

    rest_posture: FloatArray | None = None
    posture_gain: float = 1.0
    limit_margin: float = 0.1
    limit_gain: float = 5.0
    null_damping: float = 10.0
    singularity_guard_mps: float = 0.02
    orientation_length_m: float = 0.1

    def __post_init__(self) -> None:
        """Check every field; :class:`ParameterError` names the first bad one."""
        for name in ('posture_gain', 'limit_gain', 'null_damping', 'singularity_guard_mps'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ParameterError(f'Redundancy.{name}: expected a finite value >= 0, got '
                                     f'{value}')
        if not 0.0 <= self.limit_margin < 0.5:
            raise ParameterError(f'Redundancy.limit_margin: expected 0 <= margin < 0.5, got '
                                 f'{self.limit_margin}')
        if not (math.isfinite(self.orientation_length_m) and self.orientation_length_m > 0.0):
            raise ParameterError(f'Redundancy.orientation_length_m: expected > 0 [m/rad], got '
                                 f'{self.orientation_length_m}')
        if self.rest_posture is not None:
            rest = np.array(self.rest_posture, dtype=float)
            if rest.ndim != 1 or not np.all(np.isfinite(rest)):
                raise ParameterError(f'Redundancy.rest_posture: expected finite joint '
                                     f'positions, got {rest.tolist()}')
            rest.setflags(write=False)
            object.__setattr__(self, 'rest_posture', rest)


class _Task:
    """What one sample asks of the hand, weighted into metres (rows: position, orientation)."""

    def __init__(self, kinematics: Kinematics, orientation: Orientation | None,
                 length: float) -> None:
        self.kinematics = kinematics
        self.orientation = orientation
        self.length = length
        self.rows = 3 if orientation is None else 6

    def residual(self, q: FloatArray, x: FloatArray,
                 i: int) -> tuple[FloatArray, FloatArray, float, float]:
        """Return the weighted error of the pose at ``q``, the weighted Jacobian, errors."""
        position, axes, jacobian = self.kinematics._pose_jacobian(q)
        error = x - position
        distance = math.sqrt(float(error @ error))
        if self.orientation is None:
            return error, jacobian[:3], distance, 0.0
        turn = np.asarray(self.kinematics._pin.log3(self.orientation.rotations[i] @ axes.T))
        jacobian[3:] *= self.length         # a fresh array of pinocchio's: scaled in place
        return (np.concatenate((error, self.length * turn)), jacobian, distance,
                math.sqrt(float(turn @ turn)))

    def velocity(self, v: FloatArray, i: int) -> FloatArray:
        if self.orientation is None:
            return v
        return np.concatenate((v, self.length * self.orientation.angular_velocities[i]))

    def acceleration(self, a: FloatArray, i: int) -> FloatArray:
        if self.orientation is None:
            return a
        return np.concatenate((a, self.length * self.orientation.angular_accelerations[i]))

    def bias(self, q: FloatArray, qd: FloatArray) -> FloatArray:
        """Return ``Jdot qd`` of the weighted task rows."""
        bias = self.kinematics._spatial_jacobian_dot_qd(q, qd)
        if self.orientation is None:
            return bias[:3]
        bias[3:] *= self.length
        return bias


def _orientation(orientation: Orientation | None, k: int) -> Orientation | None:
    if orientation is None:
        return None
    rotations = np.asarray(orientation.rotations, dtype=float)
    if rotations.shape != (k, 3, 3) or not np.all(np.isfinite(rotations)):
        raise ParameterError(f'orientation.rotations: expected {k} finite 3 x 3 matrices, got '
                             f'shape {rotations.shape}')
    return Orientation(rotations,
                       plan_samples(orientation.angular_velocities, k, 3,
                                    'orientation.angular_velocities'),
                       plan_samples(orientation.angular_accelerations, k, 3,
                                    'orientation.angular_accelerations'))


class _NullPull:
    """The joint velocity the posture and the limits ask of the null space [rad/s]."""

    def __init__(self, rest: FloatArray, redundancy: Redundancy, lower: FloatArray,
                 upper: FloatArray, bounded: NDArray[np.bool_]) -> None:
        self._rest = rest
        self._posture = redundancy.posture_gain
        self._limit = redundancy.limit_gain if redundancy.limit_margin > 0.0 else 0.0
        margin = redundancy.limit_margin * np.where(bounded, upper - lower, 0.0)
        # Continuous joints have no margin to stay out of.
        self._low = np.where(bounded, lower + margin, -np.inf)
        self._high = np.where(bounded, upper - margin, np.inf)

    def __call__(self, q: FloatArray) -> FloatArray:
        wanted = self._posture * (self._rest - q)
        if self._limit:
            wanted += self._limit * (np.maximum(self._low - q, 0.0)
                                     - np.maximum(q - self._high, 0.0))
        return wanted


def to_joint_trajectory(kinematics: Kinematics, times: ArrayLike, positions: ArrayLike,
                        velocities: ArrayLike, accelerations: ArrayLike, q_seed: ArrayLike,
                        qd_seed: ArrayLike | None = None,
                        orientation: Orientation | None = None,
                        redundancy: Redundancy | None = None,
                        tolerance_m: float = 1e-6, tolerance_rad: float = 1e-6) -> JointPlan:
    """
    Joint positions, velocities and accelerations along a Cartesian plan of the tip.

    See the module's description. The first sample starts from ``q_seed`` (the inverse
    kinematics' solution nearest it, with restarts if the seed is far) and ``qd_seed``; every
    later one from the state carried from the sample before. The inverse kinematics keeps the
    positions within their limits (a point that needs more is unreachable); velocities,
    accelerations and torques are not checked here: pass the plan to
    :func:`~motion_model.robot.joint_plan.check_limits`,
    :func:`~motion_model.robot.joint_plan.require_within` or
    :func:`~motion_model.robot.joint_plan.retime` before sending it.

    Parameters
    ----------
    kinematics : Kinematics
        The chain.
    times : array_like, shape (k,)
        Sample times [s], increasing.
    positions, velocities, accelerations : array_like, shape (k, 3)
        Tip position [m], velocity [m/s], acceleration [m/s^2] in ``kinematics.base_link``.
    q_seed : array_like, shape (n,)
        Joint positions at (or near) the first sample's [rad], e.g. the arm's current ones, or
        where the plan before this one has them at this plan's first sample: they pick the
        branch the whole plan stays on, and the null-space configuration.
    qd_seed : array_like, shape (n,), optional
        Joint velocities at the first sample [rad/s] (where the plan before has them): their
        null-space part carries on. None: the least-norm velocities of the first sample.
    orientation : Orientation, optional
        The tip's orientation to follow; None: the position alone (the orientation is then
        the null space's, pulled to the rest posture).
    redundancy : Redundancy, optional
        The null-space pulls and the singularity guard; None: the defaults with the rest
        posture at ``q_seed``.
    tolerance_m, tolerance_rad : float
        Largest accepted position [m] and orientation [rad] error at a sample.

    Returns
    -------
    JointPlan
        With ``manipulability``, the smallest singular value of ``J_s`` per sample [m/s].

    Raises
    ------
    UnreachableError
        A sample's pose is out of reach (naming time and distance), or its velocity or
        acceleration has a part the chain cannot produce there (e.g. out of its plane).
    RobotError
        The plan gets closer to a singularity than the guard, or the solution jumps to
        another branch between two samples.
    ParameterError
        Wrong shapes, values not finite, times not increasing.

    """
    t = plan_times(times)
    k = t.shape[0]
    n = kinematics.size
    x = plan_samples(positions, k, 3, 'positions')
    v = plan_samples(velocities, k, 3, 'velocities')
    a = plan_samples(accelerations, k, 3, 'accelerations')
    path = _orientation(orientation, k)
    q = np.array(q_seed, dtype=float)
    if q.shape != (n,) or not np.isfinite(q).all():
        raise ParameterError(f'q_seed: expected {n} finite joint positions '
                             f'({", ".join(kinematics.joint_names)}), got {q.tolist()}')
    for name, value in (('tolerance_m', tolerance_m), ('tolerance_rad', tolerance_rad)):
        if not (math.isfinite(value) and value > 0.0):
            raise ParameterError(f'{name}: expected a value > 0, got {value}')
    settings = redundancy if redundancy is not None else Redundancy()
    rest = q.copy() if settings.rest_posture is None else settings.rest_posture
    if rest.shape != (n,):
        raise ParameterError(f'rest_posture: expected {n} joint positions, got {rest.shape}')
    limits = kinematics.limits
    lower, upper, bounded = limits.lower, limits.upper, limits.bounded
    scale = limits.velocity.copy()            # D: joint speeds in units of their limits
    task = _Task(kinematics, path, settings.orientation_length_m)
    rows = task.rows
    length = settings.orientation_length_m
    # Newton's target: well inside the tolerances, so that velocities stay consistent.
    goal_m, goal_rad = 1e-3 * tolerance_m, 1e-3 * tolerance_rad

    q_all = np.empty((k, n))
    qd_all = np.empty((k, n))
    qdd_all = np.empty((k, n))
    weakest = np.empty(k)
    qd = None if qd_seed is None else np.array(qd_seed, dtype=float)
    if qd is not None and (qd.shape != (n,) or not np.isfinite(qd).all()):
        raise ParameterError(f'qd_seed: expected {n} finite joint velocities, got '
                             f'{qd.tolist()}')
    wide = rows > n                 # fewer joints than task rows: least squares, no null space
    null_pull = _NullPull(rest, settings, lower, upper, bounded)
    probe = np.ones(n if wide else rows)
    for i in range(k):
        error, jacobian, distance, angle = task.residual(q, x[i], i)
        if i == 0 and (distance > 1e3 * tolerance_m or angle > 1e3 * tolerance_rad):
            # Far from the seed (a first phase, an arm not where the plan starts): the full
            # inverse kinematics, nearest the seed, with restarts.
            try:
                q, _ = kinematics._inverse(x[0], q, tolerance_m, True, 100,
                                           None if path is None else path.rotations[0],
                                           tolerance_rad, length)
            except UnreachableError as failure:
                raise UnreachableError(f'at t={t[0]:.4f} s (sample 0 of {k}): {failure}'
                                       ) from None
            error, jacobian, distance, angle = task.residual(q, x[i], i)
        pinv = _PseudoInverse(jacobian * scale, wide)
        steps = 0
        while distance > goal_m or angle > goal_rad:
            if steps == _NEWTON_STEPS:
                rotation = None if path is None else path.rotations[i]
                raise UnreachableError(
                    f'at t={t[i]:.4f} s (sample {i} of {k}): '
                    + kinematics._unreachable_message(x[i], rotation, q, (distance, angle)))
            # The least-norm step in limit-weighted joint space: no self-motion added.
            step = scale * pinv.solve(error)
            q = np.minimum(np.maximum(q + step, lower), upper)
            steps += 1
            error, jacobian, distance, angle = task.residual(q, x[i], i)
            pinv = _PseudoInverse(jacobian * scale, wide)
        weakest[i] = pinv.smallest_singular_value(probe)
        if weakest[i] < settings.singularity_guard_mps:
            state = 'singular' if weakest[i] < 1e-9 else 'near a singularity'
            raise RobotError(
                f'at t={t[i]:.4f} s the chain is {state} at q={np.round(q, 4).tolist()} rad: '
                f'along its weakest direction the hand moves at {weakest[i]:.3g} m/s with '
                f'every joint at its speed limit, below the guard singularity_guard_mps='
                f'{settings.singularity_guard_mps:g} m/s')
        wanted_v = task.velocity(v[i], i)
        if qd is None:
            u = pinv.solve(wanted_v)
        else:
            u = qd / scale
            u = u + pinv.solve(wanted_v - pinv.matrix @ u)
        if wide:
            _check_in_range(pinv.matrix @ u - wanted_v, wanted_v, t[i], 'velocity', rows)
        qd = scale * u
        wanted_a = task.acceleration(a[i], i) - task.bias(q, qd)
        udd = pinv.solve(wanted_a)
        if wide:
            _check_in_range(pinv.matrix @ udd - wanted_a, wanted_a, t[i], 'acceleration', rows)
        else:
            # The null-space share of the pulls: w - J_s^+ J_s w.
            pull = settings.null_damping * (null_pull(q) / scale - u)
            udd = udd + pull - pinv.solve(pinv.matrix @ pull)
        qdd = scale * udd
        if i > 0:
            dt = t[i] - t[i - 1]
            unexplained = q - q_all[i - 1] - 0.5 * dt * (qd + qd_all[i - 1])
            if float(np.abs(unexplained).max()) > BRANCH_JUMP_RAD:
                raise RobotError(
                    f'between t={t[i - 1]:.4f} s and t={t[i]:.4f} s the joints step from '
                    f'q={np.round(q_all[i - 1], 6).tolist()} to q={np.round(q, 6).tolist()} '
                    f'rad, {float(np.max(np.abs(unexplained))):.3g} rad more than their '
                    f'velocities explain: the solution changed branch (the plan passes near a '
                    f'singularity or a joint limit), or the velocities of the plan do not '
                    f'match its positions')
        q_all[i], qd_all[i], qdd_all[i] = q, qd, qdd
        if i + 1 < k:
            # Carried with the jerk of the last step too: the next sample's Newton step is
            # then of order dt^4, and the Jacobian it is taken with stays exact to it.
            dt = t[i + 1] - t[i]
            jerk = (qdd - qdd_all[i - 1]) / (t[i] - t[i - 1]) if i > 0 else 0.0 * qdd
            q = q + dt * (qd + dt * (0.5 * qdd + dt / 6.0 * jerk))
            qd = qd + dt * (qdd + 0.5 * dt * jerk)
    for array in (t, q_all, qd_all, qdd_all, weakest):
        array.setflags(write=False)
    return JointPlan(kinematics.joint_names, t, q_all, qd_all, qdd_all, weakest)


class _PseudoInverse:
    """The pseudo-inverse of a full-rank task Jacobian through one Cholesky factor.

    ``J^+ = J^T (J J^T)^-1`` with at least as many joints as rows (the least-norm solution),
    ``(J^T J)^-1 J^T`` with fewer (least squares). LAPACK's Cholesky directly: an SVD per
    sample costs five times as much on these 6 x 7 matrices, and this runs at every sample.
    """

    def __init__(self, matrix: FloatArray, wide: bool) -> None:
        self.matrix = matrix
        self._wide = wide
        gram = matrix.T @ matrix if wide else matrix @ matrix.T
        self._factor, info = lapack.dpotrf(gram)
        # Not positive definite: the Jacobian has lost rank (a singular configuration), or
        # holds a value that is not finite.
        self._singular = info != 0 or float(self._factor.diagonal().min()) <= 1e-150

    def solve(self, y: FloatArray) -> FloatArray:
        """Return ``J^+ y``."""
        if self._singular:
            raise RobotError('the chain is singular here: joint velocities are unbounded')
        # scipy is untyped: its solution is named as the array it is.
        if self._wide:
            solution: FloatArray = lapack.dpotrs(self._factor, self.matrix.T @ y)[0]
            return solution
        solution = self.matrix.T @ lapack.dpotrs(self._factor, y)[0]
        return solution

    def smallest_singular_value(self, probe: FloatArray) -> float:
        """Return the smallest singular value of the matrix (``probe`` warm-starts it).

        Inverse iteration on the Gram matrix with its factor: three solves give the smallest
        eigenvalue to a few digits, which is what a guard needs, for a tenth of an SVD.
        """
        if self._singular:
            return 0.0
        vector = probe
        value = 0.0
        for _ in range(3):
            solved = lapack.dpotrs(self._factor, vector)[0]
            norm = math.sqrt(float(solved @ solved))
            vector = solved / norm
            value = 1.0 / norm
        probe[:] = vector
        return math.sqrt(value)


def _check_in_range(residual: FloatArray, wanted: FloatArray, time: float, what: str,
                    rows: int) -> None:
    """Raise when the Cartesian ``what`` has a part the Jacobian cannot produce."""
    size = math.sqrt(float(residual @ residual))
    if size > 1e-6 * (1.0 + math.sqrt(float(wanted @ wanted))):
        unit = 'm/s' if what == 'velocity' else 'm/s^2'
        weighted = '' if rows == 3 else ' (angular rows weighted into metres)'
        raise UnreachableError(
            f'at t={time:.4f} s the {what} {np.round(wanted[:3], 6).tolist()} {unit} has a '
            f'part of {size:.4g} {unit}{weighted} that the chain cannot produce there (out of '
            f'the directions its joints move the tip in)')
