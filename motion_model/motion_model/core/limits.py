"""Velocity and acceleration limits of a plan: its peaks over the rest of a phase, and re-timing.

The peaks are found on the analytic derivatives: the squared speed ``s = |v|^2`` (or one
variable's ``v_j^2``) is sampled at 16 points per half-period of the fastest sine,
``sin(N pi tau)``, and every sampled local maximum (and the ends) is refined by Newton steps on
``s' = 2 v . v'`` with the exact ``s'' = 2 (v' . v' + v . v'')``, kept inside its two grid
neighbours; likewise for the acceleration with the jerk and snap.  Sampling alone would
underestimate a peak by up to ``1 - cos(pi / 16)`` = 2 % between grid points; the refinement
leaves rounding.

Re-timing keeps the rest of the phase on the same tau axis with a longer duration T' from tau_1
on, ``tau(t) = tau_1 + (t - t_1) / T'``, so velocities scale by T / T' and accelerations by
(T / T')^2.  To keep the velocity in m/s at the hand-off (and at the end, for the variables a
task constrains), the tau-slope there grows by T' / T, made up by the correction of least
acceleration energy (:func:`replanning.smooth_correction`), which leaves the position at
tau_1 and the end point unchanged.  The shortest T' that meets the limits is found by a
geometric search and bisection (peaks are not monotonic in T' in general: the first feasible
stretch on the search grid is refined, never a stretch that was not checked).  When the
longest allowed T' (a hard deadline: the world's catch time) is not enough and the plan is a
correction of a previous one, the largest share of the correction that the limits allow is
kept, and the result says how much.
"""

import math
from typing import NamedTuple, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .basis import basis_higher_derivative
from .errors import DurationError, InputError
from .replanning import smooth_correction

__all__ = ['Limits', 'Peaks', 'Retimed', 'peaks', 'within_limits', 'retime', 'stretch',
           'MAX_STRETCH', 'LIMIT_TOLERANCE']

FloatArray = NDArray[np.float64]

#: Longest re-timing without a deadline: T' <= MAX_STRETCH T.
MAX_STRETCH = 10.0
#: A peak counts as within a limit up to this relative excess (rounding of the refinement).
LIMIT_TOLERANCE = 1e-9
#: Grid points per half-period of the fastest sine.
_POINTS_PER_HALF_PERIOD = 16
#: Relative resolution of the bisections (of T' and of the kept share).
_BISECTION_RESOLUTION = 1e-3


class Limits(NamedTuple):
    """Velocity and acceleration limits; ``inf`` means none.

    A scalar bounds the Euclidean norm over the phase's variables (a Cartesian speed and
    acceleration); an array of shape (d,) bounds each variable (joint limits).
    """

    #: [u/s], scalar or shape (d,).
    max_velocity: float | FloatArray = math.inf
    #: [u/s^2], scalar or shape (d,).
    max_acceleration: float | FloatArray = math.inf


class Peaks(NamedTuple):
    """The largest velocity and acceleration over [tau_1, 1] of a plan."""

    #: Largest |v_j| per variable, shape (d,) [u/s].
    velocity: FloatArray
    #: Largest |a_j| per variable, shape (d,) [u/s^2].
    acceleration: FloatArray
    #: Largest |v| (norm over the variables) [u/s].
    speed: float
    #: Largest |a| [u/s^2].
    acceleration_norm: float
    #: Normalised time of the largest |v| [-].
    tau_speed: float
    #: Normalised time of the largest |a| [-].
    tau_acceleration: float


class Retimed(NamedTuple):
    """A plan made to meet the limits (:func:`retime`)."""

    #: Coefficients of the rest of the phase, shape (N + 2, d).
    coefficients: FloatArray
    #: Duration T' [s] from tau_1 on: the phase ends at ``t_1 + (1 - tau_1) T'``.
    duration: float
    #: Share of the correction kept, in [0, 1]: 1 unless a deadline made only part of the
    #: change from ``base`` feasible.
    kept: float
    #: Whether the limits hold over [tau_1, 1].
    feasible: bool
    #: The peaks of the returned plan.
    peaks: Peaks
    #: Why the plan was changed or cannot meet the limits ('' when it met them as given).
    reason: str


def _check(coefficients: ArrayLike, duration: float, tau1: float) -> tuple[FloatArray, float,
                                                                           float]:
    p = np.asarray(coefficients, dtype=float)
    if p.ndim != 2 or p.shape[0] < 2:
        raise InputError(f'coefficients must have shape (N + 2, d), got {p.shape}')
    if not np.all(np.isfinite(p)):
        raise InputError('coefficients contain NaN or inf')
    t_s = float(duration)
    if not math.isfinite(t_s) or t_s <= 0.0:
        raise DurationError(f'duration must be a finite number > 0 s, got {duration!r}')
    t1 = float(tau1)
    if not (0.0 <= t1 <= 1.0):
        raise InputError(f'tau_1 must be in [0, 1], got {tau1!r}')
    return p, t_s, t1


def _derivatives(p: FloatArray, tau: FloatArray, orders: Sequence[int]) -> list[FloatArray]:
    """Return ``Phi^(r)^T P`` at tau for each order r >= 1, each (k, d); one sin and cos."""
    n = p.shape[0] - 2
    omega = np.pi * np.arange(1, n + 1, dtype=float)
    angle = np.outer(tau, omega)
    waves = (np.sin(angle), np.cos(angle))
    out = []
    for r in orders:
        sign = -1.0 if r % 4 in (2, 3) else 1.0
        g = (waves[r % 2] * (sign * omega ** r)) @ p[2:]
        if r == 1:
            g += p[1]
        out.append(g)
    return out


#: Sampled maxima this close to the sampled peak (in squared value) are refined: a maximum
#: between grid points is at most 1 / cos(pi / 16)^2 - 1 = 4 % above its best sample.
_REFINE_SHARE = 0.9


def _peaks_tau(p: FloatArray, tau1: float) -> tuple[list[FloatArray], list[float], list[float]]:
    """Per order 1 (velocity) and 2 (acceleration): peaks per variable, of the norm, its tau.

    In tau units (divide by T^order).
    """
    n, d = p.shape[0] - 2, p.shape[1]
    count = max(int(math.ceil(_POINTS_PER_HALF_PERIOD * max(n, 1) * (1.0 - tau1))),
                _POINTS_PER_HALF_PERIOD) + 1
    grid = np.linspace(tau1, 1.0, count)
    sampled = _derivatives(p, grid, (1, 2))
    column_sets = [list(range(d))] + [[j] for j in range(d)]
    # Candidates: (order index, column set, start, lo, hi): the sampled interior local maxima,
    # refined within their two neighbours, and each end, refined from the middle of its grid
    # step (a maximum just inside the interval shows on the grid as a maximum at the end).
    jobs: list[tuple[int, int, float, float, float]] = []
    best: dict[tuple[int, int], tuple[float, float]] = {}
    for o in range(2):
        for c, columns in enumerate(column_sets):
            sq = np.sum(sampled[o][:, columns] ** 2, axis=1)
            top = int(np.argmax(sq))
            best[(o, c)] = (float(sq[top]), float(grid[top]))
            floor = _REFINE_SHARE * sq[top]
            inner = np.flatnonzero((sq[1:-1] >= sq[:-2]) & (sq[1:-1] >= sq[2:])
                                   & (sq[1:-1] >= floor)) + 1
            jobs.extend((o, c, float(grid[i]), float(grid[i - 1]), float(grid[i + 1]))
                        for i in inner)
            if sq[0] >= floor and sq[0] >= sq[1]:
                jobs.append((o, c, 0.5 * float(grid[0] + grid[1]), float(grid[0]),
                             float(grid[1])))
            if sq[-1] >= floor and sq[-1] >= sq[-2]:
                jobs.append((o, c, 0.5 * float(grid[-2] + grid[-1]), float(grid[-2]),
                             float(grid[-1])))
    if jobs:
        t = np.array([j[2] for j in jobs])
        lo = np.array([j[3] for j in jobs])
        hi = np.array([j[4] for j in jobs])
        masks = np.zeros((len(jobs), d))
        for i, job in enumerate(jobs):
            masks[i, column_sets[job[1]]] = 1.0
        order = np.array([j[0] for j in jobs])
        rows = np.arange(len(jobs))
        for _ in range(3):
            # Orders 1..4 at every candidate's tau; each candidate reads its own three.
            h = np.stack(_derivatives(p, t, (1, 2, 3, 4)))       # (4, jobs, d)
            h0, h1, h2 = h[order, rows], h[order + 1, rows], h[order + 2, rows]
            ds = 2.0 * np.sum(masks * h0 * h1, axis=1)
            dds = 2.0 * np.sum(masks * (h1 * h1 + h0 * h2), axis=1)
            concave = dds < 0.0
            step = np.where(concave, -ds / np.where(concave, dds, 1.0), 0.0)
            t = np.clip(t + step, lo, hi)
        final = np.stack(_derivatives(p, t, (1, 2)))[order, rows]
        values = np.sum(masks * final ** 2, axis=1)
        for i, job in enumerate(jobs):
            key = (job[0], job[1])
            if values[i] > best[key][0]:
                best[key] = (float(values[i]), float(t[i]))
    per_variable = [np.array([math.sqrt(best[(o, c)][0]) for c in range(1, d + 1)])
                    for o in range(2)]
    norms = [math.sqrt(best[(o, 0)][0]) for o in range(2)]
    taus = [best[(o, 0)][1] for o in range(2)]
    return per_variable, norms, taus


def peaks(coefficients: ArrayLike, duration: float, tau1: float = 0.0) -> Peaks:
    """Return the largest velocity and acceleration of a plan over [tau_1, 1].

    Parameters
    ----------
    coefficients : array_like, shape (N + 2, d)
        The plan.
    duration : float
        T [s] > 0 (the duration on the rest of the phase).
    tau1 : float
        Start of the interval, 0 <= tau_1 <= 1 (default 0: the whole phase).

    Returns
    -------
    Peaks
    """
    p, t_s, t1 = _check(coefficients, duration, tau1)
    per, norms, taus = _peaks_tau(p, t1)
    return Peaks(per[0] / t_s, per[1] / t_s ** 2, norms[0] / t_s, norms[1] / t_s ** 2,
                 taus[0], taus[1])


def _limit_array(value: float | ArrayLike, d: int, name: str) -> FloatArray | None:
    """None for a scalar (a norm limit), else the (d,) array; checks > 0."""
    arr = np.asarray(value, dtype=float)
    if arr.ndim == 0:
        if math.isnan(float(arr)) or float(arr) <= 0.0:
            raise InputError(f'{name} must be > 0 (inf: no limit), got {value!r}')
        return None
    if arr.shape != (d,) or np.any(np.isnan(arr)) or np.any(arr <= 0.0):
        raise InputError(f'{name} must be a number > 0 or an array of {d} numbers > 0, got '
                         f'{value!r}')
    return arr


def _excess(pk: Peaks, limits: Limits) -> float:
    """Largest ratio peak / limit over the limits (<= 1 + tolerance: within)."""
    d = pk.velocity.shape[0]
    ratio = 0.0
    for value, per, norm, name in ((limits.max_velocity, pk.velocity, pk.speed, 'max_velocity'),
                                   (limits.max_acceleration, pk.acceleration,
                                    pk.acceleration_norm, 'max_acceleration')):
        arr = _limit_array(value, d, name)
        if arr is None:
            ratio = max(ratio, norm / float(value))
        else:
            ratio = max(ratio, float(np.max(per / arr)))
    return ratio


def within_limits(coefficients: ArrayLike, duration: float, limits: Limits,
                  tau1: float = 0.0) -> bool:
    """Whether the plan's velocity and acceleration stay within ``limits`` over [tau_1, 1].

    Parameters
    ----------
    coefficients : array_like, shape (N + 2, d)
        The plan.
    duration : float
        T [s].
    limits : Limits
        Scalars bound the norms over the variables, arrays each variable.
    tau1 : float
        Start of the interval (default 0).

    Returns
    -------
    bool
    """
    return _excess(peaks(coefficients, duration, tau1), limits) <= 1.0 + LIMIT_TOLERANCE


def _unit_stretch(p: FloatArray, tau1: float, keep_velocity: bool,
                  final_velocity: Sequence[int]) -> FloatArray:
    """D with ``P + (s - 1) D`` the plan for ``T' = s T`` keeping the velocities [u/s].

    The tau-slope at tau_1 (with ``keep_velocity``) and at 1 (for ``final_velocity``) must grow
    by the factor s: the correction of least acceleration energy for a slope change of
    ``(s - 1)`` times the slope, which is linear in ``s - 1`` and in P.  Without
    ``keep_velocity`` the tau-slope at tau_1 stays (the velocity there scales by 1 / s, as a
    fresh plan's start may); zero when neither velocity is kept.
    """
    n, d = p.shape[0] - 2, p.shape[1]
    if not keep_velocity and not final_velocity:
        return np.zeros_like(p)
    slopes = basis_higher_derivative([tau1, 1.0], n, 1) @ p
    start = slopes[0] if keep_velocity else np.zeros(d)
    return smooth_correction(n, tau1, np.zeros(d), np.zeros(d), start, slopes[1],
                             final_velocity)


def stretch(coefficients: ArrayLike, tau1: float, factor: float, keep_velocity: bool = True,
            final_velocity: Sequence[int] = ()) -> FloatArray:
    """Coefficients for the rest of a phase run ``factor`` times slower (or faster) from tau_1.

    With ``T' = factor T`` the velocities [u/s] would scale by ``1 / factor``; with
    ``keep_velocity`` the one at tau_1, and at 1 the ones of ``final_velocity``, are kept by the
    correction of least acceleration energy.  Position at tau_1 and the end point never change.
    The executor's re-timing to a new arrival time can use it instead of a minimum-norm
    velocity correction.

    Parameters
    ----------
    coefficients : array_like, shape (N + 2, d)
        The plan.
    tau1 : float
        The hand-off, 0 <= tau_1 < 1.
    factor : float
        ``T' / T`` > 0.
    keep_velocity : bool
        Keep the velocity at tau_1 (default True).
    final_velocity : sequence of int
        Variables whose final velocity [u/s] is kept too (with or without ``keep_velocity``).

    Returns
    -------
    ndarray, shape (N + 2, d)
    """
    p, _, t1 = _check(coefficients, 1.0, tau1)
    f = float(factor)
    if not math.isfinite(f) or f <= 0.0:
        raise InputError(f'factor must be a finite number > 0, got {factor!r}')
    if t1 >= 1.0:
        raise InputError(f'tau_1 must be < 1, got {tau1!r}')
    return np.asarray(p + (f - 1.0) * _unit_stretch(p, t1, keep_velocity, final_velocity))


class _Screen:
    """Fast limit checks of ``X + (s - 1) Y`` at duration ``s T`` on a dense fixed grid.

    32 points per half-period of the fastest sine: a sampled peak is within
    ``1 - cos(pi / 32)`` = 0.5 % of the true one, so the searches run on these cheap grid
    values and only their result is verified with :func:`peaks`.
    """

    def __init__(self, n: int, tau1: float, limits: Limits, d: int) -> None:
        count = max(int(math.ceil(2 * _POINTS_PER_HALF_PERIOD * max(n, 1) * (1.0 - tau1))),
                    2 * _POINTS_PER_HALF_PERIOD) + 1
        grid = np.linspace(tau1, 1.0, count)
        self.bv = basis_higher_derivative(grid, n, 1)
        self.ba = basis_higher_derivative(grid, n, 2)
        self.v_limit = _limit_array(limits.max_velocity, d, 'max_velocity')
        self.a_limit = _limit_array(limits.max_acceleration, d, 'max_acceleration')
        self.limits = limits

    def values(self, p: FloatArray) -> tuple[FloatArray, FloatArray]:
        """Tau-derivatives (slopes, curvatures) of p on the grid."""
        return self.bv @ p, self.ba @ p

    def excess(self, slope: FloatArray, curvature: FloatArray, duration: float) -> float:
        """Largest peak / limit of a plan given by its grid values at ``duration``."""
        ratio = 0.0
        for values, scale, arr, value in (
                (slope, duration, self.v_limit, self.limits.max_velocity),
                (curvature, duration * duration, self.a_limit, self.limits.max_acceleration)):
            if arr is None:
                top = float(np.sqrt(np.max(np.sum(values ** 2, axis=1)))) / scale
                ratio = max(ratio, top / float(value))
            else:
                ratio = max(ratio, float(np.max(np.max(np.abs(values), axis=0) / arr)) / scale)
        return ratio


def retime(coefficients: ArrayLike, duration: float, limits: Limits, tau1: float = 0.0,
           max_duration: float | None = None, keep_velocity: bool = True,
           final_velocity: Sequence[int] = (),
           base: ArrayLike | None = None) -> Retimed:
    """Make the rest of a phase meet the limits: longer, or (at a deadline) a smaller change.

    Parameters
    ----------
    coefficients : array_like, shape (N + 2, d)
        The plan (a fresh one, or a replan's corrected coefficients).
    duration : float
        Its duration T [s] on [tau_1, 1].
    limits : Limits
        Scalars bound the norms over the variables, arrays each variable.
    tau1 : float
        The hand-off, 0 <= tau_1 < 1 (0 for a new plan); nothing before it changes.
    max_duration : float, optional
        Longest T' allowed [s] (a deadline at time D after the hand-off at t_1 is
        ``(D - t_1) / (1 - tau_1)``); default ``MAX_STRETCH * duration``; ``duration`` itself:
        no re-timing.
    keep_velocity : bool
        Keep the velocity [u/s] at tau_1 (default True: a replan's hand-off; False at the start
        of a plan from rest lets the start velocity scale down with the rest).
    final_velocity : sequence of int
        Variables whose final velocity [u/s] is kept too (those the task constrains), with or
        without ``keep_velocity``.
    base : array_like, shape (N + 2, d), optional
        The plan before the correction: when no T' up to ``max_duration`` suffices, the
        largest share ``kept`` of ``coefficients - base`` that does is taken (at the longest
        T' allowed).

    Returns
    -------
    Retimed
        ``feasible`` False (and the plan stretched as far as allowed) when even that fails,
        with the reason: the caller must not send it.
    """
    p, t_s, t1 = _check(coefficients, duration, tau1)
    if t1 >= 1.0:
        raise InputError(f'tau_1 must be < 1 to re-time, got {tau1!r}')
    limit_max = MAX_STRETCH * t_s if max_duration is None else float(max_duration)
    if not math.isfinite(limit_max) or limit_max <= 0.0:
        raise DurationError(f'max_duration must be a finite number > 0 s, got {max_duration!r}')
    ends = tuple(int(j) for j in final_velocity)
    pk = peaks(p, t_s, t1)
    ratio = _excess(pk, limits)
    if ratio <= 1.0 + LIMIT_TOLERANCE:
        return Retimed(p, t_s, 1.0, True, pk, '')
    top = max(limit_max / t_s, 1.0)
    n, d = p.shape[0] - 2, p.shape[1]
    screen = _Screen(n, t1, limits, d)
    unit = _unit_stretch(p, t1, keep_velocity, ends)
    vp, ap = screen.values(p)
    vu, au = screen.values(unit)

    def exact(q: FloatArray, factor: float) -> tuple[float, Peaks]:
        found = peaks(q, factor * t_s, t1)
        return _excess(found, limits), found

    def screened(factor: float) -> float:
        grow = factor - 1.0
        return screen.excess(vp + grow * vu, ap + grow * au, factor * t_s)

    # The shortest stretch on a geometric grid whose screened peaks meet the limits, refined by
    # bisection, then verified exactly (and lengthened a little while the 0.5 % the screen can
    # miss is still over).
    factor, previous = 1.0, 1.0
    found_factor = None
    while factor < top:
        factor = min(factor * 1.25, top)
        if screened(factor) <= 1.0:
            found_factor = factor
            break
        previous = factor
    if found_factor is not None:
        lo, hi = previous, found_factor
        while hi - lo > _BISECTION_RESOLUTION * hi:
            mid = 0.5 * (lo + hi)
            lo, hi = (lo, mid) if screened(mid) <= 1.0 else (mid, hi)
        for _ in range(8):
            candidate = p + (hi - 1.0) * unit
            over, found = exact(candidate, hi)
            if over <= 1.0:
                return Retimed(candidate, hi * t_s, 1.0, True, found,
                               f're-timed from {t_s:.4g} s to {hi * t_s:.4g} s to meet the '
                               f'limits (peak {ratio:.3g}x the limit before)')
            if hi >= top:
                break
            hi = min(hi * (1.0 + 2.0 * (over - 1.0)) + 1e-12, top)
    longest = p + (top - 1.0) * unit
    over_longest, found_longest = exact(longest, top)
    if base is not None:
        b = np.asarray(base, dtype=float)
        if b.shape != p.shape:
            raise InputError(f'base must have shape {p.shape}, got {b.shape}')
        grow = top - 1.0
        unit_b = _unit_stretch(b, t1, keep_velocity, ends)
        plan_b = b + grow * unit_b
        over_b, found_b = exact(plan_b, top)
        if over_b <= 1.0:
            vb, ab = screen.values(plan_b)
            vl, al = screen.values(longest)
            vdiff, adiff = vl - vb, al - ab

            def share(alpha: float) -> float:
                return screen.excess(vb + alpha * vdiff, ab + alpha * adiff, top * t_s)

            lo, hi = 0.0, 1.0
            while hi - lo > _BISECTION_RESOLUTION:
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if share(mid) <= 1.0 else (lo, mid)
            # Verify exactly; the screen can accept up to 0.5 % too much, so then bisect with
            # exact checks below it (first within 2 % of it, where the answer almost always is).
            best, best_found, kept = plan_b, found_b, 0.0
            over, found = exact(plan_b + lo * (longest - plan_b), top)
            if over <= 1.0:
                best, best_found, kept = plan_b + lo * (longest - plan_b), found, lo
            else:
                upper = lo
                lower = 0.98 * lo
                over, found = exact(plan_b + lower * (longest - plan_b), top)
                if over <= 1.0:
                    best, best_found, kept = plan_b + lower * (longest - plan_b), found, lower
                else:
                    lower, upper = 0.0, lower
                while upper - lower > _BISECTION_RESOLUTION:
                    mid = 0.5 * (lower + upper)
                    candidate = plan_b + mid * (longest - plan_b)
                    over, found = exact(candidate, top)
                    if over <= 1.0:
                        lower, best, best_found, kept = mid, candidate, found, mid
                    else:
                        upper = mid
            return Retimed(best, top * t_s, kept, True, best_found,
                           f'the deadline allows at most {top * t_s:.4g} s: kept '
                           f'{100.0 * kept:.1f} % of the correction to meet the limits')
    return Retimed(longest, top * t_s, 1.0, False, found_longest,
                   f'cannot meet the limits within {top * t_s:.4g} s: peak '
                   f'{over_longest:.3g}x the limit (velocity '
                   f'{found_longest.speed:.4g}, acceleration '
                   f'{found_longest.acceleration_norm:.4g})')
