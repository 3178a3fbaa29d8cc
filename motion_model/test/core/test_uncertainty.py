"""Choosing the ridge strength jointly, and the predictive distribution of P and of the curve."""

import json

from motion_model.core import augment, fit_regression, NotFittedError, PhaseModel, TaskModel
from motion_model.core.basis import basis, tau_grid
from motion_model.core.phase_model import band_factor, coefficient_groups
from motion_model.core.regression import (evidence_scores, gcv_errors, Predictive,
                                          resolve_ridge, RIDGE_GRID, RIDGE_METHODS)
import numpy as np
from numpy.testing import assert_allclose, assert_array_equal
import pytest
from scipy import stats


def linear_data(n=12, q=2, k=6, noise=0.3, seed=0):
    rng = np.random.default_rng(seed)
    conditions = rng.normal(size=(n, q)) * np.linspace(1.0, 2.0, q) + 0.5
    f_true = rng.normal(size=(k, q + 1))
    targets = augment(conditions) @ f_true.T + noise * rng.normal(size=(n, k))
    return conditions, targets


def ridge_by_hand(y, q_mat, lam):
    """Ridge on standardised conditions, intercept unpenalised, by the normal equations."""
    z = (q_mat - q_mat.mean(axis=0)) / q_mat.std(axis=0)
    n, q = z.shape
    x = np.hstack([np.ones((n, 1)), z])
    penalty = np.diag([0.0] + [lam] * q)
    hat = x @ np.linalg.solve(x.T @ x + penalty, x.T)
    return hat @ y, hat


def test_gcv_matches_the_hat_matrix_computed_by_hand():
    q_mat, y = linear_data()
    lams = np.array([0.0, 0.3, 4.0, 50.0])
    got = gcv_errors(y, q_mat, lams)
    n = y.shape[0]
    for row, lam in zip(got, lams):
        fitted, hat = ridge_by_hand(y, q_mat, lam)
        rss = ((y - fitted) ** 2).sum(axis=0)
        assert_allclose(row, n * rss / (n - np.trace(hat)) ** 2, rtol=1e-10)


def test_evidence_matches_the_gaussian_marginal_likelihood_by_brute_force():
    q_mat, y = linear_data(n=9, k=3, seed=2)
    n = y.shape[0]
    z = (q_mat - q_mat.mean(axis=0)) / q_mat.std(axis=0)
    # An orthonormal basis of the space orthogonal to 1: the intercept integrated out.
    basis_c = np.linalg.svd(np.eye(n) - 1.0 / n, full_matrices=False)[0][:, :n - 1]
    lams = np.array([0.05, 1.0, 20.0])
    got = evidence_scores(y, q_mat, lams)
    for k in range(y.shape[1]):
        brute = []
        for lam in lams:
            cov = basis_c.T @ (np.eye(n) + z @ z.T / lam) @ basis_c
            r = basis_c.T @ y[:, k]
            # Maximise over sigma^2 numerically on a fine log grid around the closed form.
            s2 = np.exp(np.linspace(-8.0, 4.0, 20001))
            logpdf = [stats.multivariate_normal(np.zeros(n - 1), v * cov).logpdf(r)
                      for v in s2[::200]]
            best = s2[::200][int(np.argmax(logpdf))]
            fine = best * np.exp(np.linspace(-0.05, 0.05, 201))
            brute.append(max(stats.multivariate_normal(np.zeros(n - 1), v * cov).logpdf(r)
                             for v in fine))
        # Equal up to a constant that depends on neither lambda nor the data.
        assert_allclose(np.diff(got[:, k]), np.diff(brute), rtol=1e-5, atol=1e-6)


@pytest.mark.parametrize('method, score', [
    ('gcv', lambda y, q, grid: gcv_errors(y, q, grid).sum(axis=1)),
    ('evidence-pooled', lambda y, q, grid: -evidence_scores(y, q, grid).sum(axis=1)),
])
def test_a_group_shares_the_strength_of_its_summed_criterion(method, score):
    q_mat, y = linear_data(n=10, k=8, noise=1.0, seed=5)
    fit = fit_regression(y, q_mat, method)
    grid = RIDGE_GRID * y.shape[0]
    assert np.all(fit.strengths == fit.strengths[0])
    assert fit.strengths[0] == grid[int(np.argmin(score(y, q_mat, grid)))]


def test_joint_loo_is_the_summed_brute_force_leave_one_out():
    q_mat, y = linear_data(n=10, k=4, noise=1.0, seed=6)
    grid = RIDGE_GRID * y.shape[0]
    # The strength applies to the conditions standardised on all n (as the closed form does).
    z = (q_mat - q_mat.mean(axis=0)) / q_mat.std(axis=0)
    errors = []
    for lam in grid[:-1]:
        total = 0.0
        for i in range(y.shape[0]):
            keep = np.arange(y.shape[0]) != i
            x = np.hstack([np.ones((keep.sum(), 1)), z[keep]])
            beta = np.linalg.solve(x.T @ x + np.diag([0.0, lam, lam]), x.T @ y[keep])
            total += float(np.sum((y[i] - np.concatenate([[1.0], z[i]]) @ beta) ** 2))
        errors.append(total)
    y_loo = y.mean(axis=0) - (y - y.mean(axis=0)) / (y.shape[0] - 1)   # LOO means
    errors.append(float(np.sum((y - y_loo) ** 2)))
    fit = fit_regression(y, q_mat, 'loo')
    assert fit.strengths[0] == grid[int(np.argmin(errors))]


def test_groups_get_their_own_strengths():
    q_mat, informative = linear_data(n=40, k=3, noise=0.01, seed=7)
    noise = np.random.default_rng(8).normal(size=(40, 3))
    y = np.hstack([informative, noise])
    for method in ('gcv', 'evidence-pooled', 'evidence'):
        fit = fit_regression(y, q_mat, method, groups=[0, 0, 0, 1, 1, 1])
        assert np.all(fit.strengths[:3] < fit.strengths[3:]), method


def test_evidence_gives_each_output_its_strength_when_the_data_tell_them_apart():
    # 200 demonstrations: outputs the conditions determine and outputs they do not, in one
    # group. The learned prior over strengths separates them; pooling cannot.
    q_mat, informative = linear_data(n=200, k=4, noise=0.05, seed=9)
    noise = np.random.default_rng(10).normal(size=(200, 4))
    y = np.hstack([informative, noise])
    fit = fit_regression(y, q_mat, 'evidence')
    assert np.all(fit.strengths[:4] <= 1e-2 * 200)
    assert np.all(fit.strengths[4:] >= 1.0 * 200)
    pooled = fit_regression(y, q_mat, 'evidence-pooled')
    assert np.unique(pooled.strengths).size == 1


def test_evidence_does_not_depend_on_the_units_of_an_output():
    q_mat, y = linear_data(n=8, k=5, noise=0.5, seed=11)
    scaled = y * np.array([1.0, 1e3, 1e-3, 7.0, 1.0])
    for method in ('evidence', 'evidence-pooled', 'evidence-coefficient'):
        assert_array_equal(fit_regression(y, q_mat, method).strengths,
                           fit_regression(scaled, q_mat, method).strengths)


def test_ridge_settings_are_checked():
    assert resolve_ridge('auto') == 'evidence'
    for method in RIDGE_METHODS:
        assert resolve_ridge(method) == method
    for bad in ('automatic', -1.0, float('nan'), True):
        with pytest.raises(Exception, match='ridge must be'):
            resolve_ridge(bad)


def test_coefficient_groups_pool_the_sines_and_keep_the_line_apart():
    phase = coefficient_groups(3, 2, 'phase').reshape(5, 2)
    assert len(set(phase[:2].ravel())) == 4
    assert np.all(phase[2:] == phase[2, 0]) and phase[2, 0] not in phase[:2]
    per_variable = coefficient_groups(3, 2, 'variable').reshape(5, 2)
    assert np.all(per_variable[2:, 0] == per_variable[2, 0])
    assert per_variable[2, 0] != per_variable[2, 1]


# -- the predictive distribution --------------------------------------------------------------

def test_predictive_covariance_at_ridge_zero_is_the_ols_prediction_interval():
    q_mat, y = linear_data(n=15, q=3, k=4)
    fit = fit_regression(y, q_mat, 0.0)
    x = augment(q_mat)
    resid = y - x @ fit.regression.T
    sigma = resid.T @ resid / (15 - 4)
    new = np.array([0.3, -1.2, 2.0])
    expected = sigma * (1.0 + augment(new) @ np.linalg.solve(x.T @ x, augment(new)))
    predictive = Predictive(q_mat, fit.strengths, fit.residual_factor)
    assert_allclose(predictive.covariance(new), expected, rtol=1e-10, atol=1e-14)
    assert_allclose(predictive.dof, 15 - 4)


def test_ols_prediction_intervals_cover_new_demonstrations_at_their_level():
    # Monte Carlo over training sets: a new output at new conditions lies inside the t band.
    rng = np.random.default_rng(12)
    f_true = np.array([[0.5, -1.0, 2.0]])
    new = np.array([1.5, -0.5])
    inside = 0
    trials = 2000
    for _ in range(trials):
        q_mat = rng.normal(size=(8, 2))
        y = augment(q_mat) @ f_true.T + 0.2 * rng.normal(size=(8, 1))
        fit = fit_regression(y, q_mat, 0.0)
        predictive = Predictive(q_mat, fit.strengths, fit.residual_factor)
        std = np.sqrt(predictive.covariance(new)[0, 0])
        fresh = augment(new) @ f_true[0] + 0.2 * rng.normal()
        mean = augment(new) @ fit.regression[0]
        inside += abs(fresh - mean) <= band_factor(0.95, predictive.dof[0]) * std
    # Binomial(2000, 0.95): 4 standard deviations are 0.02.
    assert abs(inside / trials - 0.95) < 0.02


def test_a_fit_that_interpolates_has_no_variance_estimate():
    q_mat, y = linear_data(n=3, q=2, k=2)
    fit = fit_regression(y, q_mat, 0.0)
    predictive = Predictive(q_mat, fit.strengths, fit.residual_factor)
    assert np.all(np.isnan(predictive.covariance(q_mat[0])))


def demos_2d(n=14, seed=0):
    rng = np.random.default_rng(seed)
    tau = np.linspace(0.0, 1.0, 120)
    demos, conditions = [], []
    for _ in range(n):
        start, end = rng.normal(size=2), rng.normal(size=2) + 3.0
        bump = 1.0 + 0.3 * start[0] + 0.1 * rng.normal()
        y = (np.outer(1 - tau, start) + np.outer(tau, end)
             + np.outer(np.sin(np.pi * tau), [bump, 0.5])
             + 0.05 * rng.normal(size=(1, 2)) * np.sin(2 * np.pi * tau)[:, None])
        demos.append((tau * 1.5, y))
        conditions.append(np.concatenate([start, end]))
    return demos, np.array(conditions)


@pytest.fixture(scope='module', params=[0.0, 'auto'])
def model(request):
    demos, q_mat = demos_2d()
    return PhaseModel(n_harmonics=6, ridge=request.param, variable_names=('x', 'z'),
                      condition_names=('start.x', 'start.z', 'end.x', 'end.z')).fit(demos,
                                                                                    q_mat)


def test_predict_mean_is_coefficients_and_exact_rows_have_no_variance(model):
    q = model.training.conditions.mean(axis=0)
    prediction = model.predict(q)
    assert_array_equal(prediction.mean, model.coefficients(q))
    cov = prediction.covariance.reshape(8, 2, 8, 2)
    assert_array_equal(cov[:2], 0.0)
    assert_array_equal(cov[:, :, :2], 0.0)
    assert np.all(np.diag(prediction.covariance)[4:] > 0.0)
    assert_allclose(prediction.covariance, prediction.covariance.T, atol=1e-18)
    assert np.all(np.isinf(prediction.dof[:2])) and np.all(np.isfinite(prediction.dof[2:]))


def test_positions_std_is_the_propagated_covariance(model):
    q = model.training.conditions[3]
    cov = model.predict(q).covariance
    traj = model.generate(q, 1.2, rate_hz=50.0, with_std=True)
    std = traj.positions_std
    assert std.shape == traj.positions.shape
    assert np.all(std >= 0.0)
    # Start and end are exact: 0 at tau = 0, the rounding of sin(k pi) at tau = 1.
    assert_array_equal(std[0], 0.0)
    assert np.all(std[-1] < 1e-15 * np.abs(traj.positions).max())
    phi = basis(traj.tau, model.n_harmonics)      # (k, N + 2)
    for j in range(2):
        block = cov.reshape(8, 2, 8, 2)[:, j, :, j]
        direct = np.sqrt(np.diag(phi @ block @ phi.T))
        assert_allclose(std[:, j], direct, rtol=1e-10, atol=1e-15)
    assert model.generate(q, 1.2, rate_hz=50.0).positions_std is None


def test_samples_meet_the_boundary_conditions_exactly_and_match_the_band(model):
    q = model.training.conditions[5]
    draws = model.sample(q, 20000, np.random.default_rng(13))
    assert draws.shape == (20000, 8, 2)
    p = model.coefficients(q)
    assert_array_equal(draws[:, 0], np.broadcast_to(p[0], (20000, 2)))
    assert_array_equal(draws[:, 1], np.broadcast_to(p[1], (20000, 2)))
    tau = tau_grid(50)
    curves = np.einsum('ki,sij->skj', basis(tau, 6), draws)
    assert_array_equal(curves[:, 0], np.broadcast_to(q[:2], (20000, 2)))
    assert_allclose(curves[:, -1], np.broadcast_to(q[2:], (20000, 2)), atol=1e-12)
    # The draws' spread is the band (20000 draws: 1% on a standard deviation).
    std = model.positions_std(model.predict(q).covariance, tau)
    assert_allclose(curves[:, 1:-1].std(axis=0), std[1:-1], rtol=0.03)
    assert_allclose(curves.mean(axis=0), basis(tau, 6) @ p, atol=0.03 * std.max())


def test_sample_is_reproducible_and_checks_n(model):
    q = model.training.conditions[0]
    assert_array_equal(model.sample(q, 3, np.random.default_rng(1)),
                       model.sample(q, 3, np.random.default_rng(1)))
    assert model.sample(q, 0).shape == (0, 8, 2)
    with pytest.raises(Exception, match='n must be an integer'):
        model.sample(q, -1)


def test_model_files_carry_the_predictive_distribution(model, tmp_path):
    q = model.training.conditions[2]
    expected = model.predict(q)
    task = TaskModel([model])
    for training, uncertainty in ((True, False), (False, True)):
        path = tmp_path / f'm{training}{uncertainty}.json'
        task.save(path, include_training=training, include_uncertainty=uncertainty)
        loaded = TaskModel.load(path)[model.name].predict(q)
        assert_array_equal(loaded.covariance, expected.covariance)
        assert_array_equal(loaded.dof, expected.dof)
    task.save(tmp_path / 'bare.json')
    with pytest.raises(NotFittedError, match='no residual covariance'):
        TaskModel.load(tmp_path / 'bare.json')[model.name].predict(q)


def test_version_2_files_still_load_with_their_uncertainty(model, tmp_path):
    path = tmp_path / 'v4.json'
    TaskModel([model]).save(path, include_training=True)
    doc = json.loads(path.read_text())
    doc['format_version'] = 2
    for phase in doc['phases']:
        del phase['residual_factor']
        del phase['regression_directions']
        phase['ridge'] = 'auto' if isinstance(phase['ridge'], str) else phase['ridge']
    old = tmp_path / 'v2.json'
    old.write_text(json.dumps(doc))
    loaded = TaskModel.load(old)[model.name]
    q = model.training.conditions[1]
    assert_array_equal(loaded.regression, model.regression)
    assert_array_equal(loaded.predict(q).covariance, model.predict(q).covariance)
    # Format 2's 'auto' was the per-coefficient leave-one-out choice.
    assert loaded.ridge == (0.0 if model.ridge == 0.0 else 'loo-coefficient')


def test_band_factor_is_students_t():
    assert band_factor(0.95, 5.0) == pytest.approx(2.5706, abs=1e-4)
    assert band_factor(0.95, np.inf) == pytest.approx(1.95996, abs=1e-5)
    with pytest.raises(Exception, match='level'):
        band_factor(1.5, 3.0)


def test_uniform_times_of_any_duration_reuse_the_canonical_grid():
    from motion_model.core.phase_model import _uniform_samples
    for duration in (0.37, 1.0, 2.9871, 13.3):
        assert _uniform_samples(np.linspace(0.0, duration, 200), duration) == 200
    uneven = np.linspace(0.0, 1.0, 200) ** 2 * 2.0
    assert _uniform_samples(uneven, 2.0) is None
    bad = np.linspace(0.0, 2.0, 200)
    bad[7] = np.nan
    assert _uniform_samples(bad, 2.0) is None


# -- few demonstrations ---------------------------------------------------------------------

FEW_NAMES = ('start.x', 'start.z', 'end.x', 'end.z')


def few_demo(start, end, rng, slope, tau):
    """Make a demonstration whose bump depends on the start by ``slope`` [-], with noise."""
    bump = 1.0 + slope * start[0] + 0.2 * rng.normal()
    wiggle = 0.1 * rng.normal()
    y = (np.outer(1 - tau, start) + np.outer(tau, end)
         + np.outer(np.sin(np.pi * tau), [bump, 0.5 * bump])
         + np.outer(np.sin(2 * np.pi * tau), [wiggle, -wiggle]))
    return tau, y


@pytest.mark.parametrize('slope', [0.0, 0.5])
@pytest.mark.parametrize('k', [2, 3, 5])
def test_the_band_covers_new_demonstrations_from_few(k, slope):
    # Monte Carlo over training sets of k demonstrations (q + 1 = 5 or fewer: the sub-model,
    # or none) and a new one at new conditions: its samples lie inside the 95% band about
    # 95% of the time, neither overconfident nor uselessly wide.
    rng = np.random.default_rng(20 + k)
    tau = np.linspace(0.0, 1.0, 40)
    inside = counted = 0
    for _ in range(120):
        starts = rng.normal(size=(k + 1, 2))
        ends = rng.normal(size=(k + 1, 2)) + 3.0
        demos = [few_demo(starts[i], ends[i], rng, slope, tau) for i in range(k + 1)]
        q = np.hstack([starts, ends])
        model = PhaseModel(n_harmonics=4, ridge='auto', variable_names=('x', 'z'),
                           condition_names=FEW_NAMES).fit(demos[:k], q[:k])
        prediction = model.predict(q[k])
        std = model.positions_std(prediction.covariance, tau)[1:-1]
        half = band_factor(0.95, float(prediction.dof[2:].min())) * std
        mean = model.generate(q[k], 1.0, times=tau).positions[1:-1]
        inside += int(np.sum(np.abs(demos[k][1][1:-1] - mean) <= half))
        counted += std.size
    assert 0.92 <= inside / counted <= 0.99


def test_model_files_keep_the_directions_of_a_few_demonstration_fit(tmp_path):
    rng = np.random.default_rng(30)
    tau = np.linspace(0.0, 1.0, 40)
    starts, ends = rng.normal(size=(4, 2)), rng.normal(size=(4, 2)) + 3.0
    demos = [few_demo(starts[i], ends[i], rng, 0.5, tau) for i in range(4)]
    model = PhaseModel(n_harmonics=4, ridge='auto', variable_names=('x', 'z'),
                       condition_names=FEW_NAMES).fit(demos, np.hstack([starts, ends]))
    assert model.regression_directions == 2
    path = tmp_path / 'few.json'
    TaskModel([model]).save(path, include_training=True)
    assert json.loads(path.read_text())['phases'][0]['regression_directions'] == 2
    loaded = TaskModel.load(path)[model.name]
    assert loaded.regression_directions == 2
    new = np.array([0.1, -0.2, 3.1, 2.8])
    assert_array_equal(loaded.predict(new).covariance, model.predict(new).covariance)
    assert_array_equal(loaded.predict(new).dof, model.predict(new).dof)


def test_version_3_files_load_with_every_direction(model, tmp_path):
    path = tmp_path / 'v4.json'
    TaskModel([model]).save(path, include_training=True)
    doc = json.loads(path.read_text())
    doc['format_version'] = 3
    for phase in doc['phases']:
        del phase['regression_directions']
    old = tmp_path / 'v3.json'
    old.write_text(json.dumps(doc))
    loaded = TaskModel.load(old)[model.name]
    assert loaded.regression_directions is None
    q = model.training.conditions[4] + 0.05
    assert_array_equal(loaded.predict(q).covariance, model.predict(q).covariance)
    doc['format_version'] = 4
    for phase in doc['phases']:
        phase['regression_directions'] = 5
    bad = tmp_path / 'bad.json'
    bad.write_text(json.dumps(doc))
    with pytest.raises(Exception, match='regression_directions must be at most the 4'):
        TaskModel.load(bad)
