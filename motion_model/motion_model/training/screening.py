"""Outlier-robust fitting of a phase: find and exclude demonstrations that are not instances of it.

A fumble (a hesitation, a second try) or a tracker glitch (a jump of a few samples) gives a
coefficient vector P_i far from the regression hyperplane, and plain least squares (eq. 6) bends
the hyperplane towards it.  The screening works in coefficient space, on top of any model:

1. Every non-exact entry of P is regressed on [Q; 1].  Its residuals are standardised by a
   robust scale (1.4826 times the median absolute residual), and a demonstration's distance is
   the root sum of squares of its standardised residuals (a Mahalanobis distance with a robust,
   diagonal covariance).  Residuals are leave-one-out residuals ``e_i / (1 - h_ii)`` for the
   demonstrations in the fit, and plain prediction errors for those outside it, so a
   demonstration never hides itself.
2. Concentration steps (as in least trimmed squares): refit on the ``1 - max_fraction`` share
   with the smallest distances until that subset stops changing, so a few gross outliers
   cannot mask each other through the starting fit.
3. Rejection: the score of a demonstration is the robust z-score of its log distance (median
   and MAD over the demonstrations currently kept, starting from that subset); scores above
   ``threshold`` are excluded, the rest refitted, and the rule applied again until the set of
   kept demonstrations no longer changes.  Starting from the trimmed subset, the first scores
   are too large and the kept set grows back to the inliers within a few refits.

Nothing of :class:`PhaseModel` changes: the model is refitted on the kept demonstrations, and
the result says which demonstrations were excluded and why.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass
import math
from typing import Any, List, Sequence, Tuple

from motion_model.core.basis import basis, encode, resample
from motion_model.core.errors import DemonstrationError, InputError, ModelError
import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    'DEFAULT_THRESHOLD',
    'DEFAULT_MAX_FRACTION',
    'Exclusion',
    'Screening',
    'RobustFit',
    'screen_coefficients',
    'demonstration_coefficients',
    'robust_fit',
]

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]

#: Robust z-score of the log distance above which a demonstration is excluded.  One-sided,
#: about 2e-4 of Gaussian-like inliers exceed it: with 4 phases of 50 demonstrations, a false
#: exclusion in about one data set in twenty.
DEFAULT_THRESHOLD = 3.5
#: At most this share of a phase's demonstrations is excluded (the breakdown point).
DEFAULT_MAX_FRACTION = 0.25

_MAD_TO_SIGMA = 1.4826
# A column whose residuals are this small relative to its values is exact (P[0], P[1] set from
# the start and end conditions) and carries no information about outliers.
_EXACT_RELATIVE_TOLERANCE = 1e-9
_MAX_ITERATIONS = 50


@dataclass(frozen=True)
class Exclusion:
    """One excluded demonstration and why.

    Attributes
    ----------
    index : int
        Index of the demonstration in the list given to the fit.
    kind : str
        ``'unusable'`` (the model refuses it: NaN, too few samples, time not increasing),
        ``'high-frequency'`` (most of the deviation is in the upper half of the harmonics),
        ``'glitch'`` (:func:`robust_fit`, which has the samples: high-frequency, or most of the
        deviation from the prediction in a few consecutive samples: a tracker glitch) or
        ``'shape'`` (otherwise: a fumble, another movement).
    message : str
        Why, in words, with the numbers.
    score : float
        Robust z-score of the log distance (nan for an unusable demonstration).
    distance : float
        Robust coefficient-space distance (nan for an unusable demonstration).
    rms_deviation : float
        RMS over tau and variables of the demonstration's reconstruction minus the kept
        demonstrations' prediction for its conditions [units of the positions].
    worst_coefficient : str
        The entry of P furthest off the hyperplane, e.g. ``'z P3 sin(2 pi tau)'``.
    worst_sd : float
        How far off it is, in robust standard deviations.
    """

    index: int
    kind: str
    message: str
    score: float = math.nan
    distance: float = math.nan
    rms_deviation: float = math.nan
    worst_coefficient: str = ''
    worst_sd: float = math.nan


@dataclass(frozen=True)
class Screening:
    """The result of :func:`screen_coefficients`.

    Attributes
    ----------
    included : ndarray of bool, shape (n,)
        True for the demonstrations kept.
    distances : ndarray, shape (n,)
        Robust coefficient-space distance of every demonstration to the final fit.
    scores : ndarray, shape (n,)
        Robust z-score of the log distance.
    rms_deviations : ndarray, shape (n,)
        RMS deviation of each reconstruction from the final fit's prediction [units].
    threshold : float
        The score above which a demonstration is excluded.
    exclusions : tuple of Exclusion
        The excluded demonstrations, worst first.
    iterations : int
        Refits done.
    screened : bool
        False when there were too few demonstrations to screen (then nothing is excluded).
    notes : tuple of str
        What happened beyond the plain rule (too few demonstrations, the cap reached).
    """

    included: BoolArray
    distances: FloatArray
    scores: FloatArray
    rms_deviations: FloatArray
    threshold: float
    exclusions: Tuple[Exclusion, ...]
    iterations: int
    screened: bool
    notes: Tuple[str, ...]


@dataclass(frozen=True)
class RobustFit:
    """A model fitted on the demonstrations the screening kept.

    Attributes
    ----------
    model : object
        The fitted model (a copy of the one given; the original is not touched).
    screening : Screening
        Over the usable demonstrations, indexed like the input (unusable ones are False in
        ``included`` and nan in the arrays).
    exclusions : tuple of Exclusion
        Every excluded demonstration (unusable and outliers), by index.
    included_indices : tuple of int
        Indices of the demonstrations the model was fitted on.
    """

    model: Any
    screening: Screening
    exclusions: Tuple[Exclusion, ...]
    included_indices: Tuple[int, ...]


def _label(index: int) -> str:
    if index == 0:
        return 'P0 start'
    if index == 1:
        return 'P1 end-start'
    return f'P{index} sin({index - 1} pi tau)'


_CAUSES = {
    'shape': "in the movement's shape, like a fumble or a different movement",
    'high-frequency': 'mostly in the upper harmonics, like a tracker glitch or jump',
}
# A deviation from the prediction with more than this share of its energy in a window of
# _GLITCH_WINDOW consecutive samples is a glitch, not a different movement.
_GLITCH_SHARE = 0.5
_GLITCH_WINDOW = 5


def _outlier_message(cause: str, distance: float, score: float, threshold: float,
                     worst_label: str, worst_sd: float, rms: float) -> str:
    return (f'off the regression hyperplane: robust distance {distance:.3g} scores '
            f'{score:.2f} (> {threshold:g}) against the others; deviation {cause}; worst '
            f'{worst_label} at {worst_sd:.1f} robust SD; RMS {rms:.3g} off the prediction for '
            'its conditions')


def _loo_residuals(design: FloatArray, targets: FloatArray,
                   fit_rows: BoolArray) -> FloatArray | None:
    """Residuals of every row against the OLS fit on ``fit_rows``: deleted ones for those rows.

    Returns None when a fit row has leverage 1 (its deleted residual is undefined).
    """
    x_fit = design[fit_rows]
    pinv = np.linalg.pinv(x_fit)
    estimate = pinv @ targets[fit_rows]
    residuals = targets - design @ estimate
    leverage = np.einsum('ij,ji->i', x_fit, pinv)
    if np.any(leverage > 1.0 - 1e-10):
        return None
    residuals[fit_rows] /= (1.0 - leverage)[:, None]
    return residuals


def _robust_scale(residuals: FloatArray) -> FloatArray:
    """Per column, 1.4826 times the median absolute residual (a residual is centred on 0)."""
    return _MAD_TO_SIGMA * np.median(np.abs(residuals), axis=0)


def _log_scores(distances: FloatArray, reference: BoolArray) -> FloatArray:
    """Robust z-scores of log distances: (log d - median) / (1.4826 MAD) over ``reference``."""
    logs = np.log(np.maximum(distances, np.finfo(float).tiny))
    centre = float(np.median(logs[reference]))
    spread = _MAD_TO_SIGMA * float(np.median(np.abs(logs[reference] - centre)))
    if spread <= 0.0:
        # More than half the demonstrations at the same distance: only larger ones stand out.
        return np.where(logs > centre, np.inf, 0.0)
    return (logs - centre) / spread


def screen_coefficients(coefficients: ArrayLike, conditions: ArrayLike, *,
                        variable_names: Sequence[str] | None = None,
                        threshold: float = DEFAULT_THRESHOLD,
                        max_fraction: float = DEFAULT_MAX_FRACTION,
                        n_samples: int = 200) -> Screening:
    """Find the demonstrations whose coefficients lie far off the regression hyperplane.

    Parameters
    ----------
    coefficients : array_like, shape (n, N + 2, d)
        P_i of each demonstration [units of the variables].
    conditions : array_like, shape (n, q)
        Q_i of each demonstration.
    variable_names : sequence of str, length d, optional
        For the messages; default ``y0, y1, ...``.
    threshold : float
        Robust z-score of the log distance above which a demonstration is excluded, > 0.
    max_fraction : float
        Largest share of demonstrations that may be excluded, in [0, 0.5).
    n_samples : int
        Points of the tau grid for the RMS deviations.

    Returns
    -------
    Screening
        Which demonstrations to keep, every distance and score, and an Exclusion for each one
        excluded.  With fewer than ``2 (q + 1) + 2`` demonstrations nothing is screened.

    Raises
    ------
    InputError
        Wrong shapes, NaN/inf, or parameters out of range.
    """
    coef = np.asarray(coefficients, dtype=float)
    cond = np.asarray(conditions, dtype=float)
    if coef.ndim != 3 or coef.shape[1] < 2:
        raise InputError(f'coefficients: shape {coef.shape}, expected (n, N + 2, d)')
    if cond.ndim == 1:
        cond = cond[:, None]
    if cond.ndim != 2 or cond.shape[0] != coef.shape[0]:
        raise InputError(f'conditions: shape {cond.shape}, expected ({coef.shape[0]}, q)')
    if not (np.all(np.isfinite(coef)) and np.all(np.isfinite(cond))):
        raise InputError('coefficients and conditions must be finite')
    if not (np.isfinite(threshold) and threshold > 0.0):
        raise InputError(f'threshold: {threshold!r}, expected a number > 0')
    if not 0.0 <= max_fraction < 0.5:
        raise InputError(f'max_fraction: {max_fraction!r}, expected a share in [0, 0.5)')
    n, n_coef, d = coef.shape
    names = (tuple(variable_names) if variable_names is not None
             else tuple(f'y{j}' for j in range(d)))
    if len(names) != d:
        raise InputError(f'variable_names: {len(names)} names for {d} variables')
    design = np.hstack([cond, np.ones((n, 1))])
    p = design.shape[1]
    flat = coef.transpose(0, 2, 1).reshape(n, d * n_coef)   # variable-major columns
    tau = np.linspace(0.0, 1.0, n_samples)
    phi = basis(tau, n_coef - 2)
    nan = np.full(n, np.nan)

    def rms_of(residual_rows: FloatArray) -> FloatArray:
        curves = np.einsum('kc,ijc->ikj', phi, residual_rows.reshape(-1, d, n_coef))
        return np.asarray(np.sqrt(np.mean(curves ** 2, axis=(1, 2))), dtype=float)

    if n < 2 * p + 2:
        return Screening(np.ones(n, dtype=bool), nan, nan, nan, threshold, (), 0, False,
                         (f'{n} demonstrations: too few to screen for outliers against '
                          f'{p} regression parameters (need {2 * p + 2})',))
    full_fit = design @ (np.linalg.pinv(design) @ flat)
    magnitude = np.max(np.abs(flat), axis=0)
    informative = np.max(np.abs(flat - full_fit), axis=0) > _EXACT_RELATIVE_TOLERANCE * np.maximum(
        magnitude, np.finfo(float).tiny)
    if not np.any(informative):
        return Screening(np.ones(n, dtype=bool), np.zeros(n), np.zeros(n), np.zeros(n),
                         threshold, (), 0, True,
                         ('every coefficient is an exact function of the conditions: nothing '
                          'to screen',))
    targets = flat[:, informative]
    columns = np.flatnonzero(informative)
    max_excluded = min(int(math.floor(max_fraction * n)), n - (p + 3))
    n_keep = n - max_excluded
    notes: List[str] = []
    iterations = 0

    def distances_for(fit_rows: BoolArray) -> Tuple[FloatArray, FloatArray, FloatArray]:
        nonlocal iterations
        iterations += 1
        residuals = _loo_residuals(design, targets, fit_rows)
        if residuals is None:
            # A fit row alone fixes a parameter: fall back to plain residuals for the distances.
            x_fit = design[fit_rows]
            residuals = targets - design @ (np.linalg.pinv(x_fit) @ targets[fit_rows])
        scale = _robust_scale(residuals[fit_rows])
        usable = scale > 0.0
        standardised = residuals[:, usable] / scale[usable]
        return np.sqrt(np.sum(standardised ** 2, axis=1)), standardised, residuals

    # Concentration steps from the plain fit on everything.
    subset = np.ones(n, dtype=bool)
    distances, _, _ = distances_for(subset)
    for _ in range(_MAX_ITERATIONS):
        new_subset = np.zeros(n, dtype=bool)
        new_subset[np.argsort(distances, kind='stable')[:n_keep]] = True
        if np.array_equal(new_subset, subset):
            break
        subset = new_subset
        distances, _, _ = distances_for(subset)
    # Rejection, refitting on the kept demonstrations until the kept set is stable.
    included = subset
    for _ in range(_MAX_ITERATIONS):
        distances, standardised, residuals = distances_for(included)
        scores = _log_scores(distances, included)
        flagged = scores > threshold
        if np.count_nonzero(flagged) > max_excluded:
            worst = np.argsort(-scores, kind='stable')[:max_excluded]
            flagged = np.zeros(n, dtype=bool)
            flagged[worst] = True
            cap_note = (f'{int(np.count_nonzero(scores > threshold))} demonstrations score '
                        f'above {threshold:g}; only the worst {max_excluded} '
                        f'({max_fraction:.0%} at most) are excluded')
        else:
            cap_note = ''
        new_included = ~flagged
        if np.array_equal(new_included, included):
            break
        included = new_included
    if cap_note:
        notes.append(cap_note)
    full_residuals = np.zeros((n, d * n_coef))
    full_residuals[:, columns] = residuals
    rms = rms_of(full_residuals)
    usable_columns = columns[_robust_scale(residuals[included]) > 0.0]
    high = n_coef // 2 + 1   # rows above this hold the upper half of the harmonics
    exclusions = []
    for i in np.argsort(-scores, kind='stable'):
        if included[i]:
            continue
        z = standardised[i]
        worst_column = int(usable_columns[int(np.argmax(np.abs(z)))])
        variable, row = divmod(worst_column, n_coef)
        rows = usable_columns % n_coef
        share_high = float(np.sum(z[rows > high] ** 2) / max(float(np.sum(z ** 2)), 1e-300))
        kind = 'high-frequency' if share_high > 0.5 else 'shape'
        worst_label = f'{names[variable]} {_label(row)}'
        worst_sd = abs(float(z[np.argmax(np.abs(z))]))
        exclusions.append(Exclusion(
            index=int(i), kind=kind,
            message=_outlier_message(_CAUSES[kind], float(distances[i]), float(scores[i]),
                                     threshold, worst_label, worst_sd, float(rms[i])),
            score=float(scores[i]), distance=float(distances[i]), rms_deviation=float(rms[i]),
            worst_coefficient=worst_label, worst_sd=worst_sd))
    return Screening(included=included, distances=distances, scores=scores,
                     rms_deviations=rms, threshold=threshold, exclusions=tuple(exclusions),
                     iterations=iterations, screened=True, notes=tuple(notes))


def demonstration_coefficients(demos: Sequence[Tuple[ArrayLike, ArrayLike]], n_harmonics: int,
                               n_samples: int = 200) -> FloatArray:
    """Coefficients P_i of demonstrations: resampled on the tau grid, then encoded (eq. 3-4).

    Parameters
    ----------
    demos : sequence of (t (m_i,), y (m_i, d))
        Demonstrations [s], [units].
    n_harmonics : int
        N.
    n_samples : int
        M, the points of the tau grid.

    Returns
    -------
    ndarray, shape (n, N + 2, d)

    Raises
    ------
    DemonstrationError
        A demonstration is unusable (the message names its index).
    """
    return np.stack([encode(resample(t, y, n_samples, f'demonstration {i}').positions,
                            n_harmonics) for i, (t, y) in enumerate(demos)])


def _localised(model: Any, demo: Tuple[ArrayLike, ArrayLike],
               conditions: FloatArray) -> Tuple[float, float] | None:
    """Where a demonstration's deviation from the model is concentrated, if it is.

    Returns ``(tau, peak deviation [units])`` when more than half the squared deviation lies in
    a few consecutive samples (a glitch), else None.
    """
    t = np.asarray(demo[0], dtype=float)
    y = np.asarray(demo[1], dtype=float).reshape(t.size, -1)
    elapsed = t - t[0]
    try:
        predicted = model.generate(conditions, duration=float(elapsed[-1]),
                                   times=elapsed).positions
    except ModelError:
        return None
    energy = np.sum((y - predicted) ** 2, axis=1)
    total = float(np.sum(energy))
    if not total > 0.0 or t.size < 4 * _GLITCH_WINDOW:
        return None
    window = np.convolve(energy, np.ones(_GLITCH_WINDOW), mode='same')
    centre = int(np.argmax(window))
    if float(window[centre]) <= _GLITCH_SHARE * total:
        return None
    lo, hi = max(0, centre - _GLITCH_WINDOW), min(t.size, centre + _GLITCH_WINDOW + 1)
    peak = lo + int(np.argmax(energy[lo:hi]))
    return float(elapsed[peak] / elapsed[-1]), float(np.sqrt(energy[peak]))


# The tau grid a demonstration is resampled onto when only resample's checks are wanted.
_CHECK_GRID = np.zeros(1)


def _probe(model: Any, demos: Sequence[Tuple[ArrayLike, ArrayLike]],
           conditions: FloatArray) -> Tuple[Any, bool]:
    """Fit a copy of ``model`` for its coefficients; return it and whether it is the model's fit.

    The coefficients (and N) do not depend on the ridge: where the model has one, the copy is
    fitted without it first, which costs a least-squares solve instead of the ridge's search.
    Where that cannot fit the conditions (too few demonstrations, or degenerate ones, for the
    plain regression), the copy is fitted as the model is.
    """
    ridge = getattr(model, 'ridge', 0.0)
    if not (isinstance(ridge, str) or ridge != 0.0):
        return copy.deepcopy(model).fit(demos, conditions), True
    plain = copy.deepcopy(model)
    plain.ridge = 0.0
    try:
        return plain.fit(demos, conditions), False
    except ModelError:
        return copy.deepcopy(model).fit(demos, conditions), True


def robust_fit(model: Any, demos: Sequence[Tuple[ArrayLike, ArrayLike]],
               conditions: ArrayLike, *, threshold: float = DEFAULT_THRESHOLD,
               max_fraction: float = DEFAULT_MAX_FRACTION, phase: str = '') -> RobustFit:
    """Fit a copy of ``model`` on the demonstrations that are instances of the phase.

    Unusable demonstrations (the model's own checks reject them) are excluded first; the rest
    are screened with :func:`screen_coefficients` on the coefficients the model itself
    computes (same N, same tau grid), and the copy is fitted on the kept ones.

    Parameters
    ----------
    model : PhaseModel
        An unfitted or fitted model; it is deep-copied, never changed.
    demos : sequence of (t (m_i,), y (m_i, d))
        Demonstrations [s], [units].
    conditions : array_like, shape (n, q)
        Q_i of each demonstration.
    threshold, max_fraction : float
        See :func:`screen_coefficients`.
    phase : str
        Phase name for the messages.

    Returns
    -------
    RobustFit
        The fitted copy, the screening and every exclusion with its reason.

    Raises
    ------
    ModelError
        From the final fit (e.g. too few demonstrations left, degenerate conditions).
    """
    cond = np.asarray(conditions, dtype=float)
    if cond.ndim == 1:
        cond = cond[:, None]
    if cond.ndim != 2 or cond.shape[0] != len(demos):
        raise InputError(f"phase '{phase}': conditions of shape {cond.shape} for "
                         f'{len(demos)} demonstrations')
    n_samples = int(getattr(model, 'n_samples', 200))
    exclusions: List[Exclusion] = []
    usable: List[int] = []
    for i, (t, y) in enumerate(demos):
        try:
            # Only its checks: the model resamples what it fits.
            resample(t, y, n_samples, f"phase '{phase}', demonstration {i}", grid=_CHECK_GRID)
        except DemonstrationError as err:
            exclusions.append(Exclusion(index=i, kind='unusable', message=str(err)))
            continue
        if not np.all(np.isfinite(cond[i])):
            exclusions.append(Exclusion(
                index=i, kind='unusable',
                message=f"phase '{phase}', demonstration {i}: a condition is NaN or inf"))
            continue
        usable.append(i)
    kept_demos = [demos[i] for i in usable]
    # The model computes the coefficients (its N, given or chosen for a tolerance, its grid).
    probe, final = _probe(model, kept_demos, cond[usable])
    training = getattr(probe, 'training', None)
    coefficients = getattr(training, 'coefficients', None)
    if coefficients is None:
        coefficients = demonstration_coefficients(kept_demos, int(probe.n_harmonics), n_samples)
    screening = screen_coefficients(coefficients, cond[usable],
                                    variable_names=getattr(probe, 'variable_names', None),
                                    threshold=threshold, max_fraction=max_fraction,
                                    n_samples=n_samples)
    index_map = np.asarray(usable, dtype=int)
    kept = [int(i) for i in index_map[screening.included]]
    if len(kept) == len(demos):
        fitted = probe if final else copy.deepcopy(model).fit(kept_demos, cond[usable])
    else:
        try:
            fitted = copy.deepcopy(model).fit([demos[i] for i in kept], cond[kept])
        except ModelError as err:
            raise type(err)(f"phase '{phase}': after excluding "
                            f'{len(exclusions) + len(screening.exclusions)} '
                            f'demonstrations: {err}') from None
    for item in screening.exclusions:
        original = int(index_map[item.index])
        kind, message = item.kind, item.message
        local = _localised(fitted, demos[original], cond[original])
        if kind == 'high-frequency':
            kind = 'glitch'
        if local is not None:
            kind = 'glitch'
            message = _outlier_message(
                f'concentrated in a few samples around tau = {local[0]:.2f} (up to '
                f'{local[1]:.3g} off), a tracker glitch', item.distance, item.score,
                screening.threshold, item.worst_coefficient, item.worst_sd,
                item.rms_deviation)
        exclusions.append(Exclusion(
            index=original, kind=kind, message=message, score=item.score,
            distance=item.distance, rms_deviation=item.rms_deviation,
            worst_coefficient=item.worst_coefficient, worst_sd=item.worst_sd))
    full = len(demos)

    def spread(values: FloatArray, fill: float) -> FloatArray:
        out = np.full(full, fill)
        out[index_map] = values
        return out
    included = np.zeros(full, dtype=bool)
    included[kept] = True
    mapped = Screening(included=included, distances=spread(screening.distances, math.nan),
                       scores=spread(screening.scores, math.nan),
                       rms_deviations=spread(screening.rms_deviations, math.nan),
                       threshold=screening.threshold,
                       exclusions=tuple(e for e in exclusions if e.kind != 'unusable'),
                       iterations=screening.iterations, screened=screening.screened,
                       notes=screening.notes)
    return RobustFit(model=fitted, screening=mapped,
                     exclusions=tuple(sorted(exclusions, key=lambda e: e.index)),
                     included_indices=tuple(kept))
