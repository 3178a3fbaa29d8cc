"""
Learn a task file's end criteria from labelled boundaries in a recording; write and score it.

ROS-free. :func:`learn_segmentation` is what ``motion-model learn-segmentation`` runs: it reads
the recording and the template, searches every slot's criterion
(:func:`motion_model.core.segmentation.learning.learn_task`), segments the whole recording
with the learned file by the machine the nodes run, scores the boundaries on the labelled
segments and, given a truth file, on the cycles nobody labelled, and writes the task file with
a ``learned`` block that records all of it (the training report draws the rules from it).
:func:`score_task` scores any task file, hand-written or learned, against labels the same way.
"""

from __future__ import annotations

from dataclasses import dataclass
import os
import pathlib
import textwrap
import time
from typing import Any, Dict, List, Sequence, Tuple

from motion_model.core.segmentation import Segment, segment_recording, TaskSpec
from motion_model.core.segmentation.labels import Labels
from motion_model.core.segmentation.learning import (BoundaryScore, candidate_name,
                                                     compute_signals, Instance,
                                                     instances_from_labels, learn_task,
                                                     LearnedTask, rule_counts,
                                                     score_boundaries, summarise_errors,
                                                     unlabelled)
from motion_model.core.segmentation.template import TaskTemplate
from motion_model.training.pipeline import describe_criterion, load_recordings, Recording
import numpy as np
import yaml

__all__ = ['LearnedSegmentation', 'TaskScore', 'learn_segmentation', 'score_task',
           'read_recording_for', 'learned_block', 'dump_task']

PathLike = str | os.PathLike[str]


def read_recording_for(spec: TaskSpec, path: PathLike, *, progress: bool | None = None,
                       strict: bool = True) -> Recording:
    """Read one recording with the task's topics (see :func:`~.pipeline.load_recordings`)."""
    recording, = load_recordings([path], pose_topic=spec.pose_topic,
                                 events_topic=spec.events_topic, progress=progress,
                                 strict=strict, target_topics=spec.target_topics)
    return recording


@dataclass(frozen=True)
class TaskScore:
    """
    A task file's boundaries on a recording against labelled (and true) segments.

    Attributes
    ----------
    segments : tuple of Segment
        Every segment the machine cut from the recording.
    labelled : tuple of BoundaryScore
        Per labelled segment.
    unlabelled : tuple of BoundaryScore
        Per true segment of the cycles not labelled (empty without a truth file).
    counts : dict
        Per phase and end reason, the segments accepted and rejected (:func:`rule_counts`).

    """

    segments: Tuple[Segment, ...]
    labelled: Tuple[BoundaryScore, ...]
    unlabelled: Tuple[BoundaryScore, ...]
    counts: Dict[str, Dict[str, Dict[str, int]]]

    def summary(self, which: str, phase: str | None = None) -> Dict[str, Any]:
        """Return :func:`summarise_errors` of ``'labelled'`` or ``'unlabelled'`` (a phase's)."""
        scores = getattr(self, which)
        return summarise_errors([s for s in scores if phase is None or s.phase == phase])


def score_task(spec: TaskSpec, recording: Recording, labelled: Sequence[Instance],
               truth: Sequence[Instance] = ()) -> TaskScore:
    """
    Segment a recording with a task file and score its boundaries.

    Parameters
    ----------
    spec : TaskSpec
        The task file (hand-written or learned).
    recording : Recording
        The recording.
    labelled : sequence of Instance
        The labelled segments (:func:`instances_from_labels`).
    truth : sequence of Instance
        All true segments; those of the cycles not labelled are scored as ``unlabelled``.

    Returns
    -------
    TaskScore

    """
    segments = tuple(segment_recording(spec, recording.times, recording.positions,
                                       recording.events, targets=recording.targets))
    rest = unlabelled(truth, labelled)
    return TaskScore(segments, tuple(score_boundaries(segments, recording.times, labelled)),
                     tuple(score_boundaries(segments, recording.times, rest)),
                     rule_counts(segments))


@dataclass(frozen=True)
class LearnedSegmentation:
    """
    What :func:`learn_segmentation` learned, wrote and measured.

    Attributes
    ----------
    spec : TaskSpec
        The learned task file, as read back.
    path : pathlib.Path
        Where it was written.
    learned : LearnedTask
        The search's results.
    score : TaskScore
        The learned file on the recording.
    period_s : float
        The recording's sample period [s].
    wall_s : float
        Wall time of the whole command [s].

    """

    spec: TaskSpec
    path: pathlib.Path
    learned: LearnedTask
    score: TaskScore
    period_s: float
    wall_s: float

    def summary_lines(self) -> List[str]:
        """Return what ``motion-model learn-segmentation`` prints."""
        block = self.spec.learned or {}
        lines = []
        for name, learning in self.learned.phases.items():
            rule = block['phases'][name]
            lines.append(f'{name}: {rule["rule"]}, min_duration_s {rule["min_duration_s"]:g}')
            lines.append('  boundaries: ' + '; '.join(
                f'{label} {_errors_text(rule[key])}' for key, label in (
                    ('labelled', 'labelled'), ('left_out', 'each labelled cycle left out'),
                    ('unlabelled', 'not labelled')) if key in rule))
            counts = ', '.join(f'{reason} {c["accepted"]} accepted, {c["rejected"]} rejected'
                               for reason, c in rule['segments'].items())
            lines.append(f'  segments: {counts or "none"}')
            ranked = sorted(rule['tried'], key=lambda t: (t['left_out_error_ms'],
                                                          t['error_ms']))
            tried = ', '.join(f'{t["candidate"]} {t["left_out_error_ms"]:.0f}'
                              for t in ranked[:4])
            more = f' and {len(ranked) - 4} more' if len(ranked) > 4 else ''
            lines.append(f'  tried (labelled, each cycle left out: total error [ms]): '
                         f'{tried}{more}')
        errors = block.get('errors', {})
        for key, label in (('labelled', 'labelled segments'),
                           ('unlabelled', 'cycles not labelled (truth)')):
            if key in errors:
                lines.append(f'boundaries on the {label}: {_errors_text(errors[key])}')
        if 'unlabelled' not in errors:
            lines.append('boundaries on the cycles not labelled: no truth file given '
                         '(--truth); left out one labelled cycle at a time: '
                         f'{_errors_text(errors["left_out"])}')
        lines.append(f'wrote {os.fspath(self.path)} (search {self.learned.cpu_s:.1f} s CPU, '
                     f'{self.wall_s:.1f} s in all)')
        return lines


def _errors_text(summary: Dict[str, Any]) -> str:
    """``exact/count on their sample (median, worst ms)``, and the misses."""
    if summary.get('median_ms') is None:
        return f'{summary["boundaries"]} boundaries, all missed'
    missed = f', {summary["missed"]} missed' if summary.get('missed') else ''
    return (f'{summary["exact"]}/{summary["boundaries"]} exact{missed} (median '
            f'{summary["median_ms"]:.1f}, worst {summary["worst_ms"]:.1f} ms)')


def _left_out(learned: LearnedTask, period: float, phase: str | None = None
              ) -> Dict[str, Any]:
    errors = np.concatenate([np.abs(p.chosen.loo_errors) * period * 1e3
                             for name, p in learned.phases.items()
                             if phase is None or name == phase])
    return {'boundaries': int(errors.size), 'missed': 0,
            'exact': int(np.sum(errors < 1e-3)),
            'median_ms': round(float(np.median(errors)), 2),
            'worst_ms': round(float(errors.max()), 2)}


def _ranges(ranges: Dict[str, Tuple[float, float]]) -> Dict[str, List[float]]:
    return {name: [float(f'{low:.4g}'), float(f'{high:.4g}')]
            for name, (low, high) in ranges.items()}


def learned_block(learned: LearnedTask, score: TaskScore, labels: Labels, *, command: str,
                  recording: str, labels_path: str, template: str, truth: str | None,
                  period: float) -> Dict[str, Any]:
    """Return the ``learned`` block of the task file (see :data:`~.spec.LEARNED_KEYS`)."""
    phases: Dict[str, Any] = {}
    for name, learning in learned.phases.items():
        chosen = learning.chosen
        rule: Dict[str, Any] = {
            'rule': describe_criterion(chosen.criterion),
            'criterion': dict(chosen.raw),
            'position': learned.spec.phase(name).end.index(chosen.criterion),
            'min_duration_s': chosen.min_duration_s,
            'ranges': _ranges(chosen.ranges),
            'labelled': score.summary('labelled', name),
            'left_out': _left_out(learned, period, name),
        }
        if score.unlabelled:
            rule['unlabelled'] = score.summary('unlabelled', name)
        rule['segments'] = score.counts.get(name, {})
        rule['tried'] = [{
            'candidate': candidate_name(result),
            'criterion': dict(result.raw),
            'labelled_exact': result.exact,
            'error_ms': round(float(np.sum(np.abs(result.errors))) * period * 1e3, 2),
            'left_out_error_ms': round(
                float(np.sum(np.abs(result.loo_errors))) * period * 1e3, 2)}
            for result in learning.tried]
        phases[name] = rule
    errors: Dict[str, Any] = {'labelled': score.summary('labelled'),
                              'left_out': _left_out(learned, period)}
    if score.unlabelled:
        errors['unlabelled'] = score.summary('unlabelled')
    return {
        'command': command, 'recording': recording, 'labels': labels_path,
        'template': template, 'truth': truth, 'cpu_s': round(learned.cpu_s, 2),
        'labelled': [s.to_dict() for s in labels.segments],
        'phases': phases, 'errors': errors,
    }


_HEADER = ('Written by motion-model learn-segmentation: the template {template} with the end '
           'criteria it left to learn chosen so that the phase state machine ends the labelled '
           'segments of {labels} on their samples, in the recording {recording}. How, with '
           'which boundary errors and the candidates tried: the learned block at the end.')


class _Dumper(yaml.SafeDumper):
    """Block style, but a mapping or list of scalars on one line when it fits (criteria)."""


def _scalar(value: Any) -> bool:
    return value is None or isinstance(value, (str, int, float, bool))


def _flat(value: Any) -> bool:
    if isinstance(value, dict):
        return all(_scalar(v) or (isinstance(v, list) and all(map(_scalar, v)))
                   for v in value.values())
    return isinstance(value, list) and all(map(_scalar, value))


def _represent_dict(dumper: yaml.SafeDumper, data: Dict[str, Any]) -> yaml.Node:
    flow = _flat(data) and len(yaml.safe_dump(data, default_flow_style=True, width=1000)) < 90
    return dumper.represent_mapping('tag:yaml.org,2002:map', data.items(), flow_style=flow)


def _represent_list(dumper: yaml.SafeDumper, data: List[Any]) -> yaml.Node:
    return dumper.represent_sequence('tag:yaml.org,2002:seq', data, flow_style=_flat(data))


_Dumper.add_representer(dict, _represent_dict)
_Dumper.add_representer(list, _represent_list)


def dump_task(data: Dict[str, Any], header: str = '') -> str:
    """Return a task file's YAML: ``header`` as comments, then ``data`` (read by safe_load)."""
    comments = ''.join(f'# {line}\n' for line in textwrap.wrap(header, 97))
    return comments + yaml.dump(data, Dumper=_Dumper, sort_keys=False, width=99)


def learn_segmentation(recording: PathLike, labels: PathLike, template: PathLike,
                       output: PathLike, *, truth: PathLike | None = None,
                       command: str = 'motion-model learn-segmentation',
                       progress: bool | None = None, strict: bool = True
                       ) -> LearnedSegmentation:
    """
    Learn a template's end criteria from labels in a recording and write the task file.

    Parameters
    ----------
    recording : str or path-like
        A rosbag2 recording (or a CSV one, see :func:`~.pipeline.read_csv_recording`).
    labels : str or path-like
        The labels file (:mod:`motion_model.core.segmentation.labels`).
    template : str or path-like
        The template (:mod:`motion_model.core.segmentation.template`).
    output : str or path-like
        The task file to write (its directory is created).
    truth : str or path-like, optional
        A labels file with every true segment: those of the cycles not labelled are scored.
    command : str
        The command line, recorded in the file.
    progress, strict : bool
        Of the bag reader (see :func:`~.pipeline.load_recordings`).

    Returns
    -------
    LearnedSegmentation

    Raises
    ------
    TaskSpecError, LabelsError, BagError, TrainingError, OSError
        A file that does not do; the message names it. Nothing is written then.

    """
    started = time.perf_counter()
    plan = TaskTemplate.load(template)
    spec = plan.spec
    recorded = read_recording_for(spec, recording, progress=progress, strict=strict)
    marked = Labels.load(labels, spec.phase_names, task=spec.name)
    true = Labels.load(truth, spec.phase_names, task=spec.name) if truth is not None else None
    signals = compute_signals(spec.filter_spec, recorded.times, recorded.positions,
                              recorded.events, recorded.targets)
    learned = learn_task(plan, signals, marked)
    labelled = instances_from_labels(marked, recorded.times)
    reference = instances_from_labels(true, recorded.times) if true is not None else []
    score = score_task(learned.spec, recorded, labelled, reference)
    period = signals.period
    data = dict(learned.data)
    data['learned'] = learned_block(
        learned, score, marked, command=command, recording=os.fspath(recording),
        labels_path=os.fspath(labels), template=os.fspath(template),
        truth=os.fspath(truth) if truth is not None else None, period=period)
    path = pathlib.Path(output)
    text = dump_task(data, _HEADER.format(template=os.fspath(template),
                                          labels=os.fspath(labels),
                                          recording=os.fspath(recording)))
    written = TaskSpec.from_yaml(text, source=os.fspath(path))     # what a reader will see
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(text, encoding='utf-8')
    return LearnedSegmentation(written, path, learned, score, period,
                               time.perf_counter() - started)
