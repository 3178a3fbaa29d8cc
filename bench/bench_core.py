"""Speed and size of the core: fit, generate, replan, model file, statistics report.

Synthetic demonstrations, seeded: per variable a minimum-jerk move between random end points
plus a bump whose height depends on the end points, a little noise, 200 samples at jittered
times over a random duration.  Every timing is the median of many calls measured one by one in
this run, after a warm-up (see ``benchlib.median_ns``).  The machine may be shared, so the main
timings are also given as a ratio to a reference computation timed alternately with them, call
for call (a numpy matrix product of the size the computation is built around): the ratio moves
much less with the load than either median.
"""

import pathlib
import sys
import tempfile

from benchlib import median_ns, paired, Row
from motion_model.core import PhaseModel, TaskModel
from motion_model.core.statistics import model_statistics
import numpy as np

VARIABLES_3D = ('x', 'y', 'z')
VARIABLES_JUGGLING = ('x', 'z')
JUGGLING_PHASES = ('toss', 'down', 'catch', 'return')


def conditions_names(variables: tuple[str, ...]) -> tuple[str, ...]:
    """``start.<v>`` for every variable, then ``end.<v>``."""
    return tuple(f'start.{v}' for v in variables) + tuple(f'end.{v}' for v in variables)


def demonstrations(n: int, variables: tuple[str, ...], n_samples: int = 200,
                   seed: int = 0) -> tuple[list[tuple[np.ndarray, np.ndarray]], np.ndarray]:
    """N human-like demonstrations and their start/end conditions, shape (n, 2 d) [m]."""
    rng = np.random.default_rng(seed)
    d = len(variables)
    demos = []
    conditions = np.empty((n, 2 * d))
    for i in range(n):
        start = rng.uniform(-0.3, 0.3, d)
        end = rng.uniform(-0.3, 0.3, d)
        duration = rng.uniform(0.6, 1.4)
        tau = np.linspace(0.0, 1.0, n_samples)
        tau[1:-1] += rng.uniform(-0.2, 0.2, n_samples - 2) / (n_samples - 1)
        s = tau ** 3 * (10.0 - 15.0 * tau + 6.0 * tau ** 2)
        bump = np.outer(np.sin(np.pi * tau) ** 2, 0.1 + 0.3 * (end - start))
        positions = start + s[:, None] * (end - start) + bump
        positions += 1e-3 * rng.normal(size=positions.shape)
        positions[0], positions[-1] = start, end
        demos.append((duration * tau, positions))
        conditions[i] = np.concatenate([start, end])
    return demos, conditions


def _timings() -> list[Row]:
    demos, conditions = demonstrations(60, VARIABLES_3D)
    names = conditions_names(VARIABLES_3D)

    def fit(ridge: float | str = 0.0) -> PhaseModel:
        return PhaseModel(n_harmonics=20, n_samples=200, ridge=ridge,
                          variable_names=VARIABLES_3D, condition_names=names
                          ).fit(demos, conditions)
    model = fit()
    row = conditions[0] + 0.01
    times = np.linspace(0.0, 1.0, 200)
    plan = model.coefficients(row)
    deviation = np.array([0.01, -0.005, 0.002])
    target_change = np.array([0.02, 0.0, -0.01])
    minimal = model.replanner('minimal', keep_velocity=True)
    hyperplane = model.replanner('hyperplane', keep_velocity=True)
    # References, single-threaded numpy work of the same kind (a BLAS product would run on a
    # second thread and respond to the load differently): np.interp of every demonstration and
    # variable onto the tau grid, one call each (the resampling alone, as fits did it before),
    # and the (200, 20) table of sines by np.sin that a direct evaluation of the basis needs.
    grid = np.linspace(0.0, 1.0, 200)
    normalised = [((t - t[0]) / (t[-1] - t[0]), np.ascontiguousarray(y.T)) for t, y in demos]

    def interp_all() -> None:
        for tau, rows in normalised:
            for values in rows:
                np.interp(grid, tau, values)
    angles = np.outer(times, np.pi * np.arange(1, 21))
    # A different duration on every call (the same times in [0, 0.8] s): tau = t / T differs,
    # nothing about the sample grid can be reused.
    durations = iter(np.linspace(0.8, 1.2, 100_000))
    early = np.linspace(0.0, 0.8, 200)
    us, ms = 1e-3, 1e-6
    fit_timing = paired(fit, interp_all, repeat=60, warmup=5)
    fit_ns = fit_timing.wall
    fit_auto_ns = median_ns(lambda: fit('auto'), repeat=30, warmup=3)
    generate_timing = paired(
        lambda: model.generate(row, duration=next(durations), times=early),
        lambda: np.sin(angles), 3000)
    repeated_ns = median_ns(lambda: model.generate(row, duration=1.0, times=times), 3000)
    rate_ns = median_ns(lambda: model.generate(row, duration=next(durations), rate_hz=200.0),
                        3000)
    coefficients_ns = median_ns(lambda: model.coefficients(row), 3000)
    minimal_ns = median_ns(lambda: minimal.correct(plan, 0.4, deviation, target_change), 3000)
    hyperplane_ns = median_ns(
        lambda: hyperplane.correct(plan, 0.4, deviation, target_change, row), 3000)
    one_shot_ns = median_ns(
        lambda: model.replanner('minimal').correct(plan, 0.4, deviation, target_change), 2000)
    stats_ns = median_ns(lambda: model_statistics(model), repeat=5, warmup=1)
    shape = '60 demos x 200 samples x 3 vars, N=20'
    return [
        Row('speed', f'fit {shape}, ridge=0', fit_ns * ms, 'ms', '< 2',
            note=fit_timing.note('180 np.interp of 200 points')),
        Row('speed', "fit, same, ridge='auto'", fit_auto_ns * ms, 'ms',
            note=f'{fit_auto_ns / fit_ns:.2f} x ridge=0'),
        Row('speed', 'generate P + 200-sample trajectory, new T each call',
            generate_timing.wall * us, 'us', '< 50',
            note=generate_timing.note('np.sin of (200, 20)')),
        Row('speed', 'generate, same times and T again (cached basis)', repeated_ns * us, 'us',
            '< 50'),
        Row('speed', 'generate at 200 Hz, new T each call', rate_ns * us, 'us', '< 50',
            note='201 samples over 0.8-1.2 s'),
        Row('speed', 'coefficients P only', coefficients_ns * us, 'us'),
        Row('speed', 'replan: minimal + keep velocity (Replanner)', minimal_ns * us, 'us',
            '< 100'),
        Row('speed', 'replan: hyperplane + keep velocity (Replanner)', hyperplane_ns * us, 'us',
            '< 100'),
        Row('speed', 'replan: a new Replanner per call (minimal)', one_shot_ns * us, 'us',
            '< 100', note='builds the Replanner every call'),
        Row('speed', 'statistics report of the fit above', stats_ns * ms, 'ms',
            note='66 OLS + Lilliefors + jackknife'),
    ]


def _file_sizes() -> list[Row]:
    rows = []
    for n_demos, variables, n_harmonics in ((30, VARIABLES_JUGGLING, 10),
                                            (60, VARIABLES_3D, 20)):
        phases = []
        for k, phase in enumerate(JUGGLING_PHASES):
            demos, conditions = demonstrations(n_demos, variables, seed=10 + k)
            phases.append(PhaseModel(n_harmonics=n_harmonics, variable_names=variables,
                                     condition_names=conditions_names(variables),
                                     name=phase).fit(demos, conditions))
        task = TaskModel(phases, name='juggling', source='bench_core synthetic')
        shape = f'4 phases x {n_demos} demos x {len(variables)} vars, N={n_harmonics}'
        # The training P_i are stored exactly, as float64: no file with them is smaller.
        raw_kb = 8 * len(JUGGLING_PHASES) * n_demos * (n_harmonics + 2) * len(variables) / 1e3
        with tempfile.TemporaryDirectory() as tmp:
            path = pathlib.Path(tmp) / 'task.json'
            task.save(path)
            rows.append(Row('size', f'model file, {shape}', path.stat().st_size / 1e3, 'kB',
                            '< 100'))
            task.save(path, include_training=True)
            rows.append(Row('size', f'model file with training P_i, {shape}',
                            path.stat().st_size / 1e3, 'kB',
                            note=f'P_i packed; their raw float64 alone: {raw_kb:.1f} kB'))
    return rows


def run() -> list[Row]:
    """Time fit, generate, replan and the statistics; measure model file sizes."""
    return _timings() + _file_sizes()


if __name__ == '__main__':
    from run_all import table
    print(table(run()))
    sys.exit(0)
