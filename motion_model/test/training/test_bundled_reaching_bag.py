"""The bundled reaching demonstrations: regenerated, segmented at the ground truth, trained.

`motion-model train` is run on them as docs/training.md says.
"""

import argparse
import importlib.util
import io
import json
import pathlib

from motion_model.cli import train as train_cli
from motion_model.core import TaskModel
from motion_model.core.segmentation import TaskSpec
from motion_model.training import bag, pipeline as training
import numpy as np
import pytest

REPO = pathlib.Path(__file__).resolve().parents[3]
BUNDLED = REPO / 'data' / 'reaching_demonstrations'
TASK = REPO / 'motion_model' / 'config' / 'reaching_task.yaml'
TRUTH = BUNDLED / 'ground_truth.json'


def _script():
    spec = importlib.util.spec_from_file_location('make_reaching_bag',
                                                  REPO / 'scripts' / 'make_reaching_bag.py')
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _files(path):
    return {f.name: f.read_bytes() for f in sorted(path.iterdir())}


@pytest.fixture(scope='module')
def truth():
    return json.loads(TRUTH.read_text(encoding='utf-8'))


@pytest.fixture(scope='module')
def recording():
    return bag.read_recording(BUNDLED, target_topics=['target'])


def test_the_generator_is_deterministic(tmp_path):
    script = _script()
    for run, seed in (('a', 3), ('b', 3), ('c', 4)):
        script.make_bag(tmp_path / run / 'demo', seed=seed, trials=2)
    first = _files(tmp_path / 'a' / 'demo')
    assert set(first) == {'metadata.yaml', 'demo.mcap', 'ground_truth.json'}
    assert _files(tmp_path / 'b' / 'demo') == first
    assert _files(tmp_path / 'c' / 'demo')['demo.mcap'] != first['demo.mcap']


def test_the_committed_bag_is_what_its_command_makes(tmp_path, recording, truth):
    custom = recording.custom_data
    assert custom['command'] == truth['command'] == (
        f"python scripts/make_reaching_bag.py --seed {custom['seed']} --trials "
        f"{custom['trials']} --rate {custom['rate_hz']}")
    assert sum(f.stat().st_size for f in BUNDLED.iterdir()) < 3 * 1024 * 1024
    regenerated = tmp_path / 'reaching_demonstrations'
    _script().make_bag(regenerated, seed=int(custom['seed']), trials=int(custom['trials']),
                       rate_hz=float(custom['rate_hz']))
    again = bag.read_recording(regenerated, target_topics=['target'])
    # Byte for byte only on a CPU like the one that made it (numpy's SIMD paths differ in the
    # last bit between CPUs); no world feeds back on the hand here, so everywhere the whole
    # recording agrees to a micrometre and the truth to its rounding.
    stale = 'the bundled reaching bag is stale: run ' + custom['command']
    assert again.custom_data == custom, stale
    assert np.array_equal(again.times, recording.times), stale
    assert np.max(np.abs(again.positions - recording.positions)) < 1e-6, stale
    assert np.max(np.abs(again.orientations - recording.orientations)) < 1e-6, stale
    assert [t.time for t in again.targets] == pytest.approx(
        [t.time for t in recording.targets], abs=1e-6), stale
    regenerated_truth = json.loads((regenerated / 'ground_truth.json').read_text())
    assert regenerated_truth.keys() == truth.keys(), stale
    assert [p['start_s'] for p in regenerated_truth['phases']] == pytest.approx(
        [p['start_s'] for p in truth['phases']], abs=2e-6), stale
    assert [t['jumped'] for t in regenerated_truth['trials']] == \
        [t['jumped'] for t in truth['trials']], stale


def test_the_bag_holds_poses_with_orientations_and_the_worlds_targets(recording, truth):
    assert 1.0 / (recording.times[1] - recording.times[0]) == pytest.approx(240.0, rel=1e-6)
    q = recording.orientations
    np.testing.assert_allclose(np.linalg.norm(q, axis=1), 1.0, atol=1e-9)
    turn = np.degrees(2.0 * np.arccos(np.clip(q[:, 3], -1.0, 1.0)))
    assert turn.min() > 1.0 and np.ptp(turn) > 20.0        # no identity: it turns
    trials = truth['trials']
    expected = sorted([(t['go_s'], t['target']) for t in trials]
                      + [(t['jump_s'], t['final_target']) for t in trials if t['jumped']])
    assert len(recording.targets) == len(expected) == len(trials) + sum(
        t['jumped'] for t in trials)
    for record, (time, point) in zip(recording.targets, expected):
        assert record.topic == '/target'
        assert record.time == pytest.approx(time, abs=1e-6)
        np.testing.assert_allclose(record.point, point, atol=1e-5)


def test_the_truth_has_a_third_of_jumps_with_the_corrected_paths(truth):
    trials = truth['trials']
    jumped = [t for t in trials if t['jumped']]
    assert len(jumped) == len(trials) // 3 >= 10
    for t in jumped:
        assert 0.1 - 1e-6 <= t['jump_s'] - t['onset_s'] <= 0.3 + 1e-6
        assert 0.1 - 1e-6 <= t['latency_s'] <= 0.15 + 1e-6
        path = np.array(t['path'])
        assert path.shape[1] == 3 and path.shape[0] == pytest.approx(
            (t['movement_end_s'] - t['movement_start_s']) * t['path_rate_hz'], abs=2)
        np.testing.assert_allclose(path[-1], t['end_point'], atol=2e-5)
        assert np.linalg.norm(path[-1] - np.array(t['first_end_point'])) > 0.05


@pytest.fixture(scope='module')
def trained():
    return training.train_files([BUNDLED], TASK, progress=False)


def test_segments_are_at_the_ground_truths_boundaries(trained, truth):
    expected = truth['phases']
    for name, phase in trained.phases.items():
        spans = [(p['start_s'], p['end_s']) for p in expected if p['phase'] == name]
        for source in phase.sources:
            start, end = min(spans, key=lambda s: abs(s[0] - source.start_s))
            # Within 4 samples (17 ms) of where the true speed passes 5 % of its peak.
            assert abs(source.start_s - start) <= 4.5 / 240.0, (name, source, start)
            assert abs(source.end_s - end) <= 4.5 / 240.0, (name, source, end)


def test_the_corrected_reaches_are_left_out_and_the_rest_train(trained, truth):
    trials = truth['trials']
    plain = [t for t in trials if not t['jumped']]
    reach = trained.phases['reach']
    assert len(reach.demos) == len(plain)
    assert reach.reasons == {'speed_below': len(plain),
                             'speed_below+target_moved:goal': len(trials) - len(plain)}
    starts = sorted(source.start_s for source in reach.sources)
    assert starts == pytest.approx(sorted(t['onset_s'] for t in plain), abs=0.02)
    for name in ('rest', 'hold', 'return'):
        assert len(trained.phases[name].demos) == len(trials), name
    # A sensible model: a held-out reach is predicted from its start and end to a few mm.
    from motion_model.core.statistics import leave_one_out_error
    from motion_model.training.report import template_of
    model = reach.model
    kept = list(reach.kept)
    loo = leave_one_out_error([reach.demos[i] for i in kept], reach.conditions[kept],
                              template_of(model), n_samples=model.n_samples)
    assert loo.mean < 0.006, loo
    # Its duration grows with the distance, as the person's did.
    spec = TaskSpec.load(TASK)
    assert spec.phase('reach').duration == 'regressed'
    near = model.duration_for(np.array([0.3, 0.0, -0.25, 0.5, 0.0, -0.1]))
    far = model.duration_for(np.array([0.3, 0.0, -0.25, 0.68, 0.2, 0.15]))
    assert 0.4 < near < far < 1.2


def test_motion_model_train_on_the_bundled_bag(tmp_path):
    parser = argparse.ArgumentParser(prog='motion-model')
    train_cli.register_cli(parser.add_subparsers(dest='command', required=True))
    model_path = tmp_path / 'reach.json'
    args = parser.parse_args(['train', str(BUNDLED), '--task', str(TASK), '-o', str(model_path),
                              '--report', str(tmp_path / 'report'), '--no-progress'])
    out, err = io.StringIO(), io.StringIO()
    assert args.func(args, out=out, err=err) == 0, err.getvalue()
    assert out.getvalue().splitlines()[1].startswith('reach: 24 demonstrations')
    model = TaskModel.load(model_path)
    assert model.phase_names == ('rest', 'reach', 'hold', 'return')
    assert model['reach'].variable_names == ('x', 'y', 'z')
    assert (tmp_path / 'report' / 'report.html').exists()
