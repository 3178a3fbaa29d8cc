"""Trajectory correction during execution (eq. 10), never touching the samples before tau_1.

At tau_1 the state deviates by ``dy`` (actual minus planned, a tracking error) and/or the target
moves by ``dyf`` (new end minus planned end).  The corrected coefficients ``P + Delta P`` pass
through ``y(tau_1) + dy`` and ``y(1) + dyf``; with ``keep_velocity`` (default) the velocity at
tau_1 is unchanged as well, so the correction has no kink.

- ``'minimal'``: the printed eq. 10, per variable the minimum-norm
  ``Delta P = A^+ b`` with ``A = [Phi(tau_1); Phi(1); Phi'(tau_1)]``.
- ``'hyperplane'``: ``Delta P = F_free Delta Q_free`` with the minimum-norm (least-squares)
  ``Delta Q_free``, as the paper's text asks; when the free conditions cannot meet every row
  exactly, the rest is made up by a minimal correction, so the new state and target are always
  met and ``hyperplane_residual`` says how far the hyperplane alone was.
- ``'smooth'`` (the default): per variable the ``Delta P`` that meets the same rows with the
  least acceleration energy of the correction over the rest of the phase,
  ``integral from tau_1 to 1 of |Delta Y''(tau)|^2 dtau = Delta P^T G Delta P`` with G the exact
  Gram matrix of ``Phi''`` on [tau_1, 1] (:func:`basis.derivative_gram`).  People correct for a
  moved target with a smooth second submovement superposed on the first; the minimum-norm
  change instead puts the correction into the sines with the largest weight per unit of norm,
  which are the fast ones, and the peak acceleration grows with them.  Acceleration (not jerk)
  because the limits and the arm's feed-forward are on acceleration: the least acceleration
  energy keeps the peak low, a least-jerk correction is smoother but peaks higher (the bench
  compares both, ``energy_order=3``).

Every mode can also keep the final velocity of chosen variables (``final_velocity``: the ones
a task constrains, e.g. the toss's release velocity), with the row ``Phi'(1)`` and a zero
change.

The one way in is :meth:`~motion_model.core.phase_model.PhaseModel.replanner`: it returns the
phase's :class:`Replanner`, which takes the free conditions and the kept final velocities by
name (as :meth:`~motion_model.core.phase_model.PhaseModel.constrain_final_velocity` and the
GenerateTrajectory request do), and whose :meth:`Replanner.correct` is the correction.
The hot path uses numpy only and precomputes what does not depend on tau_1.
"""

from typing import NamedTuple, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .basis import derivative_gram, evaluate
from .coefficient_map import CoefficientMap
from .errors import ConditionError, InputError, ReplanError
from .trajectory import Trajectory

__all__ = ['REPLAN_MODES', 'DEFAULT_REPLAN_MODE', 'ReplanResult', 'Replanner',
           'smooth_correction', 'splice', 'samples_from']

FloatArray = NDArray[np.float64]

#: The replanning modes.
REPLAN_MODES = ('minimal', 'hyperplane', 'smooth')
#: The mode used unless another is asked for (it has the lowest peak accelerations in
#: ``bench/bench_replan.py``).
DEFAULT_REPLAN_MODE = 'smooth'
#: Relative ridge on the reduced Gram matrix of the smooth mode: it only matters when tau_1 is
#: so close to 1 that the sines are nearly dependent on [tau_1, 1].
_SMOOTH_RIDGE = 1e-12


class ReplanResult(NamedTuple):
    """The outcome of one correction."""

    #: Corrected coefficients, shape (N + 2, d).
    coefficients: FloatArray
    #: Conditions of the corrected plan, shape (q,), or None when none were given: the input
    #: conditions plus Delta Q (hyperplane mode), with each ``end.<var>`` set to the new end.
    conditions: FloatArray | None
    #: The normalised time tau_1 of the correction [-].
    tau: float
    #: ``'minimal'``, ``'hyperplane'`` or ``'smooth'``.
    mode: str
    #: Norm of the rows [u] the hyperplane change alone left unmet (0.0 in minimal mode).
    hyperplane_residual: float


def _min_norm(rows: FloatArray, rhs: FloatArray) -> FloatArray:
    """Minimum-norm solution of ``rows @ x = rhs`` for a short, wide, full-row-rank matrix."""
    try:
        out = rows.T @ np.linalg.solve(rows @ rows.T, rhs)
    except np.linalg.LinAlgError:
        out = np.linalg.lstsq(rows, rhs, rcond=None)[0]
    return np.asarray(out, dtype=float)


def _smooth_solve(rows: FloatArray, rhs: FloatArray, gram: FloatArray) -> FloatArray:
    """Return x minimising ``x^T G x`` subject to ``rows @ x = rhs`` (least squares if not met).

    Null-space method: the minimum-norm particular solution ``x0 = rows^+ rhs`` plus ``Z z``,
    Z an orthonormal basis of the null space of ``rows`` (SVD), with
    ``(Z^T G Z) z = -Z^T G x0``.  G is positive definite on that null space whenever tau_1 < 1
    (a curve of the basis with zero acceleration on [tau_1, 1] is a line, and a line through
    zero at tau_1 and at 1 is zero), so z is unique; the tiny relative ridge only guards the
    rounding when [tau_1, 1] is very short.

    Parameters
    ----------
    rows : ndarray, shape (r, n)
        The conditions' rows.
    rhs : ndarray, shape (r, m)
        Their values, one column per variable.
    gram : ndarray, shape (n, n)
        The energy's Gram matrix.

    Returns
    -------
    ndarray, shape (n, m)
    """
    u, sv, vt = np.linalg.svd(rows)
    rank = int(np.sum(sv > sv[0] * 1e-12)) if sv.size and sv[0] > 0.0 else 0
    x0 = vt[:rank].T @ ((u[:, :rank].T @ rhs) / sv[:rank, None])
    z = vt[rank:].T
    if z.shape[1] == 0:
        return np.asarray(x0, dtype=float)
    gz = gram @ z
    reduced = z.T @ gz
    reduced += _SMOOTH_RIDGE * max(float(np.trace(reduced)) / z.shape[1], 1e-300) \
        * np.eye(z.shape[1])
    step = np.linalg.solve(reduced, -(gz.T @ x0))
    return np.asarray(x0 + z @ step, dtype=float)


def smooth_correction(n_harmonics: int, tau1: float, position_change: ArrayLike,
                      end_change: ArrayLike, slope_change: ArrayLike | None = None,
                      end_slope_change: ArrayLike | None = None,
                      end_slope_variables: Sequence[int] = (),
                      energy_order: int = 2) -> FloatArray:
    """Return the ``Delta P`` of least energy ``int_tau1^1 |Delta Y^(r)|^2`` meeting changes.

    Conditions per variable j: ``Delta Y(tau_1) = position_change[j]``,
    ``Delta Y(1) = end_change[j]``, ``Delta Y'(tau_1) = slope_change[j]`` (when given), and for
    the variables in ``end_slope_variables`` ``Delta Y'(1) = end_slope_change[j]`` (0 when not
    given).  Slopes are tau-derivatives [u] (a velocity times T).

    Parameters
    ----------
    n_harmonics : int
        N.
    tau1 : float
        0 <= tau_1 < 1.
    position_change, end_change : array_like, shape (d,)
        [u].
    slope_change : array_like, shape (d,), optional
        [u]; None leaves the slope at tau_1 free.
    end_slope_change : array_like, shape (d,), optional
        [u]; read for ``end_slope_variables`` only.
    end_slope_variables : sequence of int
        Variables whose slope at tau = 1 is set.
    energy_order : int
        2: acceleration energy (default); 3: jerk energy.

    Returns
    -------
    ndarray, shape (N + 2, d)
    """
    t1 = float(tau1)
    if not (0.0 <= t1 < 1.0):
        raise ReplanError(f'tau_1 must be in [0, 1), got {tau1!r}')
    y1 = np.atleast_1d(np.asarray(position_change, dtype=float))
    d = y1.shape[0]
    rhs = np.zeros((4, d))
    rhs[0] = y1
    rhs[1] = np.asarray(end_change, dtype=float)
    if slope_change is not None:
        rhs[2] = np.asarray(slope_change, dtype=float)
    if end_slope_change is not None:
        rhs[3] = np.asarray(end_slope_change, dtype=float)
    rows = _condition_rows(int(n_harmonics), t1, slope_change is not None)
    gram = derivative_gram(t1, int(n_harmonics), energy_order)
    out = np.zeros((int(n_harmonics) + 2, d))
    ends = {int(j) for j in end_slope_variables}
    for group in (sorted(set(range(d)) - ends), sorted(ends)):
        if not group:
            continue
        with_end = bool(group) and group[0] in ends
        a = rows if not with_end else np.vstack([rows, _end_slope_row(int(n_harmonics))])
        b = rhs[:rows.shape[0]] if not with_end else np.vstack([rhs[:rows.shape[0]], rhs[3:4]])
        out[:, group] = _smooth_solve(a, b[:, group], gram)
    return out


def _condition_rows(n_harmonics: int, tau1: float, with_slope: bool) -> FloatArray:
    """``[Phi(tau_1); Phi(1); Phi'(tau_1)]`` (the last only ``with_slope``), shape (2|3, N + 2)."""
    omega = np.pi * np.arange(1, n_harmonics + 1, dtype=float)
    rows = np.zeros((3 if with_slope else 2, n_harmonics + 2))
    rows[0, 0] = 1.0
    rows[0, 1] = tau1
    rows[0, 2:] = np.sin(omega * tau1)
    rows[1, :2] = 1.0
    rows[1, 2:] = np.sin(omega)
    if with_slope:
        rows[2, 1] = 1.0
        rows[2, 2:] = np.cos(omega * tau1) * omega
    return rows


def _end_slope_row(n_harmonics: int) -> FloatArray:
    """``Phi'(1)``, shape (1, N + 2)."""
    omega = np.pi * np.arange(1, n_harmonics + 1, dtype=float)
    row = np.zeros((1, n_harmonics + 2))
    row[0, 1] = 1.0
    row[0, 2:] = np.cos(omega) * omega
    return row


class Replanner:
    """Corrections of one phase's coefficients, with everything independent of tau_1 cached.

    Made by :meth:`~motion_model.core.phase_model.PhaseModel.replanner`, which passes its
    phase's map and names.  Conditions and variables are named, never indexed.

    Parameters
    ----------
    cmap : CoefficientMap
        The phase's condition -> coefficient map (N and d; the hyperplane mode's F).
    variable_names : sequence of str, length d
        The phase's variables.
    condition_names : sequence of str, length q
        The phase's conditions, in the order of a conditions row.
    mode : {'smooth', 'minimal', 'hyperplane'}
        Default :data:`DEFAULT_REPLAN_MODE`.
    keep_velocity : bool
        Keep the velocity at tau_1 unchanged (default True).
    free : sequence of str, optional
        Conditions the hyperplane mode may change (default all: the past is frozen, so even a
        ``start.`` condition only reshapes the remaining curve).
    final_velocity : sequence of str
        Variables whose velocity at tau = 1 the correction keeps (those the task constrains).
    energy_order : int
        The smooth mode's energy: 2 acceleration (default), 3 jerk.
    phase : str
        The phase's name, for the messages.

    Raises
    ------
    ReplanError
        On an unknown mode or energy order, or a hyperplane mode without a free condition.
    ConditionError
        On an unknown free condition.
    InputError
        On an unknown final-velocity variable.
    """

    def __init__(self, cmap: CoefficientMap, variable_names: Sequence[str],
                 condition_names: Sequence[str], mode: str = DEFAULT_REPLAN_MODE,
                 keep_velocity: bool = True, free: Sequence[str] | None = None,
                 final_velocity: Sequence[str] = (), energy_order: int = 2,
                 phase: str = '') -> None:
        if mode not in REPLAN_MODES:
            raise ReplanError(f'replanning mode must be one of {REPLAN_MODES}, got {mode!r}')
        if energy_order not in (2, 3):
            raise ReplanError(f'energy_order must be 2 (acceleration) or 3 (jerk), got '
                              f'{energy_order!r}')
        variables, names = tuple(variable_names), tuple(condition_names)
        if len(variables) != cmap.n_variables or len(names) != cmap.n_conditions:
            raise ReplanError(f'{len(variables)} variables and {len(names)} conditions named, '
                              f'the regression has {cmap.n_variables} and {cmap.n_conditions}')
        where = f"phase '{phase}': " if phase else ''
        unknown_vars = [v for v in final_velocity if v not in variables]
        if unknown_vars:
            raise InputError(f'{where}unknown variable(s) {unknown_vars} in final_velocity; '
                             f'the variables are {variables}')
        if free is not None:
            unknown = [f for f in free if f not in names]
            if unknown:
                raise ConditionError(f'{where}unknown free condition(s) {unknown}; the '
                                     f'conditions are {names}')
        self.mode = mode
        self.keep_velocity = bool(keep_velocity)
        self.n_harmonics = cmap.n_harmonics
        self.n_variables = cmap.n_variables
        self.energy_order = int(energy_order)
        self._condition_names = names
        ends = sorted({variables.index(v) for v in final_velocity})
        #: Variables whose final velocity is kept, by index.
        self.final_velocity: tuple[int, ...] = tuple(ends)
        self._omega = np.pi * np.arange(1, self.n_harmonics + 1, dtype=float)
        self._n_rows = 3 if self.keep_velocity else 2
        self._rows = np.zeros((self._n_rows, self.n_harmonics + 2))
        # Phi(1) = [1, 1, sin(k pi)]: the sines are 0 up to rounding, kept as computed so the
        # correction matches evaluate() at tau = 1 exactly.
        self._rows[1, 0] = 1.0
        self._rows[1, 1] = 1.0
        self._rows[1, 2:] = np.sin(self._omega)
        if self.keep_velocity:
            self._rows[2, 1] = 1.0
        self._end_row = _end_slope_row(self.n_harmonics)
        others = [j for j in range(self.n_variables) if j not in ends]
        # Variables sharing the same rows are solved together.
        self._groups = [(g, e) for g, e in ((others, False), (ends, True)) if g]
        self._cmap = cmap
        self._free: np.ndarray | None = None
        self._f_free: FloatArray | None = None
        self._f_flat: FloatArray = np.zeros((0, 0))
        if mode == 'hyperplane':
            idx = np.arange(cmap.n_conditions) if free is None else np.array(
                [names.index(f) for f in free], dtype=int)
            if idx.size == 0:
                raise ReplanError("replanning mode 'hyperplane' needs at least one free condition")
            self._free = idx
            self._f_free = np.ascontiguousarray(cmap.effective[..., idx])
            # (N + 2, d |free|): one product gives the sensitivity of every row and variable.
            self._f_flat = self._f_free.reshape(self.n_harmonics + 2, -1)

    def _basis_rows(self, tau1: float) -> FloatArray:
        rows = self._rows.copy()
        angle = self._omega * tau1
        rows[0, 0] = 1.0
        rows[0, 1] = tau1
        rows[0, 2:] = np.sin(angle)
        if self.keep_velocity:
            rows[2, 2:] = np.cos(angle) * self._omega
        return rows

    def _per_group(self, rows: FloatArray, rhs: FloatArray, tau1: float,
                   end_rhs: FloatArray | None = None) -> FloatArray:
        """Minimal or smooth Delta P meeting ``rows`` (plus Phi'(1) where kept) per variable.

        ``end_rhs`` (d,): the change of the final slope wanted where it is kept (default 0).
        """
        delta = np.zeros((self.n_harmonics + 2, self.n_variables))
        gram = (derivative_gram(tau1, self.n_harmonics, self.energy_order)
                if self.mode == 'smooth' else None)
        for group, with_end in self._groups:
            a = np.vstack([rows, self._end_row]) if with_end else rows
            b = rhs[:, group]
            if with_end:
                end = (np.zeros((1, len(group))) if end_rhs is None
                       else end_rhs[None, group])
                b = np.vstack([b, end])
            delta[:, group] = _min_norm(a, b) if gram is None else _smooth_solve(a, b, gram)
        return delta

    def correct(self, coefficients: ArrayLike, tau1: float,
                state_deviation: ArrayLike | None = None,
                target_change: ArrayLike | None = None,
                conditions: ArrayLike | None = None) -> ReplanResult:
        """Correct P at tau_1 for a state deviation and/or a target change.

        Parameters
        ----------
        coefficients : array_like, shape (N + 2, d)
            The plan being executed.
        tau1 : float
            Normalised time of the correction, 0 <= tau_1 < 1.
        state_deviation : array_like, shape (d,), optional
            Actual minus planned position at tau_1 [u] (default zero: the new plan starts from
            the planned state, as for a pure target change).
        target_change : array_like, shape (d,), optional
            New end minus planned end [u] (default zero).
        conditions : array_like, shape (q,), optional
            Conditions of the plan, to report the corrected ones.

        Returns
        -------
        ReplanResult

        Raises
        ------
        ReplanError
            On coefficients, a tau_1 or changes of the wrong shape or value.
        ConditionError
            On conditions of the wrong count or not finite.
        """
        p = np.asarray(coefficients, dtype=float)
        n, d = self.n_harmonics, self.n_variables
        if p.shape != (n + 2, d):
            raise ReplanError(f'coefficients must have shape {(n + 2, d)}, got {p.shape}')
        t1 = float(tau1)
        if not (0.0 <= t1 < 1.0):
            raise ReplanError(f'tau_1 must be in [0, 1), got {tau1!r}')
        rhs = np.zeros((self._n_rows, d))
        for row, value, label in ((0, state_deviation, 'state_deviation'),
                                  (1, target_change, 'target_change')):
            if value is None:
                continue
            v = np.asarray(value, dtype=float)
            if v.shape != (d,):
                raise ReplanError(f'{label} must have shape {(d,)}, got {v.shape}')
            if not np.all(np.isfinite(v)):
                raise ReplanError(f'{label} contains NaN or inf')
            rhs[row] = v
        rows = self._basis_rows(t1)
        q_new = (None if conditions is None
                 else self._cmap.check(conditions, self._condition_names))
        miss = 0.0
        if self._f_free is None or self._free is None:
            if self.mode == 'minimal' and not self.final_velocity:
                delta = _min_norm(rows, rhs)
            else:
                delta = self._per_group(rows, rhs, t1)
        else:
            free = self._free
            if self.final_velocity:
                # Rows of every variable (its final-velocity row where kept), stacked.
                sens_rows = []
                rhs_rows = []
                for j in range(d):
                    a = (np.vstack([rows, self._end_row]) if j in self.final_velocity
                         else rows)
                    sens_rows.append(a @ self._f_free[:, j, :])
                    rhs_rows.append(rhs[:, j] if a is rows else np.append(rhs[:, j], 0.0))
                sens = np.vstack(sens_rows)
                target = np.concatenate(rhs_rows)
            else:
                sens = (rows @ self._f_flat).reshape(-1, free.shape[0])
                target = rhs.reshape(-1)
            delta_q = np.linalg.lstsq(sens, target, rcond=None)[0]
            delta = self._f_free @ delta_q
            left = target - sens @ delta_q
            miss = float(np.linalg.norm(left))
            if miss > 0.0 and self.final_velocity:
                delta = delta + self._per_group(rows, rhs - rows @ delta, t1,
                                                -(self._end_row @ delta)[0])
            elif miss > 0.0:
                delta = delta + _min_norm(rows, rhs - rows @ delta)
            if q_new is not None:
                q_new[free] += delta_q
        new_p = p + delta
        if q_new is not None and conditions is not None:
            planned = np.asarray(conditions, dtype=float)
            for j, e in self._cmap.ends.items():
                q_new[e] = planned[e] + rhs[1, j]
        return ReplanResult(new_p, q_new, t1, self.mode, miss)


def samples_from(coefficients: ArrayLike, duration: float, times: ArrayLike,
                 tau1: float) -> tuple[FloatArray, FloatArray, FloatArray, FloatArray]:
    """Evaluate corrected coefficients at the times from tau_1 on only.

    Parameters
    ----------
    coefficients : array_like, shape (N + 2, d)
        The corrected plan.
    duration : float
        T [s].
    times : array_like, shape (k,)
        Sample times [s].
    tau1 : float
        Normalised time of the correction.

    Returns
    -------
    time, positions, velocities, accelerations : ndarray
        Shapes (k1,), (k1, d) x 3 for the k1 times ``t >= tau_1 T``.
    """
    t = np.asarray(times, dtype=float)
    first = int(np.searchsorted(t, float(tau1) * float(duration), side='left'))
    future = t[first:]
    y, v, a = evaluate(coefficients, future / float(duration), duration)
    return future, y, v, a


def splice(trajectory: Trajectory, result: ReplanResult) -> Trajectory:
    """Replace the samples from tau_1 on by those of the corrected coefficients.

    The samples at times before ``tau_1 T`` are copied unchanged (bit for bit).

    Parameters
    ----------
    trajectory : Trajectory
        The plan being executed.
    result : ReplanResult
        A correction of ``trajectory.coefficients``.

    Returns
    -------
    Trajectory
        Same times; positions, velocities and accelerations from tau_1 on from the corrected P.
    """
    t = trajectory.time
    first = int(np.searchsorted(t, result.tau * trajectory.duration, side='left'))
    _, y, v, a = samples_from(result.coefficients, trajectory.duration, t, result.tau)
    conditions = trajectory.conditions if result.conditions is None else result.conditions
    return Trajectory(
        time=t,
        positions=np.concatenate([trajectory.positions[:first], y]),
        velocities=np.concatenate([trajectory.velocities[:first], v]),
        accelerations=np.concatenate([trajectory.accelerations[:first], a]),
        coefficients=result.coefficients,
        conditions=conditions,
        duration=trajectory.duration,
        variable_names=trajectory.variable_names)
