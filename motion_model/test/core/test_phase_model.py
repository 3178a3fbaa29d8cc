"""PhaseModel: fitting, generation with exact boundaries, the training summary, bad inputs."""

from hypothesis import given, settings
from hypothesis import strategies as st
from motion_model.core import (ConditionError, DemonstrationError, DurationError, evaluate,
                               InputError, NotFittedError, PhaseModel, sample_times, tau_grid)
import numpy as np
from numpy.testing import assert_allclose, assert_array_equal
import pytest

NAMES = ('start.x', 'start.z', 'end.x', 'end.z')


def true_coefficients(q, n_harmonics=4):
    """Return a known linear law: harmonics linear in the conditions, P[0:2] from start and end."""
    q = np.asarray(q, dtype=float)
    p = np.zeros((n_harmonics + 2, 2))
    p[0] = q[:2]
    p[1] = q[2:] - q[:2]
    dx, dz = q[2] - q[0], q[3] - q[1]
    p[2] = [0.10 * dz + 0.02, 0.15 * dx - 0.01]
    p[3] = [0.03 * dx, -0.04 * dz + 0.005]
    p[4] = [0.01 * q[3], 0.02 * q[0]]
    p[5] = [-0.005, 0.004 * dx]
    return p


def linear_demos(n=20, seed=0, m=200, irregular=False):
    rng = np.random.default_rng(seed)
    demos, conditions, durations = [], [], []
    for _ in range(n):
        q = np.concatenate([rng.normal([0.0, 1.0], 0.1), rng.normal([0.4, 0.5], 0.1)])
        duration = 0.6 + 0.5 * (q[2] - q[0]) + 0.1 * rng.normal()
        tau = tau_grid(m)
        if irregular:
            tau = np.sort(np.concatenate([[0.0, 1.0], rng.uniform(0, 1, 3 * m)]))
        y, _, _ = evaluate(true_coefficients(q), tau, duration)
        demos.append((tau * duration + 3.0, y))
        conditions.append(q)
        durations.append(duration)
    return demos, np.array(conditions), np.array(durations)


@pytest.fixture(scope='module')
def fitted():
    demos, q, _ = linear_demos()
    return PhaseModel(n_harmonics=6, variable_names=('x', 'z'), condition_names=NAMES,
                      name='reach').fit(demos, q)


def test_readme_snippet_works_as_written():
    demos, conditions, _ = linear_demos(n=8)
    from motion_model.core import PhaseModel as Imported
    model = Imported(n_harmonics=10).fit(demos, conditions)
    conditions_row = conditions[0]
    traj = model.generate(conditions_row, duration=1.2, rate_hz=200.0)
    assert traj.time.shape == (241,)
    assert traj.positions.shape == traj.velocities.shape == traj.accelerations.shape == (241, 2)
    assert model.condition_names == ('q0', 'q1', 'q2', 'q3')
    assert model.variable_names == ('y0', 'y1')
    assert model.coefficient_map.starts == {} and model.coefficient_map.ends == {}


def test_fit_recovers_the_linear_law(fitted):
    rng = np.random.default_rng(1)
    for _ in range(5):
        q = np.concatenate([rng.normal([0.0, 1.0], 0.1), rng.normal([0.4, 0.5], 0.1)])
        expected = np.zeros((8, 2))
        expected[:6] = true_coefficients(q)
        assert_allclose(fitted.coefficients(q), expected, atol=1e-10)


def test_irregular_time_stamps_are_resampled():
    demos, q, _ = linear_demos(n=15, irregular=True)
    model = PhaseModel(n_harmonics=4, variable_names=('x', 'z'),
                       condition_names=NAMES).fit(demos, q)
    # Linear interpolation of 600 random samples: close to, not exactly, the law.
    assert_allclose(model.coefficients(q[0]), true_coefficients(q[0]), atol=2e-4)


def test_start_and_end_are_exact(fitted):
    q = np.array([0.0123, 0.98765, 0.4321, 0.56789])
    p = fitted.coefficients(q)
    assert p[0, 0] == q[0] and p[0, 1] == q[1]
    assert p[1, 0] == q[2] - q[0] and p[1, 1] == q[3] - q[1]
    traj = fitted.generate(q, duration=0.8, rate_hz=100.0)
    assert_array_equal(traj.positions[0], q[:2])
    assert_allclose(traj.positions[-1], q[2:], atol=1e-15)
    assert traj.time[-1] == 0.8


@settings(max_examples=30, deadline=None, derandomize=True)
@given(q=st.lists(st.floats(-5, 5, allow_nan=False), min_size=4, max_size=4),
       duration=st.floats(0.05, 10.0))
def test_boundaries_exact_for_any_conditions(fitted, q, duration):
    traj = fitted.generate(q, duration=duration, rate_hz=50.0)
    assert_array_equal(traj.positions[0], np.asarray(q[:2]))
    assert_allclose(traj.positions[-1], q[2:], atol=1e-12 * (1 + np.abs(q).max()))


def test_velocities_and_accelerations_are_the_derivatives(fitted):
    q = np.array([0.05, 1.02, 0.38, 0.47])
    duration = 0.9
    traj = fitted.generate(q, duration=duration, rate_hz=20000.0)
    dt = traj.time[1] - traj.time[0]
    v_fd = np.gradient(traj.positions, dt, axis=0)
    a_fd = np.gradient(traj.velocities, dt, axis=0)
    assert_allclose(traj.velocities[5:-5], v_fd[5:-5], atol=1e-6)
    assert_allclose(traj.accelerations[5:-5], a_fd[5:-5], atol=1e-4)


def test_generate_at_given_times_matches_evaluate(fitted):
    q = np.array([0.0, 1.0, 0.4, 0.5])
    times = np.array([0.0, 0.1, 0.35, 0.7])
    traj = fitted.generate(q, duration=0.7, times=times)
    y, v, a = evaluate(fitted.coefficients(q), times / 0.7, 0.7)
    assert_array_equal(traj.positions, y)
    assert_array_equal(traj.velocities, v)
    assert_array_equal(traj.accelerations, a)
    assert_allclose(traj.tau, times / 0.7)
    with pytest.raises(InputError, match='times must lie in'):
        fitted.generate(q, duration=0.7, times=[0.0, 0.8])
    with pytest.raises(InputError, match='one of times, rate_hz and n_samples'):
        fitted.generate(q, duration=0.7, times=times, rate_hz=10.0)
    with pytest.raises(InputError, match='one of times, rate_hz and n_samples'):
        fitted.generate(q, duration=0.7, n_samples=20, rate_hz=10.0)


@pytest.mark.parametrize('k', [2, 3, 200])
def test_n_samples_is_linspace_of_the_duration(fitted, k):
    q = np.array([0.0, 1.0, 0.4, 0.5])
    for duration in (0.7, 1.234567):
        traj = fitted.generate(q, duration=duration, n_samples=k)
        times = np.linspace(0.0, duration, k)
        assert_allclose(traj.time, times, rtol=0, atol=1e-15)
        assert traj.time[0] == 0.0 and traj.time[-1] == duration
        y, v, a = evaluate(fitted.coefficients(q), times / duration, duration)
        assert_allclose(traj.positions, y, rtol=0, atol=1e-12)
        assert_allclose(traj.velocities, v, rtol=0, atol=1e-10)
        assert_allclose(traj.accelerations, a, rtol=0, atol=1e-8)
        assert_array_equal(traj.positions[0], q[:2])
        assert not traj.positions.flags.writeable


@pytest.mark.parametrize('bad', [0, 1, -5, 2.0, True, '200'])
def test_n_samples_must_be_an_integer_of_at_least_two(fitted, bad):
    with pytest.raises(InputError, match='n_samples must be an integer >= 2'):
        fitted.generate(np.array([0.0, 1.0, 0.4, 0.5]), duration=0.7, n_samples=bad)


def test_trajectory_arrays_are_read_only(fitted):
    traj = fitted.generate([0.0, 1.0, 0.4, 0.5], duration=0.5)
    with pytest.raises(ValueError):
        traj.positions[0, 0] = 1.0


def test_generate_leaves_the_callers_arrays_alone(fitted):
    q = np.array([0.0, 1.0, 0.4, 0.5])
    times = np.linspace(0.0, 0.7, 8)
    p = fitted.coefficients(q)
    traj = fitted.generate(q, duration=0.7, times=times, coefficients=p)
    assert q.flags.writeable and times.flags.writeable and p.flags.writeable
    kept = times[1]
    q[0], times[1], p[2, 0] = 9.0, 9.0, 9.0
    assert traj.conditions[0] == 0.0 and traj.time[1] == kept and traj.coefficients[2, 0] != 9.0
    for array in (traj.time, traj.positions, traj.velocities, traj.accelerations,
                  traj.coefficients, traj.conditions):
        assert not array.flags.writeable


def test_sample_times_end_exactly_on_the_duration():
    assert_allclose(sample_times(1.0, 4.0), [0.0, 0.25, 0.5, 0.75, 1.0])
    t = sample_times(1.01, 4.0)
    assert t[-1] == 1.01 and t.shape == (6,)
    with pytest.raises(DurationError):
        sample_times(0.0, 10.0)
    with pytest.raises(InputError, match='rate_hz'):
        sample_times(1.0, -1.0)


def test_training_summary():
    demos, q, durations = linear_demos(n=12)
    model = PhaseModel(n_harmonics=4, variable_names=('x', 'z'),
                       condition_names=NAMES).fit(demos, q)
    tr = model.training
    assert tr.n == 12
    assert_allclose(tr.conditions_mean, q.mean(axis=0))
    assert_allclose(tr.conditions_std, q.std(axis=0, ddof=1))
    assert_allclose(tr.conditions_min, q.min(axis=0))
    assert_allclose(tr.conditions_max, q.max(axis=0))
    assert_allclose(tr.conditions_cov, np.cov(q.T))
    assert tr.durations_min == pytest.approx(durations.min())
    assert tr.durations_mean == pytest.approx(durations.mean())
    assert tr.durations_max == pytest.approx(durations.max())
    assert tr.coefficients.shape == (12, 6, 2)
    # Without a duration regression the model's own duration is the mean training duration.
    assert model.duration_for(q[0]) == pytest.approx(durations.mean())


def test_duration_regression_recovers_a_linear_duration_law():
    rng = np.random.default_rng(2)
    demos, q = [], []
    for _ in range(10):
        row = rng.normal([0.0, 1.0, 0.4, 0.5], 0.1)
        duration = 0.5 + 2.0 * (row[2] - row[0])
        y, _, _ = evaluate(true_coefficients(row), tau_grid(200), duration)
        demos.append((tau_grid(200) * duration, y))
        q.append(row)
    model = PhaseModel(n_harmonics=4, variable_names=('x', 'z'), condition_names=NAMES,
                       duration_regression=True).fit(demos, np.array(q))
    probe = np.array([0.0, 1.0, 0.3, 0.5])
    assert model.duration_for(probe) == pytest.approx(1.1, abs=1e-9)
    assert model.generate(probe, rate_hz=10.0).duration == pytest.approx(1.1, abs=1e-9)
    with pytest.raises(DurationError, match='regressed duration .* give a duration'):
        model.duration_for([0.0, 1.0, -1.0, 0.5])


def test_conditions_default_to_start_and_end_positions():
    demos, q, _ = linear_demos(n=10)
    model = PhaseModel(n_harmonics=4, variable_names=('x', 'z')).fit(demos)
    assert model.condition_names == NAMES
    assert_allclose(model.training.conditions, q, atol=1e-15)


def test_auto_harmonics_finds_the_number_in_the_data():
    demos, q, _ = linear_demos(n=10)
    model = PhaseModel(n_harmonics='auto', variable_names=('x', 'z'), condition_names=NAMES,
                       tolerance=1e-9).fit(demos, q)
    assert model.n_harmonics == 4


def test_auto_ridge_runs_and_keeps_boundaries_exact():
    demos, q, _ = linear_demos(n=10)
    model = PhaseModel(n_harmonics=6, ridge='auto', variable_names=('x', 'z'),
                       condition_names=NAMES).fit(demos, q)
    assert model.ridge_strength >= 0.0
    p = model.coefficients(q[3])
    assert p[0, 0] == q[3, 0] and p[1, 1] == q[3, 3] - q[3, 1]


def test_not_fitted():
    model = PhaseModel(n_harmonics='auto')
    with pytest.raises(NotFittedError, match='fit'):
        model.coefficients([0.0])
    with pytest.raises(NotFittedError):
        _ = model.n_harmonics
    assert 'not fitted' in repr(model)


@pytest.mark.parametrize('kwargs, match', [
    ({'n_harmonics': -1}, 'n_harmonics'),
    ({'n_harmonics': 'many'}, 'n_harmonics'),
    ({'n_harmonics': 250}, 'needs n_samples >= 252'),
    ({'n_samples': 2}, 'n_samples'),
    ({'ridge': -0.5}, 'ridge'),
    ({'variable_names': ('x', 'x')}, 'unique'),
])
def test_bad_settings(kwargs, match):
    with pytest.raises(InputError, match=match):
        PhaseModel(**kwargs)


def test_nan_in_a_demonstration_names_it():
    demos, q, _ = linear_demos(n=8)
    t, y = demos[5]
    y = y.copy()
    y[17, 1] = np.nan
    demos[5] = (t, y)
    with pytest.raises(DemonstrationError,
                       match="phase 'catch', demonstration 5: sample 17 of variable 1 is NaN"):
        PhaseModel(name='catch').fit(demos, q)


def test_infinite_time_stamp():
    demos, q, _ = linear_demos(n=8)
    t = demos[2][0].copy()
    t[3] = np.inf
    demos[2] = (t, demos[2][1])
    with pytest.raises(DemonstrationError, match='demonstration 2: time stamp 3'):
        PhaseModel().fit(demos, q)


def test_non_increasing_time_stamps():
    demos, q, _ = linear_demos(n=8)
    t = demos[1][0].copy()
    t[10] = t[9]
    demos[1] = (t, demos[1][1])
    with pytest.raises(DemonstrationError, match='demonstration 1: time stamps must increase'):
        PhaseModel().fit(demos, q)


def test_too_short_demonstration():
    demos, q, _ = linear_demos(n=8)
    demos[4] = (demos[4][0][:2], demos[4][1][:2])
    with pytest.raises(DemonstrationError, match='demonstration 4: 2 samples, need at least 3'):
        PhaseModel().fit(demos, q)


def test_mismatched_number_of_variables():
    demos, q, _ = linear_demos(n=8)
    demos[3] = (demos[3][0], np.column_stack([demos[3][1], demos[3][1][:, 0]]))
    with pytest.raises(DemonstrationError, match='demonstration 3: 3 variables, expected 2'):
        PhaseModel().fit(demos, q)
    with pytest.raises(DemonstrationError, match='demonstration 0: 2 variables, expected 3'):
        PhaseModel(variable_names=('x', 'y', 'z')).fit(linear_demos(n=8)[0], q)


def test_too_few_demonstrations():
    demos, q, _ = linear_demos(n=4)
    with pytest.raises(ConditionError,
                       match="phase 'catch': 4 demonstrations, need at least 5"):
        PhaseModel(name='catch', condition_names=NAMES).fit(demos, q)


def test_constant_condition_named():
    demos, q, _ = linear_demos(n=8)
    q[:, 1] = 1.0
    with pytest.raises(ConditionError, match="condition 'start.z' is constant"):
        PhaseModel(condition_names=NAMES).fit(demos, q)


def test_conditions_rows_must_match_demonstrations():
    demos, q, _ = linear_demos(n=8)
    with pytest.raises(ConditionError, match='7 rows of conditions for 8 demonstrations'):
        PhaseModel().fit(demos, q[:7])
    with pytest.raises(DemonstrationError, match='no demonstrations'):
        PhaseModel().fit([], q)


def test_generate_input_errors(fitted):
    with pytest.raises(ConditionError, match=r"phase 'reach': expected 4 condition values"):
        fitted.generate([0.0, 1.0, 0.4], duration=1.0)
    with pytest.raises(ConditionError, match="condition 'end.x' is NaN"):
        fitted.generate([0.0, 1.0, np.nan, 0.5], duration=1.0)
    for bad in (0.0, -1.0, np.nan, np.inf):
        with pytest.raises(DurationError, match='duration must be a finite number > 0'):
            fitted.generate([0.0, 1.0, 0.4, 0.5], duration=bad)
    with pytest.raises(InputError, match='coefficients must have shape'):
        fitted.generate([0.0, 1.0, 0.4, 0.5], duration=1.0, coefficients=np.zeros((3, 2)))


# -- few demonstrations ---------------------------------------------------------------------

def test_one_demonstration_with_auto_is_that_demonstration_shifted_to_new_conditions():
    demos, q, durations = linear_demos(n=1, seed=3)
    model = PhaseModel(n_harmonics=4, ridge='auto', variable_names=('x', 'z'),
                       condition_names=NAMES).fit(demos, q)
    new = np.array([0.2, 0.8, 0.9, 0.3])
    p = model.coefficients(new)
    assert_array_equal(p[0], new[:2])
    assert_array_equal(p[1], new[2:] - new[:2])
    # The shape is the demonstration's own: its sine coefficients, untouched.
    assert_allclose(p[2:], true_coefficients(q[0])[2:], atol=1e-12)
    # As curves: the demonstration plus the straight line from its start and end to the new.
    tau = tau_grid(50)
    got = model.generate(new, durations[0], times=tau * durations[0]).positions
    own = evaluate(true_coefficients(q[0]), tau, durations[0])[0]
    shifted = own + np.outer(1.0 - tau, new[:2] - q[0, :2]) + np.outer(tau, new[2:] - q[0, 2:])
    assert_allclose(got, shifted, atol=1e-12)
    assert model.duration_for(new) == pytest.approx(durations[0])
    # One demonstration says nothing about the spread: no band, and a message that says so.
    with pytest.raises(NotFittedError, match='one demonstration says nothing'):
        model.predict(new)


def test_one_demonstration_without_boundary_conditions_is_the_demonstration():
    demos, q, _ = linear_demos(n=1, seed=4)
    model = PhaseModel(n_harmonics=4, ridge='auto').fit(demos, q)
    assert model.condition_names == ('q0', 'q1', 'q2', 'q3')
    assert_allclose(model.coefficients(q[0] + 0.3), true_coefficients(q[0]), atol=1e-12)


@pytest.mark.parametrize('n', [2, 3, 4])
def test_fewer_demonstrations_than_conditions_plus_one_fit_with_auto(n):
    demos, q, durations = linear_demos(n=n, seed=5)
    model = PhaseModel(n_harmonics=4, ridge='auto', variable_names=('x', 'z'),
                       condition_names=NAMES,
                       duration_regression=True).fit(demos, q)
    assert model.regression_directions == max(0, n - 2)
    rng = np.random.default_rng(6)
    for new in q.mean(axis=0) + 0.1 * rng.normal(size=(5, 4)):
        traj = model.generate(new, 0.7, with_std=True)
        assert np.isfinite(traj.positions).all() and np.isfinite(traj.positions_std).all()
        assert_allclose(traj.positions[0], new[:2], atol=1e-12)
        assert_allclose(traj.positions[-1], new[2:], atol=1e-12)
        assert np.isfinite(model.duration_for(new))
        prediction = model.predict(new)
        assert np.all(prediction.dof[2:] > 0.5)
        assert np.all(np.diag(prediction.covariance) >= 0.0)
    # The shape moves with the conditions no further than the demonstrations do: a shrunk
    # regression, not an interpolating one.
    span = np.ptp(model.training.coefficients[:, 2:], axis=0)
    far = model.coefficients(q.mean(axis=0) + 0.1)[2:]
    mean = model.training.coefficients[:, 2:].mean(axis=0)
    assert np.all(np.abs(far - mean) <= 2.0 * span + 1e-12)


def test_conditions_an_exact_linear_law_determines_are_learned_from_q_plus_one():
    # Noise-free: the coefficients are exactly linear in the conditions, so from q + 1 = 5
    # demonstrations the fit must beat the shifted mean on new conditions.
    demos, q, _ = linear_demos(n=5, seed=7)
    model = PhaseModel(n_harmonics=4, ridge='auto', variable_names=('x', 'z'),
                       condition_names=NAMES).fit(demos, q)
    assert model.regression_directions == 3
    rng = np.random.default_rng(8)
    mean = model.training.coefficients.mean(axis=0)[2:]
    ours = base = 0.0
    for new in q.mean(axis=0) + 0.1 * rng.normal(size=(20, 4)):
        truth = true_coefficients(new)[2:]
        ours += float(np.sum((model.coefficients(new)[2:] - truth) ** 2))
        base += float(np.sum((mean - truth) ** 2))
    assert ours < 0.5 * base


@pytest.mark.parametrize('degenerate', ['constant', 'dependent'])
def test_rank_deficient_conditions_fit_with_auto(degenerate):
    demos, q, _ = linear_demos(n=12, seed=9)
    if degenerate == 'constant':
        q[:, 1] = 1.0
    else:
        q[:, 3] = q[:, 0] + q[:, 2] - q[:, 1]
    model = PhaseModel(n_harmonics=4, ridge='auto', variable_names=('x', 'z'),
                       condition_names=NAMES).fit(demos, q)
    assert model.regression_directions == 3
    new = q.mean(axis=0) + np.array([0.05, 0.1, -0.05, 0.02])
    traj = model.generate(new, 0.7, with_std=True)
    assert np.isfinite(traj.positions).all() and np.isfinite(traj.positions_std).all()
    assert_allclose(traj.positions[-1], new[2:], atol=1e-12)
    if degenerate == 'constant':
        # No slope on what never varied (the prior's mean), and the prior's variance along it:
        # the band widens as the new condition leaves the one value seen.
        assert_array_equal(model.regression[2:, :, 1], 0.0)
        at = q.mean(axis=0)
        off = at + np.array([0.0, 0.2, 0.0, 0.0])
        # (Where the demonstrations vary: one coefficient the law holds at zero has no band.)
        varies = np.ptp(model.training.coefficients, axis=0).reshape(-1)[4:] > 1e-12
        assert varies.sum() == 7
        assert np.all(np.diag(model.predict(off).covariance)[4:][varies]
                      > np.diag(model.predict(at).covariance)[4:][varies])


@pytest.mark.parametrize('mutate, match', [
    (lambda q: q[:4], "phase 'catch': 4 demonstrations, need at least 5 (conditions + 1)"),
    (lambda q: q[:1], "phase 'catch': 1 demonstrations, need at least 5 (conditions + 1)"),
    (lambda q: np.column_stack([q[:, :3], np.full(len(q), 0.5)]),
     "phase 'catch': condition 'end.z' is constant across demonstrations (= 0.5)"),
    (lambda q: np.column_stack([q[:, :3], q[:, 0] - q[:, 2]]),
     "phase 'catch': condition 'start.x' is a linear combination of the other conditions "
     'across the 12 demonstrations; [Q; 1] has rank 4, need 5'),
])
def test_ridge_zero_still_refuses_what_auto_fits(mutate, match):
    demos, q, _ = linear_demos(n=12, seed=10)
    q = mutate(q)
    demos = demos[:len(q)]
    with pytest.raises(ConditionError) as info:
        PhaseModel(name='catch', ridge=0.0, condition_names=NAMES).fit(demos, q)
    assert str(info.value) == match
    model = PhaseModel(name='catch', ridge='auto', variable_names=('x', 'z'),
                       condition_names=NAMES).fit(demos, q)
    assert np.isfinite(model.coefficients(q[0])).all()
