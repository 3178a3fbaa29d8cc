"""The soak's verdict: what it must show (:data:`TARGETS`), per fault kind, and the table.

ROS-free. :func:`fault_summary` counts the faults by kind and how the loop resumed after them,
:func:`targets` holds a finished run's report against :data:`TARGETS`, and
:func:`table_lines` is what the soak prints.
"""

from __future__ import annotations

import statistics
from typing import Any, Dict, List, Sequence, Tuple

from motion_model.testing.soak.schedule import Fault, FAULT_KINDS

__all__ = ['TARGETS', 'RSS_GROWTH_LIMIT', 'DROP_RATE_LIMIT', 'RESUME_DEADLINE_S',
           'fault_summary', 'rss_growth', 'drop_rate', 'targets', 'table_lines',
           'record_figures']

RSS_GROWTH_LIMIT = 0.10
# The loop has resumed after a fault when it catches a ball tossed after the fault's end within
# this long of that end [s]: six cycles of about 2 s.  A fault may cost the cycle it hit and
# the next; a cancelled goal ends at the server's pace and the next starts GOAL_GAP_S later;
# a loaded machine slows every step.  Measured to the next catch of any ball: 4.8 s at most
# over every kind in a 30-minute soak, 5.8 s after a cancel in a 2-minute soak at load 12; a
# ball tossed after the fault adds at most the cycle of the ball that was flying.
RESUME_DEADLINE_S = 12.0
# At most this share of the tosses dropped, those the faults cost included (30-minute soak:
# 1.3 %, 11 of 869; a 2-minute one at load 12: none of 53).
DROP_RATE_LIMIT = 0.10

#: What a soak must show; any one missed makes the exit code 1.
TARGETS = {
    'crashes': 'no node exited on its own',
    'stalls': 'no 30 s without a phase start or end while a goal ran (STALL_S)',
    'tracebacks': "no traceback in any node's log",
    'rss_growth': f'resident memory of every node grew by less than {RSS_GROWTH_LIMIT:.0%} '
                  'after the warm-up',
    'beyond_limits': 'no joint trajectory point beyond the URDF limits, nor any sample of the '
                     "controller's spline between the points, no hand plan point beyond the "
                     "server's max_velocity or max_acceleration",
    'faults_injected': 'every fault kind injected at least once',
    'answers': 'every good model loaded, every corrupt one refused',
    'resumed': f'a catch within {RESUME_DEADLINE_S:g} s of the end of every fault, and tracker '
               'poses within it after every replug (RESUME_DEADLINE_S)',
    'drop_rate': f'at most {DROP_RATE_LIMIT:.0%} of the tosses dropped, faults included '
                 '(DROP_RATE_LIMIT)',
    'clean_exit': 'every node exited with 0 on SIGINT at the end',
}


def fault_summary(faults: Sequence[Fault]) -> Dict[str, Dict[str, Any]]:
    """Return per kind: how many injected, answered as expected, resumed, and resume times [s].

    Only injected faults count; ``resumed`` counts those followed by a catch within
    :data:`RESUME_DEADLINE_S` of their end (``tracker_replug`` also by a tracker pose within
    it).
    """
    summary: Dict[str, Dict[str, Any]] = {}
    for kind in FAULT_KINDS:
        done = [f for f in faults if f.kind == kind and f.injected]
        entry: Dict[str, Any] = {
            'injected': len(done), 'expected': sum(f.expected for f in done),
            'resumed': sum(_resumed(f) for f in done)}
        for key in ('resume_catch_s', 'resume_cycle_s', 'resume_tracker_s'):
            values = [getattr(f, key) for f in done if getattr(f, key) is not None]
            if values:
                entry[key] = {'median': statistics.median(values), 'max': max(values)}
        summary[kind] = entry
    return summary


def _resumed(fault: Fault) -> bool:
    waits = [fault.resume_catch_s]
    if fault.kind == 'tracker_replug':
        waits.append(fault.resume_tracker_s)
    return all(wait is not None and wait <= RESUME_DEADLINE_S for wait in waits)


def drop_rate(drops: int, tosses: int) -> float | None:
    """Return the share of `tosses` dropped (None without a toss)."""
    return drops / tosses if tosses > 0 else None


def rss_growth(start: int | None, end: int | None) -> float | None:
    """Return the relative growth from `start` to `end` (None when either is unknown)."""
    if not start or end is None:
        return None
    return (end - start) / start


def targets(report: Dict[str, Any]) -> Dict[str, Dict[str, Any]]:
    """Return, per entry of :data:`TARGETS`, the value the report shows and whether it is met."""
    summary = report['fault_summary']
    growths = [r['growth'] for r in report['rss'] if r['growth'] is not None]
    missing_rss = [r['node'] for r in report['rss'] if r['growth'] is None]
    unanswered = sum(s['injected'] - s['expected'] for s in summary.values())
    unresumed = sum(s['injected'] - s['resumed'] for s in summary.values())
    not_injected = [k for k, s in summary.items() if s['injected'] == 0]
    unclean = {k: v for k, v in report['exit_codes'].items() if v != 0}
    dropped = drop_rate(report['drops'], report['tosses'])
    shown = None if dropped is None else round(dropped, 4)
    values: Dict[str, Tuple[Any, bool]] = {
        'crashes': (len(report['crashes']), not report['crashes']),
        'stalls': (len(report['stalls']), not report['stalls']),
        'tracebacks': (sum(report['tracebacks'].values()),
                       not any(report['tracebacks'].values())),
        'rss_growth': (max(growths) if growths else None,
                       bool(growths) and max(growths) < RSS_GROWTH_LIMIT and not missing_rss),
        'beyond_limits': (report['limits']['points_beyond']
                          + report['limits']['interpolated_beyond_messages'],
                          report['limits']['points_beyond'] == 0
                          and report['limits']['interpolated_beyond_messages'] == 0
                          and report['limits']['messages'] > 0),
        'faults_injected': (not_injected or 'all', not not_injected),
        'answers': (unanswered, unanswered == 0),
        'resumed': (unresumed, unresumed == 0 and report['catches'] > 0),
        'drop_rate': (shown, dropped is not None and dropped <= DROP_RATE_LIMIT),
        'clean_exit': (unclean or 'all 0', not unclean),
    }
    return {name: {'value': value, 'met': met, 'target': TARGETS[name]}
            for name, (value, met) in values.items()}


def table_lines(report: Dict[str, Any]) -> List[str]:
    """Return the printed report: the loop, memory, faults and the targets."""
    lines = [f"soak: {report['duration_s'] / 60:.1f} min, seed {report['seed']}: "
             f"{report['cycles']} cycles, {report['catches']} catches, {report['drops']} drops, "
             f"{report['tosses']} tosses; goals {report['goals']['accepted']} accepted, "
             f"{report['goals']['succeeded']} succeeded, {report['goals']['rejected']} "
             f"rejected; crashes {len(report['crashes'])}, stalls {len(report['stalls'])}; "
             'joint trajectories checked '
             f"{report['limits']['messages']} ({report['limits']['points']} points) and hand "
             f"plans {report['limits']['hand_messages']}, points beyond the limits "
             f"{report['limits']['points_beyond']}",
             "the controller's spline between the points: "
             f"{report['limits']['interpolated_beyond_messages']} trajectories leave the "
             f"limits; peak speed {report['limits']['interpolated_speed_ratio']:.3f} of the "
             f"limit, position {report['limits']['interpolated_excursion_rad']:+.4f} rad "
             'beyond it']
    lines.append(f"{'node':<24}{'RSS start MB':>13}{'RSS end MB':>12}{'growth':>9}"
                 f"{'tracebacks':>12}{'exit':>6}")
    for row in report['rss']:
        growth = '-' if row['growth'] is None else f"{row['growth'] * 100:+.1f}%"
        start = '-' if row['start_bytes'] is None else f"{row['start_bytes'] / 2 ** 20:.1f}"
        end = '-' if row['end_bytes'] is None else f"{row['end_bytes'] / 2 ** 20:.1f}"
        lines.append(f"{row['node']:<24}{start:>13}{end:>12}{growth:>9}"
                     f"{report['tracebacks'].get(row['node'], 0):>12}"
                     f"{str(report['exit_codes'].get(row['node'], '-')):>6}")
    lines.append(f"{'fault':<24}{'injected':>9}{'expected':>9}{'resumed':>8}"
                 f"{'to catch s (median/max)':>26}{'to cycle s':>16}{'tracker s':>14}")

    def times(entry: Dict[str, Any], key: str) -> str:
        value = entry.get(key)
        return '-' if value is None else f"{value['median']:.2f}/{value['max']:.2f}"

    for kind, entry in report['fault_summary'].items():
        lines.append(f"{kind:<24}{entry['injected']:>9}{entry['expected']:>9}"
                     f"{entry['resumed']:>8}{times(entry, 'resume_catch_s'):>26}"
                     f"{times(entry, 'resume_cycle_s'):>16}"
                     f"{times(entry, 'resume_tracker_s'):>14}")
    for name, entry in report['targets'].items():
        lines.append(f"{'met' if entry['met'] else 'MISSED':<7}{name}: {entry['value']} "
                     f"({entry['target']})")
    return lines


def record_figures(report: Dict[str, Any]) -> Dict[str, str]:
    """Return the figures of a finished soak as its record quotes them (key -> text).

    What :func:`table_lines` prints, as the README quotes it: the loop's counts, the limit
    checks, the largest memory growth, each fault kind's count, how many the loop resumed
    after and the time to the next catch, and the targets met.
    """
    limits, goals = report['limits'], report['goals']
    out = {
        'minutes': f"{report['duration_s'] / 60:.1f} min", 'seed': str(report['seed']),
        'cycles': str(report['cycles']), 'catches': str(report['catches']),
        'drops': str(report['drops']), 'tosses': str(report['tosses']),
        'goals-accepted': str(goals['accepted']), 'goals-succeeded': str(goals['succeeded']),
        'goals-rejected': str(goals['rejected']), 'crashes': str(len(report['crashes'])),
        'stalls': str(len(report['stalls'])),
        'trajectories-checked': str(limits['messages']), 'points-checked': str(limits['points']),
        'hand-plans-checked': str(limits['hand_messages']),
        'points-beyond': str(limits['points_beyond']),
        'spline-beyond': str(limits['interpolated_beyond_messages']),
        'spline-speed-ratio': f"{limits['interpolated_speed_ratio']:.3f}",
    }
    growths = [row['growth'] for row in report['rss'] if row['growth'] is not None]
    if growths:
        out['rss-growth-max'] = f'{100 * max(growths):+.1f} %'
    for row in report['rss']:
        if row['end_bytes'] is not None:
            out[f"rss-end-{row['node']}"] = f"{row['end_bytes'] / 2 ** 20:.0f} MB"
    for kind, entry in report['fault_summary'].items():
        out[f'fault-{kind}-injected'] = str(entry['injected'])
        out[f'fault-{kind}-resumed'] = str(entry['resumed'])
        catch = entry.get('resume_catch_s')
        if catch is not None:
            out[f'fault-{kind}-to-catch'] = f"{catch['median']:.2f} / {catch['max']:.2f} s"
    met = sum(entry['met'] for entry in report['targets'].values())
    out['targets'] = f"{met}/{len(report['targets'])} met"
    return out
