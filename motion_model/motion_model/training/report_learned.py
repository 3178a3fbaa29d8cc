"""The training report's section on a task file from ``motion-model learn-segmentation``.

When the task file has a ``learned`` block, the report shows, per phase whose end criterion
was learned, the rule with the interval of each threshold that works as well, its boundary
errors (on the labelled segments, each labelled cycle left out, on the cycles not labelled when
a truth file was given), the segments it accepted and rejected, and the candidates tried; and a
figure of one labelled cycle of the recording the rules were learned on: for every phase the
signal its rule judges (the filtered acceleration, velocity or speed, the distance to a target,
the events), the thresholds, the labelled boundary and the one the state machine found.
"""

from __future__ import annotations

import html
import math
import os
import pathlib
from typing import Any, Dict, List, Sequence, Tuple

import matplotlib
matplotlib.use('Agg')
import matplotlib.pyplot as plt  # noqa: E402  (after the backend)
from motion_model.core.segmentation import (AccelerationBelow, COMPONENTS,  # noqa: E402
                                            Criterion, EventCriterion, PositionReached, Segment,
                                            SpeedAbove, SpeedBelow, Timeout,
                                            VelocitySignChange)
from motion_model.core.segmentation.learning import compute_signals, Signals  # noqa: E402
from motion_model.training.pipeline import Recording, TrainingResult  # noqa: E402
import numpy as np  # noqa: E402

__all__ = ['learned_section']

_AXIS = {c: i for i, c in enumerate(COMPONENTS)}
#: Filter warm-up before the drawn cycle [s] (the estimate depends on the last window only).
_LEAD_S = 1.0


def _same_path(a: str, b: str) -> bool:
    try:
        return os.path.samefile(a, b)
    except OSError:
        return os.path.normpath(os.path.abspath(a)) == os.path.normpath(os.path.abspath(b))


def _recording(result: TrainingResult, source: str
               ) -> Tuple[Recording | None, Sequence[Segment]]:
    for recording, segments in zip(result.recordings, result.segments):
        if _same_path(recording.source, source):
            return recording, segments
    return None, ()


def _errors(summary: Dict[str, Any] | None) -> str:
    if not summary:
        return '-'
    if summary.get('median_ms') is None:
        return f'{summary["boundaries"]} missed'
    missed = f', {summary["missed"]} missed' if summary.get('missed') else ''
    return (f'{summary["exact"]}/{summary["boundaries"]} exact{missed}; median '
            f'{summary["median_ms"]:.1f}, worst {summary["worst_ms"]:.1f}')


def _table(headers: Sequence[str], rows: Sequence[Sequence[str]]) -> str:
    head = ''.join(f'<th>{h}</th>' for h in headers)
    body = ''.join('<tr>' + ''.join(f'<td>{c}</td>' for c in row) + '</tr>' for row in rows)
    return f'<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>'


def _cycle(labelled: Sequence[Dict[str, Any]]) -> List[Dict[str, Any]]:
    """Return the first labelled cycle's segments (or the first run of contiguous ones)."""
    first = labelled[0].get('cycle')
    if first is not None:
        return [s for s in labelled if s.get('cycle') == first]
    run = [labelled[0]]
    for segment in labelled[1:]:
        if abs(segment['start_s'] - run[-1]['end_s']) > 1e-6:
            break
        run.append(segment)
    return run


def _found_end(segments: Sequence[Segment], phase: str, start_s: float,
               end_s: float) -> float | None:
    best, overlap = None, 0.0
    for segment in segments:
        if segment.phase != phase:
            continue
        shared = min(segment.times[-1], end_s) - max(segment.times[0], start_s)
        if shared > overlap:
            best, overlap = float(segment.times[-1]), shared
    return best


def _draw(ax: Any, criterion: Criterion, signals: Signals, phase_variables: Tuple[str, ...],
          start_s: float, secondary: bool = True) -> str:
    """Draw what ``criterion`` judges (and, ``secondary``, its velocity condition).

    Returns the y label.
    """
    t = signals.times
    if isinstance(criterion, AccelerationBelow):
        axis = _AXIS[criterion.component]
        ax.plot(t, signals.acceleration[:, axis], color='#1f77b4', lw=1)
        ax.axhline(criterion.threshold, color='#d62728', lw=1, ls='--')
        if criterion.min_velocity is not None and secondary:
            twin = ax.twinx()
            twin.plot(t, signals.velocity[:, axis], color='#888', lw=0.8)
            twin.axhline(criterion.min_velocity, color='#888', lw=0.8, ls=':')
            twin.set_ylabel(f'v{criterion.component} [m/s]', color='#888', fontsize=7)
            twin.tick_params(labelsize=7)
        return f'a{criterion.component} [m/s^2]'
    if isinstance(criterion, VelocitySignChange):
        axis = _AXIS[criterion.component]
        ax.plot(t, signals.velocity[:, axis], color='#1f77b4', lw=1)
        ax.axhline(0.0, color='#d62728', lw=1, ls='--')
        for level in (criterion.min_speed, -criterion.min_speed):
            ax.axhline(level, color='#888', lw=0.8, ls=':')
        return f'v{criterion.component} [m/s]'
    if isinstance(criterion, (SpeedAbove, SpeedBelow)):
        axes = [_AXIS[c] for c in (criterion.components or phase_variables)]
        known = np.isfinite(signals.centre_time)
        speed = np.linalg.norm(signals.centre_velocity[known][:, axes], axis=1)
        at = signals.centre_time[known]
        ax.plot(at, speed, color='#1f77b4', lw=1)
        if isinstance(criterion, SpeedAbove):
            ax.axhline(criterion.threshold, color='#d62728', lw=1, ls='--')
        else:
            since = at >= start_s
            peak = np.maximum.accumulate(np.where(since, speed, 0.0))
            levels = np.array([criterion.level(p) for p in peak])
            ax.plot(at[since], levels[since], color='#d62728', lw=1, ls='--')
        return f'speed ({"".join(criterion.components or phase_variables)}) [m/s]'
    if isinstance(criterion, PositionReached):
        points = np.full((t.size, 3), math.nan)
        if criterion.point is not None:
            points[:] = criterion.point
        for first, point in signals.targets.get(criterion.target, []):
            points[first:] = point
        axes = [_AXIS[c] for c in criterion.components]
        ax.plot(t, np.linalg.norm(signals.position[:, axes] - points[:, axes], axis=1),
                color='#1f77b4', lw=1)
        ax.axhline(criterion.radius, color='#d62728', lw=1, ls='--')
        return f'distance to {criterion.target} [m]'
    if isinstance(criterion, EventCriterion):
        for sample in signals.events.get(criterion.name, []):
            ax.axvline(t[sample], color='#1f77b4', lw=2)
        ax.set_yticks([])
        return f'event {criterion.name}'
    if isinstance(criterion, Timeout):
        ax.plot(t, t - start_s, color='#1f77b4', lw=1)
        ax.axhline(criterion.after_s, color='#d62728', lw=1, ls='--')
        return 'elapsed [s]'
    return criterion.kind


def _fit_y(ax: Any) -> None:
    """Scale an inset's y axis to its lines inside its time window."""
    low, high = ax.get_xlim()
    values = [line.get_ydata()[(line.get_xdata() >= low) & (line.get_xdata() <= high)]
              for line in ax.get_lines() if len(line.get_xdata()) > 2]
    values = [v for v in values if v.size]
    if not values:
        return
    data = np.concatenate(values)
    levels = [line.get_ydata()[0] for line in ax.get_lines() if len(line.get_xdata()) == 2
              and line.get_ydata()[0] == line.get_ydata()[1]]
    low_y = min([float(np.min(data)), *levels])
    high_y = max([float(np.max(data)), *levels])
    pad = 0.1 * (high_y - low_y) or 1.0
    ax.set_ylim(low_y - pad, high_y + pad)


def _figure(result: TrainingResult, learned: Dict[str, Any], recording: Recording,
            segments: Sequence[Segment], path: pathlib.Path, dpi: int) -> pathlib.Path:
    cycle = _cycle(learned['labelled'])
    first, last = cycle[0]['start_s'], cycle[-1]['end_s']
    keep = (recording.times >= first - _LEAD_S) & (recording.times <= last + 0.3)
    # Events before the window would land on its first sample; targets set before it hold there.
    signals = compute_signals(result.spec.filter_spec, recording.times[keep],
                              recording.positions[keep],
                              [e for e in recording.events if first - _LEAD_S <= e[0]],
                              recording.targets)
    phases = [name for name in result.spec.phase_names if name in learned['phases']]
    # Left the cycle; right the 0.16 s around each labelled end, where the samples count.
    fig, axes = plt.subplots(len(phases), 2, figsize=(11, 1.9 * len(phases) + 0.6),
                             squeeze=False, gridspec_kw={'width_ratios': [4, 1]})
    for (ax, zoom), name in zip(axes, phases):
        rule = learned['phases'][name]
        phase = result.spec.phase(name)
        criterion = phase.end[int(rule.get('position', 0))]
        label = next((s for s in cycle if s['phase'] == name), None)
        start_s = label['start_s'] if label else first
        ax.set_ylabel(_draw(ax, criterion, signals, phase.variables, start_s), fontsize=7)
        _draw(zoom, criterion, signals, phase.variables, start_s, secondary=False)
        offset = 'not labelled in this cycle'
        if label is not None:
            ax.axvspan(label['start_s'], label['end_s'], color='#2ca02c', alpha=0.08)
            found = _found_end(segments, name, label['start_s'], label['end_s'])
            zoom.set_xlim(label['end_s'] - 0.08, label['end_s'] + 0.08)
            _fit_y(zoom)
            for where in (ax, zoom):
                where.axvline(label['end_s'], color='#2ca02c', lw=1.5, ls='--',
                              label='labelled end')
                if found is not None:
                    where.axvline(found, color='#ff7f0e', lw=1.2, label='found end')
            offset = ('not found' if found is None else
                      f'found {round(1e3 * (found - label["end_s"]), 1) + 0.0:+.1f} ms from '
                      'the label')
        for where in (ax, zoom):
            where.tick_params(labelsize=6)
        ax.set_title(f'{name}: {rule["rule"]}; end {offset}', fontsize=8, loc='left')
        ax.set_xlim(first - 0.15, last + 0.15)
    axes[0, 1].legend(fontsize=6, loc='best')
    axes[-1, 0].set_xlabel('time [s]', fontsize=8)
    axes[-1, 1].set_xlabel('around the labelled end [s]', fontsize=8)
    fig.suptitle(f'Learned rules on labelled cycle {cycle[0].get("cycle", "")} of '
                 f'{learned["recording"]} (green: labelled phase; red dashed: threshold)',
                 fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=dpi)
    plt.close(fig)
    return path


def learned_section(result: TrainingResult, out: pathlib.Path, dpi: int,
                    image: Any) -> Tuple[str, List[pathlib.Path]]:
    """
    Return the section's HTML and its pictures ('' and none for a hand-written task file).

    Parameters
    ----------
    result : TrainingResult
        The training (its task file, recordings and segments).
    out : pathlib.Path
        The report's directory.
    dpi : int
        Resolution of the pictures.
    image : callable
        ``image(path, alt) -> str``: the report's embedded image.

    """
    learned = result.spec.learned
    if learned is None:
        return '', []
    rows = []
    for name, rule in learned['phases'].items():
        ranges = ', '.join(f'{html.escape(k)} {v[0]:g}..{v[1]:g}'
                           for k, v in rule.get('ranges', {}).items())
        counts = ', '.join(f'{html.escape(r)}: {c["accepted"]} accepted, {c["rejected"]} '
                           'rejected' for r, c in rule.get('segments', {}).items())
        tried = ', '.join(f'{html.escape(t["candidate"])} {t["left_out_error_ms"]:.0f}'
                          for t in sorted(rule.get('tried', []),
                                          key=lambda t: t['left_out_error_ms']))
        rows.append([html.escape(name), html.escape(rule['rule']),
                     f'{rule["min_duration_s"]:g}', ranges or '-',
                     _errors(rule.get('labelled')), _errors(rule.get('left_out')),
                     _errors(rule.get('unlabelled')), counts or '-', tried])
    recording, segments = _recording(result, learned['recording'])
    images: List[pathlib.Path] = []
    if recording is not None and learned['labelled']:
        picture = _figure(result, learned, recording, segments, out / 'learned_rules.png', dpi)
        images.append(picture)
        figure = image(picture, 'learned rules on a labelled cycle')
    else:
        figure = (f'<p>The rules were learned on {html.escape(learned["recording"])}, which '
                  'is not among the recordings trained on: no figure of it.</p>')
    errors = learned.get('errors', {})
    text = (
        '<section id="learned"><h2>Segmentation rules learned from labels</h2>'
        f'<p>The end criteria below were chosen by <code>{html.escape(learned["command"])}'
        f'</code> from the template <code>{html.escape(learned["template"])}</code>, so that '
        'the phase state machine ends the segments labelled in <code>'
        f'{html.escape(learned["labels"])}</code> on their samples. Boundary errors [ms]: '
        f'labelled segments {_errors(errors.get("labelled"))}; each labelled cycle left out '
        f'of the search {_errors(errors.get("left_out"))}'
        + (f'; the cycles not labelled (against <code>{html.escape(str(learned["truth"]))}'
           f'</code>) {_errors(errors.get("unlabelled"))}' if 'unlabelled' in errors else '')
        + f'. Search: {learned.get("cpu_s") or 0:.1f} s CPU.</p>'
        + _table(['phase', 'rule', 'min_duration_s', 'works as well over', 'labelled [ms]',
                  'cycle left out [ms]', 'not labelled [ms]', 'segments',
                  'candidates: error left out [ms]'], rows)
        + figure + '</section>')
    return text, images
