"""Statistics of a phase's regression F (paper, section III-C), and the text report.

Each entry of the coefficient vector P of each variable is regressed on the conditions Q with an
intercept, the paper's plain least squares.  For every such coefficient this module gives the
ordinary-least-squares table (estimate, standard error, confidence interval, t, p), R^2, the
overall F-test and a Lilliefors test of the residuals (statsmodels), the jackknife standard
deviation of every entry of F and its ratio to the estimate, and two leave-one-out errors: one in
coefficient space (from the per-demonstration coefficients alone, so it works on a model file)
and one on the trajectories (refitting whatever model the caller passes).  A summary says
whether the paper's two claims hold on the data: residuals "Gaussian-like", and jackknife
deviations "one or two orders of magnitude" below the estimates.

Everything here is a pure function of arrays; nothing is fitted in place.
"""  # noqa: A005  (the design names this module; it is only ever imported qualified)

from __future__ import annotations

import copy
from dataclasses import dataclass
import math
from typing import Any, Callable, Protocol, Sequence, Tuple

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import stats as scipy_stats
import statsmodels.api as sm
from statsmodels.stats.diagnostic import lilliefors

from .basis import basis, resample
from .errors import InputError
from .phase_model import PhaseModel
from .regression import augment, check_conditions

__all__ = [
    'CoefficientStatistics',
    'ClaimSummary',
    'LeaveOneOutResult',
    'PhaseStatistics',
    'phase_statistics',
    'coefficient_leave_one_out',
    'leave_one_out_error',
    'phase_model_fitter',
    'model_statistics',
    'format_report',
    'coefficient_label',
    'JACKKNIFE_CLAIM_RATIO',
]

#: The paper's jackknife claim, "one or two orders of magnitude" below the estimate, read as
#: "the median ratio of jackknife deviation to |estimate| is at most 0.1".
JACKKNIFE_CLAIM_RATIO = 0.1
# A coefficient whose residuals are this small relative to its size is an exact function of the
# conditions (P[0] = start, P[1] = end - start): it has no noise to test.
_EXACT_RELATIVE_TOLERANCE = 1e-9
# A demonstration with leverage this close to 1 alone determines a parameter of the regression.
_LEVERAGE_TOLERANCE = 1e-10
# statsmodels' Lilliefors table starts at four observations.
_LILLIEFORS_MIN_SAMPLES = 4

FloatArray = NDArray[np.float64]
Demonstration = Tuple[ArrayLike, ArrayLike]
#: predict(conditions (q,), duration_s, tau (k,)) -> positions (k, d)
Predictor = Callable[[FloatArray, float, FloatArray], FloatArray]
#: fit(demonstrations, conditions (n, q)) -> a predictor for new conditions
FitFunction = Callable[[Sequence[Demonstration], FloatArray], Predictor]


class SupportsFit(Protocol):
    """A model with the ``fit`` / ``generate`` lifecycle of :class:`PhaseModel`."""

    def fit(self, demos: Any, conditions: Any) -> Any:
        """Fit on demonstrations and conditions and return the fitted model."""


@dataclass(frozen=True)
class CoefficientStatistics:
    """The regression of one entry of P of one variable on the conditions.

    Arrays are indexed by ``terms``: the condition names, then ``'intercept'`` (the column
    order of F, which multiplies [Q; 1]).  Fields a degenerate case makes meaningless are None,
    and ``note`` says why.

    Attributes
    ----------
    variable : str
        Name of the variable (e.g. ``'x'``).
    index : int
        Row of P: 0 the start, 1 the end minus the start, k >= 2 the sine sin((k - 1) pi tau).
    label : str
        Human-readable name of the row, e.g. ``'P2 sin(1 pi tau)'``.
    terms : tuple of str, length q + 1
        Regressor names.
    estimate : ndarray, shape (q + 1,)
        The row of F for this coefficient [units of the variable per unit of the condition].
    exact : bool
        The coefficient is an exact affine function of the conditions (zero residuals), as
        P[0] and P[1] are when the conditions hold the start and end positions.
    std_error, ci_low, ci_high, t_value, p_value : ndarray, shape (q + 1,) or None
        OLS standard error, ``1 - alpha`` confidence interval, t statistic, two-sided p-value.
    r_squared : float or None
        Coefficient of determination.
    f_value, f_p_value : float or None
        Overall F-test that all condition slopes are zero.
    lilliefors_statistic, lilliefors_p_value : float or None
        Lilliefors (Kolmogorov-Smirnov with estimated mean and variance) test of the residuals
        against a normal distribution.
    jackknife_std : ndarray, shape (q + 1,) or None
        Jackknife standard deviation of each entry of ``estimate``.
    jackknife_ratio : ndarray, shape (q + 1,) or None
        ``jackknife_std / |estimate|`` (inf where the estimate is 0).
    note : str
        Why fields are missing, or ``''``.
    """

    variable: str
    index: int
    label: str
    terms: Tuple[str, ...]
    estimate: FloatArray
    exact: bool
    note: str = ''
    std_error: FloatArray | None = None
    ci_low: FloatArray | None = None
    ci_high: FloatArray | None = None
    t_value: FloatArray | None = None
    p_value: FloatArray | None = None
    r_squared: float | None = None
    f_value: float | None = None
    f_p_value: float | None = None
    lilliefors_statistic: float | None = None
    lilliefors_p_value: float | None = None
    jackknife_std: FloatArray | None = None
    jackknife_ratio: FloatArray | None = None


@dataclass(frozen=True)
class LeaveOneOutResult:
    """Leave-one-out error: demonstration i predicted by a regression fitted without it.

    Attributes
    ----------
    errors : ndarray, shape (n,)
        Per held-out demonstration, the mean over the tau grid of the Euclidean distance
        between the prediction and the demonstration [units of the positions].
    mean, median, maximum : float
        Of ``errors``.
    n_samples : int
        Points of the uniform tau grid on [0, 1].
    method : str
        What was compared (for the report).
    """

    errors: FloatArray
    mean: float
    median: float
    maximum: float
    n_samples: int
    method: str


@dataclass(frozen=True)
class ClaimSummary:
    """Whether the paper's claims of section III-C hold on these data.

    Exact coefficients (no residual) take part in neither claim.

    Attributes
    ----------
    n_tested : int
        Coefficients with a Lilliefors p-value.
    n_gaussian : int
        Of those, how many have p >= alpha (normality not rejected).
    fraction_gaussian : float or None
        ``n_gaussian / n_tested``.
    binomial_p_value : float or None
        One-sided binomial test that more coefficients fail than the fraction alpha expected
        by chance when every residual is Gaussian.
    gaussian_holds : bool or None
        ``binomial_p_value >= alpha``: the failures are no more than chance.
    n_ratios : int
        Entries of F (non-exact coefficients) with a jackknife ratio.
    median_jackknife_ratio : float or None
        Median of ``jackknife_std / |estimate|`` over those entries.
    fraction_ratio_below : float or None
        Fraction of those entries with a ratio <= :data:`JACKKNIFE_CLAIM_RATIO`.
    jackknife_holds : bool or None
        ``median_jackknife_ratio <= JACKKNIFE_CLAIM_RATIO``.
    """

    n_tested: int
    n_gaussian: int
    fraction_gaussian: float | None
    binomial_p_value: float | None
    gaussian_holds: bool | None
    n_ratios: int
    median_jackknife_ratio: float | None
    fraction_ratio_below: float | None
    jackknife_holds: bool | None


@dataclass(frozen=True)
class PhaseStatistics:
    """All statistics of one phase.

    Attributes
    ----------
    phase : str
        Phase name (may be empty).
    n_demonstrations : int
        n.
    variable_names, condition_names : tuple of str
        Lengths d and q.
    n_coefficients : int
        Rows of P, N + 2.
    residual_dof : int
        n - (q + 1).
    alpha : float
        Significance level of the tests; the intervals are ``1 - alpha``.
    coefficients : tuple of CoefficientStatistics
        Variable-major: all rows of P of the first variable, then the next.
    coefficient_loo : LeaveOneOutResult or None
        Leave-one-out error of the plain regression against each demonstration's own
        N-harmonic reconstruction, from the coefficients alone.
    trajectory_loo : LeaveOneOutResult or None
        Leave-one-out error on the demonstrations, if the caller computed it
        (:func:`leave_one_out_error`).
    claims : ClaimSummary
        The paper's claims checked on these data.
    notes : tuple of str
        Degenerate cases met, in words.
    """

    phase: str
    n_demonstrations: int
    variable_names: Tuple[str, ...]
    condition_names: Tuple[str, ...]
    n_coefficients: int
    residual_dof: int
    alpha: float
    coefficients: Tuple[CoefficientStatistics, ...]
    coefficient_loo: LeaveOneOutResult | None
    trajectory_loo: LeaveOneOutResult | None
    claims: ClaimSummary
    notes: Tuple[str, ...]


def coefficient_label(index: int) -> str:
    """Name row ``index`` of P: ``'P0 start'``, ``'P1 end-start'``, ``'P2 sin(1 pi tau)'``..."""
    if index == 0:
        return 'P0 start'
    if index == 1:
        return 'P1 end-start'
    return f'P{index} sin({index - 1} pi tau)'


def _names(names: Sequence[str] | None, count: int, prefix: str, what: str) -> Tuple[str, ...]:
    if names is None:
        return tuple(f'{prefix}{i}' for i in range(count))
    out = tuple(str(name) for name in names)
    if len(out) != count:
        raise InputError(f'{what}: {len(out)} names {list(out)}, expected {count}')
    return out


def _check_inputs(coefficients: ArrayLike, conditions: ArrayLike) -> Tuple[FloatArray, FloatArray]:
    coef = np.asarray(coefficients, dtype=float)
    cond = np.asarray(conditions, dtype=float)
    if coef.ndim != 3:
        raise InputError(f'coefficients: shape {coef.shape}, expected (n, N + 2, d): one '
                         'coefficient matrix P per demonstration')
    if coef.shape[1] < 2:
        raise InputError(f'coefficients: {coef.shape[1]} rows per P, expected N + 2 >= 2')
    if cond.ndim == 1:
        cond = cond[:, None]
    if cond.ndim != 2 or cond.shape[0] != coef.shape[0]:
        raise InputError(f'conditions: shape {cond.shape}, expected ({coef.shape[0]}, q): one '
                         'row per demonstration of the coefficients')
    if not np.all(np.isfinite(coef)):
        bad = sorted({int(i) for i in np.argwhere(~np.isfinite(coef))[:, 0]})
        raise InputError(f'coefficients of demonstrations {bad} are NaN or inf')
    return coef, cond


def _design(conditions: FloatArray, condition_names: Tuple[str, ...],
            phase: str) -> FloatArray:
    """[Q 1], with the regression's own errors when it is not identified."""
    return augment(check_conditions(conditions, condition_names, phase or 'phase'))


def _jackknife(design: FloatArray, targets: FloatArray) -> Tuple[FloatArray | None, str]:
    """Leave-one-out estimates of all regressions at once, shape (n, q + 1, m).

    Deleting row i of an OLS problem changes the estimate by -(X^T X)^-1 x_i e_i / (1 - h_i)
    (the Sherman-Morrison identity), so no refit is needed.
    """
    n, p = design.shape
    if n - 1 < p:
        return None, (f'jackknife needs at least {p + 1} demonstrations (each refit drops one '
                      f'and needs {p}), have {n}')
    pseudo_inverse = np.linalg.pinv(design)                  # (p, n)
    leverage = np.einsum('ij,ji->i', design, pseudo_inverse)  # (n,)
    pivotal = np.flatnonzero(leverage > 1.0 - _LEVERAGE_TOLERANCE)
    if pivotal.size:
        return None, (f'jackknife undefined: demonstrations {pivotal.tolist()} alone determine '
                      'a parameter (leverage 1), the regression without them is singular')
    estimate = pseudo_inverse @ targets                       # (p, m)
    residuals = targets - design @ estimate                   # (n, m)
    change = pseudo_inverse.T[:, :, None] * (residuals / (1.0 - leverage)[:, None])[:, None, :]
    return estimate[None, :, :] - change, ''


def coefficient_leave_one_out(coefficients: ArrayLike, conditions: ArrayLike, *,
                              condition_names: Sequence[str] | None = None,
                              phase: str = '',
                              n_samples: int = 200) -> LeaveOneOutResult | None:
    """Leave-one-out error of the plain regression, from the per-demonstration coefficients.

    Demonstration i's coefficients are predicted from its conditions by the least-squares
    regression fitted on the others, and the prediction is compared with the demonstration's
    own N-harmonic reconstruction Phi(tau)^T P_i on a uniform tau grid.  Needs no raw data, so
    it works on a saved model.

    Parameters
    ----------
    coefficients : array_like, shape (n, N + 2, d)
        P_i of each demonstration.
    conditions : array_like, shape (n, q)
        Q_i of each demonstration.
    condition_names : sequence of str, length q, optional
        For error messages.
    phase : str
        For error messages.
    n_samples : int
        Points of the tau grid, >= 3.

    Returns
    -------
    LeaveOneOutResult or None
        None when some refit is not identified (too few demonstrations, or one demonstration
        alone determines a parameter).
    """
    coef, cond = _check_inputs(coefficients, conditions)
    n, n_coef, d = coef.shape
    design = _design(cond, _names(condition_names, cond.shape[1], 'q', 'condition_names'),
                     phase)
    if n - 1 < design.shape[1]:
        return None
    pseudo_inverse = np.linalg.pinv(design)
    leverage = np.einsum('ij,ji->i', design, pseudo_inverse)
    if np.any(leverage > 1.0 - _LEVERAGE_TOLERANCE):
        return None
    targets = coef.reshape(n, n_coef * d)
    residuals = targets - design @ (pseudo_inverse @ targets)
    # PRESS residuals: the held-out coefficients minus their leave-one-out prediction.
    press = (residuals / (1.0 - leverage)[:, None]).reshape(n, n_coef, d)
    tau = np.linspace(0.0, 1.0, n_samples)
    deviation = np.einsum('kc,icd->ikd', basis(tau, n_coef - 2), press)
    errors = np.linalg.norm(deviation, axis=2).mean(axis=1)
    return _loo_result(errors, n_samples, 'plain regression vs. the N-harmonic reconstruction '
                       'of each demonstration, from the coefficients')


def _loo_result(errors: FloatArray, n_samples: int, method: str) -> LeaveOneOutResult:
    return LeaveOneOutResult(errors=errors, mean=float(np.mean(errors)),
                             median=float(np.median(errors)), maximum=float(np.max(errors)),
                             n_samples=n_samples, method=method)


def _is_exact(target: FloatArray, residuals: FloatArray) -> bool:
    scale = float(np.max(np.abs(target)))
    return scale == 0.0 or bool(np.max(np.abs(residuals)) <= _EXACT_RELATIVE_TOLERANCE * scale)


def _ols(variable: str, index: int, target: FloatArray, design: FloatArray,
         terms: Tuple[str, ...], alpha: float,
         jackknife: FloatArray | None) -> CoefficientStatistics:
    """Statistics of one column of the regression (statsmodels OLS)."""
    n, p = design.shape
    estimate = np.asarray(np.linalg.lstsq(design, target, rcond=None)[0], dtype=np.float64)
    if n == p:
        # Interpolation: every residual is zero whatever the data, so nothing is "exact".
        return CoefficientStatistics(
            variable, index, coefficient_label(index), terms, estimate, False,
            note=(f'no residual degrees of freedom ({n} demonstrations, {p} parameters): '
                  'estimates only'))
    if _is_exact(target, target - design @ estimate):
        return CoefficientStatistics(
            variable, index, coefficient_label(index), terms, estimate, True,
            note='exact function of the conditions (no residual): nothing to test')
    jk_std: FloatArray | None = None
    jk_ratio: FloatArray | None = None
    if jackknife is not None:
        jk_std = np.sqrt((n - 1) / n * np.sum((jackknife - jackknife.mean(axis=0)) ** 2, axis=0))
        with np.errstate(divide='ignore'):
            jk_ratio = np.where(jk_std == 0.0, 0.0, jk_std / np.abs(estimate))
    fit = sm.OLS(target, design, hasconst=True).fit()
    interval = np.asarray(fit.conf_int(alpha=alpha))
    notes = []
    f_value: float | None = None
    f_p_value: float | None = None
    if p > 1:
        f_value, f_p_value = float(fit.fvalue), float(fit.f_pvalue)
    else:
        notes.append('no conditions: no F-test')
    lillie_stat: float | None = None
    lillie_p: float | None = None
    if n >= _LILLIEFORS_MIN_SAMPLES:
        statistic, p_lillie = lilliefors(np.asarray(fit.resid), dist='norm', pvalmethod='table')
        lillie_stat, lillie_p = float(statistic), float(p_lillie)
    else:
        notes.append(f'Lilliefors needs at least {_LILLIEFORS_MIN_SAMPLES} residuals, have {n}')
    return CoefficientStatistics(
        variable, index, coefficient_label(index), terms, np.asarray(fit.params, dtype=float),
        False, note='; '.join(notes), std_error=np.asarray(fit.bse, dtype=float),
        ci_low=interval[:, 0], ci_high=interval[:, 1],
        t_value=np.asarray(fit.tvalues, dtype=float),
        p_value=np.asarray(fit.pvalues, dtype=float), r_squared=float(fit.rsquared),
        f_value=f_value, f_p_value=f_p_value, lilliefors_statistic=lillie_stat,
        lilliefors_p_value=lillie_p, jackknife_std=jk_std, jackknife_ratio=jk_ratio)


def _claims(coefficients: Sequence[CoefficientStatistics], alpha: float) -> ClaimSummary:
    tested = [c.lilliefors_p_value for c in coefficients
              if not c.exact and c.lilliefors_p_value is not None]
    n_tested = len(tested)
    n_gaussian = sum(1 for p in tested if p >= alpha)
    fraction: float | None = None
    binomial: float | None = None
    gaussian_holds: bool | None = None
    if n_tested:
        fraction = n_gaussian / n_tested
        binomial = float(scipy_stats.binomtest(n_tested - n_gaussian, n_tested, alpha,
                                               alternative='greater').pvalue)
        gaussian_holds = binomial >= alpha
    ratios = np.concatenate([c.jackknife_ratio for c in coefficients
                             if not c.exact and c.jackknife_ratio is not None] or [np.empty(0)])
    median: float | None = None
    below: float | None = None
    jackknife_holds: bool | None = None
    if ratios.size:
        median = float(np.median(ratios))
        below = float(np.mean(ratios <= JACKKNIFE_CLAIM_RATIO))
        jackknife_holds = median <= JACKKNIFE_CLAIM_RATIO
    return ClaimSummary(n_tested=n_tested, n_gaussian=n_gaussian, fraction_gaussian=fraction,
                        binomial_p_value=binomial, gaussian_holds=gaussian_holds,
                        n_ratios=int(ratios.size), median_jackknife_ratio=median,
                        fraction_ratio_below=below, jackknife_holds=jackknife_holds)


def phase_statistics(coefficients: ArrayLike, conditions: ArrayLike, *,
                     variable_names: Sequence[str] | None = None,
                     condition_names: Sequence[str] | None = None, phase: str = '',
                     alpha: float = 0.05, n_samples: int = 200,
                     trajectory_loo: LeaveOneOutResult | None = None) -> PhaseStatistics:
    """Compute the section III-C statistics of one phase.

    Parameters
    ----------
    coefficients : array_like, shape (n, N + 2, d)
        P_i of each of the n demonstrations (rows: start, end - start, N sine coefficients;
        columns: variables) [units of the variable].
    conditions : array_like, shape (n, q)
        Q_i of each demonstration, in ``condition_names`` order.
    variable_names : sequence of str, length d, optional
        Default ``y0, y1, ...``.
    condition_names : sequence of str, length q, optional
        Default ``q0, q1, ...``.
    phase : str
        Phase name for the report.
    alpha : float
        Significance level of the tests (the intervals are ``1 - alpha``), in (0, 1).
    n_samples : int
        Points of the tau grid of the leave-one-out error.
    trajectory_loo : LeaveOneOutResult, optional
        The result of :func:`leave_one_out_error`, carried into the report.

    Returns
    -------
    PhaseStatistics

    Raises
    ------
    InputError
        Wrong shapes, NaN/inf, mismatched names, alpha outside (0, 1).
    ConditionError
        Fewer than q + 1 demonstrations, or [Q; 1] rank deficient (names constant conditions).
    """
    if not 0.0 < alpha < 1.0:
        raise InputError(f'alpha: {alpha}, expected a significance level in (0, 1)')
    if n_samples < 3:
        raise InputError(f'n_samples: {n_samples}, expected at least 3')
    coef, cond = _check_inputs(coefficients, conditions)
    n, n_coef, d = coef.shape
    variables = _names(variable_names, d, 'y', 'variable_names')
    condition_labels = _names(condition_names, cond.shape[1], 'q', 'condition_names')
    design = _design(cond, condition_labels, phase)
    p = design.shape[1]
    terms = condition_labels + ('intercept',)
    notes = []
    if n == p:
        notes.append(f'{n} demonstrations for {p} regression parameters (conditions + 1): no '
                     'residual degrees of freedom, so no standard errors, tests or jackknife; '
                     f'record at least {p + 2} demonstrations for them')
    targets = coef.transpose(0, 2, 1).reshape(n, d * n_coef)   # variable-major columns
    jackknife, jackknife_note = _jackknife(design, targets)
    if jackknife_note and n > p:
        notes.append(jackknife_note)
    rows = []
    for column in range(d * n_coef):
        variable, index = divmod(column, n_coef)
        rows.append(_ols(variables[variable], index, targets[:, column], design, terms, alpha,
                         None if jackknife is None else jackknife[:, :, column]))
    coefficient_loo = coefficient_leave_one_out(coef, cond, condition_names=condition_labels,
                                                phase=phase, n_samples=n_samples)
    return PhaseStatistics(
        phase=phase, n_demonstrations=n, variable_names=variables,
        condition_names=condition_labels, n_coefficients=n_coef, residual_dof=n - p,
        alpha=alpha, coefficients=tuple(rows), coefficient_loo=coefficient_loo,
        trajectory_loo=trajectory_loo, claims=_claims(rows, alpha), notes=tuple(notes))


def phase_model_fitter(model: SupportsFit) -> FitFunction:
    """Adapt a :class:`PhaseModel`-like object to the :data:`FitFunction` protocol.

    Each call fits a deep copy (so ``model`` itself is never refitted) and predicts with
    ``generate(conditions, duration=..., times=...).positions``: every fit option of the
    model (N, ridge, duration regression) is kept.
    """
    def fit(demos: Sequence[Demonstration], conditions: FloatArray) -> Predictor:
        fitted = copy.deepcopy(model).fit(list(demos), conditions)

        def predict(row: FloatArray, duration: float, tau: FloatArray) -> FloatArray:
            trajectory = fitted.generate(row, duration=duration, times=tau * duration)
            return np.asarray(trajectory.positions, dtype=float)
        return predict
    return fit


def leave_one_out_error(demos: Sequence[Demonstration], conditions: ArrayLike,
                        model: SupportsFit | FitFunction, *, n_samples: int = 200,
                        method: str = 'refit without the demonstration, generated for its '
                        'conditions and duration') -> LeaveOneOutResult:
    """Leave-one-out trajectory error: refit without demonstration i and predict it.

    Parameters
    ----------
    demos : sequence of (t (m_i,), y (m_i, d))
        The demonstrations [s], [units of the positions].
    conditions : array_like, shape (n, q)
        Q_i of each demonstration.
    model : PhaseModel-like or callable
        Either an object with ``fit(demos, conditions)`` returning a fitted model with
        ``generate(conditions, duration=, times=)`` (deep-copied, see
        :func:`phase_model_fitter`), or ``fit(demos, conditions) -> predict`` with
        ``predict(conditions (q,), duration_s, tau (k,)) -> positions (k, d)``, for any other
        predictor (e.g. a baseline).
    n_samples : int
        Points of the uniform tau grid on which both curves are compared.
    method : str
        Description carried into the report.

    Returns
    -------
    LeaveOneOutResult
        Per demonstration, the mean over the tau grid of the Euclidean point error.

    Raises
    ------
    InputError, DemonstrationError
        Mismatched counts or shapes, unusable demonstrations.
    """
    if n_samples < 3:
        raise InputError(f'n_samples: {n_samples}, expected at least 3')
    cond = np.asarray(conditions, dtype=float)
    if cond.ndim == 1:
        cond = cond[:, None]
    if cond.ndim != 2 or cond.shape[0] != len(demos):
        raise InputError(f'conditions: shape {cond.shape}, expected ({len(demos)}, q): one row '
                         'per demonstration')
    if len(demos) < 2:
        raise InputError(f'{len(demos)} demonstrations: leave-one-out needs at least 2')
    fit: FitFunction = phase_model_fitter(model) if hasattr(model, 'fit') else model
    errors = np.empty(len(demos))
    for i, demo in enumerate(demos):
        tau, observed, duration, _ = resample(demo[0], demo[1], n_samples, f'demonstration {i}')
        keep = [j for j in range(len(demos)) if j != i]
        predict = fit([demos[j] for j in keep], cond[keep])
        predicted = np.asarray(predict(cond[i], duration, tau), dtype=float)
        if predicted.shape != observed.shape:
            raise InputError(f'prediction for demonstration {i}: shape {predicted.shape}, '
                             f'expected {observed.shape}')
        errors[i] = float(np.linalg.norm(predicted - observed, axis=1).mean())
    return _loo_result(errors, n_samples, method)


def model_statistics(model: PhaseModel, demos: Sequence[Demonstration] | None = None, *,
                     alpha: float = 0.05,
                     n_samples: int | None = None) -> PhaseStatistics:
    """Compute the statistics of a fitted (or loaded) :class:`PhaseModel`.

    Parameters
    ----------
    model : PhaseModel
        Fitted, or loaded from a file saved with its training coefficients
        (``TaskModel.save(path, include_training=True)``).
    demos : sequence of (t (m_i,), y (m_i, d)), optional
        The training demonstrations, in training order; when given, the trajectory
        leave-one-out error is computed too, refitting copies of ``model`` (same options).
    alpha : float
        Significance level.
    n_samples : int, optional
        Tau grid of the leave-one-out errors (default the model's M).

    Returns
    -------
    PhaseStatistics

    Raises
    ------
    InputError
        If the model has no training coefficients, or ``demos`` do not match its training.
    """
    training = model.training
    if training.coefficients is None:
        raise InputError(f"phase '{model.name}': the model has no training coefficients P_i "
                         '(a file saved without them); save it with include_training=True to '
                         'get its statistics')
    grid = model.n_samples if n_samples is None else n_samples
    trajectory_loo = None
    if demos is not None:
        if len(demos) != training.n:
            raise InputError(f"phase '{model.name}': {len(demos)} demonstrations given, the "
                             f'model was trained on {training.n}')
        trajectory_loo = leave_one_out_error(demos, training.conditions, model, n_samples=grid)
    return phase_statistics(training.coefficients, training.conditions,
                            variable_names=model.variable_names,
                            condition_names=model.condition_names, phase=model.name,
                            alpha=alpha, n_samples=grid, trajectory_loo=trajectory_loo)


def _fmt(value: float | None, spec: str = '.4g') -> str:
    if value is None:
        return '-'
    if math.isinf(value):
        return 'inf'
    return format(value, spec)


def _claims_text(stats: PhaseStatistics) -> list[str]:
    claims = stats.claims
    level = f'{stats.alpha:.0%}'
    lines = ["paper's claims (section III-C):"]
    if claims.gaussian_holds is None:
        lines.append('  residuals Gaussian-like: not testable (no coefficient has a Lilliefors '
                     'test)')
    else:
        expected = stats.alpha * claims.n_tested
        verdict = 'holds' if claims.gaussian_holds else 'does NOT hold'
        lines.append(
            f'  residuals Gaussian-like: {claims.n_gaussian} of {claims.n_tested} coefficients '
            f'pass Lilliefors at {level} ({_fmt(claims.fraction_gaussian, ".0%")}); '
            f'{claims.n_tested - claims.n_gaussian} failures vs {expected:.1f} expected by '
            f'chance (binomial p = {_fmt(claims.binomial_p_value, ".2g")}): {verdict}')
    if claims.jackknife_holds is None:
        lines.append('  jackknife deviation << estimate: not computable (see notes)')
    else:
        verdict = 'holds' if claims.jackknife_holds else 'does NOT hold'
        lines.append(
            f'  jackknife deviation one or two orders of magnitude below the estimates: median '
            f'ratio {_fmt(claims.median_jackknife_ratio, ".3g")} over {claims.n_ratios} '
            f'entries of F ({_fmt(claims.fraction_ratio_below, ".0%")} at or below '
            f'{JACKKNIFE_CLAIM_RATIO:g}): {verdict}')
    return lines


def _loo_text(label: str, result: LeaveOneOutResult | None, unit: str) -> str:
    if result is None:
        return f'{label}: not computable (a refit without one demonstration is not identified)'
    return (f'{label}: mean {result.mean:.4g} {unit}, median {result.median:.4g} {unit}, max '
            f'{result.maximum:.4g} {unit} over {result.errors.size} demonstrations '
            f'({result.method}; {result.n_samples}-point tau grid)')


def _coefficient_table(stats: PhaseStatistics) -> list[str]:
    header = (f'{"variable":<10} {"coefficient":<20} {"R^2":>7} {"F":>10} {"p(F)":>9} '
              f'{"Lillie p":>9} {"med jk ratio":>12}  note')
    lines = [header, '-' * len(header)]
    for c in stats.coefficients:
        ratio = (None if c.jackknife_ratio is None
                 else float(np.median(c.jackknife_ratio)))
        lines.append(
            f'{c.variable:<10} {c.label:<20} {_fmt(c.r_squared, ".4f"):>7} '
            f'{_fmt(c.f_value, ".4g"):>10} {_fmt(c.f_p_value, ".2g"):>9} '
            f'{_fmt(c.lilliefors_p_value, ".3g"):>9} {_fmt(ratio, ".3g"):>12}  '
            f'{"exact" if c.exact else ""}'.rstrip())
    return lines


def _ols_table(stats: PhaseStatistics, c: CoefficientStatistics) -> list[str]:
    dof = stats.residual_dof
    q = len(stats.condition_names)
    head = f'{c.variable} {c.label}:'
    if c.r_squared is not None:
        head += f' R^2 = {c.r_squared:.4f}'
    if c.f_value is not None:
        head += f', F({q}, {dof}) = {_fmt(c.f_value)}, p = {_fmt(c.f_p_value, ".3g")}'
    if c.lilliefors_p_value is not None:
        head += (f'; Lilliefors D = {_fmt(c.lilliefors_statistic, ".3f")}, '
                 f'p = {_fmt(c.lilliefors_p_value, ".3g")}')
    if c.note:
        head += f' [{c.note}]'
    level = f'{1 - stats.alpha:.0%} CI'
    lines = [head, f'  {"term":<14} {"estimate":>11} {"std err":>10} {level:>23} {"t":>9} '
                   f'{"p":>9} {"jk std":>10} {"jk ratio":>9}']

    def cell(values: FloatArray | None, k: int, spec: str) -> str:
        return '-' if values is None else _fmt(float(values[k]), spec)
    for k, term in enumerate(c.terms):
        interval = ('-' if c.ci_low is None or c.ci_high is None
                    else f'[{c.ci_low[k]:.4g}, {c.ci_high[k]:.4g}]')
        lines.append(
            f'  {term:<14} {c.estimate[k]:>11.4g} {cell(c.std_error, k, ".3g"):>10} '
            f'{interval:>23} {cell(c.t_value, k, ".3g"):>9} {cell(c.p_value, k, ".2g"):>9} '
            f'{cell(c.jackknife_std, k, ".3g"):>10} {cell(c.jackknife_ratio, k, ".3g"):>9}')
    return lines


def format_report(statistics: PhaseStatistics | Sequence[PhaseStatistics], *,
                  unit: str = 'm', detail: bool = True) -> str:
    """Render statistics as a readable text report (the output of ``motion-model inspect``).

    Parameters
    ----------
    statistics : PhaseStatistics or sequence of PhaseStatistics
        One phase or several, reported in order.
    unit : str
        Unit of the positions, for the leave-one-out errors.
    detail : bool
        Also print the full OLS table of every coefficient (else one line per coefficient).

    Returns
    -------
    str
        The report, lines separated by newlines, no trailing newline.
    """
    phases = [statistics] if isinstance(statistics, PhaseStatistics) else list(statistics)
    blocks = []
    for stats in phases:
        name = f"phase '{stats.phase}'" if stats.phase else 'phase'
        lines = [
            f'{name}: {stats.n_demonstrations} demonstrations, {len(stats.variable_names)} '
            f'variables ({", ".join(stats.variable_names)}), {len(stats.condition_names)} '
            f'conditions ({", ".join(stats.condition_names) or "none"}), N = '
            f'{stats.n_coefficients - 2} harmonics, residual degrees of freedom '
            f'{stats.residual_dof}']
        lines += [f'note: {note}' for note in stats.notes]
        lines += _claims_text(stats)
        lines.append(_loo_text('leave-one-out error (coefficients)', stats.coefficient_loo, unit))
        if stats.trajectory_loo is not None:
            lines.append(_loo_text('leave-one-out error (trajectories)', stats.trajectory_loo,
                                   unit))
        lines.append('')
        lines += _coefficient_table(stats)
        if detail:
            for c in stats.coefficients:
                lines.append('')
                lines += _ols_table(stats, c)
        blocks.append('\n'.join(lines))
    return '\n\n'.join(blocks)
