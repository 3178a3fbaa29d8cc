"""``motion-model record``: run the demo several times and write the record of its figures.

::

    motion-model record docs/results/demo_planar.json --runs 3 --hogs 4
    motion-model record docs/results/demo_panda.json --runs 3 --demo '--robot panda'
    motion-model record docs/results/demo_planar_beside_tests.json --runs 3 \
        --beside 'make -C ../other test & make -C ../other demo; wait'
    motion-model record docs/results/reaching_panda.json --runs 2 --demo '--task
        motion_model/config/reaching_task.yaml --bag data/reaching_demonstrations --robot panda'

Each run is ``motion-model demo OPTIONS --out TMP/run<k> --no-pictures`` in a process of its own,
started from the checkout (``--root``, default the working directory); ``--hogs N`` runs N
CPU-bound processes (``python3 -c 'while True: pass'``) beside every run, the load a quoted
figure must hold under; ``--beside "COMMAND"`` runs a shell command (from ``--root``) beside all
the runs, started before the first and stopped, with everything it started, after the last: a
second demo and a test suite, the competition a shared machine has (DDS traffic, many
processes), not only CPU. The runs' ``demo_summary.json`` files are the record's data, and its
figures the spread over the runs, as the README quotes them (:func:`figures`; a reaching
task's runs have figures of their own, :func:`reaching_figures`). A run that fails is recorded
as failed, never left out.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import re
import shlex
import signal
import subprocess
import sys
import tempfile
from typing import Any, Sequence

from motion_model.testing import records

__all__ = ['figures', 'reaching_figures', 'register_cli', 'run', 'said', 'shown']

#: Lines of each run's output kept in the record (its last: targets, CPU, the summary).
OUTPUT_TAIL = 12
#: An absolute path in a line of output (after a space, '=', '(' or at the start).
_ABSOLUTE_PATH = re.compile(r'(?:^|[\s=(:])/[\w.-]+/')

#: What a demo's figures depend on: a commit to these makes a record of runs stale.
MEASURES = ('motion_model/motion_model', 'motion_model/config', 'motion_model/urdf',
            'data')
#: The reaching figures read from a summary's groups (:func:`reaching_figures`): key ->
#: (group, field, scale to the unit, digits, unit).
REACHING_FIGURES: dict[str, tuple[str, str, float, int, str]] = {
    'end-error': ('end_error', 'median', 1e3, 1, 'mm'),
    'end-error-max': ('end_error', 'max', 1e3, 1, 'mm'),
    'reach-end-error': ('reach_end', 'error_median', 1e3, 1, 'mm'),
    'reach-end-error-max': ('reach_end', 'error_max', 1e3, 1, 'mm'),
    'reach-end-speed': ('reach_end', 'speed_median', 1.0, 2, 'm/s'),
    'reach-end-speed-max': ('reach_end', 'speed_max', 1.0, 2, 'm/s'),
    'peak-speed': ('peak_speed', 'median', 1.0, 2, 'm/s'),
    'peak-speed-demonstrated': ('peak_speed', 'demonstrated', 1.0, 2, 'm/s'),
    'peak-speed-ratio': ('peak_speed', 'ratio', 1.0, 2, ''),
    'jump-latency': ('jump_latency', 'simulated_median', 1e3, 0, 'ms'),
    'jump-latency-max': ('jump_latency', 'simulated_max', 1e3, 0, 'ms'),
    'replan-time': ('jump_latency', 'wall_median', 1e3, 1, 'ms'),
    'replan-time-max': ('jump_latency', 'wall_max', 1e3, 1, 'ms'),
    'person-rmse': ('person', 'rmse_median', 1e3, 1, 'mm'),
    'person-rmse-max': ('person', 'rmse_max', 1e3, 1, 'mm'),
    'speed-correlation': ('person', 'correlation_median', 1.0, 2, ''),
    'speed-correlation-min': ('person', 'correlation_min', 1.0, 2, ''),
}


def figures(runs: Sequence[dict[str, Any]]) -> dict[str, str]:
    """Return the quoted figures of some demo runs: their spread, as a page writes it.

    ``runs`` are the runs' ``demo_summary.json`` documents (a failed run: ``{'failed': why}``),
    juggling or reaching ones (their ``task``; a summary without one is a juggling run's, as
    the demo wrote them before it had reaching summaries); runs of both tasks in one record
    are refused. The reaching figures: :func:`reaching_figures`.

    Raises
    ------
    motion_model.testing.records.RecordError
        When the runs are of different tasks.
    """
    done = [r for r in runs if 'failed' not in r]
    out = {'runs': str(len(runs)), 'failed-runs': str(len(runs) - len(done))}
    if not done:
        return out
    tasks = sorted({r.get('task', 'juggling') for r in done})
    if len(tasks) > 1:
        raise records.RecordError(f'runs of {" and ".join(tasks)} in one record: a record '
                                  'quotes one task')
    if tasks == ['reaching']:
        return {**out, **reaching_figures(done)}
    out['catches'] = _count([r['catches'] for r in done], [r['cycles'] for r in done])
    if all(r['targets'] is not None for r in done):
        met = sorted({r['targets']['met'] for r in done})
        out['targets'] = (f'{met[0]}/3 met' + (' in each' if len(done) > 1 else '')
                          if len(met) == 1 else f'{met[0]}-{met[-1]}/3 met')
        out['release-error'] = records.span(
            [100.0 * r['targets']['release_error'] for r in done], 1, '%')
        out['shape-ratio'] = records.span([r['targets']['shape_ratio'] for r in done], 2)
    out['tracking-rms'] = records.span([1e3 * r['tracking_rms'] for r in done], 1, 'mm')
    out['shape'] = records.span([1e3 * r['shape_distance'] for r in done], 1, 'mm')
    out['refused-phases'] = records.span([r['refused_phases'] for r in done], 0)
    out['load'] = records.span([r['load_average'] for r in done], 1)
    out['run-time'] = records.span([r['run_time'] for r in done], 0, 's')
    if all(r['joint_speed'] for r in done):
        out['joint-speed-ratio'] = records.span([r['joint_speed']['ratio'] for r in done], 2)
    gaps = [r['longest_gaps'].get('ee') for r in done]
    if all(g is not None for g in gaps):
        out['ee-gap'] = records.span([1e3 * g for g in gaps], 0, 'ms')
    for node in ('juggling_world', 'arm_sim', 'trajectory_server'):
        seconds = [r['cpu_seconds'].get(node) for r in done]
        if all(s is not None for s in seconds):
            out[f'cpu-{node}'] = records.span(seconds, 1, 's')
            share = [100.0 * s / r['run_time'] for s, r in zip(seconds, done)]
            out[f'cpu-share-{node}'] = records.span(share, 0, '%')
    return out


def _count(values: Sequence[int], total: Sequence[int]) -> str:
    """Write counts out of totals over runs: ``20/20 in each``, or each run's."""
    each = [f'{v}/{t}' for v, t in zip(values, total)]
    if len(set(each)) == 1:
        return each[0] + (' in each' if len(each) > 1 else '')
    return ', '.join(each)


def reaching_figures(done: Sequence[dict[str, Any]]) -> dict[str, str]:
    """Return the quoted figures of reaching runs (none failed): their spread over the runs.

    The reaching demo runs in lockstep (simulated time): for one seed (``--demo '... --seed
    K'``, default 0) every run reaches the same targets, and what it measures in simulated
    time (the end errors, the speeds, the path against the person's, the jump's latency in
    simulated time) is the same in each run on one machine, so its spread over the runs is
    one value, and a spread there says the runs were not alike. What the wall clock measures
    (the replan's time, the run's time, the CPU seconds) and the load spread with the
    machine's other work. A run without jumps or without reaches free of a jump has none of
    their figures, and the record none of them unless every run has them.

    Keys: ``reaches`` (``20/20 in each``), ``jumps``, those of :data:`REACHING_FIGURES` (the
    end error at rest, at the hold's end, and at the reach phase's end with the hand's speed
    then; the peak speed of the reaches without a jump against the demonstrations'; the
    jump's latency in simulated time and the replan's time on the wall clock; the path and
    the speed profile against the person's correction: each a run's median, maximum or
    minimum, spread over the runs), ``refused-phases``, ``load``, ``run-time`` [s],
    ``cpu-lockstep`` [s] and ``cpu-share-lockstep`` [% of a core].
    """
    out = {'reaches': _count([r['reaches'] for r in done], [r['cycles'] for r in done]),
           'jumps': records.span([r['jumps'] for r in done], 0)}
    for key, (group, field, scale, digits, unit) in REACHING_FIGURES.items():
        values = [(r.get(group) or {}).get(field) for r in done]
        measured = [float(v) for v in values if v is not None]
        if len(measured) == len(values):
            out[key] = records.span([scale * v for v in measured], digits, unit)
    out['refused-phases'] = records.span([r['refused_phases'] for r in done], 0)
    out['load'] = records.span([r['load_average'] for r in done], 1)
    out['run-time'] = records.span([r['run_time'] for r in done], 0, 's')
    seconds = [r['cpu_seconds'].get('lockstep loop') for r in done]
    if all(s is not None for s in seconds):
        out['cpu-lockstep'] = records.span(seconds, 1, 's')
        out['cpu-share-lockstep'] = records.span(
            [100.0 * s / r['run_time'] for s, r in zip(seconds, done)], 0, '%')
    return out


def said(run: dict[str, Any]) -> str:
    """Return the line that tells how one run went, as ``record`` prints it after the run."""
    if 'failed' in run:
        return str(run['failed'])
    if run.get('task', 'juggling') == 'reaching':
        end = run.get('end_error') or {}
        error = end.get('median')
        return (f'{run["reaches"]}/{run["cycles"]} reaches, {run["jumps"]} jumps, end error '
                + ('not measured' if error is None else f'median {1e3 * error:.1f} mm')
                + f', load {run["load_average"]:.1f}')
    return (f'{run["catches"]}/{run["cycles"]} catches, tracking rms '
            f'{1e3 * run["tracking_rms"]:.1f} mm, load {run["load_average"]:.1f}')


def shown(lines: Sequence[str]) -> list[str]:
    """Return the output lines a record may keep: none that names a path of this machine.

    A committed record is read on other machines; the lines naming the logs' directory or the
    URDF's place in the virtual environment say nothing there.
    """
    return [line for line in lines if not _ABSOLUTE_PATH.search(line)]


def _one_run(root: pathlib.Path, demo_args: Sequence[str], out: pathlib.Path,
             hogs: int) -> dict[str, Any]:
    """Run the demo once beside ``hogs`` CPU-bound processes; return its summary."""
    out.mkdir(parents=True)
    spinners = [subprocess.Popen([sys.executable, '-c', 'while True: pass'])
                for _ in range(hogs)]
    try:
        command = [sys.executable, '-m', 'motion_model.cli', 'demo', *demo_args,
                   '--out', str(out), '--no-pictures']
        done = subprocess.run(command, cwd=root, capture_output=True, text=True)
    finally:
        for spinner in spinners:
            spinner.kill()
            spinner.wait()
    (out / 'demo_output.txt').write_text(done.stdout + done.stderr, encoding='utf-8')
    summary = out / 'demo_summary.json'
    if not summary.is_file():
        tail = (done.stderr or done.stdout).strip().splitlines()[-1:] or ['no output']
        return {'failed': f'exit {done.returncode}: {tail[0]}'}
    document = json.loads(summary.read_text(encoding='utf-8'))
    document['exit_code'] = done.returncode
    # What a newcomer sees at the end of a run (the README shows it): the summary lines.
    document['output_tail'] = shown(done.stdout.splitlines()[-OUTPUT_TAIL:])
    return document


def _start_beside(command: str, root: pathlib.Path,
                  output: pathlib.Path) -> subprocess.Popen[bytes] | None:
    """Start ``command`` in a shell of its own process group (None: no command)."""
    if not command:
        return None
    with output.open('wb') as sink:
        return subprocess.Popen(command, shell=True, cwd=root, stdout=sink,
                                stderr=subprocess.STDOUT, start_new_session=True)


def _children() -> dict[int, list[int]]:
    """Return each running process's children, from /proc."""
    children: dict[int, list[int]] = {}
    for entry in pathlib.Path('/proc').iterdir():
        if not entry.name.isdigit():
            continue
        try:
            parent = int((entry / 'stat').read_text().rsplit(')', 1)[1].split()[1])
        except (OSError, IndexError, ValueError):
            continue        # it ended meanwhile
        children.setdefault(parent, []).append(int(entry.name))
    return children


def _signal(pid: int, sig: int) -> None:
    try:
        os.kill(pid, sig)
    except ProcessLookupError:
        pass


def _stop(process: subprocess.Popen[bytes] | None) -> None:
    """Stop ``process`` and every process it started, however deep, at once.

    Not its process group alone: a ``make demo`` beside starts its nodes in sessions of their
    own, and they outlived the group's SIGKILL (and went on competing with the next, quiet,
    record). The tree is read from /proc while its parents live, each process stopped
    (SIGSTOP) as it is found so that none starts a child or is orphaned unseen, until a pass
    finds none new; then all of them get SIGKILL.
    """
    if process is None:
        return
    found: list[int] = []
    seen: set[int] = set()
    fresh = [process.pid]
    while fresh:
        for pid in fresh:
            _signal(pid, signal.SIGSTOP)
        found += fresh
        seen.update(fresh)
        children = _children()
        fresh = [child for pid in found for child in children.get(pid, ()) if child not in seen]
    for pid in found:
        _signal(pid, signal.SIGKILL)
    process.wait()


def run(args: argparse.Namespace) -> int:
    """Run the demo ``--runs`` times and write the record; see the module docstring."""
    root = pathlib.Path(args.root).resolve()
    demo_args = shlex.split(args.demo)
    if '--out' in demo_args:
        raise records.RecordError("--out is the record command's to choose: leave it out")
    runs = []
    started = records.stamp(root, MEASURES)
    beside_note = f', and {args.beside!r}' if args.beside else ''
    with tempfile.TemporaryDirectory(prefix='motion_model_record_') as tmp:
        beside = _start_beside(args.beside, root, pathlib.Path(tmp) / 'beside.txt')
        try:
            for k in range(args.runs):
                print(f'record: run {k + 1}/{args.runs}: motion-model demo '
                      f'{shlex.join(demo_args)} (beside {args.hogs} hogs{beside_note})',
                      flush=True)
                runs.append(_one_run(root, demo_args, pathlib.Path(tmp) / f'run{k}',
                                     args.hogs))
                if beside is not None:
                    runs[-1]['beside_running'] = beside.poll() is None
                print(f'record: run {k + 1}: {said(runs[-1])}', flush=True)
        finally:
            _stop(beside)
    command = (f'motion-model record {args.record} --runs {args.runs} --hogs {args.hogs} '
               f'--demo {shlex.quote(shlex.join(demo_args))}'
               + (f' --beside {shlex.quote(args.beside)}' if args.beside else ''))
    quoted = figures(runs)
    data: dict[str, Any] = {'hogs': args.hogs, 'demo_args': demo_args, 'runs': runs}
    if args.beside:
        data['beside'] = args.beside
    records.write(pathlib.Path(args.record), root, command, MEASURES, quoted, data, started)
    for key, text in quoted.items():
        print(f'  {key}: {text}')
    print(f'wrote {args.record}')
    return 0 if all('failed' not in r for r in runs) else 1


def register_cli(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``record`` subcommand (its ``func`` default runs :func:`run`)."""
    p = subparsers.add_parser(
        'record', help='run the demo several times and write the record of its figures',
        description=(__doc__ or '').split('\n\n')[0] + ': the record (JSON, stamped with the '
        'commit, the CPU and the load) that the README and docs/ quote the figures from.')
    p.add_argument('record', metavar='RECORD.json', help='the record to write')
    p.add_argument('--runs', type=int, default=3, help='demo runs (default 3)')
    p.add_argument('--hogs', type=int, default=0,
                   help='CPU-bound processes beside every run (default 0)')
    p.add_argument('--beside', default='', metavar='"COMMAND"',
                   help='a shell command run beside all the runs (from --root), stopped '
                   'after the last, e.g. a second demo and make test in another checkout')
    p.add_argument('--root', default=os.curdir,
                   help='the checkout whose code is measured (default: here)')
    p.add_argument('--demo', default='', metavar='"OPTIONS"',
                   help='the options of motion-model demo, in one argument (not --out)')
    p.set_defaults(func=run)
    return p
