#!/usr/bin/env python3
"""Regenerate the bundled reaching demonstrations: a virtual person reaching, as a rosbag2 (mcap).

    . scripts/env.sh && python scripts/make_reaching_bag.py   # -> data/reaching_demonstrations

The virtual person (motion_model.sim.reaching) does ``--trials`` centre-out reaches in 3-D at the
tracker rate (240 Hz), a third of them with a target jump; the hand's pose (position and
orientation) goes on ``tracker/pose_1``, the world's target (when it appears and when it jumps)
on ``target`` (geometry_msgs/PointStamped).  The ground truth (every phase's boundaries, every
reach's onset, offset, targets, jump and correction times, and the person's own corrected path)
goes into ``ground_truth.json`` beside the bag.  Everything is deterministic from ``--seed``.
After writing, the bag is read back and segmented with ``--task``, and the boundaries are
compared with the ground truth.
"""

import argparse
import json
import pathlib
import shutil
import sys
from typing import Dict, List, Sequence

from motion_model.core.segmentation import segment_recording, TaskSpec
from motion_model.sim.reaching import PHASES, ReachingDemonstrator, truth_to_dict
from motion_model.training import bag
from motion_model.training.pipeline import load_recordings
import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
DEFAULT_OUTPUT = REPO / 'data' / 'reaching_demonstrations'
DEFAULT_TASK = REPO / 'motion_model' / 'config' / 'reaching_task.yaml'
DEFAULT_SEED = 1
DEFAULT_TRIALS = 36
TRUTH_FILE = 'ground_truth.json'
#: The committed bag must stay below this size [bytes].
SIZE_LIMIT = 5 * 1024 * 1024


def make_bag(path: pathlib.Path, seed: int = DEFAULT_SEED, trials: int = DEFAULT_TRIALS,
             rate_hz: float = 240.0, storage: str = 'mcap') -> Dict[str, int]:
    """Write ``trials`` reaching trials to the bag ``path``, and the ground truth beside it.

    Parameters
    ----------
    path : pathlib.Path
        Bag directory to create (must not exist).
    seed : int
        Seed of the virtual person.
    trials : int
        Trials (each holds one instance of every phase).
    rate_hz : float
        Tracker rate [Hz].
    storage : str
        'mcap' (compressed) or 'sqlite3'.

    Returns
    -------
    dict
        Counts: samples, target messages, jumps.
    """
    recording = ReachingDemonstrator(seed=seed, rate_hz=rate_hz).reach(trials)
    command = (f'python scripts/make_reaching_bag.py --seed {seed} --trials {trials} '
               f'--rate {rate_hz:g}')
    jumps = sum(1 for trial in recording.trials if trial.jumped)
    bag.write_recording(path, recording.times, recording.positions,
                        orientations=recording.orientations, targets=recording.targets,
                        storage=storage, compress=storage == 'mcap',
                        custom_data={'generator': 'motion_model.sim.reaching',
                                     'command': command, 'seed': str(seed),
                                     'trials': str(trials), 'rate_hz': f'{rate_hz:g}',
                                     'jumps': str(jumps), 'ground_truth': TRUTH_FILE})
    truth = truth_to_dict(recording)
    truth['command'] = command
    (path / TRUTH_FILE).write_text(json.dumps(truth, separators=(',', ':')) + '\n',
                                   encoding='utf-8')
    return {'samples': int(recording.times.size), 'targets': len(recording.targets),
            'jumps': jumps}


def boundary_errors(path: pathlib.Path, task: pathlib.Path) -> Dict[str, List[float]]:
    """Segment the bag with the task file; return per phase its boundary errors [ms].

    Each phase's start and end against the ground truth's (segment minus truth); the phases'
    instances must match the truth's one for one.
    """
    spec = TaskSpec.load(task)
    recording, = load_recordings([path], pose_topic=spec.pose_topic,
                                 events_topic=spec.events_topic,
                                 target_topics=spec.target_topics, progress=False)
    segments = segment_recording(spec, recording.times, recording.positions,
                                 recording.events, targets=recording.targets)
    truth = json.loads((path / TRUTH_FILE).read_text(encoding='utf-8'))['phases']
    errors: Dict[str, List[float]] = {}
    for phase in PHASES:
        found = [s for s in segments if s.phase == phase]
        expected = [t for t in truth if t['phase'] == phase]
        if len(found) != len(expected):
            raise SystemExit(f'{phase}: {len(found)} segments, the truth has {len(expected)}')
        errors[phase] = [1e3 * (float(s.times[i]) - t[key]) for s, t in zip(found, expected)
                         for i, key in ((0, 'start_s'), (-1, 'end_s'))]
    return errors


def _size(path: pathlib.Path) -> int:
    return sum(f.stat().st_size for f in path.rglob('*') if f.is_file())


def main(argv: Sequence[str] | None = None) -> int:
    """Parse the options, write the bag, check its size and boundaries; return the status."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('-o', '--output', type=pathlib.Path, default=DEFAULT_OUTPUT,
                        help='bag directory (replaced if it exists)')
    parser.add_argument('--seed', type=int, default=DEFAULT_SEED)
    parser.add_argument('--trials', type=int, default=DEFAULT_TRIALS,
                        help='reaching trials = examples of every phase')
    parser.add_argument('--rate', type=float, default=240.0, help='tracker rate [Hz]')
    parser.add_argument('--storage', choices=('mcap', 'sqlite3'), default='mcap')
    parser.add_argument('--task', type=pathlib.Path, default=DEFAULT_TASK,
                        help='task file to segment the new bag with (boundaries vs the truth)')
    args = parser.parse_args(argv)
    if args.output.exists():
        shutil.rmtree(args.output)
    counts = make_bag(args.output, args.seed, args.trials, args.rate, args.storage)
    size = _size(args.output)
    print(f"wrote {args.output}: {counts['samples']} poses, {counts['targets']} target "
          f"messages, {counts['jumps']} jumps, {size / 1e6:.2f} MB")
    errors = boundary_errors(args.output, args.task)
    # Every boundary is a movement's onset (the start of reach and return) or its offset
    # (their end); rest and hold share them.
    for kind, index in (('onsets', 0), ('offsets', 1)):
        values = np.abs(np.array([e for phase in ('reach', 'return')
                                  for e in errors[phase][index::2]]))
        print(f'{kind}: {len(values)}, against the truth: median {np.median(values):.1f} ms, '
              f'worst {values.max():.1f} ms')
    if size > SIZE_LIMIT:
        print(f'error: {size} bytes is over the {SIZE_LIMIT} byte limit for a committed bag',
              file=sys.stderr)
        return 1
    return 0


if __name__ == '__main__':
    sys.exit(main())
