"""Where the toss sends the ball: the final-velocity constraint (eq. 9), vz only or vx and vz.

The model is the one ``motion-model train data/juggling_demonstrations --task
motion_model/config/juggling_task.yaml`` makes (trained here, in memory).  500 tosses are
planned as the executor plans them: the start and end conditions drawn from the training
distribution (``execution.draw_conditions``), the duration uniform over the observed range,
then the final velocity the demonstrations had imposed with end.x and end.z free.  The ball
leaves the toss's end with the planned final velocity and is caught where it comes down through
the mean demonstrated catch height (the catch phase's mean end.z); the figure is the share of
catch points inside the demonstrated catch range (the catch phase's end.x, min to max).  The
plan's Mahalanobis distance from the training conditions and durations is reported too, and
how many plans are past the warning threshold (the 99.9 % quantile).

Variants: the paper's minimum-norm change, vz only; the point closest to the training
distribution, vz only; and vx and vz with the duration free as well (the shipped task file: one
more unknown, so the closest point is a choice, not the one solution of two equations in two
unknowns that runs off with few demonstrations).
"""

import pathlib
import warnings

from benchlib import Row
from motion_model.core.basis import basis_derivative
from motion_model.core.execution import demonstrated_final_velocity, draw_conditions
from motion_model.sim.world import ball_state, time_to_height
from motion_model.training.pipeline import train_files
import numpy as np

ROOT = pathlib.Path(__file__).resolve().parent.parent
BAG = ROOT / 'data' / 'juggling_demonstrations'
TASK = ROOT / 'motion_model' / 'config' / 'juggling_task.yaml'
TOSSES = 500


def run() -> list[Row]:
    """Rows of the constraint benchmark (see the module docstring)."""
    task = train_files([BAG], TASK, progress=False).task_model
    toss, catch = task['toss'], task['catch']
    velocity = demonstrated_final_velocity(toss)
    caught = catch.training.conditions
    names = list(catch.condition_names)
    lo, hi = caught[:, names.index('end.x')].min(), caught[:, names.index('end.x')].max()
    height = float(caught[:, names.index('end.z')].mean())
    summary = toss.training
    toss_names = list(toss.condition_names)
    variants = (
        ('vz only, min_norm', {'z': velocity[1]}, 'min_norm', ['end.x', 'end.z']),
        ('vz only, closest', {'z': velocity[1]}, 'closest', ['end.x', 'end.z']),
        ('vx and vz, closest, free duration (shipped)', {'x': velocity[0], 'z': velocity[1]},
         'closest', ['end.x', 'end.z', 'duration']))
    rows = []
    for label, final, method, free in variants:
        rng = np.random.default_rng(0)
        xs = []
        distances = []
        warned = 0
        for _ in range(TOSSES):
            values = draw_conditions(toss, rng, toss_names)
            q = np.array([values[n] for n in toss_names])
            duration = rng.uniform(summary.durations_min, summary.durations_max)
            with warnings.catch_warnings():
                warnings.simplefilter('ignore')
                result = toss.constrain_final_velocity(q, duration, final, free=free,
                                                       method=method)
            v = basis_derivative(1.0, toss.n_harmonics)[0] @ result.coefficients \
                / result.duration
            release = result.conditions[[toss_names.index('end.x'), toss_names.index('end.z')]]
            delay = time_to_height(release, v, height)
            xs.append(np.nan if delay is None else float(ball_state(release, v, delay)[0][0]))
            distances.append(result.mahalanobis)
            warned += int(result.far_from_training)
        x = np.array(xs)
        inside = float(np.mean((x >= lo) & (x <= hi)))
        rows.append(Row('constraint', f'{label}: catch x inside the demonstrated '
                        f'[{lo:.2f}, {hi:.2f}] m', inside, 'share',
                        '>= 0.95' if 'free duration' in label else None,
                        f'catch x {np.nanmin(x):.3f}..{np.nanmax(x):.3f} m'))
        rows.append(Row('constraint', f'{label}: median Mahalanobis distance',
                        float(np.median(distances)), '-'))
        rows.append(Row('constraint', f'{label}: plans past the warning threshold',
                        float(warned), f'of {TOSSES}'))
    return rows


if __name__ == '__main__':
    for row in run():
        print(f'{row.name:80s} {row.value:8.3f} {row.unit} {row.target or ""} {row.note}')
