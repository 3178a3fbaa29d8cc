"""
The record of a closed-loop juggling run: its time series and marks, saved and loaded.

ROS-free. A monitor (the demo's node, or an in-process simulation) records the run as a
:class:`RunLog` of time series (hand, setpoint, tracking error, joints, ball) and marks (phase
starts and ends, world events), all on one clock [s]. :mod:`motion_model.demo.metrics` measures
it, :mod:`motion_model.demo.report_text` words the figures, :mod:`motion_model.demo.pictures`
draws it.
"""

from __future__ import annotations

from dataclasses import dataclass, field
import json
import pathlib
from typing import Dict, List, NamedTuple, Sequence

import numpy as np
from numpy.typing import ArrayLike, NDArray

__all__ = ['AnalysisError', 'Series', 'series', 'PhaseMark', 'EventMark', 'RunLog',
           'longest_gaps', 'save_log', 'load_log']

FloatArray = NDArray[np.float64]
PathLike = str | pathlib.Path


class AnalysisError(ValueError):
    """A run log or a demonstration cannot be analysed (wrong shape, too few samples)."""


class Series(NamedTuple):
    """
    A sampled signal.

    Attributes
    ----------
    times : ndarray, shape (k,)
        Sample times [s], non-decreasing.
    values : ndarray, shape (k, d)
        Samples (e.g. ``[x, z]`` [m]).

    """

    times: FloatArray
    values: FloatArray

    def between(self, t0: float, t1: float) -> 'Series':
        """Return the samples with ``t0 <= t <= t1``."""
        keep = (self.times >= t0) & (self.times <= t1)
        return Series(self.times[keep], self.values[keep])

    def at(self, t: float | ArrayLike) -> FloatArray:
        """
        Interpolate linearly at ``t``, holding the first and last values outside.

        Parameters
        ----------
        t : float or array_like, shape (n,)
            Times [s].

        Returns
        -------
        ndarray, shape (d,) or (n, d)

        """
        if self.times.size == 0:
            raise AnalysisError('cannot interpolate an empty series')
        tt = np.atleast_1d(np.asarray(t, dtype=float))
        out = np.column_stack([np.interp(tt, self.times, self.values[:, j])
                               for j in range(self.values.shape[1])])
        return out[0] if np.ndim(t) == 0 else out


def series(times: ArrayLike, values: ArrayLike, name: str = 'series') -> Series:
    """
    Build a :class:`Series` from samples in arrival order.

    Parameters
    ----------
    times : array_like, shape (k,)
        Sample times [s]; sorted here (stably), since messages may arrive out of order.
    values : array_like, shape (k, d) or (k,)
        Samples.
    name : str
        What to call it in error messages.

    Returns
    -------
    Series

    """
    t = np.asarray(times, dtype=float).reshape(-1)
    v = np.asarray(values, dtype=float)
    if v.ndim == 1:
        v = v.reshape(-1, 1) if t.size != 1 or v.size == 1 else v.reshape(1, -1)
    if v.ndim != 2 or v.shape[0] != t.size:
        raise AnalysisError(f'{name}: {t.size} times but values of shape {v.shape}; expected '
                            f'({t.size}, d)')
    if not (np.all(np.isfinite(t)) and np.all(np.isfinite(v))):
        raise AnalysisError(f'{name}: times and values must be finite')
    order = np.argsort(t, kind='stable')
    return Series(t[order], v[order])


def _empty(d: int) -> Series:
    return Series(np.zeros(0), np.zeros((0, d)))


class PhaseMark(NamedTuple):
    """
    A phase boundary (the ``phase`` topic).

    Attributes
    ----------
    time : float
        When [s].
    phase : str
        Phase name.
    kind : str
        ``'start'`` or ``'end'``.
    reason : str
        The end criterion that fired (``'end'`` only).

    """

    time: float
    phase: str
    kind: str
    reason: str = ''


class EventMark(NamedTuple):
    """
    A world event (the ``events`` topic).

    Attributes
    ----------
    time : float
        When [s].
    name : str
        ``'toss'``, ``'catch'`` or ``'drop'``.
    position : ndarray, shape (2,)
        Ball position ``[x, z]`` [m].
    velocity : ndarray, shape (2,)
        Ball velocity ``[vx, vz]`` [m/s].

    """

    time: float
    name: str
    position: FloatArray
    velocity: FloatArray


@dataclass
class RunLog:
    """
    A recorded closed-loop run; every time on the same clock [s].

    Attributes
    ----------
    ee : Series
        Hand (end-effector) position ``[x, z]`` (k, 2) [m].
    setpoint : Series
        Commanded position ``[x, z]`` (k, 2) [m].
    tracking_error : Series
        Setpoint minus hand ``[x, z]`` (k, 2) [m], as the arm reports it.
    joints : Series
        Joint positions (k, n) [rad] as the arm's ``joint_states`` report them (any n).
    ball : Series
        Ball position ``[x, z]`` (k, 2) [m].
    phases : list of PhaseMark
        Phase starts and ends, in time order.
    events : list of EventMark
        World events, in time order.
    replan_times : ndarray, shape (r,)
        When the trajectory server replanned [s] (empty when not observed).

    """

    ee: Series = field(default_factory=lambda: _empty(2))
    setpoint: Series = field(default_factory=lambda: _empty(2))
    tracking_error: Series = field(default_factory=lambda: _empty(2))
    joints: Series = field(default_factory=lambda: _empty(2))
    ball: Series = field(default_factory=lambda: _empty(2))
    phases: List[PhaseMark] = field(default_factory=list)
    events: List[EventMark] = field(default_factory=list)
    replan_times: FloatArray = field(default_factory=lambda: np.zeros(0))

    def __post_init__(self) -> None:
        """Check the shapes and sort the marks by time."""
        for name in ('ee', 'setpoint', 'tracking_error', 'ball'):
            value = getattr(self, name)
            if value.values.ndim != 2 or value.values.shape[1] != 2:
                raise AnalysisError(f'RunLog.{name}: expected values of shape (k, 2), got '
                                    f'{value.values.shape}')
        if self.joints.values.ndim != 2 or self.joints.values.shape[1] < 1:
            raise AnalysisError(f'RunLog.joints: expected values of shape (k, n), got '
                                f'{self.joints.values.shape}')
        for mark in self.phases:
            if mark.kind not in ('start', 'end'):
                raise AnalysisError(f"RunLog.phases: kind must be 'start' or 'end', got "
                                    f'{mark.kind!r} ({mark})')
        # At one instant a phase ends before the next one starts, whatever the arrival order.
        self.phases = sorted(self.phases, key=lambda m: (m.time, m.kind != 'end'))
        self.events = sorted(self.events, key=lambda e: e.time)
        self.replan_times = np.sort(np.asarray(self.replan_times, dtype=float).reshape(-1))

    @property
    def start_time(self) -> float:
        """Return the time of the first phase mark or sample [s] (0 for an empty log)."""
        candidates = [m.time for m in self.phases[:1]] + [
            float(s.times[0]) for s in (self.ee, self.setpoint) if s.times.size]
        return min(candidates) if candidates else 0.0


_SERIES = ('ee', 'setpoint', 'tracking_error', 'joints', 'ball')


def longest_gaps(log: RunLog, names: Sequence[str] = ('setpoint', 'ee')) -> Dict[str, float]:
    """
    Return the longest time between two samples of each stream [s] (0 with fewer than two).

    A stream that stalls (a node held back on a loaded machine) shows here first: a 200 Hz
    setpoint stream should never go much beyond its 5 ms period.
    """
    gaps = {}
    for name in names:
        if name not in _SERIES:
            raise AnalysisError(f'longest_gaps: no stream {name!r}; expected one of '
                                f'{", ".join(_SERIES)}')
        times = getattr(log, name).times
        gaps[name] = float(np.max(np.diff(times))) if times.size > 1 else 0.0
    return gaps


def save_log(path: PathLike, log: RunLog) -> None:
    """
    Write a run log as JSON (for a later look with :func:`load_log`).

    Parameters
    ----------
    path : str or path-like
        The file to write.
    log : RunLog
        The run.

    """
    doc: Dict[str, object] = {name: {'times': getattr(log, name).times.tolist(),
                                     'values': getattr(log, name).values.tolist()}
                              for name in _SERIES}
    doc['phases'] = [list(m) for m in log.phases]
    doc['events'] = [[e.time, e.name, e.position.tolist(), e.velocity.tolist()]
                     for e in log.events]
    doc['replan_times'] = log.replan_times.tolist()
    pathlib.Path(path).write_text(json.dumps(doc))


def load_log(path: PathLike) -> RunLog:
    """
    Read a run log written by :func:`save_log`.

    Raises
    ------
    AnalysisError
        When the file is not such a log.

    """
    try:
        doc = json.loads(pathlib.Path(path).read_text())
        # Each series keeps its width: (k, 2) for the x-z streams, (k, n) for the joints.
        parts = {name: series(doc[name]['times'], np.asarray(
            doc[name]['values'], dtype=float).reshape(len(doc[name]['times']), -1)
            if doc[name]['times'] else np.zeros((0, 2)), name)
            for name in _SERIES}
        phases = [PhaseMark(float(t), str(p), str(k), str(r)) for t, p, k, r in doc['phases']]
        events = [EventMark(float(t), str(n), np.asarray(p, dtype=float),
                            np.asarray(v, dtype=float)) for t, n, p, v in doc['events']]
        return RunLog(phases=phases, events=events, replan_times=np.asarray(
            doc['replan_times'], dtype=float), **parts)
    except (OSError, ValueError, KeyError, TypeError) as error:
        raise AnalysisError(f'{path}: not a run log written by save_log: {error}') from None
