"""Run every benchmark module ``bench/bench_*.py`` and print one table (``make bench``).

Each module exposes ``run()`` returning rows ``(group, name, value, unit, target[, note])``
(see ``benchlib.Row``).  The table is followed by the machine it ran on; the same figures are
written as JSON to ``bench/results.json`` (or ``--json PATH``), and, on a full run (no
``-k``), as Markdown into the results section of ``docs/benchmarks.md`` (or ``--docs PATH``),
between its two ``RESULTS_BEGIN`` / ``RESULTS_END`` marker lines (the rest of that page is
hand-written and left alone), and as the record ``docs/results/bench.json`` (stamped with the
commit, the machine and the load: :mod:`motion_model.testing.records`), which the README and
docs/ quote the figures from (``--record PATH``: that record instead, also of a run with
``-k``).  Exit status: 1 if a module failed (or, with ``--strict``, if a
target was missed), else 0.
"""

import argparse
import datetime
import importlib.util
import json
import pathlib
import re
import sys
import time
import traceback
from typing import Any

HERE = pathlib.Path(__file__).resolve().parent
DOCS_PAGE = HERE.parent / 'docs' / 'benchmarks.md'
# The lines that enclose the generated part of docs/benchmarks.md.
RESULTS_BEGIN = '<!-- results: written by bench/run_all.py (make bench); do not edit -->'
RESULTS_END = '<!-- end of results -->'
# The benchmark modules import their shared helpers as a top-level module.
sys.path.insert(0, str(HERE))

from benchlib import Row, target_met  # noqa: E402
from motion_model.testing import records  # noqa: E402

#: The record the README and docs/ quote the bench's figures from (a full run writes it).
RECORD = HERE.parent / 'docs' / 'results' / 'bench.json'
#: What the bench measures: a commit to these makes the record stale (``make docs`` warns).
MEASURES = ('motion_model/motion_model', 'bench')


def figure_key(row: Row) -> str:
    """Return the key a page quotes a row's figure by: its group and name, slugged."""
    return re.sub(r'[^a-z0-9]+', '-', f'{row.group} {row.name}'.lower()).strip('-')


def figure_text(row: Row) -> str:
    """Return a row's figure as a page quotes it: the value as the table shows it, its unit."""
    unit = '' if row.unit in ('', '-') else row.unit
    return f'{_value(row.value)} {unit}'.rstrip()


def discover(pattern: str | None) -> list[pathlib.Path]:
    """Return the benchmark modules, in name order, optionally those whose name has pattern."""
    paths = sorted(HERE.glob('bench_*.py'))
    return [p for p in paths if pattern is None or pattern in p.stem]


def run_module(path: pathlib.Path) -> tuple[list[Row], float]:
    """Import one benchmark module by path, call its ``run()`` and normalise the rows."""
    spec = importlib.util.spec_from_file_location(path.stem, path)
    if spec is None or spec.loader is None:
        raise ImportError(f'cannot load {path.name}')
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    if not callable(getattr(module, 'run', None)):
        raise AttributeError(f'{path.name} has no run() function')
    start = time.perf_counter()
    # A figure may come as a numpy scalar: a plain float keeps the verdicts plain bools
    # (``is False`` below, JSON).
    rows = [Row(*row)._replace(value=float(row[2])) for row in module.run()]
    return rows, time.perf_counter() - start


def _value(value: float) -> str:
    return f'{value:.4g}'


def table(rows: list[Row]) -> str:
    """Format rows as the aligned table ``group | benchmark | median | unit | target | ok``."""
    header = ('group', 'benchmark', 'median', 'unit', 'target', 'ok', 'note')
    cells = []
    for row in rows:
        met = target_met(row.value, row.target)
        cells.append((row.group, row.name, _value(row.value), row.unit, row.target or '',
                      '' if met is None else ('yes' if met else 'NO'), row.note))
    widths = [max(len(header[k]), *(len(c[k]) for c in cells)) if cells else len(header[k])
              for k in range(len(header))]

    def line(values: tuple[str, ...]) -> str:
        return ' | '.join(v.rjust(w) if k == 2 else v.ljust(w)
                          for k, (v, w) in enumerate(zip(values, widths))).rstrip()
    out = [line(header), '-+-'.join('-' * w for w in widths)]
    out += [line(c) for c in cells]
    return '\n'.join(out)


def markdown(rows: list[Row], info: dict[str, Any], created: str,
             timings: dict[str, float], failures: list[str]) -> str:
    """Return the results section of docs/benchmarks.md: one table per group, then the run."""
    def cell(text: str) -> str:
        return text.replace('|', '\\|')

    out = [f"Measured with `make bench` on {created[:10]}: {info['cpu']}, {info['cores']} "
           f"cores, {info['system']}, Python {info['python']}, numpy {info['numpy']}.", '']
    for group in dict.fromkeys(row.group for row in rows):
        out += [f'### {group}', '', '| benchmark | median | unit | target | met | note |',
                '|---|---:|---|---|---|---|']
        for row in (r for r in rows if r.group == group):
            met = target_met(row.value, row.target)
            out.append(f'| {cell(row.name)} | {_value(row.value)} | {row.unit} | '
                       f'{cell(row.target or "")} | '
                       f'{"" if met is None else ("yes" if met else "NO")} | {cell(row.note)} |')
        out.append('')
    out.append('Module run times: ' + ', '.join(f'{name} {seconds:.1f} s'
                                                for name, seconds in timings.items()) + '.')
    missed = [f'{r.group}/{r.name}' for r in rows if target_met(r.value, r.target) is False]
    out.append(f'Targets missed: {", ".join(missed)}.' if missed else 'Every target met.')
    if failures:
        out.append(f'FAILED modules (no figures): {", ".join(failures)}.')
    return '\n'.join(out)


def write_docs(page: pathlib.Path, results: str) -> None:
    """Replace the results section of ``page`` (between the marker lines) with ``results``."""
    text = page.read_text(encoding='utf-8')
    begin, end = text.find(RESULTS_BEGIN), text.find(RESULTS_END)
    if begin < 0 or end < begin:
        raise SystemExit(f'{page}: no results section (the lines {RESULTS_BEGIN!r} and '
                         f'{RESULTS_END!r}) to write the figures into')
    head, tail = text[:begin + len(RESULTS_BEGIN)], text[end:]
    page.write_text(f'{head}\n{results}\n{tail}', encoding='utf-8')


def main(argv: list[str] | None = None) -> int:
    """Discover, run, print and save; see the module docstring."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('-k', dest='pattern', help='run only modules whose name contains this')
    parser.add_argument('--json', type=pathlib.Path, default=HERE / 'results.json',
                        help='where to write the figures (default bench/results.json)')
    parser.add_argument('--docs', type=pathlib.Path,
                        help='page whose results section to rewrite (default: '
                             'docs/benchmarks.md on a full run, none with -k)')
    parser.add_argument('--record', type=pathlib.Path,
                        help='the record to write (default: docs/results/bench.json on a full '
                             'run; with -k, none unless this names one)')
    parser.add_argument('--strict', action='store_true',
                        help='exit with status 1 when a target is missed')
    args = parser.parse_args(argv)

    started = records.stamp(HERE.parent, MEASURES)
    rows: list[Row] = []
    failures: list[str] = []
    timings: dict[str, float] = {}
    paths = discover(args.pattern)
    if not paths:
        print(f'no benchmark module bench/bench_*.py matches {args.pattern!r}', file=sys.stderr)
        return 1
    for path in paths:
        print(f'running {path.name} ...', file=sys.stderr, flush=True)
        try:
            module_rows, seconds = run_module(path)
        except Exception:  # a broken module must not hide the others' figures
            failures.append(path.name)
            traceback.print_exc()
            continue
        rows += module_rows
        timings[path.stem] = seconds
    info = records.machine()
    print(table(rows))
    print()
    print(f"machine: {info['cpu']}, {info['cores']} cores, {info['system']}, Python "
          f"{info['python']}, numpy {info['numpy']}")
    print('module run times: ' + ', '.join(f'{name} {seconds:.1f} s'
                                           for name, seconds in timings.items()))
    missed = [f'{r.group}/{r.name}' for r in rows if target_met(r.value, r.target) is False]
    if missed:
        print(f'targets missed: {", ".join(missed)}')
    if failures:
        print(f'FAILED modules: {", ".join(failures)}')
    created = datetime.datetime.now(datetime.timezone.utc).isoformat(timespec='seconds')
    document = {
        'created': created,
        'machine': info,
        'module_seconds': timings,
        'failed_modules': failures,
        'rows': [dict(row._asdict(), ok=target_met(row.value, row.target)) for row in rows],
    }
    args.json.write_text(json.dumps(document, indent=1) + '\n', encoding='utf-8')
    # A partial run (-k) must not replace the page's full table with a part of it.
    page = args.docs or (DOCS_PAGE if args.pattern is None else None)
    if page is not None:
        write_docs(page, markdown(rows, info, created, timings, failures))
        print(f'wrote the figures into {page}', file=sys.stderr)
    record = args.record or (RECORD if args.pattern is None else None)
    if record is not None and not failures:
        keys = [figure_key(row) for row in rows]
        twice = sorted({key for key in keys if keys.count(key) > 1})
        if twice:
            raise SystemExit(f'bench rows with the same figure key: {", ".join(twice)}')
        command = ('make bench' if args.pattern is None and args.record is None else
                   'python bench/run_all.py'
                   + (f' -k {args.pattern}' if args.pattern is not None else '')
                   + f' --record {args.record}')
        records.write(record, HERE.parent, command, MEASURES,
                      {figure_key(row): figure_text(row) for row in rows}, document, started)
        print(f'wrote the record {args.record or RECORD.relative_to(HERE.parent)}',
              file=sys.stderr)
    if failures or (args.strict and missed):
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
