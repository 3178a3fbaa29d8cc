"""The final-velocity constraint (eq. 9) on the hyperplane and relaxed, with its residual."""

from hypothesis import given, settings
from hypothesis import strategies as st
from motion_model.core import (basis_derivative, constrain_final_velocity, ConstraintError,
                               DurationError, evaluate, final_velocity_rows, PhaseModel,
                               TrainingSummary)
from motion_model.core.constraints import ConstraintWarning, TrainingDistribution
import numpy as np
from numpy.testing import assert_allclose, assert_array_equal
import pytest
from scipy import optimize, stats

NAMES = ('start.x', 'start.z', 'end.x', 'end.z', 'target.x')
# Most cases here are far from the small training set on purpose; the warning has its own test.
pytestmark = pytest.mark.filterwarnings(
    'ignore::motion_model.core.constraints.ConstraintWarning')


@pytest.fixture(scope='module')
def model():
    rng = np.random.default_rng(0)
    n_h = 5
    f_true = rng.normal(scale=0.05, size=(n_h + 2, 2, 6))
    demos, rows = [], []
    for _ in range(25):
        q = rng.normal([0.0, 1.0, 0.4, 0.5, 0.6], 0.1)
        p = f_true[..., :-1] @ q + f_true[..., -1]
        p[0] = q[:2]
        p[1] = q[2:4] - q[:2]
        p[2:] += rng.normal(scale=1e-3, size=(n_h, 2))
        duration = rng.uniform(0.6, 1.0)
        y, _, _ = evaluate(p, np.linspace(0, 1, 200), duration)
        demos.append((np.linspace(0, duration, 200), y))
        rows.append(q)
    return PhaseModel(n_harmonics=n_h, variable_names=('x', 'z'), condition_names=NAMES,
                      name='toss').fit(demos, np.array(rows))


Q = np.array([0.02, 0.97, 0.45, 0.55, 0.62])


def final_velocity(p, duration):
    return basis_derivative(1.0, p.shape[0] - 2)[0] @ p / duration


def test_hyperplane_constraint_is_met_and_only_free_conditions_move(model):
    res = model.constrain_final_velocity(Q, 0.8, {'z': 0.0}, free=('end.x', 'end.z'))
    assert res.satisfied and res.residual.shape == (1,)
    q_new, p_new, residual = res[:3]
    assert q_new is res.conditions and p_new is res.coefficients and residual is res.residual
    assert np.abs(res.residual).max() <= 1e-9
    assert abs(final_velocity(res.coefficients, 0.8)[1]) <= 1e-9
    assert_array_equal(res.conditions[[0, 1, 4]], Q[[0, 1, 4]])
    assert not np.allclose(res.conditions[2:4], Q[2:4])
    # On the hyperplane: the coefficients are those of the new conditions, exact rows included.
    assert_array_equal(res.coefficients, model.coefficients(res.conditions))
    assert res.coefficients[0, 1] + res.coefficients[1, 1] == pytest.approx(res.conditions[3])
    traj = model.generate(res.conditions, 0.8, rate_hz=200.0, coefficients=res.coefficients)
    assert abs(traj.velocities[-1, 1]) <= 1e-9
    assert_array_equal(traj.positions[0], Q[:2])


def test_hyperplane_change_is_minimum_norm(model):
    free = [2, 3, 4]
    res = model.constrain_final_velocity(Q, 0.8, {'z': 0.3}, free=[NAMES[k] for k in free],
                                         method='min_norm')
    delta = res.conditions[free] - Q[free]
    g = final_velocity_rows(model.n_harmonics, 2, [1], 0.8)
    sens = g @ model.coefficient_map.matrix[:, free]
    # Minimum norm: the change lies in the row space of the sensitivity.
    assert_allclose(np.linalg.pinv(sens) @ (sens @ delta), delta, atol=1e-14)
    v_free = final_velocity(model.coefficients(Q), 0.8)[1]
    assert_allclose(delta, np.linalg.pinv(sens) @ np.array([0.3 - v_free]), atol=1e-12)


def test_default_free_conditions_exclude_the_start(model):
    res = model.constrain_final_velocity(Q, 0.8, {'x': 0.1, 'z': -0.2})
    assert res.satisfied
    assert_array_equal(res.conditions[:2], Q[:2])


@settings(max_examples=25, deadline=None, derandomize=True)
@given(vz=st.floats(-3.0, 3.0), vx=st.floats(-3.0, 3.0), duration=st.floats(0.2, 3.0))
def test_constraint_met_to_1e_9_whenever_satisfiable(model, vz, vx, duration):
    res = model.constrain_final_velocity(Q, duration, {'x': vx, 'z': vz},
                                         free=('end.x', 'end.z', 'target.x'))
    assert np.abs(res.residual).max() <= 1e-9
    v = final_velocity(res.coefficients, duration)
    assert_allclose(v, [vx, vz], atol=1e-9)


def test_unsatisfiable_constraint_reports_the_least_squares_residual(model):
    # One free condition cannot set two final velocities: the least-squares compromise.
    res = model.constrain_final_velocity(Q, 0.8, {'x': 1.0, 'z': -1.0}, free=('target.x',),
                                         method='min_norm')
    assert not res.satisfied
    g = final_velocity_rows(model.n_harmonics, 2, [0, 1], 0.8)
    sens = g @ model.coefficient_map.matrix[:, [4]]
    error = np.array([1.0, -1.0]) - final_velocity(model.coefficients(Q), 0.8)
    step = np.linalg.lstsq(sens, error, rcond=None)[0]
    assert_allclose(res.residual, error - sens @ step, atol=1e-12)
    assert_allclose(res.conditions[4], Q[4] + step[0], atol=1e-12)


def test_free_condition_without_influence_leaves_the_plan():
    f = np.zeros((4, 2, 3))
    f[2, 0] = [0.0, 0.0, 0.1]       # x's harmonic is a constant; nothing depends on 'w'
    training = TrainingSummary(3, np.array([[0.0, 1.0], [1.0, 0.0], [2.0, 3.0]]),
                               np.ones(3))
    m = PhaseModel.from_regression(f, ('x', 'z'), ('end.x', 'w'), training)
    q = np.array([0.5, 0.2])
    res = m.constrain_final_velocity(q, 1.0, {'z': 0.7}, free=('w',), method='min_norm')
    assert not res.satisfied
    assert_array_equal(res.conditions, q)
    assert_allclose(res.residual, [0.7], atol=1e-15)


def test_relaxed_constraint_is_the_minimum_norm_change_of_p(model):
    p = model.coefficients(Q)
    res = model.constrain_final_velocity(Q, 0.8, {'z': 0.0}, free=('end.z',), relaxed=True)
    assert res.satisfied
    assert abs(final_velocity(res.coefficients, 0.8)[1]) <= 1e-9
    delta = res.coefficients - p
    assert_array_equal(delta[:, 0], 0.0)                # x is not constrained
    assert delta[0, 1] == 0.0                           # the start never moves
    g = basis_derivative(1.0, model.n_harmonics)[0] / 0.8
    expected = np.linalg.lstsq(g[None, 1:], [0.0 - g @ p[:, 1]], rcond=None)[0]
    assert_allclose(delta[1:, 1], expected, atol=1e-14)
    assert res.conditions[3] == pytest.approx(res.coefficients[0, 1] + res.coefficients[1, 1])
    assert_array_equal(res.conditions[[0, 1, 2, 4]], Q[[0, 1, 2, 4]])


def test_relaxed_keeps_the_end_when_it_is_not_free(model):
    p = model.coefficients(Q)
    res = model.constrain_final_velocity(Q, 0.8, {'z': 0.0}, free=('end.x',), relaxed=True)
    assert res.satisfied
    assert res.coefficients[1, 1] == p[1, 1]
    assert_array_equal(res.conditions, Q)


def test_relaxed_differs_from_the_hyperplane_solution(model):
    on = model.constrain_final_velocity(Q, 0.8, {'z': 0.0})
    off = model.constrain_final_velocity(Q, 0.8, {'z': 0.0}, relaxed=True)
    assert not np.allclose(on.coefficients, off.coefficients)
    # Off the hyperplane its coefficients are not those of any conditions' regression.
    assert not np.allclose(off.coefficients, model.coefficients(off.conditions))


@pytest.mark.parametrize('kwargs, match', [
    ({'final_velocity': {'y': 0.0}}, "unknown variable 'y'"),
    ({'final_velocity': {}}, 'no final velocity'),
    ({'final_velocity': {'z': float('nan')}}, "final velocity of 'z'"),
    ({'final_velocity': {'z': 0.0}, 'free': ('end.q',)}, "unknown free condition 'end.q'"),
    ({'final_velocity': {'z': 0.0}, 'free': ('start.z',)}, "'start.z' cannot be free"),
    ({'final_velocity': {'z': 0.0}, 'free': ()}, 'no free condition'),
])
def test_bad_constraints(model, kwargs, match):
    with pytest.raises(ConstraintError, match=match):
        model.constrain_final_velocity(Q, 0.8, **kwargs)


def test_bad_duration(model):
    with pytest.raises(DurationError):
        model.constrain_final_velocity(Q, -0.8, {'z': 0.0})


# -- the point closest to the training distribution -------------------------------------------

def _distribution(model):
    return TrainingDistribution.of(model.training.conditions, model.training.durations)


def _objective(model, q, t):
    return _distribution(model).distance(np.append(q, t)) ** 2


@settings(max_examples=25, deadline=None, derandomize=True)
@given(vz=st.floats(-3.0, 3.0), vx=st.floats(-3.0, 3.0), duration=st.floats(0.2, 3.0))
def test_closest_meets_the_constraint_to_1e_9(model, vz, vx, duration):
    # The duration fixed: always solvable (three free conditions, two velocities).
    res = model.constrain_final_velocity(Q, duration, {'x': vx, 'z': vz},
                                         free=('end.x', 'end.z', 'target.x'))
    _assert_meets(model, res, [vx, vz])
    assert res.duration == duration


def _assert_meets(model, res, velocity):
    assert res.satisfied
    assert_allclose(final_velocity(res.coefficients, res.duration), velocity, atol=1e-9)
    assert_array_equal(res.conditions[:2], Q[:2])
    assert_array_equal(res.coefficients, model.coefficients(res.conditions))


def _closest_duration(model, velocity, start):
    """Return the duration of the point closest to the training that meets `velocity`.

    A general optimiser, without the bound T > 0: the constraint times T is linear in the
    conditions and T, so the problem is convex and has one minimum, wherever it lies.
    """
    free = [2, 3, 4]

    def unpack(x):
        q = Q.copy()
        q[free] = x[:3]
        return q, x[3]

    def constraint(x):
        q, t = unpack(x)
        p = model.coefficients(q)
        return basis_derivative(1.0, p.shape[0] - 2)[0] @ p - np.asarray(velocity) * t

    brute = optimize.minimize(lambda x: _objective(model, *unpack(x)), np.append(Q[free], start),
                              method='SLSQP', tol=1e-14,
                              constraints=[{'type': 'eq', 'fun': constraint}],
                              options={'maxiter': 500})
    assert brute.success and np.abs(constraint(brute.x)).max() < 1e-8
    return float(brute.x[3])


def test_a_free_duration_meets_the_constraint_or_is_refused_when_it_would_be_negative(model):
    # A grid of final velocities, each from two starting durations (a free one does not
    # depend on where it starts): the closest point needs T <= 0 for velocities far from any
    # demonstrated (downwards here), which is refused; every other one meets the velocity.
    met, refused = [], []
    for vx in np.linspace(-3.0, 3.0, 7):
        for vz in np.linspace(-3.0, 3.0, 7):
            closest = _closest_duration(model, [vx, vz], 0.8)
            assert abs(closest) > 1e-3, 'too near the boundary to tell the branch'
            for start in (0.2, 3.0):
                try:
                    res = model.constrain_final_velocity(
                        Q, start, {'x': vx, 'z': vz}, free=('end.x', 'end.z', 'target.x'),
                        free_duration=True)
                except ConstraintError as exc:
                    assert 'fix the duration instead' in str(exc)
                    refused.append((vx, vz, closest))
                    continue
                _assert_meets(model, res, [vx, vz])
                assert res.duration == pytest.approx(closest, abs=1e-5)
                met.append((vx, vz, closest))
    # Each example through the branch the optimiser's duration says, and each branch taken by
    # a good share of them.
    assert [c for *_, c in met if c <= 0] == [] and [c for *_, c in refused if c >= 0] == []
    assert len(met) + len(refused) == 98
    assert len(met) >= 40 and len(refused) >= 30, (len(met), len(refused))


@pytest.mark.parametrize('free_duration', [False, True])
def test_closest_is_the_minimum_mahalanobis_distance(model, free_duration):
    free = [2, 3, 4]
    target = {'z': 0.2}
    res = model.constrain_final_velocity(Q, 0.8, target, free=[NAMES[k] for k in free],
                                         free_duration=free_duration)
    assert res.satisfied
    assert_allclose(res.mahalanobis ** 2, _objective(model, res.conditions, res.duration),
                    rtol=1e-12)

    # Brute force: a general optimiser on the same objective and (nonlinear in T) constraint.
    def unpack(x):
        q = Q.copy()
        q[free] = x[:3]
        return q, (x[3] if free_duration else 0.8)

    def objective(x):
        return _objective(model, *unpack(x))

    def constraint(x):
        q, t = unpack(x)
        return final_velocity(model.coefficients(q), t)[1] - 0.2

    start = np.append(Q[free], 0.8) if free_duration else Q[free].copy()
    brute = optimize.minimize(objective, start, method='SLSQP', tol=1e-14,
                              constraints=[{'type': 'eq', 'fun': constraint}],
                              options={'maxiter': 500})
    assert brute.success and abs(constraint(brute.x)) < 1e-8
    assert res.mahalanobis ** 2 <= brute.fun * (1.0 + 1e-7)
    assert_allclose(res.conditions[free], unpack(brute.x)[0][free], atol=1e-5)
    # Any other feasible point (along the constraint's null space) is farther.
    if not free_duration:
        g = final_velocity_rows(model.n_harmonics, 2, [1], 0.8)
        null = np.linalg.svd(g @ model.coefficient_map.matrix[:, free])[2][1:].T
        rng = np.random.default_rng(3)
        for _ in range(50):
            q = res.conditions.copy()
            q[free] += null @ rng.normal(scale=0.05, size=2)
            assert abs(final_velocity(model.coefficients(q), 0.8)[1] - 0.2) < 1e-9
            assert _objective(model, q, 0.8) >= res.mahalanobis ** 2


def test_a_free_duration_is_never_farther(model):
    fixed = model.constrain_final_velocity(Q, 0.8, {'x': 0.1, 'z': 0.2},
                                           free=('end.x', 'end.z'))
    free = model.constrain_final_velocity(Q, 0.8, {'x': 0.1, 'z': 0.2},
                                          free=('end.x', 'end.z'), free_duration=True)
    assert fixed.satisfied and free.satisfied
    assert free.mahalanobis <= fixed.mahalanobis + 1e-12
    assert free.duration != 0.8


def test_closest_and_min_norm_agree_when_the_constraint_fixes_the_free_conditions(model):
    a = model.constrain_final_velocity(Q, 0.8, {'x': 0.1, 'z': 0.2}, free=('end.x', 'end.z'))
    b = model.constrain_final_velocity(Q, 0.8, {'x': 0.1, 'z': 0.2}, free=('end.x', 'end.z'),
                                       method='min_norm')
    assert_allclose(a.conditions, b.conditions, atol=1e-10)
    assert a.mahalanobis == pytest.approx(b.mahalanobis, rel=1e-8)


def test_degenerate_covariance_is_regularised(model):
    # Training conditions on a line (target.x = end.x) and fewer rows than dimensions: Sigma
    # is singular; the shrunk correlations still give a finite, exact solution.
    rng = np.random.default_rng(5)
    rows = rng.normal([0.0, 1.0, 0.4, 0.5, 0.0], 0.1, size=(4, 5))
    rows[:, 4] = rows[:, 2]
    durations = rng.uniform(0.6, 1.0, 4)
    training = TrainingDistribution.of(rows, durations)
    assert np.linalg.matrix_rank(training.covariance) < 6
    precision = training.precision()
    assert np.all(np.isfinite(precision))
    res = constrain_final_velocity(model.coefficient_map, model.variable_names, NAMES, Q, 0.8,
                                   {'z': 0.2}, free=('end.x', 'end.z', 'target.x'),
                                   method='closest', training=training)
    assert res.satisfied and np.isfinite(res.mahalanobis)
    # A condition that never varied (variance 0) is floored, not divided by.
    rows[:, 3] = 0.5
    res = constrain_final_velocity(model.coefficient_map, model.variable_names, NAMES, Q, 0.8,
                                   {'z': 0.2}, free=('end.x', 'end.z'), method='closest',
                                   training=TrainingDistribution.of(rows, durations))
    assert res.satisfied and np.all(np.isfinite(res.conditions))


def test_far_solutions_are_warned_about(model):
    mean = model.training.conditions_mean
    t = model.training.durations_mean
    near = model.constrain_final_velocity(mean, t, {'z': float(final_velocity(
        model.coefficients(mean), t)[1])}, free=('end.x', 'end.z'))
    assert near.mahalanobis < 1e-6 and not near.far_from_training
    with pytest.warns(ConstraintWarning, match='Mahalanobis'):
        far = model.constrain_final_velocity(Q, 0.8, {'z': 5.0}, free=('end.x', 'end.z'))
    assert far.far_from_training and far.mahalanobis > far.mahalanobis_threshold
    assert far.mahalanobis_threshold == pytest.approx(np.sqrt(stats.chi2.ppf(0.999, 6)))


def test_closest_method_errors(model):
    with pytest.raises(ConstraintError, match='needs the training'):
        constrain_final_velocity(model.coefficient_map, model.variable_names, NAMES, Q, 0.8,
                                 {'z': 0.2}, method='closest')
    with pytest.raises(ConstraintError, match='method must be one of'):
        model.constrain_final_velocity(Q, 0.8, {'z': 0.2}, method='nearest')
    with pytest.raises(ConstraintError, match='free_duration'):
        model.constrain_final_velocity(Q, 0.8, {'z': 0.2}, method='min_norm',
                                       free_duration=True)


def test_duration_named_among_the_free_conditions_frees_it(model):
    named = model.constrain_final_velocity(Q, 0.8, {'z': 0.2},
                                           free=('end.x', 'end.z', 'duration'))
    flag = model.constrain_final_velocity(Q, 0.8, {'z': 0.2}, free=('end.x', 'end.z'),
                                          free_duration=True)
    assert_array_equal(named.conditions, flag.conditions)
    assert named.duration == flag.duration != 0.8
    assert_allclose(final_velocity(named.coefficients, named.duration)[1], 0.2, atol=1e-9)
