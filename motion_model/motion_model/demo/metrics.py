"""
What a closed-loop juggling run did, in figures: per cycle, the whole run, the quality targets.

ROS-free. :func:`cycle_metrics` cuts a :class:`~motion_model.demo.run_log.RunLog` into cycles
(a cycle starts with the task's first phase) and measures each one; :func:`summarize` sums the
run up; :func:`quality_targets` checks it against the targets of the motion's quality: the
median release speed against the planned one, the catch points against the demonstrated range,
and the shape distance (:mod:`motion_model.demo.shape`) against the demonstrations' own. The
figures are numbers; :mod:`motion_model.demo.report_text` words them.
"""

from __future__ import annotations

from dataclasses import dataclass
import math
from typing import Dict, List, Mapping, NamedTuple, Sequence, Tuple

from motion_model.core.segmentation import TaskSpec
from motion_model.demo.run_log import AnalysisError, EventMark, FloatArray, PhaseMark, RunLog
from motion_model.demo.shape import Demonstration, ShapeTemplate
import numpy as np

__all__ = [
    'RELEASE_SLACK_S', 'MIN_TOSS_SPEED', 'min_toss_speed', 'RELEASE_SPEED_TOLERANCE',
    'CATCH_SHARE', 'SHAPE_RATIO',
    'PhaseInterval', 'phase_intervals', 'CycleMetrics', 'cycle_metrics', 'RunSummary',
    'summarize', 'demonstrated_catch_range', 'ReleaseSpeedCheck', 'CatchCheck', 'ShapeCheck',
    'QualityTargets', 'quality_targets',
]

#: How long after the end of the toss phase a release still counts as its own [s] (the world
#: releases on the phase's end message, which takes a moment to arrive).
RELEASE_SLACK_S = 0.1
#: The slowest upward release that counts as a toss [m/s]: the ball rises 5 cm. A slower one
#: (the world's fallback release from a hand that stopped) drops back into the hand at once.
MIN_TOSS_SPEED = 1.0
#: The median release speed is on target within this share of the planned speed.
RELEASE_SPEED_TOLERANCE = 0.05
#: Share of the cycles whose catch must lie inside the demonstrated range (19 of 20).
CATCH_SHARE = 0.95
#: The robot's shape distance is on target up to this multiple of the demonstrations' own.
SHAPE_RATIO = 1.5


class PhaseInterval(NamedTuple):
    """
    One executed phase: from its start mark to its end mark.

    Attributes
    ----------
    phase : str
        Phase name.
    cycle : int
        1-based cycle it belongs to (a cycle starts with the task's first phase).
    start : float
        Start time [s].
    end : float
        End time [s].
    reason : str
        End criterion that fired.

    """

    phase: str
    cycle: int
    start: float
    end: float
    reason: str


def phase_intervals(log: RunLog, first_phase: str) -> List[PhaseInterval]:
    """
    Pair each phase start with its end, and number the cycles.

    Parameters
    ----------
    log : RunLog
        The run.
    first_phase : str
        The task's first phase: each of its starts begins a new cycle.

    Returns
    -------
    list of PhaseInterval
        In time order; a start without an end (the run stopped) is left out, and so is
        anything before the first start of ``first_phase``.

    """
    intervals: List[PhaseInterval] = []
    cycle = 0
    open_phase: PhaseMark | None = None
    for mark in log.phases:
        if mark.kind == 'start':
            if mark.phase == first_phase:
                cycle += 1
            open_phase = mark if cycle > 0 else None
        elif open_phase is not None and mark.phase == open_phase.phase:
            intervals.append(PhaseInterval(mark.phase, cycle, open_phase.time, mark.time,
                                           mark.reason))
            open_phase = None
    return intervals


@dataclass(frozen=True)
class CycleMetrics:
    """
    What one juggling cycle did.

    Attributes
    ----------
    index : int
        1-based cycle number.
    start, end : float
        Start of its first phase and end of its last [s].
    tossed : bool
        The cycle's toss phase released the ball (a ``toss`` event during it, or at most
        ``RELEASE_SLACK_S`` after its end: the world's fallback release) upwards at
        ``min_toss_speed`` or faster.
    caught : bool
        It was tossed, and that flight ended with a ``catch`` event.
    dropped : bool
        That flight ended with a ``drop`` event.
    release_velocity : ndarray, shape (2,), or None
        Ball velocity at the release [m/s].
    catch_time : float or None
        Catch time after the cycle's start [s].
    closest_approach : float or None
        Smallest hand-ball distance while the released ball descended [m] (how near a miss
        came).
    stray_tosses : int
        Releases outside the toss phase (the world's criterion firing on another motion).
    durations : dict of str to float
        Duration of each phase [s].
    reasons : dict of str to str
        End criterion of each phase.
    tracking_rms : float
        RMS of the tracking-error norm over the cycle [m] (NaN without samples).
    tracking_max : float
        Largest tracking-error norm [m] (NaN without samples).
    shape_distances : dict of str to float
        Shape distance of each phase that has a template [m].
    replans : int or None
        Replans observed in the cycle (None when the log has no replan times).
    catch_x : float or None
        Where the hand caught the ball: its x at the catch event [m] (None without a catch or
        hand samples).

    """

    index: int
    start: float
    end: float
    tossed: bool
    caught: bool
    dropped: bool
    release_velocity: FloatArray | None
    catch_time: float | None
    closest_approach: float | None
    stray_tosses: int
    durations: Dict[str, float]
    reasons: Dict[str, str]
    tracking_rms: float
    tracking_max: float
    shape_distances: Dict[str, float]
    replans: int | None
    catch_x: float | None = None

    @property
    def shape_distance(self) -> float:
        """Return the mean shape distance over the cycle's phases [m] (NaN when none)."""
        values = list(self.shape_distances.values())
        return float(np.mean(values)) if values else math.nan


def _closest_approach(log: RunLog, t0: float, t1: float) -> float | None:
    """Return the smallest hand-ball distance while the flying ball descends in [t0, t1] [m]."""
    ball = log.ball.between(t0, t1)
    if ball.times.size < 2 or log.ee.times.size == 0:
        return None
    descending = np.concatenate([[False], np.diff(ball.values[:, 1]) < 0.0])
    if not np.any(descending):
        return None
    hand = log.ee.at(ball.times[descending])
    return float(np.min(np.linalg.norm(ball.values[descending] - hand, axis=1)))


def _release_and_outcome(log: RunLog, toss: PhaseInterval | None,
                         before: float) -> Tuple[EventMark | None, EventMark | None]:
    """Return the cycle's release (a toss event of its toss phase) and how that flight ended."""
    if toss is None:
        return None, None
    release = next((e for e in log.events if e.name == 'toss'
                    and toss.start <= e.time <= toss.end + RELEASE_SLACK_S
                    and e.time < before), None)
    if release is None:
        return None, None
    # A flight ends once: at the first catch or drop after the release, whenever it comes.
    outcome = next((e for e in log.events if e.name in ('catch', 'drop')
                    and e.time > release.time), None)
    return release, outcome


def min_toss_speed(spec: TaskSpec) -> float:
    """Return the upward release speed that counts as a toss [m/s], in the task's scale.

    :data:`MIN_TOSS_SPEED` for the task as demonstrated; for one retargeted onto a robot, that
    times its velocity scale.
    """
    retarget = spec.retarget
    return MIN_TOSS_SPEED * (1.0 if retarget is None else retarget.velocity_scale)


def cycle_metrics(log: RunLog, first_phase: str,
                  templates: Mapping[str, ShapeTemplate] | None = None,
                  min_toss_speed: float = MIN_TOSS_SPEED) -> List[CycleMetrics]:
    """
    Cut a run into cycles and measure each one.

    Parameters
    ----------
    log : RunLog
        The run.
    first_phase : str
        The task's first phase; each of its starts begins a cycle.
    templates : mapping of str to ShapeTemplate, optional
        Per phase, the demonstrations' mean shape (phases without one get no shape distance).
    min_toss_speed : float
        The slowest upward release velocity that counts as a toss [m/s].

    Returns
    -------
    list of CycleMetrics
        One per cycle with at least one finished phase, in order.

    """
    templates = templates or {}
    by_cycle: Dict[int, List[PhaseInterval]] = {}
    for interval in phase_intervals(log, first_phase):
        by_cycle.setdefault(interval.cycle, []).append(interval)
    out: List[CycleMetrics] = []
    cycles = sorted(by_cycle)
    for position, index in enumerate(cycles):
        intervals = by_cycle[index]
        start, end = intervals[0].start, intervals[-1].end
        # Events between two cycles (e.g. a catch right at the boundary) belong to the earlier.
        later = by_cycle[cycles[position + 1]][0].start if position + 1 < len(cycles) \
            else math.inf
        toss_phase = intervals[0] if intervals[0].phase == first_phase else None
        release, outcome = _release_and_outcome(log, toss_phase, later)
        strays = sum(1 for e in log.events if e.name == 'toss' and start <= e.time < later
                     and e is not release)
        tossed = release is not None and float(release.velocity[1]) >= min_toss_speed
        caught = tossed and outcome is not None and outcome.name == 'catch'
        error = log.tracking_error.between(start, end)
        norms = np.linalg.norm(error.values, axis=1)
        shapes: Dict[str, float] = {}
        for interval in intervals:
            template = templates.get(interval.phase)
            path = log.ee.between(interval.start, interval.end)
            if template is None or path.times.size < 3:
                continue
            try:
                shapes[interval.phase] = template.distance(path.times, path.values)
            except AnalysisError:
                continue    # too few distinct samples in a very short phase
        replans = None
        if log.replan_times.size:
            replans = int(np.count_nonzero((log.replan_times >= start)
                                           & (log.replan_times < later)))
        flight_end = outcome.time if outcome is not None else (
            later if math.isfinite(later) else end)
        out.append(CycleMetrics(
            index=index, start=start, end=end, tossed=tossed, caught=caught,
            dropped=outcome is not None and outcome.name == 'drop',
            release_velocity=None if release is None else np.asarray(release.velocity,
                                                                     dtype=float),
            catch_time=outcome.time - start if caught and outcome is not None else None,
            closest_approach=None if release is None else _closest_approach(
                log, release.time, flight_end),
            stray_tosses=strays,
            durations={i.phase: i.end - i.start for i in intervals},
            reasons={i.phase: i.reason for i in intervals},
            tracking_rms=float(np.sqrt(np.mean(norms ** 2))) if norms.size else math.nan,
            tracking_max=float(np.max(norms)) if norms.size else math.nan,
            shape_distances=shapes, replans=replans,
            catch_x=float(log.ee.at(outcome.time)[0]) if caught and outcome is not None
            and log.ee.times.size else None))
    return out


@dataclass(frozen=True)
class RunSummary:
    """
    The whole run in numbers.

    Attributes
    ----------
    cycles : int
        Cycles asked for.
    completed : int
        Cycles that finished at least one phase.
    catches, tosses, drops : int
        Cycles with a catch, a toss, a drop.
    tracking_rms : float
        RMS of the tracking-error norm over every cycle [m].
    replans : int
        Replans over the run.
    shape_distance : float
        Mean shape distance over every executed phase with a template [m].
    refusals : tuple of str
        The phase starts the server refused (the run went on with the next cycle), as it
        reports them: ``'cycle <n>, <phase>: <why>'``.

    """

    cycles: int
    completed: int
    catches: int
    tosses: int
    drops: int
    tracking_rms: float
    replans: int
    shape_distance: float
    refusals: Tuple[str, ...] = ()


def summarize(log: RunLog, metrics: Sequence[CycleMetrics], cycles: int,
              replans: int | None = None, refusals: Sequence[str] = ()) -> RunSummary:
    """
    Sum a run up.

    Parameters
    ----------
    log : RunLog
        The run (its tracking errors over the cycles make the RMS).
    metrics : sequence of CycleMetrics
        From :func:`cycle_metrics`.
    cycles : int
        Cycles asked for (the denominators of the summary).
    replans : int, optional
        Replans reported by the server; default the replans observed in the log.
    refusals : sequence of str
        The phase starts the server reported refused (its result's ``refusals``).

    Returns
    -------
    RunSummary

    """
    if metrics:
        error = log.tracking_error.between(metrics[0].start, metrics[-1].end)
        norms = np.linalg.norm(error.values, axis=1)
    else:
        norms = np.zeros(0)
    shapes = [d for m in metrics for d in m.shape_distances.values()]
    if replans is None:
        replans = int(sum(m.replans or 0 for m in metrics))
    return RunSummary(
        cycles=cycles, completed=len(metrics), catches=sum(m.caught for m in metrics),
        tosses=sum(m.tossed for m in metrics), drops=sum(m.dropped for m in metrics),
        tracking_rms=float(np.sqrt(np.mean(norms ** 2))) if norms.size else math.nan,
        replans=int(replans), shape_distance=float(np.mean(shapes)) if shapes else math.nan,
        refusals=tuple(str(r) for r in refusals))


_AXES = {'x': 0, 'z': 1}


def demonstrated_catch_range(catches: Sequence[Demonstration]) -> Tuple[float, float]:
    """
    Return the range of x [m] where the demonstrations caught: their catch phases' last x.

    Parameters
    ----------
    catches : sequence of (times (m,), positions (m, 2))
        The demonstrations of the catch phase; each ends at the catch (the world's event).

    Returns
    -------
    (float, float)
        Smallest and largest x [m].

    """
    ends = [float(np.asarray(y, dtype=float).reshape(-1, 2)[-1, 0]) for _, y in catches
            if np.asarray(y).size]
    if not ends:
        raise AnalysisError('no catch demonstrations: the demonstrated catch range is unknown')
    return min(ends), max(ends)


class ReleaseSpeedCheck(NamedTuple):
    """
    The release speed target: the tosses' median speed against the planned one.

    Attributes
    ----------
    components : tuple of str
        The variables of the planned release velocity (``'x'``, ``'z'``) the ball's release
        velocity is compared on; empty when the task plans none.
    planned : float
        The planned release velocity's norm over those components [m/s].
    speeds : tuple of float
        Each toss's release velocity norm over the same components [m/s].
    median : float
        Their median [m/s] (NaN without a toss).
    error : float
        ``median / planned - 1`` (NaN without a toss, inf when the planned speed is 0).
    met : bool
        Planned, tossed, and the error within :data:`RELEASE_SPEED_TOLERANCE`.

    """

    components: Tuple[str, ...]
    planned: float
    speeds: Tuple[float, ...]
    median: float
    error: float
    met: bool


class CatchCheck(NamedTuple):
    """
    The catch target: where the hand caught, against where the demonstrations did.

    Attributes
    ----------
    catch_range : (float, float)
        The demonstrated catch x range [m].
    catch_x : tuple of float
        The x of each catch [m].
    inside : int
        Catches inside the range (its ends included).
    cycles : int
        Cycles asked for.
    needed : int
        Catches inside that meet the target (:data:`CATCH_SHARE` of the cycles).
    met : bool
        ``inside >= needed``.

    """

    catch_range: Tuple[float, float]
    catch_x: Tuple[float, ...]
    inside: int
    cycles: int
    needed: int
    met: bool


class ShapeCheck(NamedTuple):
    """
    The shape target: the robot's shape distance against the demonstrations' own.

    Attributes
    ----------
    distance : float
        The robot's [m].
    own : float
        The demonstrations' own [m].
    ratio : float
        ``distance / own`` (NaN when ``own`` is not positive).
    met : bool
        ``ratio <= SHAPE_RATIO``.

    """

    distance: float
    own: float
    ratio: float
    met: bool


class QualityTargets(NamedTuple):
    """The three targets of the motion's quality, measured (see :func:`quality_targets`)."""

    release: ReleaseSpeedCheck
    catch: CatchCheck
    shape: ShapeCheck


def quality_targets(metrics: Sequence[CycleMetrics], cycles: int,
                    planned_release: Mapping[str, float], catch_range: Tuple[float, float],
                    shape_distance: float, own_shape_distance: float) -> QualityTargets:
    """
    Check a run against the targets of the motion's quality.

    Parameters
    ----------
    metrics : sequence of CycleMetrics
        The run's cycles (:func:`cycle_metrics`).
    cycles : int
        Cycles asked for (a cycle that did not happen counts as missed).
    planned_release : mapping of str to float
        The toss's planned final velocity [m/s] per constrained variable (``'x'``, ``'z'``):
        the release speed is compared on these components of the ball's velocity (empty: not
        planned, the target is not met).
    catch_range : (float, float)
        The demonstrated catch x range [m] (:func:`demonstrated_catch_range`).
    shape_distance : float
        The robot's shape distance [m] (:attr:`RunSummary.shape_distance`).
    own_shape_distance : float
        The demonstrations' own [m] (the mean of the templates' ``own_distances``).

    Returns
    -------
    QualityTargets
        Release speed (median within :data:`RELEASE_SPEED_TOLERANCE` of the planned), catch
        x (inside the range in at least :data:`CATCH_SHARE` of the cycles) and shape
        distance (at most :data:`SHAPE_RATIO` times the demonstrations' own).

    """
    unknown = sorted(set(planned_release) - set(_AXES))
    if unknown:
        raise AnalysisError(f'planned_release: expected velocities of x and/or z [m/s], got '
                            f'{dict(planned_release)!r}')
    components = tuple(planned_release)
    axes = [_AXES[v] for v in components]
    planned = float(np.linalg.norm([float(planned_release[v]) for v in components]))
    speeds = tuple(float(np.linalg.norm(m.release_velocity[axes])) for m in metrics
                   if m.tossed and m.release_velocity is not None)
    median = float(np.median(speeds)) if speeds else math.nan
    error = math.nan if not speeds else median / planned - 1.0 if planned > 0.0 else math.inf
    release = ReleaseSpeedCheck(components, planned, speeds, median, error,
                                bool(components) and abs(error) <= RELEASE_SPEED_TOLERANCE)
    lo, hi = catch_range
    xs = tuple(m.catch_x for m in metrics if m.caught and m.catch_x is not None)
    inside = sum(1 for x in xs if lo <= x <= hi)
    needed = math.ceil(CATCH_SHARE * cycles - 1e-9)
    catch = CatchCheck((lo, hi), xs, inside, cycles, needed, inside >= needed)
    ratio = shape_distance / own_shape_distance if own_shape_distance > 0.0 else math.nan
    shape = ShapeCheck(shape_distance, own_shape_distance, ratio, bool(ratio <= SHAPE_RATIO))
    return QualityTargets(release, catch, shape)
