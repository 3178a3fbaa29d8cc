"""The regression of coefficients on conditions (eq. 5-6), plain or ridge-regularised.

``F = [P_1 ... P_n] [Q~_1 ... Q~_n]^+`` with ``Q~ = [Q; 1]`` maps the augmented conditions to
the coefficients.  With ``ridge=0`` it is exactly the paper's SVD pseudo-inverse.  Otherwise the
conditions are centred and scaled to unit standard deviation, the intercept is not penalised,
and the strength (on the standardised conditions) is one given number for every output, or is
chosen from the training data on a log grid from 0 (the plain regression) to infinity (the
slopes vanish and the output is its training mean) by one of :data:`RIDGE_METHODS`:

- ``'evidence'`` (empirical Bayes, what ``'auto'`` means): the marginal likelihood of each
  output under the prior ``slopes ~ N(0, sigma^2 / lambda)`` (sigma^2 profiled out,
  :func:`evidence_scores`), and a prior over lambda learned from all outputs of a group (the
  distribution on the grid that maximises their joint marginal likelihood); each output takes
  the posterior mean of its degrees of freedom (:func:`_mixture_strengths`).  The group's
  outputs borrow strength from each other: with few demonstrations they share one strength,
  with many each gets its own;
- ``'evidence-pooled'``: one strength per group, maximising the summed marginal likelihood;
- ``'gcv'``: the smallest generalised cross-validation error summed over the group;
- ``'loo'``: the smallest closed-form leave-one-out error summed over the group;
- ``'<method>-coefficient'``: the same criterion for each output on its own (every output its
  own group; ``'loo-coefficient'`` was ``'auto'`` before format 3).

The caller says which outputs share a strength (``groups``); :class:`phase_model.PhaseModel`
gives all sine coefficients of a phase one strength and each straight-line coefficient its own.
One strength for many outputs is chosen from n times as many numbers as one per output, so it
does not overfit the few demonstrations the way a strength per coefficient does.

The prior's mean is slopes of 0: the training mean of every output, which for the sine
coefficients is the mean demonstration, shifted to new conditions by the exact start and end
rows.  So a strength > 0 (given or chosen) fits from any number n >= 1 of demonstrations and
from degenerate conditions (constant, or linearly dependent across the demonstrations): the
data move the slopes only along the principal directions of the standardised conditions that
they span, and elsewhere the slopes stay at the prior mean (:func:`condition_directions`).  A
chosen strength is estimated in the sub-model of the leading ``min(rank, n - 2)`` directions
(:func:`chosen_directions`), which leaves every output one residual degree of freedom: with
n <= rank + 1 demonstrations the full model fits the centred data exactly at every strength,
and the data cannot tell the noise from the slopes.  The fit then uses the same sub-model, and
a group keeps its slopes only if they predict each demonstration from the others better than
the others' mean does (one residual degree of freedom measures the noise poorly).  With
n <= 2 (or no condition that varies) there is no direction: the strength is infinite and the
model is the shifted mean (with n = 1, the one demonstration).  ``ridge=0``, the paper, needs
n >= q + 1 demonstrations with ``[Q; 1]`` of full rank (:func:`check_conditions`).

The fit also estimates the residual covariance of the outputs, from which
:class:`Predictive` gives the predictive distribution of the outputs for new
conditions (the Bayesian posterior predictive of the ridge, with the prior's variance along the
directions the slopes do not use; the textbook OLS prediction interval
``Sigma (1 + q~^T (X^T X)^-1 q~)`` at strength 0).
"""

from typing import Callable, NamedTuple, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import ConditionError, InputError

__all__ = [
    'RidgeSetting',
    'RegressionFit',
    'RIDGE_GRID',
    'RIDGE_METHODS',
    'AUTO_METHOD',
    'augment',
    'check_conditions',
    'chosen_directions',
    'condition_directions',
    'ConditionDirections',
    'evidence_scores',
    'fit_regression',
    'gcv_errors',
    'loo_errors',
    'loo_scores',
    'Predictive',
    'residual_dof',
    'residual_factor',
    'resolve_ridge',
]

FloatArray = NDArray[np.float64]
#: ``0.0`` (the paper's pseudo-inverse), a strength > 0, ``'auto'`` or one of
#: :data:`RIDGE_METHODS`.
RidgeSetting = float | str
#: The ways of choosing the strength from the training data (see the module docstring).
RIDGE_METHODS = ('evidence', 'evidence-pooled', 'evidence-coefficient', 'gcv', 'loo',
                 'gcv-coefficient', 'loo-coefficient')
#: The method ``'auto'`` stands for: empirical Bayes.  Chosen on principle (the marginal
#: likelihood uses every demonstration in every term instead of refits on subsets, and the
#: same model gives the posterior the predictive band uses); bench/bench_lasa.py measures all
#: methods side by side on the bench's 10 LASA shapes and on the dataset's other 20, and
#: bench/bench_uncertainty.py against ridge=0 on the bundled bag.
AUTO_METHOD = 'evidence'

#: Candidate ridge strengths for ``'auto'``, relative to the number of demonstrations n (the
#: standardised conditions have ``Z^T Z`` of order n): 0 (no regularisation), a log grid, and
#: infinity (intercept only: the training mean).
RIDGE_GRID: FloatArray = np.concatenate(([0.0], np.logspace(-6.0, 2.0, 33), [np.inf]))
RIDGE_GRID.setflags(write=False)


class RegressionFit(NamedTuple):
    """The result of :func:`fit_regression`."""

    #: F, shape (K, q + 1): column j < q multiplies condition j, the last one is the intercept.
    regression: FloatArray
    #: One number for reports: the strength of a fixed setting (0.0: the plain pseudo-inverse);
    #: for a chosen one the median of the strengths of the summarised outputs (``inf`` when
    #: most of them are their means).
    ridge: float
    #: The strength of each output, shape (K,); ``inf`` where the output is the training mean.
    strengths: FloatArray
    #: A factor R of the estimated covariance of the outputs about the regression,
    #: ``Sigma = R^T R``, shape (min(n, K), K) [u] (:func:`residual_factor`).
    residual_factor: FloatArray
    #: How many leading principal directions of the standardised conditions the slopes use
    #: (:func:`condition_directions`): the rank of the conditions, or ``min(rank, n - 2)`` for
    #: a chosen strength (:func:`chosen_directions`).
    directions: int


def resolve_ridge(ridge: RidgeSetting) -> RidgeSetting:
    """Check a ridge setting and resolve ``'auto'`` to :data:`AUTO_METHOD`.

    Parameters
    ----------
    ridge : float or str
        A strength >= 0, ``'auto'`` or one of :data:`RIDGE_METHODS`.

    Returns
    -------
    float or str
        The strength as a float, or the method's name.

    Raises
    ------
    InputError
        On anything else.
    """
    if isinstance(ridge, str):
        if ridge == 'auto':
            return AUTO_METHOD
        if ridge not in RIDGE_METHODS:
            raise InputError(f"ridge must be a number >= 0, 'auto' or one of {RIDGE_METHODS}, "
                             f'got {ridge!r}')
        return ridge
    if isinstance(ridge, bool):
        raise InputError(f"ridge must be a number >= 0, 'auto' or one of {RIDGE_METHODS}, got "
                         f'{ridge!r}')
    try:
        value = float(ridge)
    except (TypeError, ValueError):
        raise InputError(f"ridge must be a number >= 0, 'auto' or one of {RIDGE_METHODS}, got "
                         f'{ridge!r}') from None
    if not np.isfinite(value) or value < 0.0:
        raise InputError(f"ridge must be a number >= 0, 'auto' or one of {RIDGE_METHODS}, got "
                         f'{ridge!r}')
    return value


def augment(conditions: ArrayLike) -> FloatArray:
    """Append the constant 1 to conditions: ``Q~ = [Q, 1]``.

    Parameters
    ----------
    conditions : array_like, shape (q,) or (n, q)
        Conditions Q.

    Returns
    -------
    ndarray, shape (q + 1,) or (n, q + 1)
    """
    q = np.asarray(conditions, dtype=float)
    if q.ndim == 1:
        return np.append(q, 1.0)
    return np.hstack([q, np.ones((q.shape[0], 1))])


def check_conditions(conditions: ArrayLike, names: Sequence[str], phase: str = 'phase',
                     n_expected: int | None = None, full_rank: bool = True) -> FloatArray:
    """Validate training conditions for the regression and return them as a float array.

    Parameters
    ----------
    conditions : array_like, shape (n, q)
        One row of conditions per demonstration.
    names : sequence of str, length q
        Condition names, used in messages.
    phase : str
        Phase name, used in messages.
    n_expected : int, optional
        Number of demonstrations the rows must match.
    full_rank : bool
        Require what the plain regression (``ridge=0``) needs (default): n >= q + 1
        demonstrations with ``[Q; 1]`` of full column rank.  False (a ridge > 0, whose prior
        stands in where the data say nothing) requires only one demonstration.

    Returns
    -------
    ndarray, shape (n, q)

    Raises
    ------
    ConditionError
        On a wrong shape, NaN/inf, no demonstration; with ``full_rank``, fewer than q + 1
        demonstrations, a condition constant across demonstrations, or linearly dependent
        conditions.
    """
    q_mat = np.asarray(conditions, dtype=float)
    if q_mat.ndim == 1 and len(names) == 0:
        q_mat = q_mat.reshape(-1, 0)
    if q_mat.ndim != 2:
        raise ConditionError(
            f"phase '{phase}': conditions must have shape (n, q), got {q_mat.shape}")
    n, q = q_mat.shape
    if q != len(names):
        raise ConditionError(
            f"phase '{phase}': conditions have {q} columns but {len(names)} condition names "
            f'{tuple(names)}')
    if n_expected is not None and n != n_expected:
        raise ConditionError(
            f"phase '{phase}': {n} rows of conditions for {n_expected} demonstrations")
    if not np.isfinite(q_mat).all():
        row, col = np.argwhere(~np.isfinite(q_mat))[0]
        raise ConditionError(
            f"phase '{phase}': condition '{names[col]}' of demonstration {int(row)} is NaN or "
            'inf')
    if n < 1:
        raise ConditionError(f"phase '{phase}': no demonstrations")
    if not full_rank:
        return q_mat
    if n < q + 1:
        raise ConditionError(
            f"phase '{phase}': {n} demonstrations, need at least {q + 1} (conditions + 1)")
    if q > 0:
        # All columns at once; the first constant one is named.
        constant = np.ptp(q_mat, axis=0) <= 1e-12 * np.maximum(1.0, np.abs(q_mat).max(axis=0))
        if constant.any():
            j = int(np.flatnonzero(constant)[0])
            raise ConditionError(
                f"phase '{phase}': condition '{names[j]}' is constant across demonstrations "
                f'(= {float(q_mat[0, j])!r})')
    if q > 0:
        z = (q_mat - q_mat.mean(axis=0)) / q_mat.std(axis=0)
        rank = int(np.linalg.matrix_rank(z))
        if rank < q:
            for j, name in enumerate(names):
                others = np.delete(z, j, axis=1)
                if int(np.linalg.matrix_rank(others)) == rank:
                    raise ConditionError(
                        f"phase '{phase}': condition '{name}' is a linear combination of the "
                        f'other conditions across the {n} demonstrations; [Q; 1] has rank '
                        f'{rank + 1}, need {q + 1}')
    return q_mat


def _constant_columns(q_mat: FloatArray) -> NDArray[np.bool_]:
    """Conditions constant across the demonstrations (as :func:`check_conditions` reads it)."""
    return np.asarray(np.ptp(q_mat, axis=0)
                      <= 1e-12 * np.maximum(1.0, np.abs(q_mat).max(axis=0)))


def _standardise(q_mat: FloatArray) -> tuple[FloatArray, FloatArray, FloatArray]:
    """Centre and scale the conditions to unit standard deviation: Z, the means, the scales.

    A condition constant across the demonstrations has no spread to scale by: its column of Z
    is 0 (the data say nothing about its slopes), and its scale, which only the prior's
    variance along it uses (:class:`Predictive`), is the root mean square of the other
    conditions' standard deviations (1 when none varies).
    """
    mean = q_mat.mean(axis=0)
    std = q_mat.std(axis=0)
    constant = _constant_columns(q_mat)
    if not constant.any():
        return (q_mat - mean) / std, mean, std
    varying = std[~constant]
    std = np.where(constant, float(np.sqrt(np.mean(varying ** 2))) if varying.size else 1.0,
                   std)
    z = (q_mat - mean) / std
    z[:, constant] = 0.0
    return z, mean, std


class ConditionDirections(NamedTuple):
    """The principal directions of the standardised training conditions Z = U S V^T."""

    #: Mean of each condition, shape (q,).
    mean: FloatArray
    #: Scale of each condition (its standard deviation; see :func:`condition_directions`),
    #: shape (q,).
    scale: FloatArray
    #: Left singular vectors of the first ``used`` directions, shape (n, used).
    u: FloatArray
    #: Their singular values, > 0, largest first, shape (used,).
    s: FloatArray
    #: All right singular vectors of the nonzero singular values, shape (rank, q): rows
    #: ``used:`` are directions the data span that the slopes do not use.
    vt: FloatArray
    #: The rank of Z.
    rank: int
    #: How many leading directions the slopes use.
    used: int


def chosen_directions(n: int, rank: int) -> int:
    """Directions a chosen strength is estimated in and fitted with: ``min(rank, n - 2)``.

    The marginal likelihood (and the leave-one-out error) needs each output to keep a residual
    degree of freedom after its intercept and slopes; with n <= rank + 1 demonstrations the
    full model fits the centred data exactly at every strength.  The sub-model of the leading
    n - 2 principal directions treats the rest as noise, so it can be told from the slopes.
    0 (no direction: the shifted mean) for n <= 2.

    Parameters
    ----------
    n : int
        Number of demonstrations.
    rank : int
        Rank of the standardised conditions.

    Returns
    -------
    int
    """
    return max(0, min(int(rank), int(n) - 2))


def condition_directions(conditions: ArrayLike,
                         used: int | None = None) -> ConditionDirections:
    """Standardise conditions and find their principal directions (:class:`ConditionDirections`).

    Singular values at or below ``max(n, q) eps`` times the largest (those of
    :func:`numpy.linalg.matrix_rank`) count as 0: the data do not span those directions.

    Parameters
    ----------
    conditions : array_like, shape (n, q)
        The training conditions.
    used : int, optional
        How many leading directions the slopes use (default all, the rank); at most the rank.

    Returns
    -------
    ConditionDirections
    """
    q_mat = np.asarray(conditions, dtype=float)
    n, q = q_mat.shape
    z, mean, scale = _standardise(q_mat)
    # The constant conditions' columns of Z are 0: left out of the decomposition, so that
    # the directions have exact zeros there (no slope, not a rounding error of one).
    varying = ~_constant_columns(q_mat) if q else np.zeros(0, dtype=bool)
    vt = np.zeros((min(n, q), q))
    if varying.any():
        u, s, vt_varying = np.linalg.svd(z[:, varying], full_matrices=False)
        vt = np.zeros((s.size, q))
        vt[:, varying] = vt_varying
    else:
        u, s = np.zeros((n, 0)), np.zeros(0)
    rank = int(np.sum(s > (s[0] if s.size else 0.0) * max(n, q) * np.finfo(float).eps))
    count = rank if used is None else min(int(used), rank)
    return ConditionDirections(mean, scale, u[:, :count], s[:count], vt[:rank], rank, count)


def _default_directions(conditions: FloatArray, used: int | None) -> ConditionDirections:
    """Find the directions of the score functions: ``used``, or :func:`chosen_directions`."""
    dirs = condition_directions(conditions)
    count = chosen_directions(conditions.shape[0], dirs.rank) if used is None else used
    return dirs._replace(u=dirs.u[:, :count], s=dirs.s[:count], used=min(count, dirs.rank))


def _targets(targets: ArrayLike) -> FloatArray:
    y = np.asarray(targets, dtype=float)
    return y[:, None] if y.ndim == 1 else y


#: A criterion on centred targets, directions and strengths: (s, K) scores.
Criterion = Callable[[FloatArray, ConditionDirections, FloatArray], FloatArray]


def _scored(criterion: Criterion, targets: ArrayLike, conditions: ArrayLike,
            strengths: ArrayLike, directions: int | None) -> FloatArray:
    """Apply a criterion (:func:`_loo` ...) to centred targets in the default directions."""
    y = _targets(targets)
    dirs = _default_directions(np.asarray(conditions, dtype=float), directions)
    return criterion(y - y.mean(axis=0), dirs, np.asarray(strengths, dtype=float).reshape(-1))


def loo_errors(targets: ArrayLike, conditions: ArrayLike, strengths: ArrayLike,
               directions: int | None = None) -> FloatArray:
    """Closed-form leave-one-out squared error of the ridge fit, per strength and output.

    For the ridge with an unpenalised intercept on centred, standardised conditions Z, the hat
    matrix is ``H = 1 1^T / n + Z (Z^T Z + lambda I)^-1 Z^T`` and the leave-one-out residual of
    demonstration i is ``e_i / (1 - H_ii)``, exactly.  ``lambda = inf`` is the intercept-only
    fit (``H = 1 1^T / n``: the leave-one-out mean).  Z is restricted to its leading
    ``directions`` principal directions.

    Parameters
    ----------
    targets : array_like, shape (n, K) or (n,)
        Coefficient vectors P_i, one row per demonstration.
    conditions : array_like, shape (n, q)
        Validated conditions.
    strengths : array_like, shape (s,)
        Ridge strengths lambda >= 0, ``inf`` allowed.
    directions : int, optional
        How many leading principal directions of the standardised conditions the slopes use
        (default :func:`chosen_directions`: all of them when n >= rank + 2).

    Returns
    -------
    ndarray, shape (s, K)
        Sum over demonstrations of the squared leave-one-out residuals of each output;
        ``inf`` for a strength at which a demonstration has leverage 1 (the fit interpolates
        it).
    """
    return _scored(_loo, targets, conditions, strengths, directions)


def _loo(yc: FloatArray, dirs: ConditionDirections, lams: FloatArray) -> FloatArray:
    n = yc.shape[0]
    u = dirs.u
    errors = np.full((lams.shape[0], yc.shape[1]), np.inf)
    # The singular values are > 0, and s^2 / (s^2 + inf) is 0: the infinite strength needs
    # no special case.
    s2 = dirs.s ** 2
    shrink = s2 / (s2 + lams[:, None])                          # (s, r)
    leverage = 1.0 / n + shrink @ (u ** 2).T                    # (s, n)
    ok = np.flatnonzero(np.all(leverage < 1.0 - 1e-10, axis=1))
    uty = u.T @ yc
    # The leave-one-out residuals of a few strengths at a time, in place in one buffer of
    # about 128 kB: all (s, n, K) at once would be large enough for the allocator to map
    # fresh pages for it on every call, whose page faults cost more than the arithmetic.
    block = max(1, 16384 // max(1, n * yc.shape[1]))
    buffer = np.empty((min(block, ok.size), n, yc.shape[1]))
    for first in range(0, ok.size, block):
        rows = ok[first:first + block]
        loo = buffer[:rows.size]
        np.matmul(u, shrink[rows, :, None] * uty, out=loo)     # fitted values
        np.subtract(yc, loo, out=loo)
        loo /= (1.0 - leverage[rows])[:, :, None]
        np.square(loo, out=loo)
        errors[rows] = loo.sum(axis=1)
    return errors


def loo_scores(targets: ArrayLike, conditions: ArrayLike, strengths: ArrayLike,
               columns: ArrayLike | None = None,
               directions: int | None = None) -> FloatArray:
    """Closed-form leave-one-out squared error of the ridge fit for each strength.

    :func:`loo_errors` summed over the outputs (all, or the given columns): the score of one
    strength for all the outputs together.

    Parameters
    ----------
    targets : array_like, shape (n, K)
        Coefficient vectors P_i, one row per demonstration.
    conditions : array_like, shape (n, q)
        Validated conditions.
    strengths : array_like, shape (s,)
        Ridge strengths lambda >= 0, ``inf`` allowed.
    columns : array_like of int or bool, optional
        Target columns that count in the score (default all).
    directions : int, optional
        As for :func:`loo_errors`.

    Returns
    -------
    ndarray, shape (s,)
        Sum over demonstrations and scored columns of the squared leave-one-out residuals;
        ``inf`` where a demonstration has leverage 1 (the fit interpolates it).
    """
    errors = loo_errors(targets, conditions, strengths, directions)
    if columns is not None:
        errors = errors[:, np.asarray(columns)]
    return np.asarray(errors.sum(axis=1))


def gcv_errors(targets: ArrayLike, conditions: ArrayLike, strengths: ArrayLike,
               directions: int | None = None) -> FloatArray:
    """Generalised cross-validation error of the ridge fit, per strength and output.

    ``GCV = n RSS / (n - df)^2`` with the residual sum of squares RSS of the fit on all n
    demonstrations and its degrees of freedom ``df = 1 + sum_i s_i^2 / (s_i^2 + lambda)``
    (the intercept and the shrunk slopes; s_i the singular values of the standardised
    conditions): the leave-one-out error with every leverage replaced by the mean leverage.

    Parameters
    ----------
    targets : array_like, shape (n, K) or (n,)
        Coefficient vectors P_i, one row per demonstration.
    conditions : array_like, shape (n, q)
        Validated conditions.
    strengths : array_like, shape (s,)
        Ridge strengths lambda >= 0, ``inf`` allowed.
    directions : int, optional
        As for :func:`loo_errors`.

    Returns
    -------
    ndarray, shape (s, K)
        ``inf`` where ``df = n`` (the fit interpolates every demonstration).
    """
    return _scored(_gcv, targets, conditions, strengths, directions)


def _gcv(yc: FloatArray, dirs: ConditionDirections, lams: FloatArray) -> FloatArray:
    n = yc.shape[0]
    s2 = dirs.s ** 2
    uty = dirs.u.T @ yc
    shrink = s2 / (s2 + lams[:, None])                                # (s, r)
    outside = np.sum(yc ** 2, axis=0) - np.sum(uty ** 2, axis=0)     # (K,)
    rss = np.maximum(outside + ((1.0 - shrink) ** 2) @ (uty ** 2), 0.0)
    dof = n - 1.0 - shrink.sum(axis=1)                               # (s,)
    with np.errstate(divide='ignore', invalid='ignore'):
        out = n * rss / dof[:, None] ** 2
    out[dof <= 1e-10] = np.inf
    return np.asarray(out)


def evidence_scores(targets: ArrayLike, conditions: ArrayLike,
                    strengths: ArrayLike, directions: int | None = None) -> FloatArray:
    """Log marginal likelihood of each output under the ridge's prior, per strength.

    The model of output y: ``y = b 1 + Z beta + e``, ``e ~ N(0, sigma^2 I)``, a flat prior on
    the intercept b and ``beta ~ N(0, sigma^2 / lambda I)`` on the slopes of the standardised
    conditions Z (restricted to its leading ``directions`` principal directions).  Integrating
    b and beta out leaves the centred outputs ``y_c`` in the (n - 1)-dimensional space
    orthogonal to 1 with covariance ``sigma^2 C``, ``C = I + Z Z^T / lambda``; with sigma^2 at
    its maximum-likelihood value ``y_c^T C^-1 y_c / (n - 1)`` the log-likelihood is, up to a
    constant that depends on neither lambda nor y, ``-(n - 1) / 2 log(y_c^T C^-1 y_c) -
    log|C| / 2``.  Both terms are sums over the singular values s_i of Z:
    ``y_c^T C^-1 y_c = |y_c|^2 - sum_i (u_i^T y_c)^2 s_i^2 / (s_i^2 + lambda)`` and
    ``log|C| = sum_i log(1 + s_i^2 / lambda)``.

    Parameters
    ----------
    targets : array_like, shape (n, K) or (n,)
        Coefficient vectors P_i, one row per demonstration.
    conditions : array_like, shape (n, q)
        Validated conditions.
    strengths : array_like, shape (s,)
        Ridge strengths lambda >= 0, ``inf`` allowed (0 has likelihood -inf unless there is
        no direction).
    directions : int, optional
        As for :func:`loo_errors`.

    Returns
    -------
    ndarray, shape (s, K)
        Larger is better; ``-inf`` for an output constant across the demonstrations.
    """
    return _scored(_evidence, targets, conditions, strengths, directions)


def _evidence(yc: FloatArray, dirs: ConditionDirections, lams: FloatArray) -> FloatArray:
    n = yc.shape[0]
    s2 = dirs.s ** 2
    uty = dirs.u.T @ yc
    shrink = s2 / (s2 + lams[:, None])                                           # (s, r)
    with np.errstate(divide='ignore', invalid='ignore'):
        logdet = np.log1p(s2 / lams[:, None]).sum(axis=1)                        # (s,)
        quad = np.sum(yc ** 2, axis=0) - shrink @ (uty ** 2)                    # (s, K)
        score = -0.5 * (n - 1) * np.log(np.maximum(quad, 0.0)) - 0.5 * logdet[:, None]
    score[~np.isfinite(score)] = -np.inf
    return np.asarray(score)


def _choose_strengths(y: FloatArray, q_mat: FloatArray, dirs: ConditionDirections,
                      method: str, groups: ArrayLike | None) -> FloatArray:
    """Choose the strength of each output by ``method``, one per group of outputs."""
    n, k = y.shape
    q = dirs.scale.shape[0]
    if dirs.used == 0:
        # No direction to estimate a strength in (n <= 2, or no condition varies): the
        # prior's mean, the shifted mean demonstration (nothing to shrink without conditions).
        return np.full(k, np.inf if q else 0.0)
    grid = RIDGE_GRID * n
    criterion, _, scope = method.partition('-')
    yc = y - y.mean(axis=0)
    if criterion == 'evidence':
        # Maximised: negated so that all methods are minimised below.
        scores = -_evidence(yc, dirs, grid)
    elif criterion == 'gcv':
        scores = _gcv(yc, dirs, grid)
    else:
        scores = _loo(yc, dirs, grid)
    partial = dirs.used < q
    if partial:
        # Directions the slopes do not use keep the prior's variance, infinite at strength 0.
        scores[grid == 0.0] = np.inf
    # A constant output has no slopes at any strength, and one whose every strength is
    # infeasible (all scores infinite) has no choice: both keep 0 (infinity where the prior's
    # variance counts, which 0 would make infinite) and stay out of the sums.  Constant as a
    # condition is: an output that varies by rounding alone (a coefficient the law holds at
    # zero, 1e-17 apart) would fit that rounding perfectly and pull its group's strength.
    varies = ~_constant_columns(y) & np.isfinite(scores).any(axis=0)
    if scope == 'coefficient':
        labels = np.arange(k)
    elif groups is None:
        labels = np.zeros(k, dtype=np.intp)
    else:
        labels = np.asarray(groups).reshape(-1)
        if labels.shape != (k,):
            raise InputError(f'groups must have one label per output ({k}), got shape '
                             f'{labels.shape}')
    strengths = np.full(k, np.inf if partial else 0.0)
    for label in np.unique(labels[varies]):
        members = varies & (labels == label)
        # Summed with infinities kept: a strength infeasible for one member is for the group.
        total = scores[:, members].sum(axis=1)
        if method == 'evidence' and members.sum() > 1:
            strengths[members] = _mixture_strengths(-scores[:, members], grid, dirs.s ** 2)
        else:
            strengths[members] = grid[int(np.argmin(total))]
    if dirs.used < dirs.rank:
        # The sub-model's noise is measured in one or two residual degrees of freedom, which
        # chance often makes look small (the ratio of two such variances is F(1, 1): beyond 40
        # one time in ten), and the outputs share their noise (a demonstration unlike the
        # others is so in many coefficients), so pooling them adds little.  A group keeps its
        # slopes only if they also predict each demonstration from the others better than the
        # mean of the others does.
        fitted = _loo_squared_errors(y, q_mat, strengths)
        mean_only = _loo_squared_errors(y, q_mat, np.full(k, np.inf))
        for label in np.unique(labels[varies]):
            members = varies & (labels == label)
            if fitted[members].sum() >= mean_only[members].sum():
                strengths[members] = np.inf
    return strengths


def _loo_squared_errors(y: FloatArray, q_mat: FloatArray, strengths: FloatArray) -> FloatArray:
    """Squared error of each output of each demonstration predicted by the ridge on the others.

    Each fit on n - 1 demonstrations uses all their directions, at the strengths scaled to
    n - 1 (the grid is relative to n); summed over the demonstrations, shape (K,).
    """
    n = y.shape[0]
    total = np.zeros(y.shape[1])
    for i in range(n):
        keep = np.arange(n) != i
        slopes, intercept = _ridge(y[keep], condition_directions(q_mat[keep]),
                                   strengths * (n - 1) / n)
        total += (q_mat[i] @ slopes + intercept - y[i]) ** 2
    return total


def _ridge(y: FloatArray, dirs: ConditionDirections,
           strengths: FloatArray) -> tuple[FloatArray, FloatArray]:
    """Slopes (q, K) and intercepts (K,) of the ridge along the directions ``dirs`` uses."""
    y_mean = y.mean(axis=0)
    # Column k of the standardised slopes is V diag(s / (s^2 + lambda_k)) U^T (y_k - mean):
    # 0 for lambda_k = inf (s / inf), the least-squares slopes for lambda_k = 0; 0 along the
    # directions not used (the prior's mean).
    s = dirs.s[:, None]
    factors = s / (s ** 2 + strengths)                          # (r, K)
    b_std = dirs.vt[:dirs.used].T @ (factors * (dirs.u.T @ (y - y_mean)))
    slopes = b_std / dirs.scale[:, None]
    return slopes, y_mean - dirs.mean @ slopes


def _mixture_strengths(log_likelihoods: FloatArray, grid: FloatArray, s2: FloatArray,
                       iterations: int = 1000, tolerance: float = 1e-4) -> FloatArray:
    """Choose a group's strengths under the prior over strengths the group learns.

    Nonparametric empirical Bayes (the Kiefer-Wolfowitz maximum-likelihood prior): the weights
    w of a distribution over the grid maximise the group's marginal likelihood
    ``prod_k sum_g w_g exp(l_k(lambda_g))``, by EM (w becomes the mean over the outputs of
    their posteriors ``w_g exp(l_k(lambda_g)) / sum_h w_h exp(l_k(lambda_h))``, which never
    lowers the likelihood).  Few demonstrations cannot tell the outputs' strengths apart, so w
    concentrates and the group behaves as one pooled strength; many can, and w spreads over the
    strengths the outputs need.  Each output then takes the posterior mean of its effective
    degrees of freedom ``df(lambda) = sum_i s_i^2 / (s_i^2 + lambda)`` (averaging over the
    strengths rather than picking the likeliest one), as the grid strength with the largest df
    not above it.

    Parameters
    ----------
    log_likelihoods : ndarray, shape (s, m)
        :func:`evidence_scores` of the group's m outputs on the grid (finite somewhere in
        every column).
    grid : ndarray, shape (s,)
        The strengths, increasing.
    s2 : ndarray, shape (r,)
        The squared singular values of the directions the slopes use (for df).
    iterations : int
        Most accelerated EM steps.
    tolerance : float
        EM stops when no output's posterior mean df changes by more in a step.

    Returns
    -------
    ndarray, shape (m,)
    """
    df = (s2[None, :] / (s2[None, :] + grid[:, None])).sum(axis=1)     # decreasing
    like = np.exp(log_likelihoods - np.max(log_likelihoods, axis=0, keepdims=True))
    m = like.shape[1]

    def em(w: FloatArray) -> FloatArray:
        return np.asarray(w * (like @ (1.0 / (w @ like))) / m)

    def loglik(w: FloatArray) -> float:
        return float(np.sum(np.log(w @ like)))
    weights = np.full(like.shape[0], 1.0 / like.shape[0])
    mean_df = np.full(m, np.inf)
    for _ in range(iterations):
        # One SQUAREM step (Varadhan and Roland 2008): two EM steps, an extrapolation along
        # them, kept only if it does not lower the likelihood (EM alone crawls along the flat
        # likelihood of this problem for thousands of steps).
        once = em(weights)
        twice = em(once)
        r, v = once - weights, twice - 2.0 * once + weights
        size = float(np.linalg.norm(v))
        jumped = twice
        if size > 0.0:
            alpha = -float(np.linalg.norm(r)) / size
            trial = np.clip(weights - 2.0 * alpha * r + alpha * alpha * v, 0.0, None)
            trial = em(trial / trial.sum())
            if loglik(trial) >= loglik(twice):
                jumped = trial
        weights = jumped
        # The answer is each output's posterior mean df: stop when it settles.
        updated = (df * weights) @ like / (weights @ like)
        if float(np.max(np.abs(updated - mean_df))) < tolerance:
            break
        mean_df = updated
    post = weights[:, None] * like
    post /= post.sum(axis=0, keepdims=True)
    index = np.searchsorted(-df, -(post.T @ df) - 1e-12)
    return np.asarray(grid[np.clip(index, 0, grid.size - 1)])


def _fitted_df(dirs: ConditionDirections, lams: FloatArray) -> FloatArray:
    """``sum_i s_i^2 / (s_i^2 + lambda_k)`` over the directions used, shape (K,)."""
    # The singular values are > 0: s^2 / (s^2 + 0) is 1, s^2 / (s^2 + inf) is 0.
    s2 = dirs.s[:, None] ** 2
    return np.asarray((s2 / (s2 + lams)).sum(axis=0))


def residual_dof(conditions: ArrayLike, strengths: ArrayLike,
                 directions: int | None = None) -> FloatArray:
    """Residual degrees of freedom ``n - 1 - sum_i s_i^2 / (s_i^2 + lambda_k)`` of each output.

    Parameters
    ----------
    conditions : array_like, shape (n, q)
        The training conditions.
    strengths : array_like, shape (K,)
        The strength of each output, ``inf`` allowed.
    directions : int, optional
        How many leading principal directions the slopes use (the sum's i; default all, the
        rank of the conditions: :attr:`RegressionFit.directions`).

    Returns
    -------
    ndarray, shape (K,)
        ``n - 1 - q`` at strength 0 on full-rank conditions, ``n - 1`` at infinity.
    """
    q_mat = np.asarray(conditions, dtype=float)
    lams = np.asarray(strengths, dtype=float).reshape(-1)
    dirs = condition_directions(q_mat, directions)
    return np.asarray(q_mat.shape[0] - 1.0 - _fitted_df(dirs, lams))


def residual_factor(targets: ArrayLike, conditions: ArrayLike, regression: ArrayLike,
                    strengths: ArrayLike, directions: int | None = None) -> FloatArray:
    """Factor the residual covariance of a fitted regression: ``Sigma = R^T R``.

    ``Sigma_kl = E_k^T E_l / sqrt(nu_k nu_l)`` from the training residuals
    ``E = P - [Q, 1] F^T`` and the degrees of freedom nu (:func:`residual_dof`): R is E with
    each column divided by ``sqrt(nu_k)`` (0 where ``nu_k <= 0``: a fit that interpolates its
    training data says nothing about its noise), reduced to its triangular QR factor when there
    are more demonstrations than outputs, so that it has ``min(n, K)`` rows.

    Parameters
    ----------
    targets : array_like, shape (n, K)
        The training outputs P_i.
    conditions : array_like, shape (n, q)
        The training conditions Q_i.
    regression : array_like, shape (K, q + 1)
        F.
    strengths : array_like, shape (K,)
        The strength each output was fitted with.
    directions : int, optional
        As for :func:`residual_dof`.

    Returns
    -------
    ndarray, shape (min(n, K), K) [u]
    """
    y = _targets(targets)
    q_mat = np.asarray(conditions, dtype=float)
    residuals = y - augment(q_mat) @ np.asarray(regression, dtype=float).T
    dof = residual_dof(q_mat, strengths, directions)
    scale = np.where(dof > _MIN_DOF, 1.0 / np.sqrt(np.maximum(dof, _MIN_DOF)), 0.0)
    factor = residuals * scale
    if factor.shape[0] > factor.shape[1]:
        factor = np.linalg.qr(factor, mode='r')
    return np.asarray(factor)


#: Degrees of freedom at or below which a residual variance is not estimated.
_MIN_DOF = 1e-9


class Predictive:
    """The predictive distribution of the outputs of a fitted regression for new conditions.

    For output k of strength lambda_k, standardised new conditions z with coordinates
    ``w = V^T z`` along the principal directions of the training ones Z (n rows, singular
    values s_i), the Bayesian posterior predictive variance of a new demonstration is
    ``sigma_k^2 (1 + 1/n + sum_i w_i^2 / (s_i^2 + lambda_k) + |z_o|^2 / lambda_k)``: the
    sum over the directions the slopes use, and z_o the part of z along the others (the data
    do not span them, or the fit does not use them: :func:`chosen_directions`), where the
    slopes keep the prior's variance ``sigma_k^2 / lambda_k``.  At lambda = 0 on full-rank
    conditions that is the OLS prediction interval ``sigma^2 (1 + q~^T (X^T X)^-1 q~)`` with
    ``X = [Q, 1]``, at infinity the variance of a new draw about a mean of n.  The covariance
    of outputs k and l is the residual covariance scaled by the square roots of both factors
    (exact when they share a strength).

    Parameters
    ----------
    conditions : array_like, shape (n, q)
        The training conditions.
    strengths : array_like, shape (K,)
        The strength of each output, ``inf`` allowed.
    factor : array_like, shape (m, K)
        :attr:`RegressionFit.residual_factor` [u].
    directions : int, optional
        :attr:`RegressionFit.directions` (default all, the rank of the conditions).
    """

    def __init__(self, conditions: ArrayLike, strengths: ArrayLike, factor: ArrayLike,
                 directions: int | None = None) -> None:
        q_mat = np.asarray(conditions, dtype=float)
        self.n = q_mat.shape[0]
        self.strengths = np.asarray(strengths, dtype=float).reshape(-1)
        r = np.asarray(factor, dtype=float)
        k = self.strengths.shape[0]
        if r.ndim != 2 or r.shape[1] != k:
            raise InputError(f'residual factor of shape {r.shape} for {k} outputs')
        dirs = condition_directions(q_mat, directions)
        #: Residual degrees of freedom of each output, ``n - 1 - df(lambda_k)``, shape (K,):
        #: the predictive distribution of a new output is Student's t with this many.
        self.dof: FloatArray = self.n - 1.0 - _fitted_df(dirs, self.strengths)
        #: The residual covariance ``R^T R``, shape (K, K) [u^2]; NaN in the rows and columns
        #: of outputs without residual degrees of freedom.
        self.residual_covariance: FloatArray = r.T @ r
        unknown = self.dof <= _MIN_DOF
        self.residual_covariance[unknown] = np.nan
        self.residual_covariance[:, unknown] = np.nan
        self._mean, self._std = dirs.mean, dirs.scale
        self._vt = dirs.vt[:dirs.used]
        # 1 / (s_i^2 + lambda_k), shape (r, K); 0 where lambda_k is infinite.
        self._inverse = 1.0 / (dirs.s[:, None] ** 2 + self.strengths)
        # The prior's variance factor 1 / lambda_k along the directions the slopes do not use
        # (none when they use all q): infinite at strength 0, where the prior is flat.
        self._partial = dirs.used < q_mat.shape[1]
        with np.errstate(divide='ignore'):
            self._prior = 1.0 / self.strengths

    def factors(self, conditions: ArrayLike) -> FloatArray:
        """Variance factors ``1 + 1/n + sum_i w_i^2 / (s_i^2 + lambda_k) + |z_o|^2 / lambda_k``.

        Parameters
        ----------
        conditions : array_like, shape (q,)
            New conditions Q (not standardised).

        Returns
        -------
        ndarray, shape (K,)
        """
        z = (np.asarray(conditions, dtype=float) - self._mean) / self._std
        w2 = (self._vt @ z) ** 2
        out = 1.0 + 1.0 / self.n + w2 @ self._inverse
        if self._partial:
            outside = max(float(z @ z - w2.sum()), 0.0)
            if outside > 0.0:
                out = out + outside * self._prior
        return np.asarray(out)

    def covariance(self, conditions: ArrayLike) -> FloatArray:
        """Predictive covariance of the outputs for new conditions, shape (K, K) [u^2].

        Parameters
        ----------
        conditions : array_like, shape (q,)
            New conditions Q.
        """
        root = np.sqrt(self.factors(conditions))
        return np.asarray(self.residual_covariance * np.outer(root, root))


def fit_regression(targets: ArrayLike, conditions: ArrayLike, ridge: RidgeSetting = 0.0,
                   summary_columns: ArrayLike | None = None,
                   groups: ArrayLike | None = None) -> RegressionFit:
    """Regress coefficient vectors on augmented conditions (eq. 6).

    Parameters
    ----------
    targets : array_like, shape (n, K)
        One coefficient vector P_i (flattened) per demonstration.
    conditions : array_like, shape (n, q)
        Conditions Q_i, already validated by :func:`check_conditions` (with ``full_rank`` for
        ``ridge=0``).
    ridge : float or str
        0.0: ``F = [P_i] [Q~_i]^+`` by the SVD pseudo-inverse (the paper); a float > 0: ridge of
        that one strength for every output, on the standardised conditions, intercept
        unpenalised; one of :data:`RIDGE_METHODS` (``'auto'``: :data:`AUTO_METHOD`): the
        strength of :data:`RIDGE_GRID` (times n) that method chooses, one for each group of
        outputs (the smallest on a tie), infinity meaning the outputs' training means, in the
        sub-model of the leading :func:`chosen_directions` of the conditions.  An output that
        is constant across the demonstrations gets 0 (its slopes are 0 at any strength;
        infinity when the fit does not use every direction).  When every strength is 0 and
        the slopes use every direction, F is the pseudo-inverse as for ``ridge=0``.
    summary_columns : array_like of int or bool, optional
        Columns whose strengths :attr:`RegressionFit.ridge` summarises for a chosen strength
        (default all; a caller that overrides some outputs, such as exact start/end rows,
        leaves them out).
    groups : array_like of int, shape (K,), optional
        Outputs with the same label share one chosen strength (default: all one group;
        ignored by the ``'-coefficient'`` methods, where each output is its own).

    Returns
    -------
    RegressionFit
        F of shape (K, q + 1), the strength for reports, the strength of each output, the
        residual covariance and the directions used.

    Raises
    ------
    InputError
        On an invalid ridge setting or mismatched shapes.
    """
    y = _targets(targets)
    q_mat = np.asarray(conditions, dtype=float)
    if q_mat.ndim != 2 or q_mat.shape[0] != y.shape[0]:
        raise InputError(
            f'conditions of shape {q_mat.shape} do not match {y.shape[0]} target rows')
    n, q = q_mat.shape
    k = y.shape[1]
    setting = resolve_ridge(ridge)
    dirs = condition_directions(q_mat)
    if isinstance(setting, str):
        dirs = condition_directions(q_mat, chosen_directions(n, dirs.rank))
        strengths = _choose_strengths(y, q_mat, dirs, setting, groups)
        summarised = strengths if summary_columns is None else \
            strengths[np.asarray(summary_columns)]
        summary = float(np.median(summarised)) if summarised.size else 0.0
    else:
        summary = setting
        strengths = np.full(k, summary)
    if not np.any(strengths) and dirs.used == q:
        # Eq. 6 literally: F = P Q~^+ with P (K, n) and Q~ (q + 1, n).
        q_aug = augment(q_mat).T
        f = y.T @ np.linalg.pinv(q_aug)
        return RegressionFit(f, 0.0, strengths,
                             residual_factor(y, q_mat, f, strengths, dirs.used), dirs.used)
    slopes, intercept = _ridge(y, dirs, strengths)
    f = np.empty((k, q + 1))
    f[:, :q] = slopes.T
    f[:, q] = intercept
    return RegressionFit(f, summary, strengths,
                         residual_factor(y, q_mat, f, strengths, dirs.used), dirs.used)
