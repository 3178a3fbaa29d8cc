"""Smooth human-like movements: the generalised minimum-jerk quintic and its style bumps.

A :class:`Movement` goes from one state (position, velocity, acceleration) to another in a
given time along the quintic in normalised time that meets both states, so a chain of them, or
a sum of rest-to-rest ones, is continuous up to acceleration. Style is added as bumps
``s^a (1 - s)^b`` that vanish with their first two derivatives at both ends: a skew along the
displacement (an asymmetric speed profile) and a lateral curvature (a curved path). Both
virtual demonstrators (juggling, :mod:`motion_model.sim.demonstrator`, and reaching,
:mod:`motion_model.sim.reaching`) build their hands from these.
"""

from __future__ import annotations

from typing import List, NamedTuple, Sequence, Tuple

from motion_model.sim.errors import StateError
import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ['State', 'state', 'bump', 'arc', 'minimum_jerk', 'Movement']

FloatArray = NDArray[np.float64]
# The quintic's boundary conditions in s: p, p', p'' at s = 0 and s = 1.
_S_MATRIX = np.array([[1, 0, 0, 0, 0, 0], [0, 1, 0, 0, 0, 0], [0, 0, 2, 0, 0, 0],
                      [1, 1, 1, 1, 1, 1], [0, 1, 2, 3, 4, 5], [0, 0, 2, 6, 12, 20]],
                     dtype=float)


class State(NamedTuple):
    """Position, velocity and acceleration of the hand, each (d,) [m, m/s, m/s^2]."""

    p: FloatArray
    v: FloatArray
    a: FloatArray


def state(p: ArrayLike, v: ArrayLike | None = None,
          a: ArrayLike | None = None) -> State:
    """Return a :class:`State`; a missing velocity or acceleration is zero."""
    position = np.array(p, dtype=float)
    zero = np.zeros_like(position)
    return State(position, zero.copy() if v is None else np.array(v, dtype=float),
                 zero.copy() if a is None else np.array(a, dtype=float))


def bump(a: int, b: int) -> np.polynomial.Polynomial:
    """Return ``s^a (1 - s)^b`` scaled to a peak of 1 (zero to 2nd order at both ends)."""
    poly = np.polynomial.Polynomial([0.0] * a + [1.0]) * np.polynomial.Polynomial([1.0, -1.0]) ** b
    peak = a / (a + b)
    return poly / float(poly(peak))


def arc() -> np.polynomial.Polynomial:
    """Return ``4 P(s) (1 - P(s))``, P the minimum-jerk progress: a bow that makes a path an arc.

    Added across a minimum-jerk movement, the offset from the straight line is a parabola in
    the distance covered (a bump in s would rise faster than the progress and hook the path's
    ends); it peaks at 1 mid-way and vanishes with its first two derivatives at both ends.
    """
    progress = np.polynomial.Polynomial([0.0, 0.0, 0.0, 10.0, -15.0, 6.0])
    return 4.0 * progress * (1.0 - progress)


def minimum_jerk(s: ArrayLike) -> FloatArray:
    """Return the minimum-jerk progress ``10 s^3 - 15 s^4 + 6 s^5`` (0 to 1 over s in [0, 1])."""
    u = np.clip(np.asarray(s, dtype=float), 0.0, 1.0)
    return np.asarray(u ** 3 * (10.0 - 15.0 * u + 6.0 * u * u), dtype=float)


class Movement:
    """
    One smooth movement of duration T from state ``start`` to state ``end``, in d dimensions.

    The quintic in s = (t - t0) / T meeting both states, plus bumps that vanish with their
    first two derivatives at both ends: the skew (along the displacement), the lateral
    curvature (across it, in the plane: d = 2 only) and any extra bump with its amplitude
    vector (e.g. giving way under the ball, or a 3-D path's bow).

    Parameters
    ----------
    t0 : float
        Start time [s].
    duration : float
        T [s], > 0.
    start, end : State
        The boundary states, each (d,).
    skew : float
        Skew of the speed profile: the progress along the displacement becomes minimum-jerk
        plus ``skew s^3 (1 - s)^3`` (monotonic for ``|skew| < 10``; negative: the peak late).
    curvature : float
        Lateral bump across the displacement [m] (d = 2: towards its left-hand normal).
    extra : sequence of (Polynomial, array_like (d,))
        Further bumps in s with their amplitudes.

    """

    def __init__(self, t0: float, duration: float, start: State, end: State,
                 skew: float = 0.0, curvature: float = 0.0,
                 extra: Sequence[Tuple[np.polynomial.Polynomial, ArrayLike]] = ()) -> None:
        if not duration > 0.0:
            raise StateError(f'movement: duration must be > 0 s, got {duration}')
        dims = start.p.shape[0]
        if curvature != 0.0 and dims != 2:
            raise StateError(f'movement: a scalar curvature needs a plane (d = 2), got d = '
                             f'{dims}; give the bump as an extra amplitude vector')
        self.t0 = t0
        self.duration = duration
        self.t1 = t0 + duration
        T = duration
        displacement = end.p - start.p
        distance = float(np.linalg.norm(displacement))
        normal = (np.array([-displacement[1], displacement[0]]) / distance
                  if distance > 0.0 and dims == 2 else np.zeros(dims))
        skew_bump = bump(3, 3)
        self._polys: List[np.polynomial.Polynomial] = []
        for axis in range(dims):
            rhs = np.array([start.p[axis], start.v[axis] * T, start.a[axis] * T * T,
                            end.p[axis], end.v[axis] * T, end.a[axis] * T * T])
            poly = np.polynomial.Polynomial(np.linalg.solve(_S_MATRIX, rhs))
            # s^3 (1 - s)^3 peaks at 1/64: the progress along the displacement becomes
            # minimum-jerk + skew s^3 (1 - s)^3, monotonic for |skew| < 10.
            poly = poly + skew_bump * (skew * displacement[axis] / 64.0)
            poly = poly + skew_bump * (curvature * normal[axis])
            for shape, amplitude in extra:
                poly = poly + shape * float(np.asarray(amplitude)[axis])
            self._polys.append(poly)
        self._d1 = [p.deriv(1) for p in self._polys]
        self._d2 = [p.deriv(2) for p in self._polys]

    def evaluate(self, t: FloatArray) -> Tuple[FloatArray, FloatArray, FloatArray]:
        """Positions, velocities, accelerations at times ``t`` (k,): each (k, d)."""
        s = (t - self.t0) / self.duration
        T = self.duration
        p = np.stack([poly(s) for poly in self._polys], axis=-1)
        v = np.stack([poly(s) for poly in self._d1], axis=-1) / T
        a = np.stack([poly(s) for poly in self._d2], axis=-1) / (T * T)
        return p, v, a

    def evaluate_held(self, t: FloatArray) -> Tuple[FloatArray, FloatArray, FloatArray]:
        """As :meth:`evaluate`, holding the start state before t0 and the end state after t1.

        For a rest-to-rest movement (zero velocity and acceleration at both ends) the result
        is continuous up to acceleration everywhere, so such movements can be summed.
        """
        return self.evaluate(np.clip(t, self.t0, self.t1))

    def state_at(self, t: float) -> State:
        """Return the state at time ``t``."""
        p, v, a = self.evaluate(np.array([t]))
        return State(p[0], v[0], a[0])
