"""TaskModel: the versioned JSON model file, its round trip, size, and every kind of bad file."""

import base64
import json

from motion_model.core import FORMAT_VERSION, InputError, ModelFileError, PhaseModel, TaskModel
import numpy as np
from numpy.testing import assert_array_equal
import pytest


def demos_for(d, n, seed, m=200):
    rng = np.random.default_rng(seed)
    demos = []
    for _ in range(n):
        duration = rng.uniform(0.5, 1.0)
        t = np.sort(np.concatenate([[0.0, duration], rng.uniform(0, duration, m - 2)]))
        start, end = rng.normal(size=d), rng.normal(size=d)
        tau = t / duration
        y = start + np.outer(tau, end - start) + 0.05 * np.outer(np.sin(np.pi * tau),
                                                                 rng.normal(size=d))
        demos.append((t, y + 1e-3 * rng.normal(size=y.shape)))
    return demos


def task(n=12, d=2, n_h=6, phases=('toss', 'down')):
    names = ('x', 'z', 'y')[:d]
    models = [PhaseModel(n_harmonics=n_h, variable_names=names, name=ph,
                         duration_regression=(k == 0), ridge='auto' if k else 0.0)
              .fit(demos_for(d, n, seed=k)) for k, ph in enumerate(phases)]
    return TaskModel(models, name='juggling', source='unit test', extra={'seed': 0})


@pytest.fixture(scope='module')
def saved(tmp_path_factory):
    path = tmp_path_factory.mktemp('model') / 'model.json'
    model = task()
    model.save(path, include_training=True)
    return model, path


def test_round_trip_reproduces_every_phase_bit_for_bit(saved):
    model, path = saved
    loaded = TaskModel.load(path)
    assert loaded.phase_names == ('toss', 'down')
    assert (loaded.name, loaded.source, loaded.created, loaded.package_version, loaded.extra) \
        == (model.name, model.source, model.created, model.package_version, model.extra)
    for name in model:
        a, b = model[name], loaded[name]
        assert_array_equal(a.regression, b.regression)
        assert (a.variable_names, a.condition_names, a.n_harmonics, a.n_samples, a.ridge,
                a.ridge_strength) == (b.variable_names, b.condition_names, b.n_harmonics,
                                      b.n_samples, b.ridge, b.ridge_strength)
        assert_array_equal(a.training.conditions, b.training.conditions)
        assert_array_equal(a.training.durations, b.training.durations)
        assert_array_equal(a.training.coefficients, b.training.coefficients)
        q = a.training.conditions_mean
        ta, tb = a.generate(q, rate_hz=100.0), b.generate(q, rate_hz=100.0)
        assert_array_equal(ta.positions, tb.positions)
        assert_array_equal(ta.velocities, tb.velocities)
        assert ta.duration == tb.duration
    assert loaded['toss'].duration_coefficients is not None
    assert loaded['down'].duration_coefficients is None


def test_file_carries_the_training_metadata(saved):
    _, path = saved
    doc = json.loads(path.read_text())
    assert doc['format_version'] == FORMAT_VERSION
    assert set(doc['metadata']) == {'name', 'source', 'created', 'package_version', 'extra'}
    phase = doc['phases'][0]
    assert phase['n_harmonics'] == 6 and phase['n_samples'] == 200
    assert phase['training']['n'] == 12
    assert np.array(phase['regression']).shape == (8, 2, 5)
    assert np.array(phase['training']['conditions_cov']).shape == (4, 4)


def test_training_coefficients_are_optional(tmp_path):
    model = task(phases=('toss',))
    model.save(tmp_path / 'small.json')
    loaded = TaskModel.load(tmp_path / 'small.json')
    assert loaded['toss'].training.coefficients is None
    assert_array_equal(loaded['toss'].training.conditions, model['toss'].training.conditions)


def test_four_phase_model_file_is_under_100_kb(tmp_path):
    # The benchmark's size: 60 demonstrations x 3 variables, N = 20, four phases.
    model = task(n=60, d=3, n_h=20, phases=('toss', 'down', 'catch', 'return'))
    model.save(tmp_path / 'four.json')
    size = (tmp_path / 'four.json').stat().st_size
    assert size < 100_000, size


def test_unknown_phase_names_the_known_ones(saved):
    model, _ = saved
    with pytest.raises(InputError, match=r"unknown phase 'catch'.*\('toss', 'down'\)"):
        model['catch']


def edit(path, tmp_path, change):
    doc = json.loads(path.read_text())
    change(doc)
    out = tmp_path / 'edited.json'
    out.write_text(json.dumps(doc))
    return out


def set_version(doc):
    doc['format_version'] = FORMAT_VERSION + 1


def set_format(doc):
    doc['format'] = 'something.else'


def drop_row(doc):
    doc['phases'][0]['regression'].pop()


def ragged(doc):
    doc['phases'][1]['regression'][0][0].pop()


def string_number(doc):
    doc['phases'][0]['regression'][0][0][0] = '1.0'


def bool_int(doc):
    doc['phases'][0]['n_harmonics'] = True


def missing_field(doc):
    del doc['phases'][0]['training']['durations']


def extra_field(doc):
    doc['phases'][0]['colour'] = 'blue'


def negative_duration(doc):
    doc['phases'][0]['training']['durations'][0] = -1.0


def wrong_names(doc):
    doc['phases'][0]['condition_names'].pop()


def duplicate_phase(doc):
    doc['phases'].append(doc['phases'][0])


def phases_not_list(doc):
    doc['phases'] = {}


@pytest.mark.parametrize('change, match', [
    (set_version, 'format_version 5 is not supported.*reads format_version 1 and 2 and 3 and 4'),
    (set_format, "format is 'something.else'"),
    (drop_row, r"phase 'toss'\)\.regression: expected an array of shape \(8, 2, 5\)"),
    (ragged, r"phase 'down'\)\.regression: expected an array of shape"),
    (string_number, "expected finite numbers, found '1.0'"),
    (bool_int, r'n_harmonics: expected an integer >= 0, got True'),
    (missing_field, r"training: missing field\(s\) \['durations'\]"),
    (extra_field, r"unexpected field\(s\) \['colour'\]"),
    (negative_duration, 'durations must all be > 0'),
    (wrong_names, r'regression: expected an array of shape \(8, 2, 4\)'),
    (duplicate_phase, "phase 'toss' appears twice"),
    (phases_not_list, 'phases must be a list'),
])
def test_schema_violations_raise_model_file_error(saved, tmp_path, change, match):
    _, path = saved
    with pytest.raises(ModelFileError, match=match):
        TaskModel.load(edit(path, tmp_path, change))


def test_truncated_file(saved, tmp_path):
    _, path = saved
    text = path.read_text()
    cut = tmp_path / 'cut.json'
    cut.write_text(text[:len(text) // 2])
    with pytest.raises(ModelFileError, match=r"cut.json': not valid JSON \(truncated or corrupt"):
        TaskModel.load(cut)


def test_corrupt_files(tmp_path):
    (tmp_path / 'bin.json').write_bytes(b'\x89PNG\r\n\x1a\n\x00\xff')
    with pytest.raises(ModelFileError, match='cannot read'):
        TaskModel.load(tmp_path / 'bin.json')
    (tmp_path / 'list.json').write_text('[1, 2, 3]')
    with pytest.raises(ModelFileError, match='expected an object, got list'):
        TaskModel.load(tmp_path / 'list.json')
    (tmp_path / 'empty.json').write_text('')
    with pytest.raises(ModelFileError, match='not valid JSON'):
        TaskModel.load(tmp_path / 'empty.json')


def test_non_finite_numbers_are_refused(saved, tmp_path):
    _, path = saved
    text = path.read_text().replace('"ridge_strength":0.0', '"ridge_strength":NaN', 1)
    assert 'NaN' in text
    bad = tmp_path / 'nan.json'
    bad.write_text(text)
    with pytest.raises(ModelFileError, match='non-finite number NaN'):
        TaskModel.load(bad)


def test_missing_file(tmp_path):
    with pytest.raises(ModelFileError, match="cannot read model file '.*nope.json'"):
        TaskModel.load(tmp_path / 'nope.json')


def test_unwritable_destination(tmp_path):
    with pytest.raises(ModelFileError, match='cannot write model file'):
        task(phases=('toss',)).save(tmp_path / 'no' / 'such' / 'dir.json')


def test_save_replaces_atomically(saved, tmp_path):
    model, _ = saved
    target = tmp_path / 'm.json'
    model.save(target)
    model.save(target)
    assert [p.name for p in tmp_path.iterdir()] == ['m.json']


def test_only_fitted_unique_phases():
    with pytest.raises(InputError, match='expected a fitted PhaseModel'):
        TaskModel([PhaseModel(name='toss')])
    m = task(phases=('toss',))
    with pytest.raises(InputError, match="phase 'toss' is already in task"):
        m.add(m['toss'])


def test_training_coefficients_are_packed_exactly(saved):
    model, path = saved
    packed = json.loads(path.read_text())['phases'][0]['training']['coefficients']
    assert set(packed) == {'dtype', 'shape', 'data'}
    assert packed['dtype'] == '<f8' and packed['shape'] == [12, 8, 2]
    raw = base64.b64decode(packed['data'])
    expected = model['toss'].training.coefficients
    assert_array_equal(np.frombuffer(raw, dtype='<f8').reshape(12, 8, 2), expected)
    assert len(packed['data']) == 4 * -(-expected.size * 8 // 3)


def pack_dtype(doc):
    doc['phases'][0]['training']['coefficients']['dtype'] = '>f8'


def pack_shape(doc):
    doc['phases'][0]['training']['coefficients']['shape'] = [12, 8, 3]


def pack_truncated(doc):
    packed = doc['phases'][0]['training']['coefficients']
    packed['data'] = packed['data'][:-8]


def pack_not_base64(doc):
    packed = doc['phases'][0]['training']['coefficients']
    packed['data'] = '*' + packed['data'][1:]


def pack_nan(doc):
    packed = doc['phases'][0]['training']['coefficients']
    values = np.frombuffer(base64.b64decode(packed['data']), dtype='<f8').copy()
    values[5] = np.nan
    packed['data'] = base64.b64encode(values.tobytes()).decode('ascii')


def strength_word(doc):
    doc['phases'][1]['ridge_strengths'][0][0] = 'lots'


def strength_negative(doc):
    doc['phases'][0]['ridge_strength'] = -1.0


@pytest.mark.parametrize('change, match', [
    (pack_dtype, r"coefficients\.dtype: expected '<f8' \(little-endian float64\), got '>f8'"),
    (pack_shape, r'coefficients\.shape: expected \[12, 8, 2\], got \[12, 8, 3\]'),
    (pack_truncated, r'coefficients\.data: 1530 bytes, expected 1536 .*truncated'),
    (pack_not_base64, r'coefficients\.data: not valid base64'),
    (pack_nan, r'coefficients: expected finite numbers, found nan at \[0, 2, 1\]'),
    (strength_word, r"ridge_strengths: expected a finite number >= 0 or 'inf', got 'lots'"),
    (strength_negative, r"ridge_strength: expected a finite number >= 0 or 'inf', got -1.0"),
])
def test_bad_packed_arrays_and_strengths_raise(saved, tmp_path, change, match):
    _, path = saved
    with pytest.raises(ModelFileError, match=match):
        TaskModel.load(edit(path, tmp_path, change))


def test_infinite_ridge_strengths_round_trip(tmp_path):
    rng = np.random.default_rng(3)
    demos = [(np.linspace(0.0, 1.0, 50), rng.normal(size=(50, 2))) for _ in range(10)]
    unrelated = rng.normal(size=(10, 2))
    model = PhaseModel(n_harmonics=4, ridge='loo-coefficient', name='noise').fit(demos, unrelated)
    # Pure noise: the conditions say nothing about the curves, and most coefficients fall
    # back to their means (7 of 12 with this seed), the others to strong ridges.
    assert np.isinf(model.ridge_strengths).sum() == 7
    assert np.all(model.ridge_strengths >= 0.3 * 10)
    TaskModel([model]).save(tmp_path / 'inf.json')
    assert '"inf"' in (tmp_path / 'inf.json').read_text()
    loaded = TaskModel.load(tmp_path / 'inf.json')['noise']
    assert_array_equal(loaded.ridge_strengths, model.ridge_strengths)
    assert loaded.ridge_strength == model.ridge_strength
    assert_array_equal(loaded.regression, model.regression)


def test_version_1_files_still_load(saved, tmp_path):
    model, path = saved

    def to_version_1(doc):
        # Version 1: one finite strength, no per-coefficient strengths, P_i as nested lists.
        doc['format_version'] = 1
        for phase, name in zip(doc['phases'], model):
            del phase['ridge_strengths']
            del phase['residual_factor']
            del phase['regression_directions']
            phase['ridge_strength'] = 0.25
            phase['training']['coefficients'] = model[name].training.coefficients.tolist()
    loaded = TaskModel.load(edit(path, tmp_path, to_version_1))
    for name in model:
        a, b = model[name], loaded[name]
        assert_array_equal(a.regression, b.regression)
        assert_array_equal(a.training.coefficients, b.training.coefficients)
        assert b.ridge_strength == 0.25
        assert_array_equal(b.ridge_strengths, np.full(a.regression.shape[:2], 0.25))
