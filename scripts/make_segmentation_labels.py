#!/usr/bin/env python3
"""Write the labels that ``motion-model learn-segmentation`` is measured with, from the truth.

    . scripts/env.sh && python scripts/make_segmentation_labels.py   # -> data/segmentation_labels/

For each bundled recording, two labels files (docs/learned-segmentation.md): ``<task>_truth``,
every phase instance the simulator made, where it truly began and ended; ``<task>_labels``, the
five cycles a person would mark, the first five whose phases are all clean (no fumble, no
tracker glitch).

- Juggling (``data/juggling_demonstrations``): the virtual performer's own truth
  (``motion_model.sim.demonstrator``: a toss ends with the world's release, a catch with the
  catch, a reach down and a return where the hand truly turns). The performer is run again
  with the bag's seed, the world's events replayed from the bag (a simulated release can land
  on another sample on another CPU, after the last bit of a filter estimate differs, and the
  performer plans every cycle from the ball's flight); the script refuses to write anything
  unless the replay makes every sample of the bag again, to a micrometre.
- Reaching (``data/reaching_demonstrations``): ``ground_truth.json`` beside the bag (a movement
  begins and ends where its true speed passes 5 % of its peak).
"""

import argparse
import json
import pathlib
import sys
import textwrap
from typing import Dict, List, Sequence, Tuple

from motion_model.core.segmentation.labels import LabelledSegment, Labels
from motion_model.sim.demonstrator import VirtualDemonstrator
from motion_model.sim.world import WorldEvent
from motion_model.training import bag
import numpy as np

REPO = pathlib.Path(__file__).resolve().parents[1]
DATA = REPO / 'data'
OUTPUT = DATA / 'segmentation_labels'
LABELLED_CYCLES = 5
#: The replay must make the bag's samples to this [m].
SAME_M = 1e-6


class ReplayedWorld:
    """A juggling world that releases and catches the ball where a recording says it did."""

    def __init__(self, times: np.ndarray, events: Sequence[bag.EventRecord]) -> None:
        self.times = times
        self.events: Dict[int, List[WorldEvent]] = {}
        for event in events:
            sample = int(np.searchsorted(times, event.time - 1e-9))
            self.events.setdefault(sample, []).append(WorldEvent(
                float(event.time), event.name, np.asarray(event.position)[[0, 2]],
                np.asarray(event.velocity)[[0, 2]]))
        self.sample = 0

    def step(self, t: float, hand_position: np.ndarray, hand_velocity: np.ndarray,
             hand_acceleration: np.ndarray) -> List[WorldEvent]:
        """Return the recording's events of the sample at ``t``."""
        sample = int(np.searchsorted(self.times, t - 1e-9))
        return self.events.get(sample, [])


def juggling_truth(path: pathlib.Path) -> Tuple[Labels, List[int]]:
    """Return the juggling recording's true segments and the cycles with an outlier phase."""
    recording = bag.read_recording(path, progress=False)
    custom = recording.custom_data
    performer = VirtualDemonstrator(seed=int(custom['seed']), rate_hz=float(custom['rate_hz']))
    again = performer.juggle(int(custom['cycles']),
                             world=ReplayedWorld(recording.times, recording.events))
    if again.times.shape != recording.times.shape or not np.allclose(
            again.times, recording.times, rtol=0.0, atol=1e-9):
        raise SystemExit(f'{path}: the performer with seed {custom["seed"]} makes '
                         f'{again.times.size} samples, the bag has {recording.times.size}')
    worst = float(np.max(np.abs(again.positions - recording.positions)))
    if worst > SAME_M:
        raise SystemExit(f'{path}: replayed, the performer is {worst:.3g} m off the bag; the '
                         "truth would not be this recording's")
    times = recording.times
    segments = tuple(LabelledSegment(t.phase, float(times[t.start_sample]),
                                     float(times[t.end_sample]), t.cycle)
                     for t in again.truth)
    bad = sorted({t.cycle for t in again.truth if t.outliers})
    return Labels(segments, 'juggling', str(path)), bad


def reaching_truth(path: pathlib.Path) -> Tuple[Labels, List[int]]:
    """Return the reaching recording's true segments and the trials with an outlier phase."""
    truth = json.loads((path / 'ground_truth.json').read_text(encoding='utf-8'))
    times = bag.read_recording(path, progress=False, target_topics=['target']).times

    def sample_time(value: float) -> float:
        return float(times[int(np.argmin(np.abs(times - value)))])

    segments = tuple(LabelledSegment(p['phase'], sample_time(p['start_s']),
                                     sample_time(p['end_s']), int(p['trial']))
                     for p in truth['phases'])
    bad = sorted({int(p['trial']) for p in truth['phases'] if p['outliers']})
    return Labels(segments, 'reaching', str(path)), bad


def first_clean(truth: Labels, bad: Sequence[int], count: int = LABELLED_CYCLES) -> Labels:
    """Return the segments of the first ``count`` cycles without an outlier phase."""
    cycles = [c for c in dict.fromkeys(s.cycle for s in truth.segments) if c not in bad]
    keep = set(cycles[:count])
    return Labels(tuple(s for s in truth.segments if s.cycle in keep), truth.task,
                  truth.source)


def _csv(labels: Labels, header: str) -> str:
    lines = [f'# {line}'.rstrip() for line in header.splitlines()]
    lines.append('phase,start_s,end_s,cycle')
    lines += [f'{s.phase},{round(s.start_s, 6)!r},{round(s.end_s, 6)!r},{s.cycle}'
              for s in labels.segments]
    return '\n'.join(lines) + '\n'


def main(argv: Sequence[str] | None = None) -> int:
    """Write the truth and the labels of both bundled recordings; return the exit status."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('-o', '--output', type=pathlib.Path, default=OUTPUT)
    args = parser.parse_args(argv)
    args.output.mkdir(parents=True, exist_ok=True)
    made = "Written by scripts/make_segmentation_labels.py from the simulator's truth"
    for name, reader, bag_path, suffix in (
            ('juggling', juggling_truth, DATA / 'juggling_demonstrations', 'yaml'),
            ('reaching', reaching_truth, DATA / 'reaching_demonstrations', 'csv')):
        truth, bad = reader(bag_path)
        labels = first_clean(truth, bad)
        cycles = sorted({s.cycle for s in labels.segments})
        where = f'data/{bag_path.name}'
        (args.output / f'{name}_truth.yaml').write_text(truth.to_yaml(textwrap.fill(
            f'{made}: every phase instance of {where}, on its time base [s].', 97)),
            encoding='utf-8')
        header = textwrap.fill(f'{made}: the first {len(cycles)} cycles of {where} without a '
                               f'fumble or a tracker glitch (cycles '
                               f'{", ".join(map(str, cycles))}).', 97)
        text = labels.to_yaml(header) if suffix == 'yaml' else _csv(labels, header)
        (args.output / f'{name}_labels.{suffix}').write_text(text, encoding='utf-8')
        print(f'{name}: {len(truth.segments)} true segments, cycles with an outlier '
              f'{bad}; labelled cycles {cycles} ({len(labels.segments)} segments)')
    return 0


if __name__ == '__main__':
    sys.exit(main())
