"""The regression F = P Q~^+ (eq. 6), its ridge variant, and the checks of the conditions."""

from motion_model.core import augment, check_conditions, ConditionError, fit_regression, \
    InputError, loo_scores
from motion_model.core.regression import loo_errors, RIDGE_GRID
import numpy as np
from numpy.testing import assert_allclose, assert_array_equal
import pytest
from scipy import stats


def linear_data(n=40, q=4, k=12, noise=0.0, seed=0):
    rng = np.random.default_rng(seed)
    f_true = rng.normal(size=(k, q + 1))
    conditions = rng.normal(size=(n, q)) * [1.0, 0.5, 2.0, 0.1][:q] + 0.3
    targets = augment(conditions) @ f_true.T + noise * rng.normal(size=(n, k))
    return f_true, conditions, targets


def test_noise_free_linear_data_recovers_f_exactly():
    f_true, q, p = linear_data()
    fit = fit_regression(p, q, ridge=0.0)
    assert fit.ridge == 0.0
    assert_allclose(fit.regression, f_true, atol=1e-12)


def test_ridge_zero_is_the_papers_pseudo_inverse_bit_for_bit():
    _, q, p = linear_data(noise=0.1)
    q_tilde = np.vstack([q.T, np.ones(q.shape[0])])       # (q + 1, n) as in eq. 6
    expected = p.T @ np.linalg.pinv(q_tilde)
    assert_array_equal(fit_regression(p, q, 0.0).regression, expected)


def test_pseudo_inverse_agrees_with_an_independent_least_squares():
    _, q, p = linear_data(noise=0.1, seed=3)
    independent = np.linalg.lstsq(augment(q), p, rcond=None)[0].T
    assert_allclose(fit_regression(p, q).regression, independent, atol=1e-12)


def test_true_f_lies_within_the_95_percent_intervals_under_noise():
    f_true, q, p = linear_data(n=50, q=3, k=40, noise=0.05, seed=1)
    f_hat = fit_regression(p, q).regression
    x = augment(q)
    n, m = x.shape
    resid = p - x @ f_hat.T
    sigma2 = (resid ** 2).sum(axis=0) / (n - m)               # per target
    se = np.sqrt(np.outer(sigma2, np.diag(np.linalg.inv(x.T @ x))))
    half = stats.t.ppf(0.975, n - m) * se
    covered = np.abs(f_hat - f_true) <= half
    # 160 intervals at 95%: the count covered lies in the central 99.9% of Binomial(160, 0.95),
    # [142, 159]; too wide intervals cover all 160, too narrow ones fewer than 142.
    low, high = stats.binom.ppf([0.0005, 0.9995], covered.size, 0.95)
    assert (covered.size, low, high) == (160, 142, 159)
    assert low <= covered.sum() <= high
    assert not np.allclose(f_hat, f_true, atol=1e-6)          # the noise does matter


def test_ridge_shrinks_slopes_and_leaves_the_intercept_unpenalised():
    _, q, p = linear_data(noise=0.1)
    slopes = [np.linalg.norm(fit_regression(p, q, lam).regression[:, :-1] * q.std(axis=0))
              for lam in (0.0, 1.0, 10.0, 100.0)]
    assert all(b < a for a, b in zip(slopes, slopes[1:]))
    huge = fit_regression(p, q, 1e12).regression
    assert_allclose(huge[:, :-1], 0.0, atol=1e-8)
    # All slopes gone, the unpenalised intercept is the mean of the targets.
    assert_allclose(huge[:, -1], p.mean(axis=0), atol=1e-8)


def brute_force_loo(p, q, lam):
    z = (q - q.mean(axis=0)) / q.std(axis=0)
    total = 0.0
    for i in range(q.shape[0]):
        keep = np.arange(q.shape[0]) != i
        x = np.hstack([np.ones((keep.sum(), 1)), z[keep]])
        penalty = lam * np.eye(x.shape[1])
        penalty[0, 0] = 0.0
        beta = np.linalg.solve(x.T @ x + penalty, x.T @ p[keep])
        total += float(((p[i] - np.concatenate([[1.0], z[i]]) @ beta) ** 2).sum())
    return total


def test_closed_form_leave_one_out_matches_refitting():
    _, q, p = linear_data(n=15, q=3, k=5, noise=0.2, seed=2)
    lams = np.array([0.0, 0.3, 3.0, 30.0])
    closed = loo_scores(p, q, lams)
    assert_allclose(closed, [brute_force_loo(p, q, lam) for lam in lams], rtol=1e-9)


def test_loo_coefficient_ridge_picks_each_outputs_smallest_leave_one_out_error():
    _, q, p = linear_data(n=12, q=4, k=30, noise=1.0, seed=4)
    fit = fit_regression(p, q, 'loo-coefficient')
    n = q.shape[0]
    grid = RIDGE_GRID * n
    # Independently: each output's error by refitting, and the leave-one-out mean at infinity.
    errors = np.array([[brute_force_loo(p[:, [k]], q, lam) for k in range(p.shape[1])]
                       for lam in grid[:-1]])
    mean_only = ((p - p.mean(axis=0)) * n / (n - 1)) ** 2
    errors = np.vstack([errors, mean_only.sum(axis=0)])
    assert_allclose(fit.strengths, grid[np.argmin(errors, axis=0)])
    assert len(set(fit.strengths)) > 3                  # the outputs do choose differently
    assert fit.ridge == np.median(fit.strengths)
    for k in range(p.shape[1]):
        alone = fit_regression(p[:, k], q, float(fit.strengths[k])).regression[0] \
            if np.isfinite(fit.strengths[k]) else np.append(np.zeros(4), p[:, k].mean())
        assert_allclose(fit.regression[k], alone, atol=1e-12)


def test_closed_form_leave_one_out_per_output_and_at_infinity():
    _, q, p = linear_data(n=15, q=3, k=5, noise=0.2, seed=2)
    lams = np.array([0.0, 3.0, np.inf])
    errors = loo_errors(p, q, lams)
    assert errors.shape == (3, 5)
    for k in range(5):
        assert_allclose(errors[:2, k], [brute_force_loo(p[:, [k]], q, lam) for lam in lams[:2]],
                        rtol=1e-9)
    # Infinite strength: the mean of the other n - 1 demonstrations predicts each one.
    n = q.shape[0]
    loo_mean = [(p[i] - np.delete(p, i, axis=0).mean(axis=0)) ** 2 for i in range(n)]
    assert_allclose(errors[2], np.sum(loo_mean, axis=0), rtol=1e-12)


def test_loo_coefficient_ridge_falls_back_to_the_mean_where_conditions_say_nothing():
    rng = np.random.default_rng(0)
    q = rng.normal(size=(12, 3))
    informative = q @ rng.normal(size=(3, 4)) + 0.05 * rng.normal(size=(12, 4))
    noise = rng.normal(size=(12, 4))
    constant = np.full((12, 1), 0.7)
    p = np.hstack([informative, noise, constant])
    fit = fit_regression(p, q, 'loo-coefficient', summary_columns=np.arange(4))
    assert np.all(fit.strengths[:4] < 0.1 * 12)
    # With this seed three of the four noise outputs are their means (chance lets the fourth
    # find a strength that predicts its 12 values a little better).
    mean_only = np.isinf(fit.strengths[4:8])
    assert mean_only.sum() == 3
    assert fit.strengths[8] == 0.0                      # constant: no slopes at any strength
    assert fit.ridge == np.median(fit.strengths[:4])
    # Infinite strength: no slopes, the intercept is the training mean.
    rows = 4 + np.flatnonzero(mean_only)
    assert_array_equal(fit.regression[rows, :-1], 0.0)
    assert_allclose(fit.regression[rows, -1], p[:, rows].mean(axis=0), rtol=1e-14)
    assert_allclose(fit.regression[8], [0.0, 0.0, 0.0, 0.7], atol=1e-15)


def test_auto_ridge_on_noise_free_data_barely_regularises():
    f_true, q, p = linear_data(seed=5)
    fit = fit_regression(p, q, 'auto')
    assert fit.ridge <= 1e-4 * q.shape[0]
    assert_allclose(fit.regression, f_true, atol=1e-3)


def test_ridge_setting_is_validated():
    _, q, p = linear_data()
    for bad in (-1.0, float('nan'), 'lots', True):
        with pytest.raises(InputError, match='ridge'):
            fit_regression(p, q, bad)


def test_too_few_demonstrations_message():
    q = np.random.default_rng(0).normal(size=(3, 4))
    with pytest.raises(ConditionError) as info:
        check_conditions(q, ('start.x', 'start.z', 'end.x', 'end.z'), 'catch')
    assert str(info.value) == \
        "phase 'catch': 3 demonstrations, need at least 5 (conditions + 1)"


def test_constant_condition_is_named():
    q = np.random.default_rng(0).normal(size=(10, 3))
    q[:, 1] = 0.25
    with pytest.raises(ConditionError,
                       match="condition 'start.z' is constant across demonstrations"):
        check_conditions(q, ('start.x', 'start.z', 'end.x'), 'toss')


def test_linearly_dependent_condition_is_named():
    q = np.random.default_rng(0).normal(size=(10, 3))
    q[:, 2] = 2.0 * q[:, 0] - q[:, 1] + 1.0
    with pytest.raises(ConditionError, match="'a' is a linear combination") as info:
        check_conditions(q, ('a', 'b', 'c'), 'down')
    assert 'rank 3, need 4' in str(info.value)


@pytest.mark.parametrize('q, names, match', [
    (np.array([[0.0, np.nan]] * 4), ('a', 'b'), "condition 'b' of demonstration 0 is NaN"),
    (np.zeros((4, 2, 1)), ('a', 'b'), r'shape \(n, q\)'),
    (np.zeros((4, 3)), ('a', 'b'), '3 columns but 2 condition names'),
])
def test_bad_conditions_raise(q, names, match):
    with pytest.raises(ConditionError, match=match):
        check_conditions(q, names, 'p')


def test_rows_must_match_the_demonstrations():
    with pytest.raises(ConditionError, match='5 rows of conditions for 6 demonstrations'):
        check_conditions(np.random.default_rng(0).normal(size=(5, 1)), ('a',), 'p', 6)


def test_no_conditions_regresses_the_mean():
    p = np.random.default_rng(0).normal(size=(7, 3))
    fit = fit_regression(p, np.zeros((7, 0)))
    assert fit.regression.shape == (3, 1)
    assert_allclose(fit.regression[:, 0], p.mean(axis=0), atol=1e-14)


# -- few demonstrations and degenerate conditions (a ridge > 0) --------------------------------

def test_degenerate_conditions_are_refused_for_ridge_zero_and_accepted_otherwise():
    names = ('start.x', 'start.z', 'end.x', 'end.z')
    q = np.random.default_rng(1).normal(size=(3, 4))
    assert_array_equal(check_conditions(q, names, 'catch', full_rank=False), q)
    q[:, 2] = 0.5
    assert_array_equal(check_conditions(q, names, 'catch', full_rank=False), q)
    with pytest.raises(ConditionError, match="phase 'catch': no demonstrations"):
        check_conditions(np.zeros((0, 4)), names, 'catch', full_rank=False)
    q[1, 1] = np.nan
    with pytest.raises(ConditionError, match="'start.z' of demonstration 1 is NaN"):
        check_conditions(q, names, 'catch', full_rank=False)


def test_directions_a_chosen_strength_is_fitted_with():
    from motion_model.core.regression import chosen_directions, condition_directions
    assert [chosen_directions(n, 4) for n in (1, 2, 3, 4, 5, 6, 9)] == [0, 0, 1, 2, 3, 4, 4]
    q = np.random.default_rng(2).normal(size=(10, 3))
    q[:, 1] = 7.0
    dirs = condition_directions(q)
    assert dirs.rank == 2 and dirs.used == 2
    # The constant condition: exact zeros in the directions, scaled like the others.
    assert_array_equal(dirs.vt[:, 1], 0.0)
    assert dirs.scale[1] == pytest.approx(np.sqrt(np.mean(q[:, [0, 2]].std(axis=0) ** 2)))
    assert condition_directions(q, 1).used == 1
    assert condition_directions(q[:1]).rank == 0


def test_one_demonstration_is_its_own_mean_at_any_strength():
    p = np.random.default_rng(3).normal(size=(1, 5))
    q = np.array([[0.3, -0.2]])
    for ridge in ('auto', 'loo', 'gcv', 'evidence-pooled', 0.5):
        fit = fit_regression(p, q, ridge)
        assert_array_equal(fit.regression[:, :2], 0.0)
        assert_array_equal(fit.regression[:, 2], p[0])
        assert fit.directions == 0
    assert np.all(np.isinf(fit_regression(p, q, 'auto').strengths))


@pytest.mark.parametrize('degenerate', ['constant', 'dependent', 'few'])
def test_a_fixed_ridge_on_degenerate_conditions_is_the_bayesian_posterior(degenerate):
    # Slopes and predictive factor against the normal equations of the ridge on the
    # standardised conditions, (Z^T Z + lambda I)^-1, which the prior keeps invertible.
    from motion_model.core.regression import condition_directions, Predictive
    rng = np.random.default_rng(4)
    q = rng.normal(size=(8, 3)) + 1.0
    if degenerate == 'constant':
        q[:, 0] = 2.0
    elif degenerate == 'dependent':
        q[:, 2] = q[:, 0] - 2.0 * q[:, 1]
    else:
        q = q[:3]
    n = q.shape[0]
    p = rng.normal(size=(n, 4))
    lam = 0.7
    fit = fit_regression(p, q, lam)
    dirs = condition_directions(q)
    z = (q - dirs.mean) / dirs.scale
    gram = z.T @ z + lam * np.eye(3)
    slopes = np.linalg.solve(gram, z.T @ (p - p.mean(axis=0))) / dirs.scale[:, None]
    assert_allclose(fit.regression[:, :3], slopes.T, atol=1e-12)
    assert_allclose(fit.regression[:, 3], p.mean(axis=0) - dirs.mean @ slopes, atol=1e-12)
    new = q.mean(axis=0) + np.array([0.4, -0.3, 0.2])
    w = (new - dirs.mean) / dirs.scale
    predictive = Predictive(q, fit.strengths, fit.residual_factor, fit.directions)
    assert_allclose(predictive.factors(new), 1.0 + 1.0 / n + w @ np.linalg.solve(gram, w),
                    rtol=1e-12)
    assert np.all(predictive.dof > 0.0)


def test_the_sub_model_is_the_ridge_on_the_leading_directions():
    # n = q + 1: a chosen strength uses the n - 2 leading directions, whose predictive factor
    # is the ridge's on the design projected onto them (the prior alone elsewhere).
    from motion_model.core.regression import condition_directions, Predictive
    rng = np.random.default_rng(5)
    q = rng.normal(size=(4, 3))
    p = q @ rng.normal(size=(3, 6)) + 0.3 * rng.normal(size=(4, 6))
    fit = fit_regression(p, q, 'evidence-pooled')
    assert fit.directions == 2
    lam = float(fit.strengths[0])
    assert np.isfinite(lam) and np.all(fit.strengths == lam)
    dirs = condition_directions(q)
    z = (q - dirs.mean) / dirs.scale
    v = dirs.vt[:2].T
    projected = z @ v @ v.T
    gram = projected.T @ projected + lam * np.eye(3)
    slopes = np.linalg.solve(gram, projected.T @ (p - p.mean(axis=0))) / dirs.scale[:, None]
    assert_allclose(fit.regression[:, :3], slopes.T, atol=1e-10)
    new = np.array([0.5, 1.5, -1.0])
    w = (new - dirs.mean) / dirs.scale
    predictive = Predictive(q, fit.strengths, fit.residual_factor, fit.directions)
    assert_allclose(predictive.factors(new), 1.0 + 1.0 / 4 + w @ np.linalg.solve(gram, w),
                    rtol=1e-10)
    assert_allclose(predictive.dof, 3.0 - (dirs.s[:2] ** 2 / (dirs.s[:2] ** 2 + lam)).sum())
