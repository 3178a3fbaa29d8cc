"""The final-velocity constraint (eq. 9): on the regressed hyperplane, or relaxed off it.

On the hyperplane only the named *free* conditions move.  Two ways to choose them:

- ``method='closest'`` (the default of :meth:`PhaseModel.constrain_final_velocity`): the point
  closest to the training distribution, i.e. the free conditions (and, with
  ``free_duration``, the duration) minimising the Mahalanobis distance
  ``(z - mu)^T Sigma^-1 (z - mu)`` of ``z = [Q; T]`` from the mean of the training conditions
  and durations, subject to the constraint.  The velocity ``Phi'(1)^T P / T = v_c`` is linear in
  ``(Q, T)`` once multiplied by T, so this is a linearly constrained quadratic: with c and C the
  conditional mean and covariance of the free part given the fixed one (the start, and T when
  it is given), ``x = c + C S^T (S C S^T)^+ (r - S c)`` for the constraint ``S x = r``.  Sigma
  is regularised by shrinking the correlations by ``COVARIANCE_SHRINKAGE`` (scale-free, so
  metres and seconds mix safely; a singular Sigma from few demonstrations or collinear
  conditions becomes invertible), and a variance of zero is floored at ``1e-12`` times the
  largest.  The distance is reported, and a warning (:class:`ConstraintWarning`) is issued past
  the ``WARN_PROBABILITY`` quantile of the chi distribution with dim(z) degrees of freedom.
- ``method='min_norm'``: the paper's minimum-norm change
  ``Delta Q_free = (G F_free)^+ (v_c - v_free)``, so ``Delta P = F_free Delta Q_free``; G
  stacks ``Phi'(1)^T / T`` for the constrained variables and F is the effective condition ->
  coefficient map (exact start/end rows included, so freeing ``end.<var>`` moves ``P[1]``
  consistently).

With as many constraints as free conditions (the toss's vx and vz, its end.x and end.z) both
methods give the one solution there is; 'closest' chooses where there is a choice (fewer
constraints, or a free duration).  The new coefficients are recomputed from the new
conditions.  A ``start.`` condition and the augmented 1 never move.  The relaxed variant (the
paper's Fig. 4, bottom) is the minimum-norm ``Delta P`` itself, ignoring the hyperplane.
"""

import math
from typing import Mapping, NamedTuple, Sequence
import warnings

import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import stats

from .basis import basis_derivative
from .coefficient_map import CoefficientMap
from .errors import ConstraintError, DurationError

__all__ = ['ConstraintResult', 'ConstraintWarning', 'CONSTRAINT_METHODS', 'FREE_DURATION',
           'SATISFIED_TOLERANCE', 'COVARIANCE_SHRINKAGE', 'WARN_PROBABILITY',
           'TrainingDistribution',
           'final_velocity_rows', 'constrain_final_velocity', 'mahalanobis_threshold']

FloatArray = NDArray[np.float64]

#: Largest |v_c - v| [u/s] for which a constraint counts as met.
SATISFIED_TOLERANCE = 1e-9
#: How the free conditions are chosen: closest to the training distribution, or the paper's
#: minimum-norm change.
CONSTRAINT_METHODS = ('closest', 'min_norm')
#: Correlations are shrunk toward 0 by this share before Sigma is inverted.
COVARIANCE_SHRINKAGE = 1e-6
#: A solution farther than this quantile of the training distribution is warned about.
WARN_PROBABILITY = 0.999
#: Naming this among the free conditions frees the duration (``free_duration=True``).
FREE_DURATION = 'duration'


class ConstraintWarning(UserWarning):
    """A constrained plan far from the training distribution (the model extrapolates)."""


class TrainingDistribution(NamedTuple):
    """Mean and covariance of the training conditions and durations, ``z = [Q; T]``."""

    #: Shape (q + 1,): the conditions' means, then the duration's [u], [s].
    mean: FloatArray
    #: Shape (q + 1, q + 1), the sample covariance (ddof = 1), not regularised.
    covariance: FloatArray

    @classmethod
    def of(cls, conditions: ArrayLike, durations: ArrayLike) -> 'TrainingDistribution':
        """Return the distribution of training rows (n, q) and durations (n,)."""
        q = np.asarray(conditions, dtype=float)
        t = np.asarray(durations, dtype=float).reshape(-1, 1)
        if q.ndim != 2 or q.shape[0] != t.shape[0] or q.shape[0] < 2:
            raise ConstraintError(f'training conditions {q.shape} and durations {t.shape[:1]} '
                                  'do not match (need n >= 2 rows)')
        z = np.hstack([q, t])
        cov = np.atleast_2d(np.cov(z, rowvar=False, ddof=1))
        return cls(z.mean(axis=0), cov)

    def precision(self) -> FloatArray:
        """Return the inverse of the regularised covariance (see the module docstring)."""
        cov = np.asarray(self.covariance, dtype=float)
        var = np.diag(cov).copy()
        top = float(var.max()) if var.size else 0.0
        var = np.maximum(var, 1e-12 * top if top > 0.0 else 1e-300)
        scale = np.sqrt(var)
        corr = cov / np.outer(scale, scale)
        np.fill_diagonal(corr, 1.0)
        shrunk = (corr + COVARIANCE_SHRINKAGE * np.eye(var.size)) / (1.0 + COVARIANCE_SHRINKAGE)
        inv_corr = np.linalg.inv(shrunk)
        return np.asarray(inv_corr / np.outer(scale, scale))

    def distance(self, z: ArrayLike) -> float:
        """Mahalanobis distance of ``z = [Q; T]`` from the mean (regularised Sigma)."""
        dz = np.asarray(z, dtype=float) - self.mean
        return float(math.sqrt(max(float(dz @ self.precision() @ dz), 0.0)))


def mahalanobis_threshold(dimension: int, probability: float = WARN_PROBABILITY) -> float:
    """Return the distance a Gaussian sample of that dimension stays within that often."""
    return float(math.sqrt(stats.chi2.ppf(probability, dimension)))


class ConstraintResult(NamedTuple):
    """The outcome of a final-velocity constraint: ``conditions, coefficients, residual``."""

    #: The conditions after the change, shape (q,); only free ones differ from the input.
    conditions: FloatArray
    #: Coefficients P for the constrained trajectory, shape (N + 2, d).
    coefficients: FloatArray
    #: ``v_c - v_final`` per constrained variable (in the order of the ``final_velocity``
    #: mapping) after the change, shape (c,) [u/s]; zero to rounding when the constraint is
    #: satisfiable, else the least-squares residual.
    residual: FloatArray
    #: The duration T [s] of the plan: the given one, or the one chosen (``free_duration``).
    duration: float = math.nan
    #: Mahalanobis distance of ``[Q; T]`` from the training mean (NaN without training data).
    mahalanobis: float = math.nan
    #: The distance past which the solution is warned about (:func:`mahalanobis_threshold`).
    mahalanobis_threshold: float = math.inf

    @property
    def far_from_training(self) -> bool:
        """Whether the solution lies farther from the training distribution than the threshold."""
        return bool(self.mahalanobis > self.mahalanobis_threshold)

    @property
    def satisfied(self) -> bool:
        """Whether every ``|residual|`` is <= :data:`SATISFIED_TOLERANCE`."""
        return bool(np.all(np.abs(self.residual) <= SATISFIED_TOLERANCE))


def final_velocity_rows(n_harmonics: int, n_variables: int, variables: Sequence[int],
                        duration: float) -> FloatArray:
    """Stack ``Phi'(1)^T / T`` rows acting on the flattened coefficients.

    Parameters
    ----------
    n_harmonics : int
        N.
    n_variables : int
        d.
    variables : sequence of int, length c
        Indices of the constrained variables.
    duration : float
        T [s].

    Returns
    -------
    ndarray, shape (c, (N + 2) d)
        Row r gives the final velocity [u/s] of variable ``variables[r]`` from the flattened P
        (index ``i * d + j``).
    """
    dphi_end = basis_derivative(1.0, n_harmonics)[0] / duration
    g = np.zeros((len(variables), (n_harmonics + 2) * n_variables))
    for r, j in enumerate(variables):
        g[r, j::n_variables] = dphi_end
    return g


def _resolve(final_velocity: Mapping[str, float], variable_names: Sequence[str]
             ) -> tuple[list[int], FloatArray]:
    if not final_velocity:
        raise ConstraintError('no final velocity given: name at least one variable')
    indices = []
    values = []
    for name, value in final_velocity.items():
        if name not in variable_names:
            raise ConstraintError(
                f"final velocity for unknown variable '{name}'; the variables are "
                f'{tuple(variable_names)}')
        v = float(value)
        if not np.isfinite(v):
            raise ConstraintError(f"final velocity of '{name}' is {value!r}, need a finite value")
        indices.append(list(variable_names).index(name))
        values.append(v)
    return indices, np.array(values)


def _free_indices(free: Sequence[str] | None, condition_names: Sequence[str]) -> list[int]:
    names = list(condition_names)
    if free is None:
        chosen = [n for n in names if not n.startswith('start.')]
    else:
        chosen = list(free)
    indices = []
    for name in chosen:
        if name not in names:
            raise ConstraintError(
                f"unknown free condition '{name}'; the conditions are {tuple(names)}")
        if name.startswith('start.'):
            raise ConstraintError(
                f"condition '{name}' cannot be free: the start is where the arm is")
        indices.append(names.index(name))
    return indices


def _closest(a_free: FloatArray, rhs: FloatArray, precision: FloatArray, z0: FloatArray,
             mean: FloatArray, free: Sequence[int]) -> FloatArray:
    """Minimise ``(z - mu)^T W (z - mu)`` over ``z[free]`` subject to ``a_free @ z[free] = rhs``.

    ``z0`` holds the fixed entries; returns the new ``z[free]``.  With the conditional mean
    ``c = mu_f - W_ff^-1 W_fx (z_x - mu_x)`` and covariance ``C = W_ff^-1``, the minimiser is
    ``c + C S^T (S C S^T)^+ (rhs - S c)`` (least squares in the metric of C when the rows
    cannot all be met).
    """
    idx = np.asarray(free, dtype=int)
    fixed = np.setdiff1d(np.arange(z0.shape[0]), idx)
    w_ff = precision[np.ix_(idx, idx)]
    w_fx = precision[np.ix_(idx, fixed)]
    cond_cov = np.linalg.inv(w_ff)
    cond_mean = mean[idx] - cond_cov @ (w_fx @ (z0[fixed] - mean[fixed]))
    cs = cond_cov @ a_free.T
    gap = rhs - a_free @ cond_mean
    return np.asarray(cond_mean + cs @ (np.linalg.pinv(a_free @ cs, rcond=1e-12) @ gap))


def constrain_final_velocity(cmap: CoefficientMap, variable_names: Sequence[str],
                             condition_names: Sequence[str], conditions: ArrayLike,
                             duration: float, final_velocity: Mapping[str, float],
                             free: Sequence[str] | None = None,
                             relaxed: bool = False, method: str = 'min_norm',
                             training: TrainingDistribution | None = None,
                             free_duration: bool = False,
                             warn_probability: float = WARN_PROBABILITY) -> ConstraintResult:
    """Impose final velocities (eq. 9) with the least change of the free conditions.

    Parameters
    ----------
    cmap : CoefficientMap
        The phase's condition -> coefficient map.
    variable_names : sequence of str, length d
        Names of the variables.
    condition_names : sequence of str, length q
        Names of the conditions.
    conditions : array_like, shape (q,)
        The unconstrained conditions Q.
    duration : float
        T [s], > 0 (the starting point when ``free_duration``).
    final_velocity : mapping of str to float
        Variable name -> required velocity at tau = 1 [u/s].
    free : sequence of str, optional
        Conditions that may change (default: every condition not named ``start.*``).  In the
        relaxed variant, the end position ``end.<var>`` of a constrained variable moves only if
        it is free.  ``'duration'`` (:data:`FREE_DURATION`) among them sets ``free_duration``.
    relaxed : bool
        False: stay on the hyperplane (eq. 9). True: minimum-norm change of the coefficients.
    method : {'min_norm', 'closest'}
        On the hyperplane: the paper's minimum-norm change of the free conditions, or the
        point closest to the training distribution (needs ``training``).
    training : TrainingDistribution, optional
        Mean and covariance of the training ``[Q; T]``: needed for ``'closest'``; with it the
        result reports the Mahalanobis distance whatever the method.
    free_duration : bool
        ``'closest'`` only: the duration is free too (one more unknown; the constraint stays
        linear in ``(Q, T)``).
    warn_probability : float
        A :class:`ConstraintWarning` is issued for a solution beyond this quantile.

    Returns
    -------
    ConstraintResult

    Raises
    ------
    ConstraintError
        On an unknown variable, condition or method, a free ``start.`` condition, no free
        condition, ``'closest'`` without training data, or a chosen duration that is not > 0.
    DurationError
        If the duration is not a finite positive number.
    """
    q = cmap.check(conditions, condition_names)
    t_s = float(duration)
    if not np.isfinite(t_s) or t_s <= 0.0:
        raise DurationError(f'duration must be a finite number > 0 s, got {duration!r}')
    if method not in CONSTRAINT_METHODS:
        raise ConstraintError(f'method must be one of {CONSTRAINT_METHODS}, got {method!r}')
    if method == 'closest' and training is None:
        raise ConstraintError("method 'closest' needs the training distribution")
    if free is not None and FREE_DURATION in free and FREE_DURATION not in condition_names:
        free = [f for f in free if f != FREE_DURATION]
        free_duration = True
    if free_duration and (method != 'closest' or relaxed):
        raise ConstraintError("free_duration needs method 'closest' on the hyperplane")
    variables, targets = _resolve(final_velocity, variable_names)
    free_idx = _free_indices(free, condition_names)
    n, d = cmap.n_harmonics, cmap.n_variables
    g = final_velocity_rows(n, d, variables, t_s)
    p = cmap.coefficients(q)
    error = targets - g @ p.reshape(-1)
    new_q = q.copy()
    new_t = t_s
    if not relaxed:
        if not free_idx:
            raise ConstraintError('no free condition: name at least one condition to change')
        if method == 'min_norm':
            sensitivity = g @ cmap.matrix[:, free_idx]
            delta_q = np.linalg.lstsq(sensitivity, error, rcond=None)[0]
            new_q[free_idx] += delta_q
        else:
            assert training is not None
            qn = q.shape[0]
            # T times the constraint: slope(1) = G0 M [Q; 1] = v_c T, G0 the rows for T = 1.
            slope_rows = final_velocity_rows(n, d, variables, 1.0) @ cmap.matrix  # (c, q + 1)
            z0 = np.append(q, t_s)
            unknowns = list(free_idx) + ([qn] if free_duration else [])
            a = np.hstack([slope_rows[:, :qn], -targets[:, None]])          # acts on z
            fixed = np.setdiff1d(np.arange(qn + 1), unknowns)
            rhs = -slope_rows[:, qn] - a[:, fixed] @ z0[fixed]
            z_free = _closest(a[:, unknowns], rhs, training.precision(), z0, training.mean,
                              unknowns)
            z = z0.copy()
            z[unknowns] = z_free
            new_q = z[:qn]
            new_t = float(z[qn])
            if not math.isfinite(new_t) or new_t <= 0.0:
                raise ConstraintError(
                    f'the duration closest to the training that meets the final velocity is '
                    f'{new_t:.6g} s; fix the duration instead')
        new_p = cmap.coefficients(new_q)
    else:
        free_names = {condition_names[k] for k in free_idx}
        allowed = np.zeros((n + 2, d), dtype=bool)
        for j in variables:
            allowed[2:, j] = True
            end_name = 'end.' + variable_names[j]
            if end_name not in condition_names or end_name in free_names:
                allowed[1, j] = True
        mask = allowed.reshape(-1)
        delta = np.zeros((n + 2) * d)
        delta[mask] = np.linalg.lstsq(g[:, mask], error, rcond=None)[0]
        new_p = p + delta.reshape(n + 2, d)
        for j, e in cmap.ends.items():
            if allowed[1, j]:
                new_q[e] = new_p[0, j] + new_p[1, j]
    g_new = g if new_t == t_s else final_velocity_rows(n, d, variables, new_t)
    residual = targets - g_new @ new_p.reshape(-1)
    distance, threshold = math.nan, math.inf
    if training is not None:
        distance = training.distance(np.append(new_q, new_t))
        threshold = mahalanobis_threshold(q.shape[0] + 1, warn_probability)
        if distance > threshold:
            warnings.warn(ConstraintWarning(
                f'the constrained plan lies {distance:.3g} standard deviations (Mahalanobis) '
                f'from the training conditions and durations, beyond {threshold:.3g} (the '
                f'{100 * warn_probability:g} % quantile): the model extrapolates'),
                stacklevel=2)
    return ConstraintResult(new_q, new_p, residual, new_t, distance, threshold)
