"""The bundled demonstrations: regenerated from their seed, and they train."""

import importlib.util
import json
import pathlib

from motion_model.core.statistics import phase_statistics
from motion_model.training import bag, pipeline as training
import numpy as np
import pytest

REPO = pathlib.Path(__file__).resolve().parents[3]
BUNDLED = REPO / 'data' / 'juggling_demonstrations'
TASK = REPO / 'motion_model' / 'config' / 'juggling_task.yaml'


def _script():
    spec = importlib.util.spec_from_file_location('make_demo_bag',
                                                  REPO / 'scripts' / 'make_demo_bag.py')
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _files(path):
    return {f.name: f.read_bytes() for f in sorted(path.iterdir())}


def test_the_generator_is_deterministic(tmp_path):
    script = _script()
    for run, seed in (('a', 3), ('b', 3), ('c', 4)):
        script.make_bag(tmp_path / run / 'demo', seed=seed, cycles=2)
    first = _files(tmp_path / 'a' / 'demo')
    assert set(first) == {'metadata.yaml', 'demo.mcap'}
    assert _files(tmp_path / 'b' / 'demo') == first
    assert _files(tmp_path / 'c' / 'demo')['demo.mcap'] != first['demo.mcap']


def test_the_committed_bag_is_what_its_command_makes(tmp_path):
    recording = bag.read_recording(BUNDLED)
    custom = recording.custom_data
    assert custom['command'] == (f"python scripts/make_demo_bag.py --seed {custom['seed']} "
                                 f"--cycles {custom['cycles']} --rate {custom['rate_hz']}")
    assert sum(f.stat().st_size for f in BUNDLED.iterdir()) < 5 * 1024 * 1024
    regenerated = tmp_path / 'juggling_demonstrations'
    _script().make_bag(regenerated, seed=int(custom['seed']), cycles=int(custom['cycles']),
                       rate_hz=float(custom['rate_hz']))
    again = bag.read_recording(regenerated)
    # Byte for byte only on a CPU like the one that made it: numpy's SIMD paths differ in the
    # last bit between CPUs (AVX-512 or not), and the simulated ball flights amplify that
    # until, some 40 s in, an event lands on another sample (and a planted outlier on another
    # cycle).  So: the same recording settings, the same samples to a micrometre and the same
    # outliers planted in its first 10 s, and the same length to a few samples per cycle.
    stale = 'the bundled bag is stale: run ' + custom['command']
    assert {k: v for k, v in again.custom_data.items() if k != 'outliers'} == \
        {k: v for k, v in custom.items() if k != 'outliers'}, stale
    assert (again.pose_topic, again.events_topic, again.frame_id) == \
        (recording.pose_topic, recording.events_topic, recording.frame_id), stale
    first = int(10.0 * float(custom['rate_hz']))
    assert np.array_equal(again.times[:first], recording.times[:first]), stale
    assert np.max(np.abs(again.positions[:first] - recording.positions[:first])) < 1e-6, stale

    def planted_early(data):
        # Later outliers land on other cycles once the flights have drifted apart.
        return [o for o in json.loads(data['outliers']) if o['end_s'] < 10.0]

    assert planted_early(custom), 'the bundled bag should plant outliers in its first 10 s'
    assert planted_early(again.custom_data) == planted_early(custom), stale
    assert abs(len(again.times) - len(recording.times)) <= 0.02 * len(recording.times), stale


@pytest.fixture(scope='module')
def trained():
    return training.train_files([BUNDLED], TASK, progress=False)


def test_it_has_40_to_60_examples_per_phase_at_the_tracker_rate(trained):
    recording = bag.read_recording(BUNDLED)
    assert 1.0 / (recording.times[1] - recording.times[0]) == pytest.approx(240.0, rel=1e-6)
    for name, phase in trained.phases.items():
        assert 40 <= len(phase.demos) <= 60, name
        assert 40 <= len(phase.kept), name


def test_exactly_the_planted_outliers_are_excluded(trained):
    truth = json.loads(bag.read_recording(BUNDLED).custom_data['outliers'])
    assert truth, 'the bundled bag should hold a few realistic outliers'
    for name, phase in trained.phases.items():
        spoiled = {i for i, source in enumerate(phase.sources)
                   for t in truth if t['phase'] == name
                   and t['start_s'] < source.end_s and t['end_s'] > source.start_s}
        excluded = {e.index for e in phase.exclusions}
        # The README says exactly these: no planted outlier kept, no clean one excluded.
        assert excluded == spoiled, (name, spoiled, excluded)
    assert sum(len(phase.exclusions) for phase in trained.phases.values()) == len(truth) == 6


def _outside(model, stats):
    """List the entries of the model's F outside the 95% intervals of ``stats`` (non-exact)."""
    outside = []
    for c in stats.coefficients:
        if not c.exact:
            row = model.regression[c.index, stats.variable_names.index(c.variable)]
            bad = (row < c.ci_low) | (row > c.ci_high)
            outside += [(c.variable, c.index, term) for term, b in zip(c.terms, bad) if b]
    return outside


def test_a_plain_fit_is_pushed_out_of_the_screened_models_intervals(trained):
    plain = training.train_files([BUNDLED], TASK, progress=False, robust=False)
    for name, phase in trained.phases.items():
        model = phase.model
        # The screened model is fitted on the kept demonstrations only (the clean ones).
        assert model.training.coefficients.shape[0] == len(phase.kept) == 50 - len(
            phase.exclusions)
        stats = phase_statistics(model.training.coefficients, model.training.conditions,
                                 variable_names=model.variable_names,
                                 condition_names=model.condition_names)
        assert _outside(model, stats) == [], name   # its own estimate: the intervals' centre
        # The paper's plain regression on all 50, outliers included, is pushed out of them.
        assert len(_outside(plain.phases[name].model, stats)) >= 1, name


def test_the_toss_release_velocity_is_recorded_for_the_constraint(trained):
    constraint = trained.task_model.extra['constraints']['toss']
    assert 2.5 <= constraint['final_velocity']['z'] <= 3.5
    # The ball goes to the left (-x), where the catch is.
    assert -0.5 <= constraint['final_velocity']['x'] < 0.0
    assert constraint['free_conditions'] == ['end.x', 'end.z', 'duration']
