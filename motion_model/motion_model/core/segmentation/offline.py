"""Segment a whole recording: the phase state machine's segments, found over all samples at once.

:func:`segment_recording` returns what :class:`~.machine.PhaseStateMachine` finds when fed the
recording sample by sample (a node does that live), and it can do just that
(``sample_by_sample=True``). By default it computes the same segments vectorised: the filter's
estimates for every sample at once (:func:`~.filter.estimate_recording`), what each criterion
asks of a sample's estimate (the machine's own predicates) for every sample at once, and then,
phase instance by phase instance, the first sample on which each end criterion fires, found by
array searches instead of a step per sample. The two agree to the last bit: the same segments,
samples, reasons and conditions (the tests check it on the bundled recordings and on random
ones).

What the vectorised path reads of the machine's rules, per phase instance that starts on sample
``s`` (the previous phase's last; the first sample, or with synchronisation the first sample
judged in the last phase):

- the criteria judge the samples after ``s``, in the declared order, the first that fires
  ending the phase; ``elapsed`` is measured from ``s``, and all but ``timeout`` wait for
  ``min_duration_s`` (an event that came before counts once it is over);
- ``velocity_sign_change`` fires on a sample after the one that armed it;
- a speed criterion judges the window middle of each sample whose filter is ready, once per
  middle, from the middles at or after ``s`` on; its hold begins after ``s``, is broken by a
  sample whose filter is not ready or whose middle does not hold, and the phase ends on the
  hold's first middle,
  the next phase starting there (the samples after it are the next phase's, as the machine
  feeds them again);
- ``tau_complete`` needs a duration, which a recording does not give: it never fires here;
- while synchronising (the last phase, from the first sample), events count on their own
  sample and neither ``timeout`` nor ``tau_complete`` is tried.

A recording outside what this covers is run through the machine instead: a criterion of a kind
not listed above, samples closer than a few nanoseconds (the machine's time slack), or bad
input (the machine raises the error at the sample it concerns).
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Any, Dict, List, Sequence, Tuple

from motion_model.core.segmentation.errors import SampleError, SegmentationError
from motion_model.core.segmentation.filter import estimate_recording, RecordingEstimates
from motion_model.core.segmentation.machine import (_acceleration_below, _AXIS,
                                                    _condition_values, _initial_targets,
                                                    _sign_arms, _sign_fires, _speed,
                                                    _target_names, _target_point, _TargetLog,
                                                    _TIME_EPS, _within, PhaseStateMachine,
                                                    Segment)
from motion_model.core.segmentation.spec import (AccelerationBelow, Criterion, EventCriterion,
                                                 PhaseSpec, PositionReached, SpeedAbove,
                                                 SpeedBelow, TaskSpec, TauComplete, Timeout,
                                                 VelocitySignChange)
import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ['segment_recording']

FloatArray = NDArray[np.float64]
BoolArray = NDArray[np.bool_]
IndexArray = NDArray[np.intp]
#: The criteria the vectorised path reads (exactly these classes).
_VECTORISED = (AccelerationBelow, PositionReached, EventCriterion, VelocitySignChange,
               SpeedAbove, SpeedBelow, TauComplete, Timeout)
# Samples closer than this [s] (or times beyond _MAX_TIME_S) go through the machine: there its
# time slack (_TIME_EPS) could merge two samples, which array indices here never do.
_MIN_SPACING_S = 4.0 * _TIME_EPS
_MAX_TIME_S = float(2 ** 21)    # 24 days: a float time keeps 0.25 ns there
# The first stretch of samples a speed criterion is scanned over (at least; twice what the
# phase's previous instance lasted); doubled until it fires.
_SCAN = 64


def segment_recording(spec: TaskSpec, times: ArrayLike, positions: ArrayLike,
                      events: Sequence[Sequence[Any]] = (),
                      synchronise: bool | None = None,
                      targets: Sequence[Sequence[Any]] = (), *,
                      sample_by_sample: bool = False) -> List[Segment]:
    """
    Segment a whole recording as the state machine the nodes run does.

    Parameters
    ----------
    spec : TaskSpec
        The task.
    times : array_like, shape (m,)
        Sample times [s], strictly increasing.
    positions : array_like, shape (m, 3)
        Positions ``[x, y, z]`` [m].
    events : sequence of tuples
        World events; each starts with ``(time [s], name, ...)`` (e.g. a demonstrator's
        ``(t, name, position, velocity)``). An event is fed with the first sample at or after
        its time; events after the last sample are dropped.
    synchronise : bool, optional
        As in :class:`PhaseStateMachine` (default: True for a cyclic task).
    targets : sequence of tuples
        Runtime targets ``(time [s], name, point (3,) [m])``, e.g. from the world's ``target``
        topic: each is set (:meth:`PhaseStateMachine.set_target`) before the first sample at
        or after its time, as a node does when the message comes; those after the last
        sample are dropped.
    sample_by_sample : bool
        Feed the samples to a :class:`PhaseStateMachine` one by one, as a node does (slower;
        the default computes the same segments over the whole recording at once).

    Returns
    -------
    list of Segment
        The finished segments in time order (valid and invalid; see ``Segment.valid``).

    Raises
    ------
    SampleError
        Times not increasing, a position not finite, a malformed event or target.
    TaskSpecError
        A target the task does not name.

    """
    t = np.asarray(times, dtype=float)
    p = np.asarray(positions, dtype=float)
    if t.ndim != 1:
        raise SampleError(f'times: expected shape (m,), got {t.shape}')
    if p.shape != (t.shape[0], 3):
        raise SampleError(f'positions: expected shape ({t.shape[0]}, 3) to match times, '
                          f'got {p.shape}')
    per_sample: Dict[int, List[str]] = {}
    for number, event in enumerate(events):
        if len(event) < 2 or not isinstance(event[1], str):
            raise SampleError(f'events[{number}]: expected (time, name, ...), got {event!r}')
        where = int(np.searchsorted(t, float(event[0]) - _TIME_EPS, side='left'))
        if where < t.shape[0]:
            per_sample.setdefault(where, []).append(event[1])
    target_samples: Dict[int, List[Tuple[str, Any]]] = {}
    for number, target in enumerate(targets):
        if len(target) != 3 or not isinstance(target[1], str):
            raise SampleError(f'targets[{number}]: expected (time, name, point), got '
                              f'{target!r}')
        where = int(np.searchsorted(t, float(target[0]) - _TIME_EPS, side='left'))
        if where < t.shape[0]:
            target_samples.setdefault(where, []).append((target[1], target[2]))
    if synchronise is None:
        synchronise = spec.cyclic
    if not sample_by_sample:
        segments = _segment_vectorised(spec, t, p, per_sample, target_samples, synchronise)
        if segments is not None:
            return segments
    machine = PhaseStateMachine(spec, synchronise=synchronise)
    found: List[Segment] = []
    for i in range(t.shape[0]):
        for name, point in target_samples.get(i, ()):
            machine.set_target(name, point)
        for output in machine.update(float(t[i]), p[i], per_sample.get(i, ())):
            if isinstance(output, Segment):
                found.append(output)
    return found


@dataclass(frozen=True)
class _Instance:
    """One run of a phase: the samples it judges and where its time and samples begin."""

    phase: PhaseSpec
    start: int            # the sample it starts on: elapsed time and its samples begin there
    first: int            # the first sample it judges (start + 1; 0 while synchronising)
    synchronising: bool


def _segment_vectorised(spec: TaskSpec, t: FloatArray, p: FloatArray,
                        per_sample: Dict[int, List[str]],
                        target_samples: Dict[int, List[Tuple[str, Any]]],
                        synchronise: bool) -> List[Segment] | None:
    """Return the machine's segments, or None for what only the machine covers (see above)."""
    if not all(type(c) in _VECTORISED for phase in spec.phases for c in phase.end):
        return None
    m = t.shape[0]
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(p))):
        return None
    if m > 1 and not np.min(np.diff(t)) > _MIN_SPACING_S:
        return None
    if m and not np.max(np.abs(t)) < _MAX_TIME_S:
        return None
    if synchronise and not spec.cyclic:
        return None         # the machine says why not
    log = _TargetLog(_initial_targets(spec))
    try:
        for where in sorted(target_samples):
            for name, point in target_samples[where]:
                value = _target_point(name, point)
                for target in _target_names(spec, name):
                    log.record(where, target, value.copy())
    except SegmentationError:
        return None         # the machine raises it, after the samples before it
    if m == 0:
        return []
    return _Recording(spec, t, p, per_sample, log).segments(synchronise)


def _level(criterion: SpeedBelow, peak: FloatArray) -> FloatArray:
    """:meth:`SpeedBelow.level` for an array of running peaks (a test checks they agree)."""
    absolute = criterion.threshold if criterion.threshold is not None else 0.0
    relative = (criterion.peak_fraction * peak if criterion.peak_fraction is not None
                else np.zeros_like(peak))
    return np.maximum(absolute, relative)


class _Recording:
    """A recording's estimates and per-sample criterion results, and the phase loop over them."""

    def __init__(self, spec: TaskSpec, t: FloatArray, p: FloatArray,
                 per_sample: Dict[int, List[str]], log: _TargetLog) -> None:
        self.spec = spec
        self.t = t
        self.times = t.tolist()
        self.p = p
        self.m: int = t.shape[0]
        self.log = log
        # The targets as set, before the phase loop folds the log (as the machine does).
        self.initial_targets = dict(log.base)
        self.target_changes = list(log.changes)
        self.per_sample = per_sample
        centre = any(isinstance(c, (SpeedAbove, SpeedBelow))
                     for phase in spec.phases for c in phase.end)
        self.estimates: RecordingEstimates = estimate_recording(spec.filter_spec, t, p,
                                                                centre=centre)
        # Per sample, the measured position, or the filter's estimate in place of a glitch.
        self.boundary = np.where(self.estimates.rejected[:, None], self.estimates.position, p)
        self._next: Dict[Tuple[str, int, int], IndexArray] = {}
        # Per speed criterion (phase, number), the speed at every sample's window middle.
        self._speeds: Dict[Tuple[int, int], FloatArray] = {}
        # Per phase, the samples its last instance had (how far to scan a speed criterion).
        self._lasted: Dict[str, int] = {}

    # -- the phase loop ---------------------------------------------------------------------
    def segments(self, synchronise: bool) -> List[Segment]:
        phases = self.spec.phases
        out: List[Segment] = []
        index = len(phases) - 1 if synchronise else 0
        instance = _Instance(phases[index], 0, 0 if synchronise else 1, synchronise)
        while True:
            self.log.forget_before(instance.start)
            fired = self._first_firing(instance, index)
            if fired is None:
                return out
            criterion, end = fired
            if instance.synchronising:
                index = 0
            else:
                out.append(self._segment(instance, criterion, end, len(out)))
                self._lasted[instance.phase.name] = end - instance.start
                if index + 1 == len(phases) and not self.spec.cyclic:
                    return out
                index = (index + 1) % len(phases)
            instance = _Instance(phases[index], end, end + 1, False)

    def _segment(self, instance: _Instance, criterion: Criterion, end: int,
                 index: int) -> Segment:
        phase, start = instance.phase, instance.start
        columns = [_AXIS[v] for v in phase.variables]
        conditions = _condition_values(phase, self.boundary[start], self.boundary[end],
                                       lambda name: self.log.value_at(name, end))
        reason, valid = criterion.reason, criterion.valid
        moved = [name for name in phase.invalid_if_moved if self.log.moved(name, start, end)]
        if moved:
            reason += ''.join(f'+target_moved:{name}' for name in moved)
            valid = False
        outliers = tuple(np.flatnonzero(self.estimates.rejected[start:end + 1]).tolist())
        return Segment(phase.name, index, self.t[start:end + 1].copy(),
                       self.p[start:end + 1][:, columns], phase.variables, phase.conditions,
                       conditions, reason, valid, start, end, outliers)

    # -- when each criterion fires ----------------------------------------------------------
    def _first_firing(self, instance: _Instance,
                      phase_index: int) -> Tuple[Criterion, int] | None:
        """Return the criterion that ends the instance and the sample it ends on, or None."""
        phase = instance.phase
        debounced = self._reach(instance, instance.first, phase.min_duration_s - _TIME_EPS)
        found: List[Tuple[int, int, Criterion, int]] = []    # (fires on, order, criterion, end)
        speeds = []
        for number, criterion in enumerate(phase.end):
            if isinstance(criterion, (SpeedAbove, SpeedBelow)):
                speeds.append((number, criterion))
                continue
            at = self._fires_on(instance, phase_index, number, criterion, debounced)
            if at < self.m:
                found.append((at, number, criterion, at))
        # A speed criterion is scanned up to the first sample another criterion fires on.
        bound = min(found)[0] if found else self.m - 1
        for number, criterion in speeds:
            hit = self._speed_fires(instance, phase_index, number, criterion, bound)
            if hit is not None:
                found.append((hit[0], number, criterion, hit[1]))
        if not found:
            return None
        _, _, criterion, end = min(found, key=lambda item: item[:2])
        return criterion, end

    def _fires_on(self, instance: _Instance, phase_index: int, number: int,
                  criterion: Criterion, debounced: int) -> int:
        """Return the sample a criterion other than a speed criterion fires on (m: none)."""
        first, m = instance.first, self.m
        if isinstance(criterion, Timeout):
            if instance.synchronising:
                return m
            return self._reach(instance, first, criterion.after_s - _TIME_EPS)
        if isinstance(criterion, TauComplete):
            return m          # no duration is ever set on a recording
        if debounced >= m:
            return m
        estimates = self.estimates
        if isinstance(criterion, EventCriterion):
            happened = self._next_where(('event', phase_index, number), lambda: self._has_event(
                criterion.name))
            if instance.synchronising:   # the event must come with the sample
                return int(happened[debounced])
            arrived = int(happened[first])
            return m if arrived >= m else max(arrived, debounced)
        if isinstance(criterion, AccelerationBelow):
            fires = self._next_where(('acceleration', phase_index, number), lambda: (
                estimates.ready & _acceleration_below(criterion, estimates.acceleration,
                                                      estimates.velocity)))
            return int(fires[debounced])
        if isinstance(criterion, PositionReached):
            fires = self._next_where(('position', phase_index, number), lambda: (
                estimates.ready & self._within_target(criterion)))
            return int(fires[debounced])
        if isinstance(criterion, VelocitySignChange):
            arms = self._next_where(('arms', phase_index, number), lambda: (
                estimates.ready & _sign_arms(criterion, estimates.velocity)))
            armed = int(arms[first])
            if armed >= m:
                return m
            fires = self._next_where(('sign', phase_index, number), lambda: (
                estimates.ready & _sign_fires(criterion, estimates.velocity)))
            return int(fires[max(armed + 1, debounced)])
        raise SegmentationError(f'internal: criterion {criterion.kind!r} is not vectorised')

    def _speed_fires(self, instance: _Instance, phase_index: int, number: int,
                     criterion: SpeedAbove | SpeedBelow,
                     bound: int) -> Tuple[int, int] | None:
        """Return (the sample a speed criterion fires on, the sample it ends the phase on).

        Looks at the samples from the instance's first up to ``bound``, in stretches that
        double (what it finds does not depend on them: the hold is causal).
        """
        first = instance.first
        speeds = self._speeds.get((phase_index, number))
        if speeds is None:
            if self.estimates.centre_velocity is None:
                raise SegmentationError('internal: a speed criterion without the centre '
                                        'velocity')
            with np.errstate(all='ignore'):     # samples never judged may be anything
                speeds = _speed(criterion, instance.phase, self.estimates.centre_velocity)
            self._speeds[(phase_index, number)] = speeds
        scan = max(_SCAN, 2 * self._lasted.get(instance.phase.name, 0))
        stop = min(first + scan, bound + 1)
        while first < stop:
            hit = self._speed_scan(instance, criterion, speeds, stop)
            if hit is not None or stop > bound:
                return hit
            stop = min(first + 2 * (stop - first), bound + 1)
        return None

    def _speed_scan(self, instance: _Instance, criterion: SpeedAbove | SpeedBelow,
                    speeds: FloatArray, stop: int) -> Tuple[int, int] | None:
        """Run the speed hold over the samples [first, stop) (see the module docstring).

        ``speeds`` is the criterion's speed at every sample's window middle.
        """
        estimates, first, t = self.estimates, instance.first, self.t
        ready = estimates.ready[first:stop]
        looked = np.flatnonzero(ready)              # samples whose window middle is looked at
        if looked.size == 0:
            return None
        middle = estimates.centre_index[first:stop][looked]
        new = np.ones(looked.size, dtype=bool)      # a middle not looked at before
        new[1:] = middle[1:] > middle[:-1]
        judged = looked[new & (middle >= instance.start)]
        if judged.size == 0:
            return None
        middle = estimates.centre_index[first + judged]
        samples = first + judged
        speed = speeds[samples]
        elapsed = t[samples] - t[instance.start]
        debounced = (elapsed - (t[samples] - t[middle])
                     >= instance.phase.min_duration_s - _TIME_EPS)
        peak = np.maximum.accumulate(speed)
        if isinstance(criterion, SpeedAbove):
            holding = speed > criterion.threshold
        else:
            holding = (peak >= criterion.min_peak) & (speed < _level(criterion, peak))
        ok = debounced & holding
        if not instance.synchronising:
            ok &= middle > instance.start     # never on the phase's first sample
        held = judged[ok]
        if held.size == 0:
            return None
        # A hold is broken by a sample whose filter is not ready, or a middle that does not hold.
        breaks = np.sort(np.concatenate([np.flatnonzero(~ready), judged[~ok]]))
        before = np.searchsorted(breaks, held, side='left')
        last_break = np.where(before > 0, breaks[np.maximum(before - 1, 0)], -1)
        opening = np.searchsorted(held, last_break, side='right')
        held_middle = middle[ok]
        since = t[held_middle] - t[held_middle[opening]]
        complete = np.flatnonzero(since >= criterion.hold_s - _TIME_EPS)
        if complete.size == 0:
            return None
        k = int(complete[0])
        return first + int(held[k]), int(held_middle[opening[k]])

    # -- per-sample results -----------------------------------------------------------------
    def _reach(self, instance: _Instance, first: int, threshold: float) -> int:
        """Return the first sample from ``first`` on whose elapsed time reaches ``threshold``."""
        times, origin, m = self.times, self.times[instance.start], self.m
        i = max(first, int(np.searchsorted(self.t, origin + threshold, side='left')))
        # The search is on t; the machine compares t - t_start: settle on its side.
        while i > first and times[i - 1] - origin >= threshold:
            i -= 1
        while i < m and not times[i] - origin >= threshold:
            i += 1
        return i

    def _next_where(self, key: Tuple[str, int, int], condition: Any) -> IndexArray:
        """Return, per sample, the first sample at or after it where ``condition()`` holds.

        Length m + 1, the last entry m (none); cached under ``key``.
        """
        found = self._next.get(key)
        if found is None:
            where = np.where(np.asarray(condition(), dtype=bool), np.arange(self.m), self.m)
            found = np.append(np.minimum.accumulate(where[::-1])[::-1], self.m)
            self._next[key] = found
        return found

    def _has_event(self, name: str) -> BoolArray:
        happened = np.zeros(self.m, dtype=bool)
        happened[np.array([i for i, names in self.per_sample.items() if name in names],
                          dtype=np.intp)] = True
        return happened

    def _within_target(self, criterion: PositionReached) -> BoolArray:
        """Whether each sample's estimate is within the radius of the target set at it."""
        point = np.full((self.m, 3), math.nan)
        known = np.zeros(self.m, dtype=bool)
        value = self.initial_targets.get(criterion.target)
        begin = 0
        for change, name, new in self.target_changes + [(self.m, criterion.target, None)]:
            if name != criterion.target:
                continue
            if change > begin and value is not None:
                point[begin:change] = value
                known[begin:change] = True
            begin, value = max(begin, change), new
        # The criteria's predicates answer a sample or a recording (Any): here an (m,) array.
        within: BoolArray = known & _within(criterion, self.estimates.position, point)
        return within
