"""
The shape distance: how human the robot's movement looks, phase by phase.

ROS-free. For one executed phase (the hand's path from the phase's start to its end, resampled
on the uniform tau grid of M points), the **shape distance** is the mean point distance [m] to
the *mean demonstration of that phase shifted linearly to the same start and end*: the mean
over the demonstrations of their residual ``D_i(tau) = y_i(tau) - (y_i(0) + tau (y_i(1) -
y_i(0)))``, added to the straight line from the executed start to the executed end. It is the
baseline of the LASA benchmark used as a reference shape: 0 when the robot moves exactly like
the average performer would between the same two points, growing with any difference in path
shape or speed profile (both curves are compared at equal normalised time). Everything is in
the x-z plane (``[x, z]`` pairs).

One definition serves the robot and the demonstrations: a phase is measured as its executing
end criterion cuts it. A phase that ends by ``position_reached`` ends on the robot once the hand
is within the radius of the phase's end point, so its demonstrations are cut the same way
(:func:`cut_at_end`) before they are averaged into the template and before their own distance
to it (:attr:`ShapeTemplate.own_distances`, the figure the robot is compared with) is taken;
otherwise the slow last centimetre the robot never executes would count as a difference in
shape.
"""

from __future__ import annotations

import math
from typing import Sequence, Tuple

from motion_model.core.basis import DEFAULT_SAMPLES, tau_grid
from motion_model.demo.run_log import AnalysisError, FloatArray
import numpy as np
from numpy.typing import ArrayLike

__all__ = ['Demonstration', 'cut_at_end', 'ShapeTemplate']

#: One demonstration: times (m,) [s] and positions ``[x, z]`` (m, 2) [m].
Demonstration = Tuple[ArrayLike, ArrayLike]


def _demonstration(times: ArrayLike, positions: ArrayLike,
                   name: str) -> Tuple[FloatArray, FloatArray]:
    """Return a path as increasing times (m,) and ``[x, z]`` points (m, 2), m >= 3."""
    t = np.asarray(times, dtype=float).reshape(-1)
    y = np.asarray(positions, dtype=float)
    if y.ndim != 2 or y.shape[0] != t.size or y.shape[1] != 2:
        raise AnalysisError(f'{name}: expected times (m,) and [x, z] positions (m, 2), got '
                            f'{t.shape} and {y.shape}')
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(y))):
        raise AnalysisError(f'{name}: times and positions must be finite')
    # Repeated stamps (a pose published twice) carry no new information.
    keep = np.concatenate([[True], np.diff(t) > 0.0])
    t, y = t[keep], y[keep]
    if t.size < 3 or np.any(np.diff(t) <= 0.0):
        raise AnalysisError(f'{name}: expected at least 3 samples at increasing times, got '
                            f'{t.size}')
    return t, y


def cut_at_end(times: ArrayLike, positions: ArrayLike,
               radius: float) -> Tuple[FloatArray, FloatArray]:
    """
    Cut a path where it first comes within ``radius`` of its last point.

    What a ``position_reached`` end criterion of that radius does to a phase on the robot
    (there the end point is the plan's, which the hand reaches).

    Parameters
    ----------
    times : array_like, shape (m,)
        Sample times [s].
    positions : array_like, shape (m, 2)
        ``[x, z]`` [m].
    radius : float
        [m], >= 0.

    Returns
    -------
    times : ndarray, shape (k,)
    positions : ndarray, shape (k, 2)
        The samples up to and including the first one within ``radius`` (k >= 1).

    """
    t = np.asarray(times, dtype=float).reshape(-1)
    y = np.asarray(positions, dtype=float)
    if not (math.isfinite(radius) and radius >= 0.0):
        raise AnalysisError(f'cut_at_end: radius must be a finite number >= 0 m, got {radius!r}')
    if y.ndim != 2 or y.shape[0] != t.size or t.size == 0:
        raise AnalysisError(f'cut_at_end: expected times (m,) and positions (m, 2), m >= 1, '
                            f'got {t.shape} and {y.shape}')
    within = np.linalg.norm(y - y[-1], axis=1) <= radius
    last = int(np.argmax(within))
    return t[:last + 1], y[:last + 1]


def _on_tau_grid(times: FloatArray, positions: FloatArray, n_samples: int) -> FloatArray:
    """Resample a path linearly at equal normalised times; return (M, 2)."""
    tau = (times - times[0]) / (times[-1] - times[0])
    grid = tau_grid(n_samples)
    return np.column_stack([np.interp(grid, tau, positions[:, j]) for j in range(2)])


class ShapeTemplate:
    """
    The mean shape of a phase's demonstrations, to be shifted to any start and end.

    Parameters
    ----------
    phase : str
        Phase name.
    residual : array_like, shape (M, 2)
        Mean residual ``D(tau)`` [m] on the uniform tau grid of M points: the mean of the
        demonstrations minus their straight start-to-end lines (zero at both ends).
    own_distances : sequence of float
        The shape distance of each demonstration it was averaged from [m] (empty when built
        from a residual).
    end_radius : float, optional
        The radius [m] its demonstrations were cut at (:func:`cut_at_end`), or None.

    """

    def __init__(self, phase: str, residual: ArrayLike, own_distances: Sequence[float] = (),
                 end_radius: float | None = None) -> None:
        self.phase = phase
        self.own_distances = tuple(float(d) for d in own_distances)
        self.end_radius = end_radius
        self.residual = np.asarray(residual, dtype=float)
        if self.residual.ndim != 2 or self.residual.shape[1] != 2 or \
                self.residual.shape[0] < 3:
            raise AnalysisError(f"phase '{phase}': residual must have shape (M >= 3, 2), got "
                                f'{self.residual.shape}')
        self.tau = tau_grid(self.residual.shape[0])

    @classmethod
    def from_demonstrations(cls, phase: str, demonstrations: Sequence[Demonstration],
                            n_samples: int = DEFAULT_SAMPLES,
                            end_radius: float | None = None) -> 'ShapeTemplate':
        """
        Average the demonstrations of a phase.

        Parameters
        ----------
        phase : str
            Phase name.
        demonstrations : sequence of (times (m_i,) [s], positions (m_i, 2) [m])
            The demonstrations (``[x, z]`` paths), each of >= 3 samples.
        n_samples : int
            M, the points of the tau grid.
        end_radius : float, optional
            The radius [m] of the phase's ``position_reached`` end criterion: each
            demonstration is cut there first (:func:`cut_at_end`), as the robot's phase is.

        Returns
        -------
        ShapeTemplate
            With the distance of each (cut) demonstration to it in ``own_distances``.

        """
        if not demonstrations:
            raise AnalysisError(f"phase '{phase}': no demonstrations to average")
        tau = tau_grid(n_samples)[:, None]
        residuals = []
        grids = []
        for i, (t, y) in enumerate(demonstrations):
            where = f"phase '{phase}' demonstration {i}"
            tt, yy = _demonstration(t, y, where)
            if end_radius is not None:
                tt, yy = _demonstration(*cut_at_end(tt, yy, end_radius),
                                        f'{where} cut {end_radius} m before its end')
            grid = _on_tau_grid(tt, yy, n_samples)
            grids.append(grid)
            residuals.append(grid - (grid[0] + tau * (grid[-1] - grid[0])))
        template = cls(phase, np.mean(residuals, axis=0), end_radius=end_radius)
        template.own_distances = tuple(template._grid_distance(g) for g in grids)
        return template

    def expected(self, start: ArrayLike, end: ArrayLike) -> FloatArray:
        """
        Return the mean demonstration shifted to ``start`` and ``end`` [m], shape (M, 2).

        Parameters
        ----------
        start, end : array_like, shape (2,)
            ``[x, z]`` [m].

        """
        p0 = np.asarray(start, dtype=float).reshape(2)
        p1 = np.asarray(end, dtype=float).reshape(2)
        return p0 + self.tau[:, None] * (p1 - p0) + self.residual

    def distance(self, times: ArrayLike, positions: ArrayLike) -> float:
        """
        Shape distance of an executed phase [m] (see the module docstring).

        Parameters
        ----------
        times : array_like, shape (m,)
            Sample times of the executed phase [s], m >= 3.
        positions : array_like, shape (m, 2)
            Hand positions ``[x, z]`` [m].

        Returns
        -------
        float
            Mean over the tau grid of the point distance to :meth:`expected` [m].

        """
        t, y = _demonstration(times, positions, f"phase '{self.phase}' executed path")
        return self._grid_distance(_on_tau_grid(t, y, self.residual.shape[0]))

    def _grid_distance(self, grid: FloatArray) -> float:
        reference = self.expected(grid[0], grid[-1])
        return float(np.mean(np.linalg.norm(grid - reference, axis=1)))
