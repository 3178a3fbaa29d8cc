"""The generated trajectory: samples of positions, velocities and accelerations of a phase."""

from dataclasses import dataclass
import math

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import DurationError, InputError

__all__ = ['Trajectory', 'sample_times']

FloatArray = NDArray[np.float64]


def sample_times(duration: float, rate_hz: float) -> FloatArray:
    """Sample times ``0, 1/rate, 2/rate, ...`` up to and including the duration.

    The last sample is at exactly ``duration`` (appended when the duration is not a whole number
    of periods) so a trajectory always ends on its target.

    Parameters
    ----------
    duration : float
        T [s], > 0.
    rate_hz : float
        Sample rate [Hz], > 0.

    Returns
    -------
    ndarray, shape (k,)
        Strictly increasing times from 0 to T [s].
    """
    t_s = float(duration)
    rate = float(rate_hz)
    if not math.isfinite(t_s) or t_s <= 0.0:
        raise DurationError(f'duration must be a finite number > 0 s, got {duration!r}')
    if not math.isfinite(rate) or rate <= 0.0:
        raise InputError(f'rate_hz must be a finite number > 0 Hz, got {rate_hz!r}')
    count = int(np.floor(t_s * rate + 1e-9))
    if count > 10_000_000:
        raise InputError(f'{count} samples requested ({t_s} s at {rate} Hz); at most 1e7')
    times = np.arange(count + 1) / rate
    # A last sample within a nanosecond of T is moved onto T rather than followed by another.
    if t_s - times[-1] > 1e-9:
        times = np.append(times, t_s)
    else:
        times[-1] = t_s
    return times


_ARRAY_FIELDS = ('time', 'positions', 'velocities', 'accelerations', 'coefficients',
                 'conditions')


def _readonly(a: ArrayLike) -> FloatArray:
    out = np.array(a, dtype=float)
    out.setflags(write=False)
    return out


@dataclass(frozen=True)
class Trajectory:
    """A sampled trajectory of one phase (arrays are read-only).

    Attributes
    ----------
    time : ndarray, shape (k,)
        Time since the phase's start [s].
    positions, velocities, accelerations : ndarray, shape (k, d)
        [u], [u/s], [u/s^2], one column per variable.
    coefficients : ndarray, shape (N + 2, d)
        P the samples were generated from (for a spliced trajectory: the current P).
    conditions : ndarray, shape (q,)
        Conditions Q of P.
    duration : float
        T [s].
    variable_names : tuple of str, length d
    positions_std : ndarray, shape (k, d), or None
        Pointwise standard deviation of the positions under the model's predictive
        distribution [u] (``PhaseModel.generate(..., with_std=True)``); None when not asked.
    """

    time: FloatArray
    positions: FloatArray
    velocities: FloatArray
    accelerations: FloatArray
    coefficients: FloatArray
    conditions: FloatArray
    duration: float
    variable_names: tuple[str, ...] = ()
    positions_std: FloatArray | None = None

    def __post_init__(self) -> None:
        """Freeze the arrays so a trajectory handed out cannot be changed by its receiver."""
        for name in _ARRAY_FIELDS:
            object.__setattr__(self, name, _readonly(getattr(self, name)))
        if self.positions_std is not None:
            std = _readonly(self.positions_std)
            if std.shape != self.positions.shape:
                raise InputError(f'positions_std of shape {std.shape} for positions of shape '
                                 f'{self.positions.shape}')
            object.__setattr__(self, 'positions_std', std)

    @classmethod
    def adopt(cls, time: FloatArray, positions: FloatArray, velocities: FloatArray,
              accelerations: FloatArray, coefficients: FloatArray, conditions: FloatArray,
              duration: float, variable_names: tuple[str, ...] = ()) -> 'Trajectory':
        """Make a trajectory of float64 arrays that nobody else holds, without copying them.

        The constructor copies every array (its caller may keep and change them); a generator
        that has just computed the arrays only needs them made read-only, which this does in
        place.  The arguments are as the attributes; the arrays must not be used for anything
        else afterwards.

        Returns
        -------
        Trajectory
        """
        for value in (time, positions, velocities, accelerations, coefficients, conditions):
            value.setflags(write=False)
        traj = cls.__new__(cls)
        # The instance's dict in one update: the frozen dataclass's fields, without going
        # through object.__setattr__ once per field.
        traj.__dict__.update(time=time, positions=positions, velocities=velocities,
                             accelerations=accelerations, coefficients=coefficients,
                             conditions=conditions, duration=duration,
                             variable_names=variable_names, positions_std=None)
        return traj

    @property
    def tau(self) -> FloatArray:
        """Normalised time ``time / duration``, shape (k,) [-]."""
        return self.time / self.duration

    def __len__(self) -> int:
        """Return the number of samples k."""
        return int(self.time.shape[0])
