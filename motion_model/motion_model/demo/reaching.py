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
           'summary_lines', 'plot_speed_profiles']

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


def summary_lines(results: Sequence[ReachResult], demo_peaks: np.ndarray) -> List[str]:
    """Return the run's figures (end error, latency, peak-speed ratio, the jumps' match)."""
    if not results:
        return ['reaching: no reach finished']
    errors = np.array([r.end_error_m for r in results]) * 1e3
    plain = [r.peak_speed for r in results if not r.jumped]
    jumps = [r for r in results if r.jumped]
    ending = np.array([r.end_speed for r in results])
    passing = np.array([r.pass_error_m for r in results]) * 1e3
    lines = [f'end-point error (the hand at the hold end): median {np.median(errors):.1f} mm, '
             f'max {errors.max():.1f} mm over {len(results)} reaches; at the reach phase end '
             f'median {np.median(passing):.1f} mm (max {passing.max():.1f}), the hand moving at '
             f'median {np.median(ending):.2f} m/s']
    if plain and demo_peaks.size:
        lines.append(f'peak speed: median {np.median(plain):.2f} m/s over {len(plain)} reaches '
                     f'without a jump, the demonstrations {np.median(demo_peaks):.2f} m/s: '
                     f'ratio {np.median(plain) / np.median(demo_peaks):.2f}')
    if jumps:
        latency = np.array([r.latency_s for r in jumps]) * 1e3
        compute = np.array([r.compute_s for r in jumps]) * 1e3
        rmse = np.array([r.person_rmse_m for r in jumps]) * 1e3
        corr = np.array([r.speed_correlation for r in jumps])
        lines.append(f'target jumps: {len(jumps)}; corrected plan after median '
                     f'{np.nanmedian(latency):.0f} ms of simulated time (max '
                     f'{np.nanmax(latency):.0f}), the replan, joints and check taking median '
                     f'{np.nanmedian(compute):.1f} ms (max {np.nanmax(compute):.1f}) on the '
                     "wall clock; against the person's own correction: rmse median "
                     f'{np.median(rmse):.1f} mm (max {rmse.max():.1f}), speed profiles r median '
                     f'{np.median(corr):.2f} (min {corr.min():.2f})')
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
