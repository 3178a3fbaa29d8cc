"""What a tracker makes of the hand's true positions: white noise and the odd glitch.

Both virtual demonstrators measure their hands through this model: every sample gets white
noise, and now and then (``glitch_rate_hz`` on average) a glitch displaces one to three
consecutive samples by 2.5 to 8 cm in a random direction, as a magnetic tracker does near a
metal object or when a cable is knocked. The draws come from the caller's generator in a fixed
order, so a recording is deterministic from its seed.
"""

from __future__ import annotations

import math
from typing import List, Tuple

from motion_model.sim.errors import ParameterError
import numpy as np
from numpy.typing import NDArray

__all__ = ['GLITCH_SIZE_M', 'GLITCH_SAMPLES', 'TrackerNoise']

FloatArray = NDArray[np.float64]
#: A glitch's displacement [m]: uniform between these.
GLITCH_SIZE_M = (0.025, 0.08)
#: A glitch lasts this many samples: an integer uniform in [low, high).
GLITCH_SAMPLES = (1, 4)


class TrackerNoise:
    """
    Tracker noise and glitches, sample by sample, with state across calls.

    Parameters
    ----------
    noise_m : float
        Standard deviation of the white noise per coordinate [m].
    glitch_rate_hz : float
        Expected glitches per second.
    dt : float
        Sample period [s].
    rng : numpy.random.Generator
        The source of every draw.

    """

    def __init__(self, noise_m: float, glitch_rate_hz: float, dt: float,
                 rng: np.random.Generator) -> None:
        for name, value in (('noise_m', noise_m), ('glitch_rate_hz', glitch_rate_hz)):
            if not (math.isfinite(value) and value >= 0.0):
                raise ParameterError(f'{name}: expected >= 0, got {value}')
        if not (math.isfinite(dt) and dt > 0.0):
            raise ParameterError(f'dt: expected > 0 s, got {dt}')
        self.noise_m = float(noise_m)
        self.glitch_probability = float(glitch_rate_hz) * float(dt)
        self.rng = rng
        self._left = 0
        self._offset: FloatArray = np.zeros(0)

    def measure(self, clean: FloatArray) -> Tuple[FloatArray, List[bool]]:
        """
        Measure consecutive true positions.

        Parameters
        ----------
        clean : ndarray, shape (k, d)
            True positions [m], in time order, continuing the previous call's.

        Returns
        -------
        measured : ndarray, shape (k, d)
            With noise and glitches [m].
        glitched : list of bool
            Whether a glitch displaced each sample.

        """
        rng = self.rng
        noisy = clean + rng.normal(0.0, self.noise_m, clean.shape)
        dims = clean.shape[1]
        glitched: List[bool] = []
        for row in range(clean.shape[0]):
            if self._left == 0 and rng.random() < self.glitch_probability:
                self._left = int(rng.integers(*GLITCH_SAMPLES))
                if dims == 2:
                    angle = rng.uniform(0.0, 2.0 * math.pi)
                    direction = np.array([math.cos(angle), math.sin(angle)])
                else:
                    raw = np.asarray(rng.normal(0.0, 1.0, (dims,)), dtype=float)
                    direction = raw / float(np.linalg.norm(raw))
                self._offset = float(rng.uniform(*GLITCH_SIZE_M)) * direction
            if self._left > 0:
                noisy[row] = noisy[row] + self._offset
                self._left -= 1
                glitched.append(True)
            else:
                glitched.append(False)
        return noisy, glitched
