#!/usr/bin/env python3
"""Run ``.ci/run`` in this checkout and write the record docs/testing.md quotes its times from.

::

    git clone REPO ci && cd ci && python3 scripts/record_ci.py docs/results/ci.json

In a clean clone, as CI has it (the clone beside ``../shared/vendor``), so that the time
includes the whole set-up: the virtual environments, the wheels, the colcon builds. The
system's ``python3`` runs ``.ci/run``; the record is then written by the virtual environment's
Python that ``.ci/run`` made (its numpy is the one the tests ran with). The figures are the
wall times ``.ci/run`` prints for Kilted and in all (Jazzy: the difference), each
distribution's set-up (its time less its tests'), and pytest's counts and times; the log's last
lines go into the record. A failed run is recorded as failed, and the script exits 1.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import re
import subprocess
import sys
import tempfile
from typing import Any, Sequence

ROOT = pathlib.Path(__file__).resolve().parents[1]
VENV_PYTHON = ROOT / '.venv' / 'bin' / 'python'

#: What a CI run's time depends on: the code, its tests, its set-up (not the pages).
MEASURES = ('.ci', 'Makefile', 'pytest.ini', 'requirements.txt', 'requirements-jazzy.txt',
            'scripts', 'motion_model', 'motion_model_interfaces')
_STARTED = re.compile(r'^=== ROS 2 (\w+)$')
_ENDED = re.compile(r'^=== ROS 2 (\w+): (\d+) s$')
_TOTAL = re.compile(r'^=== both distributions: (\d+) s$')
# pytest's last line: "2057 passed, 5 warnings in 1065.12s (0:17:45)", within "=" without -q.
_SUMMARY = re.compile(r'^=*\s*(\d+ (?:passed|failed|errors?)\b.*?) in ([\d.]+)s'
                      r'(?: \([\d:]+\))?\s*=*$')
_COUNT = re.compile(r'(\d+) (passed|failed|errors?|skipped|xfailed|xpassed)')


def _minutes(seconds: float) -> str:
    return f'{seconds / 60.0:.1f} min'


def parse(lines: Sequence[str]) -> dict[str, Any]:
    """Return the times and counts of a ``.ci/run`` log: per distribution, in order, and in all.

    ``.ci/run`` prints a line as each distribution starts, Kilted's time as it ends and the
    total at the end: Jazzy's time is the total less Kilted's.
    """
    distributions: list[dict[str, Any]] = []
    total = None
    for line in lines:
        line = line.strip()
        if (match := _STARTED.match(line)) is not None:
            distributions.append({'name': match.group(1), 'wall_s': None})
        elif (match := _ENDED.match(line)) is not None and distributions:
            distributions[-1]['wall_s'] = int(match.group(2))
        elif (match := _TOTAL.match(line)) is not None:
            total = int(match.group(1))
        elif (match := _SUMMARY.match(line)) is not None and distributions:
            counts = {kind.rstrip('s') if kind.startswith('error') else kind: int(n)
                      for n, kind in _COUNT.findall(match.group(1))}
            distributions[-1].update(counts=counts, tests_s=float(match.group(2)))
    if total is not None and distributions and distributions[-1]['wall_s'] is None:
        distributions[-1]['wall_s'] = total - sum(d['wall_s'] or 0 for d in distributions)
    return {'distributions': distributions, 'total_s': total}


def figures(parsed: dict[str, Any], returncode: int) -> dict[str, str]:
    """Return the quoted figures of a parsed log."""
    quoted = {'result': 'green' if returncode == 0 else f'failed (exit {returncode})'}
    if parsed['total_s'] is not None:
        quoted['total'] = _minutes(parsed['total_s'])
    for entry in parsed['distributions']:
        key = entry['name'].lower()
        counts = entry.get('counts', {})
        if 'tests_s' in entry:
            quoted[f'{key}-tests'] = str(counts.get('passed', 0))
            quoted[f'{key}-test-time'] = _minutes(entry['tests_s'])
            failed = counts.get('failed', 0) + counts.get('error', 0)
            quoted[f'{key}-failed'] = str(failed)
        if entry.get('wall_s') is not None:
            quoted[key] = _minutes(entry['wall_s'])
            if 'tests_s' in entry:
                quoted[f'{key}-setup'] = _minutes(entry['wall_s'] - entry['tests_s'])
    return quoted


def _record(record: pathlib.Path, log: pathlib.Path, commit: str, returncode: int) -> int:
    """Write the record of the run whose output is ``log`` (in the virtual environment)."""
    sys.path.insert(0, str(ROOT / 'motion_model'))
    from motion_model.testing import records

    lines = log.read_text(encoding='utf-8', errors='replace').splitlines()
    parsed = parse(lines)
    quoted = figures(parsed, returncode)
    data = {**parsed, 'returncode': returncode,
            'output_tail': records.without_paths(lines[-40:])}
    records.write(record, ROOT, f'python3 scripts/record_ci.py {record}', MEASURES, quoted,
                  data, {'commit': commit, 'dirty': False})
    for key, text in quoted.items():
        print(f'{key}: {text}')
    return 0 if returncode == 0 else 1


def main(argv: Sequence[str] | None = None) -> int:
    """Run .ci/run, then write the record with the environment it made; exit 1 on a failure."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('record', type=pathlib.Path, help='the record to write')
    # The second step, in the virtual environment: the log, the commit and the exit code.
    parser.add_argument('--written-from', nargs=3, metavar=('LOG', 'COMMIT', 'EXIT'),
                        help=argparse.SUPPRESS)
    args = parser.parse_args(argv)
    if args.written_from:
        log, commit, code = args.written_from
        return _record(args.record, pathlib.Path(log), commit, int(code))
    git = ['git', '-C', str(ROOT)]
    if subprocess.run([*git, 'status', '--porcelain'], capture_output=True, text=True,
                      check=True).stdout.strip():
        parser.error('the checkout has changes: a CI record is of a clean clone')
    commit = subprocess.run([*git, 'rev-parse', 'HEAD'], capture_output=True, text=True,
                            check=True).stdout.strip()
    with tempfile.TemporaryDirectory(prefix='ci-record-') as work:
        log = pathlib.Path(work) / 'ci.log'
        with log.open('w', encoding='utf-8') as sink, subprocess.Popen(
                [str(ROOT / '.ci' / 'run')], cwd=ROOT, stdout=subprocess.PIPE,
                stderr=subprocess.STDOUT, text=True) as run:
            assert run.stdout is not None
            for line in run.stdout:
                sys.stdout.write(line)
                sink.write(line)
        if not VENV_PYTHON.exists():
            print(f'record_ci: .ci/run made no {VENV_PYTHON.relative_to(ROOT)}: no record',
                  file=sys.stderr)
            return 1
        return subprocess.run([str(VENV_PYTHON), __file__, str(args.record), '--written-from',
                               str(log), commit, str(run.returncode)], cwd=os.getcwd()).returncode


if __name__ == '__main__':
    sys.exit(main())
