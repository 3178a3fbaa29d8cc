"""
Following joint trajectories the way ros2_control's JointTrajectoryController does.

:func:`validate_trajectory` checks what a trajectory_msgs/JointTrajectory carries (names, times
from start, per-point positions, velocities, accelerations) and puts it in the controller's
joint order. :class:`JointTrajectoryFollower` interpolates between the points: quintic
polynomials when accelerations are given, cubic with velocities, linear with positions only.
A new trajectory replaces the rest of the current one from its start time; before its first
point it interpolates from the state at the start time.

"""

from __future__ import annotations

import bisect
import math
from typing import List, NamedTuple, Sequence, Tuple

from motion_model.robot.errors import TrajectoryError
import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ['JointState', 'JointTrajectory', 'JointTrajectoryFollower', 'validate_trajectory',
           'spline_at', 'spline_samples']

FloatArray = NDArray[np.float64]


class JointState(NamedTuple):
    """
    Joint positions [rad], velocities [rad/s] and accelerations [rad/s^2], shape (n,) each.

    Velocities and accelerations may be None (taken as zero).
    """

    positions: ArrayLike
    velocities: ArrayLike | None = None
    accelerations: ArrayLike | None = None


class JointTrajectory(NamedTuple):
    """
    A checked trajectory in the follower's joint order.

    Attributes
    ----------
    times_from_start : ndarray, shape (k,)
        Times of the points after the trajectory's start [s], >= 0 and increasing.
    positions : ndarray, shape (k, n)
        [rad] (or [m] for prismatic joints).
    velocities, accelerations : ndarray, shape (k, n), or None
        [rad/s], [rad/s^2]; accelerations only together with velocities.

    """

    times_from_start: FloatArray
    positions: FloatArray
    velocities: FloatArray | None
    accelerations: FloatArray | None


def _point_rows(values: ArrayLike | None, k: int, names: Sequence[str], what: str,
                required: bool) -> FloatArray | None:
    """Return per-point values as (k, n), None when absent; raise naming the bad point."""
    n = len(names)
    if values is None:
        if required:
            raise TrajectoryError(f'{what}: none given; every point needs {n} (one per joint)')
        return None
    if isinstance(values, np.ndarray) and values.dtype.kind in 'fiu' \
            and values.shape == (k, n):
        # An array from a node (the common case): check it whole, name the first bad value.
        array = values.astype(float)
        bad = ~np.isfinite(array)
        if bad.any():
            i, j = (int(index) for index in np.argwhere(bad)[0])
            raise TrajectoryError(f'{what}: point {i}, joint {names[j]!r} is {array[i, j]}')
        return array
    try:
        rows = list(values)  # type: ignore[arg-type]
    except TypeError:
        raise TrajectoryError(f'{what}: expected one list of values per point, got {values!r}'
                              ) from None
    if not required and all(np.size(row) == 0 for row in rows):
        return None             # no point has any: the message left the field empty
    if len(rows) != k:
        raise TrajectoryError(f'{what}: {len(rows)} points, times_from_start has {k}')
    array = np.empty((k, n))
    for i, row in enumerate(rows):
        try:
            point = np.asarray(row, dtype=float).reshape(-1)
        except (TypeError, ValueError):
            raise TrajectoryError(f'{what}: point {i} is not a list of numbers: {row!r}'
                                  ) from None
        if point.shape != (n,):
            raise TrajectoryError(f'{what}: point {i} has {np.size(point)} values, expected '
                                  f'{n} (one per joint name{"" if required else ", or none"})')
        bad = ~np.isfinite(point)
        if bad.any():
            j = int(np.argmax(bad))
            raise TrajectoryError(f'{what}: point {i}, joint {names[j]!r} is {point[j]}')
        array[i] = point
    return array


def validate_trajectory(expected_names: Sequence[str], names: Sequence[str],
                        times_from_start: ArrayLike, positions: ArrayLike,
                        velocities: ArrayLike | None = None,
                        accelerations: ArrayLike | None = None) -> JointTrajectory:
    """
    Check a joint trajectory and put its columns in the expected joint order.

    Parameters
    ----------
    expected_names : sequence of str
        The controller's joints, in the order of the result.
    names : sequence of str
        The trajectory's joint names (the order of its per-point values).
    times_from_start : array_like, shape (k,)
        Time of each point after the start [s].
    positions : array_like, shape (k, n)
        Per point, one position per name [rad].
    velocities, accelerations : array_like, shape (k, n), optional
        Per point one value per name, or None (or every point empty: the message left them
        out). Accelerations need velocities.

    Returns
    -------
    JointTrajectory
        Copies, columns in ``expected_names`` order.

    Raises
    ------
    TrajectoryError
        Joint names missing, unknown or repeated; no points; times not finite, negative,
        repeated or unsorted; a point with the wrong number of values or a value not finite;
        accelerations without velocities.

    """
    expected = tuple(expected_names)
    given = tuple(names)
    seen = set()
    for name in given:
        if name in seen:
            raise TrajectoryError(f'joint names: {name!r} given twice')
        seen.add(name)
        if name not in expected:
            raise TrajectoryError(f'joint names: unknown joint {name!r} (expected '
                                  f'{", ".join(expected)})')
    missing = [name for name in expected if name not in seen]
    if missing:
        raise TrajectoryError(f'joint names: {", ".join(map(repr, missing))} missing '
                              f'(expected {", ".join(expected)})')
    try:
        times = np.array(times_from_start, dtype=float)
    except (TypeError, ValueError):
        raise TrajectoryError(f'times_from_start: not a list of numbers: {times_from_start!r}'
                              ) from None
    if times.ndim != 1:
        raise TrajectoryError(f'times_from_start: expected shape (k,), got {times.shape}')
    if times.size == 0:
        raise TrajectoryError('trajectory has no points')
    if not np.isfinite(times).all():
        i = int(np.argmax(~np.isfinite(times)))
        raise TrajectoryError(f'times_from_start: point {i} is {times[i]}')
    if times[0] < 0.0:
        raise TrajectoryError(f'times_from_start: point 0 at {times[0]} s, expected >= 0')
    steps = np.diff(times)
    if (steps <= 0.0).any():
        i = int(np.argmax(steps <= 0.0)) + 1
        how = 'repeated' if steps[i - 1] == 0.0 else 'not increasing'
        raise TrajectoryError(f'times_from_start {how}: point {i} at {times[i]} s after point '
                              f'{i - 1} at {times[i - 1]} s')
    k = times.shape[0]
    q = _point_rows(positions, k, given, 'positions', required=True)
    qd = _point_rows(velocities, k, given, 'velocities', required=False)
    qdd = _point_rows(accelerations, k, given, 'accelerations', required=False)
    if qdd is not None and qd is None:
        raise TrajectoryError('accelerations given without velocities: quintic interpolation '
                              'needs both')
    order = [given.index(name) for name in expected]
    if q is None:
        raise TrajectoryError('positions: none given')
    return JointTrajectory(times, q[:, order],
                           None if qd is None else qd[:, order],
                           None if qdd is None else qdd[:, order])


def _coefficients(duration: FloatArray, q0: FloatArray, v0: FloatArray, a0: FloatArray,
                  q1: FloatArray, v1: FloatArray, a1: FloatArray, degree: int) -> FloatArray:
    """
    Power-series coefficients of m segments in their local time.

    Parameters
    ----------
    duration : ndarray, shape (m, 1)
        Segment durations [s].
    q0, v0, a0, q1, v1, a1 : ndarray, shape (m, n)
        State at the start and at the end of each segment (velocities and accelerations are
        ignored below the degree that uses them).
    degree : {1, 3, 5}
        Linear, cubic or quintic.

    Returns
    -------
    ndarray, shape (m, 6, n)
        ``c[i, p]`` multiplies ``tau^p`` in segment i.

    """
    c = np.zeros((q0.shape[0], 6, q0.shape[1]))
    c[:, 0] = q0
    h = q1 - q0
    t = duration
    if degree == 1:
        c[:, 1] = h / t
    elif degree == 3:
        c[:, 1] = v0
        c[:, 2] = (3.0 * h - (2.0 * v0 + v1) * t) / (t * t)
        c[:, 3] = (-2.0 * h + (v0 + v1) * t) / (t * t * t)
    else:
        t2 = t * t
        c[:, 1] = v0
        c[:, 2] = 0.5 * a0
        c[:, 3] = (20.0 * h - (8.0 * v1 + 12.0 * v0) * t - (3.0 * a0 - a1) * t2) / (
            2.0 * t2 * t)
        c[:, 4] = (-30.0 * h + (14.0 * v1 + 16.0 * v0) * t + (3.0 * a0 - 2.0 * a1) * t2) / (
            2.0 * t2 * t2)
        c[:, 5] = (12.0 * h - 6.0 * (v1 + v0) * t + (a1 - a0) * t2) / (2.0 * t2 * t2 * t)
    return c


def spline_samples(times: ArrayLike, positions: ArrayLike, velocities: ArrayLike,
                   accelerations: ArrayLike,
                   rate_hz: float) -> Tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """
    Sample what a controller plays between the points of a trajectory, at its update rate.

    The quintic segments a JointTrajectoryController interpolates between points that carry
    positions, velocities and accelerations, evaluated on a grid of ``rate_hz`` from the first
    point's time (every point's time included), so that a limit check sees what the joints
    will do between the points, not only at them.

    Parameters
    ----------
    times, positions, velocities, accelerations : array_like
        The points, as :func:`spline_at` takes them.
    rate_hz : float
        The controller's update rate [Hz].

    Returns
    -------
    t : ndarray, shape (m,)
        The sample times [s].
    q, qd, qdd : ndarray, shape (m, n)
        The spline there (:func:`spline_at`).

    """
    if not (math.isfinite(rate_hz) and rate_hz > 0.0):
        raise TrajectoryError(f'spline_samples: rate_hz {rate_hz}: expected > 0 [Hz]')
    t = np.asarray(times, dtype=float)
    if t.ndim != 1 or t.shape[0] < 2:
        raise TrajectoryError(f'spline_samples: expected k >= 2 times, got {t.shape}')
    grid = t[0] + np.arange(int(math.floor((t[-1] - t[0]) * rate_hz + 1e-9)) + 1) / rate_hz
    samples = np.union1d(grid, t)
    return (samples, *spline_at(times, positions, velocities, accelerations, samples))


def spline_at(times: ArrayLike, positions: ArrayLike, velocities: ArrayLike,
              accelerations: ArrayLike, samples: ArrayLike
              ) -> Tuple[FloatArray, FloatArray, FloatArray]:
    """
    Evaluate the quintic spline a controller plays between the points at the times `samples`.

    Parameters
    ----------
    times : array_like, shape (k,)
        The points' times [s], increasing, k >= 2.
    positions, velocities, accelerations : array_like, shape (k, n)
        At the points [rad], [rad/s], [rad/s^2].
    samples : array_like, shape (m,)
        Where to evaluate it [s]; before the first point and after the last, the first and the
        last segment's polynomial goes on (keep them within the points).

    Returns
    -------
    q, qd, qdd : ndarray, shape (m, n)
        Positions, velocities and accelerations of the spline there.

    """
    t = np.asarray(times, dtype=float)
    q, qd, qdd = (np.asarray(values, dtype=float)
                  for values in (positions, velocities, accelerations))
    if t.ndim != 1 or t.shape[0] < 2 or q.shape != (t.shape[0], q.shape[-1]) \
            or qd.shape != q.shape or qdd.shape != q.shape:
        raise TrajectoryError(f'spline_at: expected k >= 2 times and (k, n) values, got '
                              f'{t.shape}, {q.shape}, {qd.shape}, {qdd.shape}')
    at = np.asarray(samples, dtype=float)
    segment = np.clip(np.searchsorted(t, at, side='right') - 1, 0, t.shape[0] - 2)
    coefs = _coefficients(np.diff(t)[:, None], q[:-1], qd[:-1], qdd[:-1], q[1:], qd[1:],
                          qdd[1:], 5)[segment]                      # (m, 6, n)
    tau = (at - t[segment])[:, None]
    powers = tau ** np.arange(6)                                    # (m, 6)
    position = np.einsum('mp,mpn->mn', powers, coefs)
    rate = np.einsum('mp,mpn->mn', powers[:, :5] * np.arange(1, 6), coefs[:, 1:])
    curve = np.einsum('mp,mpn->mn', powers[:, :4] * np.array([2.0, 6.0, 12.0, 20.0]),
                      coefs[:, 2:])
    return position, rate, curve


class JointTrajectoryFollower:
    """
    Interpolate joint trajectories like a JointTrajectoryController.

    The follower keeps one piecewise-polynomial reference: segments between consecutive
    points (quintic with accelerations, cubic with velocities, linear with positions only),
    and after the last point's time a hold at its positions (velocity and acceleration zero).

    Parameters
    ----------
    joint_names : sequence of str
        The controlled joints, in the order of every array here.
    initial_positions : array_like, shape (n,), optional
        Held until the first trajectory; without it, :meth:`sample` before the first
        :meth:`set_trajectory` raises.

    """

    def __init__(self, joint_names: Sequence[str],
                 initial_positions: ArrayLike | None = None) -> None:
        self.joint_names = tuple(joint_names)
        if len(set(self.joint_names)) != len(self.joint_names) or not self.joint_names:
            raise TrajectoryError(f'joint_names: expected distinct names, got '
                                  f'{list(self.joint_names)}')
        self._n = len(self.joint_names)
        # Segment i covers [starts[i], starts[i + 1]) (the last one: from its start on, a hold
        # or the tail of a trajectory); coefficients in time since starts[i].
        self._starts: List[float] = []
        self._coefs: List[FloatArray] = []
        self._holds: List[bool] = []
        self._end_time: float | None = None
        self._start_time: float | None = None
        if initial_positions is not None:
            self._hold(-math.inf, self._vector(initial_positions, 'initial_positions'))

    # -- reference -------------------------------------------------------------------------
    @property
    def start_time(self) -> float | None:
        """Return when the current trajectory started [s] (None before the first)."""
        return self._start_time

    @property
    def end_time(self) -> float | None:
        """Return when the current trajectory's last point applies [s] (None before the first)."""
        return self._end_time

    def _vector(self, value: ArrayLike, name: str) -> FloatArray:
        array = np.asarray(value, dtype=float)
        if array.shape != (self._n,):
            raise TrajectoryError(f'{name}: expected {self._n} values (one per joint of '
                                  f'{", ".join(self.joint_names)}), got shape {array.shape}')
        if not np.isfinite(array).all():
            raise TrajectoryError(f'{name}: expected finite values, got {array.tolist()}')
        return array

    def _hold(self, start: float, positions: FloatArray) -> None:
        coefs = np.zeros((6, self._n))
        coefs[0] = positions
        self._starts.append(start)
        self._coefs.append(coefs)
        self._holds.append(True)

    def _state(self, current_state: JointState | ArrayLike | None, start: float,
               now: float) -> Tuple[FloatArray, FloatArray, FloatArray]:
        """Return the state the new trajectory starts from at ``start``."""
        if self._starts and (start > now or current_state is None):
            # The current reference runs until the start (open loop when no state is given).
            return self.sample(start)
        if current_state is None:
            raise TrajectoryError('set_trajectory: no current_state and no trajectory to start '
                                  'from')
        if isinstance(current_state, tuple) and 1 <= len(current_state) <= 3 \
                and np.ndim(current_state[0]) == 1:
            parts = tuple(current_state) + (None,) * (3 - len(current_state))
        else:
            parts = (current_state, None, None)
        zero = np.zeros(self._n)
        q = self._vector(parts[0], 'current_state positions')
        qd = zero if parts[1] is None else self._vector(parts[1], 'current_state velocities')
        qdd = zero if parts[2] is None else self._vector(parts[2],
                                                         'current_state accelerations')
        if start > now:
            # No reference yet: hold the current positions until the start.
            self._hold(now, q)
            return q, zero, zero
        return q, qd, qdd

    def set_trajectory(self, start_time: float, times_from_start: ArrayLike,
                       positions: ArrayLike, velocities: ArrayLike | None,
                       accelerations: ArrayLike | None, now: float,
                       current_state: JointState | ArrayLike | None = None) -> float:
        """
        Follow a new trajectory from ``start_time`` on, replacing the rest of the current one.

        Parameters
        ----------
        start_time : float
            When the points' ``times_from_start`` count from [s] (the header stamp); 0 or a
            time before ``now`` means ``now``.
        times_from_start : array_like, shape (k,)
            [s], >= 0, increasing.
        positions : array_like, shape (k, n)
            In the follower's joint order (see :func:`validate_trajectory`) [rad].
        velocities, accelerations : array_like, shape (k, n), or None
            [rad/s], [rad/s^2]; their presence sets the interpolation (see the class).
        now : float
            The current time [s], on the clock of ``start_time``.
        current_state : JointState or array_like, shape (n,), optional
            The joints' state now (positions alone, or positions, velocities and
            accelerations). When the trajectory starts now, its first point is reached from
            this state; a trajectory starting later is reached from the current reference at
            its start time. Without it, from the current reference (open loop).

        Returns
        -------
        float
            The start time used [s].

        Raises
        ------
        TrajectoryError
            Bad points (see :func:`validate_trajectory`), a time not finite, no state to start
            from.

        """
        if not (math.isfinite(start_time) and math.isfinite(now)):
            raise TrajectoryError(f'start_time {start_time} and now {now}: expected finite '
                                  f'times [s]')
        trajectory = validate_trajectory(self.joint_names, self.joint_names, times_from_start,
                                         positions, velocities, accelerations)
        start = now if start_time == 0.0 or start_time < now else float(start_time)
        q0, qd0, qdd0 = self._state(current_state, start, now)
        # Drop what lies after the start and what ended before now (never sampled again).
        cut = bisect.bisect_left(self._starts, start)
        del self._starts[cut:], self._coefs[cut:], self._holds[cut:]
        first = bisect.bisect_right(self._starts, now) - 1
        if first > 0:
            del self._starts[:first], self._coefs[:first], self._holds[:first]
        degree = (5 if trajectory.accelerations is not None
                  else 3 if trajectory.velocities is not None else 1)
        k = trajectory.times_from_start.shape[0]
        zeros = np.zeros((k, self._n))
        qd = trajectory.velocities if trajectory.velocities is not None else zeros
        qdd = trajectory.accelerations if trajectory.accelerations is not None else zeros
        times = start + trajectory.times_from_start
        q, knots = trajectory.positions, times
        if times[0] > start:
            # The first point lies after the start: reach it from the state at the start.
            knots = np.concatenate(([start], times))
            q, qd, qdd = (np.vstack((q0, q)), np.vstack((qd0, qd)), np.vstack((qdd0, qdd)))
        durations = np.diff(knots)[:, None]
        coefs = _coefficients(durations, q[:-1], qd[:-1], qdd[:-1], q[1:], qd[1:], qdd[1:],
                              degree)
        self._starts.extend(knots[:-1].tolist())
        self._coefs.extend(coefs)
        self._holds.extend([False] * coefs.shape[0])
        self._hold(float(times[-1]), trajectory.positions[-1])
        self._start_time, self._end_time = start, float(times[-1])
        return start

    def sample(self, t: float) -> Tuple[FloatArray, FloatArray, FloatArray]:
        """
        Evaluate the reference at time ``t``.

        Parameters
        ----------
        t : float
            Time [s] on the clock of :meth:`set_trajectory`.

        Returns
        -------
        q, qd, qdd : ndarray, shape (n,)
            Positions [rad], velocities [rad/s], accelerations [rad/s^2]. Before the oldest
            segment kept: its first value, at rest.

        Raises
        ------
        TrajectoryError
            Before any trajectory (and without ``initial_positions``).

        """
        if not self._starts:
            raise TrajectoryError('sample: no trajectory yet and no initial_positions to hold')
        if not math.isfinite(t):
            raise TrajectoryError(f'sample: time {t} is not finite')
        i = bisect.bisect_right(self._starts, t) - 1
        if i > 0 and self._holds[i] and t == self._starts[i] and not self._holds[i - 1]:
            i -= 1              # the last point itself, with its velocity and acceleration
        elif i < 0 or self._holds[i]:
            zero = np.zeros(self._n)
            return self._coefs[max(i, 0)][0].copy(), zero, zero.copy()
        tau = t - self._starts[i]
        t2 = tau * tau
        t3 = t2 * tau
        basis = np.array([[1.0, tau, t2, t3, t2 * t2, t3 * t2],
                          [0.0, 1.0, 2.0 * tau, 3.0 * t2, 4.0 * t3, 5.0 * t2 * t2],
                          [0.0, 0.0, 2.0, 6.0 * tau, 12.0 * t2, 20.0 * t3]])
        values = basis @ self._coefs[i]
        return values[0], values[1], values[2]
