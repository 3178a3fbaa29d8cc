#!/usr/bin/env python3
"""Run the two-host loop tests several times and write the record docs/two-hosts.md quotes.

::

    . scripts/env.sh && python scripts/record_two_hosts.py docs/results/two_hosts.json --runs 3

As root (the tests make network namespaces). Each run is one ``pytest`` of the two loop tests
of ``motion_model/test/twohost`` (the veth link, then the link with 5 ms of delay and 1 % loss),
in a process of its own, with ``MOTION_MODEL_TWOHOST_FIGURES`` naming a file the tests append
their figures to (:func:`test_two_hosts._report`). The record's figures are per run and link
(``run1-veth-total``, ...) and over all of them (``catches``, ``total-median``, ...); a run whose
test failed is recorded as failed, with the end of its output, never left out.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import shlex
import subprocess
import sys
import tempfile
from typing import Any, Sequence

from motion_model.testing import records

ROOT = pathlib.Path(__file__).resolve().parents[1]
TESTS = 'motion_model/test/twohost/test_two_hosts.py'
#: The loop tests, not the Discovery Server's (it measures no loop).
SELECT = 'juggles'
LINKS = {'veth': 'veth', 'netem 5 ms, 1 %': 'netem'}
MEASURES = ('motion_model/motion_model', 'motion_model/config', 'motion_model/urdf',
            'motion_model/test/twohost')
CYCLES = 4


def _ms(quantiles: dict[str, float] | None, *names: str) -> str:
    if not quantiles:
        return 'none'
    return ' / '.join(f'{quantiles[name]:.0f}' if quantiles[name] >= 20 else
                      f'{quantiles[name]:.1f}' for name in names) + ' ms'


def one_run(number: int, work: pathlib.Path) -> dict[str, Any]:
    """Run the loop tests once; return their figures by link, the exit code and the output."""
    out = work / f'run{number}.jsonl'
    env = {**os.environ, 'MOTION_MODEL_TWOHOST_FIGURES': str(out)}
    command = [sys.executable, '-m', 'pytest', '-q', '-s', TESTS, '-k', SELECT]
    done = subprocess.run(command, cwd=ROOT, env=env, capture_output=True, text=True)
    lines = out.read_text().splitlines() if out.exists() else []
    by_link = {LINKS[entry['link']]: entry for entry in map(json.loads, lines)}
    return {'returncode': done.returncode, 'links': by_link,
            'output_tail': (done.stdout + done.stderr).splitlines()[-30:]}


def figures(runs: Sequence[dict[str, Any]]) -> dict[str, str]:
    """Return the quoted figures of the runs: per run and link, and over all of them."""
    quoted: dict[str, str] = {}
    totals, catches, retargeted, loops = [], [], 0, 0
    for number, run in enumerate(runs, start=1):
        for link in LINKS.values():
            key = f'run{number}-{link}'
            entry = run['links'].get(link)
            if entry is None:
                quoted[f'{key}-catches'] = f'failed (pytest exit {run["returncode"]})'
                catches.append(0)
                continue
            got = entry['figures']
            loops += 1
            catches.append(got['catches'])
            retargeted += got['retargeted_elsewhere']
            if got['total_ms']:
                totals.append(got['total_ms']['median'])
            quoted.update({
                f'{key}-load': f'{got["load"]:.1f}',
                f'{key}-catches': f'{got["catches"]}/{CYCLES}',
                f'{key}-total': _ms(got['total_ms'], 'median', 'p90', 'max'),
                f'{key}-link': _ms(got['link_ms'], 'median', 'max'),
                f'{key}-server': _ms(got['server_ms'], 'median'),
                f'{key}-rms': f'{got["tracking_rms_mm"]:.1f} mm'})
            netem = entry.get('netem')
            if netem:
                sent = sum(d['packets'] for d in netem['directions'].values())
                lost = sum(d['lost'] for d in netem['directions'].values())
                multicast = sum(d['multicast_dropped'] for d in netem['directions'].values())
                late = netem['late_ms']
                quoted.update({
                    f'{key}-packets': f'{sent:,}'.replace(',', ' '),
                    f'{key}-lost': f'{lost} ({100.0 * lost / max(sent, 1):.1f} %)',
                    f'{key}-multicast': str(multicast),
                    f'{key}-forwarder': f'{late["median"]:.1f} / {late["p99"]:.1f} ms'})
    quoted['loops'] = f'{loops} of {len(runs) * len(LINKS)}'
    quoted['catches'] = (f'{CYCLES}/{CYCLES} in each' if set(catches) == {CYCLES}
                         else ', '.join(f'{c}/{CYCLES}' for c in catches))
    if totals:
        quoted['total-median'] = records.span(totals, 0, 'ms')
    quoted['retargeted'] = f'{retargeted} replans in {loops * CYCLES} cycles'
    return quoted


def main(argv: Sequence[str] | None = None) -> int:
    """Run, write the record, print its figures; exit 1 when a run failed."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('record', type=pathlib.Path, help='the record to write')
    parser.add_argument('--runs', type=int, default=3, help='runs of the two loop tests')
    args = parser.parse_args(argv)
    if args.runs < 1:
        parser.error('--runs must be at least 1')
    started = records.stamp(ROOT, MEASURES)
    runs = []
    with tempfile.TemporaryDirectory(prefix='twohost-record-') as work:
        for number in range(1, args.runs + 1):
            run = one_run(number, pathlib.Path(work))
            print(f'run {number}: pytest exit {run["returncode"]}, '
                  f'links {sorted(run["links"])}', flush=True)
            runs.append(run)
    quoted = figures(runs)
    command = ' '.join(['python scripts/record_two_hosts.py',
                        shlex.quote(str(args.record)), '--runs', str(args.runs)])
    records.write(args.record, ROOT, command, MEASURES, quoted, {'runs': runs}, started)
    for key, text in quoted.items():
        print(f'{key}: {text}')
    return 0 if all(run['returncode'] == 0 for run in runs) else 1


if __name__ == '__main__':
    sys.exit(main())
