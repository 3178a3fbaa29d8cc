"""Causal estimate of position, velocity and acceleration from a noisy, sampled position.

The estimator is a causal Savitzky-Golay filter on the samples' own time stamps: at each new
sample, a polynomial of order 2 or 3 is fitted by least squares to the samples of the last
``window_s`` seconds and evaluated (with its first two derivatives) at the newest sample. It
uses no future sample, so online and offline estimates are the same numbers, and it tolerates
jitter and dropped samples because it fits on the actual times.

Lag and noise (order 2, ``window_s`` 0.05 s, the juggling task's settings; at 240 Hz that is
13 samples): the fit is exact for a constant acceleration, so velocity has no lag while the
acceleration is steady, and the acceleration is a smoothed copy of the true one, delayed by
half a window: 25 ms on a ramp of acceleration; a step of acceleration is half-way after 7
samples (29 ms) and complete after the window, without overshoot. With 0.5 mm of white tracker
noise the estimates keep about 0.033 m/s (velocity) and 1.3 m/s^2 (acceleration) of noise
(standard deviations), far below what the juggling criteria look for (a velocity sign change
after 0.1-0.3 m/s, an acceleration below -12 m/s^2). During a fast change of acceleration (the
toss's stop) the velocity estimate runs ahead of the true one, by a few tenths of a m/s at the
release. Order 3 removes the acceleration's delay on ramps but overshoots a step by about 60 %
and needs a longer window for the same noise.

The fit also gives the velocity at the middle sample of its window, half a window back: there
the estimate is symmetric (for order 2, the slope of a straight-line fit: a positively
weighted average of the velocity over the window), so it has no overshoot when the hand stops
and about a third of the newest sample's noise (0.009 m/s per coordinate with the settings
above). The newest sample's estimate, by contrast, overshoots after a sharp stop (after a
minimum-jerk reach of 0.35 m in 0.5 s by some 0.06 m/s with a 100 ms window), which a speed
threshold would take for motion. The speed criteria use the middle sample's estimate, known
half a window late.

A sample farther than ``outlier_gate_m`` (plus ``max_acceleration`` dt^2 / 2, dt the time
since the last sample used: what a hand can deviate from the prediction) from the prediction of
the previous fit (a tracker glitch) is left out of the fit and the prediction stands in for it;
``max_rejected`` consecutive rejections mean the jump is real (the sensor moved, a tracker
re-alignment), and the filter restarts from the new samples.
"""

from __future__ import annotations

import math
from typing import List, NamedTuple, Tuple

from motion_model.core.segmentation.errors import SampleError
from motion_model.core.segmentation.spec import FilterSpec
import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ['KinematicEstimate', 'CausalDifferentiator']

FloatArray = NDArray[np.float64]
# Slack on time comparisons [s]: far below any sample period, far above rounding.
_TIME_EPS = 1e-9
# Relative times equal to this tolerance reuse the cached least-squares operator.
_CACHE_TOL = 1e-7
# A window is usable once it spans this fraction of window_s (a dropout may thin it).
_READY_SPAN = 0.8


class KinematicEstimate(NamedTuple):
    """
    The filter's state at one sample.

    Attributes
    ----------
    time : float
        Sample time [s].
    position : ndarray, shape (3,)
        Smoothed position [m].
    velocity : ndarray, shape (3,)
        [m/s].
    acceleration : ndarray, shape (3,)
        [m/s^2].
    ready : bool
        The window is full enough for the estimate to be trusted (criteria that use it wait
        for this).
    rejected : bool
        This sample was gated as an outlier; the estimate is the previous fit's prediction.
    centre_time : float or None
        Time of the fitted window's middle sample [s] (None before the first fit, or from a
        differentiator made without ``centre``): half a window back on a uniform stream; a
        gated sample repeats the previous fit's.
    centre_velocity : ndarray, shape (3,) or None
        The fit's velocity there [m/s]: symmetric, no overshoot at a stop, less noise.

    """

    time: float
    position: FloatArray
    velocity: FloatArray
    acceleration: FloatArray
    ready: bool
    rejected: bool
    centre_time: float | None = None
    centre_velocity: FloatArray | None = None


def check_position(position: ArrayLike, name: str = 'position') -> FloatArray:
    """Return ``position`` as a finite float array of shape (3,), or raise :class:`SampleError`."""
    array = np.asarray(position, dtype=float)
    if array.shape != (3,):
        raise SampleError(f'{name}: expected an [x, y, z] array of shape (3,) [m], '
                          f'got shape {array.shape}')
    x, y, z = array.tolist()
    if not (math.isfinite(x) and math.isfinite(y) and math.isfinite(z)):
        raise SampleError(f'{name}: expected finite values [m], got {[x, y, z]}')
    return array


class CausalDifferentiator:
    """
    Causal local-polynomial estimator of position, velocity and acceleration (3-D).

    Parameters
    ----------
    spec : FilterSpec
        Order, window, outlier gate.
    centre : bool
        Also estimate the velocity at the window's middle sample (``centre_time``,
        ``centre_velocity`` of the estimates; None without), for the speed criteria.

    """

    def __init__(self, spec: FilterSpec, centre: bool = False) -> None:
        self.spec = spec
        self.centre = centre
        self._times: List[float] = []
        self._positions: List[FloatArray] = []
        self._coefficients: FloatArray | None = None   # (order + 1, 3), scaled time
        self._reference_time = 0.0
        self._centre: Tuple[float | None, FloatArray | None] = (None, None)
        self._fit_ready = False
        self._rejected = 0
        # The last window's scaled times, its order and (once they repeat) its operator.
        self._cache: Tuple[List[float], int, FloatArray | None] = ([], -1, None)
        self._last_time: float | None = None

    def reset(self) -> None:
        """Forget every sample."""
        self._times.clear()
        self._positions.clear()
        self._coefficients = None
        self._fit_ready = False
        self._rejected = 0
        self._last_time = None
        self._centre = (None, None)

    def update(self, t: float, position: ArrayLike) -> KinematicEstimate:
        """
        Add a sample and return the estimate at its time.

        Parameters
        ----------
        t : float
            Sample time [s], strictly increasing.
        position : array_like, shape (3,)
            Measured position [m].

        Returns
        -------
        KinematicEstimate

        Raises
        ------
        SampleError
            ``t`` is not finite or not after the previous sample, or ``position`` is not a
            finite (3,) array.

        """
        t = float(t)
        if not math.isfinite(t):
            raise SampleError(f'time: expected a finite time [s], got {t}')
        if self._last_time is not None and t <= self._last_time:
            raise SampleError(f'time: samples must come in increasing time; got {t!r} s after '
                              f'{self._last_time!r} s')
        sample = check_position(position)
        self._last_time = t
        gate = self.spec.outlier_gate_m
        # Only a fit over a full window predicts well enough to judge a sample by.
        if gate is not None and self._coefficients is not None and self._fit_ready:
            u = (t - self._reference_time) / self.spec.window_s
            predicted = self._coefficients[-1]
            for coefficient in self._coefficients[-2::-1]:
                predicted = predicted * u + coefficient
            offset = sample - predicted
            # The prediction may drift by a_max dt^2 / 2 from a hand that changes its
            # acceleration, the more so the longer samples have been gated.
            age = t - self._reference_time
            allowance = 0.5 * self.spec.max_acceleration * age * age
            if math.sqrt(float(offset @ offset)) > gate + allowance:
                self._rejected += 1
                if self._rejected <= self.spec.max_rejected:
                    position_est, velocity, acceleration = self._evaluate(t)
                    return KinematicEstimate(t, position_est, velocity, acceleration,
                                             self._ready(t), True, *self._centre)
                # The jump persisted: it is where the sensor is now.
                self._times.clear()
                self._positions.clear()
                self._coefficients = None
                self._fit_ready = False
        self._rejected = 0
        self._times.append(t)
        self._positions.append(sample)
        oldest = t - self.spec.window_s - _TIME_EPS
        if self._times[0] < oldest:
            keep = next(i for i, ti in enumerate(self._times) if ti >= oldest)
            del self._times[:keep]
            del self._positions[:keep]
        coefficients = self._fit(t)
        # At the newest sample (scaled time 0) the derivatives are the low coefficients.
        window = self.spec.window_s
        if self.centre:
            middle = self._times[(len(self._times) - 1) // 2]
            u = (middle - t) / window
            # d/dt of sum_k c_k u^k at the middle sample, in one product (it runs per sample).
            weights = np.array([k * u ** (k - 1) / window
                                for k in range(1, len(coefficients))])
            self._centre = (middle, weights @ coefficients[1:])
        return KinematicEstimate(t, coefficients[0].copy(), coefficients[1] / window,
                                 2.0 * coefficients[2] / (window * window), self._ready(t),
                                 False, *self._centre)

    # -- internals --------------------------------------------------------------------------
    def _ready(self, t: float) -> bool:
        return (len(self._times) >= self.spec.order + 2
                and t - self._times[0] >= _READY_SPAN * self.spec.window_s - _TIME_EPS)

    def _fit(self, t: float) -> FloatArray:
        """Fit the polynomial to the window, in time scaled to [-1, 0] for conditioning."""
        window = self.spec.window_s
        u = [(ti - t) / window for ti in self._times]
        order = min(self.spec.order, len(u) - 1)
        cached_u, cached_order, operator = self._cache
        coefficients = np.zeros((self.spec.order + 1, 3))
        if (cached_order == order and len(cached_u) == len(u)
                and all(abs(a - b) <= _CACHE_TOL for a, b in zip(cached_u, u))):
            # Uniformly sampled streams repeat the same relative times: the least-squares
            # operator pinv(V), computed once they do, serves every later window.
            if operator is None:
                operator = np.asarray(np.linalg.pinv(
                    np.vander(np.array(cached_u), order + 1, increasing=True)), dtype=float)
                self._cache = (cached_u, order, operator)
            coefficients[:order + 1] = operator @ np.array(self._positions)
        else:
            # Times that jitter (a stream stamped by a timer) never repeat: the least-squares
            # fit itself, without forming pinv(V) (the same minimum-norm solution and
            # singular-value cutoff, in a third of the time).
            vandermonde = np.vander(np.array(u), order + 1, increasing=True)
            coefficients[:order + 1] = np.linalg.lstsq(
                vandermonde, np.array(self._positions), rcond=None)[0]
            self._cache = (u, order, None)
        self._coefficients = coefficients
        self._reference_time = t
        self._fit_ready = self._ready(t)
        return coefficients

    def _evaluate(self, t: float) -> Tuple[FloatArray, FloatArray, FloatArray]:
        """Position, velocity and acceleration of the current fit at time ``t``."""
        coefficients = self._coefficients
        if coefficients is None:
            raise SampleError('internal: no fit to evaluate')
        window = self.spec.window_s
        u = (t - self._reference_time) / window
        # Horner's scheme for the polynomial and its first two derivatives.
        position = coefficients[-1].copy()
        velocity = np.zeros(3)
        acceleration = np.zeros(3)
        for coefficient in coefficients[-2::-1]:
            acceleration = acceleration * u + 2.0 * velocity
            velocity = velocity * u + position
            position = position * u + coefficient
        return position, velocity / window, acceleration / (window * window)
