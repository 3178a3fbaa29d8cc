#!/usr/bin/env python3
"""Regenerate the bundled demonstrations: a virtual performer juggling, as a rosbag2 (mcap).

    . scripts/env.sh && python scripts/make_demo_bag.py     # -> data/juggling_demonstrations

The virtual demonstrator (motion_model.sim.demonstrator) juggles ``--cycles`` cycles at the
tracker rate (240 Hz, a Polhemus LIBERTY) with its personal style, tracker noise, the odd glitch
and the odd fumbled phase; the world's toss and catch events go on ``events``, the hand's pose
on ``tracker/pose_1``.  Everything is deterministic from ``--seed``: the same seed writes the
same bytes.  The bag's ``custom_data`` records the command and which phases are outliers.
"""

import argparse
import json
import pathlib
import shutil
import sys
from typing import Dict, Sequence

from motion_model.sim.demonstrator import VirtualDemonstrator
from motion_model.training import bag

DEFAULT_OUTPUT = pathlib.Path(__file__).resolve().parents[1] / 'data' / 'juggling_demonstrations'
DEFAULT_SEED = 1
DEFAULT_CYCLES = 50
#: The committed bag must stay below this size [bytes].
SIZE_LIMIT = 5 * 1024 * 1024


def make_bag(path: pathlib.Path, seed: int = DEFAULT_SEED, cycles: int = DEFAULT_CYCLES,
             rate_hz: float = 240.0, storage: str = 'mcap') -> Dict[str, int]:
    """Write the demonstrations of ``cycles`` juggling cycles to the bag ``path``.

    Parameters
    ----------
    path : pathlib.Path
        Bag directory to create (must not exist).
    seed : int
        Seed of the virtual demonstrator.
    cycles : int
        Juggling cycles (each holds one instance of every phase).
    rate_hz : float
        Tracker rate [Hz].
    storage : str
        'mcap' (compressed) or 'sqlite3'.

    Returns
    -------
    dict
        Counts: samples, events, outlier phases.
    """
    recording = VirtualDemonstrator(seed=seed, rate_hz=rate_hz).juggle(cycles)
    outliers = [{'phase': t.phase, 'cycle': t.cycle, 'start_s': round(t.start_time, 6),
                 'end_s': round(t.end_time, 6), 'kinds': list(t.outliers)}
                for t in recording.truth if t.outliers]
    command = (f'python scripts/make_demo_bag.py --seed {seed} --cycles {cycles} '
               f'--rate {rate_hz:g}')
    bag.write_recording(path, recording.times, recording.positions, recording.events,
                        storage=storage, compress=storage == 'mcap',
                        custom_data={'generator': 'motion_model.sim.demonstrator',
                                     'command': command, 'seed': str(seed),
                                     'cycles': str(cycles), 'rate_hz': f'{rate_hz:g}',
                                     'outliers': json.dumps(outliers)})
    return {'samples': int(recording.times.size), 'events': len(recording.events),
            'outlier_phases': len(outliers)}


def _size(path: pathlib.Path) -> int:
    return sum(f.stat().st_size for f in path.rglob('*') if f.is_file())


def main(argv: Sequence[str] | None = None) -> int:
    """Parse the options, write the bag, check its size; return the exit status."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('-o', '--output', type=pathlib.Path, default=DEFAULT_OUTPUT,
                        help='bag directory (replaced if it exists)')
    parser.add_argument('--seed', type=int, default=DEFAULT_SEED)
    parser.add_argument('--cycles', type=int, default=DEFAULT_CYCLES,
                        help='juggling cycles = examples per phase (the paper had 40-60)')
    parser.add_argument('--rate', type=float, default=240.0, help='tracker rate [Hz]')
    parser.add_argument('--storage', choices=('mcap', 'sqlite3'), default='mcap')
    args = parser.parse_args(argv)
    if args.output.exists():
        shutil.rmtree(args.output)
    counts = make_bag(args.output, args.seed, args.cycles, args.rate, args.storage)
    size = _size(args.output)
    print(f"wrote {args.output}: {counts['samples']} poses, {counts['events']} events, "
          f"{counts['outlier_phases']} outlier phases, {size / 1e6:.2f} MB")
    if size > SIZE_LIMIT:
        print(f'error: {size} bytes is over the {SIZE_LIMIT} byte limit for a committed bag',
              file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
