"""Training segments a recording vectorised: the same segments as the machine fed sample by sample.

``segment_recording`` computes the machine's segments over a whole recording at once; here it
must give, bit for bit, what ``sample_by_sample=True`` (the live machine) gives on the bundled
recordings with their task files, retargeted onto a robot, and on the recordings the training
tests make. Random recordings and task files are in ``test/core/test_segmentation_offline.py``.
"""

import importlib.util
import pathlib

from motion_model.core.retarget import Retarget
from motion_model.core.segmentation import offline, retargeted, segment_recording, TaskSpec
from motion_model.training.pipeline import load_recordings, retargeted_recording
import numpy as np
import pytest
from reach_task import make_recording, TASK_YAML

REPO = pathlib.Path(__file__).resolve().parents[3]
CONFIG = REPO / 'motion_model' / 'config'
BUNDLED = {'juggling': (REPO / 'data' / 'juggling_demonstrations',
                        CONFIG / 'juggling_task.yaml'),
           'reaching': (REPO / 'data' / 'reaching_demonstrations',
                        CONFIG / 'reaching_task.yaml')}


def _key(segment):
    """Return everything a segment holds, its arrays as bytes (so -0.0 and 0.0 differ)."""
    return (segment.phase, segment.index, segment.reason, segment.valid, segment.start_sample,
            segment.end_sample, segment.outliers, segment.variable_names,
            segment.condition_names, segment.times.tobytes(), segment.positions.tobytes(),
            segment.conditions.tobytes())


def _both(spec, times, positions, events=(), targets=(), synchronise=None):
    """Return the vectorised segments after checking them against the machine's."""
    # The vectorised path must run (not hand the recording to the machine).
    t, p = np.asarray(times, dtype=float), np.asarray(positions, dtype=float)
    assert offline._segment_vectorised(spec, t, p, {}, {}, spec.cyclic) is not None
    vectorised = segment_recording(spec, times, positions, events, synchronise, targets)
    by_sample = segment_recording(spec, times, positions, events, synchronise, targets,
                                  sample_by_sample=True)
    assert len(vectorised) == len(by_sample)
    for number, (a, b) in enumerate(zip(vectorised, by_sample)):
        assert _key(a) == _key(b), f'segment {number} ({b.phase}, from sample {b.start_sample})'
    return vectorised


@pytest.fixture(scope='module', params=sorted(BUNDLED))
def bundled(request):
    path, task = BUNDLED[request.param]
    spec = TaskSpec.load(task)
    recording = load_recordings([path], pose_topic=spec.pose_topic,
                                events_topic=spec.events_topic,
                                target_topics=spec.target_topics, progress=False)[0]
    return spec, recording


def test_the_bundled_recordings_segment_as_the_machine_does(bundled):
    spec, recording = bundled
    segments = _both(spec, recording.times, recording.positions, recording.events,
                     recording.targets)
    assert len(segments) > 100
    # Every kind of ending the task file has that the recording shows (not one reason only).
    assert len({s.reason for s in segments}) >= 2
    # Without synchronising too (the first phase from the first sample).
    _both(spec, recording.times, recording.positions, recording.events, recording.targets,
          synchronise=False)


def test_the_bundled_recordings_retargeted_segment_as_the_machine_does(bundled):
    spec, recording = bundled
    robot = Retarget(scale=0.5, time_scale=0.8, origin=(0.3, 0.0, 0.0), to=(0.2, 0.0, 0.1))
    moved = retargeted_recording(recording, robot)
    assert len(_both(retargeted(spec, robot), moved.times, moved.positions, moved.events,
                     moved.targets)) > 100


def test_a_recording_cut_anywhere_segments_as_the_machine_does(bundled):
    # A recording that starts and stops in the middle of phases (and of speed holds).
    spec, recording = bundled
    rng = np.random.default_rng(3)
    for first in rng.integers(0, recording.times.size // 2, 3):
        last = int(first + rng.integers(500, 3000))
        times, positions = recording.times[first:last], recording.positions[first:last]
        inside = [e for e in recording.events if times[0] <= e.time <= times[-1]]
        _both(spec, times, positions, inside, recording.targets)


@pytest.mark.parametrize('seed', [0, 1, 2])
def test_the_training_tests_recordings_segment_as_the_machine_does(seed):
    spec = TaskSpec.from_yaml(TASK_YAML, source='reach_task.yaml')
    times, positions, events = make_recording(n_cycles=12, seed=seed)
    assert len(_both(spec, times, positions, events)) >= 20


def test_the_demo_bag_generator_s_recordings_segment_as_the_machine_does(tmp_path):
    module_spec = importlib.util.spec_from_file_location(
        'make_demo_bag', REPO / 'scripts' / 'make_demo_bag.py')
    script = importlib.util.module_from_spec(module_spec)
    module_spec.loader.exec_module(script)
    spec = TaskSpec.load(BUNDLED['juggling'][1])
    for seed in (2, 5):
        path = tmp_path / f'demo{seed}'
        script.make_bag(path, seed=seed, cycles=6)
        recording = load_recordings([path], pose_topic=spec.pose_topic,
                                    events_topic=spec.events_topic, progress=False)[0]
        assert len(_both(spec, recording.times, recording.positions, recording.events)) >= 20
