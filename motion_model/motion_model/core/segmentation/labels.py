"""Labelled phase boundaries: the segments of a few cycles a person marked in a recording.

``motion-model learn-segmentation`` learns a task's end criteria from them, and scores a task
file against them. A labels file is YAML (``yaml.safe_load``) or CSV, one row per segment: the
phase, the time it starts and the time it ends [s], on the recording's time base (the bag's
stamps, as ``motion-model train`` reads them), and optionally the cycle it belongs to::

    format_version: 1
    task: juggling                  # optional: must be the task's name
    segments:                       # in time order, none overlapping another
      - {phase: toss, start_s: 4.5583, end_s: 4.9792, cycle: 3}
      - {phase: down, start_s: 4.9792, end_s: 5.3417, cycle: 3}

or, as CSV (a header, then one row per segment; lines starting with ``#`` are comments)::

    phase,start_s,end_s,cycle
    toss,4.5583,4.9792,3
    down,4.9792,5.3417,3

A phase of the task ends where the next begins, so the labels of a whole cycle share their
boundaries; a single segment may be labelled alone too. Each time is taken to the nearest
sample of the recording. Refused, with the row named: an unknown phase, an end not after its
start, a segment that starts before the previous one ends, a time outside the recording.
"""

from __future__ import annotations

import csv
from dataclasses import dataclass
import io
import math
import os
from typing import Any, Dict, List, Sequence, Tuple

from motion_model.core.segmentation.errors import SegmentationError
import numpy as np
from numpy.typing import ArrayLike, NDArray
import yaml

__all__ = ['LabelsError', 'LabelledSegment', 'Labels', 'LABELS_VERSION', 'LABEL_COLUMNS']

IntArray = NDArray[np.int64]
#: The labels-file version this module reads and writes.
LABELS_VERSION = 1
#: The columns of a CSV labels file (``cycle`` optional).
LABEL_COLUMNS = ('phase', 'start_s', 'end_s', 'cycle')
_TIME_EPS = 1e-9


class LabelsError(SegmentationError, ValueError):
    """A labels file is unreadable or malformed, or does not fit the task or the recording."""


@dataclass(frozen=True)
class LabelledSegment:
    """
    One labelled phase instance.

    Attributes
    ----------
    phase : str
        Phase name.
    start_s, end_s : float
        Its first and last sample's times [s].
    cycle : int or None
        The cycle it belongs to, if the file says.
    row : str
        Where it is in the file (``segments[3]`` or ``line 5``), for messages.

    """

    phase: str
    start_s: float
    end_s: float
    cycle: int | None = None
    row: str = ''

    def to_dict(self) -> Dict[str, Any]:
        """Return the YAML form."""
        out: Dict[str, Any] = {'phase': self.phase, 'start_s': self.start_s,
                               'end_s': self.end_s}
        if self.cycle is not None:
            out['cycle'] = self.cycle
        return out


@dataclass(frozen=True)
class Labels:
    """
    A labels file: segments in time order.

    Attributes
    ----------
    segments : tuple of LabelledSegment
        In time order, none overlapping.
    task : str or None
        The task named in the file.
    source : str
        Where it was read from.

    """

    segments: Tuple[LabelledSegment, ...]
    task: str | None = None
    source: str = '<memory>'

    # -- reading and writing ----------------------------------------------------------------
    @classmethod
    def load(cls, path: str | os.PathLike[str], phases: Sequence[str],
             task: str | None = None) -> Labels:
        """
        Read a labels file (``.csv``: CSV, anything else: YAML) and check it against a task.

        Parameters
        ----------
        path : str or path-like
            The file.
        phases : sequence of str
            The task's phase names.
        task : str, optional
            The task's name: a file that names another task is refused.

        Raises
        ------
        LabelsError
            Unreadable, malformed, or not the task's (the message names the file and row).

        """
        source = os.fspath(path)
        try:
            with open(source, encoding='utf-8') as stream:
                text = stream.read()
        except (OSError, UnicodeDecodeError) as error:
            raise LabelsError(f'labels {source!r}: cannot read it: {error}') from None
        if source.lower().endswith('.csv'):
            return cls.from_csv(text, phases, task=task, source=source)
        return cls.from_yaml(text, phases, task=task, source=source)

    @classmethod
    def from_yaml(cls, text: str, phases: Sequence[str], task: str | None = None,
                  source: str = '<string>') -> Labels:
        """Parse and check the YAML form; see :meth:`load`."""
        try:
            data = yaml.safe_load(text)
        except yaml.YAMLError as error:
            raise LabelsError(f'labels {source!r}: not valid YAML: {error}') from None
        if not isinstance(data, dict):
            raise LabelsError(f'labels {source!r}: expected a mapping with format_version and '
                              f'segments, got {type(data).__name__}')
        unknown = sorted(set(map(str, data)) - {'format_version', 'task', 'segments'})
        if unknown:
            raise LabelsError(f'labels {source!r}: unknown key {unknown[0]!r}; expected '
                              'format_version, task, segments')
        if data.get('format_version') != LABELS_VERSION:
            raise LabelsError(f'labels {source!r}: format_version: this version reads '
                              f'{LABELS_VERSION}, got {data.get("format_version")!r}')
        named = data.get('task')
        if named is not None and not isinstance(named, str):
            raise LabelsError(f'labels {source!r}: task: expected a name, got {named!r}')
        raw = data.get('segments')
        if not isinstance(raw, list) or not raw:
            raise LabelsError(f'labels {source!r}: segments: expected a non-empty list of '
                              f'{{phase, start_s, end_s[, cycle]}}, got {raw!r}')
        segments = []
        for i, item in enumerate(raw):
            row = f'segments[{i}]'
            if not isinstance(item, dict):
                raise LabelsError(f'labels {source!r}: {row}: expected a mapping '
                                  f'{{phase, start_s, end_s[, cycle]}}, got {item!r}')
            extra = sorted(set(map(str, item)) - set(LABEL_COLUMNS))
            if extra:
                raise LabelsError(f'labels {source!r}: {row}: unknown key {extra[0]!r}; '
                                  f'expected {", ".join(LABEL_COLUMNS)}')
            segments.append(_segment(item, f'labels {source!r}: {row}', row))
        return cls._checked(segments, phases, named, task, source)

    @classmethod
    def from_csv(cls, text: str, phases: Sequence[str], task: str | None = None,
                 source: str = '<string>') -> Labels:
        """Parse and check the CSV form; see :meth:`load`."""
        lines = [(number, line) for number, line in enumerate(text.splitlines(), start=1)
                 if line.strip() and not line.lstrip().startswith('#')]
        if not lines:
            raise LabelsError(f'labels {source!r}: empty; expected a header '
                              f'{",".join(LABEL_COLUMNS)} and one row per segment')
        rows = list(csv.reader(io.StringIO('\n'.join(line for _, line in lines))))
        header = [cell.strip() for cell in rows[0]]
        missing = [c for c in LABEL_COLUMNS[:3] if c not in header]
        unknown = [c for c in header if c not in LABEL_COLUMNS]
        if missing or unknown or len(set(header)) != len(header):
            raise LabelsError(f'labels {source!r} line {lines[0][0]}: the header is {header}; '
                              f'expected the columns {", ".join(LABEL_COLUMNS[:3])} and '
                              'optionally cycle, each once')
        if len(rows) < 2:
            raise LabelsError(f'labels {source!r}: no segment below the header')
        segments = []
        for (number, _), cells in zip(lines[1:], rows[1:]):
            where = f'labels {source!r} line {number}'
            if len(cells) != len(header):
                raise LabelsError(f'{where}: {len(cells)} values, the header has '
                                  f'{len(header)}')
            item: Dict[str, Any] = {}
            for name, cell in zip(header, cells):
                cell = cell.strip()
                if name == 'phase' or cell == '':
                    item[name] = cell if name == 'phase' else None
                    continue
                try:
                    item[name] = int(cell) if name == 'cycle' else float(cell)
                except ValueError:
                    raise LabelsError(f'{where}: {name}: {cell!r} is not '
                                      f'{"an integer" if name == "cycle" else "a number"}') \
                        from None
            segments.append(_segment(item, where, f'line {number}'))
        return cls._checked(segments, phases, None, task, source)

    @classmethod
    def _checked(cls, segments: List[LabelledSegment], phases: Sequence[str],
                 named: str | None, task: str | None, source: str) -> Labels:
        if named is not None and task is not None and named != task:
            raise LabelsError(f'labels {source!r}: task: the file labels {named!r}, the task '
                              f'is {task!r}')
        previous: LabelledSegment | None = None
        for segment in segments:
            where = f'labels {source!r}: {segment.row}'
            if segment.phase not in phases:
                raise LabelsError(f"{where}: unknown phase {segment.phase!r}; the task's "
                                  f'phases: {", ".join(phases)}')
            if not segment.end_s > segment.start_s:
                raise LabelsError(f'{where} ({segment.phase}): end_s {segment.end_s:g} s is '
                                  f'not after start_s {segment.start_s:g} s')
            if previous is not None and segment.start_s < previous.end_s - _TIME_EPS:
                raise LabelsError(f'{where} ({segment.phase}): starts at {segment.start_s:g} '
                                  f's, before {previous.row} ({previous.phase}) ends at '
                                  f'{previous.end_s:g} s: the segments must come in time '
                                  'order, none overlapping another')
            previous = segment
        return cls(tuple(segments), named, source)

    def to_yaml(self, header: str = '') -> str:
        """Return the YAML form, times to the microsecond (``header``: comment lines first)."""
        lines = [f'# {line}'.rstrip() for line in header.splitlines()]
        lines += [f'format_version: {LABELS_VERSION}']
        if self.task is not None:
            lines.append(f'task: {self.task}')
        lines.append('segments:')
        for segment in self.segments:
            cycle = f', cycle: {segment.cycle}' if segment.cycle is not None else ''
            start, end = _microseconds(segment.start_s), _microseconds(segment.end_s)
            lines.append(f'  - {{phase: {segment.phase}, start_s: {start}, end_s: {end}{cycle}}}')
        return '\n'.join(lines) + '\n'

    # -- against a recording ----------------------------------------------------------------
    def sample_indices(self, times: ArrayLike) -> IntArray:
        """
        Return each segment's first and last sample in a recording.

        Parameters
        ----------
        times : array_like, shape (m,)
            The recording's sample times [s], increasing.

        Returns
        -------
        ndarray of int, shape (n, 2)
            ``[start, end]`` sample indices of the n segments (the nearest samples).

        Raises
        ------
        LabelsError
            A time is outside the recording, or a segment is shorter than a sample there.

        """
        t = np.asarray(times, dtype=float)
        if t.ndim != 1 or t.size < 2:
            raise LabelsError(f'labels {self.source!r}: the recording has {t.size} samples')
        period = float(np.median(np.diff(t)))
        out = np.empty((len(self.segments), 2), dtype=np.int64)
        for i, segment in enumerate(self.segments):
            where = f'labels {self.source!r}: {segment.row} ({segment.phase})'
            for j, (name, value) in enumerate((('start_s', segment.start_s),
                                               ('end_s', segment.end_s))):
                if not t[0] - period <= value <= t[-1] + period:
                    raise LabelsError(f'{where}: {name} {value:g} s is outside the recording '
                                      f'({t[0]:g} to {t[-1]:g} s): are the times on its time '
                                      'base?')
                right = int(np.searchsorted(t, value))
                candidates = [k for k in (right - 1, right) if 0 <= k < t.size]
                out[i, j] = min(candidates, key=lambda k: abs(t[k] - value))
            if out[i, 1] <= out[i, 0]:
                raise LabelsError(f'{where}: {segment.start_s:g} to {segment.end_s:g} s is '
                                  'shorter than a sample of the recording')
        return out

    def phases(self) -> List[str]:
        """Return the labelled phases, in the order they first appear."""
        return list(dict.fromkeys(s.phase for s in self.segments))


def _microseconds(value: float) -> str:
    return repr(round(value, 6))


def _segment(item: Dict[str, Any], where: str, row: str) -> LabelledSegment:
    for key in ('phase', 'start_s', 'end_s'):
        if item.get(key) is None:
            raise LabelsError(f'{where}: missing {key}')
    phase = item['phase']
    if not isinstance(phase, str) or not phase:
        raise LabelsError(f'{where}: phase: expected a name, got {phase!r}')
    times = []
    for key in ('start_s', 'end_s'):
        value = item[key]
        if isinstance(value, bool) or not isinstance(value, (int, float)) \
                or not math.isfinite(value):
            raise LabelsError(f'{where}: {key}: expected a finite time [s], got {value!r}')
        times.append(float(value))
    cycle = item.get('cycle')
    if cycle is not None and (isinstance(cycle, bool) or not isinstance(cycle, int)
                              or cycle < 0):
        raise LabelsError(f'{where}: cycle: expected an integer >= 0, got {cycle!r}')
    return LabelledSegment(phase, times[0], times[1], cycle, row)
