"""A virtual performer juggling one ball in front of a tracker: human-like demonstrations.

The hand moves in the x-z plane of frame ``world`` as a chain of smooth movements, each a
generalised minimum-jerk profile (the quintic that meets position, velocity and acceleration
at both ends, so the chain is continuous up to acceleration) plus the performer's style: a
lateral bump that curves the path, a skew that makes the speed profile asymmetric, durations
and targets drawn from the performer's distributions. A cycle is the paper's exercise:

1. wind-up: from the starting point the hand dips a little, then throws upward and stops
   sharply; the :class:`~motion_model.sim.world.JugglingWorld` releases the ball when the
   vertical acceleration, estimated causally from the tracker samples exactly as the segmenter
   does, falls below the toss threshold, so the ball leaves with the hand's velocity
   (2.5-3.5 m/s up, a few tenths of a m/s to the left);
2. the hand goes down to a bottom point, where it turns up again;
3. it reaches the point where the ball will cross the catch height (``time_to_height``) a
   little before the ball, waits, and the world reports the catch;
4. it carries the ball back (giving way under the ball, then rising) to a new starting point,
   where the next wind-up turns it down.

The tracker adds white noise and, now and then, a glitch (a spike of 2.5 to 8 cm for one to
three samples); now and then a phase is fumbled (a hesitation, a double dip, a detour, an
overshoot): both are flagged in the ground truth, so tests can check that the segmenter finds
every phase and that the training leaves the outliers out. Everything is deterministic from the
seed.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import List, NamedTuple, Protocol, Tuple

from motion_model.core.segmentation.filter import CausalDifferentiator
from motion_model.core.segmentation.spec import FilterSpec
from motion_model.sim.errors import ParameterError, StateError
from motion_model.sim.movement import bump as _bump, Movement as _Movement, State as _State
from motion_model.sim.movement import state as _state
from motion_model.sim.tracker_noise import TrackerNoise
from motion_model.sim.world import (ball_state, JugglingWorld, time_to_height, WorldEvent,
                                    WorldParams)
import numpy as np
from numpy.typing import NDArray

__all__ = ['PHASES', 'FUMBLES', 'Style', 'PhaseTruth', 'Recording', 'VirtualDemonstrator',
           'World']

FloatArray = NDArray[np.float64]
#: Phase names of the juggling task, in order (as in config/juggling_task.yaml).
PHASES = ('toss', 'down', 'catch', 'return')
#: Fumble kind -> the phase it spoils.
FUMBLES = {'double_dip': 'toss', 'detour': 'down', 'overshoot': 'catch', 'hesitation': 'return'}
Event = Tuple[float, str, FloatArray, FloatArray]


class World(Protocol):
    """What the performer samples the hand through: :class:`JugglingWorld`'s ``step``."""

    def step(self, t: float, hand_position: FloatArray, hand_velocity: FloatArray,
             hand_acceleration: FloatArray) -> List[WorldEvent]:
        """Advance to ``t`` [s] with the hand's filtered ``[x, z]`` state; return the events."""
        ...


@dataclass(frozen=True)
class Style:
    """
    A performer's personal style: the means of the per-cycle distributions (SI units).

    Each cycle draws its targets and durations around these (Gaussian, with the spreads
    ``target_sd`` [m] and ``duration_cv`` relative); the defaults keep the hand within
    x in [0.2, 0.7] m and z in [-0.35, 0.35] m, the simulated arm's workspace.

    Attributes
    ----------
    start : tuple of float
        Starting point ``(x, z)`` [m].
    bottom : tuple of float
        Bottom point ``(x, z)`` [m].
    catch_height : float
        Height at which the ball is caught [m].
    dip : tuple of float
        Wind-up: displacement of the dip from the starting point ``(dx, dz)`` [m].
    throw : tuple of float
        Throw: displacement from the dip's bottom to the top of the follow-through [m].
    durations : tuple of float
        Wind-up, throw, return [s]; the reaches to the bottom and to the ball share what the
        ball's flight leaves (``down_split``).
    throw_skew : float
        Skew of the throw's speed profile (negative: the peak late, the stop sharp).
    return_skew : float
        Skew of the return's speed profile (positive: the peak early).
    curvature : tuple of float
        Lateral bump of the path of the reach down, the reach to the ball and the return [m].
    give : float
        How far the hand gives way under the caught ball [m].
    down_split : float
        Fraction of the time between the top and the catch spent reaching the bottom.
    early_s : float
        How long before the ball the hand is at the catch point [s].
    target_sd : float
        Spread of the starting, bottom and catch points [m].
    duration_cv : float
        Relative spread of the durations.

    """

    start: Tuple[float, float] = (0.58, -0.02)
    bottom: Tuple[float, float] = (0.47, -0.27)
    catch_height: float = -0.14
    dip: Tuple[float, float] = (0.015, -0.05)
    throw: Tuple[float, float] = (-0.025, 0.33)
    durations: Tuple[float, float, float] = (0.36, 0.17, 0.75)
    throw_skew: float = -1.5
    return_skew: float = 2.0
    curvature: Tuple[float, float, float] = (0.03, 0.02, 0.03)
    give: float = 0.04
    down_split: float = 0.52
    early_s: float = 0.03
    target_sd: float = 0.012
    duration_cv: float = 0.07

    @classmethod
    def draw(cls, rng: np.random.Generator) -> Style:
        """Return a personal style: the defaults, each perturbed a little by ``rng``."""
        base = cls()

        def jitter(value: float, scale: float) -> float:
            return float(value + rng.normal(0.0, scale))

        return cls(
            start=(jitter(base.start[0], 0.01), jitter(base.start[1], 0.01)),
            bottom=(jitter(base.bottom[0], 0.01), jitter(base.bottom[1], 0.01)),
            catch_height=jitter(base.catch_height, 0.01),
            dip=(jitter(base.dip[0], 0.003), jitter(base.dip[1], 0.005)),
            throw=(jitter(base.throw[0], 0.005), jitter(base.throw[1], 0.01)),
            durations=(base.durations[0] * float(rng.uniform(0.93, 1.07)),
                       base.durations[1] * float(rng.uniform(0.97, 1.03)),
                       base.durations[2] * float(rng.uniform(0.93, 1.07))),
            throw_skew=jitter(base.throw_skew, 0.3),
            return_skew=jitter(base.return_skew, 0.3),
            curvature=(base.curvature[0] * float(rng.uniform(0.7, 1.3)),
                       base.curvature[1] * float(rng.uniform(0.7, 1.3)),
                       base.curvature[2] * float(rng.uniform(0.7, 1.3))),
            give=jitter(base.give, 0.005),
            down_split=jitter(base.down_split, 0.02),
            early_s=jitter(base.early_s, 0.005),
        )


class PhaseTruth(NamedTuple):
    """
    Ground truth of one phase instance in a :class:`Recording`.

    Attributes
    ----------
    phase : str
        Phase name.
    cycle : int
        Juggling cycle (0-based).
    start_sample, end_sample : int
        First and last sample (shared with the neighbouring phases).
    start_time, end_time : float
        Their times [s].
    outliers : tuple of str
        ``()`` for a clean demonstration; otherwise the fumble kind (see :data:`FUMBLES`)
        and/or ``'glitch'`` (a tracker spike inside).

    """

    phase: str
    cycle: int
    start_sample: int
    end_sample: int
    start_time: float
    end_time: float
    outliers: Tuple[str, ...]


@dataclass(frozen=True, eq=False)
class Recording:
    """
    A recording of the virtual performer: tracker samples, world events, ground truth.

    Attributes
    ----------
    times : ndarray, shape (m,)
        Sample times [s], uniform at ``rate_hz``.
    positions : ndarray, shape (m, 3)
        Tracked hand positions ``[x, y, z]`` [m] (y = 0), with noise and glitches.
    events : list of tuple
        World events ``(t [s], name, position (3,) [m], velocity (3,) [m/s])``: ``'toss'``
        and ``'catch'``, timed as the world detected them from the tracked samples.
    truth : tuple of PhaseTruth
        Every complete phase instance, in time order.
    glitch_samples : tuple of int
        Indices of the samples a tracker glitch displaced.
    clean_positions : ndarray, shape (m, 3)
        The hand's true positions [m].
    rate_hz : float
        Sample rate [Hz].
    seed : int
        The seed it was made from.

    """

    times: FloatArray
    positions: FloatArray
    events: List[Event]
    truth: Tuple[PhaseTruth, ...]
    glitch_samples: Tuple[int, ...]
    clean_positions: FloatArray
    rate_hz: float
    seed: int

    def phase_truth(self, phase: str) -> List[PhaseTruth]:
        """Return the ground truth of the instances of ``phase``, in time order."""
        return [truth for truth in self.truth if truth.phase == phase]


# -- the performer ---------------------------------------------------------------------------
class VirtualDemonstrator:
    """
    A virtual performer juggling one ball in front of a tracker.

    Parameters
    ----------
    seed : int
        Seeds the personal style, the per-cycle draws, the noise, the fumbles and the glitches.
    rate_hz : float
        Tracker sample rate [Hz] (the Polhemus LIBERTY's 240 by default).
    noise_m : float
        Standard deviation of the tracker's white noise per coordinate [m].
    fumble_rate : float
        Fraction of the cycles with one fumbled phase (rounded; the kinds take turns, so 50
        cycles at the default 0.08 have one fumble of each kind).
    glitch_rate_hz : float
        Expected tracker glitches per second.
    style : Style, optional
        The performer's style; default :meth:`Style.draw` from the seed.
    world_params : WorldParams, optional
        The juggling world's rules (toss threshold, catch radius); default ``WorldParams()``.
    filter_spec : FilterSpec, optional
        The causal differentiator the world sees the hand through; default ``FilterSpec()``,
        the settings of ``config/juggling_task.yaml``.

    """

    def __init__(self, seed: int = 0, rate_hz: float = 240.0, noise_m: float = 0.0005,
                 fumble_rate: float = 0.08, glitch_rate_hz: float = 0.05,
                 style: Style | None = None, world_params: WorldParams | None = None,
                 filter_spec: FilterSpec | None = None) -> None:
        for name, value in (('rate_hz', rate_hz),):
            if not (math.isfinite(value) and value > 0.0):
                raise ParameterError(f'{name}: expected > 0, got {value}')
        for name, value in (('noise_m', noise_m), ('glitch_rate_hz', glitch_rate_hz)):
            if not (math.isfinite(value) and value >= 0.0):
                raise ParameterError(f'{name}: expected >= 0, got {value}')
        if not 0.0 <= fumble_rate <= 1.0:
            raise ParameterError(f'fumble_rate: expected a fraction in [0, 1], got '
                                 f'{fumble_rate}')
        self.seed = int(seed)
        self.rate_hz = float(rate_hz)
        self.noise_m = float(noise_m)
        self.fumble_rate = float(fumble_rate)
        self.glitch_rate_hz = float(glitch_rate_hz)
        self.style = style if style is not None else Style.draw(np.random.default_rng(
            [self.seed, 0]))
        self.world_params = world_params if world_params is not None else WorldParams()
        self.filter_spec = filter_spec if filter_spec is not None else FilterSpec()

    def juggle(self, n_cycles: int, world: World | None = None) -> Recording:
        """
        Record ``n_cycles`` juggling cycles.

        The recording starts with the hand rising to the first starting point (so a
        segmenter synchronised on the end of 'return' starts with the first toss) and ends
        with the next wind-up, so it holds ``n_cycles`` complete instances of every phase.

        Parameters
        ----------
        n_cycles : int
            Number of cycles, >= 1.
        world : World, optional
            The world the hand is sampled through; default a :class:`JugglingWorld` with
            ``world_params``. The performer plans each cycle from the world's toss and catch
            events, so a world that replays a recording's events (released on the samples
            that recording has them on) re-derives that recording's movements and truth on
            any CPU, where a simulated release can land on another sample after the last
            bit of a filter estimate differs.

        Returns
        -------
        Recording

        """
        if isinstance(n_cycles, bool) or not isinstance(n_cycles, int) or n_cycles < 1:
            raise ParameterError(f'n_cycles: expected an integer >= 1, got {n_cycles!r}')
        return _Session(self, n_cycles, world).run()


class _Session:
    """One recording: plans the movements cycle by cycle and samples them through the world."""

    def __init__(self, performer: VirtualDemonstrator, n_cycles: int,
                 world: World | None = None) -> None:
        self.performer = performer
        self.style = performer.style
        self.n_cycles = n_cycles
        self.rng = np.random.default_rng([performer.seed, 1])
        self.dt = 1.0 / performer.rate_hz
        self.world: World = world if world is not None else JugglingWorld(performer.world_params)
        self.filter = CausalDifferentiator(performer.filter_spec)
        self.times: List[float] = []
        self.clean: List[FloatArray] = []
        self.measured: List[FloatArray] = []
        self.events: List[Event] = []
        self.event_samples: List[Tuple[int, str]] = []
        self.glitches: List[int] = []
        self.movements: List[_Movement] = []
        self.cursor = 0          # next sample index
        self.tracker = TrackerNoise(performer.noise_m, performer.glitch_rate_hz, self.dt,
                                    self.rng)

    # -- draws ------------------------------------------------------------------------------
    def _duration(self, mean: float) -> float:
        return mean * float(np.exp(self.rng.normal(0.0, self.style.duration_cv)))

    def _point(self, mean: Tuple[float, float]) -> FloatArray:
        return np.array(mean) + self.rng.normal(0.0, self.style.target_sd, 2)

    def _start_state(self) -> _State:
        """Draw a starting point: the top of the return, where the hand turns down."""
        p = self._point(self.style.start)
        # A brisk turn (large downward acceleration) makes the top a sharp sign change of
        # the vertical velocity, the boundary the segmenter looks for.
        return _state(p, (float(self.rng.normal(0.05, 0.02)), 0.0),
                      (0.0, float(self.rng.normal(-7.0, 0.8))))

    # -- sampling ---------------------------------------------------------------------------
    def _hand(self, times: FloatArray) -> FloatArray:
        """Return the hand's true positions (k, 2) [m] at ``times`` (k,)."""
        starts = np.array([m.t0 for m in self.movements])
        which = np.searchsorted(starts, times + 1e-12, side='right') - 1
        if np.any(which < 0):
            raise StateError(f'internal: no movement at t = {times[0]} s')
        positions = np.empty((times.shape[0], 2))
        for number in np.unique(which):
            movement = self.movements[number]
            mask = which == number
            # After the last movement the hand holds still.
            positions[mask] = movement.evaluate(np.minimum(times[mask], movement.t1))[0]
        return positions

    def _advance(self, until: float) -> None:
        """Sample the hand through the world for every sample time < ``until``."""
        end = int(math.ceil(until / self.dt - 1e-9))
        if end <= self.cursor:
            return
        times = np.arange(self.cursor, end, dtype=float) * self.dt
        clean = self._hand(times)
        noisy, glitched = self.tracker.measure(clean)
        xz = [0, 2]
        for t, p, measured, glitch in zip(times, clean, noisy, glitched):
            if glitch:
                self.glitches.append(self.cursor)
            measured_3d = np.array([measured[0], 0.0, measured[1]])
            estimate = self.filter.update(float(t), measured_3d)
            for event in self.world.step(float(t), estimate.position[xz],
                                         estimate.velocity[xz], estimate.acceleration[xz]):
                position = np.array([event.position[0], 0.0, event.position[1]])
                velocity = np.array([event.velocity[0], 0.0, event.velocity[1]])
                self.events.append((float(event.time), event.name, position, velocity))
                self.event_samples.append((self.cursor, event.name))
            self.times.append(float(t))
            self.clean.append(np.array([p[0], 0.0, p[1]]))
            self.measured.append(measured_3d)
            self.cursor += 1

    def _first_sample_after(self, t: float) -> int:
        """Index of the first sample strictly after time ``t``."""
        return int(math.floor(t / self.dt + 1e-9)) + 1

    def _count(self, name: str) -> int:
        return sum(1 for _, event_name in self.event_samples if event_name == name)

    def _event(self, name: str) -> Event:
        return [event for event in self.events if event[1] == name][-1]

    def _last_event(self, name: str) -> int:
        for sample, event_name in reversed(self.event_samples):
            if event_name == name:
                return sample
        raise StateError(f'internal: no {name!r} event')

    # -- the recording ----------------------------------------------------------------------
    def run(self) -> Recording:
        style = self.style
        rng = self.rng
        # Lead-in: resting below the first starting point, then rising to it.
        start = self._start_state()
        rest = _state(start.p + np.array([-0.05, -0.12]))
        self.movements.append(_Movement(0.0, 0.4, rest, rest))
        self.movements.append(_Movement(0.4, self._duration(style.durations[2]), rest, start,
                                        skew=style.return_skew))
        t = self.movements[-1].t1
        boundaries: List[Tuple[str, int, int, Tuple[str, ...]]] = []
        start_sample = self._first_sample_after(t)
        # round(fumble_rate * n) fumbled cycles at random, the kinds taking turns, so a
        # recording of a few dozen cycles has every kind.
        n_fumbles = int(round(self.performer.fumble_rate * self.n_cycles))
        fumbled = rng.choice(self.n_cycles, size=n_fumbles, replace=False)
        kinds = [str(k) for k in rng.permutation(sorted(FUMBLES))]
        fumbles = {int(c): kinds[i % len(kinds)] for i, c in enumerate(sorted(fumbled))}
        for cycle in range(self.n_cycles):
            fumble = fumbles.get(cycle)
            next_start = self._start_state()
            samples = self._cycle(t, start, next_start, fumble)
            t = self.movements[-1].t1
            toss_end, down_end, catch_end, return_end = samples
            edges = (start_sample, toss_end, down_end, catch_end, return_end)
            for number, phase in enumerate(PHASES):
                flags: Tuple[str, ...] = (
                    (fumble,) if fumble is not None and FUMBLES[fumble] == phase else ())
                boundaries.append((phase, edges[number], edges[number + 1], flags))
            start, start_sample = next_start, return_end
        # Tail: the next wind-up begins (so the last return ends), then the hand rests.
        low = _state(start.p + np.array([0.01, -0.05]))
        self.movements.append(_Movement(t, 0.35, start, low))
        self._advance(t + 0.35 + 0.3)
        truth = []
        glitch_set = set(self.glitches)
        for number, (phase, first, last, flags) in enumerate(boundaries):
            glitched: Tuple[str, ...] = (
                ('glitch',) if any(first <= g <= last for g in glitch_set) else ())
            truth.append(PhaseTruth(phase, number // len(PHASES), first, last,
                                    first * self.dt, last * self.dt, (*flags, *glitched)))
        return Recording(
            times=np.array(self.times), positions=np.array(self.measured),
            events=self.events, truth=tuple(truth), glitch_samples=tuple(self.glitches),
            clean_positions=np.array(self.clean), rate_hz=self.performer.rate_hz,
            seed=self.performer.seed)

    def _cycle(self, t: float, start: _State, next_start: _State,
               fumble: str | None) -> Tuple[int, int, int, int]:
        """Plan and sample one cycle from ``t``; return the last samples of its 4 phases."""
        style = self.style
        rng = self.rng
        # 1. Wind-up and throw.
        dip = _state(start.p + np.array(style.dip) + rng.normal(0.0, 0.004, 2),
                     (float(rng.normal(0.0, 0.02)), 0.0), (0.0, float(rng.normal(8.0, 1.0))))
        winding = self._duration(style.durations[0])
        if fumble == 'double_dip':
            half = _state(start.p + 0.3 * np.array(style.dip), (0.0, 0.0), (0.0, -2.0))
            first = _state(start.p + 0.8 * np.array(style.dip), (0.0, 0.0), (0.0, 5.0))
            # Dip, come half-way back up, dip again: slowly enough not to look like a toss.
            self.movements.append(_Movement(t, 0.5 * winding, start, first))
            self.movements.append(_Movement(t + 0.5 * winding, 0.45 * winding, first, half))
            self.movements.append(_Movement(t + 0.95 * winding, 0.6 * winding, half, dip))
            t += 1.55 * winding
        else:
            self.movements.append(_Movement(t, winding, start, dip))
            t += winding
        top = _state(dip.p + np.array(style.throw) + rng.normal(0.0, 0.006, 2),
                     (float(rng.normal(-0.15, 0.05)), 0.0), (0.0, float(rng.normal(-18.0, 2.0))))
        # A practised throw: its timing varies less than the reaching movements'.
        throw = style.durations[1] * float(np.exp(rng.normal(0.0, 0.5 * style.duration_cv)))
        self.movements.append(_Movement(t, throw, dip, top, skew=style.throw_skew))
        t += throw
        tosses = self._count('toss')
        self._advance(t)
        if self._count('toss') != tosses + 1:
            raise StateError(f'the throw ending at {t:.3f} s did not make the world release '
                             'the ball')
        release = self._event('toss')
        toss_end = self._last_event('toss')
        # 2. and 3. Down to the bottom, up to where the ball crosses the catch height.
        height = float(style.catch_height + rng.normal(0.0, 0.6 * style.target_sd))
        position = np.array([release[2][0], release[2][2]])
        velocity = np.array([release[3][0], release[3][2]])
        flight = time_to_height(position, velocity, height)
        if flight is None:
            raise StateError(f'the ball released at {release[0]:.3f} s never falls through the '
                             f'catch height {height:.3f} m')
        crossing = release[0] + flight
        catch_point, _ = ball_state(position, velocity, flight)
        arrival = crossing - style.early_s - abs(float(rng.normal(0.0, 0.008)))
        reach_time = arrival - t
        if reach_time < 0.4:
            raise StateError(f'the ball released at {release[0]:.3f} s lands {reach_time:.3f} s '
                             'after the follow-through: too short to reach down and back')
        bottom = _state(self._point(style.bottom), (float(rng.normal(-0.35, 0.06)), 0.0),
                        (0.0, float(rng.normal(10.0, 1.5))))
        down_time = reach_time * float(style.down_split + rng.normal(0.0, 0.02))
        curvature = style.curvature[0] * float(rng.uniform(0.6, 1.4))
        if fumble == 'detour':
            curvature += 0.08
        self.movements.append(_Movement(t, down_time, top, bottom, curvature=curvature))
        t += down_time
        down_end = self._first_sample_after(t)
        catch_state = _state(catch_point)
        curvature = style.curvature[1] * float(rng.uniform(0.6, 1.4))
        if fumble == 'overshoot':
            beyond = _state(catch_point + np.array([-0.045, 0.015]), (0.0, 0.0), (0.0, 0.0))
            first_time = 0.65 * (arrival - t)
            self.movements.append(_Movement(t, first_time, bottom, beyond, curvature=curvature))
            self.movements.append(_Movement(t + first_time, arrival - t - first_time, beyond,
                                            catch_state))
        else:
            self.movements.append(_Movement(t, arrival - t, bottom, catch_state,
                                            curvature=curvature))
        t = arrival
        catches = self._count('catch')
        # 4. Wait for the ball, give way under it, carry it back to the next starting point.
        hold = float(style.early_s + rng.uniform(0.02, 0.04))
        self.movements.append(_Movement(t, hold, catch_state, catch_state))
        t += hold
        self._advance(t)
        if self._count('catch') != catches + 1:
            raise StateError(f'the ball released at {release[0]:.3f} s was not caught')
        catch_end = self._last_event('catch')
        if catch_end <= down_end:
            raise StateError(f'the ball released at {release[0]:.3f} s was caught before the '
                             'hand reached the bottom point')
        back = self._duration(style.durations[2])
        give = np.array([0.0, -style.give * float(rng.uniform(0.7, 1.3))])
        curvature = -style.curvature[2] * float(rng.uniform(0.6, 1.4))
        if fumble == 'hesitation':
            # The hand stops moving sideways on the way while it keeps to the plain rise in z
            # (a second rise would end the phase early): two movements sharing that quintic.
            back *= 1.35
            plain = _Movement(t, back, catch_state, next_start).state_at(t + 0.6 * back)
            lagging = catch_state.p[0] + 0.45 * (next_start.p[0] - catch_state.p[0])
            pause = _State(np.array([lagging, plain.p[1]]), np.array([0.0, plain.v[1]]),
                           np.array([0.0, plain.a[1]]))
            self.movements.append(_Movement(t, 0.6 * back, catch_state, pause))
            self.movements.append(_Movement(t + 0.6 * back, 0.4 * back, pause, next_start))
            t += back
        else:
            self.movements.append(_Movement(t, back, catch_state, next_start,
                                            skew=style.return_skew, curvature=curvature,
                                            extra=[(_bump(3, 6), give)]))
            t += back
        self._advance(t)
        return_end = self._first_sample_after(t)
        return toss_end, down_end, catch_end, return_end
