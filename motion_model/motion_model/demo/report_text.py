"""
The demo's words for a run's figures: a line per cycle, per quality target, and the last line.

ROS-free, and only formatting: the figures come from :mod:`motion_model.demo.metrics`.
"""

from __future__ import annotations

from typing import List, Sequence

from motion_model.demo.metrics import (CatchCheck, CycleMetrics, QualityTargets,
                                       RELEASE_SPEED_TOLERANCE, ReleaseSpeedCheck, RunSummary,
                                       SHAPE_RATIO, ShapeCheck)

__all__ = ['summary_line', 'refusal_line', 'cycle_line', 'target_lines', 'release_speed_line',
           'catch_line', 'shape_line']


def summary_line(summary: RunSummary) -> str:
    """
    Return the demo's last line.

    For example ``demo: catches 19/20, tosses 20/20, tracking rms 4.1 mm, replans 37, shape
    distance 2.3 mm``.

    """
    return (f'demo: catches {summary.catches}/{summary.cycles}, tosses {summary.tosses}/'
            f'{summary.cycles}, tracking rms {summary.tracking_rms * 1e3:.1f} mm, replans '
            f'{summary.replans}, shape distance {summary.shape_distance * 1e3:.1f} mm')


def refusal_line(summary: RunSummary) -> str:
    """
    Return the line of the phase starts the server refused (the run went on without them).

    For example ``refused phases: 2 (cycle 3, catch: joint 'shoulder' speed 11.5 rad/s beyond
    its limit 10 rad/s; cycle 9, catch: ...)``, or ``refused phases: 0``.

    """
    if not summary.refusals:
        return 'refused phases: 0'
    return f'refused phases: {len(summary.refusals)} ({"; ".join(summary.refusals)})'


def cycle_line(metrics: CycleMetrics, cycles: int, phase_order: Sequence[str]) -> str:
    """
    Return one line describing a cycle.

    Parameters
    ----------
    metrics : CycleMetrics
        The cycle.
    cycles : int
        Cycles asked for (printed as ``k/n``).
    phase_order : sequence of str
        Phase names in task order, for the durations.

    Returns
    -------
    str
        E.g. ``cycle  3/20: toss vz 2.91 m/s, caught at 1.18 s (x 0.41 m), phases 0.42 0.38
        0.51 0.60 s (ended by acc/pos/catch/pos), tracking rms 3.9 mm (max 9.1), shape 2.1 mm,
        replans 2``.

    """
    width = len(str(cycles))
    parts = [f'cycle {metrics.index:>{width}}/{cycles}:']
    if metrics.release_velocity is None:
        parts.append('NO TOSS,')
    elif metrics.tossed:
        parts.append(f'toss vz {metrics.release_velocity[1]:.2f} m/s,')
    else:
        parts.append(f'NO TOSS (released at vz {metrics.release_velocity[1]:.2f} m/s),')
    if metrics.caught and metrics.catch_time is not None:
        where = '' if metrics.catch_x is None else f' (x {metrics.catch_x:.2f} m)'
        parts.append(f'caught at {metrics.catch_time:.2f} s{where},')
    elif metrics.tossed:
        near = ('' if metrics.closest_approach is None
                else f' (closest {metrics.closest_approach * 1e3:.0f} mm)')
        parts.append(('DROPPED' if metrics.dropped else 'MISSED') + near + ',')
    if metrics.stray_tosses:
        parts.append(f'{metrics.stray_tosses} stray toss(es),')
    durations = ' '.join(f'{metrics.durations[p]:.2f}' if p in metrics.durations else '-'
                         for p in phase_order)
    ends = '/'.join(_short_reason(metrics.reasons.get(p, '-')) for p in phase_order)
    parts.append(f'phases {durations} s (ended by {ends}),')
    parts.append(f'tracking rms {metrics.tracking_rms * 1e3:.1f} mm '
                 f'(max {metrics.tracking_max * 1e3:.1f}),')
    parts.append(f'shape {metrics.shape_distance * 1e3:.1f} mm')
    if metrics.replans is not None:
        parts[-1] += ','
        parts.append(f'replans {metrics.replans}')
    return ' '.join(parts)


_SHORT_REASONS = {'acceleration_below': 'acc', 'tau_complete': 'tau', 'position_reached': 'pos',
                  'velocity_sign_change': 'vsign', 'timeout': 'timeout'}


def _short_reason(reason: str) -> str:
    """Return an end criterion's short name ('event:catch' -> 'catch')."""
    return _SHORT_REASONS.get(reason, reason.rpartition(':')[2] or reason)


def _target_line(name: str, measured: str, target: str, met: bool) -> str:
    return f'target: {name}: {measured} (target: {target}): ' + ('met' if met else 'NOT met')


def release_speed_line(check: ReleaseSpeedCheck) -> str:
    """
    Return the release speed's line.

    For example ``target: release speed: median |v| 2.916 m/s over 20 tosses (2.90..3.02),
    planned 2.955 m/s, -1.3 % (target: within 5 %): met``.

    """
    target = f'within {100.0 * RELEASE_SPEED_TOLERANCE:g} %'
    if not check.components:
        measured = 'no planned release velocity (the task does not constrain the toss)'
    elif check.speeds:
        speed = '|v|' if len(check.components) == 2 else f'|v{check.components[0]}|'
        measured = (f'median {speed} {check.median:.3f} m/s over {len(check.speeds)} tosses '
                    f'({min(check.speeds):.2f}..{max(check.speeds):.2f}), planned '
                    f'{check.planned:.3f} m/s, {100.0 * check.error:+.1f} %')
    else:
        measured = f'no toss, planned {check.planned:.3f} m/s'
    return _target_line('release speed', measured, target, check.met)


def catch_line(check: CatchCheck) -> str:
    """
    Return the catch target's line.

    For example ``target: catch x: 20/20 inside the demonstrated 0.31..0.57 m, caught at
    0.41..0.46 m (target: at least 19/20): met``.

    """
    lo, hi = check.catch_range
    spread = (f', caught at {min(check.catch_x):.2f}..{max(check.catch_x):.2f} m'
              if check.catch_x else '')
    return _target_line('catch x', f'{check.inside}/{check.cycles} inside the demonstrated '
                        f'{lo:.2f}..{hi:.2f} m{spread}', f'at least {check.needed}/{check.cycles}',
                        check.met)


def shape_line(check: ShapeCheck) -> str:
    """
    Return the shape target's line.

    For example ``target: shape distance: 5.3 mm, 0.77 x the demonstrations' own 6.9 mm
    (target: at most 1.5 x): met``.

    """
    return _target_line('shape distance', f'{check.distance * 1e3:.1f} mm, {check.ratio:.2f} x '
                        f"the demonstrations' own {check.own * 1e3:.1f} mm",
                        f'at most {SHAPE_RATIO:g} x', check.met)


def target_lines(targets: QualityTargets) -> List[str]:
    """Return the lines of the quality targets: release speed, catch x, shape distance."""
    return [release_speed_line(targets.release), catch_line(targets.catch),
            shape_line(targets.shape)]
