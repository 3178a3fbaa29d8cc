"""Replanning a moved target: how much the peak acceleration grows, per mode; and the limits.

The model is the one ``motion-model train data/juggling_demonstrations --task
motion_model/config/juggling_task.yaml`` makes (trained here, in memory).  Per phase, the plan
is the one for the mean training conditions and the mean training duration T, with the task
file's final-velocity constraint where it has one (the toss; the replans then keep that final
velocity, as the executor does).  At tau_1 = 0.3, 0.6 and 0.8 the target moves by 5 or 10 cm
along +x, -x, +z or -z; the figure is the worst of the four of

    peak |a| over the phase as executed (the old plan before tau_1, the new one after)
    / peak |a| of the original plan over the phase,

per mode ('minimal', 'hyperplane', 'smooth': least acceleration energy of the correction, and
'smooth' with jerk energy for comparison).  Targets on the default mode: at most 2x for 5 cm at
tau <= 0.6.

Limits: per phase ``max_acceleration`` = 1.5 x and ``max_velocity`` = 1.5 x the original plan's
peaks, so the plan itself is within them.  Every replan above goes through
``phase_plan.fit_limits``, as the executor's do (the rest of the phase re-timed at most
``max_time_scale`` = 4 times longer, the server's default; the catch's duration is the ball's
arrival, a hard deadline: no longer T, the largest share of the correction that fits is kept; a
replan that nothing fits is refused and the old plan goes on).  The figures: the largest peak
over the limit of what would be sent (target <= 1), per case for the default mode with the
re-timed rest of the phase T' / T (or the share kept at the deadline), and per mode the worst
over all cases.
"""

import pathlib
from typing import Any, NamedTuple

from benchlib import Row
from motion_model.core import PhaseModel
from motion_model.core.basis import evaluate
from motion_model.core.execution import ExecutorConfig
from motion_model.core.limits import Limits, peaks
from motion_model.core.phase_plan import fit_limits
from motion_model.core.replanning import DEFAULT_REPLAN_MODE
from motion_model.training.pipeline import train_files
import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent
BAG = ROOT / 'data' / 'juggling_demonstrations'
TASK = ROOT / 'motion_model' / 'config' / 'juggling_task.yaml'
TAUS = (0.3, 0.6, 0.8)
MOVES_M = (0.05, 0.10)
DIRECTIONS = np.array([[1.0, 0.0], [-1.0, 0.0], [0.0, 1.0], [0.0, -1.0]])
#: (label, mode, energy order)
MODES = (('minimal', 'minimal', 2), ('hyperplane', 'hyperplane', 2), ('smooth', 'smooth', 2),
         ('smooth-jerk', 'smooth', 3))
LIMIT_FACTOR = 1.5
#: Phases whose duration the world sets (a deadline): no re-timing there.
DEADLINE_PHASES = ('catch',)


def _plan(model: PhaseModel, constraint: dict[str, Any] | None
          ) -> tuple[np.ndarray, np.ndarray, float, tuple[str, ...]]:
    q = model.training.conditions_mean
    duration = model.training.durations_mean
    if constraint:
        result = model.constrain_final_velocity(q, duration, constraint['final_velocity'],
                                                free=constraint['free_conditions'])
        # With 'duration' free the coefficients meet the final velocity at the chosen T only.
        return result.coefficients, result.conditions, result.duration, tuple(
            constraint['final_velocity'])
    return model.coefficients(q), q, duration, ()


def _executed_peak(before: np.ndarray, after: np.ndarray, duration: float, tau1: float,
                   duration_after: float | None = None) -> float:
    """Peak |a| over the phase: ``before`` on [0, tau_1], ``after`` on [tau_1, 1]."""
    head = np.linalg.norm(evaluate(before, np.linspace(0.0, tau1, 400), duration)[2],
                          axis=1).max()
    rest = peaks(after, duration if duration_after is None else duration_after, tau1)
    return max(float(head), rest.acceleration_norm)


#: The executor's (and the server's) default bound on re-timing.
MAX_TIME_SCALE = ExecutorConfig().max_time_scale


class Limited(NamedTuple):
    """A replan made to meet the limits, as the executor would send it."""

    #: Largest peak / limit of what would be sent (the old plan when refused).
    ratio: float
    #: T' / T of the rest of the phase (1: not re-timed).
    stretch: float
    #: Share of the correction kept (1 unless at the deadline; 0 when refused).
    kept: float
    refused: bool


def _limited(p_old: np.ndarray, p_new: np.ndarray, duration: float, tau1: float,
             limits: Limits, deadline: bool, ends: tuple[int, ...]) -> Limited:
    result = fit_limits(p_new, duration, limits, tau1, MAX_TIME_SCALE, deadline, True, ends,
                        base=p_old)
    if not result.feasible:
        # Refused: nothing beyond the limits is sent; the old plan goes on.
        pk = peaks(p_old, duration, tau1)
        stretch, kept = 1.0, 0.0
    else:
        pk, stretch, kept = result.peaks, result.duration / duration, result.kept
    ratio = max(pk.speed / float(limits.max_velocity),
                pk.acceleration_norm / float(limits.max_acceleration))
    return Limited(ratio, stretch, kept, not result.feasible)


def _cut(least: float, refused: int) -> list[str]:
    """Say which limited replans were cut at the deadline or refused."""
    parts = []
    if least < 1.0:
        parts.append(f'deadline: kept >= {100.0 * least:.0f} %')
    if refused:
        parts.append(f'{refused} refused (old plan goes on)')
    return parts


def _note(longest: float, least: float, refused: int) -> str:
    """Say how the limited replans were changed: re-timed, cut at the deadline, refused."""
    retimed = [f"rest re-timed up to T'/T = {longest:.2f}"] if longest > 1.0 else []
    return '; '.join(retimed + _cut(least, refused)) or 'within the limits as replanned'


def measure() -> tuple[dict[tuple[str, str, float, float], float],
                       dict[tuple[str, str, float, float], list[Limited]]]:
    """Worst ratio per (phase, mode label, move, tau), and the limited replans of each."""
    trained = train_files([BAG], TASK, progress=False)
    task = trained.task_model
    constraints = task.extra.get('constraints', {})
    ratios: dict[tuple[str, str, float, float], float] = {}
    limited: dict[tuple[str, str, float, float], list[Limited]] = {}
    for name in task.phase_names:
        model = task[name]
        p, q, duration, kept_names = _plan(model, constraints.get(name))
        ends = tuple(model.variable_names.index(v) for v in kept_names)
        base = peaks(p, duration)
        limits = Limits(LIMIT_FACTOR * base.speed, LIMIT_FACTOR * base.acceleration_norm)
        planners = {label: model.replanner(mode, True, final_velocity=kept_names,
                                           energy_order=order)
                    for label, mode, order in MODES}
        for move in MOVES_M:
            for tau1 in TAUS:
                for label, planner in planners.items():
                    worst = 0.0
                    cases = limited.setdefault((name, label, move, tau1), [])
                    for direction in DIRECTIONS:
                        res = planner.correct(p, tau1, None, move * direction, q)
                        worst = max(worst, _executed_peak(p, res.coefficients, duration, tau1)
                                    / base.acceleration_norm)
                        cases.append(_limited(p, res.coefficients, duration, tau1, limits,
                                              name in DEADLINE_PHASES, ends))
                    ratios[(name, label, move, tau1)] = worst
    return ratios, limited


def run() -> list[Row]:
    """Rows of the replanning benchmark (see the module docstring)."""
    ratios, limited = measure()
    rows = []
    for (phase, label, move, tau1), value in ratios.items():
        target = ('<= 2' if label == DEFAULT_REPLAN_MODE and move <= 0.05 and tau1 <= 0.6
                  else None)
        rows.append(Row('replan', f'{phase} {label} {100 * move:.0f} cm at tau {tau1}: '
                        'peak |a| after/before', value, 'x', target))
        if label == DEFAULT_REPLAN_MODE:
            cases = limited[(phase, label, move, tau1)]
            worst = max(cases, key=lambda c: c.ratio)
            rows.append(Row('replan', f'{phase} {label} {100 * move:.0f} cm at tau {tau1}: '
                            'with limits, peak / limit sent', worst.ratio, 'x', '<= 1',
                            _note(max(c.stretch for c in cases),
                                  min(c.kept for c in cases if not c.refused)
                                  if any(not c.refused for c in cases) else 1.0,
                                  sum(c.refused for c in cases))))
    for label, _, _ in MODES:
        worst = max(v for (_, lab, move, tau1), v in ratios.items()
                    if lab == label and move <= 0.05 and tau1 <= 0.6)
        rows.append(Row('replan', f'{label}: worst over phases, 5 cm at tau <= 0.6', worst, 'x',
                        '<= 2' if label == DEFAULT_REPLAN_MODE else None,
                        'default mode' if label == DEFAULT_REPLAN_MODE else 'comparison'))
    for label, _, _ in MODES:
        cases = [c for (_, lab, _, _), found in limited.items() if lab == label for c in found]
        sent = [c for c in cases if not c.refused]
        worst = max(cases, key=lambda c: c.ratio)
        rows.append(Row('replan', f"{label} with limits (1.5x the plan's peaks): largest peak "
                        '/ limit sent, all cases', worst.ratio, 'x', '<= 1',
                        # The re-timings are the two rows below; the note says the rest.
                        '; '.join(_cut(min((c.kept for c in sent), default=1.0),
                                       len(cases) - len(sent)))))
        rows.append(Row('replan', f'{label} with limits: cases re-timed',
                        float(sum(c.stretch > 1.0 for c in cases)), f'of {len(cases)}'))
        rows.append(Row('replan', f"{label} with limits: longest re-timing T'/T",
                        max(c.stretch for c in cases), 'x'))
    return rows


if __name__ == '__main__':
    for row in run():
        print(f'{row.name:70s} {row.value:8.3f} {row.unit} {row.target or ""} {row.note}')
