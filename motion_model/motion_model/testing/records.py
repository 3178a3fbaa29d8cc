"""Results files: every figure the README and docs/ quote, as measured, stamped and checkable.

A *record* is a JSON file in ``docs/results/`` that a command wrote (``make bench``,
``motion-model record``), stamped with what it measured and where::

    {"format": "motion_model.record", "version": 1,
     "command": "python bench/run_all.py",
     "commit": "<the git commit measured>", "dirty": false,
     "date": "2026-12-23T21:40:00+00:00",
     "machine": {"cpu": "AMD EPYC", "cores": 2, ...},
     "load_average": [1.2, 1.0, 0.8],     # at the end of the measurement
     "measures": ["motion_model/motion_model/core", ...],
     "figures": {"lasa-rmse-auto": "2.545 mm", ...},
     "data": ...}                          # what the figures were made from

The stamp is quoted as the figures ``stamp-date``, ``stamp-cpu`` and ``stamp-load`` (the
1-minute load average as the measurement ended). A page quotes a figure as a link to its
record with the figure's key as the fragment,
``[2.545 mm](docs/results/bench.json#lasa-rmse-auto)``: a reader follows it to the record, and
:func:`quoted` finds every such link, so that a test can check that the text shown is the
record's (``test_records.py``). :func:`stale` counts the commits since the record to the code
it ``measures``: ``make docs`` warns about those records.
"""

from __future__ import annotations

import datetime
import json
import os
import pathlib
import platform
import re
import subprocess
from typing import Any, Callable, Iterator, Mapping, NamedTuple, Sequence

FORMAT = 'motion_model.record'
VERSION = 1
#: What a record must hold (``data`` is free-form).
FIELDS = ('format', 'version', 'command', 'commit', 'dirty', 'date', 'machine', 'load_average',
          'measures', 'figures')
#: A quoted figure: ``[text](<...>results/<file>.json#<key>)``.
_CODE = re.compile(r'`[^`]*`')
_QUOTE = re.compile(r'\[([^\]\[]+)\]\(((?:\.\./|docs/)?results/([\w.-]+\.json))#([\w.-]+)\)')


class RecordError(ValueError):
    """A record that cannot be read or written, or that lacks what a record must hold."""


class Quote(NamedTuple):
    """A figure quoted on a page: its text, the record file's name and the figure's key."""

    text: str
    record: str
    key: str
    line: int


def cpu_model(cpuinfo: str = '/proc/cpuinfo') -> str:
    """Return the CPU's model name, family, model and AVX-512 (``/proc/cpuinfo``).

    A virtual machine's name is often the maker's alone ("AMD EPYC"), yet the machines behind
    it differ in speed and in numpy's SIMD paths (AVX-512 or not: its last bits), so the
    family and model numbers and AVX-512 go beside it: ``AMD EPYC (family 25, model 17,
    AVX-512)``.  Elsewhere: the platform's name.
    """
    fields: dict[str, str] = {}
    try:
        with open(cpuinfo, encoding='utf-8') as info:
            for line in info:
                if not line.strip():
                    break       # the first processor's block is enough
                key, _, value = line.partition(':')
                fields[key.strip()] = value.strip()
    except OSError:
        pass    # not Linux
    name = fields.get('model name')
    if not name:
        return platform.processor() or platform.machine()
    labels = (('cpu family', 'family'), ('model', 'model'))
    details = [f'{label} {fields[key]}' for key, label in labels if key in fields]
    if 'avx512f' in fields.get('flags', '').split():
        details.append('AVX-512')
    return f'{name} ({", ".join(details)})' if details else name


def machine() -> dict[str, Any]:
    """Describe the machine: CPU model, cores, system, Python and numpy versions."""
    import numpy
    return {'cpu': cpu_model(), 'cores': os.cpu_count(),
            'system': f'{platform.system()} {platform.release()}',
            'python': platform.python_version(), 'numpy': numpy.__version__}


def _git(root: pathlib.Path, *args: str) -> str:
    try:
        done = subprocess.run(['git', '-C', str(root), *args], capture_output=True, text=True,
                              timeout=30, check=True)
    except (OSError, subprocess.SubprocessError) as error:
        raise RecordError(f'git {" ".join(args)} in {root} failed: {error}') from error
    return done.stdout.strip()


def stamp(root: pathlib.Path, measures: Sequence[str]) -> dict[str, Any]:
    """Return the stamp of a measurement made now of the code at ``root`` (a git checkout).

    ``dirty`` says whether the paths measured had changes not committed: such a record
    measured code no commit holds.
    """
    commit = _git(root, 'rev-parse', 'HEAD')
    dirty = bool(_git(root, 'status', '--porcelain', '--', *measures))
    return {'format': FORMAT, 'version': VERSION, 'commit': commit, 'dirty': dirty,
            'date': datetime.datetime.now(datetime.timezone.utc).isoformat(timespec='seconds'),
            'machine': machine(),
            'load_average': [round(x, 2) for x in os.getloadavg()],
            'measures': list(measures)}


def write(path: pathlib.Path, root: pathlib.Path, command: str, measures: Sequence[str],
          figures: Mapping[str, str], data: Any = None,
          started: Mapping[str, Any] | None = None) -> dict[str, Any]:
    """Write a record of ``figures`` (key -> the text a page quotes); return it.

    ``started`` is the :func:`stamp` taken when the measurement began (default: now): the
    record carries that commit, and counts as ``dirty`` when the checkout moved to another
    commit or had changes to what it measures at either end.
    """
    for key, text in figures.items():
        if not re.fullmatch(r'[\w.-]+', key):
            raise RecordError(f'figure key {key!r}: only letters, digits, "_", "." and "-"')
        if not isinstance(text, str) or not text or ']' in text or '[' in text:
            raise RecordError(f'figure {key!r}: {text!r} is not quotable text')
    now = stamp(root, measures)
    first = dict(started) if started is not None else now
    moved = first['commit'] != now['commit'] or first['dirty'] or now['dirty']
    # The machine and the load as the measurement ended; the code as it began.
    record = {**now, 'commit': first['commit'], 'dirty': moved, 'command': command,
              'figures': dict(figures), 'data': data}
    record = {name: record[name] for name in (*FIELDS, 'data')}
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(record, indent=1) + '\n', encoding='utf-8')
    return record


def read(path: pathlib.Path) -> dict[str, Any]:
    """Read a record; raise RecordError naming what is wrong with it."""
    try:
        record = json.loads(path.read_text(encoding='utf-8'))
    except (OSError, ValueError) as error:
        raise RecordError(f'{path}: not a readable JSON file: {error}') from error
    if not isinstance(record, dict):
        raise RecordError(f'{path}: a record is a JSON object')
    missing = [name for name in FIELDS if name not in record]
    if missing:
        raise RecordError(f'{path}: not a record: no {", ".join(missing)}')
    if record['format'] != FORMAT or record['version'] != VERSION:
        raise RecordError(f'{path}: format {record["format"]!r} version {record["version"]!r}, '
                          f'expected {FORMAT!r} version {VERSION}')
    if not isinstance(record['figures'], dict):
        raise RecordError(f'{path}: figures must map keys to text')
    # The stamp quoted as figures too: where, when and at what load it was measured.
    stamped = {'stamp-date': str(record['date'])[:10], 'stamp-cpu': str(record['machine']['cpu']),
               'stamp-load': f'{float(record["load_average"][0]):.1f}'}
    record['figures'] = {**stamped, **record['figures']}
    return record


def quoted(text: str) -> Iterator[Quote]:
    """Yield every figure a Markdown page quotes from a record, in order.

    Code (fenced blocks, inline ``code``) quotes nothing: it shows how to write a quote.
    """
    fenced = False
    for number, line in enumerate(text.splitlines(), start=1):
        if line.lstrip().startswith('```'):
            fenced = not fenced
            continue
        if fenced:
            continue
        for match in _QUOTE.finditer(_CODE.sub('', line)):
            yield Quote(match.group(1), match.group(3), match.group(4), number)


def requote(text: str, figure: Callable[[str, str], str]) -> str:
    """Return a page with every quoted figure's text replaced by ``figure(record, key)``.

    What ``make docs`` runs over the README and docs/ after a measurement: the pages then
    quote what the records hold. Code quotes nothing and is left as it is.
    """
    out = []
    fenced = False
    for line in text.split('\n'):
        if line.lstrip().startswith('```'):
            fenced = not fenced
        elif not fenced:
            spans = [m.span() for m in _CODE.finditer(line)]

            def replace(match: re.Match[str]) -> str:
                if any(a <= match.start() < b for a, b in spans):
                    return match.group(0)
                return (f'[{figure(match.group(3), match.group(4))}]'
                        f'({match.group(2)}#{match.group(4)})')
            line = _QUOTE.sub(replace, line)
        out.append(line)
    return '\n'.join(out)


def stale(record: Mapping[str, Any], root: pathlib.Path) -> int:
    """Return the commits since the record's to the code it measures (0: still current).

    A record made from changes not committed counts as one commit behind its own.
    """
    count = int(_git(root, 'rev-list', '--count', f'{record["commit"]}..HEAD', '--',
                     *record['measures']) or 0)
    return count + (1 if record.get('dirty') else 0)


#: An absolute path (two parts or more), and its last part.
_PATH = re.compile(r'(?<![\w.])/(?:[\w.+-]+/)+([\w.+-]*)')


def without_paths(data: Any) -> Any:
    """Return ``data`` (JSON: dicts, lists, text) with each absolute path cut to its last part.

    A committed record is read on other machines, where this one's directories say nothing
    (the logs' place, a broken model's copy, the URDF in the virtual environment).
    """
    if isinstance(data, str):
        return _PATH.sub(r'\1', data)
    if isinstance(data, dict):
        return {key: without_paths(value) for key, value in data.items()}
    if isinstance(data, list):
        return [without_paths(value) for value in data]
    return data


def span(values: Sequence[float], digits: int, unit: str = '') -> str:
    """Format the spread of runs' values as a page quotes it: ``1.5-2.0 mm`` (one: ``1.7 mm``).

    Negative values are written with a sign, and their spread with ``..``: ``-0.3..+0.1 %``.
    """
    if not values:
        raise RecordError('no values to quote')
    low, high = min(values), max(values)
    signed = low < 0.0
    spec = f'+.{digits}f' if signed else f'.{digits}f'
    first, last = format(low, spec), format(high, spec)
    text = first if first == last else f'{first}{".." if signed else "-"}{last}'
    return f'{text} {unit}'.rstrip()
