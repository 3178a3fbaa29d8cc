"""Outlier-robust fitting: fumbles and glitches are excluded, and the model does not bend."""

import re

from motion_model.core import PhaseModel
from motion_model.core.statistics import phase_statistics
from motion_model.training.screening import robust_fit, screen_coefficients
import numpy as np
import pytest
from reach_task import HOME, reach

CONDITIONS = ('start.x', 'start.z', 'end.x', 'end.z')


def _demos(n, seed):
    """Make reaches from near HOME to random targets: demos (t, y (m, 2)), conditions (n, 4)."""
    rng = np.random.default_rng(seed)
    demos, conditions = [], []
    for _ in range(n):
        start = HOME + rng.normal(scale=[0.02, 0.0, 0.02])
        end = np.array([0.0, 0.0, 0.6]) + rng.normal(scale=[0.08, 0.0, 0.08])
        t, p = reach(start, end, 0.5 + 0.3 * rng.random(), rng)
        y = p[:, [0, 2]] + rng.normal(scale=3e-4, size=(t.size, 2))
        demos.append((t, y))
        conditions.append(np.concatenate([y[0], y[-1]]))
    return demos, np.array(conditions)


def _fumble(demo):
    """Spoil a demonstration: the hand swings back and forth sideways halfway through."""
    t, y = demo
    s = t / t[-1]
    y = y.copy()
    y[:, 0] += 0.06 * np.sin(np.pi * s) ** 2 * np.sin(3 * np.pi * s)
    return t, y


def _glitch(demo, at=0.4, size=0.05):
    """Add a tracker glitch: four samples 5 cm off in z."""
    t, y = demo
    y = y.copy()
    k = int(at * t.size)
    y[k:k + 4, 1] += size
    return t, y


def _model():
    return PhaseModel(n_harmonics=8, variable_names=('x', 'z'), condition_names=CONDITIONS,
                      name='out')


def _outside(model, stats):
    """List the entries of the model's F outside the 95% intervals of ``stats`` (non-exact)."""
    regression = model.regression
    outside = []
    for c in stats.coefficients:
        if c.exact:
            continue
        j = stats.variable_names.index(c.variable)
        row = regression[c.index, j]
        bad = (row < c.ci_low) | (row > c.ci_high)
        outside += [(c.variable, c.index, term) for term, b in zip(c.terms, bad) if b]
    return outside


@pytest.fixture(scope='module')
def clean():
    demos, conditions = _demos(50, seed=0)
    model = _model().fit(demos, conditions)
    stats = phase_statistics(model.training.coefficients, conditions, variable_names=('x', 'z'),
                             condition_names=CONDITIONS)
    return demos, conditions, model, stats


def test_clean_demonstrations_are_all_kept(clean):
    demos, conditions, model, _ = clean
    result = robust_fit(_model(), demos, conditions, phase='out')
    assert result.exclusions == ()
    assert result.included_indices == tuple(range(50))
    np.testing.assert_array_equal(result.model.regression, model.regression)
    assert result.screening.screened and np.all(result.screening.scores < 3.5)


def test_fumbles_and_glitches_are_excluded_and_the_model_stays_in_its_intervals(clean):
    demos, conditions, model, stats = clean
    extra_demos, extra_conditions = _demos(4, seed=1)
    bad = [_fumble(extra_demos[0]), _fumble(extra_demos[1]), _glitch(extra_demos[2]),
           _glitch(extra_demos[3], at=0.7)]
    all_demos = demos + bad
    all_conditions = np.vstack([conditions, [np.concatenate([y[0], y[-1]]) for _, y in bad]])

    result = robust_fit(_model(), all_demos, all_conditions, phase='out')
    excluded = {e.index: e for e in result.exclusions}
    assert set(excluded) == {50, 51, 52, 53}
    assert excluded[50].kind == excluded[51].kind == 'shape'
    assert excluded[52].kind == excluded[53].kind == 'glitch'
    assert re.search(r'around tau = 0\.4[01] ', excluded[52].message)
    assert excluded[50].worst_coefficient.startswith('x ')
    assert excluded[52].worst_coefficient.startswith('z ')
    for e in excluded.values():
        assert e.score > 3.5 and 'off the regression hyperplane' in e.message
    assert _outside(result.model, stats) == []

    # The paper's plain regression on the same data is pushed out of the intervals.
    plain = _model().fit(all_demos, all_conditions)
    assert len(_outside(plain, stats)) >= 3


def test_unusable_demonstrations_are_excluded_with_the_models_reason(clean):
    demos, conditions, model, _ = clean
    t, y = demos[0]
    broken = (t, np.where(np.arange(t.size)[:, None] == 5, np.nan, y))
    result = robust_fit(_model(), [broken] + demos[1:], conditions, phase='out')
    assert [(e.index, e.kind) for e in result.exclusions] == [(0, 'unusable')]
    assert "phase 'out', demonstration 0: sample 5 of variable 0 is NaN" \
        in result.exclusions[0].message
    assert 0 not in result.included_indices and len(result.included_indices) == 49


def test_at_most_max_fraction_is_excluded(clean):
    demos, conditions, model, _ = clean
    coefficients = model.training.coefficients.copy()
    rng = np.random.default_rng(3)
    # 15 of 50 demonstrations off the hyperplane, increasingly far.
    sizes = 0.002 * np.arange(1, 16)
    coefficients[:15, 2:] += rng.normal(size=coefficients[:15, 2:].shape) * sizes[:, None, None]
    screening = screen_coefficients(coefficients, conditions, max_fraction=0.2)
    assert np.count_nonzero(~screening.included) == 10
    assert any('only the worst 10 (20% at most)' in note for note in screening.notes)
    assert sorted(e.index for e in screening.exclusions) == list(range(5, 15))


def test_too_few_demonstrations_are_not_screened(clean):
    _, conditions, model, _ = clean
    screening = screen_coefficients(model.training.coefficients[:11], conditions[:11])
    assert not screening.screened and screening.included.all()
    assert 'too few to screen' in screening.notes[0]


def test_model_given_is_not_changed(clean):
    demos, conditions, _, _ = clean
    model = _model()
    robust_fit(model, demos, conditions)
    assert not model.is_fitted


def _ridge_model(ridge):
    return PhaseModel(n_harmonics=8, variable_names=('x', 'z'), condition_names=CONDITIONS,
                      name='out', ridge=ridge)


@pytest.mark.parametrize('outliers', [False, True])
def test_a_ridge_model_is_screened_as_and_fitted_once_as_the_model_is(clean, outliers):
    # The coefficients are screened from a copy fitted without the ridge; the model returned is
    # the ridge's fit on the kept demonstrations, and the screening is the same as on the
    # ridge's own coefficients.
    demos, conditions, _, _ = clean
    if outliers:
        extra, _ = _demos(2, seed=1)
        bad = [_fumble(extra[0]), _glitch(extra[1])]
        demos = demos + bad
        conditions = np.vstack([conditions, [np.concatenate([y[0], y[-1]]) for _, y in bad]])
    result = robust_fit(_ridge_model('auto'), demos, conditions, phase='out')
    kept = list(result.included_indices)
    assert kept == list(range(50))      # the two spoilt ones out, when there are any
    direct = _ridge_model('auto').fit([demos[i] for i in kept], conditions[kept])
    assert result.model.ridge == 'auto'
    assert result.model.regression.tobytes() == direct.regression.tobytes()
    assert result.model.ridge_strengths.tobytes() == direct.ridge_strengths.tobytes()
    full = _ridge_model('auto').fit(demos, conditions)
    expected = screen_coefficients(full.training.coefficients, conditions,
                                   variable_names=('x', 'z'))
    np.testing.assert_array_equal(result.screening.included, expected.included)
    assert result.screening.distances.tobytes() == expected.distances.tobytes()


def test_a_ridge_model_with_too_few_demonstrations_for_the_plain_regression_fits(clean):
    # Three demonstrations for four conditions: the copy without the ridge cannot be fitted,
    # so the ridge's own fit gives the coefficients, as before.
    demos, conditions, _, _ = clean
    result = robust_fit(_ridge_model('auto'), demos[:3], conditions[:3], phase='out')
    direct = _ridge_model('auto').fit(demos[:3], conditions[:3])
    assert result.included_indices == (0, 1, 2)
    assert result.model.regression.tobytes() == direct.regression.tobytes()
