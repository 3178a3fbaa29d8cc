"""
A planar two-link arm in the vertical x-z plane: kinematics, rigid-body dynamics, joint PD loop.

The base (shoulder) is at the origin of frame ``world``; joint 1 (shoulder) is the angle of link
1 from +x towards +z, joint 2 (elbow) the angle of link 2 relative to link 1. The default links
(0.50 m and 0.45 m) reach radii 0.08 .. 0.95 m (the inner bound set by the elbow limit), so the
juggling workspace, x in [0.2, 0.7] m and z in [-0.35, 0.35] m (radii 0.20 .. 0.78 m), lies well
inside, away from the stretched and folded singularities.

"""

from __future__ import annotations

from dataclasses import dataclass, field
import math
from typing import Callable, Sequence, Tuple

from motion_model.sim.errors import ParameterError, UnreachableError
from motion_model.sim.world import GRAVITY
import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ['ArmParams', 'PlanarArm', 'forward_kinematics',
           'inverse_kinematics', 'jacobian']

FloatArray = NDArray[np.float64]
Pair = Tuple[float, float]
#: A joint reference: time [s] -> positions [rad], velocities [rad/s], accelerations [rad/s^2].
JointReference = Callable[[float], Tuple[Sequence[float], Sequence[float], Sequence[float]]]


def _vector(value: ArrayLike, name: str) -> FloatArray:
    """Return ``value`` as a finite float array of shape (2,), or raise naming ``name``."""
    array = np.asarray(value, dtype=float)
    if array.shape == (3,):
        array = array[[0, 2]]
    if array.shape != (2,):
        raise ParameterError(
            f'{name}: expected shape (2,) (or an [x, y, z] point of shape (3,)), '
            f'got shape {np.shape(value)}')
    if not np.all(np.isfinite(array)):
        raise ParameterError(f'{name}: expected finite values, got {array.tolist()}')
    return array


def forward_kinematics(joint_positions: ArrayLike, link_lengths: Pair) -> FloatArray:
    """
    End-effector position of a planar two-link arm.

    Parameters
    ----------
    joint_positions : array_like, shape (2,)
        Shoulder and elbow angles [rad].
    link_lengths : tuple of float
        ``(l1, l2)`` [m].

    Returns
    -------
    ndarray, shape (2,)
        End-effector position ``[x, z]`` [m].

    """
    q = _vector(joint_positions, 'joint_positions')
    l1, l2 = link_lengths
    q12 = q[0] + q[1]
    return np.array([l1 * math.cos(q[0]) + l2 * math.cos(q12),
                     l1 * math.sin(q[0]) + l2 * math.sin(q12)])


def jacobian(joint_positions: ArrayLike, link_lengths: Pair) -> FloatArray:
    """
    Jacobian d[x, z]/dq of the end effector.

    Parameters
    ----------
    joint_positions : array_like, shape (2,)
        Shoulder and elbow angles [rad].
    link_lengths : tuple of float
        ``(l1, l2)`` [m].

    Returns
    -------
    ndarray, shape (2, 2)
        Rows x and z, columns the joints [m/rad].

    """
    q = _vector(joint_positions, 'joint_positions')
    l1, l2 = link_lengths
    s1, c1 = math.sin(q[0]), math.cos(q[0])
    s12, c12 = math.sin(q[0] + q[1]), math.cos(q[0] + q[1])
    return np.array([[-l1 * s1 - l2 * s12, -l2 * s12],
                     [l1 * c1 + l2 * c12, l2 * c12]])


def inverse_kinematics(point: ArrayLike, link_lengths: Pair, elbow: str = 'up') -> FloatArray:
    """
    Analytic inverse kinematics of a planar two-link arm.

    Parameters
    ----------
    point : array_like, shape (2,)
        End-effector position ``[x, z]`` [m].
    link_lengths : tuple of float
        ``(l1, l2)`` [m].
    elbow : {'up', 'down'}
        Which of the two solutions: ``'up'`` puts the elbow above the shoulder-hand line for a
        point in front (elbow angle <= 0), ``'down'`` below it (elbow angle >= 0).

    Returns
    -------
    ndarray, shape (2,)
        Shoulder angle in (-pi, pi] and elbow angle in [-pi, pi] [rad].

    Raises
    ------
    UnreachableError
        When the point is farther than ``l1 + l2`` or nearer than ``|l1 - l2|``.

    """
    p = _vector(point, 'point')
    if elbow not in ('up', 'down'):
        raise ParameterError(f"elbow: expected 'up' or 'down', got {elbow!r}")
    l1, l2 = link_lengths
    r2 = float(p @ p)
    r = math.sqrt(r2)
    if r > l1 + l2 or r < abs(l1 - l2):
        raise UnreachableError(
            f'point {p.tolist()} [m] at radius {r:.4f} m is outside the reach '
            f'{abs(l1 - l2):.4f} .. {l1 + l2:.4f} m of links {link_lengths}')
    cos_elbow = min(1.0, max(-1.0, (r2 - l1 * l1 - l2 * l2) / (2.0 * l1 * l2)))
    q2 = math.acos(cos_elbow) * (-1.0 if elbow == 'up' else 1.0)
    q1 = math.atan2(p[1], p[0]) - math.atan2(l2 * math.sin(q2), l1 + l2 * math.cos(q2))
    q1 = math.atan2(math.sin(q1), math.cos(q1))
    return np.array([q1, q2])


def _positive_pair(value: Pair, name: str) -> None:
    """Check that ``value`` holds two finite positive numbers."""
    if len(value) != 2 or not all(math.isfinite(v) and v > 0.0 for v in value):
        raise ParameterError(f'ArmParams.{name}: expected two finite values > 0, got {value}')


@dataclass(frozen=True)
class ArmParams:
    """
    Parameters of :class:`PlanarArm` (SI units; pairs are (shoulder, elbow)).

    Attributes
    ----------
    link_lengths : tuple of float
        Link lengths [m].
    link_masses : tuple of float
        Masses of the links, uniform rods [kg].
    tip_mass : float
        Point mass of the hand at the end of link 2 [kg].
    joint_lower, joint_upper : tuple of float
        Joint position limits [rad]; the elbow limit of +-3.0 rad keeps the arm from folding.
    velocity_limits : tuple of float
        Joint speed limits [rad/s]; the drive saturates the speed there.
    torque_limits : tuple of float
        Joint torque limits [N m], applied to the commanded torque.
    viscous_friction : tuple of float
        Joint viscous friction [N m s/rad].
    actuator_time_constant_s : float
        First-order lag from commanded to applied torque [s].
    bandwidth_hz : float
        Closed-loop natural frequency of the joint PD loops [Hz]; with ``damping_ratio`` it sets
        ``kp = I w^2`` and ``kd = 2 zeta I w``, I the joint's inertia at ``initial_position``,
        unless ``kp`` and ``kd`` are given.
    damping_ratio : float
        Damping ratio of the PD loops.
    kp, kd : tuple of float or None
        Explicit PD gains [N m/rad], [N m s/rad]; override ``bandwidth_hz``.
    gravity_compensation : bool
        Add the model's gravity torque to the command.
    elbow : {'up', 'down'}
        Inverse-kinematics branch.
    internal_step_s : float
        Largest integration sub-step [s]; :meth:`PlanarArm.step` splits any ``dt`` into equal
        sub-steps no longer than this.
    initial_position : tuple of float
        End-effector position ``[x, z]`` at rest at start and after a reset [m].

    """

    link_lengths: Pair = (0.50, 0.45)
    link_masses: Pair = (2.0, 1.0)
    tip_mass: float = 0.3
    joint_lower: Pair = (-math.pi, -3.0)
    joint_upper: Pair = (math.pi, 3.0)
    velocity_limits: Pair = (10.0, 15.0)
    torque_limits: Pair = (80.0, 40.0)
    viscous_friction: Pair = (0.1, 0.1)
    actuator_time_constant_s: float = 0.005
    bandwidth_hz: float = 15.0
    damping_ratio: float = 0.9
    kp: Pair | None = None
    kd: Pair | None = None
    gravity_compensation: bool = True
    elbow: str = 'up'
    internal_step_s: float = 0.001
    initial_position: Pair = field(default=(0.45, 0.0))

    def __post_init__(self) -> None:
        """Check the ranges; raise :class:`ParameterError` naming the parameter."""
        for name in ('link_lengths', 'link_masses', 'velocity_limits', 'torque_limits'):
            _positive_pair(getattr(self, name), name)
        for name in ('kp', 'kd'):
            if getattr(self, name) is not None:
                _positive_pair(getattr(self, name), name)
        if len(self.viscous_friction) != 2 or not all(
                math.isfinite(b) and b >= 0.0 for b in self.viscous_friction):
            raise ParameterError(
                f'ArmParams.viscous_friction: expected two values >= 0, '
                f'got {self.viscous_friction}')
        for name in ('bandwidth_hz', 'damping_ratio', 'internal_step_s'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ParameterError(f'ArmParams.{name}: expected > 0, got {value}')
        for name in ('tip_mass', 'actuator_time_constant_s'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ParameterError(f'ArmParams.{name}: expected >= 0, got {value}')
        if not all(lo < hi for lo, hi in zip(self.joint_lower, self.joint_upper)):
            raise ParameterError(
                f'ArmParams: joint_lower {self.joint_lower} must be below joint_upper '
                f'{self.joint_upper}')
        if self.elbow not in ('up', 'down'):
            raise ParameterError(f"ArmParams.elbow: expected 'up' or 'down', got {self.elbow!r}")


class PlanarArm:
    """
    A simulated two-link arm that follows Cartesian setpoints through a joint PD loop.

    Each :meth:`step` converts the setpoint (and its velocity, if given) to joint space with the
    analytic inverse kinematics, interpolates the joint reference from the previous one over
    the step (cubic Hermite when velocities are given, linear otherwise), and integrates, in
    fixed sub-steps (semi-implicit Euler, ``internal_step_s``), the rigid-body dynamics driven
    by ``tau_cmd = g(q) + kp (q_ref - q) + kd (qd_ref - qd)``, clipped to the torque limits and
    delayed by a first-order actuator lag. The reference velocity is a feed-forward term; an
    acceleration, when given, adds the reference's inverse dynamics (computed torque), else the
    arm lags on fast motions as a PD loop does. Joint speeds saturate at ``velocity_limits``;
    joint positions stop at the limits.

    Parameters
    ----------
    params : ArmParams, optional
        Defaults as in :class:`ArmParams`.

    """

    #: Joint names, for ``sensor_msgs/JointState``.
    joint_names = ('shoulder', 'elbow')

    def __init__(self, params: ArmParams | None = None) -> None:
        self.params = params if params is not None else ArmParams()
        p = self.params
        self._lengths = (float(p.link_lengths[0]), float(p.link_lengths[1]))
        self._lower = np.array(p.joint_lower, dtype=float)
        self._upper = np.array(p.joint_upper, dtype=float)
        self._vmax = np.array(p.velocity_limits, dtype=float)
        self._tmax = np.array(p.torque_limits, dtype=float)
        self._friction = np.array(p.viscous_friction, dtype=float)
        # Reach of the elbow-limited arm, shrunk slightly so a clamped setpoint stays regular.
        l1, l2 = self._lengths
        fold = min(math.pi, max(abs(p.joint_lower[1]), abs(p.joint_upper[1])))
        self._r_min = math.sqrt(max(0.0, l1 * l1 + l2 * l2 + 2 * l1 * l2 * math.cos(fold)))
        self._r_max = l1 + l2
        self._mass_terms = self._link_model()
        q_home = self.inverse_kinematics(p.initial_position)
        inertia = np.diag(self.mass_matrix(q_home))
        w = 2.0 * math.pi * p.bandwidth_hz
        self._kp = np.array(p.kp, dtype=float) if p.kp is not None else inertia * w * w
        self._kd = (np.array(p.kd, dtype=float) if p.kd is not None
                    else 2.0 * p.damping_ratio * inertia * w)
        # The same constants as Python floats for the sub-step: arithmetic on numpy scalars
        # (what indexing the arrays gives) costs several times that on floats.
        pair = lambda values: (float(values[0]), float(values[1]))  # noqa: E731
        self._constants = (pair(self._kp), pair(self._kd), pair(self._tmax),
                           pair(self._friction), pair(self._vmax), pair(self._lower),
                           pair(self._upper))
        self.reset()

    # -- kinematics -------------------------------------------------------------------------
    def forward_kinematics(self, joint_positions: ArrayLike) -> FloatArray:
        """Return the end-effector position ``[x, z]`` [m] at ``joint_positions`` [rad]."""
        return forward_kinematics(joint_positions, self._lengths)

    def jacobian(self, joint_positions: ArrayLike) -> FloatArray:
        """Return the Jacobian (2, 2) [m/rad] at ``joint_positions`` [rad]."""
        return jacobian(joint_positions, self._lengths)

    def inverse_kinematics(self, point: ArrayLike, elbow: str | None = None) -> FloatArray:
        """
        Joint positions that put the end effector at ``point``.

        Parameters
        ----------
        point : array_like, shape (2,) or (3,)
            ``[x, z]`` or ``[x, y, z]`` (y ignored) [m].
        elbow : {'up', 'down'}, optional
            Branch; default ``params.elbow``.

        Returns
        -------
        ndarray, shape (2,)
            Joint positions [rad] within the joint limits.

        Raises
        ------
        UnreachableError
            Outside the reach, or the solution violates a joint limit.

        """
        q = inverse_kinematics(_vector(point, 'point'), self._lengths,
                               elbow if elbow is not None else self.params.elbow)
        if np.any(q < self._lower) or np.any(q > self._upper):
            raise UnreachableError(
                f'point {np.asarray(point, dtype=float).tolist()} [m] needs joint positions '
                f'{q.tolist()} rad, outside the limits {self._lower.tolist()} .. '
                f'{self._upper.tolist()} rad')
        return q

    # -- dynamics ---------------------------------------------------------------------------
    def _link_model(self) -> Tuple[float, float, float, float, float, float]:
        """Return (I1, I2, m2, lc1 m1, lc2, l1) of the links, the hand merged into link 2."""
        p = self.params
        l1, l2 = self._lengths
        m1, m2_rod = p.link_masses
        m2 = m2_rod + p.tip_mass
        lc2 = (m2_rod * l2 / 2.0 + p.tip_mass * l2) / m2
        i1 = m1 * l1 * l1 / 12.0 + m1 * (l1 / 2.0) ** 2  # about the shoulder
        i2 = (m2_rod * l2 * l2 / 12.0 + m2_rod * (l2 / 2.0 - lc2) ** 2
              + p.tip_mass * (l2 - lc2) ** 2)  # about link 2's centre of mass
        return i1, i2, m2, m1 * l1 / 2.0, lc2, l1

    def _terms(self, q1: float, q2: float, w1: float,
               w2: float) -> Tuple[float, float, float, float, float, float, float]:
        """Return the terms of M(q) qdd + c(q, qd) + g(q) = torque, in scalars.

        The one copy of the dynamics: the simulation integrates it (:meth:`_substep`) and the
        vector methods read it (:meth:`mass_matrix`, :meth:`gravity_torque`,
        :meth:`inverse_dynamics`).  In scalars because it runs a thousand times per simulated
        second, where numpy calls cost five times the arithmetic.

        Returns
        -------
        tuple of float
            ``(m11, m12, m22, c1, c2, g1, g2)``: the inertia matrix [kg m^2], the Coriolis and
            centrifugal torques [N m] and the gravity torques [N m].
        """
        i1, i2, m2, m1_lc1, lc2, l1 = self._mass_terms
        c2 = math.cos(q2)
        m22 = i2 + m2 * lc2 * lc2
        m12 = m22 + m2 * l1 * lc2 * c2
        m11 = i1 + m22 + m2 * (l1 * l1 + 2.0 * l1 * lc2 * c2)
        h = m2 * l1 * lc2 * math.sin(q2)
        g2 = m2 * lc2 * GRAVITY * math.cos(q1 + q2)
        g1 = (m1_lc1 + m2 * l1) * GRAVITY * math.cos(q1) + g2
        return m11, m12, m22, -h * (2.0 * w1 * w2 + w2 * w2), h * w1 * w1, g1, g2

    def mass_matrix(self, joint_positions: ArrayLike) -> FloatArray:
        """Return the joint-space inertia matrix (2, 2) [kg m^2] at ``joint_positions``."""
        q = _vector(joint_positions, 'joint_positions')
        m11, m12, m22, *_ = self._terms(float(q[0]), float(q[1]), 0.0, 0.0)
        return np.array([[m11, m12], [m12, m22]])

    def gravity_torque(self, joint_positions: ArrayLike) -> FloatArray:
        """Return the torque (2,) [N m] that holds the arm still against gravity."""
        q = _vector(joint_positions, 'joint_positions')
        *_, g1, g2 = self._terms(float(q[0]), float(q[1]), 0.0, 0.0)
        return np.array([g1, g2])

    def inverse_dynamics(self, joint_positions: ArrayLike, joint_velocities: ArrayLike,
                         joint_accelerations: ArrayLike) -> FloatArray:
        """
        Torque that moves the arm with the given accelerations: M(q) qdd + c(q, qd) + g(q).

        Parameters
        ----------
        joint_positions, joint_velocities, joint_accelerations : array_like, shape (2,)
            [rad], [rad/s], [rad/s^2].

        Returns
        -------
        ndarray, shape (2,)
            [N m] (friction not included).
        """
        q = _vector(joint_positions, 'joint_positions')
        qd = _vector(joint_velocities, 'joint_velocities')
        qdd = _vector(joint_accelerations, 'joint_accelerations')
        return np.array(self._feedforward(float(q[0]), float(q[1]), float(qd[0]),
                                          float(qd[1]), float(qdd[0]), float(qdd[1])))

    def _feedforward(self, q1: float, q2: float, w1: float, w2: float, a1: float,
                     a2: float) -> Tuple[float, float]:
        m11, m12, m22, c1, c2, g1, g2 = self._terms(q1, q2, w1, w2)
        return m11 * a1 + m12 * a2 + c1 + g1, m12 * a1 + m22 * a2 + c2 + g2

    # -- state ------------------------------------------------------------------------------
    @property
    def kp(self) -> FloatArray:
        """Return the proportional gains (2,) [N m/rad]."""
        return self._kp.copy()

    @property
    def kd(self) -> FloatArray:
        """Return the derivative gains (2,) [N m s/rad]."""
        return self._kd.copy()

    @property
    def time(self) -> float:
        """Return the simulated time since the last reset [s]."""
        return self._time

    @property
    def joint_positions(self) -> FloatArray:
        """Return the joint positions (2,) [rad]."""
        return self._q.copy()

    @property
    def joint_velocities(self) -> FloatArray:
        """Return the joint velocities (2,) [rad/s]."""
        return self._qd.copy()

    @property
    def joint_torques(self) -> FloatArray:
        """Return the applied joint torques (2,) [N m] (after the actuator lag)."""
        return self._tau.copy()

    @property
    def ee_position(self) -> FloatArray:
        """Return the end-effector position ``[x, z]`` (2,) [m]."""
        return self.forward_kinematics(self._q)

    @property
    def ee_velocity(self) -> FloatArray:
        """Return the end-effector velocity (2,) [m/s]."""
        return self.jacobian(self._q) @ self._qd

    @property
    def ee_acceleration(self) -> FloatArray:
        """Return the end-effector acceleration (2,) [m/s^2] over the last sub-step."""
        return self.jacobian(self._q) @ self._qdd + self._centripetal(self._q, self._qd)

    @property
    def setpoint(self) -> FloatArray:
        """Return the last setpoint ``[x, z]`` (2,) [m] as given."""
        return self._setpoint.copy()

    @property
    def setpoint_clamped(self) -> bool:
        """Tell whether the last setpoint was unreachable and was clamped into the workspace."""
        return self._clamped

    @property
    def tracking_error(self) -> FloatArray:
        """Return the last setpoint minus the end-effector position (2,) [m], both at step end."""
        return self._setpoint - self.ee_position

    # -- commands ---------------------------------------------------------------------------
    def reset(self, ee_position: ArrayLike | None = None) -> None:
        """
        Put the arm at rest at ``ee_position`` (default ``params.initial_position``) [m].

        Raises
        ------
        UnreachableError
            When the position cannot be reached.

        """
        position = self.params.initial_position if ee_position is None else ee_position
        self._q = self.inverse_kinematics(position)
        self._qd = np.zeros(2)
        self._qdd = np.zeros(2)
        self._tau = self.gravity_torque(self._q) if self.params.gravity_compensation \
            else np.zeros(2)
        self._q_ref = self._q.copy()
        self._qd_ref = np.zeros(2)
        self._setpoint = self.forward_kinematics(self._q)
        self._clamped = False
        self._time = 0.0

    def step(self, dt: float, setpoint_xz: ArrayLike,
             setpoint_velocity_xz: ArrayLike | None = None,
             setpoint_acceleration_xz: ArrayLike | None = None) -> None:
        """
        Advance the arm by ``dt`` towards a setpoint.

        Parameters
        ----------
        dt : float
            Duration of the step [s], > 0; any value (split into equal sub-steps of at most
            ``params.internal_step_s``).
        setpoint_xz : array_like, shape (2,) or (3,)
            Desired end-effector position at the end of the step, ``[x, z]`` or ``[x, y, z]``
            [m]. An unreachable setpoint is clamped into the reach and the joint limits (see
            :attr:`setpoint_clamped`); :attr:`tracking_error` still refers to the given one.
        setpoint_velocity_xz : array_like, shape (2,) or (3,), optional
            Desired end-effector velocity [m/s] (velocity feed-forward). None: the joint
            reference moves linearly from the previous one, at the speed that implies.
        setpoint_acceleration_xz : array_like, shape (2,) or (3,), optional
            Desired end-effector acceleration [m/s^2], used only with a velocity: the PD loop
            then gets the computed-torque feed-forward of the reference, M qdd + c + g (in
            place of the gravity compensation), as :meth:`track` does. None: no acceleration
            feed-forward, and the arm lags behind an accelerating setpoint by about its
            acceleration over the loop's squared bandwidth.

        """
        if not (math.isfinite(dt) and dt > 0.0):
            raise ParameterError(f'dt: expected a duration > 0 [s], got {dt}')
        setpoint = _vector(setpoint_xz, 'setpoint_xz')
        velocity = (None if setpoint_velocity_xz is None
                    else _vector(setpoint_velocity_xz, 'setpoint_velocity_xz'))
        q_target, clamped = self._joint_target(setpoint)
        q0, qd0 = self._q_ref, self._qd_ref
        qdd1: FloatArray | None = None
        if velocity is None:
            qd1 = np.clip((q_target - q0) / dt, -self._vmax, self._vmax)
        else:
            qd1 = self._joint_velocity(q_target, velocity)
            if setpoint_acceleration_xz is not None:
                qdd1 = self._joint_acceleration(
                    q_target, qd1, _vector(setpoint_acceleration_xz, 'setpoint_acceleration_xz'))
        n = max(1, math.ceil(dt / self.params.internal_step_s - 1e-9))
        h = dt / n
        for k in range(1, n + 1):
            s = k / n
            feedforward = None
            if velocity is None:
                q_ref = q0 + (q_target - q0) * s
                qd_ref = qd1
            else:
                q_ref, qd_ref = _hermite(q0, qd0, q_target, qd1, dt, s)
            qd_ref = np.clip(qd_ref, -self._vmax, self._vmax)
            if qdd1 is not None:
                feedforward = self._feedforward(float(q_ref[0]), float(q_ref[1]),
                                                float(qd_ref[0]), float(qd_ref[1]),
                                                float(qdd1[0]), float(qdd1[1]))
            self._substep(h, q_ref, qd_ref, feedforward)
        self._q_ref = q_target
        self._qd_ref = qd1
        self._setpoint = setpoint
        self._clamped = clamped
        self._time += dt

    def track(self, dt: float, reference: JointReference) -> None:
        """
        Advance the arm by ``dt`` along a joint trajectory, as a joint trajectory controller.

        Each sub-step's PD loop is given the reference at its end, plus the computed-torque
        feed-forward of the reference, M(q_d) qdd_d + c(q_d, qd_d) + g(q_d): the arm then
        moves as planned, not a PD loop's lag behind it.  A reference outside the joint limits
        is clamped into them (see :attr:`setpoint_clamped`).

        Parameters
        ----------
        dt : float
            Duration of the step [s], > 0 (split into sub-steps of at most
            ``params.internal_step_s``).
        reference : callable
            ``reference(s)`` for ``s`` in (0, dt] [s] after the step's start returns the joint
            positions [rad], velocities [rad/s] and accelerations [rad/s^2] (each a sequence of
            2 floats) the arm should have then.
        """
        if not (math.isfinite(dt) and dt > 0.0):
            raise ParameterError(f'dt: expected a duration > 0 [s], got {dt}')
        n = max(1, math.ceil(dt / self.params.internal_step_s - 1e-9))
        h = dt / n
        _, _, _, _, vmax, lower, upper = self._constants
        clamped = False
        q_d: Sequence[float] = (0.0, 0.0)
        q1, q2, w1, w2, d1, d2 = 0.0, 0.0, 0.0, 0.0, 0.0, 0.0
        # The state as floats through the sub-steps, into the arrays once at the end.
        state = self._state()
        for k in range(1, n + 1):
            q_d, qd_d, qdd_d = reference(k * h)
            d1, d2 = float(q_d[0]), float(q_d[1])
            dw1, dw2 = float(qd_d[0]), float(qd_d[1])
            q1 = min(max(d1, lower[0]), upper[0])
            q2 = min(max(d2, lower[1]), upper[1])
            w1 = min(max(dw1, -vmax[0]), vmax[0])
            w2 = min(max(dw2, -vmax[1]), vmax[1])
            clamped = clamped or q1 != d1 or q2 != d2 or w1 != dw1 or w2 != dw2
            state = self._advance(state, h, q1, q2, w1, w2,
                                  self._feedforward(q1, q2, w1, w2, float(qdd_d[0]),
                                                    float(qdd_d[1])))
        self._store(state)
        self._q_ref = np.array([q1, q2])
        self._qd_ref = np.array([w1, w2])
        # The tracking error refers to the reference as given, as in step(): its forward
        # kinematics in floats (forward_kinematics() checks an array first; it names a
        # reference that is not finite).
        if math.isfinite(d1) and math.isfinite(d2):
            l1, l2 = self._lengths
            self._setpoint = np.array([l1 * math.cos(d1) + l2 * math.cos(d1 + d2),
                                       l1 * math.sin(d1) + l2 * math.sin(d1 + d2)])
        else:
            self._setpoint = self.forward_kinematics(q_d)
        self._clamped = clamped
        self._time += dt

    # -- internals --------------------------------------------------------------------------
    def _joint_target(self, setpoint: FloatArray) -> Tuple[FloatArray, bool]:
        """Return the joint reference for a setpoint, clamped into reach and limits, and a flag."""
        r = float(np.linalg.norm(setpoint))
        margin = 1e-3
        clamped = False
        point = setpoint
        if r < self._r_min + margin or r > self._r_max - margin:
            clamped = True
            radius = min(max(r, self._r_min + margin), self._r_max - margin)
            direction = setpoint / r if r > 0.0 else np.array([1.0, 0.0])
            point = direction * radius
        q = inverse_kinematics(point, self._lengths, self.params.elbow)
        # The shoulder solution nearest the current angle, so the arm never swings a full turn.
        q[0] += 2.0 * math.pi * round((self._q[0] - q[0]) / (2.0 * math.pi))
        limited = np.clip(q, self._lower, self._upper)
        clamped = clamped or bool(np.any(limited != q))
        return limited, clamped

    def _joint_velocity(self, q: FloatArray, velocity: FloatArray) -> FloatArray:
        """Return the joint velocity (2,) [rad/s] for an end-effector velocity, speed-limited."""
        jac = self.jacobian(q)
        qd, *_ = np.linalg.lstsq(jac, velocity, rcond=1e-6)
        return np.clip(qd, -self._vmax, self._vmax)

    def _joint_acceleration(self, q: FloatArray, qd: FloatArray,
                            acceleration: FloatArray) -> FloatArray:
        """Return the joint acceleration (2,) [rad/s^2] for an end-effector acceleration.

        The end effector's acceleration is J qdd + dJ/dt qd (:meth:`_centripetal`).
        """
        qdd, *_ = np.linalg.lstsq(self.jacobian(q), acceleration - self._centripetal(q, qd),
                                  rcond=1e-6)
        return np.asarray(qdd, dtype=float)

    def _centripetal(self, q: FloatArray, qd: FloatArray) -> FloatArray:
        """Return dJ/dt qd (2,) [m/s^2]: the end effector's acceleration at qdd = 0."""
        l1, l2 = self._lengths
        w12 = qd[0] + qd[1]
        return np.array([
            -l1 * math.cos(q[0]) * qd[0] ** 2 - l2 * math.cos(q[0] + q[1]) * w12 ** 2,
            -l1 * math.sin(q[0]) * qd[0] ** 2 - l2 * math.sin(q[0] + q[1]) * w12 ** 2])

    def _substep(self, h: float, q_ref: Sequence[float] | FloatArray,
                 qd_ref: Sequence[float] | FloatArray,
                 feedforward: Tuple[float, float] | None = None) -> None:
        """Integrate controller, actuator and dynamics over one sub-step of ``h`` [s].

        ``feedforward`` [N m] replaces the gravity compensation (it includes it).
        """
        self._store(self._advance(self._state(), h, float(q_ref[0]), float(q_ref[1]),
                                  float(qd_ref[0]), float(qd_ref[1]), feedforward))

    def _state(self) -> Tuple[float, ...]:
        """Return the state as floats: joint positions, velocities, torques, accelerations."""
        q1, q2 = self._q.tolist()
        w1, w2 = self._qd.tolist()
        t1, t2 = self._tau.tolist()
        a1, a2 = self._qdd.tolist()
        return q1, q2, w1, w2, t1, t2, a1, a2

    def _store(self, state: Tuple[float, ...]) -> None:
        """Set the state arrays from :meth:`_state`'s floats."""
        self._q = np.array(state[0:2])
        self._qd = np.array(state[2:4])
        self._tau = np.array(state[4:6])
        self._qdd = np.array(state[6:8])

    def _advance(self, state: Tuple[float, ...], h: float, r1: float, r2: float, rw1: float,
                 rw2: float, feedforward: Tuple[float, float] | None) -> Tuple[float, ...]:
        """Return the state (:meth:`_state`) one sub-step of ``h`` [s] later.

        In scalars, not 2-vectors: this runs a thousand times per simulated second, and the
        numpy calls cost five times the arithmetic (the arm_sim node's CPU time halved).
        The reference is ``(r1, r2)`` [rad], ``(rw1, rw2)`` [rad/s].
        """
        p = self.params
        q1, q2, w1, w2, tau1, tau2 = state[:6]
        kp, kd, tmax, friction, vmax, lower, upper = self._constants
        m11, m12, m22, c1, c2, g1, g2 = self._terms(q1, q2, w1, w2)
        u1 = kp[0] * (r1 - q1) + kd[0] * (rw1 - w1)
        u2 = kp[1] * (r2 - q2) + kd[1] * (rw2 - w2)
        if feedforward is not None:
            u1, u2 = u1 + feedforward[0], u2 + feedforward[1]
        elif p.gravity_compensation:
            u1, u2 = u1 + g1, u2 + g2
        u1 = min(max(u1, -tmax[0]), tmax[0])
        u2 = min(max(u2, -tmax[1]), tmax[1])
        if p.actuator_time_constant_s > 0.0:
            a = 1.0 - math.exp(-h / p.actuator_time_constant_s)
            t1, t2 = tau1 + a * (u1 - tau1), tau2 + a * (u2 - tau2)
        else:
            t1, t2 = u1, u2
        f1 = t1 - c1 - g1 - friction[0] * w1
        f2 = t2 - c2 - g2 - friction[1] * w2
        det = m11 * m22 - m12 * m12
        a1, a2 = (m22 * f1 - m12 * f2) / det, (m11 * f2 - m12 * f1) / det
        v1 = min(max(w1 + h * a1, -vmax[0]), vmax[0])
        v2 = min(max(w2 + h * a2, -vmax[1]), vmax[1])
        n1, n2 = q1 + h * v1, q2 + h * v2
        # Hard stops: the joint halts at its limit.
        if not lower[0] <= n1 <= upper[0]:
            n1, v1 = min(max(n1, lower[0]), upper[0]), 0.0
        if not lower[1] <= n2 <= upper[1]:
            n2, v2 = min(max(n2, lower[1]), upper[1]), 0.0
        return n1, n2, v1, v2, t1, t2, (v1 - w1) / h, (v2 - w2) / h


def _hermite(q0: FloatArray, qd0: FloatArray, q1: FloatArray, qd1: FloatArray, dt: float,
             s: float) -> Tuple[FloatArray, FloatArray]:
    """Return position and velocity at fraction ``s`` of a cubic Hermite segment of ``dt``."""
    s2, s3 = s * s, s * s * s
    h00, h10, h01, h11 = 2 * s3 - 3 * s2 + 1, s3 - 2 * s2 + s, -2 * s3 + 3 * s2, s3 - s2
    d00, d10, d01, d11 = 6 * s2 - 6 * s, 3 * s2 - 4 * s + 1, -6 * s2 + 6 * s, 3 * s2 - 2 * s
    position = h00 * q0 + h10 * dt * qd0 + h01 * q1 + h11 * dt * qd1
    velocity = (d00 * q0 + d01 * q1) / dt + d10 * qd0 + d11 * qd1
    return position, velocity
