"""The model of one phase: fit from demonstrations, generate, constrain and replan.

Fitting resamples every demonstration onto the uniform tau grid, encodes it (eq. 3-4), and
regresses the coefficients on the conditions (eq. 5-6).  Generation computes ``P = F [Q; 1]``
(eq. 7), with ``P[0]`` and ``P[1]`` of a variable v set exactly from the conditions ``start.v``
and ``end.v`` when the model has them, and samples ``y = Phi(t / T)^T P`` with analytic
velocities and accelerations (eq. 8).
"""

from dataclasses import dataclass
import functools
import math
from typing import Mapping, NamedTuple, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .basis import (basis, DEFAULT_SAMPLES, encode_series, evaluate_stacked,
                    harmonics_for_tolerance, resample_all, tau_grid)
from .coefficient_map import boundary_columns, CoefficientMap
from .constraints import constrain_final_velocity, ConstraintResult, TrainingDistribution
from .errors import ConditionError, DemonstrationError, DurationError, InputError, NotFittedError
from .regression import (check_conditions, fit_regression, Predictive, resolve_ridge,
                         RidgeSetting)
from .regression import residual_factor as regression_residual_factor
from .replanning import DEFAULT_REPLAN_MODE, Replanner
from .trajectory import sample_times, Trajectory

__all__ = ['PhaseModel', 'Prediction', 'band_factor', 'TrainingSummary', 'Demonstration',
           'DEFAULT_TOLERANCE', 'DEFAULT_MAX_HARMONICS', 'RIDGE_GROUPS', 'boundary_conditions',
           'coefficient_groups']

FloatArray = NDArray[np.float64]
#: One demonstration: time stamps (m,) [s] and samples (m, d) [u].
Demonstration = tuple[ArrayLike, ArrayLike]

#: Default RMS reconstruction tolerance for ``n_harmonics='auto'`` [u] (1 mm for metres).
DEFAULT_TOLERANCE = 1e-3
#: Default upper bound on N for ``n_harmonics='auto'``.
DEFAULT_MAX_HARMONICS = 40


class Prediction(NamedTuple):
    """The predictive distribution of a phase's coefficients P for given conditions."""

    #: The mean P (what :meth:`PhaseModel.coefficients` returns), shape (N + 2, d).
    mean: FloatArray
    #: Covariance of P, shape (K, K), K = (N + 2) d, row ``i * d + j`` for coefficient i of
    #: variable j [u^2]; the rows and columns of coefficients set exactly from the conditions
    #: (start / end positions) are 0.
    covariance: FloatArray
    #: Residual degrees of freedom of each coefficient's variance estimate, shape (N + 2, d)
    #: (``inf`` for the exact ones): its predictive distribution is Student's t with this many,
    #: so a two-sided band of level 1 - alpha is ``mean +- t_{1 - alpha/2, dof} std``
    #: (:func:`band_factor`, with the smallest dof of the coefficients that matter), wider than
    #: the normal's for few demonstrations.
    dof: FloatArray


def band_factor(level: float, dof: float) -> float:
    """Half-width of a two-sided predictive band in standard deviations.

    Parameters
    ----------
    level : float
        Coverage in (0, 1), e.g. 0.95.
    dof : float
        Degrees of freedom (:attr:`Prediction.dof`); ``inf`` gives the normal quantile.

    Returns
    -------
    float
        ``t_{(1 + level) / 2, dof}``.
    """
    if not 0.0 < level < 1.0:
        raise InputError(f'level must be in (0, 1), got {level!r}')
    if not dof > 0.0:
        raise InputError(f'dof must be > 0, got {dof!r}')
    # Imported here: scipy.stats takes a noticeable time to import, and only bands need it.
    from scipy.stats import t as student_t
    return float(student_t.ppf(0.5 + 0.5 * level, dof))


@dataclass(frozen=True)
class TrainingSummary:
    """What a phase model keeps of its training data.

    Attributes
    ----------
    n : int
        Number of demonstrations.
    conditions : ndarray, shape (n, q)
        The training conditions Q_i.
    durations : ndarray, shape (n,)
        The training durations T_i [s].
    coefficients : ndarray, shape (n, N + 2, d), or None
        The training coefficients P_i (None for a model loaded from a file saved without them).
    """

    n: int
    conditions: FloatArray
    durations: FloatArray
    coefficients: FloatArray | None = None

    @property
    def conditions_mean(self) -> FloatArray:
        """Mean of each condition, shape (q,)."""
        return np.asarray(self.conditions.mean(axis=0))

    @property
    def conditions_std(self) -> FloatArray:
        """Sample standard deviation (ddof = 1) of each condition, shape (q,)."""
        return np.asarray(self.conditions.std(axis=0, ddof=1))

    @property
    def conditions_min(self) -> FloatArray:
        """Smallest value of each condition, shape (q,)."""
        return np.asarray(self.conditions.min(axis=0))

    @property
    def conditions_max(self) -> FloatArray:
        """Largest value of each condition, shape (q,)."""
        return np.asarray(self.conditions.max(axis=0))

    @property
    def conditions_cov(self) -> FloatArray:
        """Sample covariance (ddof = 1) of the conditions, shape (q, q)."""
        q = self.conditions.shape[1]
        return np.asarray(np.cov(self.conditions, rowvar=False, ddof=1)).reshape(q, q)

    @property
    def durations_min(self) -> float:
        """Shortest training duration [s]."""
        return float(self.durations.min())

    @property
    def durations_mean(self) -> float:
        """Mean training duration [s]."""
        return float(self.durations.mean())

    @property
    def durations_max(self) -> float:
        """Longest training duration [s]."""
        return float(self.durations.max())


def boundary_conditions(demos: Sequence[Demonstration],
                        variable_names: Sequence[str]) -> tuple[FloatArray, tuple[str, ...]]:
    """Conditions made of each demonstration's start and end positions.

    Parameters
    ----------
    demos : sequence of (times (m_i,), positions (m_i, d))
        The demonstrations [s], [u].
    variable_names : sequence of str, length d
        Names of the variables.

    Returns
    -------
    conditions : ndarray, shape (n, 2 d)
        ``[start.v_1, ..., start.v_d, end.v_1, ..., end.v_d]`` per demonstration.
    names : tuple of str, length 2 d
    """
    rows = []
    d = len(variable_names)
    for i, (_, y) in enumerate(demos):
        arr = np.asarray(y, dtype=float)
        arr = arr[:, None] if arr.ndim == 1 else arr
        if arr.ndim != 2 or arr.shape[1] != d or arr.shape[0] < 1:
            raise DemonstrationError(
                f'demonstration {i}: positions of shape {arr.shape}, expected (m, {d})')
        rows.append(np.concatenate([arr[0], arr[-1]]))
    return np.array(rows, dtype=float).reshape(len(rows), 2 * d), _boundary_names(variable_names)


#: How a chosen ridge strength is shared among the sine coefficients.
RIDGE_GROUPS = ('phase', 'variable')


def coefficient_groups(n_harmonics: int, n_variables: int,
                       scope: str = 'phase') -> NDArray[np.intp]:
    """Labels of the coefficients that share a chosen ridge strength, flat row ``i * d + j``.

    Each straight-line coefficient ``P[0, j]``, ``P[1, j]`` is its own group (a start or an end
    point, which the conditions often determine exactly); the sine coefficients -- the shape --
    share one label for the whole phase (``'phase'``) or one per variable (``'variable'``).

    Parameters
    ----------
    n_harmonics : int
        N.
    n_variables : int
        d.
    scope : {'phase', 'variable'}
        How the sine coefficients are grouped.

    Returns
    -------
    ndarray of int, shape ((N + 2) d,)
    """
    d = n_variables
    labels = np.empty((n_harmonics + 2, d), dtype=np.intp)
    labels[:2] = np.arange(2 * d).reshape(2, d)
    labels[2:] = 2 * d + (np.arange(d) if scope == 'variable' else 0)
    return np.asarray(labels.reshape(-1))


@functools.lru_cache(maxsize=8)
def _uniform_tau(n_samples: int) -> FloatArray:
    grid = tau_grid(n_samples)
    grid.setflags(write=False)
    return grid


def _uniform_samples(times: FloatArray, duration: float) -> int | None:
    """Return k if times are ``linspace(0, T, k)`` up to rounding, else None.

    Times spaced uniformly from 0 to T (a client asking for k samples of a new duration)
    divide to the uniform grid ``j / (k - 1)`` only up to a rounding in the last bit, which
    would make a basis cache keyed on the grid miss on every new duration.  Within 4 ulp of
    the grid the grid itself is used (its basis cached by k): the positions differ by
    less than the rounding of the evaluation itself.  Such times are also finite and inside
    [0, T], so they need no other check (a NaN or an infinity fails the comparison).
    """
    k: int = times.shape[0]
    if k > 2 and times[0] == 0.0 and times[-1] == duration:
        deviation = times / duration
        deviation -= _uniform_tau(k)
        if float(np.abs(deviation, out=deviation).max()) <= 8.9e-16:
            return k
    return None


def _boundary_names(variable_names: Sequence[str]) -> tuple[str, ...]:
    return tuple('start.' + v for v in variable_names) + tuple('end.' + v for v in variable_names)


def _check_names(names: Sequence[str], what: str) -> tuple[str, ...]:
    out = tuple(names)
    for n in out:
        if not isinstance(n, str) or not n:
            raise InputError(f'{what} must be non-empty strings, got {n!r}')
    if len(set(out)) != len(out):
        raise InputError(f'{what} must be unique, got {out}')
    return out


class PhaseModel:
    """A learned model of one movement phase (the paper's F, plus what generation needs).

    Parameters
    ----------
    n_harmonics : int or 'auto'
        Number N of sine terms; ``'auto'`` chooses the smallest N whose RMS reconstruction
        error of every training demonstration and variable is <= ``tolerance`` (at most
        ``max_harmonics``).
    n_samples : int
        Number M of points of the tau grid the demonstrations are resampled onto (default 200).
    ridge : float or str
        0.0 (default): the paper's pseudo-inverse, which needs q + 1 demonstrations with
        conditions of full rank; a float > 0: one ridge strength for every coefficient, on the
        standardised conditions (intercept unpenalised); ``'auto'`` (empirical Bayes) or
        another of :data:`regression.RIDGE_METHODS`: a strength chosen from the training data
        on a grid from 0 to infinity (the coefficients' training means), one for all sine
        coefficients of the phase (or of each variable, see ``ridge_groups``) and one for each
        straight-line coefficient ``P[0]``, ``P[1]`` of each variable (see
        :func:`regression.fit_regression`).  The exact ``start.`` / ``end.`` rows do not
        depend on it.  Any setting but 0 shrinks toward the mean demonstration shifted to the
        new conditions, and fits from any number of demonstrations: from one, the model is
        that demonstration, shifted.
    variable_names : sequence of str, optional
        Names of the d variables (default ``'y0'``, ``'y1'``, ...).
    condition_names : sequence of str, optional
        Names of the q conditions (default ``'q0'``, ``'q1'``, ...: none is then a start or end
        position).  ``start.<var>`` / ``end.<var>`` set ``P[0]`` / ``P[1]`` of <var> exactly.
    duration_regression : bool
        Also regress the duration on the conditions (default False: a generation without a
        duration then uses the mean training duration).
    name : str
        The phase's name, used in messages.
    tolerance : float
        RMS reconstruction tolerance for ``n_harmonics='auto'`` [u].
    max_harmonics : int
        Upper bound on N for ``n_harmonics='auto'``.
    ridge_groups : {'phase', 'variable'}
        Whether a chosen ridge strength is shared by the sine coefficients of all variables
        (default) or of each variable.
    """

    def __init__(self, n_harmonics: int | str = 10, n_samples: int = DEFAULT_SAMPLES,
                 ridge: RidgeSetting = 0.0, variable_names: Sequence[str] | None = None,
                 condition_names: Sequence[str] | None = None,
                 duration_regression: bool = False, name: str = 'phase',
                 tolerance: float = DEFAULT_TOLERANCE,
                 max_harmonics: int = DEFAULT_MAX_HARMONICS,
                 ridge_groups: str = 'phase') -> None:
        if isinstance(n_harmonics, str):
            if n_harmonics != 'auto':
                raise InputError(f"n_harmonics must be an integer >= 0 or 'auto', got "
                                 f'{n_harmonics!r}')
        elif isinstance(n_harmonics, bool) or not isinstance(n_harmonics, (int, np.integer)) \
                or n_harmonics < 0:
            raise InputError(f"n_harmonics must be an integer >= 0 or 'auto', got "
                             f'{n_harmonics!r}')
        if isinstance(n_samples, bool) or not isinstance(n_samples, (int, np.integer)) \
                or n_samples < 3:
            raise InputError(f'n_samples must be an integer >= 3, got {n_samples!r}')
        if not isinstance(n_harmonics, str) and n_harmonics > n_samples - 2:
            raise InputError(f'n_harmonics = {n_harmonics} needs n_samples >= '
                             f'{n_harmonics + 2}, got {n_samples}')
        resolve_ridge(ridge)
        if ridge_groups not in RIDGE_GROUPS:
            raise InputError(f'ridge_groups must be one of {RIDGE_GROUPS}, got {ridge_groups!r}')
        self.ridge_groups = ridge_groups
        self.name = str(name)
        #: The requested N (an int or 'auto').
        self.harmonics_setting: int | str = (
            n_harmonics if isinstance(n_harmonics, str) else int(n_harmonics))
        self.n_samples = int(n_samples)
        #: The requested ridge setting (a float, 'auto' or a method name).
        self.ridge: RidgeSetting = ridge if isinstance(ridge, str) else float(ridge)
        self._variable_names = (None if variable_names is None
                                else _check_names(variable_names, 'variable names'))
        self._condition_names = (None if condition_names is None
                                 else _check_names(condition_names, 'condition names'))
        self.use_duration_regression = bool(duration_regression)
        self.tolerance = float(tolerance)
        self.max_harmonics = int(max_harmonics)
        #: The ridge strength used, one number for reports (0.0: pseudo-inverse); for
        #: ``'auto'`` the median strength of the regressed (not exact) coefficients; set by
        #: fit.
        self.ridge_strength = 0.0
        #: The strength of each coefficient of each variable, shape (N + 2, d), ``inf`` where
        #: the coefficient is its training mean; None before fit.
        self.ridge_strengths: FloatArray | None = None
        #: How many leading principal directions of the standardised training conditions the
        #: regression uses (:attr:`regression.RegressionFit.directions`); None before fit, or
        #: all of them (a model file from before format 4).
        self.regression_directions: int | None = None
        #: Duration regression, shape (q + 1,) [s], or None.
        self.duration_coefficients: FloatArray | None = None
        #: A factor R of the covariance of the coefficients about the regression,
        #: ``R^T R``, shape (min(n, K), K) with K = (N + 2) d, column ``i * d + j`` for
        #: coefficient i of variable j [u] (:func:`regression.residual_factor`); None before
        #: fit or for a model loaded from an old file saved without training coefficients.
        self.residual_factor: FloatArray | None = None
        self._predictive: Predictive | None = None
        self._cmap: CoefficientMap | None = None
        self._training: TrainingSummary | None = None

    # -- fitted state ---------------------------------------------------------------------

    @property
    def is_fitted(self) -> bool:
        """Whether the model has a regression (fitted or loaded)."""
        return self._cmap is not None

    def _map(self) -> CoefficientMap:
        if self._cmap is None:
            raise NotFittedError(f"phase '{self.name}' has no regression yet: call fit() first")
        return self._cmap

    @property
    def n_harmonics(self) -> int:
        """N, the number of sine terms (resolved by fit when the setting is 'auto')."""
        if self._cmap is not None:
            return self._cmap.n_harmonics
        if isinstance(self.harmonics_setting, str):
            raise NotFittedError(f"phase '{self.name}': n_harmonics='auto' is chosen by fit()")
        return self.harmonics_setting

    @property
    def variable_names(self) -> tuple[str, ...]:
        """Names of the d variables."""
        if self._variable_names is None:
            raise NotFittedError(f"phase '{self.name}' has no variables yet: call fit() first")
        return self._variable_names

    @property
    def condition_names(self) -> tuple[str, ...]:
        """Names of the q conditions, in the order of a conditions row."""
        if self._condition_names is None:
            raise NotFittedError(f"phase '{self.name}' has no conditions yet: call fit() first")
        return self._condition_names

    @property
    def regression(self) -> FloatArray:
        """F, shape (N + 2, d, q + 1): ``P[i, j] = F[i, j] @ [Q; 1]`` (before the exact rows)."""
        return self._map().regression

    @property
    def coefficient_map(self) -> CoefficientMap:
        """Return the condition -> coefficient map with the exact start/end rows."""
        return self._map()

    @property
    def training(self) -> TrainingSummary:
        """Return the training summary (conditions, durations and, if kept, coefficients)."""
        if self._training is None:
            raise NotFittedError(f"phase '{self.name}' has no training data: call fit() first")
        return self._training

    # -- fitting --------------------------------------------------------------------------

    def fit(self, demos: Sequence[Demonstration],
            conditions: ArrayLike | None = None) -> 'PhaseModel':
        """Fit the regression from demonstrations and their conditions.

        Parameters
        ----------
        demos : sequence of (times (m_i,) [s], positions (m_i, d) [u])
            The demonstrations, each with strictly increasing time stamps and >= 3 samples.
        conditions : array_like, shape (n, q), optional
            One row per demonstration in the order of ``condition_names``.  If omitted, the
            start and end positions of each demonstration are used, named ``start.<var>`` and
            ``end.<var>``.

        Returns
        -------
        PhaseModel
            self.

        Raises
        ------
        DemonstrationError
            On an unusable demonstration (NaN/inf, < 3 samples, non-increasing time stamps,
            a number of variables that differs from the others or from ``variable_names``).
        ConditionError
            On unusable conditions (wrong shape, NaN/inf; with ``ridge=0``, fewer than q + 1
            demonstrations, a constant or linearly dependent condition).
        """
        demos = list(demos)
        if not demos:
            raise DemonstrationError(f"phase '{self.name}': no demonstrations")
        d_given = None if self._variable_names is None else len(self._variable_names)
        resampled = resample_all(demos, self.n_samples, d_given, prefix=f"phase '{self.name}', ")
        positions = resampled.positions             # (n, M, d)
        n_demos, d = positions.shape[0], positions.shape[2]
        variable_names = (self._variable_names if self._variable_names is not None
                          else tuple(f'y{j}' for j in range(d)))
        if conditions is None:
            # The first and last grid values are the first and last samples exactly.
            q_mat = np.hstack([positions[:, 0], positions[:, -1]])
            computed = _boundary_names(variable_names)
            if self._condition_names is not None and self._condition_names != computed:
                raise ConditionError(
                    f"phase '{self.name}': conditions not given, and condition names "
                    f'{self._condition_names} are not the start/end positions {computed}')
            condition_names = computed
        else:
            q_arr = np.asarray(conditions, dtype=float)
            if q_arr.ndim != 2:
                raise ConditionError(
                    f"phase '{self.name}': conditions must have shape (n, q), got {q_arr.shape}")
            condition_names = (self._condition_names if self._condition_names is not None
                               else tuple(f'q{k}' for k in range(q_arr.shape[1])))
            q_mat = q_arr
        # The plain regression needs [Q; 1] of full rank; a ridge's prior stands in for what
        # the demonstrations do not determine.
        setting = resolve_ridge(self.ridge)
        q_mat = check_conditions(q_mat, condition_names, self.name, n_expected=n_demos,
                                 full_rank=not isinstance(setting, str) and setting == 0.0)
        # Every variable of every demonstration as a row of a (d n, M) array, variable major
        # (a view: resample_all's positions are a transposed view of this layout).
        series = positions.transpose(2, 0, 1).reshape(d * n_demos, self.n_samples)
        if isinstance(self.harmonics_setting, str):
            n = harmonics_for_tolerance([series.T], self.tolerance,
                                        min(self.max_harmonics, self.n_samples - 2))
        else:
            n = self.harmonics_setting
        # One DST over all demonstrations and variables at once.
        coeffs = encode_series(series, n).reshape(d, n_demos, n + 2)
        coeffs = np.ascontiguousarray(coeffs.transpose(1, 2, 0))
        starts, ends = boundary_columns(variable_names, condition_names)
        exact = np.zeros((n + 2, d), dtype=bool)
        for j in starts:
            exact[0, j] = True
        for j in ends:
            exact[1, j] = True
        scored = ~exact.reshape(-1)
        fit = fit_regression(coeffs.reshape(n_demos, -1), q_mat, self.ridge,
                             summary_columns=scored if np.any(scored) else None,
                             groups=coefficient_groups(n, d, self.ridge_groups))
        q = len(condition_names)
        regression = fit.regression.reshape(n + 2, d, q + 1)
        durations_arr = resampled.durations
        duration_coefficients = None
        if self.use_duration_regression:
            duration_coefficients = fit_regression(durations_arr, q_mat,
                                                   self.ridge).regression[0]
        self._variable_names = variable_names
        self._condition_names = condition_names
        self._cmap = CoefficientMap(regression, starts, ends)
        self.ridge_strength = fit.ridge
        self.ridge_strengths = fit.strengths.reshape(n + 2, d)
        self.regression_directions = fit.directions
        self.duration_coefficients = duration_coefficients
        self.residual_factor = fit.residual_factor
        self._predictive = None
        self._training = TrainingSummary(n_demos, q_mat.copy(), durations_arr, coeffs)
        return self

    @classmethod
    def from_regression(cls, regression: ArrayLike, variable_names: Sequence[str],
                        condition_names: Sequence[str], training: TrainingSummary,
                        n_samples: int = DEFAULT_SAMPLES, ridge: RidgeSetting = 0.0,
                        ridge_strength: float = 0.0,
                        duration_coefficients: ArrayLike | None = None,
                        name: str = 'phase',
                        ridge_strengths: ArrayLike | None = None,
                        residual_factor: ArrayLike | None = None,
                        regression_directions: int | None = None) -> 'PhaseModel':
        """Rebuild a fitted model from its parts (used when loading a model file).

        Parameters
        ----------
        regression : array_like, shape (N + 2, d, q + 1)
            F.
        variable_names : sequence of str, length d
            Names of the variables.
        condition_names : sequence of str, length q
            Names of the conditions.
        training : TrainingSummary
            What is kept of the training data.
        n_samples : int
            M used in training.
        ridge : float or 'auto'
            The ridge setting used in training.
        ridge_strength : float
            The strength it resolved to (the one number for reports).
        duration_coefficients : array_like, shape (q + 1,), optional
            The duration regression [s].
        name : str
            Phase name.
        ridge_strengths : array_like, shape (N + 2, d), optional
            The strength of each coefficient, ``inf`` for the training mean (default
            ``ridge_strength`` for all).
        residual_factor : array_like, shape (m, (N + 2) d), optional
            :attr:`residual_factor` (default: computed from the training coefficients when the
            summary has them, else None and :meth:`predict` is unavailable).
        regression_directions : int, optional
            :attr:`regression_directions` (default all the directions of the conditions, as
            every fit used before format 4).

        Returns
        -------
        PhaseModel
        """
        f = np.asarray(regression, dtype=float)
        if f.ndim != 3:
            raise InputError(f'regression must have shape (N + 2, d, q + 1), got {f.shape}')
        if f.shape[1] != len(variable_names) or f.shape[2] != len(condition_names) + 1:
            raise InputError(
                f'regression of shape {f.shape} does not match {len(variable_names)} variables '
                f'and {len(condition_names)} conditions')
        model = cls(n_harmonics=f.shape[0] - 2, n_samples=n_samples, ridge=ridge,
                    variable_names=variable_names, condition_names=condition_names,
                    duration_regression=duration_coefficients is not None, name=name)
        starts, ends = boundary_columns(model.variable_names, model.condition_names)
        model._cmap = CoefficientMap(f, starts, ends)
        model.ridge_strength = float(ridge_strength)
        shape = (f.shape[0], f.shape[1])
        if ridge_strengths is None:
            model.ridge_strengths = np.full(shape, model.ridge_strength)
        else:
            model.ridge_strengths = np.array(ridge_strengths, dtype=float)
            if model.ridge_strengths.shape != shape:
                raise InputError(f'ridge_strengths must have shape {shape}, got '
                                 f'{model.ridge_strengths.shape}')
        model.duration_coefficients = (None if duration_coefficients is None
                                       else np.asarray(duration_coefficients, dtype=float))
        model.regression_directions = (None if regression_directions is None
                                       else int(regression_directions))
        k = shape[0] * shape[1]
        if residual_factor is not None:
            factor = np.array(residual_factor, dtype=float)
            if factor.ndim != 2 or factor.shape[1] != k:
                raise InputError(f'residual_factor must have shape (m, {k}), got '
                                 f'{factor.shape}')
            model.residual_factor = factor
        elif training.coefficients is not None:
            # An older file: the residuals follow from the stored coefficients and F.
            model.residual_factor = regression_residual_factor(
                training.coefficients.reshape(training.n, k), training.conditions,
                f.reshape(k, -1), model.ridge_strengths.reshape(-1),
                model.regression_directions)
        model._training = training
        return model

    # -- generation -----------------------------------------------------------------------

    def _conditions(self, conditions: ArrayLike) -> FloatArray:
        try:
            return self._map().check(conditions, self.condition_names)
        except ConditionError as exc:
            raise ConditionError(f"phase '{self.name}': {exc}") from None

    def coefficients(self, conditions: ArrayLike) -> FloatArray:
        """Coefficients ``P = F [Q; 1]`` with the exact start/end rows (eq. 7).

        Parameters
        ----------
        conditions : array_like, shape (q,)
            In the order of :attr:`condition_names`.

        Returns
        -------
        ndarray, shape (N + 2, d)
        """
        return self._map().coefficients(self._conditions(conditions))

    def duration_for(self, conditions: ArrayLike) -> float:
        """Return the model's own duration: regressed, or the mean training duration.

        Parameters
        ----------
        conditions : array_like, shape (q,)
            Conditions Q.

        Returns
        -------
        float
            T [s] > 0.

        Raises
        ------
        DurationError
            If the regressed duration is not positive (conditions far outside the training).
        """
        q = self._conditions(conditions)
        if self.duration_coefficients is None:
            return self.training.durations_mean
        value = float(self.duration_coefficients[:-1] @ q + self.duration_coefficients[-1])
        if not np.isfinite(value) or value <= 0.0:
            raise DurationError(
                f"phase '{self.name}': the regressed duration for these conditions is "
                f'{value:.6g} s; give a duration')
        return value

    def _duration(self, duration: float | None, q: FloatArray) -> float:
        if duration is None:
            return self.duration_for(q)
        t_s = float(duration)
        if not math.isfinite(t_s) or t_s <= 0.0:
            raise DurationError(
                f"phase '{self.name}': duration must be a finite number > 0 s, got {duration!r}")
        return t_s

    def generate(self, conditions: ArrayLike, duration: float | None = None,
                 rate_hz: float | None = None, times: ArrayLike | None = None,
                 coefficients: ArrayLike | None = None,
                 with_std: bool = False, n_samples: int | None = None) -> Trajectory:
        """Generate the trajectory for conditions (eq. 7-8).

        Parameters
        ----------
        conditions : array_like, shape (q,)
            In the order of :attr:`condition_names`.
        duration : float, optional
            T [s] > 0 (default: :meth:`duration_for`).
        rate_hz : float, optional
            Sample rate [Hz] (default 200 when neither ``times`` nor ``n_samples`` is given);
            samples at ``0, 1/rate, ...`` and at exactly T.
        times : array_like, shape (k,), optional
            Sample times in [0, T] [s], instead of a rate.
        coefficients : array_like, shape (N + 2, d), optional
            Use these coefficients instead of ``coefficients(conditions)`` (e.g. a constrained
            or replanned P).
        with_std : bool
            Also fill :attr:`Trajectory.positions_std`, the pointwise standard deviation of the
            positions of the predictive distribution for these conditions (:meth:`predict`);
            default False (it costs a K x K covariance).
        n_samples : int, optional
            k >= 2 samples evenly spaced from 0 to T inclusive, instead of a rate: the fastest
            way to ask for a fixed number of samples of a new duration (the basis is cached
            per k, and the times need no check).

        Returns
        -------
        Trajectory
        """
        q = self._conditions(conditions)
        t_s = self._duration(duration, q)
        if (times is not None) + (rate_hz is not None) + (n_samples is not None) > 1:
            raise InputError('give one of times, rate_hz and n_samples, not several')
        if n_samples is not None:
            if isinstance(n_samples, bool) or not isinstance(n_samples, (int, np.integer)) \
                    or n_samples < 2:
                raise InputError(f'n_samples must be an integer >= 2, got {n_samples!r}')
            k: int | None = int(n_samples)
            if k == 2:
                t = np.array([0.0, t_s])
                k = None
            else:
                t = _uniform_tau(k) * t_s
        elif times is None:
            t = sample_times(t_s, 200.0 if rate_hz is None else rate_hz)
            k = _uniform_samples(t, t_s)
        else:
            # A copy: the trajectory keeps it.
            t = np.array(times, dtype=float)
            if t.ndim != 1:
                raise InputError(f'times must be a finite 1-D array, got shape {t.shape}')
            k = _uniform_samples(t, t_s)
            if k is None and t.size:
                # min and max are NaN or infinite if any time is (one pass each, no mask).
                lo, hi = float(t.min()), float(t.max())
                if not (math.isfinite(lo) and math.isfinite(hi)):
                    raise InputError(f'times must be a finite 1-D array, got shape {t.shape}')
                if lo < -1e-9 * t_s or hi > t_s * (1.0 + 1e-9):
                    raise InputError(
                        f"phase '{self.name}': times must lie in [0, {t_s}] s, got "
                        f'[{lo}, {hi}]')
        cmap = self._map()
        if coefficients is None:
            p = cmap.coefficients(q)
        else:
            p = np.array(coefficients, dtype=float)
            expected = (cmap.n_harmonics + 2, cmap.n_variables)
            if p.shape != expected:
                raise InputError(f'coefficients must have shape {expected}, got {p.shape}')
        tau = t / t_s if k is None else _uniform_tau(k)
        y, v, a = evaluate_stacked(p, tau, t_s, uniform=k is not None)
        traj = Trajectory.adopt(t, y, v, a, p, q, t_s, self.variable_names)
        if with_std:
            std = self.positions_std(self.predict(q).covariance, tau)
            std.setflags(write=False)
            object.__setattr__(traj, 'positions_std', std)
        return traj

    # -- uncertainty ----------------------------------------------------------------------

    def _predictive_distribution(self) -> Predictive:
        if self._predictive is None:
            if self.residual_factor is None:
                raise NotFittedError(
                    f"phase '{self.name}' has no residual covariance (a model file saved "
                    'before format 3 without training coefficients): fit or train it again')
            self._predictive = Predictive(self.training.conditions,
                                          np.asarray(self.ridge_strengths).reshape(-1),
                                          self.residual_factor, self.regression_directions)
        return self._predictive

    def _exact_flat(self) -> tuple[NDArray[np.intp], NDArray[np.intp]]:
        """Flat rows (``i * d + j``) of the exact start and end coefficients."""
        d = len(self.variable_names)
        cmap = self._map()
        return (np.array(sorted(cmap.starts), dtype=np.intp),
                np.array([d + j for j in sorted(cmap.ends)], dtype=np.intp))

    def predict(self, conditions: ArrayLike) -> Prediction:
        """Predictive distribution of the coefficients P for conditions.

        The mean is :meth:`coefficients`; the covariance that of a new demonstration's P about
        it: the residual covariance of the training coefficients times
        ``1 + 1/n + z^T (Z^T Z + lambda I)^-1 z`` for each coefficient's ridge strength lambda
        (:class:`regression.Predictive`: the Bayesian posterior predictive of the ridge, the
        OLS prediction interval at lambda = 0).  Coefficients set exactly from the conditions
        have no variance; an end row ``P[1] = end - P[0]`` with a free start gets ``-P[0]``'s.

        Parameters
        ----------
        conditions : array_like, shape (q,)
            In the order of :attr:`condition_names`.

        Returns
        -------
        Prediction
            ``mean`` (N + 2, d) and ``covariance`` (K, K), K = (N + 2) d [u^2].

        Raises
        ------
        NotFittedError
            Without a residual covariance, or when the fit left no residual degrees of freedom
            for a coefficient that is not exact (n = q + 1 at ridge 0, or one demonstration).
        """
        q = self._conditions(conditions)
        cov = self._predictive_distribution().covariance(q)
        d = len(self.variable_names)
        starts, ends = self._exact_flat()
        # The linear map from the regressed P to the generated one: exact rows are functions
        # of Q alone (no variance), P[1] = end - P[0] follows P[0] with a minus sign.
        jac = np.eye(cov.shape[0])
        jac[starts] = 0.0
        for row in ends:
            jac[row] = -jac[row - d]
        zero_rows = ~jac.any(axis=1)
        cov[zero_rows] = 0.0
        cov[:, zero_rows] = 0.0
        cov = jac @ cov @ jac.T
        if not np.isfinite(cov).all():
            n = self.training.n
            if n == 1:
                raise NotFittedError(
                    f"phase '{self.name}': one demonstration says nothing about how much "
                    'demonstrations vary: no predictive distribution (fit from 2 or more)')
            raise NotFittedError(
                f"phase '{self.name}': {n} demonstrations for "
                f'{len(self.condition_names)} conditions leave no residual to estimate the '
                'variance of the coefficients from')
        predictive = self._predictive_distribution()
        dof = np.where(zero_rows, math.inf, predictive.dof).reshape(-1, d)
        return Prediction(self._map().coefficients(q), cov, dof)

    def positions_std(self, covariance: ArrayLike, tau: ArrayLike) -> FloatArray:
        """Pointwise standard deviation of the positions, ``sqrt(Phi(tau)^T C_j Phi(tau))``.

        Parameters
        ----------
        covariance : array_like, shape (K, K)
            Covariance of P (:attr:`Prediction.covariance`), row ``i * d + j``.
        tau : array_like, shape (k,)
            Normalised times [-].

        Returns
        -------
        ndarray, shape (k, d)
            [u], >= 0; 0 at tau = 0 and 1 for a variable whose start and end are exact.
        """
        d = len(self.variable_names)
        cov = np.asarray(covariance, dtype=float)
        phi = basis(tau, self.n_harmonics)                          # (k, N + 2)
        blocks = cov.reshape(self.n_harmonics + 2, d, self.n_harmonics + 2, d)
        out = np.empty((phi.shape[0], d))
        for j in range(d):
            out[:, j] = np.einsum('ki,ij,kj->k', phi, blocks[:, j, :, j], phi)
        return np.asarray(np.sqrt(np.maximum(out, 0.0)))

    def sample(self, conditions: ArrayLike, n: int,
               rng: np.random.Generator | None = None) -> FloatArray:
        """Draw coefficient vectors P from the predictive distribution: variations in style.

        Parameters
        ----------
        conditions : array_like, shape (q,)
            In the order of :attr:`condition_names`.
        n : int
            Number of draws >= 0.
        rng : numpy.random.Generator, optional
            Source of randomness (default a fresh ``default_rng()``).

        Returns
        -------
        ndarray, shape (n, N + 2, d)
            Each a P for :meth:`generate`'s ``coefficients``; the start and end coefficients
            set from the conditions are assigned exactly as in :meth:`coefficients`, so every
            draw starts and ends at the requested positions bit for bit.
        """
        if isinstance(n, bool) or not isinstance(n, (int, np.integer)) or n < 0:
            raise InputError(f'n must be an integer >= 0, got {n!r}')
        prediction = self.predict(conditions)
        q = self._conditions(conditions)
        gen = np.random.default_rng() if rng is None else rng
        # A square root of the (often rank-deficient: K outputs, n demonstrations) covariance.
        w, v = np.linalg.eigh(prediction.covariance)
        root = v * np.sqrt(np.clip(w, 0.0, None))
        flat = prediction.mean.reshape(-1) + gen.standard_normal((int(n), w.shape[0])) @ root.T
        cmap = self._map()
        d = len(self.variable_names)
        for j, k in cmap.starts.items():
            flat[:, j] = q[k]
        for j, k in cmap.ends.items():
            flat[:, d + j] = q[k] - flat[:, j]
        return np.asarray(flat.reshape(int(n), self.n_harmonics + 2, d))

    # -- constraints and replanning --------------------------------------------------------

    def constrain_final_velocity(self, conditions: ArrayLike, duration: float | None,
                                 final_velocity: Mapping[str, float],
                                 free: Sequence[str] | None = None,
                                 relaxed: bool = False, method: str = 'closest',
                                 free_duration: bool = False) -> ConstraintResult:
        """Impose final velocities (eq. 9); see :func:`constraints.constrain_final_velocity`.

        Parameters
        ----------
        conditions : array_like, shape (q,)
            The unconstrained conditions Q.
        duration : float or None
            T [s] (None: :meth:`duration_for`).
        final_velocity : mapping of str to float
            Variable name -> velocity at tau = 1 [u/s].
        free : sequence of str, optional
            Conditions that may change (default: all except ``start.*``); ``'duration'``
            among them frees the duration.
        relaxed : bool
            Minimum-norm change of P off the hyperplane instead (default False).
        method : {'closest', 'min_norm'}
            The free conditions closest to the training distribution (default), or the
            paper's minimum-norm change of them.
        free_duration : bool
            Let the duration change too (``'closest'`` only); the result's ``duration``.

        Returns
        -------
        ConstraintResult
            With the Mahalanobis distance of ``[Q; T]`` from the training distribution.
        """
        q = self._conditions(conditions)
        summary = self.training
        training = TrainingDistribution.of(summary.conditions, summary.durations)
        return constrain_final_velocity(self._map(), self.variable_names, self.condition_names,
                                        q, self._duration(duration, q), final_velocity, free,
                                        relaxed, method, training, free_duration)

    def replanner(self, mode: str = DEFAULT_REPLAN_MODE, keep_velocity: bool = True,
                  free: Sequence[str] | None = None,
                  final_velocity: Sequence[str] = (), energy_order: int = 2) -> Replanner:
        """Return this phase's :class:`Replanner` (eq. 10): the one way into replanning.

        Build it once and call its :meth:`~replanning.Replanner.correct` for every correction;
        it caches what does not depend on tau_1.

        Parameters
        ----------
        mode : {'smooth', 'minimal', 'hyperplane'}
            Least acceleration energy of the change (default), minimum-norm change of P, or a
            change of the free conditions on the hyperplane.
        keep_velocity : bool
            Keep the velocity at tau_1 unchanged (default True).
        free : sequence of str, optional
            Conditions the hyperplane mode may change, by name, as
            :meth:`constrain_final_velocity` takes them (default all).
        final_velocity : sequence of str
            Variables whose velocity at tau = 1 a correction keeps (those the task constrains).
        energy_order : int
            The smooth mode's energy: 2 acceleration (default), 3 jerk.

        Returns
        -------
        Replanner
        """
        return Replanner(self._map(), self.variable_names, self.condition_names, mode,
                         keep_velocity, free, final_velocity, energy_order, self.name)

    def __repr__(self) -> str:
        """Summarise the model in one line."""
        if not self.is_fitted:
            return f'PhaseModel({self.name!r}, not fitted)'
        return (f'PhaseModel({self.name!r}, N={self.n_harmonics}, '
                f'variables={self.variable_names}, conditions={self.condition_names}, '
                f'n={self.training.n})')
