"""
The training pipeline, without ROS: recordings -> segments -> robust fit of every phase -> model.

A recording (a rosbag2 directory or file, or a CSV file) is segmented offline with the task's
:class:`~motion_model.core.segmentation.TaskSpec` by the same state machine the nodes run, so the
model is trained on exactly the segments the robot will later detect.  The valid segments of
each phase are its demonstrations; each phase is fitted with the outlier screening of
:mod:`motion_model.training.screening`; the result is a :class:`~motion_model.core.TaskModel` whose
metadata say where the data came from, how many demonstrations each phase had, which were
excluded and why, and the final-velocity constraints of the task file with
``from_demonstrations`` resolved as the executor resolves it (the velocity at tau = 1 of the
trajectory for the mean training conditions).

CSV recordings have a header ``time,x,y,z[,event]``: a row with a position is a pose sample, and
a non-empty ``event`` names a world event at that row's time (a row may hold only an event).
"""

from __future__ import annotations

import csv
import dataclasses
from dataclasses import dataclass, field
import io
import math
import os
import pathlib
import time
from typing import Any, Dict, List, Mapping, Sequence, Tuple

from motion_model.core import basis_derivative, ModelError, PhaseModel, TaskModel
from motion_model.core.execution import demonstrated_final_velocity
from motion_model.core.retarget import Retarget
from motion_model.core.segmentation import (AccelerationBelow, Criterion, EventCriterion,
                                            PhaseSpec, PositionReached, Segment,
                                            segment_recording, SegmentationError, SpeedAbove,
                                            SpeedBelow, TaskSpec, TauComplete, Timeout,
                                            VelocitySignChange)
from motion_model.core.segmentation.phases import FROM_DEMONSTRATIONS
from motion_model.training import bag as bagio
from motion_model.training.screening import (DEFAULT_MAX_FRACTION, DEFAULT_THRESHOLD,
                                             Exclusion, robust_fit, RobustFit)
import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = [
    'TrainingError',
    'NoCompletePhaseError',
    'Recording',
    'DemonstrationSource',
    'PhaseTraining',
    'TrainingResult',
    'read_csv_recording',
    'write_csv_recording',
    'load_recordings',
    'describe_criterion',
    'train',
    'train_files',
    'retargeted_recording',
]

FloatArray = NDArray[np.float64]
PathLike = str | os.PathLike[str]


class TrainingError(Exception):
    """Training cannot produce a model; the message names the recordings and the phase."""


class NoCompletePhaseError(TrainingError):
    """A phase has no complete demonstration: the message says which criterion never fired."""


@dataclass(frozen=True)
class Recording:
    """One recording as arrays, whatever file it came from.

    Attributes
    ----------
    source : str
        Where it came from (a path as given), for messages and metadata.
    times : ndarray, shape (m,)
        Sample times [s], strictly increasing.
    positions : ndarray, shape (m, 3)
        Hand positions ``[x, y, z]`` [m].
    events : tuple of tuples
        World events ``(time [s], name, ...)`` on the same time base.
    events_topic : str or None
        The events topic that was read (None for CSV or when the bag had none).
    damage : motion_model.training.bag.BagDamage or None
        What was lost when the bag was cut off and read with ``strict=False`` (None: whole).
    targets : tuple of tuples
        Runtime targets ``(time [s], target name, point (3,) [m])`` from the task's target
        topics, on the same time base.
    """

    source: str
    times: FloatArray
    positions: FloatArray
    events: Tuple[Tuple[Any, ...], ...] = ()
    events_topic: str | None = None
    damage: bagio.BagDamage | None = None
    targets: Tuple[Tuple[float, str, FloatArray], ...] = ()


@dataclass(frozen=True)
class DemonstrationSource:
    """Where a demonstration of a phase came from.

    Attributes
    ----------
    source : str
        The recording.
    segment : int
        The segment index in that recording (the state machine's running count).
    start_s, end_s : float
        Times of its first and last sample in the recording [s].
    reason : str
        The end criterion that fired.
    """

    source: str
    segment: int
    start_s: float
    end_s: float
    reason: str


@dataclass
class PhaseTraining:
    """Everything training learned about one phase.

    Attributes
    ----------
    spec : PhaseSpec
        The phase in the task file.
    demos : list of (t (m_i,), y (m_i, d))
        The valid segments, times relative to their start [s], positions [m].
    conditions : ndarray, shape (n, q)
        Their conditions Q_i.
    sources : list of DemonstrationSource
        Where each demonstration came from (same order).
    reasons : dict of str to int
        How many segments (valid or not) each end criterion ended.
    n_invalid : int
        Segments ended by a criterion that does not make a demonstration (timeout, drop).
    fit : RobustFit or None
        The screening and the fitted model (None until fitted).
    final_velocity : dict of str to float
        Mean over the kept demonstrations of the velocity at tau = 1 of every variable [m/s].
    final_velocity_std : dict of str to float
        Its sample standard deviation [m/s].
    """

    spec: PhaseSpec
    demos: List[Tuple[FloatArray, FloatArray]] = field(default_factory=list)
    conditions: FloatArray = field(default_factory=lambda: np.empty((0, 0)))
    sources: List[DemonstrationSource] = field(default_factory=list)
    reasons: Dict[str, int] = field(default_factory=dict)
    n_invalid: int = 0
    fit: RobustFit | None = None
    final_velocity: Dict[str, float] = field(default_factory=dict)
    final_velocity_std: Dict[str, float] = field(default_factory=dict)

    @property
    def name(self) -> str:
        """Return the phase name."""
        return self.spec.name

    @property
    def model(self) -> PhaseModel:
        """Return the fitted phase model."""
        if self.fit is None:
            raise TrainingError(f"phase '{self.name}' is not fitted")
        return self.fit.model

    @property
    def exclusions(self) -> Tuple[Exclusion, ...]:
        """Return the excluded demonstrations (indices into ``demos``)."""
        return () if self.fit is None else self.fit.exclusions

    @property
    def kept(self) -> Tuple[int, ...]:
        """Return the indices of the demonstrations the model was fitted on."""
        return () if self.fit is None else self.fit.included_indices


@dataclass
class TrainingResult:
    """The trained model with what it was trained on.

    Attributes
    ----------
    task_model : TaskModel
        The model (save it with :meth:`TaskModel.save`).
    spec : TaskSpec
        The task.
    phases : dict of str to PhaseTraining
        Per phase, in task order.
    sources : tuple of str
        The recordings.
    n_samples : int
        Pose samples read over all recordings.
    timings : dict of str to float
        Wall time of each step [s]: ``read``, ``segment``, ``fit``, ``total``.
    recordings : tuple of Recording
        The recordings, as read.
    segments : tuple of tuple of Segment
        Per recording, every segment the state machine cut (valid or not), in time order:
        what the report draws a learned task's boundaries from.
    """

    task_model: TaskModel
    spec: TaskSpec
    phases: Dict[str, PhaseTraining]
    sources: Tuple[str, ...]
    n_samples: int
    timings: Dict[str, float]
    recordings: Tuple[Recording, ...] = ()
    segments: Tuple[Tuple[Segment, ...], ...] = ()


# -- recordings ------------------------------------------------------------------------------
def retargeted_recording(recording: Recording, retarget: Retarget) -> Recording:
    """Return a recording mapped by ``retarget``: positions scaled and moved, times stretched.

    Times stretch about the first sample, so stamps stay near the recording's; the world's
    events and the runtime targets (moved as the hand's points) go with them.
    """
    start = float(recording.times[0]) if recording.times.size else 0.0
    events = tuple((float(retarget.times(event[0], start)),) + tuple(event[1:])
                   for event in recording.events)
    targets = tuple((float(retarget.times(t, start)), name, retarget.positions(point))
                    for t, name, point in recording.targets)
    return dataclasses.replace(recording, times=retarget.times(recording.times, start),
                               positions=retarget.positions(recording.positions),
                               events=events, targets=targets)


def _csv_error(path: PathLike, line: int, message: str) -> TrainingError:
    return TrainingError(f'{os.fspath(path)} line {line}: {message}')


def read_csv_recording(path: PathLike) -> Recording:
    """Read a recording from CSV (header ``time,x,y,z[,event]``, see the module docstring).

    Parameters
    ----------
    path : str or path-like
        The CSV file.

    Returns
    -------
    Recording
        Pose samples in file order (times must increase), events with their times.

    Raises
    ------
    TrainingError
        Unreadable file, missing columns, a cell that is not a number, time not increasing.
    """
    source = os.fspath(path)
    try:
        text = pathlib.Path(source).read_text(encoding='utf-8')
    except (OSError, UnicodeDecodeError) as err:
        raise TrainingError(f'{source}: cannot read the CSV recording ({err})') from None
    rows = [row for row in csv.reader(io.StringIO(text)) if any(cell.strip() for cell in row)]
    if not rows:
        raise TrainingError(f'{source}: empty; expected a header time,x,y,z[,event]')
    header = [cell.strip() for cell in rows[0]]
    missing = [c for c in ('time', 'x', 'y', 'z') if c not in header]
    if missing:
        raise TrainingError(f'{source}: no column(s) {missing}; the header is {header}, '
                            'expected time,x,y,z[,event]')
    col = {name: header.index(name) for name in header}
    times: List[float] = []
    xyz: List[List[float]] = []
    events: List[Tuple[float, str]] = []
    for line, row in enumerate(rows[1:], start=2):
        cells = [cell.strip() for cell in row] + [''] * (len(header) - len(row))

        def number(name: str, line: int = line, cells: List[str] = cells) -> float:
            try:
                value = float(cells[col[name]])
            except ValueError:
                raise _csv_error(source, line, f"column '{name}': {cells[col[name]]!r} is not "
                                 'a number') from None
            if not math.isfinite(value):
                raise _csv_error(source, line, f"column '{name}' is not finite")
            return value
        stamp = number('time')
        event = cells[col['event']] if 'event' in col else ''
        if event:
            events.append((stamp, event))
        if any(cells[col[c]] for c in ('x', 'y', 'z')) or not event:
            if times and stamp <= times[-1]:
                raise _csv_error(source, line, f'time {stamp!r} does not increase (previous '
                                 f'{times[-1]!r})')
            times.append(stamp)
            xyz.append([number('x'), number('y'), number('z')])
    if not times:
        raise TrainingError(f'{source}: no pose samples')
    return Recording(source, np.asarray(times), np.asarray(xyz).reshape(-1, 3),
                     tuple(sorted(events, key=lambda e: e[0])))


def write_csv_recording(path: PathLike, times: ArrayLike, positions: ArrayLike,
                        events: Sequence[Sequence[Any]] = ()) -> None:
    """Write a recording as CSV (``time,x,y,z,event``) that :func:`read_csv_recording` reads.

    Numbers are written with ``repr`` so they read back bit for bit.

    Parameters
    ----------
    path : str or path-like
        The file to write.
    times : array_like, shape (m,)
        [s].
    positions : array_like, shape (m, 3)
        [m].
    events : sequence of (time, name, ...)
        World events; each becomes a row of its own.
    """
    t = np.asarray(times, dtype=float)
    p = np.asarray(positions, dtype=float)
    if t.ndim != 1 or p.shape != (t.size, 3):
        raise TrainingError(f'{os.fspath(path)}: expected times (m,) and positions (m, 3), got '
                            f'{t.shape} and {p.shape}')
    rows: List[Tuple[float, int, List[str]]] = [
        (float(ti), 0, [repr(float(ti)), repr(float(x)), repr(float(y)), repr(float(z)), ''])
        for ti, (x, y, z) in zip(t, p)]
    rows += [(float(e[0]), 1, [repr(float(e[0])), '', '', '', str(e[1])]) for e in events]
    rows.sort(key=lambda r: (r[0], r[1]))
    with open(path, 'w', encoding='utf-8', newline='') as out:
        writer = csv.writer(out)
        writer.writerow(['time', 'x', 'y', 'z', 'event'])
        writer.writerows(r[2] for r in rows)


def load_recordings(paths: Sequence[PathLike], *, pose_topic: str = bagio.DEFAULT_POSE_TOPIC,
                    events_topic: str | None = bagio.DEFAULT_EVENTS_TOPIC,
                    events_required: bool = False,
                    progress: bool | None = None, strict: bool = True,
                    target_topics: Mapping[str, str] | None = None) -> List[Recording]:
    """Read recordings: ``*.csv`` files as CSV, everything else as rosbag2.

    Parameters
    ----------
    paths : sequence of str or path-like
        Bags (directories, ``.mcap`` or ``.db3`` files) and CSV files.
    pose_topic, events_topic : str
        Topics of the bags (see :func:`motion_model.training.bag.read_recording`).
    events_required : bool
        A bag without the events topic is an error.
    progress : bool or None
        Progress bar while reading a bag (None: when stderr is a terminal).
    strict : bool
        Refuse a cut-off bag (default); False reads its complete messages and issues a
        :class:`~motion_model.training.bag.DamagedBagWarning` saying what was lost.
    target_topics : mapping of str to str, optional
        Target name -> its PointStamped topic (a task's ``topics.targets``); every bag must
        have them (CSV files have no targets).

    Returns
    -------
    list of Recording

    Raises
    ------
    motion_model.training.bag.BagError
        A bag cannot be read.
    TrainingError
        A CSV file cannot be read, or no path is given.
    """
    if not paths:
        raise TrainingError('no recording given: expected at least one bag or CSV file')
    out = []
    for path in paths:
        source = os.fspath(path)
        if source.lower().endswith('.csv'):
            out.append(read_csv_recording(source))
            continue
        names = dict(target_topics or {})
        rec = bagio.read_recording(source, pose_topic=pose_topic, events_topic=events_topic,
                                   events_required=events_required, progress=progress,
                                   strict=strict, target_topics=list(names.values()))
        out.append(Recording(source, rec.times, rec.positions, tuple(rec.events),
                             rec.events_topic, rec.damage,
                             tuple((target.time, _target_name(names, target.topic),
                                    target.point) for target in rec.targets)))
    return out


def _target_name(names: Mapping[str, str], topic: str) -> str:
    """Return the target whose topic a bag's stored ``topic`` is (as the bag reader matched it)."""
    stored = topic if topic.startswith('/') else '/' + topic
    for name, wanted in names.items():
        full = wanted if wanted.startswith('/') else '/' + wanted
        if stored == full or (not wanted.startswith('/') and stored.endswith(full)):
            return name
    raise TrainingError(f'internal: target topic {topic} matches none of {dict(names)}')


# -- criteria in words -----------------------------------------------------------------------
def describe_criterion(criterion: Criterion) -> str:
    """Say in words what an end criterion waits for (for error messages and the report)."""
    if isinstance(criterion, AccelerationBelow):
        moving = ('' if criterion.min_velocity is None else
                  f' while its velocity is at least {criterion.min_velocity:g} m/s')
        return (f'acceleration_below ({criterion.component} acceleration below '
                f'{criterion.threshold:g} m/s^2{moving})')
    if isinstance(criterion, PositionReached):
        return (f'position_reached (within {criterion.radius:g} m of target '
                f"'{criterion.target}')")
    if isinstance(criterion, EventCriterion):
        return f"event:{criterion.name} (a world event named '{criterion.name}')"
    if isinstance(criterion, VelocitySignChange):
        return (f'velocity_sign_change ({criterion.component} velocity '
                f'{criterion.direction.replace("_", " ")}, after {criterion.min_speed:g} m/s)')
    if isinstance(criterion, SpeedAbove):
        return (f'speed_above (speed above {criterion.threshold:g} m/s for '
                f'{criterion.hold_s:g} s)')
    if isinstance(criterion, SpeedBelow):
        levels = ([f'{criterion.threshold:g} m/s'] if criterion.threshold is not None else []) \
            + ([f'{criterion.peak_fraction:g} of the peak'] if criterion.peak_fraction is not None
               else [])
        return (f'speed_below (speed below {" and ".join(levels)} for {criterion.hold_s:g} s, '
                f'after a peak of {criterion.min_peak:g} m/s)')
    if isinstance(criterion, TauComplete):
        return 'tau_complete (the planned duration elapsed)'
    if isinstance(criterion, Timeout):
        return f'timeout (after {criterion.after_s:g} s)'
    return criterion.reason


def _why_not_fired(criterion: Criterion, recordings: Sequence[Recording]) -> str:
    """Return a hint on why a criterion may never have fired on these recordings."""
    if isinstance(criterion, EventCriterion):
        names = sorted({str(e[1]) for rec in recordings for e in rec.events})
        if not names:
            topics = sorted({rec.events_topic for rec in recordings if rec.events_topic})
            return ('the recordings have no world events at all' +
                    (f' (events topic {", ".join(topics)} is empty)' if topics else
                     ' (no events topic: give it with --events-topic)'))
        return f"the recordings' events are named {', '.join(names)}"
    if isinstance(criterion, PositionReached) and criterion.point is None:
        return 'its target is only known at run time, so it never fires on a recording'
    if isinstance(criterion, TauComplete):
        return 'only an executor sets a duration, so it never fires on a recording'
    return ''


def _no_complete_phase(spec: TaskSpec, empty: Sequence[PhaseTraining],
                       recordings: Sequence[Recording], total_segments: int) -> str:
    sources = ', '.join(rec.source for rec in recordings)
    lines = []
    if total_segments == 0:
        last = spec.phases[-1]
        lines.append(
            f'no phase was ever completed in {sources}: the state machine waits for the end '
            f"of the last phase '{last.name}' to synchronise, and none of its criteria fired:")
        for criterion in last.end:
            if isinstance(criterion, (Timeout, TauComplete)):
                continue
            hint = _why_not_fired(criterion, recordings)
            lines.append(f'  - {describe_criterion(criterion)}' + (f': {hint}' if hint else ''))
        return '\n'.join(lines)
    for phase in empty:
        valid = [c for c in phase.spec.end if c.valid]
        fired = ', '.join(f'{reason} x{count}' for reason, count in sorted(phase.reasons.items()))
        lines.append(
            f"phase '{phase.name}': no complete demonstration in {sources}; "
            + (f'its {phase.n_invalid} segments ended by {fired}, which do not make a '
               'demonstration; ' if phase.reasons else 'no segment of it ended; ')
            + 'never fired:')
        for criterion in valid:
            if phase.reasons.get(criterion.reason, 0):
                continue
            hint = _why_not_fired(criterion, recordings)
            lines.append(f'  - {describe_criterion(criterion)}' + (f': {hint}' if hint else ''))
    return '\n'.join(lines)


# -- fitting ---------------------------------------------------------------------------------
def _phase_model(spec: TaskSpec, phase: PhaseSpec, ridge: Any) -> PhaseModel:
    return PhaseModel(n_harmonics=phase.n_harmonics, n_samples=spec.n_samples, ridge=ridge,
                      variable_names=phase.variables, condition_names=phase.conditions,
                      duration_regression=phase.duration == 'regressed', name=phase.name,
                      tolerance=phase.reconstruction_tolerance_m)


def _final_velocities(phase: PhaseTraining) -> None:
    """Mean and spread of the kept demonstrations' velocity at tau = 1, from their P_i."""
    model = phase.model
    coefficients = model.training.coefficients
    if coefficients is None:
        return
    slope = basis_derivative(1.0, model.n_harmonics)[0]             # (N + 2,)
    velocities = np.einsum('c,icd->id', slope, coefficients) / model.training.durations[:, None]
    for j, variable in enumerate(model.variable_names):
        phase.final_velocity[variable] = float(np.mean(velocities[:, j]))
        phase.final_velocity_std[variable] = (float(np.std(velocities[:, j], ddof=1))
                                              if velocities.shape[0] > 1 else 0.0)


def _exclusion_record(phase: PhaseTraining, item: Exclusion) -> Dict[str, Any]:
    where = phase.sources[item.index]
    record: Dict[str, Any] = {'demonstration': item.index, 'source': where.source,
                              'segment': where.segment, 'start_s': round(where.start_s, 6),
                              'kind': item.kind, 'message': item.message}
    if math.isfinite(item.score):
        record['score'] = round(item.score, 4)
    return record


def train(recordings: Sequence[Recording], spec: TaskSpec, *, robust: bool = True,
          threshold: float = DEFAULT_THRESHOLD, max_fraction: float = DEFAULT_MAX_FRACTION,
          ridge: Any = 0.0, read_time_s: float = 0.0) -> TrainingResult:
    """Segment recordings and fit every phase of the task.

    Parameters
    ----------
    recordings : sequence of Recording
        The data (see :func:`load_recordings`).
    spec : TaskSpec
        The task: its phases, criteria and N.
    robust : bool
        Screen every phase for outlying demonstrations (default); False fits all (the paper's
        plain regression), for comparison.
    threshold, max_fraction : float
        Of the screening, see :func:`motion_model.training.screening.screen_coefficients`.
    ridge : float or 'auto'
        Ridge setting of every phase model (0.0: the paper's pseudo-inverse).
    read_time_s : float
        Time spent reading the recordings [s], carried into ``timings``.

    Returns
    -------
    TrainingResult

    Raises
    ------
    NoCompletePhaseError
        A phase has no complete demonstration; says which criteria never fired.
    TrainingError
        A phase cannot be fitted (too few demonstrations, degenerate conditions).
    """
    if not recordings:
        raise TrainingError('no recording given: expected at least one bag or CSV file')
    started = time.perf_counter()
    if spec.retarget is not None and not spec.retarget.is_identity:
        # The task is the demonstrated one scaled onto a robot: so are its recordings.
        recordings = [retargeted_recording(rec, spec.retarget) for rec in recordings]
    phases = {p.name: PhaseTraining(spec=p) for p in spec.phases}
    collected: Dict[str, Tuple[List[Any], List[FloatArray]]] = {p.name: ([], [])
                                                                for p in spec.phases}
    total_segments = 0
    every: List[Tuple[Segment, ...]] = []
    for rec in recordings:
        try:
            segments: List[Segment] = segment_recording(spec, rec.times, rec.positions,
                                                        rec.events, targets=rec.targets)
        except SegmentationError as err:
            raise TrainingError(f'{rec.source}: cannot be segmented: {err}') from None
        total_segments += len(segments)
        every.append(tuple(segments))
        for segment in segments:
            phase = phases[segment.phase]
            phase.reasons[segment.reason] = phase.reasons.get(segment.reason, 0) + 1
            if not segment.valid:
                phase.n_invalid += 1
                continue
            phase.demos.append((segment.times - segment.times[0], segment.positions))
            collected[segment.phase][1].append(segment.conditions)
            phase.sources.append(DemonstrationSource(
                rec.source, segment.index, float(segment.times[0]), float(segment.times[-1]),
                segment.reason))
    segmented = time.perf_counter()
    empty = [p for p in phases.values() if not p.demos]
    if empty:
        raise NoCompletePhaseError(_no_complete_phase(spec, empty, recordings, total_segments))
    for phase in phases.values():
        phase.conditions = np.asarray(collected[phase.name][1], dtype=float)
        model = _phase_model(spec, phase.spec, ridge)
        try:
            phase.fit = robust_fit(model, phase.demos, phase.conditions, threshold=threshold,
                                   max_fraction=max_fraction if robust else 0.0,
                                   phase=phase.name)
        except ModelError as err:
            raise TrainingError(f"phase '{phase.name}' cannot be fitted from "
                                f'{len(phase.demos)} demonstrations in '
                                f"{', '.join(r.source for r in recordings)}: {err}") from None
        _final_velocities(phase)
    fitted = time.perf_counter()
    timings = {'read': read_time_s, 'segment': segmented - started, 'fit': fitted - segmented,
               'total': read_time_s + fitted - started}
    task_model = TaskModel([p.model for p in phases.values()], name=spec.name,
                           source=', '.join(r.source for r in recordings),
                           extra=_metadata(spec, phases, recordings, robust, threshold,
                                           max_fraction, timings))
    return TrainingResult(task_model=task_model, spec=spec, phases=phases,
                          sources=tuple(r.source for r in recordings),
                          n_samples=int(sum(r.times.size for r in recordings)),
                          timings=timings, recordings=tuple(recordings), segments=tuple(every))


def _metadata(spec: TaskSpec, phases: Mapping[str, PhaseTraining],
              recordings: Sequence[Recording], robust: bool, threshold: float,
              max_fraction: float, timings: Mapping[str, float]) -> Dict[str, Any]:
    """Return the model file's ``extra``: sources, counts, exclusions, resolved constraints."""
    constraints: Dict[str, Any] = {}
    for phase in phases.values():
        if not phase.spec.final_velocity:
            continue
        # The executor's reading of 'from_demonstrations' (the trajectory for the mean training
        # conditions), so the number here is the one the robot imposes.
        demonstrated = demonstrated_final_velocity(phase.model)
        variables = phase.model.variable_names
        resolved = {variable: (float(demonstrated[variables.index(variable)])
                               if value == FROM_DEMONSTRATIONS else float(value))
                    for variable, value in phase.spec.final_velocity.items()}
        constraints[phase.name] = {'final_velocity': resolved,
                                   'free_conditions': list(phase.spec.free_conditions)}
    damaged = {'damaged_sources': [{'source': r.source, 'damage': r.damage.describe()}
                                   for r in recordings if r.damage is not None]}
    return {
        'task_file': spec.source,
        'sources': [r.source for r in recordings],
        # Only when a bag was cut off: what the model was not trained on.
        **(damaged if damaged['damaged_sources'] else {}),
        # Only for a task file from `motion-model learn-segmentation`: its labels and errors.
        **({'segmentation_learned': {key: spec.learned.get(key) for key in
                                     ('recording', 'labels', 'template', 'errors')}}
           if spec.learned is not None else {}),
        'robust': {'enabled': robust, 'threshold': threshold, 'max_fraction': max_fraction},
        'training_time_s': round(timings['total'], 3),
        # The final-velocity constraints of the task file, 'from_demonstrations' resolved [m/s].
        'constraints': constraints,
        'phases': {
            phase.name: {
                'segments': sum(phase.reasons.values()),
                'reasons': dict(phase.reasons),
                'demonstrations': len(phase.demos),
                'used': len(phase.kept),
                'excluded': [_exclusion_record(phase, e) for e in phase.exclusions],
                'n_harmonics': phase.model.n_harmonics,
                'final_velocity_mean': {k: round(v, 6)
                                        for k, v in phase.final_velocity.items()},
                'final_velocity_std': {k: round(v, 6)
                                       for k, v in phase.final_velocity_std.items()},
            } for phase in phases.values()},
    }


def train_files(paths: Sequence[PathLike], task: TaskSpec | PathLike, *,
                pose_topic: str | None = None, events_topic: str | None = None,
                progress: bool | None = None, strict: bool = True,
                **options: Any) -> TrainingResult:
    """Read bags or CSV files and train (:func:`load_recordings` then :func:`train`).

    Parameters
    ----------
    paths : sequence of str or path-like
        Recordings.
    task : TaskSpec or str or path-like
        The task, or its YAML file.
    pose_topic, events_topic : str, optional
        Override the task file's topics.
    progress : bool or None
        Progress bar while reading (None: when stderr is a terminal).
    strict : bool
        Refuse a cut-off bag (default); False trains on its complete messages (see
        :func:`load_recordings`).
    **options
        Keyword arguments of :func:`train`.

    Returns
    -------
    TrainingResult
    """
    spec = task if isinstance(task, TaskSpec) else TaskSpec.load(task)
    needs_events = any(isinstance(c, EventCriterion) and c.valid
                       for phase in spec.phases for c in phase.end)
    started = time.perf_counter()
    recordings = load_recordings(paths, pose_topic=pose_topic or spec.pose_topic,
                                 events_topic=events_topic or spec.events_topic,
                                 events_required=needs_events, progress=progress,
                                 strict=strict, target_topics=spec.target_topics)
    return train(recordings, spec, read_time_s=time.perf_counter() - started, **options)
