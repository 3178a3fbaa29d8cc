"""Learning a task's end criteria from labelled boundaries: a search over the template's kinds.

Given a recording, a template (:mod:`.template`: the task with a learn slot in some phases'
``end``) and the labelled segments of a few cycles (:mod:`.labels`), :func:`learn_task` chooses
for every slot one criterion, among the kinds the slot lists and within their bounds, such that
the phase state machine ends each labelled segment on its labelled sample. The task file it
returns is then run over the whole recording by :func:`~.offline.segment_recording`, the
machine the nodes run, and :func:`score_boundaries` compares its boundaries with the labels
(and with any other truth, such as a simulator's).

How the search works. The causal filter the machine judges by does not depend on the
criteria, so it is run once over the recording (:func:`compute_signals`). A labelled segment
starts on a known sample (the previous labelled boundary); from there, for a whole grid of a
candidate's parameters at once, the criteria of the phase (the candidate in the slot's place,
the phase's other criteria as written) are evaluated sample by sample as the machine evaluates
them (:meth:`~.machine.PhaseStateMachine.update`: ``min_duration_s``, the filter's readiness,
an event counting from the sample it comes with, a sign change armed beyond ``min_speed``, a
speed judged at the filter window's middle with its hold and running peak, the first that
fires winning and a hold ending the phase on its first sample), and the sample each grid point
ends the segment on is compared with the label. Of the grid points that end the most labelled
segments on their sample, the one farthest inside that region is taken (a margin on every
parameter), then each interval parameter is set to the middle of its best range on a finer
line through it. The candidates are compared by their error on the labelled segments when
one labelled cycle at a time is left out (learning on the others, scoring the one left out:
an estimate of the error on the cycles nobody labelled), then by their error on all of them,
then by the template's order.

The machine's semantics are written twice, here on arrays and in :mod:`.machine` sample by
sample, so the learned file is always checked by the machine itself; ``test_learning.py``
compares the two on random parameters of every kind.
"""

from __future__ import annotations

import copy
from dataclasses import dataclass, field
import math
import time
from typing import Any, Dict, List, Mapping, Sequence, Tuple

from motion_model.core.segmentation.errors import SampleError, TaskSpecError
from motion_model.core.segmentation.filter import CausalDifferentiator
from motion_model.core.segmentation.labels import Labels
from motion_model.core.segmentation.machine import Segment
from motion_model.core.segmentation.spec import (AccelerationBelow, COMPONENTS, Criterion,
                                                 EventCriterion, FilterSpec, PhaseSpec,
                                                 PositionReached, SpeedAbove, SpeedBelow,
                                                 TaskSpec, TauComplete, Timeout,
                                                 VelocitySignChange)
from motion_model.core.segmentation.template import (build_criterion, Candidate, LearnSlot,
                                                     TaskTemplate)
import numpy as np
from numpy.typing import ArrayLike, NDArray
from scipy import ndimage

__all__ = ['Signals', 'compute_signals', 'Instance', 'instances_from_labels', 'evaluate_phase',
           'CandidateResult', 'PhaseLearning', 'LearnedTask', 'learn_task',
           'BoundaryScore', 'score_boundaries', 'summarise_errors', 'rule_counts',
           'unlabelled', 'candidate_name', 'LearningError']

FloatArray = NDArray[np.float64]
IntArray = NDArray[np.int64]
BoolArray = NDArray[np.bool_]
_AXIS = {c: i for i, c in enumerate(COMPONENTS)}
_TIME_EPS = 1e-9
#: How far past its labelled end a segment is followed [s] (beyond any hold and half window).
_HORIZON_S = 0.5
#: Points of the fine line each interval parameter is refined on.
_FINE_STEPS = 161


class LearningError(TaskSpecError):
    """The labels and the template do not make a search (no labelled segment of a slot...)."""


# -- the signals the criteria look at --------------------------------------------------------
@dataclass(frozen=True, eq=False)
class Signals:
    """
    The causal filter's output at every sample of a recording, and its events and targets.

    Attributes
    ----------
    times : ndarray, shape (m,)
        [s].
    position, velocity, acceleration : ndarray, shape (m, 3)
        The filter's estimates at each sample ([m], [m/s], [m/s^2]).
    ready : ndarray of bool, shape (m,)
        The estimate is ready (the criteria wait for it).
    centre_time : ndarray, shape (m,)
        Time of the window's middle sample [s] (NaN before the first fit).
    centre_index : ndarray of int, shape (m,)
        That sample's index (-1 where there is none).
    centre_velocity : ndarray, shape (m, 3)
        The filter's velocity there [m/s].
    events : dict of str to ndarray of int
        Event name -> the samples it comes with (each event with the first sample at or after
        its time, as :func:`~.offline.segment_recording` feeds it).
    targets : dict of str to list of (int, ndarray)
        Runtime target -> ``(first sample it holds at, point (3,) [m])``, in order.

    """

    times: FloatArray
    position: FloatArray
    velocity: FloatArray
    acceleration: FloatArray
    ready: BoolArray
    centre_time: FloatArray
    centre_index: IntArray
    centre_velocity: FloatArray
    events: Dict[str, IntArray] = field(default_factory=dict)
    targets: Dict[str, List[Tuple[int, FloatArray]]] = field(default_factory=dict)

    @property
    def period(self) -> float:
        """Return the median sample period [s]."""
        return float(np.median(np.diff(self.times)))


def compute_signals(filter_spec: FilterSpec, times: ArrayLike, positions: ArrayLike,
                    events: Sequence[Sequence[Any]] = (),
                    targets: Sequence[Sequence[Any]] = ()) -> Signals:
    """
    Run the task's causal filter over a recording, once for every criterion to be tried.

    Parameters
    ----------
    filter_spec : FilterSpec
        The task's filter.
    times : array_like, shape (m,)
        [s], increasing.
    positions : array_like, shape (m, 3)
        [m].
    events : sequence of tuples
        ``(time [s], name, ...)``, as :func:`~.offline.segment_recording` takes them.
    targets : sequence of tuples
        ``(time [s], name, point (3,) [m])``, likewise.

    Returns
    -------
    Signals

    """
    t = np.asarray(times, dtype=float)
    p = np.asarray(positions, dtype=float)
    if t.ndim != 1 or p.shape != (t.size, 3):
        raise SampleError(f'expected times (m,) and positions (m, 3), got {t.shape} and '
                          f'{p.shape}')
    differentiator = CausalDifferentiator(filter_spec, centre=True)
    m = t.size
    position = np.empty((m, 3))
    velocity = np.empty((m, 3))
    acceleration = np.empty((m, 3))
    ready = np.empty(m, dtype=bool)
    centre_time = np.full(m, math.nan)
    centre_velocity = np.full((m, 3), math.nan)
    for i in range(m):
        estimate = differentiator.update(float(t[i]), p[i])
        position[i] = estimate.position
        velocity[i] = estimate.velocity
        acceleration[i] = estimate.acceleration
        ready[i] = estimate.ready
        if estimate.centre_time is not None and estimate.centre_velocity is not None:
            centre_time[i] = estimate.centre_time
            centre_velocity[i] = estimate.centre_velocity
    centre_index = np.full(m, -1, dtype=np.int64)
    known = np.isfinite(centre_time)
    found = np.clip(np.searchsorted(t, centre_time[known] - _TIME_EPS), 0, m - 1)
    exact = np.abs(t[found] - centre_time[known]) <= _TIME_EPS
    centre_index[np.nonzero(known)[0][exact]] = found[exact]
    by_name: Dict[str, List[int]] = {}
    for event in events:
        where = int(np.searchsorted(t, float(event[0]) - _TIME_EPS, side='left'))
        if where < m:
            by_name.setdefault(str(event[1]), []).append(where)
    runtime: Dict[str, List[Tuple[int, FloatArray]]] = {}
    for stamp, name, point in targets:
        where = int(np.searchsorted(t, float(stamp) - _TIME_EPS, side='left'))
        if where < m:
            runtime.setdefault(str(name), []).append((where, np.asarray(point, dtype=float)))
    return Signals(t, position, velocity, acceleration, ready, centre_time, centre_index,
                   centre_velocity, {k: np.array(sorted(v), dtype=np.int64)
                                     for k, v in by_name.items()}, runtime)


# -- labelled segments -----------------------------------------------------------------------
@dataclass(frozen=True)
class Instance:
    """
    A labelled segment as the search sees it.

    Attributes
    ----------
    phase : str
        Its phase.
    start, end : int
        The labelled first and last samples.
    horizon : int
        The last sample the search follows it to.
    cycle : int or None
        Its cycle, if the labels say.

    """

    phase: str
    start: int
    end: int
    horizon: int
    cycle: int | None = None


def instances_from_labels(labels: Labels, times: ArrayLike) -> List[Instance]:
    """Return the labelled segments at their samples (see :meth:`.Labels.sample_indices`)."""
    t = np.asarray(times, dtype=float)
    indices = labels.sample_indices(t)
    period = float(np.median(np.diff(t)))
    extra = int(math.ceil(_HORIZON_S / period))
    out = []
    for segment, (start, end) in zip(labels.segments, indices):
        horizon = min(t.size - 1, int(end) + max(int(end - start), extra))
        out.append(Instance(segment.phase, int(start), int(end), horizon, segment.cycle))
    return out


# -- the criteria on arrays ------------------------------------------------------------------
_NEVER = np.iinfo(np.int64).max // 4


def _first_true(condition: BoolArray) -> IntArray:
    """Index of the first True along axis 0 of (L, P), or L where there is none."""
    found = condition.any(axis=0)
    first = np.argmax(condition, axis=0)
    index: IntArray = np.where(found, first, condition.shape[0]).astype(np.int64)
    return index


class _Window:
    """One labelled segment's updates: samples start + 1 .. horizon (the machine's)."""

    def __init__(self, signals: Signals, instance: Instance) -> None:
        self.signals = signals
        self.start = instance.start
        self.samples = np.arange(instance.start + 1, instance.horizon + 1)
        self.elapsed: FloatArray = signals.times[self.samples] - signals.times[instance.start]
        self.ready = signals.ready[self.samples]

    def debounced(self, min_duration: FloatArray) -> BoolArray:
        return self.elapsed[:, None] >= min_duration[None, :] - _TIME_EPS

    def result(self, index: IntArray) -> Tuple[IntArray, IntArray]:
        """(fire sample, boundary sample) from indices into the updates (L: never)."""
        size = self.samples.size
        fired = index < size
        sample = np.where(fired, self.samples[np.minimum(index, size - 1)], _NEVER)
        return sample, sample


def _acceleration_below(window: _Window, criterion: AccelerationBelow,
                        numbers: Mapping[str, FloatArray], min_duration: FloatArray
                        ) -> Tuple[IntArray, IntArray]:
    axis = _AXIS[criterion.component]
    acceleration = window.signals.acceleration[window.samples, axis]
    velocity = window.signals.velocity[window.samples, axis]
    threshold = numbers['threshold']
    condition = (window.ready[:, None] & window.debounced(min_duration)
                 & (acceleration[:, None] < threshold[None, :]))
    min_velocity = numbers.get('min_velocity')
    if min_velocity is not None:
        condition &= velocity[:, None] >= min_velocity[None, :]
    return window.result(_first_true(condition))


def _velocity_sign_change(window: _Window, criterion: VelocitySignChange,
                          numbers: Mapping[str, FloatArray], min_duration: FloatArray
                          ) -> Tuple[IntArray, IntArray]:
    velocity = window.signals.velocity[window.samples, _AXIS[criterion.component]]
    rising = criterion.direction == 'negative_to_positive'
    min_speed = numbers['min_speed']
    beyond = (velocity[:, None] < -min_speed[None, :] if rising
              else velocity[:, None] > min_speed[None, :])
    armed_at = _first_true(window.ready[:, None] & beyond)           # (P,)
    crossed = (velocity > 0.0) if rising else (velocity < 0.0)
    condition = window.ready[:, None] & window.debounced(min_duration) & crossed[:, None]
    size = window.samples.size
    # The first firing update after the arming one: the next True at or after armed_at + 1.
    index = np.where(condition, np.arange(size)[:, None], size)
    following = np.minimum.accumulate(index[::-1], axis=0)[::-1]
    following = np.vstack([following, np.full((1, following.shape[1]), size)])
    after = np.minimum(armed_at + 1, size)
    return window.result(following[after, np.arange(following.shape[1])])


def _event(window: _Window, criterion: EventCriterion, numbers: Mapping[str, FloatArray],
           min_duration: FloatArray) -> Tuple[IntArray, IntArray]:
    samples = window.signals.events.get(criterion.name, np.zeros(0, dtype=np.int64))
    size = window.samples.size
    later = samples[samples > window.start]
    arrived = int(later[0] - window.start - 1) if later.size else size
    debounced = _first_true(window.debounced(min_duration))
    index = np.where(arrived < size, np.maximum(arrived, debounced), size)
    return window.result(index)


def _position_reached(window: _Window, criterion: PositionReached,
                      numbers: Mapping[str, FloatArray], min_duration: FloatArray
                      ) -> Tuple[IntArray, IntArray]:
    size = window.samples.size
    points = np.full((size, 3), math.nan)
    if criterion.point is not None:
        points[:] = np.asarray(criterion.point, dtype=float)
    else:
        for first, point in window.signals.targets.get(criterion.target, []):
            points[window.samples >= first] = point
    axes = [_AXIS[c] for c in criterion.components]
    offset = window.signals.position[window.samples][:, axes] - points[:, axes]
    known = np.all(np.isfinite(offset), axis=1)
    distance = np.where(known, np.linalg.norm(np.nan_to_num(offset), axis=1), math.inf)
    condition = ((window.ready & known)[:, None] & window.debounced(min_duration)
                 & (distance[:, None] <= numbers['radius'][None, :]))
    return window.result(_first_true(condition))


def _timeout(window: _Window, criterion: Timeout, numbers: Mapping[str, FloatArray],
             min_duration: FloatArray) -> Tuple[IntArray, IntArray]:
    condition = window.elapsed[:, None] >= numbers['after_s'][None, :] - _TIME_EPS
    return window.result(_first_true(condition))


def _speed(window: _Window, criterion: Any, numbers: Mapping[str, FloatArray],
           min_duration: FloatArray, phase: PhaseSpec) -> Tuple[IntArray, IntArray]:
    """Evaluate speed_above or speed_below: judged at the window's middle, with a hold.

    As the machine's ``_speed_hold`` does.
    """
    signals = window.signals
    samples = window.samples
    centre_time = signals.centre_time[samples]
    judged = signals.centre_index[samples]
    usable = window.ready & np.isfinite(centre_time)
    # The machine skips an update whose window middle did not move (a gated glitch) and one
    # whose middle lies before the phase, and starts the hold over where the filter is not
    # ready; the rest are judged.
    seen = np.where(usable, centre_time, -math.inf)
    before = np.concatenate([[-math.inf], np.maximum.accumulate(seen)[:-1]])
    moved = centre_time > before + _TIME_EPS
    judge = usable & moved & (judged >= window.start)
    keep = ~usable | judge
    entries = np.nonzero(keep)[0]
    count = entries.size
    points = min_duration.shape[0]
    if count == 0:
        never = np.full(points, _NEVER, dtype=np.int64)
        return never, never
    judge_e = judge[entries]
    judged_e = np.where(judge_e, judged[entries], 0)
    axes = [_AXIS[c] for c in (criterion.components or phase.variables)]
    speed = np.where(judge_e, np.linalg.norm(
        np.nan_to_num(signals.centre_velocity[samples[entries]][:, axes]), axis=1), 0.0)
    judged_time = signals.times[judged_e]
    debounced = ((judged_time - signals.times[window.start])[:, None]
                 >= min_duration[None, :] - _TIME_EPS)
    if isinstance(criterion, SpeedAbove):
        holding = speed[:, None] > numbers['threshold'][None, :]
    else:
        peak = np.maximum.accumulate(speed)
        level = np.zeros((count, points))
        if 'threshold' in numbers:
            level = np.maximum(level, numbers['threshold'][None, :])
        if 'peak_fraction' in numbers:
            level = np.maximum(level, numbers['peak_fraction'][None, :] * peak[:, None])
        holding = ((peak[:, None] >= numbers['min_peak'][None, :])
                   & (speed[:, None] < level))
    on = judge_e[:, None] & debounced & holding
    rows = np.arange(count)[:, None]
    run_start = np.maximum.accumulate(np.where(on, -1, rows), axis=0) + 1
    run_start = np.minimum(run_start, count - 1)
    held = judged_time[:, None] - judged_time[run_start] >= numbers['hold_s'][None, :] - _TIME_EPS
    first = _first_true(on & held)
    fired = first < count
    safe = np.minimum(first, count - 1)
    fire_sample = np.where(fired, samples[entries[safe]], _NEVER)
    boundary = np.where(fired, judged_e[run_start[safe, np.arange(points)]], _NEVER)
    return fire_sample, boundary


_NUMERIC = {
    AccelerationBelow: ('threshold', 'min_velocity'),
    VelocitySignChange: ('min_speed',),
    PositionReached: ('radius',),
    Timeout: ('after_s',),
    SpeedAbove: ('threshold', 'hold_s'),
    SpeedBelow: ('threshold', 'peak_fraction', 'min_peak', 'hold_s'),
}


def _criterion_numbers(criterion: Criterion, overrides: Mapping[str, FloatArray],
                       points: int) -> Dict[str, FloatArray]:
    """Return the criterion's numeric parameters as arrays of ``points`` (not the None ones)."""
    out: Dict[str, FloatArray] = {}
    for name in _NUMERIC.get(type(criterion), ()):
        if name in overrides:
            out[name] = np.asarray(overrides[name], dtype=float)
            continue
        value = getattr(criterion, name)
        if value is not None:
            out[name] = np.full(points, float(value))
    return out


def _fire(window: _Window, criterion: Criterion, numbers: Mapping[str, FloatArray],
          min_duration: FloatArray, phase: PhaseSpec) -> Tuple[IntArray, IntArray]:
    if isinstance(criterion, AccelerationBelow):
        return _acceleration_below(window, criterion, numbers, min_duration)
    if isinstance(criterion, VelocitySignChange):
        return _velocity_sign_change(window, criterion, numbers, min_duration)
    if isinstance(criterion, EventCriterion):
        return _event(window, criterion, numbers, min_duration)
    if isinstance(criterion, PositionReached):
        return _position_reached(window, criterion, numbers, min_duration)
    if isinstance(criterion, Timeout):
        return _timeout(window, criterion, numbers, min_duration)
    if isinstance(criterion, (SpeedAbove, SpeedBelow)):
        return _speed(window, criterion, numbers, min_duration, phase)
    if isinstance(criterion, TauComplete):
        never = np.full(min_duration.shape[0], _NEVER, dtype=np.int64)
        return never, never      # no duration is ever set on a recording
    raise TaskSpecError(f'internal: no search for criterion {criterion.kind!r}')


def evaluate_phase(signals: Signals, instance: Instance, phase: PhaseSpec,
                   criteria: Sequence[Criterion], overrides: Mapping[int, Mapping[str, Any]],
                   min_duration: ArrayLike) -> Tuple[IntArray, IntArray]:
    """
    Return where a phase instance ends, for a grid of parameters, as the machine would end it.

    Parameters
    ----------
    signals : Signals
        The recording's.
    instance : Instance
        The segment: the phase starts on ``instance.start``.
    phase : PhaseSpec
        The phase (its variables; its criteria are ``criteria``).
    criteria : sequence of Criterion
        The phase's end criteria in priority order.
    overrides : mapping of int to mapping
        Criterion position -> numeric parameters as arrays of shape (P,), replacing its own.
    min_duration : array_like, shape (P,)
        The phase's ``min_duration_s`` at each grid point [s].

    Returns
    -------
    boundary : ndarray of int, shape (P,)
        The sample the phase ends on (a large number where nothing fires within the horizon).
    which : ndarray of int, shape (P,)
        The position of the criterion that ended it (-1: none).

    """
    duration = np.asarray(min_duration, dtype=float)
    points = duration.shape[0]
    window = _Window(signals, instance)
    best_fire = np.full(points, _NEVER, dtype=np.int64)
    best_boundary = np.full(points, _NEVER, dtype=np.int64)
    which = np.full(points, -1, dtype=np.int64)
    for number, criterion in enumerate(criteria):
        numbers = _criterion_numbers(criterion, overrides.get(number, {}), points)
        fire, boundary = _fire(window, criterion, numbers, duration, phase)
        earlier = fire < best_fire        # a tie goes to the earlier criterion, as in the machine
        best_fire = np.where(earlier, fire, best_fire)
        best_boundary = np.where(earlier, boundary, best_boundary)
        which = np.where(earlier, number, which)
    return best_boundary, which


# -- the search ------------------------------------------------------------------------------
@dataclass(frozen=True)
class CandidateResult:
    """
    The best parameters found for one candidate (a kind, with its name choices made).

    Attributes
    ----------
    kind : str
        Criterion kind.
    raw : dict
        The criterion in task-file form.
    criterion : Criterion
        The same, checked.
    min_duration_s : float
        The phase's ``min_duration_s`` with it [s].
    errors : ndarray of int, shape (k,)
        Per labelled segment of the phase: the sample it ends on minus the labelled one
        (the horizon past the label where nothing fired).
    loo_errors : ndarray of int, shape (k,)
        The same, each with the parameters chosen on the other labelled cycles.
    ranges : dict of str to (float, float)
        Per searched interval parameter, the interval of values around the one chosen that
        end the labelled segments as well (on the fine line).

    """

    kind: str
    raw: Dict[str, Any]
    criterion: Criterion
    min_duration_s: float
    errors: IntArray
    loo_errors: IntArray
    ranges: Dict[str, Tuple[float, float]] = field(default_factory=dict, hash=False)

    @property
    def exact(self) -> int:
        """Return how many labelled segments it ends on their labelled sample."""
        return int(np.sum(self.errors == 0))

    @property
    def loo_exact(self) -> int:
        """Return how many it ends exactly when learned without their cycle."""
        return int(np.sum(self.loo_errors == 0))

    def rank(self) -> Tuple[int, int]:
        """Return the key candidates are compared by (lower is better).

        First the error on the labelled segments when each cycle is left out of the search
        (what the rule will do on cycles nobody labelled: a rule that reproduces every label
        on a knife's edge misses by far there), then the error with all of them.
        """
        return (int(np.sum(np.abs(self.loo_errors))), int(np.sum(np.abs(self.errors))))


@dataclass(frozen=True)
class PhaseLearning:
    """
    What the search found for one slot.

    Attributes
    ----------
    phase : str
        The phase.
    chosen : CandidateResult
        The criterion put in the slot.
    tried : tuple of CandidateResult
        Every candidate's best, in the template's order.
    instances : tuple of Instance
        The labelled segments of the phase.

    """

    phase: str
    chosen: CandidateResult
    tried: Tuple[CandidateResult, ...]
    instances: Tuple[Instance, ...]


@dataclass(frozen=True)
class LearnedTask:
    """
    The learned task.

    Attributes
    ----------
    spec : TaskSpec
        The task with every slot filled (checked as a task file).
    data : dict
        The same as plain data, the template's keys in its order (the caller adds the
        ``learned`` block, with what it scored).
    phases : dict of str to PhaseLearning
        Per slot.
    cpu_s : float
        CPU time of the search [s] (the filter's run, :func:`compute_signals`, not counted).

    """

    spec: TaskSpec
    data: Dict[str, Any]
    phases: Dict[str, PhaseLearning]
    cpu_s: float


def _grid(axes: Mapping[str, FloatArray]) -> Dict[str, FloatArray]:
    """Every combination of the axes' values, as flat arrays (the first axis slowest)."""
    if not axes:
        return {}
    mesh = np.meshgrid(*axes.values(), indexing='ij')
    return {name: values.ravel() for name, values in zip(axes, mesh)}


def _cost(errors: IntArray, horizon: IntArray) -> Tuple[IntArray, IntArray]:
    """(misses, total absolute error) per grid point from (k, P) errors."""
    wrong = np.abs(errors) > 0
    size = np.minimum(np.abs(errors), horizon[:, None])
    return wrong.sum(axis=0), size.sum(axis=0)


def _best_point(misses: IntArray, total: IntArray, shape: Tuple[int, ...]) -> int:
    """Return the grid point of least (misses, total) farthest inside their region."""
    best = misses == misses.min()
    best &= total == total[best].min()
    if not shape:
        return int(np.argmax(best))
    region = best.reshape(shape)
    # The grid's edge is the template's bound: the region stops there too.
    depth = ndimage.distance_transform_edt(np.pad(region, 1))[tuple(slice(1, -1)
                                                                    for _ in shape)]
    return int(np.argmax(depth.ravel()))


class _Search:
    """The grid search of one candidate assignment of one slot."""

    def __init__(self, signals: Signals, phase: PhaseSpec, slot: LearnSlot,
                 candidate: Candidate, names: Mapping[str, str], instances: Sequence[Instance],
                 targets: Mapping[str, Any]) -> None:
        self.signals = signals
        self.phase = phase
        self.slot = slot
        self.candidate = candidate
        self.names = dict(names)
        self.instances = list(instances)
        self.targets = targets
        self.horizon = np.array([i.horizon - i.end + 1 for i in instances], dtype=np.int64)
        self.axes: Dict[str, Tuple[float, float, int]] = {
            name: (low, high, candidate.steps[name])
            for name, (low, high) in candidate.ranges.items()}
        limit = min(i.end - i.start for i in instances) * signals.period
        timeouts = [c.after_s for c in phase.end if isinstance(c, Timeout)]
        if isinstance(slot.min_duration_s, tuple):
            low, high = slot.min_duration_s
            high = min([high, limit, *timeouts])
            if high > low:
                self.axes['min_duration_s'] = (low, high, slot.min_duration_steps)
            self.fixed_min_duration = low
        else:
            self.fixed_min_duration = (slot.min_duration_s if slot.min_duration_s is not None
                                       else phase.min_duration_s)
        middle = {name: 0.5 * (low + high) for name, (low, high, _) in self.axes.items()
                  if name != 'min_duration_s'}
        self.prototype = build_criterion(candidate, self.names, middle, phase.name,
                                         phase.variables, targets)
        self.criteria = list(phase.end)
        self.criteria.insert(slot.position, self.prototype)

    def errors(self, points: Mapping[str, FloatArray], count: int) -> IntArray:
        """Return the (k, P) errors [samples] of grid points on the labelled segments."""
        overrides = {name: values for name, values in points.items()
                     if name != 'min_duration_s'}
        duration = points.get('min_duration_s', np.full(count, self.fixed_min_duration))
        rows = []
        for k, instance in enumerate(self.instances):
            boundary, _ = evaluate_phase(self.signals, instance, self.phase, self.criteria,
                                         {self.slot.position: overrides}, duration)
            rows.append(np.where(boundary >= _NEVER, self.horizon[k],
                                 boundary - instance.end))
        return np.array(rows, dtype=np.int64).reshape(len(rows), count)

    def coarse(self) -> Tuple[Dict[str, FloatArray], Dict[str, FloatArray], IntArray]:
        axes = {name: np.linspace(low, high, steps)
                for name, (low, high, steps) in self.axes.items()}
        points = _grid(axes)
        count = next(iter(points.values())).shape[0] if points else 1
        return axes, points, self.errors(points, count)

    def choose(self, axes: Mapping[str, FloatArray], errors: IntArray,
               rows: Sequence[int]) -> int:
        """Return the best grid point for the labelled segments ``rows``."""
        shape = tuple(len(v) for v in axes.values())
        misses, total = _cost(errors[list(rows)], self.horizon[list(rows)])
        return _best_point(misses, total, shape)

    def refine(self, start: Dict[str, float]) -> Tuple[Dict[str, float],
                                                       Dict[str, Tuple[float, float]]]:
        """Centre each interval parameter in its best range on a fine line (twice over)."""
        point = dict(start)
        ranges: Dict[str, Tuple[float, float]] = {}
        for _ in range(2):
            for name, (low, high, _steps) in self.axes.items():
                line = np.unique(np.concatenate([np.linspace(low, high, _FINE_STEPS),
                                                 [point[name]]]))
                points = {other: np.full(line.size, value) for other, value in point.items()}
                points[name] = line
                misses, total = _cost(self.errors(points, line.size), self.horizon)
                best = (misses == misses.min())
                best &= total == total[best].min()
                here = int(np.searchsorted(line, point[name]))
                if not best[here]:
                    here = int(np.argmax(best))
                first = here
                while first > 0 and best[first - 1]:
                    first -= 1
                last = here
                while last < line.size - 1 and best[last + 1]:
                    last += 1
                point[name] = float(0.5 * (line[first] + line[last]))
                ranges[name] = (float(line[first]), float(line[last]))
        return point, ranges

    def result(self, point: Mapping[str, float], ranges: Dict[str, Tuple[float, float]],
               loo_errors: IntArray) -> CandidateResult:
        rounded = {name: _round(value, *ranges.get(name, (value, value)))
                   for name, value in point.items()}
        numbers: Dict[str, float | None] = {
            name: value for name, value in rounded.items() if name != 'min_duration_s'}
        raw = self.candidate.raw(self.names, numbers)
        criterion = build_criterion(self.candidate, self.names, numbers, self.phase.name,
                                    self.phase.variables, self.targets)
        duration = rounded.get('min_duration_s', self.fixed_min_duration)
        errors = self._errors_of(criterion, duration)
        return CandidateResult(self.candidate.kind, raw, criterion, duration, errors,
                               loo_errors, ranges)

    def _errors_of(self, criterion: Criterion, min_duration: float) -> IntArray:
        criteria = list(self.phase.end)
        criteria.insert(self.slot.position, criterion)
        out = []
        for k, instance in enumerate(self.instances):
            boundary, _ = evaluate_phase(self.signals, instance, self.phase, criteria, {},
                                         np.array([min_duration]))
            out.append(self.horizon[k] if boundary[0] >= _NEVER
                       else int(boundary[0] - instance.end))
        return np.array(out, dtype=np.int64)


def _round(value: float, low: float, high: float) -> float:
    """Return the value with the fewest significant digits (3 or more) in [low, high].

    The file is read by people; the chosen value is the middle of the range that works.
    """
    if value == 0.0 or not math.isfinite(value):
        return float(value)
    for digits in range(3, 10):
        rounded = float(f'{value:.{digits}g}')
        if low - _TIME_EPS <= rounded <= high + _TIME_EPS:
            return rounded
    return float(value)


def _search(search: _Search, cycles: Sequence[int]) -> CandidateResult:
    axes, points, errors = search.coarse()
    everything = list(range(len(search.instances)))
    best = search.choose(axes, errors, everything)
    point, ranges = search.refine({name: float(values[best])
                                   for name, values in points.items()})
    # Left out one cycle at a time: chosen on the other cycles' segments (on the coarse grid),
    # scored on its own.
    loo = np.zeros(len(search.instances), dtype=np.int64)
    for cycle in sorted(set(cycles)):
        held = [k for k in everything if cycles[k] == cycle]
        rest = [k for k in everything if cycles[k] != cycle]
        loo[held] = (errors[held, search.choose(axes, errors, rest)] if rest
                     else search.horizon[held])
    return search.result(point, ranges, loo)


def learn_task(template: TaskTemplate, signals: Signals, labels: Labels) -> LearnedTask:
    """
    Fill every slot of a template with the criterion that best ends the labelled segments.

    Parameters
    ----------
    template : TaskTemplate
        The task with its slots.
    signals : Signals
        The recording's (:func:`compute_signals` with the template's filter).
    labels : Labels
        The labelled segments (checked against the template's phases).

    Returns
    -------
    LearnedTask

    Raises
    ------
    LearningError
        A slot's phase has no labelled segment.

    """
    started = time.process_time()
    instances = instances_from_labels(labels, signals.times)
    spec = template.spec
    phases: Dict[str, PhaseLearning] = {}
    event_names = sorted(signals.events)
    for name, slot in template.slots.items():
        phase = spec.phase(name)
        mine = [i for i in instances if i.phase == name]
        if not mine:
            raise LearningError(f'labels {labels.source!r}: no segment of phase {name!r}, whose '
                                f'criterion the template {template.source!r} leaves to learn; '
                                f'labelled: {", ".join(labels.phases())}')
        # Segments without a cycle are left out one by one.
        cycles = [i.cycle if i.cycle is not None else -1 - k for k, i in enumerate(mine)]
        tried = []
        for candidate in slot.candidates:
            assignments = candidate.assignments(event_names)
            if not assignments and candidate.events_from_recording:
                continue       # the recording has no events: nothing to try
            for names in assignments:
                search = _Search(signals, phase, slot, candidate, names, mine, spec.targets)
                tried.append(_search(search, cycles))
        if not tried:
            raise LearningError(f'phase {name!r}: no candidate could be tried (an event '
                                'criterion, but the recording has no events)')
        chosen = min(enumerate(tried), key=lambda item: (item[1].rank(), item[0]))[1]
        phases[name] = PhaseLearning(name, chosen, tuple(tried), tuple(mine))
    data = _filled(template, phases)
    learned = TaskSpec.from_dict(copy.deepcopy(data), source=f'{template.source} (learned)')
    return LearnedTask(learned, data, phases, time.process_time() - started)


def _filled(template: TaskTemplate, phases: Mapping[str, PhaseLearning]) -> Dict[str, Any]:
    """Return the template's data with each slot replaced by its learned criterion."""
    data = copy.deepcopy(template.data)
    for raw_phase in data['phases']:
        learning = phases.get(raw_phase['name'])
        if learning is None:
            continue
        raw_phase['end'] = [learning.chosen.raw if isinstance(item, dict) and 'learn' in item
                            else item for item in raw_phase['end']]
        raw_phase['min_duration_s'] = learning.chosen.min_duration_s
    return data


# -- scoring a task file against labels ------------------------------------------------------
@dataclass(frozen=True)
class BoundaryScore:
    """
    A reference segment (labelled or true) against the segment the machine made there.

    Attributes
    ----------
    phase : str
        Its phase.
    start, end : int
        The reference's first and last samples.
    found_start, found_end : int
        The machine's segment of that phase overlapping it most (-1: none, a miss).
    reason : str
        What ended the machine's segment.
    valid : bool
        Whether the machine took it as a demonstration.
    start_ms, end_ms : float
        found minus reference [ms] (NaN for a miss).
    cycle : int or None
        The reference's cycle.

    """

    phase: str
    start: int
    end: int
    found_start: int
    found_end: int
    reason: str
    valid: bool
    start_ms: float
    end_ms: float
    cycle: int | None = None

    @property
    def missed(self) -> bool:
        """Return whether the machine made no segment of the phase there."""
        return self.found_end < 0


def score_boundaries(segments: Sequence[Segment], times: ArrayLike,
                     reference: Sequence[Instance]) -> List[BoundaryScore]:
    """
    Compare the machine's segments with reference segments of a recording.

    Parameters
    ----------
    segments : sequence of Segment
        From :func:`~.offline.segment_recording` over the whole recording (sample numbers
        count from its first sample).
    times : array_like, shape (m,)
        The recording's sample times [s].
    reference : sequence of Instance
        The labelled or true segments.

    Returns
    -------
    list of BoundaryScore
        One per reference segment, in its order.

    """
    t = np.asarray(times, dtype=float)
    by_phase: Dict[str, List[Segment]] = {}
    for segment in segments:
        by_phase.setdefault(segment.phase, []).append(segment)
    starts = {phase: np.array([s.start_sample for s in found])
              for phase, found in by_phase.items()}
    ends = {phase: np.array([s.end_sample for s in found]) for phase, found in by_phase.items()}
    out = []
    for instance in reference:
        found = by_phase.get(instance.phase, [])
        best = -1
        if found:
            overlap = (np.minimum(ends[instance.phase], instance.end)
                       - np.maximum(starts[instance.phase], instance.start))
            if overlap.max() > 0:
                best = int(np.argmax(overlap))
        if best < 0:
            out.append(BoundaryScore(instance.phase, instance.start, instance.end, -1, -1, '',
                                     False, math.nan, math.nan, instance.cycle))
            continue
        segment = found[best]
        out.append(BoundaryScore(
            instance.phase, instance.start, instance.end, segment.start_sample,
            segment.end_sample, segment.reason, segment.valid,
            1e3 * float(t[segment.start_sample] - t[instance.start]),
            1e3 * float(t[segment.end_sample] - t[instance.end]), instance.cycle))
    return out


def summarise_errors(scores: Sequence[BoundaryScore]) -> Dict[str, Any]:
    """Return the end-boundary errors of scores: count, exact, missed, median and worst [ms]."""
    errors = np.array([abs(s.end_ms) for s in scores if not s.missed])
    half_sample = 1e-3
    return {'boundaries': len(scores), 'missed': sum(1 for s in scores if s.missed),
            'exact': int(np.sum(errors < half_sample)) if errors.size else 0,
            'median_ms': round(float(np.median(errors)), 2) if errors.size else None,
            'worst_ms': round(float(errors.max()), 2) if errors.size else None}


def rule_counts(segments: Sequence[Segment]) -> Dict[str, Dict[str, Dict[str, int]]]:
    """Per phase and end reason: the segments accepted (demonstrations) and rejected."""
    out: Dict[str, Dict[str, Dict[str, int]]] = {}
    for segment in segments:
        counts = out.setdefault(segment.phase, {}).setdefault(
            segment.reason, {'accepted': 0, 'rejected': 0})
        counts['accepted' if segment.valid else 'rejected'] += 1
    return out


def unlabelled(reference: Sequence[Instance], labelled: Sequence[Instance]) -> List[Instance]:
    """Return the reference segments that overlap no labelled segment (the cycles not labelled).

    A reference segment sharing only a boundary sample with a labelled one is unlabelled.
    """
    spans = sorted((i.start, i.end) for i in labelled)
    out = []
    for instance in reference:
        if not any(min(end, instance.end) - max(start, instance.start) > 0
                   for start, end in spans):
            out.append(instance)
    return out


def candidate_name(result: CandidateResult) -> str:
    """Return a candidate's short name: its kind and names (``velocity_sign_change z+``)."""
    criterion = result.criterion
    if isinstance(criterion, (AccelerationBelow, VelocitySignChange)):
        suffix = criterion.component
        if isinstance(criterion, VelocitySignChange):
            suffix += '+' if criterion.direction == 'negative_to_positive' else '-'
        return f'{result.kind} {suffix}'
    if isinstance(criterion, EventCriterion):
        return f'event:{criterion.name}'
    if isinstance(criterion, (SpeedAbove, SpeedBelow, PositionReached)):
        return f'{result.kind} {"".join(criterion.components)}'
    return result.kind
