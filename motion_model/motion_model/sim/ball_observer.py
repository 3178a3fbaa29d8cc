"""
A simulated ball tracker: the catch point predicted from noisy observations of the flight.

A real juggling robot does not know the ball's state; a camera sees it, with noise, and the
catch point is predicted from what was seen so far. :class:`BallObserver` does that: each
observation is the true position plus Gaussian noise, and the prediction is the least-squares
ballistic fit (gravity known, so position and velocity at the first observation are the only
unknowns, a linear problem) to every observation of the current flight. Early in the flight the
prediction is off by centimetres and it converges as the ball flies, so the catch target moves
and the trajectory server replans, as the paper's robot does for a moving target.
"""

from __future__ import annotations

import math
from typing import List

from motion_model.sim.errors import ParameterError, StateError
from motion_model.sim.world import ball_state, CatchTarget, GRAVITY, time_to_height
import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ['BallObserver']

FloatArray = NDArray[np.float64]


class BallObserver:
    """
    Noisy observations of one flight of the ball, and the catch point they predict.

    Parameters
    ----------
    noise_m : float
        Standard deviation of the observation noise per axis [m], >= 0; with 0 every
        prediction is exact.
    min_observations : int
        Observations needed before there is a prediction (>= 2: position and velocity).
    seed : int
        Seed of the noise.
    gravity : float
        The ball's acceleration along -z [m/s^2], known to the fit.

    """

    def __init__(self, noise_m: float, min_observations: int = 3, seed: int = 0,
                 gravity: float = GRAVITY) -> None:
        if not (math.isfinite(noise_m) and noise_m >= 0.0):
            raise ParameterError(f'noise_m: expected a standard deviation >= 0 [m], got '
                                 f'{noise_m}')
        if min_observations < 2:
            raise ParameterError(f'min_observations: expected >= 2 (position and velocity), '
                                 f'got {min_observations}')
        if not (math.isfinite(gravity) and gravity > 0.0):
            raise ParameterError(f'gravity: expected > 0 [m/s^2], got {gravity}')
        self.noise_m = float(noise_m)
        self.min_observations = int(min_observations)
        self.gravity = float(gravity)
        self._rng = np.random.default_rng(seed)
        self._times: List[float] = []
        self._points: List[FloatArray] = []
        # The fit of the observations so far: a node asks for the target at every hand pose,
        # several times per new observation.
        self._fit: tuple[float, FloatArray, FloatArray] | None = None

    @property
    def observations(self) -> int:
        """Return how many observations the current flight has."""
        return len(self._times)

    @property
    def last_time(self) -> float | None:
        """Return the time of the flight's last observation [s] (None before the first)."""
        return self._times[-1] if self._times else None

    def reset(self) -> None:
        """Forget the flight (call it at each release)."""
        self._times.clear()
        self._points.clear()
        self._fit = None

    def observe(self, t: float, position: ArrayLike) -> FloatArray:
        """
        Observe the ball at time ``t`` [s], truly at ``position`` [m].

        ``position`` is ``[x, z]`` or ``[x, y, z]``.

        Returns
        -------
        ndarray, shape (2,)
            What was observed: the position plus noise [m].

        Raises
        ------
        StateError
            When ``t`` is not later than the previous observation.

        """
        if self._times and not t > self._times[-1]:
            raise StateError(f'observe: time {t} s is not after the last observation '
                             f'{self._times[-1]} s')
        seen = np.array(position, dtype=float)[[0, -1]]
        if self.noise_m > 0.0:
            seen += self._rng.normal(0.0, self.noise_m, 2)
        self._times.append(float(t))
        self._points.append(seen)
        self._fit = None
        return seen

    def estimate(self) -> tuple[float, FloatArray, FloatArray] | None:
        """
        Fit the flight to the observations.

        Returns
        -------
        tuple or None
            ``(t, position, velocity)`` at the last observation: [s], (2,) [m], (2,) [m/s];
            None before ``min_observations``.

        """
        if len(self._times) < self.min_observations:
            return None
        if self._fit is not None:
            return self._fit
        t = np.asarray(self._times) - self._times[-1]
        points = np.array(self._points)
        # p(t) = p + v t - g t^2 / 2: take the known gravity term off, fit a line per axis.
        points[:, 1] += 0.5 * self.gravity * t * t
        design = np.column_stack([np.ones_like(t), t])
        solution, *_ = np.linalg.lstsq(design, points, rcond=None)
        self._fit = (self._times[-1], solution[0], solution[1])
        return self._fit

    def catch_target(self, height: float) -> CatchTarget | None:
        """
        Where and when the ball, as fitted, crosses ``height`` [m] descending.

        Returns
        -------
        CatchTarget or None
            None before ``min_observations``, or when the fitted flight never descends through
            that height.

        """
        fitted = self.estimate()
        if fitted is None:
            return None
        t, position, velocity = fitted
        delay = time_to_height(position, velocity, height, self.gravity)
        if delay is None:
            return None
        point, _ = ball_state(position, velocity, delay, self.gravity)
        point[1] = height
        return CatchTarget(point=point, time=t + delay)
