"""The reaching demo: the trained reaching model on a 3-D arm, to targets that jump.

``motion-model demo --task config/reaching_task.yaml --bag data/reaching_demonstrations
--robot panda`` trains the four-phase reaching model (rest, reach, hold, return) and runs it in
lockstep with ``reaching_world`` (a target at each reach's start, a third of them jumping
0.1-0.3 s later) instead of the juggling world. The server replans the running reach to each
new target (eq. 10). Per reach and over the run it reports:

- the end-point error: the hand at the end of the hold against the (final) target, and at the
  reach phase's end with the hand's speed then (a reach replanned to its target ends moving);
- the latency from the target's move to the corrected trajectory the arm receives: in
  simulated time (what the loop's timing adds) and on the wall clock (the server's replan, its
  inverse kinematics and limit check, with the loop's message passing);
- the peak-speed ratio: the robot's reach peak speeds against the demonstrations';
- for each jump, the robot's path against the virtual person's own correction for the same
  jump (:func:`motion_model.sim.reaching.double_step_path`): RMSE, and the correlation and
  peak ratio of the two speed profiles;

and draws the speed profiles (``reaching_speed_profiles.png``).
"""

from __future__ import annotations

import math
import pathlib
from typing import Any, Dict, List, NamedTuple, Sequence

from motion_model.core.retarget import Retarget
from motion_model.core.segmentation import TaskSpec
from motion_model.sim.reaching import double_step_path, ReachStyle
import numpy as np

__all__ = ['is_reaching_task', 'reaching_world_parameters', 'ReachResult', 'reach_results',
           'demonstrated_peak_speeds', 'reach_line', 'run_figures', 'summary_lines',
           'plot_speed_profiles']

#: The workspace a target may jump to lies this much beyond the jumps' reach [m] (scaled).
_WORKSPACE_MARGIN_M = 0.05


def is_reaching_task(spec: TaskSpec) -> bool:
    """Tell whether the task's world is ``reaching_world``: runtime targets, no world events."""
    events = any(p.criteria('event') for p in spec.phases)
    return not events and bool(spec.target_topics)


def reaching_world_parameters(world: Dict[str, Any], server: Dict[str, Any],
                              retarget: Retarget | None) -> Dict[str, Any]:
    """Return the world's and the server's overrides for a (retargeted) reaching task.

    The target box and the jumps scale with a retargeting; the server's workspace is the box
    with room for the largest jump (config/trajectory_server.yaml's is the juggling one).
    """
    low = np.array(world['target_min'], dtype=float)
    high = np.array(world['target_max'], dtype=float)
    jump = np.array(world['jump_m'], dtype=float)
    after = np.array(world['jump_after_onset_s'], dtype=float)
    if retarget is not None:
        low, high = retarget.positions(np.array([low, high]))
        jump, after = jump * retarget.scale, after * retarget.time_scale
    scale = 1.0 if retarget is None else retarget.scale
    room = float(jump.max()) + _WORKSPACE_MARGIN_M * scale
    world = {'target_min': low.tolist(), 'target_max': high.tolist(), 'jump_m': jump.tolist(),
             'jump_after_onset_s': after.tolist()}
    server = {**server, 'workspace_min': (low - room).tolist(),
              'workspace_max': (high + room).tolist()}
    return {'reaching_world': world, 'trajectory_server': server}


class ReachResult(NamedTuple):
    """One reach of the run."""

    number: int                   # 1, 2, ... (a field 'index' would hide tuple.index)
    jumped: bool
    end_error_m: float            # the hand at the hold's end from the final target
    end_speed: float              # [m/s] when the reach phase ended
    pass_error_m: float           # the hand then from the final target
    latency_s: float              # the target's jump to the corrected plan (NaN: no jump)
    compute_s: float              # the same on the wall clock: what the replan took (NaN)
    peak_speed: float             # [m/s]
    person_rmse_m: float          # against the person's correction (NaN: no jump)
    speed_correlation: float      # of the two speed profiles (NaN: no jump)
    person_peak_speed: float      # [m/s] (NaN: no jump)
    times: Any                    # from the reach's start [s]
    speeds: Any                   # the robot's [m/s]
    person_speeds: Any            # the person's [m/s] (None: no jump)


def _speeds(times: np.ndarray, positions: np.ndarray) -> np.ndarray:
    if times.shape[0] < 3:
        return np.zeros(times.shape[0])
    return np.linalg.norm(np.gradient(positions, times, axis=0), axis=1)


def reach_results(trials: Sequence[Any], retarget: Retarget | None = None,
                  style: ReachStyle = ReachStyle()) -> List[ReachResult]:
    """Return a :class:`ReachResult` per finished reach of ``reaching_world``'s trials."""
    results = []
    scale = 1.0 if retarget is None else retarget.scale
    time_scale = 1.0 if retarget is None else retarget.time_scale
    for i, trial in enumerate(trials):
        if math.isnan(trial.held) or trial.rest is None or len(trial.path) < 3:
            continue
        rows = np.array(trial.path, dtype=float)
        rows = rows[np.concatenate([[True], np.diff(rows[:, 0]) > 0])]
        t, p = rows[:, 0] - trial.started, rows[:, 1:]
        speeds = _speeds(t, p)
        end_speed = float(np.interp(trial.ended - trial.started, t, speeds))
        jumped = trial.new_target is not None
        rmse = corr = person_peak = latency = compute = math.nan
        person_speeds = None
        if jumped:
            latency = trial.planned_after_jump - trial.jump_time
            compute = trial.planned_wall - trial.jump_wall
            person, person_v = double_step_path(t, trial.start, trial.target, trial.new_target,
                                                trial.jump_time - trial.started, style,
                                                scale=scale, time_scale=time_scale)
            rmse = float(np.sqrt(np.mean(np.sum((p - person) ** 2, axis=1))))
            person_speeds = np.linalg.norm(person_v, axis=1)
            corr = float(np.corrcoef(speeds, person_speeds)[0, 1])
            person_peak = float(person_speeds.max())
        results.append(ReachResult(
            i + 1, jumped, float(np.linalg.norm(trial.rest - trial.final_target)), end_speed,
            float(np.linalg.norm(trial.end - trial.final_target)), latency, compute,
            float(speeds.max()), rmse, corr, person_peak, t, speeds, person_speeds))
    return results


def demonstrated_peak_speeds(demos: Sequence[Any]) -> np.ndarray:
    """Return the peak hand speed [m/s] of each demonstration ``(times, positions)``."""
    return np.array([float(_speeds(np.asarray(t, dtype=float), np.asarray(p, dtype=float)
                                   ).max()) for t, p in demos if len(t) >= 3])


def reach_line(r: ReachResult, total: int) -> str:
    """Return the printed line of one reach."""
    line = (f'reach {r.number:2d}/{total}: end error {1e3 * r.end_error_m:.1f} mm, peak '
            f'{r.peak_speed:.2f} m/s; at the reach phase end {1e3 * r.pass_error_m:.1f} mm '
            f'off, at {r.end_speed:.2f} m/s')
    if r.jumped:
        line += (f'; target jumped: corrected plan after {1e3 * r.latency_s:.0f} ms '
                 f'({1e3 * r.compute_s:.1f} ms of CPU), against '
                 f"the person's correction rmse {1e3 * r.person_rmse_m:.1f} mm, speed profile "
                 f'r {r.speed_correlation:.2f}, peak x{r.peak_speed / r.person_peak_speed:.2f}')
    return line


def _number(value: Any) -> float | None:
    """Return a figure as JSON keeps it: a float, or None where it is not finite."""
    value = float(value)
    return value if math.isfinite(value) else None


def run_figures(results: Sequence[ReachResult], demo_peaks: np.ndarray) -> Dict[str, Any]:
    """Return the run's figures, unrounded and in SI units: what the summary file holds.

    Parameters
    ----------
    results : sequence of ReachResult
        The run's finished reaches (:func:`reach_results`).
    demo_peaks : array, shape (n_demonstrations,)
        The demonstrated reaches' peak speeds [m/s] (:func:`demonstrated_peak_speeds`).

    Returns
    -------
    dict
        ``reaches`` and ``jumps`` (counts); ``end_error`` (``median``, ``max`` [m]: the hand at
        the hold's end from the final target); ``reach_end`` (``error_median``, ``error_max``
        [m] and ``speed_median``, ``speed_max`` [m/s]: the hand when the reach phase ended);
        ``peak_speed`` (``reaches`` without a jump, their ``median`` [m/s], the
        ``demonstrated`` median [m/s] and their ``ratio``; None without such reaches or
        demonstrations); ``jump_latency`` (``simulated_median``, ``simulated_max`` [s]: the
        target's jump to the corrected plan in simulated time, ``wall_median``, ``wall_max``
        [s]: the same on the wall clock, what the replan took; None without a jump);
        ``person`` (``rmse_median``, ``rmse_max`` [m] of the path against the person's own
        correction of the same jump, ``correlation_median``, ``correlation_min`` of the two
        speed profiles; None without a jump). A figure that cannot be measured (a jump never
        replanned) is None. Without a finished reach: only the counts.
    """
    jumps = [r for r in results if r.jumped]
    out: Dict[str, Any] = {'reaches': len(results), 'jumps': len(jumps)}
    if not results:
        return out
    errors = np.array([r.end_error_m for r in results])
    passing = np.array([r.pass_error_m for r in results])
    ending = np.array([r.end_speed for r in results])
    out['end_error'] = {'median': _number(np.median(errors)), 'max': _number(errors.max())}
    out['reach_end'] = {'error_median': _number(np.median(passing)),
                        'error_max': _number(passing.max()),
                        'speed_median': _number(np.median(ending)),
                        'speed_max': _number(ending.max())}
    plain = [r.peak_speed for r in results if not r.jumped]
    out['peak_speed'] = None
    if plain and demo_peaks.size:
        robot, person = float(np.median(plain)), float(np.median(demo_peaks))
        out['peak_speed'] = {'reaches': len(plain), 'median': _number(robot),
                             'demonstrated': _number(person), 'ratio': _number(robot / person)}
    out['jump_latency'] = out['person'] = None
    if jumps:
        latency = np.array([r.latency_s for r in jumps])
        compute = np.array([r.compute_s for r in jumps])
        rmse = np.array([r.person_rmse_m for r in jumps])
        corr = np.array([r.speed_correlation for r in jumps])
        replanned = bool(np.isfinite(latency).any())
        out['jump_latency'] = {
            'simulated_median': _number(np.nanmedian(latency)) if replanned else None,
            'simulated_max': _number(np.nanmax(latency)) if replanned else None,
            'wall_median': _number(np.nanmedian(compute)) if replanned else None,
            'wall_max': _number(np.nanmax(compute)) if replanned else None}
        out['person'] = {'rmse_median': _number(np.median(rmse)),
                         'rmse_max': _number(rmse.max()),
                         'correlation_median': _number(np.median(corr)),
                         'correlation_min': _number(corr.min())}
    return out


def _text(value: float | None, scale: float, digits: int) -> str:
    return 'nan' if value is None else f'{scale * value:.{digits}f}'


def summary_lines(figures: Dict[str, Any]) -> List[str]:
    """Return the printed lines of a run's :func:`run_figures`.

    End error, the peak-speed ratio, the jumps' latency and their match with the person's.
    """
    if not figures['reaches']:
        return ['reaching: no reach finished']
    end, passing = figures['end_error'], figures['reach_end']
    lines = [f'end-point error (the hand at the hold end): median {_text(end["median"], 1e3, 1)}'
             f' mm, max {_text(end["max"], 1e3, 1)} mm over {figures["reaches"]} reaches; at '
             f'the reach phase end median {_text(passing["error_median"], 1e3, 1)} mm (max '
             f'{_text(passing["error_max"], 1e3, 1)}), the hand moving at median '
             f'{_text(passing["speed_median"], 1.0, 2)} m/s']
    peak = figures['peak_speed']
    if peak is not None:
        lines.append(f'peak speed: median {_text(peak["median"], 1.0, 2)} m/s over '
                     f'{peak["reaches"]} reaches without a jump, the demonstrations '
                     f'{_text(peak["demonstrated"], 1.0, 2)} m/s: ratio '
                     f'{_text(peak["ratio"], 1.0, 2)}')
    latency, person = figures['jump_latency'], figures['person']
    if latency is not None and person is not None:
        lines.append(f'target jumps: {figures["jumps"]}; corrected plan after median '
                     f'{_text(latency["simulated_median"], 1e3, 0)} ms of simulated time (max '
                     f'{_text(latency["simulated_max"], 1e3, 0)}), the replan, joints and '
                     f'check taking median {_text(latency["wall_median"], 1e3, 1)} ms (max '
                     f'{_text(latency["wall_max"], 1e3, 1)}) on the wall clock; against the '
                     f"person's own correction: rmse median "
                     f'{_text(person["rmse_median"], 1e3, 1)} mm (max '
                     f'{_text(person["rmse_max"], 1e3, 1)}), speed profiles r median '
                     f'{_text(person["correlation_median"], 1.0, 2)} (min '
                     f'{_text(person["correlation_min"], 1.0, 2)})')
    return lines


def plot_speed_profiles(path: pathlib.Path, results: Sequence[ReachResult],
                        demos: Sequence[Any], title: str) -> None:
    """Draw the reaches' speed profiles: the robot's, the person's for the jumps, the demos'."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=(10, 4.2))
    FigureCanvasAgg(figure)
    left, right = figure.subplots(1, 2, sharey=True)
    for t, p in demos:
        t = np.asarray(t, dtype=float)
        left.plot(t - t[0], _speeds(t, np.asarray(p, dtype=float)), color='0.8', lw=0.8)
    for r in results:
        if not r.jumped:
            left.plot(r.times, r.speeds, color='tab:blue', lw=1.2)
    left.set_title('no jump: robot (blue), demonstrations (grey)', fontsize=10)
    colours = ('tab:red', 'tab:green', 'tab:purple', 'tab:orange', 'tab:brown', 'tab:cyan')
    for r, colour in zip([r for r in results if r.jumped], colours * 10):
        right.plot(r.times, r.speeds, color=colour, lw=1.4)
        right.plot(r.times, r.person_speeds, color=colour, lw=1.0, ls='--')
    right.set_title('target jumps: robot (solid), the person (dashed)', fontsize=10)
    for axes in (left, right):
        axes.set_xlabel('time from the reach phase start [s] (the hold follows)')
        axes.grid(alpha=0.3)
    left.set_ylabel('hand speed [m/s]')
    figure.suptitle(title, fontsize=10)
    figure.tight_layout()
    figure.savefig(str(path), dpi=100)
