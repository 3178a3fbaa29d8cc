"""A virtual person reaching in 3-D to targets in front of the body, some of which jump.

The person sits with the hand resting at a home point (frame ``world``: x forward, y to the
left, z up, the shoulder at the origin) and reaches to targets spread over a workspace in front
of the body, as in a centre-out experiment. A trial is:

1. rest: the hand holds still at home (physiological tremor, a slow postural drift) until
   the target appears (the go signal), and for a reaction time after it;
2. reach: a minimum-jerk movement to the target, with the person's style: a slightly curved
   path (a bow that depends linearly on the displacement), a slight skew of the bell-shaped
   speed profile, end-point scatter (more along the movement than across it) and a duration
   that grows with the distance (0.4 to 1.2 s, varying from trial to trial);
3. hold: the hand holds at the target;
4. return: back home, in the same way.

On a third of the trials (the double-step paradigm) the target jumps 100-300 ms after the
movement's onset, and after a latency of 100-150 ms the person superimposes a second
minimum-jerk movement, from the first target to the new one, on the first, which goes on
unchanged (Flash and Henis 1991): the path stays continuous in position, velocity and
acceleration, the speed profile gets a second hump or a shoulder, and the hand ends at the new
target. The hand's orientation turns with each movement (pronation/supination, wrist flexion
and deviation by a few tens of degrees, depending on where the target is), on the same
minimum-jerk timing.

Every movement is a sum of rest-to-rest :class:`~motion_model.sim.movement.Movement` s, so
the whole path is continuous up to acceleration. The tracker adds white noise and the odd
glitch (:class:`~motion_model.sim.tracker_noise.TrackerNoise`, as for the juggling
performer). The recording knows its ground truth: every movement's onset and offset (where its
true speed first exceeds and last falls below 5 % of its peak, the usual definition in
reaching studies), the target before and after each jump, the jump and correction times, and
the person's own corrected path. Everything is deterministic from the seed.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Any, Dict, List, NamedTuple, Sequence, Tuple

from motion_model.sim.errors import ParameterError, StateError
from motion_model.sim.movement import arc, Movement, state
from motion_model.sim.tracker_noise import TrackerNoise
import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ['PHASES', 'ONSET_FRACTION', 'ReachStyle', 'PhaseTruth', 'TrialTruth',
           'ReachingRecording', 'ReachingDemonstrator', 'angles_to_quaternion', 'truth_to_dict',
           'double_step_path']

FloatArray = NDArray[np.float64]
#: Phase names of the reaching task, in order (as in config/reaching_task.yaml).
PHASES = ('rest', 'reach', 'hold', 'return')
#: A movement's onset and offset in the ground truth: its true speed crosses this fraction of
#: its peak speed.
ONSET_FRACTION = 0.05
# The hand's state: x, y, z [m] and three angles [rad] (pronation, flexion, deviation).
_DIMS = 6
_POSITION = slice(0, 3)
_ANGLES = slice(3, 6)
# Reach durations [s]: the range of the issue (human reaches).
_DURATION_RANGE = (0.4, 1.2)
# A correction is a shorter movement; it still takes this long at least [s].
_MIN_CORRECTION_S = 0.3
# The ground truth's speed grid: finer than the tracker [Hz].
_TRUTH_RATE_HZ = 2000.0


@dataclass(frozen=True)
class ReachStyle:
    """
    A person's reaching style and the experiment's layout (SI units, angles in degrees).

    Attributes
    ----------
    home : tuple of float
        Where the hand rests ``(x, y, z)`` [m].
    home_sd : float
        Scatter of where the hand comes to rest at home [m].
    workspace_low, workspace_high : tuple of float
        The box the targets are drawn from, uniformly [m].
    duration_base_s, duration_per_m : float
        A movement over D metres takes ``(base + per_m D) exp(N(0, duration_cv))`` seconds,
        clipped to 0.4-1.2 s.
    duration_cv : float
        Its spread from trial to trial (log-normal).
    skew : float
        Skew of the speed profile (:class:`~motion_model.sim.movement.Movement`; positive: the
        peak a little early, as in human reaches).
    bow : tuple of float
        The path's bow at mid-movement per metre of displacement: to the right of the
        movement (horizontal) and upwards [m/m].
    bow_sd : float
        Its trial-to-trial scatter [m].
    end_sd_along, end_sd_across : float
        End-point scatter along and across the movement [m].
    rest_s, reaction_s, hold_s : tuple of float
        Uniform ranges [s]: rest at home before the go signal, reaction time after it, hold at
        the target.
    jump_after_onset_s : tuple of float
        A jump comes this long after the movement's onset [s] (uniform; at most 45 % of the
        movement's duration, so the correction overlaps the first movement).
    latency_s : tuple of float
        From the jump to the correction's start [s].
    jump_m : tuple of float
        Size of a jump [m]: mostly sideways (y), towards the workspace's middle, a little in z.
    tremor_m : float
        Amplitude of the physiological tremor (8-12 Hz) per axis [m].
    drift_m : float
        Amplitude of the slow postural drift (0.1-0.4 Hz) per axis [m].
    rest_angles : tuple of float
        The hand's orientation at home: pronation, flexion, deviation [deg].
    angle_gains : tuple of float
        Orientation at a target, from its offset from home: pronation per m of y (reaching to
        the left supinates), flexion per m of z (reaching up extends the wrist), deviation per
        m of y [deg/m].
    angle_sd : float
        Trial-to-trial scatter of each angle at a target [deg].

    """

    home: Tuple[float, float, float] = (0.30, 0.0, -0.25)
    home_sd: float = 0.004
    workspace_low: Tuple[float, float, float] = (0.48, -0.20, -0.12)
    workspace_high: Tuple[float, float, float] = (0.68, 0.20, 0.16)
    duration_base_s: float = 0.30
    duration_per_m: float = 1.2
    duration_cv: float = 0.12
    skew: float = 0.6
    bow: Tuple[float, float] = (0.05, 0.06)
    bow_sd: float = 0.003
    end_sd_along: float = 0.008
    end_sd_across: float = 0.005
    rest_s: Tuple[float, float] = (0.5, 1.0)
    reaction_s: Tuple[float, float] = (0.20, 0.32)
    hold_s: Tuple[float, float] = (0.35, 0.7)
    jump_after_onset_s: Tuple[float, float] = (0.10, 0.30)
    latency_s: Tuple[float, float] = (0.10, 0.15)
    jump_m: Tuple[float, float] = (0.08, 0.14)
    tremor_m: float = 0.0001
    drift_m: float = 0.001
    rest_angles: Tuple[float, float, float] = (-15.0, 10.0, 0.0)
    angle_gains: Tuple[float, float, float] = (-120.0, -70.0, 40.0)
    angle_sd: float = 3.0

    @classmethod
    def draw(cls, rng: np.random.Generator) -> ReachStyle:
        """Return a personal style: the defaults, the person's own habits perturbed by ``rng``."""
        base = cls()
        return cls(
            duration_base_s=base.duration_base_s * float(rng.uniform(0.9, 1.1)),
            duration_per_m=base.duration_per_m * float(rng.uniform(0.9, 1.1)),
            skew=float(base.skew + rng.normal(0.0, 0.2)),
            bow=(base.bow[0] * float(rng.uniform(0.7, 1.3)),
                 base.bow[1] * float(rng.uniform(0.7, 1.3))),
            rest_angles=(float(base.rest_angles[0] + rng.normal(0.0, 3.0)),
                         float(base.rest_angles[1] + rng.normal(0.0, 3.0)),
                         float(base.rest_angles[2] + rng.normal(0.0, 3.0))),
        )


class PhaseTruth(NamedTuple):
    """
    Ground truth of one phase instance.

    Attributes
    ----------
    phase : str
        Phase name.
    trial : int
        Trial (0-based).
    start_sample, end_sample : int
        First and last sample (shared with the neighbouring phases): a movement's onset and
        offset samples (see :data:`ONSET_FRACTION`).
    start_time, end_time : float
        Their times [s].
    outliers : tuple of str
        ``('glitch',)`` when a tracker glitch falls inside, else ``()``.

    """

    phase: str
    trial: int
    start_sample: int
    end_sample: int
    start_time: float
    end_time: float
    outliers: Tuple[str, ...]


class TrialTruth(NamedTuple):
    """
    Ground truth of one trial's reach (the return is in :attr:`ReachingRecording.truth`).

    Attributes
    ----------
    trial : int
        0-based.
    go_time : float
        When the target appeared [s].
    movement_start, movement_end : float
        The reach's first and last instant of motion [s] (the start of the first movement and
        the end of the last one).
    onset, offset : float
        Where its true speed first exceeds and last falls below 5 % of its peak [s] (for a
        jump, the onset is the first movement's: the jump is timed from it).
    peak_speed : float
        [m/s].
    target : ndarray, shape (3,)
        The target it was aimed at first [m].
    final_target : ndarray, shape (3,)
        The target at the end (``target`` unless it jumped) [m].
    end_point : ndarray, shape (3,)
        Where the hand came to rest (the final target plus the end-point scatter) [m].
    first_end_point : ndarray, shape (3,)
        Where the first movement alone would have ended [m].
    jumped : bool
        Whether the target jumped.
    jump_time, correction_start, correction_duration : float
        [s]; NaN without a jump.
    path_times : ndarray, shape (k,)
        Tracker sample times from the movement's start to its end [s].
    path : ndarray, shape (k, 3)
        The person's own path there, the movement without tremor and tracker noise [m]: for
        a jump, the corrected path.

    """

    trial: int
    go_time: float
    movement_start: float
    movement_end: float
    onset: float
    offset: float
    peak_speed: float
    target: FloatArray
    final_target: FloatArray
    end_point: FloatArray
    first_end_point: FloatArray
    jumped: bool
    jump_time: float
    correction_start: float
    correction_duration: float
    path_times: FloatArray
    path: FloatArray

    @property
    def latency(self) -> float:
        """Return the correction's latency after the jump [s] (NaN without a jump)."""
        return self.correction_start - self.jump_time


@dataclass(frozen=True, eq=False)
class ReachingRecording:
    """
    A recording of the virtual person: tracker samples, the world's targets, ground truth.

    Attributes
    ----------
    times : ndarray, shape (m,)
        Sample times [s], uniform at ``rate_hz``.
    positions : ndarray, shape (m, 3)
        Tracked hand positions ``[x, y, z]`` [m], with noise and glitches.
    orientations : ndarray, shape (m, 4)
        Tracked hand orientations, unit quaternions ``[x, y, z, w]`` (w > 0).
    targets : list of (float, ndarray (3,))
        The world's target messages: ``(time [s], point [m])`` when each target appears and
        when it jumps.
    truth : tuple of PhaseTruth
        Every complete phase instance, in time order.
    trials : tuple of TrialTruth
        Every trial's reach.
    glitch_samples : tuple of int
        Indices of the samples a tracker glitch displaced.
    clean_positions : ndarray, shape (m, 3)
        The hand's true positions [m] (tremor and drift included).
    clean_orientations : ndarray, shape (m, 4)
        Its true orientations.
    rate_hz : float
        [Hz].
    seed : int
        The seed it was made from.
    plan : object
        The movements the hand made (see :meth:`hand`).

    """

    times: FloatArray
    positions: FloatArray
    orientations: FloatArray
    targets: List[Tuple[float, FloatArray]]
    truth: Tuple[PhaseTruth, ...]
    trials: Tuple[TrialTruth, ...]
    glitch_samples: Tuple[int, ...]
    clean_positions: FloatArray
    clean_orientations: FloatArray
    rate_hz: float
    seed: int
    plan: _Plan

    def phase_truth(self, phase: str) -> List[PhaseTruth]:
        """Return the ground truth of the instances of ``phase``, in time order."""
        return [truth for truth in self.truth if truth.phase == phase]

    def hand(self, times: ArrayLike,
             uncorrected: int | None = None) -> Tuple[FloatArray, FloatArray, FloatArray]:
        """
        Return the hand's movement at any times: position, velocity, acceleration.

        Parameters
        ----------
        times : array_like, shape (k,)
            Increasing times [s].
        uncorrected : int, optional
            A trial whose correction to leave out: over that reach, the path it would have
            taken had its target not jumped (the first movement alone; later movements keep
            their displacements, so they are shifted by the correction).

        Returns
        -------
        p, v, a : ndarray, shape (k, 3)
            [m], [m/s], [m/s^2]: the movements alone, without tremor, drift or tracker noise.

        """
        t = np.asarray(times, dtype=float)
        if t.ndim != 1 or t.size == 0 or np.any(np.diff(t) <= 0.0):
            raise ParameterError('times: expected an increasing (k,) array [s]')
        left_out = self.plan.corrections.get(uncorrected) if uncorrected is not None else None
        if uncorrected is not None and left_out is None:
            raise ParameterError(f'uncorrected: trial {uncorrected!r} has no jump')
        chosen = [m for m in self.plan.movements if m is not left_out]
        p, v, a = self.plan.evaluate(t, chosen)
        return p[:, _POSITION], v[:, _POSITION], a[:, _POSITION]


def double_step_path(times: ArrayLike, start: ArrayLike, target: ArrayLike,
                     new_target: ArrayLike, jump_after_s: float,
                     style: ReachStyle = ReachStyle(), duration_s: float | None = None,
                     scale: float = 1.0, time_scale: float = 1.0
                     ) -> Tuple[FloatArray, FloatArray]:
    """
    Return the virtual person's hand for a double step: what they would do for the same jump.

    As :class:`ReachingDemonstrator` does it, without the trial-to-trial scatter: a
    minimum-jerk reach from ``start`` to ``target`` starting at time 0, and, the mean latency
    after the jump, a second one from ``target`` to ``new_target`` superimposed on it (Flash
    and Henis 1991), each with the style's skew and its mean duration for its distance.

    Parameters
    ----------
    times : array_like, shape (k,)
        Times after the reach's onset [s], increasing.
    start, target, new_target : array_like, shape (3,)
        The hand's start and the two targets [m].
    jump_after_s : float
        When the target jumped, after the onset [s].
    style : ReachStyle
        The person (durations, skew, latency).
    duration_s : float, optional
        The first movement's duration [s]; default the style's mean for its distance.
    scale, time_scale : float
        A retargeted task's: its lengths are the person's times ``scale``, its durations (and
        the latency) times ``time_scale``.

    Returns
    -------
    positions, velocities : ndarray, shape (k, 3)
        [m], [m/s].
    """
    t = np.asarray(times, dtype=float)
    p0, p1, p2 = (np.asarray(v, dtype=float).reshape(3) for v in (start, target, new_target))

    def mean_duration(distance: float, low: float) -> float:
        value = style.duration_base_s + style.duration_per_m * distance / scale
        return time_scale * float(np.clip(value, low, _DURATION_RANGE[1]))

    first_s = (mean_duration(float(np.linalg.norm(p1 - p0)), _DURATION_RANGE[0])
               if duration_s is None else float(duration_s))
    plan = _Plan(np.concatenate([p0, np.zeros(3)]))
    zeros = np.zeros(3)
    plan.add(0.0, first_s, np.concatenate([p1 - p0, zeros]), style.skew)
    latency = time_scale * 0.5 * (style.latency_s[0] + style.latency_s[1])
    plan.add(jump_after_s + latency, mean_duration(float(np.linalg.norm(p2 - p1)),
                                                   _MIN_CORRECTION_S),
             np.concatenate([p2 - p1, zeros]), style.skew)
    p, v, _ = plan.evaluate(t)
    return p[:, _POSITION], v[:, _POSITION]


def angles_to_quaternion(angles: ArrayLike) -> FloatArray:
    """
    Return the hand's orientation for its angles, as unit quaternions ``[x, y, z, w]``.

    Parameters
    ----------
    angles : array_like, shape (..., 3)
        Pronation (about x, the forearm), flexion (about y), deviation (about z) [rad]; the
        rotation is ``Rz(deviation) Ry(flexion) Rx(pronation)``.

    Returns
    -------
    ndarray, shape (..., 4)
        With w > 0 for angles within +-90 degrees.

    """
    a = np.asarray(angles, dtype=float)
    half = 0.5 * a
    cr, sr = np.cos(half[..., 0]), np.sin(half[..., 0])
    cp, sp = np.cos(half[..., 1]), np.sin(half[..., 1])
    cy, sy = np.cos(half[..., 2]), np.sin(half[..., 2])
    return np.stack([sr * cp * cy - cr * sp * sy,
                     cr * sp * cy + sr * cp * sy,
                     cr * cp * sy - sr * sp * cy,
                     cr * cp * cy + sr * sp * sy], axis=-1)


class _Plan:
    """The hand's movements: a start state plus rest-to-rest movements, summed."""

    def __init__(self, start: FloatArray) -> None:
        self.start = start.copy()
        self.movements: List[Movement] = []
        self.corrections: Dict[int, Movement] = {}   # trial -> its jump's second movement
        self._finals: List[FloatArray] = []   # each movement's end position (6,)
        self.end = start.copy()          # where the hand is once every movement is done

    def add(self, t0: float, duration: float, displacement: FloatArray, skew: float,
            bow: FloatArray | None = None) -> Movement:
        extra = [] if bow is None else [(arc(), bow)]
        movement = Movement(t0, duration, state(np.zeros(_DIMS)), state(displacement),
                            skew=skew, extra=extra)
        self.movements.append(movement)
        self._finals.append(movement.evaluate(np.array([movement.t1]))[0][0])
        self.end = self.end + displacement
        return movement

    def evaluate(self, t: FloatArray,
                 movements: Sequence[Movement] | None = None) -> Tuple[FloatArray, ...]:
        """Return the state (p, v, a), each (k, 6), of the start plus ``movements`` (all).

        ``t`` (k,) must increase.
        """
        p = np.tile(self.start, (t.shape[0], 1))
        v = np.zeros_like(p)
        a = np.zeros_like(p)
        chosen = self.movements if movements is None else movements
        for movement, final in zip(self.movements, self._finals):
            if movement not in chosen or t[-1] <= movement.t0:
                continue
            # Zero before its start (it starts from rest at zero), its end state after.
            first, last = np.searchsorted(t, [movement.t0, movement.t1], side='right')
            if last > first:
                mp, mv, ma = movement.evaluate(t[first:last])
                p[first:last] += mp
                v[first:last] += mv
                a[first:last] += ma
            p[last:] += final
        return p, v, a


def _speed_crossings(plan: _Plan, movements: Sequence[Movement], t_from: float,
                     t_to: float) -> Tuple[float, float, float]:
    """Onset, offset [s] and peak speed [m/s] of the sum of ``movements`` alone."""
    grid = np.arange(t_from, t_to + 0.5 / _TRUTH_RATE_HZ, 1.0 / _TRUTH_RATE_HZ)
    velocity = np.zeros((grid.shape[0], 3))
    for movement in movements:
        velocity += movement.evaluate_held(grid)[1][:, _POSITION]
    speed = np.linalg.norm(velocity, axis=1)
    peak = float(speed.max())
    above = np.flatnonzero(speed >= ONSET_FRACTION * peak)
    return float(grid[above[0]]), float(grid[above[-1]]), peak


class ReachingDemonstrator:
    """
    A virtual person reaching to targets in front of a tracker.

    Parameters
    ----------
    seed : int
        Seeds the style, the trials, the tremor, the tracker noise and its glitches.
    rate_hz : float
        Tracker sample rate [Hz] (the Polhemus LIBERTY's 240 by default).
    noise_m : float
        Tracker white noise per coordinate [m].
    angle_noise_deg : float
        Tracker white noise of each orientation angle [deg].
    glitch_rate_hz : float
        Expected tracker glitches per second.
    jump_fraction : float
        Share of the trials whose target jumps (rounded; a third by default).
    style : ReachStyle, optional
        Default :meth:`ReachStyle.draw` from the seed.

    """

    def __init__(self, seed: int = 0, rate_hz: float = 240.0, noise_m: float = 0.0005,
                 angle_noise_deg: float = 0.1, glitch_rate_hz: float = 0.05,
                 jump_fraction: float = 1.0 / 3.0, style: ReachStyle | None = None) -> None:
        if not (math.isfinite(rate_hz) and rate_hz > 0.0):
            raise ParameterError(f'rate_hz: expected > 0, got {rate_hz}')
        for name, value in (('noise_m', noise_m), ('angle_noise_deg', angle_noise_deg),
                            ('glitch_rate_hz', glitch_rate_hz)):
            if not (math.isfinite(value) and value >= 0.0):
                raise ParameterError(f'{name}: expected >= 0, got {value}')
        if not 0.0 <= jump_fraction <= 1.0:
            raise ParameterError(f'jump_fraction: expected a fraction in [0, 1], got '
                                 f'{jump_fraction}')
        self.seed = int(seed)
        self.rate_hz = float(rate_hz)
        self.noise_m = float(noise_m)
        self.angle_noise_deg = float(angle_noise_deg)
        self.glitch_rate_hz = float(glitch_rate_hz)
        self.jump_fraction = float(jump_fraction)
        self.style = style if style is not None else ReachStyle.draw(
            np.random.default_rng([self.seed, 0]))

    def reach(self, n_trials: int) -> ReachingRecording:
        """
        Record ``n_trials`` trials.

        The recording starts with the hand coming up from the lap to home (so a segmenter
        synchronised on the end of 'return' starts with the first rest) and ends with the
        hand resting at home after the last return, so it holds ``n_trials`` complete instances
        of every phase.

        Parameters
        ----------
        n_trials : int
            >= 1.

        Returns
        -------
        ReachingRecording

        """
        if isinstance(n_trials, bool) or not isinstance(n_trials, int) or n_trials < 1:
            raise ParameterError(f'n_trials: expected an integer >= 1, got {n_trials!r}')
        return _Session(self, n_trials).run()


class _Session:
    """One recording: plans every movement, then samples the hand through the tracker."""

    def __init__(self, person: ReachingDemonstrator, n_trials: int) -> None:
        self.person = person
        self.style = person.style
        self.n_trials = n_trials
        self.rng = np.random.default_rng([person.seed, 1])
        self.dt = 1.0 / person.rate_hz
        home = self._home()
        lap = home.copy()
        lap[_POSITION] += np.array([-0.06, 0.04, -0.15])
        lap[_ANGLES] += np.radians([10.0, -10.0, 0.0])
        self.plan = _Plan(lap)

    # -- draws ------------------------------------------------------------------------------
    def _home(self) -> FloatArray:
        style = self.style
        point = np.zeros(_DIMS)
        point[_POSITION] = np.array(style.home) + self.rng.normal(0.0, style.home_sd, 3)
        point[_ANGLES] = np.radians(np.array(style.rest_angles)
                                    + self.rng.normal(0.0, 0.5 * style.angle_sd, 3))
        return point

    def _duration(self, distance: float, low: float = _DURATION_RANGE[0]) -> float:
        style = self.style
        mean = style.duration_base_s + style.duration_per_m * distance
        value = mean * float(np.exp(self.rng.normal(0.0, style.duration_cv)))
        return float(np.clip(value, low, _DURATION_RANGE[1]))

    def _at_target(self, target: FloatArray, start: FloatArray) -> FloatArray:
        """Return the hand's state at rest on ``target`` from ``start``: scatter, angles."""
        style = self.style
        direction = target - start[_POSITION]
        direction /= float(np.linalg.norm(direction))
        across = self.rng.normal(0.0, style.end_sd_across, 3)
        across -= direction * float(across @ direction)
        end = np.zeros(_DIMS)
        end[_POSITION] = (target + direction * self.rng.normal(0.0, style.end_sd_along)
                          + across)
        offset = target - np.array(style.home)
        gains = np.array(style.angle_gains)
        end[_ANGLES] = np.radians(np.array(style.rest_angles)
                                  + gains * offset[[1, 2, 1]]
                                  + self.rng.normal(0.0, style.angle_sd, 3))
        return end

    def _bow(self, displacement: FloatArray) -> FloatArray:
        """Return the path's bow at mid-movement (6,): linear in the displacement, scattered."""
        style = self.style
        d = displacement[_POSITION]
        up = np.array([0.0, 0.0, 1.0])
        right = np.cross(d, up)          # horizontal, to the right of the movement
        bow = np.zeros(_DIMS)
        bow[_POSITION] = (style.bow[0] * right + style.bow[1] * np.linalg.norm(d[:2]) * up
                          + self.rng.normal(0.0, style.bow_sd, 3))
        return bow

    def _jump(self, target: FloatArray) -> FloatArray:
        """Return a jumped target: mostly sideways, towards the workspace's middle."""
        style = self.style
        low, high = np.array(style.workspace_low), np.array(style.workspace_high)
        middle = 0.5 * (low + high)
        size = float(self.rng.uniform(*style.jump_m))
        side = 1.0 if target[1] < middle[1] else -1.0
        direction = np.array([0.0, side, float(self.rng.normal(0.0, 0.3))])
        return target + size * direction / float(np.linalg.norm(direction))

    # -- the recording ----------------------------------------------------------------------
    def run(self) -> ReachingRecording:
        style = self.style
        rng = self.rng
        plan = self.plan
        boundaries: List[Tuple[str, int, int, int]] = []    # phase, trial, samples
        # Lead-in: resting on the lap, then up to home (a return, so the segmenter
        # synchronises on its end).
        t = 0.5
        home = self._home()
        lead = plan.add(t, 0.8, home - plan.end, style.skew)
        previous_offset = self._offset_sample(_speed_crossings(plan, [lead], lead.t0,
                                                               lead.t1)[1])
        t = lead.t1
        n_jumps = int(round(self.person.jump_fraction * self.n_trials))
        jumped = {int(i) for i in rng.choice(self.n_trials, size=n_jumps, replace=False)}
        targets: List[Tuple[float, FloatArray]] = []
        trials: List[TrialTruth] = []
        for trial in range(self.n_trials):
            go = t + float(rng.uniform(*style.rest_s))
            t0 = go + float(rng.uniform(*style.reaction_s))
            target = np.array(style.workspace_low) + rng.uniform(0.0, 1.0, 3) * (
                np.array(style.workspace_high) - np.array(style.workspace_low))
            targets.append((go, target.copy()))
            start = plan.end.copy()
            end = self._at_target(target, start)
            displacement = end - start
            duration = self._duration(float(np.linalg.norm(displacement[_POSITION])))
            first = plan.add(t0, duration, displacement, style.skew, self._bow(displacement))
            parts = [first]
            onset, offset, peak = _speed_crossings(plan, parts, t0, first.t1)
            jump_time = correction_start = correction_duration = math.nan
            final_target = target
            if trial in jumped:
                latest = min(style.jump_after_onset_s[1], 0.45 * duration)
                jump_time = onset + float(rng.uniform(style.jump_after_onset_s[0], latest))
                final_target = self._jump(target)
                targets.append((jump_time, final_target.copy()))
                correction_start = jump_time + float(rng.uniform(*style.latency_s))
                new_end = self._at_target(final_target, end)
                # The correction moves only the end point (the hand's orientation at the new
                # target included); the first movement goes on unchanged.
                correction = new_end - end
                correction_duration = self._duration(
                    float(np.linalg.norm(correction[_POSITION])), low=_MIN_CORRECTION_S)
                parts.append(plan.add(correction_start, correction_duration, correction,
                                      style.skew))
                plan.corrections[trial] = parts[-1]
                # The onset stays the first movement's: the jump is timed from it, and the
                # correction only comes later.
                _, offset, peak = _speed_crossings(plan, parts, t0, max(m.t1 for m in parts))
                end = new_end
            movement_end = max(m.t1 for m in parts)
            path_times = np.arange(math.ceil(t0 / self.dt - 1e-9),
                                   math.floor(movement_end / self.dt + 1e-9) + 1,
                                   dtype=float) * self.dt
            path = plan.evaluate(path_times)[0][:, _POSITION]
            trials.append(TrialTruth(
                trial, go, t0, movement_end, onset, offset, peak, target, final_target,
                end[_POSITION].copy(), (start + displacement)[_POSITION].copy(),
                trial in jumped, jump_time, correction_start, correction_duration,
                path_times, path))
            boundaries.append(('rest', trial, previous_offset, self._onset_sample(onset)))
            boundaries.append(('reach', trial, self._onset_sample(onset),
                               self._offset_sample(offset)))
            # Hold, then back home.
            t_back = movement_end + float(rng.uniform(*style.hold_s))
            home = self._home()
            back = home - plan.end
            returning = plan.add(t_back, self._duration(float(np.linalg.norm(back[_POSITION]))),
                                 back, style.skew, self._bow(back))
            back_onset, back_offset, _ = _speed_crossings(plan, [returning], returning.t0,
                                                          returning.t1)
            boundaries.append(('hold', trial, self._offset_sample(offset),
                               self._onset_sample(back_onset)))
            boundaries.append(('return', trial, self._onset_sample(back_onset),
                               self._offset_sample(back_offset)))
            previous_offset = self._offset_sample(back_offset)
            t = returning.t1
        # Tail: the hand rests at home long enough for the last return to end.
        return self._sample(t + 0.5, boundaries, targets, trials)

    def _sample(self, until: float, boundaries: Sequence[Tuple[str, int, int, int]],
                targets: List[Tuple[float, FloatArray]],
                trials: List[TrialTruth]) -> ReachingRecording:
        """Sample the hand through the tracker up to ``until`` and assemble the truth."""
        person = self.person
        count = int(math.ceil(until / self.dt))
        times = np.arange(count, dtype=float) * self.dt
        hand = self.plan.evaluate(times)[0] + self._tremor(times)
        clean_positions = hand[:, _POSITION]
        tracker = TrackerNoise(person.noise_m, person.glitch_rate_hz, self.dt,
                               np.random.default_rng([person.seed, 2]))
        positions, glitched = tracker.measure(clean_positions)
        angle_rng = np.random.default_rng([person.seed, 3])
        measured_angles = hand[:, _ANGLES] + angle_rng.normal(
            0.0, math.radians(person.angle_noise_deg), (count, 3))
        glitches = tuple(int(i) for i in np.flatnonzero(glitched))
        glitch_set = set(glitches)
        truth = []
        for phase, trial, first, last in boundaries:
            if last >= count:
                raise StateError(f'internal: the recording ends at {until:.3f} s, before the '
                                 f'{phase} of trial {trial} does')
            flags: Tuple[str, ...] = (
                ('glitch',) if any(first <= g <= last for g in glitch_set) else ())
            truth.append(PhaseTruth(phase, trial, first, last, first * self.dt,
                                    last * self.dt, flags))
        return ReachingRecording(
            times=times, positions=positions,
            orientations=angles_to_quaternion(measured_angles), targets=targets,
            truth=tuple(truth), trials=tuple(trials), glitch_samples=glitches,
            clean_positions=clean_positions,
            clean_orientations=angles_to_quaternion(hand[:, _ANGLES]),
            rate_hz=person.rate_hz, seed=person.seed, plan=self.plan)

    def _onset_sample(self, t: float) -> int:
        """Return the first sample at or after an onset at ``t``."""
        return int(math.ceil(t / self.dt - 1e-9))

    def _offset_sample(self, t: float) -> int:
        """Return the first sample after an offset at ``t`` (the last instant above)."""
        return int(math.floor(t / self.dt + 1e-9)) + 1

    def _tremor(self, times: FloatArray) -> FloatArray:
        """Return the physiological tremor (8-12 Hz) and postural drift (0.1-0.4 Hz), (m, 6)."""
        style = self.style
        rng = np.random.default_rng([self.person.seed, 4])
        out = np.zeros((times.shape[0], _DIMS))
        for axis in range(_DIMS):
            scale = 1.0 if axis < 3 else 0.01 / 0.001    # angles: ~0.6 deg of drift
            for amplitude, band in ((style.tremor_m, (8.0, 12.0)),
                                    (style.drift_m, (0.1, 0.4))):
                for _ in range(3):
                    frequency = float(rng.uniform(*band))
                    phase = float(rng.uniform(0.0, 2.0 * math.pi))
                    out[:, axis] += (scale * amplitude / math.sqrt(3.0)
                                     * np.sin(2.0 * math.pi * frequency * times + phase))
        return out


def truth_to_dict(recording: ReachingRecording) -> Dict[str, Any]:
    """
    Return the ground truth as plain data (for the bag's sidecar JSON file).

    Times are rounded to 1 us, positions to 10 um.

    Returns
    -------
    dict
        ``phases``: per phase instance its name, trial, start and end time [s] and outliers;
        ``trials``: per trial the go signal, movement start and end, onset and offset [s],
        peak speed [m/s], target, final target, end point [m], and for a jump its time, the
        correction's start and duration, the latency [s] and the person's corrected path
        (``path_start_s``, ``path_rate_hz``, ``path`` [[x, y, z], ...] [m]); ``glitches``:
        the displaced samples' times [s].

    """
    def point(values: FloatArray) -> List[float]:
        return [round(float(v), 5) for v in values]

    def seconds(value: float) -> float | None:
        return None if math.isnan(value) else round(float(value), 6)

    trials = []
    for trial in recording.trials:
        item: Dict[str, Any] = {
            'trial': trial.trial, 'go_s': seconds(trial.go_time),
            'movement_start_s': seconds(trial.movement_start),
            'movement_end_s': seconds(trial.movement_end), 'onset_s': seconds(trial.onset),
            'offset_s': seconds(trial.offset), 'peak_speed_m_s': round(trial.peak_speed, 4),
            'target': point(trial.target), 'final_target': point(trial.final_target),
            'end_point': point(trial.end_point), 'jumped': trial.jumped}
        if trial.jumped:
            item.update({
                'jump_s': seconds(trial.jump_time),
                'correction_start_s': seconds(trial.correction_start),
                'correction_duration_s': seconds(trial.correction_duration),
                'latency_s': seconds(trial.latency),
                'first_end_point': point(trial.first_end_point),
                'path_start_s': seconds(float(trial.path_times[0])),
                'path_rate_hz': recording.rate_hz,
                'path': [point(row) for row in trial.path]})
        trials.append(item)
    return {
        'onset_fraction': ONSET_FRACTION,
        'phases': [{'phase': t.phase, 'trial': t.trial, 'start_s': seconds(t.start_time),
                    'end_s': seconds(t.end_time), 'outliers': list(t.outliers)}
                   for t in recording.truth],
        'trials': trials,
        'glitches_s': [seconds(float(recording.times[i])) for i in recording.glitch_samples],
    }
