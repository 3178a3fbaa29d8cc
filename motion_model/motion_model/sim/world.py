"""
The one-ball juggling world: ballistic flight, release on the toss criterion, catch, drop.

Everything lives in the vertical x-z plane of frame ``world`` (x horizontal, z up); points and
velocities are arrays of shape (2,) holding ``[x, z]``.

"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass
import enum
import math
from typing import Any, ClassVar, Dict, List, NamedTuple, Tuple

from motion_model.core.retarget import Retarget
from motion_model.sim.errors import ParameterError, StateError
import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ['GRAVITY', 'ball_state', 'time_to_height', 'BallState', 'WorldEvent', 'CatchTarget',
           'WorldParams', 'JugglingWorld']

#: Gravitational acceleration [m/s^2]; it acts along -z.
GRAVITY = 9.81

FloatArray = NDArray[np.float64]


def _plane_vector(value: ArrayLike, name: str) -> FloatArray:
    """Return ``value`` as a finite float array of shape (2,), or raise naming ``name``."""
    array = np.asarray(value, dtype=float)
    if array.shape != (2,):
        raise ParameterError(
            f'{name}: expected an [x, z] array of shape (2,), got shape {array.shape}') from None
    if not np.all(np.isfinite(array)):
        raise ParameterError(f'{name}: expected finite values, got {array.tolist()}') from None
    return array


def ball_state(p0: ArrayLike, v0: ArrayLike, t: float | ArrayLike,
               gravity: float = GRAVITY) -> Tuple[FloatArray, FloatArray]:
    """
    Position and velocity of a ball in free flight (gravity only, no drag).

    Parameters
    ----------
    p0 : array_like, shape (2,)
        Position ``[x, z]`` at t = 0 [m].
    v0 : array_like, shape (2,)
        Velocity ``[vx, vz]`` at t = 0 [m/s].
    t : float or array_like, shape (k,)
        Time since t = 0 [s]; negative times extrapolate backwards.
    gravity : float
        Its acceleration along -z [m/s^2] (a retargeted world's is scaled).

    Returns
    -------
    p : ndarray, shape (2,) or (k, 2)
        Position at ``t`` [m] (shape (k, 2) when ``t`` is an array).
    v : ndarray, shape (2,) or (k, 2)
        Velocity at ``t`` [m/s].

    """
    p0 = _plane_vector(p0, 'p0')
    v0 = _plane_vector(v0, 'v0')
    times = np.asarray(t, dtype=float)
    if times.ndim > 1:
        raise ParameterError(f't: expected a scalar or a 1-D array, got shape {times.shape}')
    down = np.array([0.0, -gravity])
    tt = times[..., np.newaxis]
    position = p0 + v0 * tt + 0.5 * down * tt * tt
    velocity = v0 + down * tt
    return position, velocity


def time_to_height(p0: ArrayLike, v0: ArrayLike, z: float,
                   gravity: float = GRAVITY) -> float | None:
    """
    Time at which a ball in free flight crosses height ``z`` while descending.

    Parameters
    ----------
    p0 : array_like, shape (2,)
        Position ``[x, z]`` at t = 0 [m].
    v0 : array_like, shape (2,)
        Velocity ``[vx, vz]`` at t = 0 [m/s].
    z : float
        Height to cross [m].
    gravity : float
        The ball's acceleration along -z [m/s^2].

    Returns
    -------
    float or None
        The time t >= 0 [s] of the descending crossing (the later root of
        ``z0 + vz t - g t^2 / 2 = z``); None when the apex is below ``z`` or the descending
        crossing lies in the past (t < 0). A ball whose apex just touches ``z`` crosses at the
        apex.

    """
    p0 = _plane_vector(p0, 'p0')
    v0 = _plane_vector(v0, 'v0')
    if not math.isfinite(z):
        raise ParameterError(f'z: expected a finite height [m], got {z}')
    vz = float(v0[1])
    discriminant = vz * vz + 2.0 * gravity * (float(p0[1]) - z)
    if discriminant < 0.0:
        return None
    t = (vz + math.sqrt(discriminant)) / gravity
    if t < 0.0:
        return None
    return t


def _hand_vector(value: ArrayLike, name: str) -> FloatArray:
    """Return a hand vector ``[x, z]`` from an ``[x, z]`` or ``[x, y, z]`` array (y ignored)."""
    array = np.asarray(value, dtype=float)
    if array.shape == (3,):
        array = array[[0, 2]]
    if array.shape != (2,):
        raise ParameterError(
            f'{name}: expected [x, z] (shape (2,)) or [x, y, z] (shape (3,)), '
            f'got shape {np.shape(value)}')
    if not np.all(np.isfinite(array)):
        raise ParameterError(f'{name}: expected finite values, got {array.tolist()}')
    return array


class BallState(enum.Enum):
    """
    Where the ball is.

    ``HELD`` (in the hand at start and after a reset) and ``CAUGHT`` (in the hand after a catch)
    can both be tossed; ``FLYING`` is free flight; ``DROPPED`` lies on the floor until the reset.

    """

    HELD = 'held'
    FLYING = 'flying'
    CAUGHT = 'caught'
    DROPPED = 'dropped'


class WorldEvent(NamedTuple):
    """
    A world event (the ``events`` topic; same field order as a recording's events).

    Attributes
    ----------
    time : float
        When it happened [s] (for a catch or a drop: interpolated inside the step).
    name : str
        ``'toss'`` (ball released), ``'catch'`` (hand caught the ball) or ``'drop'`` (ball fell
        below the floor).
    position : ndarray, shape (2,)
        Ball position ``[x, z]`` at that time [m].
    velocity : ndarray, shape (2,)
        Ball velocity ``[vx, vz]`` at that time [m/s].

    """

    time: float
    name: str
    position: FloatArray
    velocity: FloatArray


class CatchTarget(NamedTuple):
    """
    Where and when the flying ball crosses the catch height while descending.

    Attributes
    ----------
    point : ndarray, shape (2,)
        Crossing point ``[x, z]`` [m].
    time : float
        Crossing time [s], on the clock of :meth:`JugglingWorld.step`.

    """

    point: FloatArray
    time: float


@dataclass(frozen=True)
class WorldParams:
    """
    Parameters of :class:`JugglingWorld` (SI units).

    Attributes
    ----------
    catch_radius : float
        The descending ball is caught when the hand is within this distance [m].
    catch_height : float or None
        Height of :meth:`JugglingWorld.catch_target` [m]; None: the hand's current height.
    floor_z : float
        The flying ball is dropped when it falls below this height [m].
    toss_acceleration_threshold : float
        Toss criterion: the hand's vertical acceleration falls below this [m/s^2] (negative).
    min_toss_duration_s : float
        Debounce: the criterion counts only this long [s] after the toss started, i.e. after
        the hand's vertical velocity last rose above ``toss_start_velocity``.
    toss_start_velocity : float
        Upward hand speed [m/s] whose crossing starts the toss clock; below it the clock stops.
    min_release_velocity_z : float
        The criterion also needs at least this upward hand speed [m/s], so a sharp stop of a
        slow or downward motion never throws the ball.
    reset_delay_s : float
        After a drop, the ball is back in the hand after this delay [s].
    filter_cutoff_hz : float
        Cut-off [Hz] of the causal first-order low-pass used when the hand's velocity or
        acceleration is not given to :meth:`JugglingWorld.step` and is estimated from
        differences.
    gravity : float
        The ball's acceleration along -z [m/s^2]: Earth's, or a retargeted task's (see
        :meth:`retargeted`).

    """

    catch_radius: float = 0.05
    catch_height: float | None = None
    floor_z: float = -0.5
    toss_acceleration_threshold: float = -12.0
    min_toss_duration_s: float = 0.05
    toss_start_velocity: float = 0.05
    min_release_velocity_z: float = 0.3
    reset_delay_s: float = 1.0
    filter_cutoff_hz: float = 25.0
    gravity: float = GRAVITY

    #: The unit of each field, for :meth:`retargeted`.
    UNITS: ClassVar[Dict[str, str]] = {
        'catch_radius': 'm', 'catch_height': 'm', 'floor_z': 'm',
        'toss_acceleration_threshold': 'm/s^2', 'min_toss_duration_s': 's',
        'toss_start_velocity': 'm/s', 'min_release_velocity_z': 'm/s', 'reset_delay_s': 's',
        'filter_cutoff_hz': 'Hz', 'gravity': 'm/s^2'}

    def retargeted(self, retarget: Retarget) -> WorldParams:
        """Return the world of a retargeted task: every quantity scaled by its unit.

        Heights move with the retargeting's points (``catch_height`` and ``floor_z`` are z
        coordinates); gravity scales with the accelerations, so the ball flies as the person's
        did, in the robot's scale (see :mod:`motion_model.core.retarget`).
        """
        values: Dict[str, Any] = {}
        for name, unit in self.UNITS.items():
            value = getattr(self, name)
            if value is None:
                values[name] = None
            elif name in ('catch_height', 'floor_z'):
                values[name] = retarget.component(value, 2)
            else:
                values[name] = retarget.quantity(value, unit)
        return dataclasses.replace(self, **values)

    def __post_init__(self) -> None:
        """Check the ranges; raise :class:`ParameterError` naming the parameter."""
        for name in ('catch_radius', 'filter_cutoff_hz', 'gravity'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value > 0.0):
                raise ParameterError(f'WorldParams.{name}: expected > 0, got {value}')
        for name in ('min_toss_duration_s', 'reset_delay_s', 'min_release_velocity_z'):
            value = getattr(self, name)
            if not (math.isfinite(value) and value >= 0.0):
                raise ParameterError(f'WorldParams.{name}: expected >= 0, got {value}')
        if not (math.isfinite(self.toss_acceleration_threshold)
                and self.toss_acceleration_threshold < 0.0):
            raise ParameterError(
                'WorldParams.toss_acceleration_threshold: expected a negative acceleration '
                f'[m/s^2], got {self.toss_acceleration_threshold}')
        if not math.isfinite(self.floor_z) or not math.isfinite(self.toss_start_velocity):
            raise ParameterError(
                f'WorldParams: floor_z and toss_start_velocity must be finite, got '
                f'{self.floor_z} and {self.toss_start_velocity}')
        if self.catch_height is not None and not math.isfinite(self.catch_height):
            raise ParameterError(
                f'WorldParams.catch_height: expected a finite height or None, '
                f'got {self.catch_height}')


class _CausalDerivative:
    """Causal derivative of a sampled vector: backward difference, first-order low-pass."""

    def __init__(self) -> None:
        self._last: FloatArray | None = None
        self._value = np.zeros(2)

    def update(self, dt: float, sample: FloatArray, cutoff_hz: float) -> FloatArray:
        """Add ``sample`` taken ``dt`` [s] after the previous one; return the derivative."""
        if self._last is not None and dt > 0.0:
            raw = (sample - self._last) / dt
            alpha = 1.0 - math.exp(-2.0 * math.pi * cutoff_hz * dt)
            self._value = self._value + alpha * (raw - self._value)
        self._last = sample.copy()
        return self._value.copy()


class JugglingWorld:
    """
    One ball, gravity and a hand: the toss, catch and drop rules of the juggling task.

    Call :meth:`step` with the hand's state at increasing times. While the ball is in the hand
    it moves with it; the toss criterion (the paper's: vertical hand acceleration below
    ``toss_acceleration_threshold``, debounced by ``min_toss_duration_s``, with an upward hand
    speed of at least ``min_release_velocity_z``) releases it with the hand's velocity. When the
    robot's toss phase ends without the criterion firing (its tracked acceleration is smoother
    than the plan), the caller releases explicitly with :meth:`release`, as the paper's hand
    does "at the end of the toss". The flying ball follows :func:`ball_state` exactly; it is
    caught when the hand comes within ``catch_radius`` while it descends, and dropped when it
    falls below ``floor_z``; ``reset_delay_s`` after a drop it is back in the hand, so the loop
    can continue.

    Parameters
    ----------
    params : WorldParams, optional
        The rules' parameters; defaults as in :class:`WorldParams`. The attribute ``params``
        may be replaced at any time; the new values apply from the next :meth:`step`.

    """

    def __init__(self, params: WorldParams | None = None) -> None:
        self.params = params if params is not None else WorldParams()
        self._state = BallState.HELD
        self._time: float | None = None
        self._hand_position = np.zeros(2)
        self._hand_velocity = np.zeros(2)
        self._hand_acceleration = np.zeros(2)
        self._velocity_estimator = _CausalDerivative()
        self._acceleration_estimator = _CausalDerivative()
        self._toss_start: float | None = None
        self._release: WorldEvent | None = None
        self._floor_time = math.inf
        self._ball_position = np.zeros(2)
        self._ball_velocity = np.zeros(2)
        self._drop_time = math.inf

    # -- state ------------------------------------------------------------------------------
    @property
    def state(self) -> BallState:
        """Return the ball's state."""
        return self._state

    @property
    def in_hand(self) -> bool:
        """Tell whether the ball is held or caught (it can be tossed)."""
        return self._state in (BallState.HELD, BallState.CAUGHT)

    @property
    def time(self) -> float | None:
        """Return the time of the last :meth:`step` [s]; None before the first."""
        return self._time

    @property
    def ball_position(self) -> FloatArray:
        """Return the ball position ``[x, z]`` [m], shape (2,), at the last step."""
        return self._ball_position.copy()

    @property
    def ball_velocity(self) -> FloatArray:
        """Return the ball velocity ``[vx, vz]`` [m/s], shape (2,), at the last step."""
        return self._ball_velocity.copy()

    @property
    def hand_position(self) -> FloatArray:
        """Return the hand position ``[x, z]`` [m], shape (2,), at the last step."""
        return self._hand_position.copy()

    @property
    def hand_velocity(self) -> FloatArray:
        """Return the hand velocity [m/s], shape (2,), given or estimated, at the last step."""
        return self._hand_velocity.copy()

    @property
    def hand_acceleration(self) -> FloatArray:
        """Return the hand acceleration [m/s^2], shape (2,): the toss criterion's input."""
        return self._hand_acceleration.copy()

    @property
    def last_release(self) -> WorldEvent | None:
        """Return the ``'toss'`` event of the current or last flight (None before one)."""
        return self._release

    # -- commands ---------------------------------------------------------------------------
    def step(self, t: float, hand_position: ArrayLike, hand_velocity: ArrayLike | None = None,
             hand_acceleration: ArrayLike | None = None) -> List[WorldEvent]:
        """
        Advance the world to time ``t`` with the hand's new state.

        Parameters
        ----------
        t : float
            Time [s]; never decreasing. The first call starts the clock.
        hand_position : array_like, shape (2,) or (3,)
            Hand position ``[x, z]`` or ``[x, y, z]`` (y ignored) [m].
        hand_velocity : array_like, shape (2,) or (3,), optional
            Hand velocity [m/s]; None: estimated from the positions (causal, low-passed).
        hand_acceleration : array_like, shape (2,) or (3,), optional
            Hand acceleration [m/s^2], ideally already causally filtered; None: estimated from
            the velocities (causal, low-passed at ``filter_cutoff_hz``).

        Returns
        -------
        list of WorldEvent
            The events of this step, in time order (usually none).

        """
        if not math.isfinite(t):
            raise ParameterError(f't: expected a finite time [s], got {t}')
        position = _hand_vector(hand_position, 'hand_position')
        if self._time is not None and t < self._time:
            raise StateError(f'step: time went backwards, from {self._time} s to {t} s')
        dt = 0.0 if self._time is None else t - self._time
        cutoff = self.params.filter_cutoff_hz
        velocity = (self._velocity_estimator.update(dt, position, cutoff) if hand_velocity is None
                    else _hand_vector(hand_velocity, 'hand_velocity'))
        acceleration = (self._acceleration_estimator.update(dt, velocity, cutoff)
                        if hand_acceleration is None
                        else _hand_vector(hand_acceleration, 'hand_acceleration'))
        previous_time = self._time
        previous_hand = self._hand_position
        self._time = t
        self._hand_position = position
        self._hand_velocity = velocity
        self._hand_acceleration = acceleration

        events: List[WorldEvent] = []
        if self._state is BallState.FLYING and previous_time is not None:
            event = self._fly(previous_time, previous_hand, t, position)
            if event is not None:
                events.append(event)
        if self._state is BallState.DROPPED and t >= self._drop_time + self.params.reset_delay_s:
            self._put_in_hand(BallState.HELD)
        if self.in_hand:
            self._ball_position = position.copy()
            self._ball_velocity = velocity.copy()
            if self._toss_criterion(t, velocity, acceleration):
                events.append(self._do_release())
        return events

    def release(self) -> WorldEvent | None:
        """
        Release the ball now with the hand's last position and velocity.

        The fallback for a toss phase that ended without the toss criterion firing.

        Returns
        -------
        WorldEvent or None
            The ``'toss'`` event; None when the ball is not in the hand (e.g. the criterion
            already released it), so calling it at every toss end is safe.

        """
        if self._time is None:
            raise StateError('release: no hand state yet; call step() first')
        if not self.in_hand:
            return None
        return self._do_release()

    def reset(self) -> None:
        """Put the ball back in the hand now (state ``HELD``), whatever it was doing."""
        self._put_in_hand(BallState.HELD)
        self._ball_position = self._hand_position.copy()
        self._ball_velocity = self._hand_velocity.copy()

    @property
    def catch_height(self) -> float:
        """Return the catch height [m]: ``params.catch_height``, or (None) the hand's height."""
        if self.params.catch_height is not None:
            return self.params.catch_height
        return float(self._hand_position[1])

    def catch_target(self, height: float | None = None) -> CatchTarget | None:
        """
        Where and when the flying ball will cross the catch height while descending.

        Parameters
        ----------
        height : float, optional
            Catch height [m]; default ``params.catch_height``, or, when that is None, the hand's
            current height.

        Returns
        -------
        CatchTarget or None
            The crossing point (2,) [m] and time [s]; None when the ball is not flying, or its
            remaining flight never descends through that height.

        """
        if self._state is not BallState.FLYING or self._time is None:
            return None
        if height is None:
            height = self.catch_height
        delay = time_to_height(self._ball_position, self._ball_velocity, height,
                               self.params.gravity)
        if delay is None:
            return None
        point, _ = ball_state(self._ball_position, self._ball_velocity, delay, self.params.gravity)
        point[1] = height  # exact, instead of the polynomial's last-bit rounding
        return CatchTarget(point=point, time=self._time + delay)

    # -- internals --------------------------------------------------------------------------
    def _toss_criterion(self, t: float, velocity: FloatArray, acceleration: FloatArray) -> bool:
        """Update the toss clock and tell whether the toss criterion fires at ``t``."""
        p = self.params
        if velocity[1] <= p.toss_start_velocity:
            self._toss_start = None
            return False
        if self._toss_start is None:
            self._toss_start = t
        return bool(t - self._toss_start >= p.min_toss_duration_s
                    and acceleration[1] < p.toss_acceleration_threshold
                    and velocity[1] >= p.min_release_velocity_z)

    def _do_release(self) -> WorldEvent:
        """Release the ball from the hand's current state; return the 'toss' event."""
        if self._time is None:
            raise StateError('release: no hand state yet; call step() first')
        self._state = BallState.FLYING
        self._toss_start = None
        self._ball_position = self._hand_position.copy()
        self._ball_velocity = self._hand_velocity.copy()
        event = WorldEvent(self._time, 'toss', self._ball_position.copy(),
                           self._ball_velocity.copy())
        self._release = event
        fall = time_to_height(event.position, event.velocity, self.params.floor_z,
                              self.params.gravity)
        # A release below the floor (only a misplaced hand does that) drops at once.
        self._floor_time = self._time + (fall if fall is not None else 0.0)
        return event

    def _put_in_hand(self, state: BallState) -> None:
        """Make the ball held (``state``) and restart the toss clock."""
        self._state = state
        self._toss_start = None
        self._drop_time = math.inf

    def _fly(self, t0: float, hand0: FloatArray, t1: float,
             hand1: FloatArray) -> WorldEvent | None:
        """
        Move the flying ball from ``t0`` to ``t1``; return a catch or drop event, if any.

        The hand is interpolated linearly between its two samples and the interval is checked
        in sub-steps short enough (a quarter of the catch radius of relative motion) that a
        fast ball cannot pass through the hand between two samples unnoticed.

        """
        release = self._release
        if release is None:
            raise StateError('flying ball without a release')
        p, v, g = release.position, release.velocity, self.params.gravity
        ball1, _ = ball_state(p, v, t1 - release.time, g)
        ball0, _ = ball_state(p, v, t0 - release.time, g)
        motion = float(np.linalg.norm(ball1 - ball0) + np.linalg.norm(hand1 - hand0))
        n = int(min(10000, max(1, math.ceil(4.0 * motion / self.params.catch_radius))))
        for k in range(1, n + 1):
            tk = t0 + (t1 - t0) * k / n
            if tk >= self._floor_time:
                position, velocity = ball_state(p, v, self._floor_time - release.time, g)
                position[1] = self.params.floor_z
                self._state = BallState.DROPPED
                self._drop_time = self._floor_time
                self._ball_position = position.copy()
                self._ball_velocity = np.zeros(2)
                return WorldEvent(self._floor_time, 'drop', position, velocity)
            position, velocity = ball_state(p, v, tk - release.time, g)
            hand = hand0 + (hand1 - hand0) * k / n
            if velocity[1] < 0.0 and np.linalg.norm(position - hand) <= self.params.catch_radius:
                self._put_in_hand(BallState.CAUGHT)
                return WorldEvent(tk, 'catch', position, velocity)
        self._ball_position, self._ball_velocity = ball_state(p, v, t1 - release.time, g)
        return None
