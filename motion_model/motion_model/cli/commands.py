"""The ``motion-model`` command: its parser, and the subcommands fit, generate and inspect.

Every subcommand is one ``(name, register)`` pair of :data:`SUBCOMMANDS`, imported plainly:
``register(subparsers)`` adds its parser and sets ``func`` (``func(args) -> int``) as the parser
default. fit, generate and inspect (CSV demonstrations and model files) are here; train is
:mod:`motion_model.cli.train`, learn-segmentation :mod:`motion_model.cli.learn_segmentation`,
demo :mod:`motion_model.demo.run`, soak :mod:`motion_model.testing.soak.run`, record
:mod:`motion_model.testing.record_runs`. User errors (a bad file, a bad option) print one line
``motion-model <command>: error: ...`` and exit with status 1; no traceback.
"""

import argparse
import csv
import io
import json
import pathlib
import sys
from typing import Any, Callable, Sequence, TextIO

from motion_model import __version__
from motion_model.cli import calibrate, learn_segmentation, retarget, train
from motion_model.cli.arguments import ridge_argument
from motion_model.core import ModelError, PhaseModel, TaskModel, Trajectory
from motion_model.core.regression import RIDGE_METHODS
from motion_model.demo import run as demo
from motion_model.testing import record_runs, records
from motion_model.testing.soak import run as soak
import numpy as np
from numpy.typing import NDArray

__all__ = ['main', 'build_parser', 'SUBCOMMANDS', 'USER_ERRORS', 'CliError',
           'read_demonstration_csv', 'read_conditions_csv']

FloatArray = NDArray[np.float64]
#: ``register(subparsers)``: add one subcommand's parser and set its ``func`` default.
Register = Callable[[Any], object]


class CliError(Exception):
    """A user error of the command line (bad option, unreadable input): printed, exit 1."""


#: Exception types printed as one-line errors instead of a traceback.
USER_ERRORS = (CliError, ModelError, OSError, calibrate.CalibrationInputError,
               retarget.RetargetInputError, records.RecordError)


# -- CSV input ------------------------------------------------------------------------------

def _read_rows(path: pathlib.Path) -> tuple[list[str], list[list[str]]]:
    try:
        text = path.read_text(encoding='utf-8')
    except (OSError, UnicodeDecodeError) as exc:
        raise CliError(f"cannot read '{path}': {exc}") from None
    rows = [r for r in csv.reader(io.StringIO(text)) if r and any(c.strip() for c in r)]
    if not rows:
        raise CliError(f"'{path}' is empty: expected a header row and data rows")
    header = [c.strip() for c in rows[0]]
    if len(set(header)) != len(header) or not all(header):
        raise CliError(f"'{path}': the header {header} must name every column once")
    return header, rows[1:]


def _to_float(path: pathlib.Path, line: int, column: str, cell: str) -> float:
    try:
        value = float(cell)
    except ValueError:
        raise CliError(f"'{path}' line {line}, column '{column}': {cell.strip()!r} is not a "
                       'number') from None
    return value


def _table(path: pathlib.Path, header: list[str], rows: list[list[str]]) -> FloatArray:
    out = np.empty((len(rows), len(header)))
    for i, row in enumerate(rows):
        if len(row) != len(header):
            raise CliError(f"'{path}' line {i + 2}: {len(row)} values, the header has "
                           f'{len(header)}')
        for j, cell in enumerate(row):
            out[i, j] = _to_float(path, i + 2, header[j], cell)
    return out


def read_demonstration_csv(path: str, time_column: str | None = None,
                           variables: Sequence[str] | None = None
                           ) -> tuple[FloatArray, FloatArray, tuple[str, ...]]:
    """Read one demonstration: a time column [s] and one column per variable.

    Parameters
    ----------
    path : str
        CSV file with a header row.
    time_column : str, optional
        Name of the time column (default ``t`` or ``time`` if present, else the first column).
    variables : sequence of str, optional
        Columns to use as variables (default every other column).

    Returns
    -------
    times : ndarray, shape (m,)
        [s].
    positions : ndarray, shape (m, d)
        [u].
    names : tuple of str, length d
        The variable names.
    """
    p = pathlib.Path(path)
    header, rows = _read_rows(p)
    if time_column is None:
        time_column = next((c for c in ('t', 'time') if c in header), header[0])
    if time_column not in header:
        raise CliError(f"'{p}': no time column '{time_column}'; the columns are {header}")
    names = [c for c in header if c != time_column] if variables is None else list(variables)
    missing = [v for v in names if v not in header]
    if missing:
        raise CliError(f"'{p}': no column(s) {missing}; the columns are {header}")
    if not names:
        raise CliError(f"'{p}': no variable columns besides the time column '{time_column}'")
    table = _table(p, header, rows)
    return (table[:, header.index(time_column)],
            table[:, [header.index(v) for v in names]], tuple(names))


def read_conditions_csv(path: str) -> tuple[FloatArray, tuple[str, ...]]:
    """Read conditions: a header of condition names, one row per demonstration.

    Parameters
    ----------
    path : str
        CSV file.

    Returns
    -------
    conditions : ndarray, shape (n, q)
        One row per demonstration, in the order the demonstrations are given.
    names : tuple of str, length q
        The condition names.
    """
    p = pathlib.Path(path)
    header, rows = _read_rows(p)
    return _table(p, header, rows), tuple(header)


# -- fit ------------------------------------------------------------------------------------

def _harmonics(text: str) -> Any:
    if text == 'auto':
        return text
    try:
        return int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer or 'auto', got {text!r}") from None


def _run_fit(args: argparse.Namespace) -> int:
    wanted = None if args.variables is None else _split(args.variables)
    demos = []
    names: tuple[str, ...] | None = None
    for path in args.demos:
        t, y, these = read_demonstration_csv(path, args.time_column, wanted)
        if names is not None and these != names:
            raise CliError(f"'{path}': variables {these} differ from {names} of "
                           f"'{args.demos[0]}'")
        names = these
        demos.append((t, y))
    conditions = None
    condition_names = None
    if args.conditions is not None:
        conditions, condition_names = read_conditions_csv(args.conditions)
        if conditions.shape[0] != len(demos):
            raise CliError(f"'{args.conditions}': {conditions.shape[0]} rows of conditions for "
                           f'{len(demos)} demonstration files')
    model = PhaseModel(n_harmonics=args.n_harmonics, n_samples=args.samples, ridge=args.ridge,
                       variable_names=names, condition_names=condition_names,
                       duration_regression=args.duration_regression, name=args.phase,
                       tolerance=args.tolerance).fit(demos, conditions)
    task = TaskModel([model], name=args.task,
                     source='csv: ' + ', '.join(pathlib.Path(p).name for p in args.demos))
    task.save(args.output, include_training=not args.no_training,
              include_uncertainty=args.no_training)
    print(f"fitted phase '{model.name}': {model.training.n} demonstrations, N = "
          f'{model.n_harmonics}, variables {model.variable_names}, conditions '
          f'{model.condition_names}, ridge {model.ridge_strength:.3g} -> {args.output}')
    return 0


def _register_fit(subparsers: Any) -> None:
    p = subparsers.add_parser(
        'fit', help='fit a one-phase model from CSV demonstrations',
        description='Fit a phase model from demonstrations in CSV files (one file per '
        'demonstration: a header, a time column [s] and one column per variable) and write '
        'a model file (JSON).')
    p.add_argument('demos', nargs='+', metavar='DEMO.csv', help='one CSV file per demonstration')
    p.add_argument('-o', '--output', required=True, metavar='MODEL.json',
                   help='model file to write')
    p.add_argument('--conditions', metavar='COND.csv',
                   help='conditions: a header of condition names and one row per demonstration '
                   '(in the order of the files); default: the start and end positions, named '
                   'start.<var> and end.<var>')
    p.add_argument('--phase', default='phase', help="phase name (default 'phase')")
    p.add_argument('--task', default='task', help="task name (default 'task')")
    p.add_argument('--time-column', help="time column (default 't' or 'time', else the first)")
    p.add_argument('--variables', help='comma-separated variable columns (default all others)')
    p.add_argument('--n-harmonics', type=_harmonics, default=10,
                   help="number N of sine terms, or 'auto' (default 10)")
    p.add_argument('--tolerance', type=float, default=1e-3,
                   help='RMS reconstruction tolerance for --n-harmonics auto (default 1e-3)')
    p.add_argument('--samples', type=int, default=200,
                   help='points M of the normalised time grid (default 200)')
    p.add_argument('--ridge', type=ridge_argument, default='auto',
                   help="ridge: 'auto' (default: empirical Bayes, never worse than 0 on the "
                   "bundled recording, see bench/bench_uncertainty.py), 0 (the paper's "
                   'pseudo-inverse), a strength, or a method: ' + ', '.join(RIDGE_METHODS))
    p.add_argument('--duration-regression', action='store_true',
                   help='also regress the duration on the conditions')
    p.add_argument('--no-training', action='store_true',
                   help='do not store the training coefficients (smaller file; no statistics '
                   'in inspect)')
    p.set_defaults(func=_run_fit)


# -- generate -------------------------------------------------------------------------------

def _split(text: str) -> list[str]:
    return [s.strip() for s in text.split(',') if s.strip()]


def _assignments(items: Sequence[str], what: str) -> dict[str, float]:
    out = {}
    for item in items:
        name, sep, value = item.partition('=')
        if not sep or not name.strip():
            raise CliError(f'{what}: expected NAME=VALUE, got {item!r}')
        try:
            out[name.strip()] = float(value)
        except ValueError:
            raise CliError(f'{what}: {value!r} is not a number in {item!r}') from None
    return out


def _load_phase(path: str, phase: str | None) -> tuple[TaskModel, PhaseModel]:
    task = TaskModel.load(path)
    if not len(task):
        raise CliError(f"model file '{path}' has no phases")
    if phase is None:
        if len(task) > 1:
            raise CliError(f"model file '{path}' has phases {task.phase_names}: choose one "
                           'with --phase')
        return task, task[task.phase_names[0]]
    return task, task[phase]


def _conditions_row(model: PhaseModel, args: argparse.Namespace) -> FloatArray:
    names = model.condition_names
    if args.conditions is not None:
        try:
            row = np.array([float(v) for v in _split(args.conditions)])
        except ValueError:
            raise CliError(f'--conditions: {args.conditions!r} is not a comma-separated list of '
                           'numbers') from None
        if row.shape[0] != len(names):
            raise CliError(f'--conditions: {row.shape[0]} values, the model needs {len(names)} '
                           f'({", ".join(names)})')
    else:
        row = np.array(model.training.conditions_mean, dtype=float)
    for name, value in _assignments(args.condition, '--condition').items():
        if name not in names:
            raise CliError(f"--condition: unknown condition '{name}'; the model has {names}")
        row[names.index(name)] = value
    return row


def _trajectory_json(phase: str, model: PhaseModel, traj: Trajectory,
                     constraint: dict[str, Any] | None) -> str:
    doc = {
        'phase': phase,
        'variable_names': list(traj.variable_names),
        'condition_names': list(model.condition_names),
        'conditions': traj.conditions.tolist(),
        'duration': traj.duration,
        'time': traj.time.tolist(),
        'positions': traj.positions.tolist(),
        'velocities': traj.velocities.tolist(),
        'accelerations': traj.accelerations.tolist(),
        'coefficients': traj.coefficients.tolist(),
        'constraint': constraint,
    }
    return json.dumps(doc, allow_nan=False)


def _write_csv(out: TextIO, traj: Trajectory) -> None:
    names = traj.variable_names
    writer = csv.writer(out, lineterminator='\n')
    writer.writerow(['t', *names, *('v_' + v for v in names), *('a_' + v for v in names)])
    for k in range(len(traj)):
        writer.writerow([repr(float(x)) for x in (
            traj.time[k], *traj.positions[k], *traj.velocities[k], *traj.accelerations[k])])


def _run_generate(args: argparse.Namespace) -> int:
    _, model = _load_phase(args.model, args.phase)
    row = _conditions_row(model, args)
    duration = args.duration
    coefficients = None
    constraint = None
    final_velocity = _assignments(args.final_velocity, '--final-velocity')
    if final_velocity:
        free = None if args.free is None else _split(args.free)
        result = model.constrain_final_velocity(row, duration, final_velocity, free=free,
                                                relaxed=args.relaxed)
        row, coefficients = result.conditions, result.coefficients
        constraint = {'final_velocity': final_velocity, 'free': free, 'relaxed': args.relaxed,
                      'residual': result.residual.tolist(), 'satisfied': result.satisfied}
        if not result.satisfied:
            print(f'motion-model generate: warning: final velocity not met, residual '
                  f'{result.residual.tolist()} [u/s]', file=sys.stderr)
    elif args.free is not None or args.relaxed:
        raise CliError('--free and --relaxed need --final-velocity')
    traj = model.generate(row, duration, rate_hz=args.rate, coefficients=coefficients)
    fmt = args.format
    if fmt is None:
        fmt = 'json' if args.output is not None and args.output.endswith('.json') else 'csv'
    if args.output is None:
        _emit(sys.stdout, fmt, model, traj, constraint)
    else:
        try:
            with open(args.output, 'w', encoding='utf-8', newline='') as out:
                _emit(out, fmt, model, traj, constraint)
        except OSError as exc:
            raise CliError(f"cannot write '{args.output}': {exc}") from None
    return 0


def _emit(out: TextIO, fmt: str, model: PhaseModel, traj: Trajectory,
          constraint: dict[str, Any] | None) -> None:
    if fmt == 'json':
        out.write(_trajectory_json(model.name, model, traj, constraint) + '\n')
    else:
        _write_csv(out, traj)


def _register_generate(subparsers: Any) -> None:
    p = subparsers.add_parser(
        'generate', help='generate a trajectory from a model file',
        description='Generate positions, velocities and accelerations of one phase for given '
        'conditions, optionally with a final-velocity constraint; print them (CSV) or write '
        'them (CSV or JSON).')
    p.add_argument('model', metavar='MODEL.json', help='model file')
    p.add_argument('--phase', help='phase to generate (needed when the model has several)')
    p.add_argument('--conditions', metavar='V1,V2,...',
                   help="all condition values in the model's order (default: the training mean)")
    p.add_argument('--condition', action='append', default=[], metavar='NAME=VALUE',
                   help='set one condition (repeatable; applied after --conditions)')
    p.add_argument('--duration', type=float,
                   help="duration [s] (default: the model's regressed or mean duration)")
    p.add_argument('--rate', type=float, default=200.0, help='sample rate [Hz] (default 200)')
    p.add_argument('--final-velocity', action='append', default=[], metavar='VAR=VALUE',
                   help='required final velocity of a variable [u/s] (repeatable)')
    p.add_argument('--free', metavar='NAME,...',
                   help='conditions the constraint may change (default: all but start.*)')
    p.add_argument('--relaxed', action='store_true',
                   help='minimum-norm change of the coefficients instead of staying on the '
                   'regression hyperplane')
    p.add_argument('--format', choices=('csv', 'json'),
                   help='output format (default csv; json if --output ends in .json)')
    p.add_argument('-o', '--output', help='file to write (default: standard output)')
    p.set_defaults(func=_run_generate)


# -- inspect --------------------------------------------------------------------------------

def _summary(task: TaskModel, phases: Sequence[str]) -> str:
    lines = [f"task '{task.name}': {len(task)} phase(s) {task.phase_names}; source "
             f'{task.source or "-"}; created {task.created}; package {task.package_version}']
    for name in phases:
        m = task[name]
        tr = m.training
        ridge = m.ridge if isinstance(m.ridge, str) else f'{m.ridge:g}'
        lines.append(
            f"phase '{name}': n = {tr.n} demonstrations, N = {m.n_harmonics}, M = "
            f'{m.n_samples}, ridge {ridge} (strength {m.ridge_strength:.3g}), duration '
            f'{"regressed" if m.duration_coefficients is not None else "mean"}; durations '
            f'{tr.durations_min:.3f} / {tr.durations_mean:.3f} / {tr.durations_max:.3f} s '
            '(min / mean / max)')
        lines.append(f'  variables {m.variable_names}')
        for k, c in enumerate(m.condition_names):
            lines.append(f'  condition {c}: mean {tr.conditions_mean[k]:.4g}, range '
                         f'[{tr.conditions_min[k]:.4g}, {tr.conditions_max[k]:.4g}]')
    return '\n'.join(lines)


def _run_inspect(args: argparse.Namespace) -> int:
    task = TaskModel.load(args.model)
    phases = task.phase_names if args.phase is None else (task[args.phase].name,)
    print(_summary(task, phases))
    if args.summary:
        return 0
    # Imported here: statsmodels, under the statistics, takes longer to import than the rest of
    # the command together (1.9 s against 2.3 s for the core, on a busy 2-core EPYC).
    from motion_model.core import statistics

    reports = []
    for name in phases:
        m = task[name]
        coefficients = m.training.coefficients
        if coefficients is None:
            print(f"phase '{name}': the file has no training coefficients (saved without "
                  'them): no statistics report')
            continue
        reports.append(statistics.phase_statistics(
            coefficients, m.training.conditions, variable_names=m.variable_names,
            condition_names=m.condition_names, phase=name, n_samples=m.n_samples))
    if reports:
        print()
        print(statistics.format_report(reports, detail=args.detail))
    return 0


def _register_inspect(subparsers: Any) -> None:
    p = subparsers.add_parser(
        'inspect', help="print a model's summary and statistics report",
        description="Print a model file's summary and, per phase, the statistics of the "
        'paper (section III-C): OLS table, R^2, F-test, Lilliefors test, jackknife, '
        'leave-one-out error.')
    p.add_argument('model', metavar='MODEL.json', help='model file')
    p.add_argument('--phase', help='only this phase')
    p.add_argument('--summary', action='store_true', help='only the summary, no statistics')
    p.add_argument('--detail', action='store_true',
                   help='the full OLS table of every coefficient')
    p.set_defaults(func=_run_inspect)


# -- the command ----------------------------------------------------------------------------

#: The subcommands, in the order ``--help`` lists them.
SUBCOMMANDS: list[tuple[str, Register]] = [
    ('fit', _register_fit),
    ('generate', _register_generate),
    ('inspect', _register_inspect),
    ('train', train.register_cli),
    ('learn-segmentation', learn_segmentation.register_cli),
    ('retarget', retarget.register_cli),
    ('calibrate', calibrate.register_cli),
    ('demo', demo.COMMAND.register),
    ('soak', soak.COMMAND.register),
    ('record', record_runs.register_cli),
]


def build_parser() -> argparse.ArgumentParser:
    """Build the argument parser with every subcommand of :data:`SUBCOMMANDS`.

    Returns
    -------
    argparse.ArgumentParser
    """
    parser = argparse.ArgumentParser(
        prog='motion-model',
        description='Learn a human movement from demonstrations (harmonic phase models) and '
        'generate trajectories from the model.')
    parser.add_argument('--version', action='version', version=f'%(prog)s {__version__}')
    subparsers = parser.add_subparsers(dest='command', metavar='COMMAND')
    subparsers.required = True
    for _, register in SUBCOMMANDS:
        register(subparsers)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; return the exit status (0 ok, 1 user error, 2 usage error).

    Parameters
    ----------
    argv : sequence of str, optional
        Arguments without the program name (default ``sys.argv[1:]``).

    Returns
    -------
    int
        The exit status.
    """
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args))
    except KeyboardInterrupt:
        return 130
    except USER_ERRORS as exc:
        print(f'motion-model {args.command}: error: {exc}', file=sys.stderr)
        return 1
