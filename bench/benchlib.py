"""What the benchmark modules share: the row they report and a median timer.

A benchmark module ``bench/bench_<name>.py`` exposes ``run() -> list of Row`` (plain tuples
``(group, name, value, unit, target)`` or ``(group, name, value, unit, target, note)`` work
too); ``bench/run_all.py`` discovers and runs them and prints one table.  ``target`` is None
(a figure without a target) or a comparison with a number in the row's unit: ``'< 2'``,
``'<= 100'``, ``'> 0.9'``.
"""

import gc
import re
import statistics
import time
from typing import Callable, NamedTuple

__all__ = ['Row', 'Paired', 'median_ns', 'paired', 'target_met']

_TARGET = re.compile(r'^\s*(<=|>=|<|>)\s*([-+0-9.eE]+)\s*$')


class Row(NamedTuple):
    """One figure of the benchmark table."""

    #: Group of benchmarks (``'speed'``, ``'lasa'`` ...).
    group: str
    #: What was measured.
    name: str
    #: The figure (a median for timings).
    value: float
    #: Unit of ``value`` (and of the target).
    unit: str
    #: ``'< 2'`` etc. in ``unit``, or None.
    target: str | None = None
    #: A short remark printed after the verdict (e.g. a ratio side by side).
    note: str = ''


def target_met(value: float, target: str | None) -> bool | None:
    """Whether ``value`` meets ``target`` (None when there is no target).

    Raises
    ------
    ValueError
        If the target is not of the form ``'<op> <number>'``.
    """
    if target is None or target == '':
        return None
    match = _TARGET.match(target)
    if match is None:
        raise ValueError(f"target {target!r}: expected '<', '<=', '>' or '>=' and a number")
    op, bound = match.group(1), float(match.group(2))
    return {'<': value < bound, '<=': value <= bound, '>': value > bound,
            '>=': value >= bound}[op]


def median_ns(call: Callable[[], object], repeat: int, warmup: int = 20) -> float:
    """Median wall time of one call [ns], each call timed alone with ``perf_counter_ns``.

    The garbage collector is paused while timing so that a collection triggered by some
    earlier allocation does not land in one sample; the median ignores the remaining outliers
    (another process on a shared core).

    Parameters
    ----------
    call : callable
        Called with no arguments, ``warmup + repeat`` times.
    repeat : int
        Timed calls.
    warmup : int
        Untimed calls first (caches, lazy imports, branch predictors).
    """
    for _ in range(warmup):
        call()
    samples = [0] * repeat
    enabled = gc.isenabled()
    gc.collect()
    gc.disable()
    try:
        for i in range(repeat):
            start = time.perf_counter_ns()
            call()
            samples[i] = time.perf_counter_ns() - start
    finally:
        if enabled:
            gc.enable()
    samples.sort()
    mid = repeat // 2
    return float(samples[mid] if repeat % 2 else (samples[mid - 1] + samples[mid]) / 2)


class Paired(NamedTuple):
    """Medians [ns] of a call and of its reference, timed alternately (:func:`paired`)."""

    #: Wall time of the call.
    wall: float
    #: CPU time of the call's thread: what the call needs, without the time it waited for a
    #: core another process held.
    cpu: float
    #: Wall time of the reference.
    reference: float
    #: CPU time of the reference's thread.
    reference_cpu: float

    def note(self, reference: str) -> str:
        """Say how the call's wall time compares with the reference's, and its CPU time."""
        return (f'{self.wall / self.reference:.1f} x {reference} (same run); CPU time '
                f'{_duration(self.cpu)}')

    def cpu_note(self, reference: str) -> str:
        """Say how the call's CPU time compares with the reference's.

        For calls of milliseconds on a loaded machine: such a call is preempted more often
        than a short reference, so a ratio of wall times would grow with the load.
        """
        return (f'CPU time {_duration(self.cpu)}, {self.cpu / self.reference_cpu:.2g} x '
                f'{reference} (same run)')


def _duration(ns: float) -> str:
    unit, scale = ('ms', 1e-6) if ns >= 1e6 else ('us', 1e-3)
    return f'{ns * scale:.3g} {unit}'


def paired(call: Callable[[], object], reference: Callable[[], object], repeat: int,
           warmup: int = 20) -> Paired:
    """Time ``call`` and ``reference`` alternately, one call of each in turn; take medians.

    Both see the same load, so the ratio of the two medians moves less between runs on a busy
    machine than either median; the thread's CPU time of the call shows what it costs when
    it has a core to itself.  The garbage collector is paused as in :func:`median_ns`.

    Parameters
    ----------
    call, reference : callable
        Called with no arguments, ``warmup + repeat`` times each.
    repeat : int
        Timed pairs.
    warmup : int
        Untimed pairs first.
    """
    for _ in range(warmup):
        call()
        reference()
    samples = [(0, 0, 0, 0)] * repeat
    enabled = gc.isenabled()
    gc.collect()
    gc.disable()
    try:
        for i in range(repeat):
            start, cpu_start = time.perf_counter_ns(), time.thread_time_ns()
            call()
            middle, cpu_middle = time.perf_counter_ns(), time.thread_time_ns()
            reference()
            samples[i] = (middle - start, cpu_middle - cpu_start,
                          time.perf_counter_ns() - middle, time.thread_time_ns() - cpu_middle)
    finally:
        if enabled:
            gc.enable()
    wall, cpu, ref, ref_cpu = (statistics.median(column) for column in zip(*samples))
    return Paired(float(wall), float(cpu), float(ref), float(ref_cpu))
