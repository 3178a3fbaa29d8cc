"""Retargeting a task to another body: the demonstrated movement scaled in space and in time.

A person's movement and a robot's workspace and dynamics rarely match: a small arm cannot reach
as far, a Franka Panda's hand cannot move at the 3 m/s a juggler's leaves with, nor accelerate
at the 6 g it stops with. :class:`Retarget` maps the demonstrations onto the robot before they
are learnt: positions ``p -> to + scale (p - origin)``, durations times ``time_scale``; so
velocities scale by ``scale / time_scale`` and accelerations by ``scale / time_scale^2``.
Every dimensional quantity of a task file scales by its unit (metres, seconds, m/s, m/s^2: the
schema's key tables name them), so a recording segments into the same phases before and after,
and a model trained on the retargeted recording with the retargeted task file *is* the
demonstrated movement, dynamically similar, in the robot's workspace.

A world whose physics the task relies on (the juggling ball's flight) must scale with it: its
gravity by :attr:`Retarget.acceleration_scale`. ``time_scale = sqrt(scale)`` keeps gravity
(Froude scaling: a smaller toss, faster); any other choice is a world whose gravity is scaled,
which the demo's world node is told.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Any, Mapping

import numpy as np
from numpy.typing import ArrayLike, NDArray

from .errors import InputError

__all__ = ['Retarget', 'UNIT_POWERS']

FloatArray = NDArray[np.float64]

#: Units of the task files' numbers -> (power of length, power of time).
UNIT_POWERS: dict[str, tuple[int, int]] = {
    'm': (1, 0), 's': (0, 1), 'm/s': (1, -1), 'm/s^2': (1, -2), 'm/s^3': (1, -3),
    'rad': (0, 0), 'rad/s': (0, -1), 'Hz': (0, -1), '': (0, 0),
}


def _triple(value: Any, name: str) -> tuple[float, float, float]:
    array = np.asarray(value, dtype=float)
    if array.shape != (3,) or not np.all(np.isfinite(array)):
        raise InputError(f'retarget.{name}: expected a finite point [x, y, z] [m], got {value!r}')
    return float(array[0]), float(array[1]), float(array[2])


@dataclass(frozen=True)
class Retarget:
    """
    A demonstrated movement scaled in space and time onto a robot's workspace.

    Attributes
    ----------
    scale : float
        Lengths are multiplied by this (> 0).
    time_scale : float
        Durations are multiplied by this (> 0).
    origin : tuple of float
        The demonstrated point ``[x, y, z]`` [m] that lands on ``to``.
    to : tuple of float
        Where it lands [m], in the robot's task frame.

    Raises
    ------
    InputError
        A scale that is not a finite positive number, a point that is not three finite numbers.
    """

    scale: float = 1.0
    time_scale: float = 1.0
    origin: tuple[float, float, float] = (0.0, 0.0, 0.0)
    to: tuple[float, float, float] = (0.0, 0.0, 0.0)

    def __post_init__(self) -> None:
        """Check the scales and the points."""
        for name in ('scale', 'time_scale'):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, (int, float)) \
                    or not math.isfinite(value) or value <= 0.0:
                raise InputError(f'retarget.{name}: expected a number > 0, got {value!r}')
            object.__setattr__(self, name, float(value))
        object.__setattr__(self, 'origin', _triple(self.origin, 'origin'))
        object.__setattr__(self, 'to', _triple(self.to, 'to'))

    @classmethod
    def similar(cls, velocity_scale: float, acceleration_scale: float,
                origin: ArrayLike = (0.0, 0.0, 0.0),
                to: ArrayLike = (0.0, 0.0, 0.0)) -> Retarget:
        """
        Return the retargeting that scales velocities and accelerations by the factors given.

        ``scale = v^2 / a`` and ``time_scale = v / a``: what a robot slower and weaker than the
        person needs. The world's gravity then scales by ``a`` (1 when ``v^2 = scale``).

        Parameters
        ----------
        velocity_scale, acceleration_scale : float
            Factors (> 0) of the hand's speeds [m/s] and accelerations [m/s^2].
        origin, to : array_like, shape (3,)
            See the class.
        """
        for name, value in (('velocity_scale', velocity_scale),
                            ('acceleration_scale', acceleration_scale)):
            if not (math.isfinite(value) and value > 0.0):
                raise InputError(f'retarget.{name}: expected a number > 0, got {value!r}')
        return cls(velocity_scale ** 2 / acceleration_scale,
                   velocity_scale / acceleration_scale, tuple(np.asarray(origin, dtype=float)),
                   tuple(np.asarray(to, dtype=float)))

    @property
    def velocity_scale(self) -> float:
        """Return the factor of velocities, ``scale / time_scale``."""
        return self.scale / self.time_scale

    @property
    def acceleration_scale(self) -> float:
        """Return the factor of accelerations and of the world's gravity."""
        return self.scale / (self.time_scale * self.time_scale)

    @property
    def is_identity(self) -> bool:
        """Tell whether it changes nothing."""
        return self.scale == 1.0 and self.time_scale == 1.0 and self.origin == self.to

    def positions(self, positions: ArrayLike) -> FloatArray:
        """Return ``to + scale (p - origin)`` of points (..., 3) [m]."""
        p = np.asarray(positions, dtype=float)
        moved: FloatArray = np.asarray(self.to) + self.scale * (p - np.asarray(self.origin))
        return moved

    def component(self, value: float, axis: int) -> float:
        """Return one coordinate (``axis`` 0, 1, 2 for x, y, z) of a retargeted point [m]."""
        return self.to[axis] + self.scale * (value - self.origin[axis])

    def times(self, times: ArrayLike, start: float) -> FloatArray:
        """Return ``start + time_scale (t - start)`` [s]: stamps stay near the recording's."""
        return start + self.time_scale * (np.asarray(times, dtype=float) - start)

    def quantity(self, value: float, unit: str) -> float:
        """
        Scale a length, a duration, a speed or an acceleration to the robot's.

        Raises
        ------
        InputError
            For a unit not in :data:`UNIT_POWERS`.
        """
        if unit not in UNIT_POWERS:
            raise InputError(f'retarget: no scaling known for the unit {unit!r} (known: '
                             f'{", ".join(repr(u) for u in UNIT_POWERS)})')
        length, time = UNIT_POWERS[unit]
        return float(value) * self.scale ** length * self.time_scale ** time

    def to_dict(self) -> dict[str, Any]:
        """Return the retargeting as plain data (the task file's ``retarget`` mapping)."""
        return {'scale': self.scale, 'time_scale': self.time_scale,
                'origin': list(self.origin), 'to': list(self.to)}

    @classmethod
    def from_dict(cls, data: Mapping[str, Any]) -> Retarget:
        """Read a ``retarget`` mapping (keys scale, time_scale, origin, to; all optional)."""
        if not isinstance(data, Mapping):
            raise InputError(f'retarget: expected a mapping, got {data!r}')
        unknown = sorted(set(data) - {'scale', 'time_scale', 'origin', 'to'})
        if unknown:
            raise InputError(f'retarget: unknown keys {", ".join(unknown)} (expected scale, '
                             'time_scale, origin, to)')
        return cls(data.get('scale', 1.0), data.get('time_scale', 1.0),
                   data.get('origin', (0.0, 0.0, 0.0)), data.get('to', (0.0, 0.0, 0.0)))
