"""Causal estimate of position, velocity and acceleration from a noisy, sampled position.

The estimator is a causal Savitzky-Golay filter on the samples' own time stamps: at each new
sample, a polynomial of order 2 or 3 is fitted by least squares to the samples of the last
``window_s`` seconds and evaluated (with its first two derivatives) at the newest sample. It
uses no future sample, so online and offline estimates are the same numbers, and it tolerates
jitter and dropped samples because it fits on the actual times.

Lag and noise (order 2, ``window_s`` 0.05 s, the juggling task's settings; at 240 Hz that is
13 samples): the fit is exact for a constant acceleration, so velocity has no lag while the
acceleration is steady, and the acceleration is a smoothed copy of the true one, delayed by
half a window: 25 ms on a ramp of acceleration; a step of acceleration is half-way after 7
samples (29 ms) and complete after the window, without overshoot. With 0.5 mm of white tracker
noise the estimates keep about 0.033 m/s (velocity) and 1.3 m/s^2 (acceleration) of noise
(standard deviations), far below what the juggling criteria look for (a velocity sign change
after 0.1-0.3 m/s, an acceleration below -12 m/s^2). During a fast change of acceleration (the
toss's stop) the velocity estimate runs ahead of the true one, by a few tenths of a m/s at the
release. Order 3 removes the acceleration's delay on ramps but overshoots a step by about 60 %
and needs a longer window for the same noise.

The fit also gives the velocity at the middle sample of its window, half a window back: there
the estimate is symmetric (for order 2, the slope of a straight-line fit: a positively
weighted average of the velocity over the window), so it has no overshoot when the hand stops
and about a third of the newest sample's noise (0.009 m/s per coordinate with the settings
above). The newest sample's estimate, by contrast, overshoots after a sharp stop (after a
minimum-jerk reach of 0.35 m in 0.5 s by some 0.06 m/s with a 100 ms window), which a speed
threshold would take for motion. The speed criteria use the middle sample's estimate, known
half a window late.

A sample farther than ``outlier_gate_m`` (plus ``max_acceleration`` dt^2 / 2, dt the time
since the last sample used: what a hand can deviate from the prediction) from the prediction of
the previous fit (a tracker glitch) is left out of the fit and the prediction stands in for it;
``max_rejected`` consecutive rejections mean the jump is real (the sensor moved, a tracker
re-alignment), and the filter restarts from the new samples.

Offline, :func:`estimate_recording` gives the same estimates for a whole recording at once:
every window's fit in a few array operations, and the gate's sequential logic exactly (see its
notes). The fit is written once, with only ``+ - * /`` and square roots, which IEEE 754 rounds
the same for a Python float and for each element of a numpy array: the sample-by-sample filter
and the vectorised one give the same numbers to the last bit.
"""

from __future__ import annotations

import bisect
import math
from typing import Any, List, NamedTuple, Sequence, Tuple

from motion_model.core.segmentation.errors import SampleError
from motion_model.core.segmentation.spec import FilterSpec
import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ['KinematicEstimate', 'CausalDifferentiator', 'RecordingEstimates',
           'estimate_recording']

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
IndexArray = NDArray[np.intp]
# A value of the shared arithmetic below: a float (one window, online) or a float64 array (the
# same value of many windows, offline). Only + - * / and square roots touch it.
Value = Any
# A fit: row k holds the x, y, z coefficients of u^k, u = (t - t_newest) / window_s.
Rows = List[List[Value]]
# Slack on time comparisons [s]: far below any sample period, far above rounding.
_TIME_EPS = 1e-9
# A window is usable once it spans this fraction of window_s (a dropout may thin it).
_READY_SPAN = 0.8
# Windows fitted together offline.
_BLOCK = 2048
# (-1)^(k - j) binomial(k, j): the powers of v = u / h - 1 in powers of u / h.
_BINOMIAL_SIGN = tuple(tuple(float((-1) ** (k - j) * math.comb(k, j)) for j in range(k + 1))
                       for k in range(4))


class KinematicEstimate(NamedTuple):
    """
    The filter's state at one sample.

    Attributes
    ----------
    time : float
        Sample time [s].
    position : ndarray, shape (3,)
        Smoothed position [m].
    velocity : ndarray, shape (3,)
        [m/s].
    acceleration : ndarray, shape (3,)
        [m/s^2].
    ready : bool
        The window is full enough for the estimate to be trusted (criteria that use it wait
        for this).
    rejected : bool
        This sample was gated as an outlier; the estimate is the previous fit's prediction.
    centre_time : float or None
        Time of the fitted window's middle sample [s] (None before the first fit, or from a
        differentiator made without ``centre``): half a window back on a uniform stream; a
        gated sample repeats the previous fit's.
    centre_velocity : ndarray, shape (3,) or None
        The fit's velocity there [m/s]: symmetric, no overshoot at a stop, less noise.

    """

    time: float
    position: FloatArray
    velocity: FloatArray
    acceleration: FloatArray
    ready: bool
    rejected: bool
    centre_time: float | None = None
    centre_velocity: FloatArray | None = None


def check_position(position: ArrayLike, name: str = 'position') -> FloatArray:
    """Return ``position`` as a finite float array of shape (3,), or raise :class:`SampleError`."""
    array = np.asarray(position, dtype=float)
    if array.shape != (3,):
        raise SampleError(f'{name}: expected an [x, y, z] array of shape (3,) [m], '
                          f'got shape {array.shape}')
    x, y, z = array.tolist()
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
        raise SampleError(f'{name}: expected finite values [m], got {[x, y, z]}')
    return array


# -- the arithmetic, shared by the sample-by-sample and the vectorised filter -----------------
def _sqrt(value: Value) -> Value:
    return math.sqrt(value) if isinstance(value, float) else np.sqrt(value)


def _sums(u: Sequence[Value], columns: Sequence[Sequence[Value]],
          order: int) -> Tuple[Value, List[Value], Rows]:
    """
    Return h and the window's sums of v^k (k = 1 .. 2 order) and of v^k x, v^k y, v^k z.

    v = u / h - 1, h = u[0] / 2, maps the window's span onto [1, -1]. Written out for each
    order (the filter's runs per sample): the same operations in the same order as a loop.
    """
    half = u[0] * 0.5
    xs, ys, zs = columns
    m1 = m2 = x0 = y0 = z0 = x1 = y1 = z1 = 0.0
    if order == 1:
        for uj, x, y, z in zip(u, xs, ys, zs):
            v = uj / half - 1.0
            m1 += v
            m2 += v * v
            x0 += x
            y0 += y
            z0 += z
            x1 += v * x
            y1 += v * y
            z1 += v * z
        return half, [m1, m2], [[x0, y0, z0], [x1, y1, z1]]
    m3 = m4 = x2 = y2 = z2 = 0.0
    if order == 2:
        for uj, x, y, z in zip(u, xs, ys, zs):
            v = uj / half - 1.0
            v2 = v * v
            m1 += v
            m2 += v2
            m3 += v2 * v
            m4 += v2 * v2
            x0 += x
            y0 += y
            z0 += z
            x1 += v * x
            y1 += v * y
            z1 += v * z
            x2 += v2 * x
            y2 += v2 * y
            z2 += v2 * z
        return half, [m1, m2, m3, m4], [[x0, y0, z0], [x1, y1, z1], [x2, y2, z2]]
    m5 = m6 = x3 = y3 = z3 = 0.0
    for uj, x, y, z in zip(u, xs, ys, zs):
        v = uj / half - 1.0
        v2 = v * v
        v3 = v2 * v
        m1 += v
        m2 += v2
        m3 += v3
        m4 += v2 * v2
        m5 += v3 * v2
        m6 += v3 * v3
        x0 += x
        y0 += y
        z0 += z
        x1 += v * x
        y1 += v * y
        z1 += v * z
        x2 += v2 * x
        y2 += v2 * y
        z2 += v2 * z
        x3 += v3 * x
        y3 += v3 * y
        z3 += v3 * z
    return half, [m1, m2, m3, m4, m5, m6], [[x0, y0, z0], [x1, y1, z1], [x2, y2, z2],
                                            [x3, y3, z3]]


def _fit_window(u: Sequence[Value], columns: Sequence[Sequence[Value]], order: int) -> Rows:
    """
    Fit a polynomial of ``order`` to one window by least squares (or to many, elementwise).

    Parameters
    ----------
    u : sequence of n values
        Sample times relative to the newest, over ``window_s``, oldest first (the last is 0).
    columns : three sequences of n values
        x, y, z of the samples [m].
    order : int
        Polynomial order, 0 to 3, at most n - 1.

    Returns
    -------
    list of order + 1 rows [x, y, z]
        Row k: the coefficients of u^k.

    Notes
    -----
    The normal equations are set up in v = u / h - 1 (see :func:`_sums`: well conditioned,
    however short the window after a restart), solved by elimination (the Gram matrix is
    positive definite: no pivoting), and the solution is expanded back into powers of u.
    """
    if order == 0:
        return [[column[-1] for column in columns]]
    half, sums, right = _sums(u, columns, order)
    if order == 2:
        return _solve_quadratic(float(len(u)), half, sums, right)
    terms = order + 1
    moments: List[Value] = [float(len(u))] + sums
    gram = [[moments[a + b] for b in range(terms)] for a in range(terms)]
    for k in range(terms):
        for i in range(k + 1, terms):
            factor = gram[i][k] / gram[k][k]
            for j in range(k + 1, terms):
                gram[i][j] = gram[i][j] - factor * gram[k][j]
            for c in range(3):
                right[i][c] = right[i][c] - factor * right[k][c]
    solution: Rows = [[]] * terms
    for i in reversed(range(terms)):
        row = []
        for c in range(3):
            total = right[i][c]
            for j in range(i + 1, terms):
                total = total - gram[i][j] * solution[j][c]
            row.append(total / gram[i][i])
        solution[i] = row
    rows: Rows = []
    for j in range(terms):
        row = []
        for c in range(3):
            total = _BINOMIAL_SIGN[j][j] * solution[j][c]
            for k in range(j + 1, terms):
                total = total + _BINOMIAL_SIGN[k][j] * solution[k][c]
            for _ in range(j):
                total = total / half
            row.append(total)
        rows.append(row)
    return rows


def _solve_quadratic(n: float, half: Value, sums: List[Value], right: Rows) -> Rows:
    """Solve the normal equations of :func:`_fit_window` for order 2, written out (per sample)."""
    m1, m2, m3, m4 = sums
    f1 = m1 / n
    f2 = m2 / n
    g11 = m2 - f1 * m1
    g12 = m3 - f1 * m2
    g21 = m3 - f2 * m1
    g22 = m4 - f2 * m2
    f3 = g21 / g11
    g22 = g22 - f3 * g12
    rows: Rows = [[], [], []]
    for r0, r1, r2 in zip(*right):
        r1 = r1 - f1 * r0
        r2 = (r2 - f2 * r0) - f3 * r1
        s2 = r2 / g22
        s1 = (r1 - g12 * s2) / g11
        s0 = ((r0 - m1 * s1) - m2 * s2) / n
        rows[0].append((s0 - s1) + s2)
        rows[1].append((s1 - 2.0 * s2) / half)
        rows[2].append(s2 / half / half)
    return rows


def _predict(rows: Rows, u: Value) -> List[Value]:
    """Return the fit's position at ``u`` (Horner's scheme), per coordinate."""
    out = []
    for c in range(3):
        value = rows[-1][c]
        for row in rows[-2::-1]:
            value = value * u + row[c]
        out.append(value)
    return out


def _evaluate(rows: Rows, u: Value, window_s: float) -> Tuple[List[Value], List[Value],
                                                              List[Value]]:
    """Return the fit's position, velocity and acceleration at ``u``, per coordinate."""
    position, velocity, acceleration = [], [], []
    for c in range(3):
        p, v, a = rows[-1][c], 0.0, 0.0
        for row in rows[-2::-1]:
            a = a * u + 2.0 * v
            v = v * u + p
            p = p * u + row[c]
        position.append(p)
        velocity.append(v / window_s)
        acceleration.append(a / (window_s * window_s))
    return position, velocity, acceleration


def _slope(rows: Rows, u: Value, window_s: float) -> List[Value]:
    """Return the fit's velocity at ``u`` [m/s], per coordinate."""
    order = len(rows) - 1
    out = []
    for c in range(3):
        value = order * rows[order][c]
        for k in range(order - 1, 0, -1):
            value = value * u + k * rows[k][c]
        out.append(value / window_s)
    return out


def _outlier(rows: Rows, reference_time: Value, t: Value, point: Sequence[Value], gate: float,
             spec: FilterSpec) -> Value:
    """Return whether a sample at ``t`` is farther from the fit's prediction than ``gate`` [m]."""
    predicted = _predict(rows, (t - reference_time) / spec.window_s)
    dx, dy, dz = (point[c] - predicted[c] for c in range(3))
    # The prediction may drift by a_max dt^2 / 2 from a hand that changes its acceleration,
    # the more so the longer samples have been gated.
    age = t - reference_time
    allowance = 0.5 * spec.max_acceleration * age * age
    return _sqrt(dx * dx + dy * dy + dz * dz) > gate + allowance


def _newest(rows: Rows, window_s: float) -> Tuple[List[Value], List[Value], List[Value]]:
    """Return position, velocity and acceleration at the newest sample (u = 0)."""
    return (list(rows[0]), [c / window_s for c in rows[1]],
            [2.0 * c / (window_s * window_s) for c in rows[2]])


class CausalDifferentiator:
    """
    Causal local-polynomial estimator of position, velocity and acceleration (3-D).

    Parameters
    ----------
    spec : FilterSpec
        Order, window, outlier gate.
    centre : bool
        Also estimate the velocity at the window's middle sample (``centre_time``,
        ``centre_velocity`` of the estimates; None without), for the speed criteria.

    """

    def __init__(self, spec: FilterSpec, centre: bool = False) -> None:
        self.spec = spec
        self.centre = centre
        self._times: List[float] = []
        self._columns: Tuple[List[float], List[float], List[float]] = ([], [], [])
        self._rows: Rows | None = None
        self._reference_time = 0.0
        self._centre: Tuple[float | None, FloatArray | None] = (None, None)
        self._fit_ready = False
        self._rejected = 0
        self._last_time: float | None = None

    def reset(self) -> None:
        """Forget every sample."""
        self._clear()
        self._rejected = 0
        self._last_time = None
        self._centre = (None, None)

    def update(self, t: float, position: ArrayLike) -> KinematicEstimate:
        """
        Add a sample and return the estimate at its time.

        Parameters
        ----------
        t : float
            Sample time [s], strictly increasing.
        position : array_like, shape (3,)
            Measured position [m].

        Returns
        -------
        KinematicEstimate

        Raises
        ------
        SampleError
            ``t`` is not finite or not after the previous sample, or ``position`` is not a
            finite (3,) array.

        """
        t = float(t)
        if not math.isfinite(t):
            raise SampleError(f'time: expected a finite time [s], got {t}')
        if self._last_time is not None and t <= self._last_time:
            raise SampleError(f'time: samples must come in increasing time; got {t!r} s after '
                              f'{self._last_time!r} s')
        point = check_position(position).tolist()
        self._last_time = t
        # Only a fit over a full window predicts well enough to judge a sample by.
        gate = self.spec.outlier_gate_m
        if (gate is not None and self._rows is not None and self._fit_ready
                and _outlier(self._rows, self._reference_time, t, point, gate, self.spec)):
            self._rejected += 1
            if self._rejected <= self.spec.max_rejected:
                u = (t - self._reference_time) / self.spec.window_s
                position, velocity, acceleration = _evaluate(self._rows, u, self.spec.window_s)
                return KinematicEstimate(t, np.array(position), np.array(velocity),
                                         np.array(acceleration), self._ready(t), True,
                                         *self._centre)
            self._clear()   # the jump persisted: it is where the sensor is now
        self._rejected = 0
        return self._accept(t, point)

    # -- internals --------------------------------------------------------------------------
    def _clear(self) -> None:
        self._times.clear()
        for column in self._columns:
            column.clear()
        self._rows = None
        self._fit_ready = False

    def _accept(self, t: float, point: Sequence[float]) -> KinematicEstimate:
        """Add a sample to the window, refit, and return the estimate at it."""
        self._times.append(t)
        for column, value in zip(self._columns, point):
            column.append(value)
        oldest = t - self.spec.window_s - _TIME_EPS
        if self._times[0] < oldest:
            keep = bisect.bisect_left(self._times, oldest)
            del self._times[:keep]
            for column in self._columns:
                del column[:keep]
        window = self.spec.window_s
        u = [(ti - t) / window for ti in self._times]
        order = min(self.spec.order, len(u) - 1)
        rows = _fit_window(u, self._columns, order)
        rows += [[0.0, 0.0, 0.0] for _ in range(self.spec.order - order)]
        self._rows = rows
        self._reference_time = t
        self._fit_ready = self._ready(t)
        if self.centre:
            middle = self._times[(len(self._times) - 1) // 2]
            self._centre = (middle, np.array(_slope(rows, (middle - t) / window, window)))
        position, velocity, acceleration = _newest(rows, window)
        return KinematicEstimate(t, np.array(position), np.array(velocity),
                                 np.array(acceleration), self._fit_ready, False, *self._centre)

    def _resume(self, times: Sequence[float], points: Sequence[Sequence[float]]) -> None:
        """Take the state after a window of accepted samples (the last is the newest)."""
        self.reset()
        for t, point in zip(times[:-1], points[:-1]):
            self._times.append(t)
            for column, value in zip(self._columns, point):
                column.append(value)
        self._last_time = times[-1]
        self._accept(times[-1], points[-1])

    def _ready(self, t: float) -> bool:
        return (len(self._times) >= self.spec.order + 2
                and t - self._times[0] >= _READY_SPAN * self.spec.window_s - _TIME_EPS)


# -- a whole recording at once ----------------------------------------------------------------
class RecordingEstimates(NamedTuple):
    """
    The filter's estimates at every sample of a recording (as :class:`KinematicEstimate`).

    Attributes
    ----------
    position, velocity, acceleration : ndarray, shape (m, 3)
        [m], [m/s], [m/s^2].
    ready, rejected : ndarray of bool, shape (m,)
    centre_index : ndarray of int, shape (m,)
        Index of the sample at the fitted window's middle (its time is ``centre_time``); -1
        without ``centre``.
    centre_velocity : ndarray, shape (m, 3), or None
        None without ``centre``.
    n_sequential : int
        Samples run through the sample-by-sample filter (around gated samples).

    """

    position: FloatArray
    velocity: FloatArray
    acceleration: FloatArray
    ready: BoolArray
    rejected: BoolArray
    centre_index: IndexArray
    centre_velocity: FloatArray | None
    n_sequential: int


def _window_fits(spec: FilterSpec, t: FloatArray, p: FloatArray, start: IndexArray) -> Rows:
    """Fit every window [start[i], i] of samples (all used), grouped by their length."""
    m = t.shape[0]
    size = np.arange(m) - start + 1
    rows: Rows = [[np.zeros(m) for _ in range(3)] for _ in range(spec.order + 1)]
    coordinates = [np.ascontiguousarray(p[:, c]) for c in range(3)]
    for n in np.unique(size).tolist():
        group = np.flatnonzero(size == n)
        # In blocks that stay in the cache, for the dozens of passes over them.
        for members in np.array_split(group, -(-group.size // _BLOCK)):
            _fit_block(spec, t, coordinates, start, members, n, rows)
    return rows


def _fit_block(spec: FilterSpec, t: FloatArray, coordinates: List[FloatArray],
               start: IndexArray, members: IndexArray, n: int, rows: Rows) -> None:
    """Fit the windows of ``members`` (all n samples long) into ``rows``."""
    window = spec.window_s
    first, now = start[members], t[members]
    u: List[FloatArray] = []
    columns: Tuple[List[FloatArray], List[FloatArray], List[FloatArray]] = ([], [], [])
    for j in range(n):
        at = first + j
        u.append((t.take(at) - now) / window)
        for column, coordinate in zip(columns, coordinates):
            column.append(coordinate.take(at))
    for k, row in enumerate(_fit_window(u, columns, min(spec.order, n - 1))):
        for c in range(3):
            rows[k][c][members] = row[c]


def estimate_recording(spec: FilterSpec, times: ArrayLike, positions: ArrayLike,
                       centre: bool = False) -> RecordingEstimates:
    """
    Run the filter over a whole recording: what :class:`CausalDifferentiator` gives, at once.

    Parameters
    ----------
    spec : FilterSpec
        The filter.
    times : array_like, shape (m,)
        Sample times [s], finite and strictly increasing.
    positions : array_like, shape (m, 3)
        Finite positions [m].
    centre : bool
        Also the window middles' velocities (as ``CausalDifferentiator(spec, centre=True)``).

    Returns
    -------
    RecordingEstimates
        The same numbers, bit for bit, as feeding the samples one by one.

    Raises
    ------
    SampleError
        Times not finite or not strictly increasing, positions not finite or not (m, 3).

    Notes
    -----
    The fit at a sample depends on which earlier samples the gate let in, and the gate on the
    fit before it, so the gate is a sequence. It is mostly silent: every window is fitted first
    as though no sample were gated (all at once), which is exact up to the first sample the
    gate takes for a glitch against these fits. From the sample before it the sample-by-sample
    filter takes over, until its window is again one such fit's (no gated sample left in it,
    no restart in it); from there the vectorised estimates hold again, up to the next glitch.
    """
    t = np.asarray(times, dtype=float)
    p = np.asarray(positions, dtype=float)
    if t.ndim != 1 or p.shape != (t.shape[0], 3):
        raise SampleError(f'expected times (m,) and positions (m, 3), got {t.shape} and '
                          f'{p.shape}')
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(p))):
        raise SampleError('times and positions must be finite')
    if t.shape[0] > 1 and not np.all(np.diff(t) > 0.0):
        raise SampleError('time: samples must come in increasing time')
    m = t.shape[0]
    window = spec.window_s
    start = np.searchsorted(t, t - window - _TIME_EPS, side='left')
    rows = _window_fits(spec, t, p, start)
    size = np.arange(m) - start + 1
    position, velocity, acceleration = (np.stack(part, axis=1) for part in _newest(rows, window))
    ready = (size >= spec.order + 2) & (t - t[start] >= _READY_SPAN * window - _TIME_EPS)
    rejected = np.zeros(m, dtype=bool)
    middle = start + (size - 1) // 2
    centre_index = middle if centre else np.full(m, -1, dtype=np.intp)
    centre_velocity = (np.stack(_slope(rows, (t[middle] - t) / window, window), axis=1)
                       if centre else None)
    flagged = np.zeros(m, dtype=bool)
    if spec.outlier_gate_m is not None and m > 1:
        previous = [[column[:-1] for column in row] for row in rows]
        flagged[1:] = ready[:-1] & _outlier(previous, t[:-1], t[1:],
                                            (p[1:, 0], p[1:, 1], p[1:, 2]),
                                            spec.outlier_gate_m, spec)
    candidates = np.flatnonzero(flagged).tolist()
    n_sequential = 0
    cursor = 0
    differentiator = CausalDifferentiator(spec, centre=centre)
    for first in candidates:
        if first < cursor:
            continue          # judged against a fit that the sequential filter replaced
        before = first - 1
        differentiator._resume(t[start[before]:first].tolist(),
                               p[start[before]:first].tolist())
        i = first
        while i < m:
            estimate = differentiator.update(float(t[i]), p[i])
            position[i], velocity[i], acceleration[i] = (estimate.position, estimate.velocity,
                                                         estimate.acceleration)
            ready[i], rejected[i] = estimate.ready, estimate.rejected
            if centre_velocity is not None and estimate.centre_time is not None:
                centre_index[i] = np.searchsorted(t, estimate.centre_time)
                centre_velocity[i] = estimate.centre_velocity
            i += 1
            # In step again: the window is the one fitted for this sample above.
            window_times = differentiator._times
            if (not estimate.rejected and len(window_times) == size[i - 1]
                    and window_times[0] == t[start[i - 1]]):
                break
        n_sequential += i - first
        cursor = i
    return RecordingEstimates(position, velocity, acceleration, ready, rejected, centre_index,
                              centre_velocity, n_sequential)
