"""The affine map from conditions to coefficients, with the exact start and end rows (eq. 7).

``P = F [Q; 1]``, except that for a variable v with conditions ``start.v`` / ``end.v`` the rows
``P[0, v] = start.v`` and ``P[1, v] = end.v - P[0, v]`` are set exactly.  Those rows are affine in
Q too, so the whole generation is one matrix (:attr:`CoefficientMap.matrix`), which the
constraint and the replanning corrections differentiate; :meth:`CoefficientMap.coefficients`
then sets the exact rows by assignment so they hold bit for bit.
"""

import math
from typing import Mapping, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import ConditionError, InputError

__all__ = ['CoefficientMap', 'boundary_columns']

FloatArray = NDArray[np.float64]


def boundary_columns(variable_names: Sequence[str],
                     condition_names: Sequence[str]) -> tuple[dict[int, int], dict[int, int]]:
    """Find the ``start.<var>`` and ``end.<var>`` conditions of each variable.

    Parameters
    ----------
    variable_names : sequence of str, length d
        Names of the variables.
    condition_names : sequence of str, length q
        Names of the conditions.

    Returns
    -------
    starts, ends : dict of int to int
        Variable index -> condition index, for the variables that have such a condition.
    """
    where = {name: k for k, name in enumerate(condition_names)}
    starts = {j: where['start.' + v] for j, v in enumerate(variable_names)
              if 'start.' + v in where}
    ends = {j: where['end.' + v] for j, v in enumerate(variable_names) if 'end.' + v in where}
    return starts, ends


class CoefficientMap:
    """P(Q) for one phase: the regression F with the exact boundary rows.

    Parameters
    ----------
    regression : array_like, shape (N + 2, d, q + 1)
        F; ``regression[i, j]`` maps ``[Q; 1]`` to coefficient i of variable j.
    starts, ends : mapping of int to int
        Variable index -> index of its ``start.`` / ``end.`` condition.
    """

    def __init__(self, regression: ArrayLike, starts: Mapping[int, int],
                 ends: Mapping[int, int]) -> None:
        f = np.array(regression, dtype=float)
        if f.ndim != 3 or f.shape[0] < 2:
            raise InputError(f'regression must have shape (N + 2, d, q + 1), got {f.shape}')
        self.regression: FloatArray = f
        self.n_harmonics: int = f.shape[0] - 2
        self.n_variables: int = f.shape[1]
        self.n_conditions: int = f.shape[2] - 1
        self.starts = dict(starts)
        self.ends = dict(ends)
        eff = f.copy()
        for j, s in self.starts.items():
            eff[0, j] = 0.0
            eff[0, j, s] = 1.0
        for j, e in self.ends.items():
            row = -eff[0, j]
            row[e] += 1.0
            eff[1, j] = row
        eff.setflags(write=False)
        #: The effective map, shape (N + 2, d, q + 1).
        self.effective: FloatArray = eff
        #: The effective map flattened to (K, q + 1), K = (N + 2) d, row ``i * d + j``.
        self.matrix: FloatArray = eff.reshape(-1, f.shape[2])
        # F split into contiguous slopes (K, q) and intercepts (K,) for the matrix-vector
        # product of coefficients(), and the exact rows as indices into the flat P (row
        # i * d + j): P[0, j] <- Q[s], then P[1, j] <- Q[e] - P[0, j].
        flat = f.reshape(-1, f.shape[2])
        self._slopes = np.ascontiguousarray(flat[:, :-1])
        self._intercepts = np.ascontiguousarray(flat[:, -1])
        d = self.n_variables
        self._start_rows = np.array(list(self.starts), dtype=np.intp)
        self._start_conds = np.array(list(self.starts.values()), dtype=np.intp)
        self._end_rows = np.array([d + j for j in self.ends], dtype=np.intp)
        self._end_conds = np.array(list(self.ends.values()), dtype=np.intp)
        self._end_start_rows = np.array(list(self.ends), dtype=np.intp)

    def check(self, conditions: ArrayLike, names: Sequence[str] = ()) -> FloatArray:
        """Validate one row of conditions and return it as a new float array of shape (q,)."""
        q = np.array(conditions, dtype=float)
        if q.ndim != 1 or q.shape[0] != self.n_conditions:
            listed = f' ({", ".join(names)})' if names else ''
            raise ConditionError(
                f'expected {self.n_conditions} condition values{listed}, got shape {q.shape}')
        # A few values: a Python pass over them is cheaper than two numpy calls.
        if not all(map(math.isfinite, q.tolist())):
            k = int(np.flatnonzero(~np.isfinite(q))[0])
            label = f"'{names[k]}'" if names else str(k)
            raise ConditionError(f'condition {label} is NaN or inf')
        return q

    def coefficients(self, conditions: FloatArray) -> FloatArray:
        """Coefficients P for a validated row of conditions.

        Parameters
        ----------
        conditions : ndarray, shape (q,)
            Conditions Q, already checked.

        Returns
        -------
        ndarray, shape (N + 2, d)
        """
        p = self._slopes @ conditions
        p += self._intercepts
        if self._start_rows.size:
            p[self._start_rows] = conditions[self._start_conds]
        if self._end_rows.size:
            p[self._end_rows] = conditions[self._end_conds] - p[self._end_start_rows]
        return p.reshape(self.n_harmonics + 2, self.n_variables)
