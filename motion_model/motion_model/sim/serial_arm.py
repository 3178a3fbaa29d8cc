"""
A simulated serial arm of any URDF: rigid-body dynamics, joint limits, a controller's PD loops.

The arm is the chain of a :class:`motion_model.robot.Kinematics` (its URDF's inertias, viscous
damping and joint limits): pinocchio's articulated-body algorithm integrates the dynamics in
fixed sub-steps (semi-implicit Euler), driven by the torque of each joint's PD loop on a joint
reference plus the reference's inverse dynamics (RNEA: computed-torque feed-forward, as a
ros2_control effort controller with feed-forward has it) or the gravity torque alone, clipped to
the effort limits and delayed by a first-order actuator lag. Joint speeds saturate at the
velocity limits, positions stop at the position limits. The planar two-link arm of
``planar_arm.urdf`` is one such arm; the Franka Panda and the UR5 of example-robot-data are
others.

The reference comes from a joint trajectory (:meth:`SerialArm.track`, what a
JointTrajectoryController interpolates) or from a stream of Cartesian setpoints
(:meth:`SerialArm.step`, what a Cartesian controller follows): each one turned into joint space
by one sample of the differential inverse kinematics, warm-started at the reference before it.

"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Callable

from motion_model.robot import (Kinematics, Orientation, Redundancy, RobotError,
                                to_joint_trajectory)
from motion_model.sim.errors import ParameterError
import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ['SerialArmParams', 'SerialArm', 'StreamAcceleration']

FloatArray = NDArray[np.float64]
#: A joint reference: time [s] after the step's start -> positions [rad], velocities [rad/s],
#: accelerations [rad/s^2].
JointReference = Callable[[float], tuple[ArrayLike, ArrayLike, ArrayLike]]


@dataclass(frozen=True)
class SerialArmParams:
    """
    Parameters of :class:`SerialArm` (SI units).

    Attributes
    ----------
    actuator_time_constant_s : float
        First-order lag from commanded to applied torque [s].
    bandwidth_hz : float
        Closed-loop natural frequency of the joint PD loops [Hz]; with ``damping_ratio`` it sets
        ``kp = I w^2`` and ``kd = 2 zeta I w``, I the joint's own inertia (the mass matrix's
        diagonal) at the initial posture, unless ``kp`` and ``kd`` are given.
    damping_ratio : float
        Damping ratio of the PD loops.
    kp, kd : tuple of float, optional
        Explicit PD gains per joint [N m/rad], [N m s/rad]; override ``bandwidth_hz``.
    gravity_compensation : bool
        Add the model's gravity torque to the command when no feed-forward is given.
    internal_step_s : float
        Largest integration sub-step [s].
    track_orientation : bool, optional
        In :meth:`SerialArm.step`, follow the setpoints' orientation too; None: when the chain
        has at least six joints (a planar arm cannot).

    """

    actuator_time_constant_s: float = 0.005
    bandwidth_hz: float = 15.0
    damping_ratio: float = 0.9
    kp: tuple[float, ...] | None = None
    kd: tuple[float, ...] | None = None
    gravity_compensation: bool = True
    internal_step_s: float = 0.001
    track_orientation: bool | None = None

    def __post_init__(self) -> None:
        """Check the ranges; raise :class:`ParameterError` naming the parameter."""
        for name in ('bandwidth_hz', 'damping_ratio', 'internal_step_s'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ParameterError(f'SerialArmParams.{name}: expected > 0, got {value}')
        if not (math.isfinite(self.actuator_time_constant_s)
                and self.actuator_time_constant_s >= 0.0):
            raise ParameterError(f'SerialArmParams.actuator_time_constant_s: expected >= 0, '
                                 f'got {self.actuator_time_constant_s}')
        for name in ('kp', 'kd'):
            gains = getattr(self, name)
            if gains is not None and not all(math.isfinite(g) and g > 0.0 for g in gains):
                raise ParameterError(f'SerialArmParams.{name}: expected values > 0, got {gains}')


class SerialArm:
    """
    A simulated arm that follows a joint reference through joint PD loops with feed-forward.

    Parameters
    ----------
    kinematics : motion_model.robot.Kinematics
        The chain, its dynamics and limits (from its URDF).
    initial_positions : array_like, shape (n,)
        Joint positions at rest at start and after :meth:`reset` [rad].
    params : SerialArmParams, optional

    Raises
    ------
    ParameterError
        A gain list of the wrong length, initial positions outside the limits.

    """

    def __init__(self, kinematics: Kinematics, initial_positions: ArrayLike,
                 params: SerialArmParams | None = None) -> None:
        self.kinematics = kinematics
        self.params = params if params is not None else SerialArmParams()
        self.joint_names = kinematics.joint_names
        n = kinematics.size
        limits = kinematics.limits
        self._lower, self._upper = limits.lower, limits.upper
        self._vmax, self._tmax = limits.velocity, limits.effort
        self._friction = np.asarray(kinematics._model.damping, dtype=float)[:n].copy() \
            if kinematics._natural_order else np.zeros(n)
        home = np.asarray(initial_positions, dtype=float)
        if home.shape != (n,) or not np.all(np.isfinite(home)):
            raise ParameterError(f'initial_positions: expected {n} finite values '
                                 f'({", ".join(self.joint_names)}), got {home.tolist()}')
        if np.any(home < self._lower) or np.any(home > self._upper):
            raise ParameterError(f'initial_positions {home.tolist()} rad outside the joint '
                                 f'limits {self._lower.tolist()} .. {self._upper.tolist()}')
        self._home = home
        p = self.params
        inertia = self._joint_inertia(home)
        w = 2.0 * math.pi * p.bandwidth_hz
        self._kp = self._gains(p.kp, 'kp', inertia * w * w)
        self._kd = self._gains(p.kd, 'kd', 2.0 * p.damping_ratio * inertia * w)
        self._orient = (p.track_orientation if p.track_orientation is not None else n >= 6)
        self._redundancy = Redundancy(rest_posture=home)
        self.reset()

    def _gains(self, given: tuple[float, ...] | None, name: str,
               default: FloatArray) -> FloatArray:
        if given is None:
            return default
        if len(given) != self.kinematics.size:
            raise ParameterError(f'SerialArmParams.{name}: expected {self.kinematics.size} '
                                 f'gains ({", ".join(self.joint_names)}), got {len(given)}')
        return np.array(given, dtype=float)

    def _joint_inertia(self, q: FloatArray) -> FloatArray:
        """Return each joint's own inertia, the diagonal of the mass matrix at ``q``."""
        kin = self.kinematics
        n = kin.size
        # M's column j is the torque of a unit acceleration of joint j, less the gravity.
        gravity = kin.inverse_dynamics(q, np.zeros(n), np.zeros(n))
        return np.array([kin.inverse_dynamics(q, np.zeros(n), np.eye(n)[j])[j] - gravity[j]
                         for j in range(n)])

    # -- state ------------------------------------------------------------------------------
    @property
    def kp(self) -> FloatArray:
        """Return the proportional gains [N m/rad]."""
        return self._kp.copy()

    @property
    def kd(self) -> FloatArray:
        """Return the derivative gains [N m s/rad]."""
        return self._kd.copy()

    @property
    def time(self) -> float:
        """Return the simulated time since the last reset [s]."""
        return self._time

    @property
    def joint_positions(self) -> FloatArray:
        """Return the joint positions [rad]."""
        return self._q.copy()

    @property
    def joint_velocities(self) -> FloatArray:
        """Return the joint velocities [rad/s]."""
        return self._qd.copy()

    @property
    def joint_torques(self) -> FloatArray:
        """Return the applied joint torques [N m]."""
        return self._tau.copy()

    @property
    def ee_position(self) -> FloatArray:
        """Return the hand's position in the base link [m], shape (3,)."""
        return self.kinematics.forward_pose(self._q)[0]

    @property
    def ee_pose(self) -> tuple[FloatArray, FloatArray]:
        """Return the hand's position (3,) [m] and axes (3, 3) in the base link."""
        return self.kinematics.forward_pose(self._q)

    @property
    def ee_velocity(self) -> FloatArray:
        """Return the hand's velocity in the base link [m/s], shape (3,)."""
        return self.kinematics.jacobian(self._q) @ self._qd

    @property
    def setpoint(self) -> FloatArray:
        """Return the hand position of the latest reference [m], shape (3,)."""
        return self._setpoint.copy()

    @property
    def setpoint_clamped(self) -> bool:
        """Tell whether the latest reference had to be clamped (out of reach or limits)."""
        return self._clamped

    @property
    def tracking_error(self) -> FloatArray:
        """Return the reference's hand position minus the hand's [m], shape (3,)."""
        return self._setpoint - self.ee_position

    def reset(self, joint_positions: ArrayLike | None = None) -> None:
        """Put the arm at rest at ``joint_positions`` (default the initial ones) [rad]."""
        n = self.kinematics.size
        q = self._home if joint_positions is None else np.asarray(joint_positions, dtype=float)
        if q.shape != (n,) or not np.all(np.isfinite(q)):
            raise ParameterError(f'joint_positions: expected {n} finite values, got '
                                 f'{np.asarray(joint_positions).tolist()}')
        self._q = np.clip(q, self._lower, self._upper).astype(float)
        self._zero = np.zeros(n)
        self._qd = np.zeros(n)
        self._qdd = np.zeros(n)
        self._tau = self.kinematics.inverse_dynamics(self._q, self._qd, self._qdd)
        self._q_ref, self._qd_ref = self._q.copy(), np.zeros(n)
        self._setpoint = self.ee_position
        self._clamped = False
        #: What the last clamping changed (a joint, its reference and the limit it was set to).
        self.clamp_detail = ''
        self._time = 0.0

    def _clamp_detail(self, wanted: FloatArray, rate: FloatArray, q_d: FloatArray,
                      qd_d: FloatArray) -> str:
        """Say which joint's reference was clamped, to what and from what."""
        names = self.kinematics.joint_names
        parts = [f'{names[j]} position {wanted[j]:.5g} rad to {q_d[j]:.5g}'
                 for j in np.flatnonzero(wanted != q_d)]
        parts += [f'{names[j]} velocity {rate[j]:.5g} rad/s to {qd_d[j]:.5g}'
                  for j in np.flatnonzero(rate != qd_d)]
        return ', '.join(parts)

    # -- following --------------------------------------------------------------------------
    def track(self, dt: float, reference: JointReference) -> None:
        """
        Advance the arm by ``dt`` along a joint reference, as a joint trajectory controller.

        Each sub-step's PD loop is given the reference at its end, plus the reference's
        inverse dynamics, M(q_d) qdd_d + c(q_d, qd_d) + g(q_d) (computed torque): the arm then
        moves as planned, not a PD loop's lag behind it. A reference outside the joint limits
        is clamped into them (see :attr:`setpoint_clamped`).

        Parameters
        ----------
        dt : float
            Duration [s], > 0 (split into sub-steps of at most ``params.internal_step_s``).
        reference : callable
            ``reference(s)`` for ``s`` in (0, dt] [s] after the step's start: joint positions
            [rad], velocities [rad/s] and accelerations [rad/s^2].
        """
        if not (math.isfinite(dt) and dt > 0.0):
            raise ParameterError(f'dt: expected a duration > 0 [s], got {dt}')
        steps = max(1, math.ceil(dt / self.params.internal_step_s - 1e-9))
        h = dt / steps
        clamped = False
        q_d = self._q_ref
        lower, upper, vmax = self._lower, self._upper, self._vmax
        rnea = self.kinematics._rnea
        # np.minimum/np.maximum: np.clip costs three times as much on these short vectors, and
        # this runs a thousand times per simulated second.
        for k in range(1, steps + 1):
            wanted, rate, curve = (np.asarray(v, dtype=float) for v in reference(k * h))
            q_d = np.minimum(np.maximum(wanted, lower), upper)
            qd_d = np.minimum(np.maximum(rate, -vmax), vmax)
            if not clamped:
                clamped = not (np.array_equal(q_d, wanted) and np.array_equal(qd_d, rate))
                if clamped:
                    self.clamp_detail = self._clamp_detail(wanted, rate, q_d, qd_d)
            self._substep(h, q_d, qd_d, rnea(q_d, qd_d, curve))
            self._q_ref, self._qd_ref = q_d, qd_d
        self._setpoint = self.kinematics.forward_pose(q_d)[0]
        self._clamped = clamped
        self._time += dt

    def step(self, dt: float, position: ArrayLike, velocity: ArrayLike | None = None,
             acceleration: ArrayLike | None = None, rotation: ArrayLike | None = None) -> None:
        """
        Advance the arm by ``dt`` towards a Cartesian setpoint, as a Cartesian controller.

        The setpoint (its velocity and acceleration feed-forward when given, zero otherwise)
        becomes a joint reference by one sample of the differential inverse kinematics from
        the reference before; the reference moves there over the step (cubic Hermite) and the
        arm tracks it as in :meth:`track`. A setpoint out of reach makes the reference go to the
        nearest reachable pose instead (see :attr:`setpoint_clamped`).

        Parameters
        ----------
        dt : float
            Duration [s], > 0.
        position : array_like, shape (3,)
            The hand's setpoint in the base link [m].
        velocity, acceleration : array_like, shape (3,), optional
            [m/s], [m/s^2].
        rotation : array_like, shape (3, 3), optional
            The hand's axes, followed when the arm tracks orientation (see
            :class:`SerialArmParams`); None: the reference's own.
        """
        x = np.asarray(position, dtype=float).reshape(1, 3)
        zero = np.zeros((1, 3))
        v = zero if velocity is None else np.asarray(velocity, dtype=float).reshape(1, 3)
        a = zero if acceleration is None else np.asarray(acceleration, dtype=float).reshape(1, 3)
        orientation = None
        if self._orient:
            axes = (self.kinematics.forward_pose(self._q_ref)[1] if rotation is None
                    else np.asarray(rotation, dtype=float))
            orientation = Orientation.held(axes, 1)
        q0, qd0 = self._q_ref, self._qd_ref
        try:
            plan = to_joint_trajectory(self.kinematics, [0.0], x, v, a, q0, qd0,
                                       orientation=orientation, redundancy=self._redundancy,
                                       tolerance_m=1e-5, tolerance_rad=1e-5)
            q1, qd1, qdd1 = plan.positions[0], plan.velocities[0], plan.accelerations[0]
            clamped = False
        except (RobotError, ParameterError):
            # Out of reach (or too near a singularity): to the nearest pose within the joint
            # limits, at rest, as a Cartesian controller's damped least squares ends up.
            rotation_goal = None if orientation is None else orientation.rotations[0]
            q1 = self.kinematics._solve(x[0], rotation_goal, q0, 1e-6, 1e-6, 0.1, 100)[0]
            qd1, qdd1 = np.zeros_like(q0), np.zeros_like(q0)
            clamped = True

        def reference(s: float) -> tuple[FloatArray, FloatArray, FloatArray]:
            f = s / dt
            f2, f3 = f * f, f * f * f
            h00, h10, h01, h11 = 2 * f3 - 3 * f2 + 1, f3 - 2 * f2 + f, -2 * f3 + 3 * f2, f3 - f2
            d00, d10 = 6 * f2 - 6 * f, 3 * f2 - 4 * f + 1
            d01, d11 = -6 * f2 + 6 * f, 3 * f2 - 2 * f
            return (h00 * q0 + h10 * dt * qd0 + h01 * q1 + h11 * dt * qd1,
                    (d00 * q0 + d01 * q1) / dt + d10 * qd0 + d11 * qd1, qdd1)

        self.track(dt, reference)
        self._clamped = self._clamped or clamped
        if not clamped:
            # The error is against the setpoint as commanded, not its inverse kinematics.
            self._setpoint = x[0].copy()

    # -- internals --------------------------------------------------------------------------
    def _substep(self, h: float, q_ref: FloatArray, qd_ref: FloatArray,
                 feedforward: FloatArray | None) -> None:
        """Integrate the controller, the actuators and the dynamics over one sub-step."""
        p = self.params
        kin = self.kinematics
        command = self._kp * (q_ref - self._q) + self._kd * (qd_ref - self._qd)
        if feedforward is not None:
            command = command + feedforward
        elif p.gravity_compensation:
            command = command + kin._rnea(self._q, self._zero, self._zero)
        command = np.minimum(np.maximum(command, -self._tmax), self._tmax)
        if p.actuator_time_constant_s > 0.0:
            share = 1.0 - math.exp(-h / p.actuator_time_constant_s)
            self._tau = self._tau + share * (command - self._tau)
        else:
            self._tau = command
        qdd = kin._aba(self._q, self._qd, self._tau - self._friction * self._qd)
        qd = np.minimum(np.maximum(self._qd + h * qdd, -self._vmax), self._vmax)
        q = self._q + h * qd
        stopped = (q < self._lower) | (q > self._upper)      # hard stops: the joint halts
        if stopped.any():
            q = np.minimum(np.maximum(q, self._lower), self._upper)
            qd = np.where(stopped, 0.0, qd)
        self._qdd = (qd - self._qd) / h
        self._q, self._qd = q, qd


class StreamAcceleration:
    """
    The acceleration of a stamped velocity stream, for a controller's feed-forward.

    What a Cartesian controller that follows a pose and twist stream can know of the
    acceleration: the difference of successive velocities over their stamps' interval (the
    acceleration half an interval ago), low-passed with time constant ``time_constant_s``
    against the jitter of a real stream.  A gap longer than ``max_gap_s`` (or a stamp that
    goes back) starts the estimate afresh at zero: the velocity before it is too old to
    difference.

    Parameters
    ----------
    time_constant_s : float
        Time constant of the first-order low-pass [s], >= 0 (0: the raw differences).
    max_gap_s : float
        Longest stamp interval that is differenced [s], >= 0.
    size : int
        Components of the velocity (3: a hand in space; 2: in a plane).

    """

    def __init__(self, time_constant_s: float, max_gap_s: float, size: int = 3) -> None:
        if not (math.isfinite(time_constant_s) and time_constant_s >= 0.0):
            raise ParameterError(f'time_constant_s: expected >= 0 [s], got {time_constant_s}')
        if not (math.isfinite(max_gap_s) and max_gap_s >= 0.0):
            raise ParameterError(f'max_gap_s: expected >= 0 [s], got {max_gap_s}')
        self.time_constant_s = time_constant_s
        self.max_gap_s = max_gap_s
        self.size = size
        self.reset()

    def reset(self) -> None:
        """Forget the stream: zero acceleration until two velocities have come."""
        self._time = -math.inf
        self._velocity = np.zeros(self.size)
        self._acceleration = np.zeros(self.size)

    @property
    def acceleration(self) -> FloatArray:
        """Return the estimate (size,) [m/s^2] (zero before two velocities close enough)."""
        return self._acceleration.copy()

    def update(self, t: float, velocity: ArrayLike) -> None:
        """Take the velocity (size,) [m/s] stamped ``t`` [s]; a stamp seen before is ignored."""
        v = np.asarray(velocity, dtype=float)
        if v.shape != (self.size,) or not np.all(np.isfinite(v)):
            raise ParameterError(f'velocity: expected {self.size} finite values [m/s], got '
                                 f'{np.asarray(velocity).tolist()}')
        gap = t - self._time
        if gap == 0.0:
            return
        if 0.0 < gap <= self.max_gap_s:
            raw = (v - self._velocity) / gap
            tau = self.time_constant_s
            share = 1.0 - math.exp(-gap / tau) if tau > 0.0 else 1.0
            self._acceleration = self._acceleration + share * (raw - self._acceleration)
        else:
            self._acceleration = np.zeros(self.size)
        self._time, self._velocity = t, v
