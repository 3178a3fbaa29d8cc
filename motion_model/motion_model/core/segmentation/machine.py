"""The phase state machine: one sample in, phase boundaries and finished segments out.

The same :meth:`PhaseStateMachine.update` serves a live pose stream (the ``phase_segmenter``
node, the ``trajectory_server`` feeding the arm's pose or its own setpoints) and a recording
(:func:`~motion_model.core.segmentation.offline.segment_recording` gives the segments it
finds in every sample, computed over the whole recording at once), so a model is trained on
exactly the segments the robot later detects. The machine is a pure function of the samples,
events, targets and durations fed to it: no clock, no I/O. What a criterion asks of one
sample's estimate is written once, below (``_acceleration_below`` ...), for a sample here and
for a whole recording there.

Phases follow each other: the sample on which a phase ends is the last sample of its segment
and the first of the next phase's, so the end conditions of one phase are the start conditions
of the next. The speed criteria (``speed_above``, ``speed_below``) look at the filter's
velocity at the middle of its window (symmetric: no overshoot when the hand stops), which is
known half a window late, and their hold makes them wait ``hold_s`` more; they end the phase on
the first sample of the hold. The machine then ends the phase on that earlier sample and feeds
the samples after it to the next phase, all within the :meth:`PhaseStateMachine.update` of the
sample that completed the hold, so a recording and a live stream are cut on the same samples.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass
import math
from typing import (Any, Callable, Deque, Dict, Iterable, List, Mapping, NamedTuple, Sequence,
                    Tuple)

from motion_model.core.segmentation.errors import SampleError, TaskSpecError
from motion_model.core.segmentation.filter import (CausalDifferentiator, check_position,
                                                   KinematicEstimate)
from motion_model.core.segmentation.spec import (AccelerationBelow, COMPONENTS, Criterion,
                                                 EventCriterion, PhaseSpec, PositionReached,
                                                 SpeedAbove, SpeedBelow, TaskSpec, TauComplete,
                                                 Timeout, VelocitySignChange)
import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ['Boundary', 'Segment', 'PhaseStateMachine', 'START', 'END', 'SYNCHRONISING',
           'RUNNING', 'FINISHED']

FloatArray = NDArray[np.float64]
START = 'start'
END = 'end'
SYNCHRONISING = 'synchronising'
RUNNING = 'running'
FINISHED = 'finished'
_AXIS = {c: i for i, c in enumerate(COMPONENTS)}
_TIME_EPS = 1e-9


@dataclass(frozen=True, eq=False)
class Boundary:
    """
    A phase started or ended (a ``PhaseEvent``).

    Attributes
    ----------
    phase : str
        Phase name.
    kind : str
        ``'start'`` or ``'end'``.
    index : int
        Segment index: running count of phase instances since the last reset (0-based).
    time : float
        Time of the boundary sample [s].
    sample : int
        Index of the boundary sample among those fed since the last reset.
    reason : str
        The criterion that fired (``'acceleration_below'``, ``'event:catch'``, ...), followed
        by ``'+target_moved:<target>'`` when a target of the phase's ``invalid_if_moved``
        moved during it; ``''`` for a start.
    valid : bool
        End: whether the segment is a demonstration of the phase (the criterion's ``valid``,
        and no target of ``invalid_if_moved`` moved); start: True.
    position : ndarray, shape (3,)
        The boundary sample [m] (the filter's estimate if the sample was gated as a glitch).
    velocity : ndarray, shape (3,)
        The filter's velocity estimate there [m/s].
    condition_names : tuple of str
        The phase's condition names, in model order.
    conditions : ndarray, shape (q,)
        Their values; at a start, those not known yet (``end.*``) are NaN.

    """

    phase: str
    kind: str
    index: int
    time: float
    sample: int
    reason: str
    valid: bool
    position: FloatArray
    velocity: FloatArray
    condition_names: Tuple[str, ...]
    conditions: FloatArray


@dataclass(frozen=True, eq=False)
class Segment:
    """
    A finished phase instance: one demonstration, with its samples and conditions.

    Attributes
    ----------
    phase : str
        Phase name.
    index : int
        Segment index (as in :class:`Boundary`).
    times : ndarray, shape (m,)
        Sample times [s] (absolute, as fed).
    positions : ndarray, shape (m, d)
        Samples of the phase's variables [m], as measured (glitches included, see
        ``outliers``).
    variable_names : tuple of str
        The d variables, e.g. ``('x', 'z')``.
    condition_names : tuple of str
        The q condition names.
    conditions : ndarray, shape (q,)
        Conditions Q: ``start.<v>`` / ``end.<v>`` are the first and last samples (the filter's
        estimate where such a sample is a gated glitch); ``<target>.<c>`` the target at the end
        (NaN when never set).
    reason : str
        The end criterion that fired (as in :class:`Boundary`).
    valid : bool
        Whether it is a demonstration of the phase (False after a timeout, a criterion
        declared ``valid: false``, or a move of a target of ``invalid_if_moved``).
    start_sample, end_sample : int
        Indices of the first and last sample among those fed since the last reset.
    outliers : tuple of int
        Indices into ``times`` of the samples the filter gated as tracker glitches.

    """

    phase: str
    index: int
    times: FloatArray
    positions: FloatArray
    variable_names: Tuple[str, ...]
    condition_names: Tuple[str, ...]
    conditions: FloatArray
    reason: str
    valid: bool
    start_sample: int
    end_sample: int
    outliers: Tuple[int, ...]

    @property
    def duration(self) -> float:
        """Return the duration T [s]."""
        return float(self.times[-1] - self.times[0])


Output = Boundary | Segment


class _Sample(NamedTuple):
    time: float
    position: FloatArray     # as measured
    estimate: KinematicEstimate
    number: int              # index among the samples fed since the last reset
    events: frozenset[str]   # the world events that came with it


class _Hold:
    """A speed criterion's state in one phase instance: the running peak, the open hold."""

    def __init__(self) -> None:
        self.peak = 0.0
        self.start: _Sample | None = None
        self.last_time = -math.inf       # the newest window middle already looked at


class _TargetLog:
    """
    The targets' values sample by sample, as far back as the running phase's first sample.

    A target set between two samples holds from the later one on. A criterion with a hold
    ends a phase on an earlier sample than the newest, so the conditions and the moves of a
    segment are read from this log at its own samples, not from the latest values.
    """

    def __init__(self, initial: Mapping[str, FloatArray | None]) -> None:
        self.base: Dict[str, FloatArray | None] = dict(initial)
        self.changes: List[Tuple[int, str, FloatArray | None]] = []

    def record(self, from_sample: int, name: str, value: FloatArray | None) -> None:
        self.changes.append((from_sample, name, value))

    def value_at(self, name: str, sample: int) -> FloatArray | None:
        value = self.base.get(name)
        for from_sample, changed, new in self.changes:
            if from_sample > sample:
                break
            if changed == name:
                value = new
        return value

    def moved(self, name: str, first: int, last: int) -> bool:
        """Whether target ``name`` took another value after sample ``first`` up to ``last``."""
        value = self.value_at(name, first)
        for from_sample, changed, new in self.changes:
            if from_sample > last:
                break
            if changed != name or from_sample <= first:
                continue
            if not _same_point(value, new):
                return True
            value = new
        return False

    def forget_before(self, sample: int) -> None:
        """Fold the changes up to ``sample`` into the base values."""
        keep = 0
        while keep < len(self.changes) and self.changes[keep][0] <= sample:
            _, name, value = self.changes[keep]
            self.base[name] = value
            keep += 1
        del self.changes[:keep]


def _same_point(a: FloatArray | None, b: FloatArray | None) -> bool:
    if a is None or b is None:
        return a is None and b is None
    return bool(np.array_equal(a, b, equal_nan=True))


# -- what the criteria ask of a sample's estimate: one sample here, all of a recording offline --
# ``estimate`` arrays are (3,) for a sample or (m, 3) for a recording; the results are a bool or
# an (m,) bool array.
Value = Any


def _acceleration_below(criterion: AccelerationBelow, acceleration: FloatArray,
                        velocity: FloatArray) -> Value:
    axis = _AXIS[criterion.component]
    fires = acceleration[..., axis] < criterion.threshold
    if criterion.min_velocity is not None:
        fires = fires & (velocity[..., axis] >= criterion.min_velocity)
    return fires


def _sign_arms(criterion: VelocitySignChange, velocity: FloatArray) -> Value:
    """Whether the velocity is beyond ``min_speed`` on the side the criterion starts from."""
    value = velocity[..., _AXIS[criterion.component]]
    if criterion.direction == 'negative_to_positive':
        return value < -criterion.min_speed
    return value > criterion.min_speed


def _sign_fires(criterion: VelocitySignChange, velocity: FloatArray) -> Value:
    """Whether the velocity is on the side the criterion turns to."""
    value = velocity[..., _AXIS[criterion.component]]
    return value > 0.0 if criterion.direction == 'negative_to_positive' else value < 0.0


def _norm(vector: FloatArray, axes: Sequence[int]) -> Value:
    """Return the norm of ``vector`` over ``axes``, summed in that order."""
    total: Value = 0.0
    for axis in axes:
        total = total + vector[..., axis] * vector[..., axis]
    return np.sqrt(total)


def _speed(criterion: SpeedAbove | SpeedBelow, phase: PhaseSpec,
           velocity: FloatArray) -> Value:
    return _norm(velocity, [_AXIS[c] for c in (criterion.components or phase.variables)])


def _within(criterion: PositionReached, position: FloatArray, point: FloatArray) -> Value:
    """Whether ``position`` is within the radius of ``point`` (False where a coordinate is NaN)."""
    axes = [_AXIS[c] for c in criterion.components]
    return _norm(position - point, axes) <= criterion.radius


def _initial_targets(spec: TaskSpec) -> Dict[str, FloatArray | None]:
    """Return the targets before any is set: the task's fixed ones, the criteria's points."""
    targets: Dict[str, FloatArray | None] = {}
    for name, point in spec.targets.items():
        targets[name] = None if point is None else np.array(point, dtype=float)
    for phase_spec in spec.phases:
        for criterion in phase_spec.criteria('position_reached'):
            if isinstance(criterion, PositionReached) and criterion.target == phase_spec.name:
                targets[phase_spec.name] = np.array(criterion.point, dtype=float)
    return targets


def _target_names(spec: TaskSpec, name: str) -> List[str]:
    """Return the targets a name sets: itself, or a phase's position_reached targets."""
    if name in spec.targets:
        return [name]
    if name in spec.phase_names:
        names = [c.target for c in spec.phase(name).end if isinstance(c, PositionReached)]
        if not names:
            raise TaskSpecError(f'task {spec.name!r}: phase {name!r} has no '
                                'position_reached criterion, so no target to set')
        return names
    raise TaskSpecError(f'task {spec.name!r}: no target or phase named {name!r}; '
                        f'targets: {", ".join(spec.targets) or "none"}; '
                        f'phases: {", ".join(spec.phase_names)}')


def _target_point(name: str, point: ArrayLike | Mapping[str, float]) -> FloatArray:
    """Return a target's point ``[x, y, z]`` (NaN where a mapping leaves a coordinate out)."""
    if isinstance(point, Mapping):
        unknown = sorted(set(point) - set(COMPONENTS))
        if unknown:
            raise SampleError(f'target {name!r}: unknown components {", ".join(unknown)}; '
                              'expected x, y, z')
        values = np.array([float(point.get(c, math.nan)) for c in COMPONENTS])
        if not np.all(np.isfinite(values[~np.isnan(values)])):
            raise SampleError(f'target {name!r}: expected finite values, got {dict(point)}')
        return values
    return check_position(point, f'target {name!r}')


def _condition_values(phase: PhaseSpec, first: FloatArray, last: FloatArray | None,
                      target_at: Callable[[str], FloatArray | None]) -> FloatArray:
    """
    Return a phase's conditions.

    ``first`` and ``last`` are the boundary samples' positions (``last`` None at a start: the
    ``end.*`` conditions are NaN), ``target_at`` gives a target's point at the boundary.
    """
    values = np.full(len(phase.conditions), math.nan)
    for i, name in enumerate(phase.conditions):
        prefix, _, component = name.rpartition('.')
        axis = _AXIS.get(component)
        if prefix == 'start' and axis is not None:
            values[i] = first[axis]
        elif prefix == 'end' and axis is not None:
            if last is not None:
                values[i] = last[axis]
        else:
            point = target_at(prefix)
            if point is not None and axis is not None:
                values[i] = point[axis]
    return values


class PhaseStateMachine:
    """
    Detects a task's phases in a stream of position samples.

    Parameters
    ----------
    spec : TaskSpec
        The task.
    synchronise : bool, optional
        Before the first phase, wait for the last phase's end (its kinematic and event
        criteria), so a recording that starts anywhere yields whole phases only. Default: True
        for a cyclic task. False starts ``start_phase`` at the first sample (what an executor
        such as the trajectory server wants).
    start_phase : str, optional
        Phase to start in (default the first).

    Notes
    -----
    Per sample, the current phase's end criteria are tried in their declared order, after the
    phase has lasted ``min_duration_s`` (a timeout is tried at once); the first that fires ends
    the phase. An event counts for the phase it arrives in: one that arrives before
    ``min_duration_s`` ends the phase at the first sample after it (a ball caught early is
    still caught), and one that arrives in another phase is not carried over.
    Kinematic criteria (acceleration, velocity sign, position, speed) wait until the filter is
    ready, ``0.8 * window_s`` after the first sample or a restart. A ``position_reached``
    criterion whose target is unknown (runtime target never set) and ``tau_complete`` without a
    duration never fire. A speed criterion judges the sample at the middle of the filter's
    window (half a window back), from the phase's first sample on; its hold begins on a
    sample after the first and at least ``min_duration_s`` into the phase (so a phase has two
    samples at least), and when it completes, the phase ends
    on the hold's first sample (see the module docstring): a boundary is announced about
    ``hold_s + window_s / 2`` after its time.

    """

    def __init__(self, spec: TaskSpec, synchronise: bool | None = None,
                 start_phase: str | None = None) -> None:
        if synchronise is None:
            synchronise = spec.cyclic
        if synchronise and not spec.cyclic:
            raise TaskSpecError(f'task {spec.name!r} is not cyclic: there is no last phase to '
                                'synchronise on; use synchronise=False')
        self.spec = spec
        self._synchronise = synchronise
        self._start_index = 0 if start_phase is None else spec.index(start_phase)
        # The speed criteria judge the velocity at the filter window's middle.
        self._filter = CausalDifferentiator(spec.filter_spec, centre=any(
            isinstance(c, (SpeedAbove, SpeedBelow)) for p in spec.phases for c in p.end))
        self.reset()

    # -- lifecycle --------------------------------------------------------------------------
    def reset(self, phase: str | None = None) -> None:
        """
        Forget every sample, target and duration.

        Parameters
        ----------
        phase : str, optional
            Start this phase at the next sample, without synchronising. Default: as
            configured in the constructor.

        """
        self._filter.reset()
        self._sample_count = 0
        self._start_sample = 0
        self._segment_index = 0
        self._samples: List[_Sample] = []
        self._start_time = math.nan
        self._duration: float | None = None
        self._armed: Dict[int, bool] = {}
        self._holds: Dict[int, _Hold] = {}
        self._phase_events: frozenset[str] = frozenset()   # events seen in the running phase
        self._estimate: KinematicEstimate | None = None
        self._counts: Dict[str, Dict[str, int]] = {p.name: {} for p in self.spec.phases}
        self._targets = _initial_targets(self.spec)
        self._target_log = _TargetLog(self._targets)
        if phase is not None:
            self._phase_index = self.spec.index(phase)
            self._state = RUNNING
            self._pending_start = True
        else:
            self._phase_index = (len(self.spec.phases) - 1 if self._synchronise
                                 else self._start_index)
            self._state = SYNCHRONISING if self._synchronise else RUNNING
            self._pending_start = not self._synchronise

    # -- runtime inputs ---------------------------------------------------------------------
    def set_target(self, name: str, point: ArrayLike | Mapping[str, float]) -> None:
        """
        Set a runtime target, from the next sample fed on.

        Parameters
        ----------
        name : str
            A name of the task's ``targets``, or a phase's name (the target of that phase's
            ``position_reached`` criteria).
        point : array_like, shape (3,), or mapping
            ``[x, y, z]`` [m], or a mapping of some of ``x``, ``y``, ``z`` (the others unknown).

        """
        values = _target_point(name, point)
        for target_name in self._resolve_target(name):
            self._targets[target_name] = values.copy()
            self._target_log.record(self._sample_count, target_name, values.copy())

    def clear_target(self, name: str) -> None:
        """Make a target unknown again (its ``position_reached`` criteria stop firing)."""
        for target_name in self._resolve_target(name):
            self._targets[target_name] = None
            self._target_log.record(self._sample_count, target_name, None)

    def target(self, name: str) -> FloatArray | None:
        """Return the current point ``[x, y, z]`` (NaN where unknown) of a target, or None."""
        names = self._resolve_target(name)
        point = self._targets.get(names[0])
        return None if point is None else point.copy()

    def set_duration(self, duration_s: float) -> None:
        """
        Give the running phase instance a duration, for :attr:`tau` and ``tau_complete``.

        Parameters
        ----------
        duration_s : float
            T [s] > 0; it is forgotten when the phase ends.

        """
        if not (math.isfinite(duration_s) and duration_s > 0.0):
            raise SampleError(f'duration: expected a finite duration > 0 [s], got {duration_s}')
        if self._state != RUNNING:
            raise SampleError(f'duration: no running phase (state {self._state})')
        self._duration = float(duration_s)

    # -- state ------------------------------------------------------------------------------
    @property
    def state(self) -> str:
        """Return ``'synchronising'``, ``'running'`` or ``'finished'``."""
        return self._state

    @property
    def phase(self) -> str | None:
        """Return the running phase's name; None while synchronising or when finished."""
        return self.spec.phases[self._phase_index].name if self._state == RUNNING else None

    @property
    def segment_index(self) -> int:
        """Return the index the running (or next) phase instance has."""
        return self._segment_index

    @property
    def elapsed(self) -> float | None:
        """Return the time since the running phase started [s] (None before it started)."""
        if self._state != RUNNING or not self._samples or math.isnan(self._start_time):
            return None
        return self._samples[-1].time - self._start_time

    @property
    def duration(self) -> float | None:
        """Return the running phase's duration [s], if one was set."""
        return self._duration

    @property
    def tau(self) -> float | None:
        """Return elapsed / duration of the running phase (None without a duration)."""
        elapsed = self.elapsed
        if elapsed is None or self._duration is None:
            return None
        return elapsed / self._duration

    @property
    def estimate(self) -> KinematicEstimate | None:
        """Return the filter's estimate at the last sample (None before the first)."""
        return self._estimate

    @property
    def reason_counts(self) -> Dict[str, Dict[str, int]]:
        """Return, per phase, how many segments each reason ended since the last reset."""
        return {phase: dict(counts) for phase, counts in self._counts.items()}

    # -- the step ---------------------------------------------------------------------------
    def update(self, t: float, position: ArrayLike,
               events: Iterable[str] = ()) -> List[Output]:
        """
        Feed one sample.

        Parameters
        ----------
        t : float
            Sample time [s], strictly increasing.
        position : array_like, shape (3,)
            Position ``[x, y, z]`` [m] (tracker, arm end effector or setpoint).
        events : iterable of str
            Names of the world events since the previous sample (e.g. ``'catch'``).

        Returns
        -------
        list of Boundary and Segment
            In order: the end boundary and the finished segment of a phase that ended on this
            sample, then the start boundary of the next; usually empty.

        Raises
        ------
        SampleError
            The time does not increase, or the position is not a finite (3,) array.

        """
        measured = check_position(position)
        estimate = self._filter.update(t, measured)
        self._estimate = estimate
        sample = _Sample(float(t), measured, estimate, self._sample_count, frozenset(events))
        self._sample_count += 1
        outputs: List[Output] = []
        if self._state == FINISHED:
            return outputs
        if self._pending_start:
            self._begin(sample, outputs)
            return outputs
        carried = self._step(sample, outputs)
        if carried:
            # A phase ended on an earlier sample (a hold) hands the samples after it to the
            # next phase, which sees them as if they came now.
            pending: Deque[_Sample] = deque(carried)
            while pending and self._state != FINISHED:
                pending.extendleft(reversed(self._step(pending.popleft(), outputs)))
        return outputs

    def _step(self, sample: _Sample, outputs: List[Output]) -> List[_Sample]:
        """Run one sample through the current phase's criteria (or the synchronisation).

        Returns the samples after the one a phase just ended on, for the next phase.
        """
        if self._state == SYNCHRONISING:
            phase = self.spec.phases[-1]
            self._samples.append(sample)
            elapsed = sample.time - self._first_time(sample)
            fired = self._fired(phase, sample, elapsed, sample.events, synchronising=True)
            if fired is None:
                self._forget_synchronising()
                return []
            at = fired[1]
            carried = [s for s in self._samples if s.number > at.number]
            self._phase_index = self._start_index
            self._state = RUNNING
            self._begin(at, outputs)
            return carried
        self._samples.append(sample)
        phase = self.spec.phases[self._phase_index]
        self._phase_events |= sample.events
        fired = self._fired(phase, sample, sample.time - self._start_time,
                            self._phase_events, synchronising=False)
        if fired is None:
            return []
        criterion, at = fired
        carried = [s for s in self._samples if s.number > at.number]
        if carried:
            del self._samples[-len(carried):]
        self._end(phase, criterion, outputs)
        if self._phase_index + 1 < len(self.spec.phases) or self.spec.cyclic:
            self._phase_index = (self._phase_index + 1) % len(self.spec.phases)
            self._begin(at, outputs)
            return carried
        self._state = FINISHED
        return []

    def _forget_synchronising(self) -> None:
        """Keep only the samples an open hold may still end the synchronisation on.

        And the filter's window: a speed criterion judges its middle sample.
        """
        newest = self._samples[-1]
        window_start = newest.time - self.spec.filter_spec.window_s - _TIME_EPS
        keep = [s.number for s in self._samples if s.time >= window_start][:1]
        keep += [hold.start.number for hold in self._holds.values() if hold.start is not None]
        oldest = min(keep) if keep else newest.number
        if self._samples[0].number < oldest:
            self._samples = [s for s in self._samples if s.number >= oldest]
        self._target_log.forget_before(oldest)

    # -- internals --------------------------------------------------------------------------
    def _first_time(self, sample: _Sample) -> float:
        if math.isnan(self._start_time):
            self._start_time = sample.time
        return self._start_time

    def _resolve_target(self, name: str) -> List[str]:
        return _target_names(self.spec, name)

    def _begin(self, sample: _Sample, outputs: List[Output]) -> None:
        """Start the current phase on ``sample``."""
        self._pending_start = False
        self._state = RUNNING
        self._samples = [sample]
        self._start_sample = sample.number
        self._start_time = sample.time
        self._duration = None
        self._armed = {}
        self._holds = {}
        self._phase_events = frozenset()
        self._target_log.forget_before(sample.number)
        phase = self.spec.phases[self._phase_index]
        conditions = self._conditions(phase, sample, None)
        outputs.append(Boundary(phase.name, START, self._segment_index, sample.time,
                                sample.number, '', True, _boundary_position(sample),
                                sample.estimate.velocity, phase.conditions, conditions))

    def _end(self, phase: PhaseSpec, criterion: Criterion, outputs: List[Output]) -> None:
        """End the current phase on its last sample with ``criterion``'s reason."""
        samples = self._samples
        first, last = samples[0], samples[-1]
        conditions = self._conditions(phase, first, last)
        columns = [_AXIS[v] for v in phase.variables]
        times = np.array([s.time for s in samples])
        positions = np.array([s.position for s in samples])[:, columns]
        outliers = tuple(i for i, s in enumerate(samples) if s.estimate.rejected)
        reason = criterion.reason
        valid = criterion.valid
        moved = [name for name in phase.invalid_if_moved
                 if self._target_log.moved(name, first.number, last.number)]
        if moved:
            reason += ''.join(f'+target_moved:{name}' for name in moved)
            valid = False
        counts = self._counts[phase.name]
        counts[reason] = counts.get(reason, 0) + 1
        outputs.append(Boundary(phase.name, END, self._segment_index, last.time, last.number,
                                reason, valid, _boundary_position(last),
                                last.estimate.velocity, phase.conditions, conditions))
        outputs.append(Segment(phase.name, self._segment_index, times, positions,
                               phase.variables, phase.conditions, conditions.copy(), reason,
                               valid, self._start_sample, last.number, outliers))
        self._segment_index += 1

    def _conditions(self, phase: PhaseSpec, first: _Sample,
                    last: _Sample | None) -> FloatArray:
        number = (first if last is None else last).number
        return _condition_values(phase, _boundary_position(first),
                                 None if last is None else _boundary_position(last),
                                 lambda name: self._target_log.value_at(name, number))

    def _fired(self, phase: PhaseSpec, sample: _Sample, elapsed: float, events: frozenset[str],
               synchronising: bool) -> Tuple[Criterion, _Sample] | None:
        """Return the first end criterion of ``phase`` that fires on ``sample``, or None.

        With it, the sample the phase ends on: ``sample``, or the first of a completed hold.
        """
        estimate = sample.estimate
        debounced = elapsed >= phase.min_duration_s - _TIME_EPS
        for number, criterion in enumerate(phase.end):
            if isinstance(criterion, (SpeedAbove, SpeedBelow)):
                start = self._speed_hold(number, criterion, phase, sample, elapsed)
                if start is not None:
                    return criterion, start
                continue
            if isinstance(criterion, VelocitySignChange) and estimate.ready:
                if self._armed.get(number, False):
                    if debounced and _sign_fires(criterion, estimate.velocity):
                        return criterion, sample
                elif _sign_arms(criterion, estimate.velocity):
                    self._armed[number] = True
                continue
            if isinstance(criterion, (Timeout, TauComplete)):
                if synchronising:
                    continue
                if isinstance(criterion, Timeout) and elapsed >= criterion.after_s - _TIME_EPS:
                    return criterion, sample
                if (isinstance(criterion, TauComplete) and debounced
                        and self._duration is not None
                        and elapsed >= self._duration - _TIME_EPS):
                    return criterion, sample
                continue
            if not debounced:
                continue
            if isinstance(criterion, EventCriterion) and criterion.name in events:
                return criterion, sample
            if (isinstance(criterion, AccelerationBelow) and estimate.ready
                    and _acceleration_below(criterion, estimate.acceleration,
                                            estimate.velocity)):
                return criterion, sample
            if isinstance(criterion, PositionReached) and estimate.ready:
                point = self._target_log.value_at(criterion.target, sample.number)
                if point is not None and _within(criterion, estimate.position, point):
                    return criterion, sample
        return None

    def _speed_hold(self, number: int, criterion: SpeedAbove | SpeedBelow,
                    phase: PhaseSpec, sample: _Sample, elapsed: float) -> _Sample | None:
        """Advance a speed criterion to the newest window middle.

        Returns its hold's first sample once the hold is complete, else None.
        """
        hold = self._holds.setdefault(number, _Hold())
        estimate = sample.estimate
        centre_time, centre_velocity = estimate.centre_time, estimate.centre_velocity
        if not estimate.ready or centre_time is None or centre_velocity is None:
            hold.start = None
            return None
        if centre_time <= hold.last_time + _TIME_EPS:
            return None         # a gated glitch: the fit, and its middle, did not move
        hold.last_time = centre_time
        judged = self._buffered(centre_time)
        if judged is None:
            return None         # before the phase (or the synchronisation) began
        debounced = elapsed - (sample.time - judged.time) >= phase.min_duration_s - _TIME_EPS
        speed = float(_speed(criterion, phase, centre_velocity))
        hold.peak = max(hold.peak, speed)
        sample = judged
        if isinstance(criterion, SpeedAbove):
            holding = speed > criterion.threshold
        else:
            holding = (hold.peak >= criterion.min_peak
                       and speed < criterion.level(hold.peak))
        # Not on the phase's first sample: the phase would end where it began (min_duration_s
        # 0), and the next begin there again, and so on without end.
        first = self._state == RUNNING and sample.number == self._start_sample
        if not (debounced and holding) or first:
            hold.start = None
            return None
        if hold.start is None:
            hold.start = sample
        if sample.time - hold.start.time >= criterion.hold_s - _TIME_EPS:
            return hold.start
        return None

    def _buffered(self, t: float) -> _Sample | None:
        """Return the kept sample (of the phase, or of the synchronisation) at time ``t``."""
        for kept in reversed(self._samples):
            if kept.time <= t + _TIME_EPS:
                return kept if kept.time >= t - _TIME_EPS else None
        return None


def _boundary_position(sample: _Sample) -> FloatArray:
    """Return the measured position, or the filter's estimate in place of a gated glitch."""
    return sample.estimate.position if sample.estimate.rejected else sample.position
