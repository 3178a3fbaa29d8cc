"""Replanning (eq. 10): both modes, velocity continuity, and the untouched past."""

from hypothesis import given, settings
from hypothesis import strategies as st
from motion_model.core import (basis, basis_derivative, ConditionError, evaluate, InputError,
                               PhaseModel, REPLAN_MODES, ReplanError, samples_from, splice)
from motion_model.core.basis import basis_all, basis_higher_derivative, derivative_gram
from motion_model.core.replanning import DEFAULT_REPLAN_MODE, smooth_correction
import numpy as np
from numpy.testing import assert_allclose, assert_array_equal
import pytest

NAMES = ('start.x', 'start.z', 'end.x', 'end.z')


@pytest.fixture(scope='module')
def model():
    rng = np.random.default_rng(0)
    demos, rows = [], []
    for _ in range(20):
        q = rng.normal([0.0, 1.0, 0.4, 0.5], 0.1)
        p = np.zeros((8, 2))
        p[0], p[1] = q[:2], q[2:] - q[:2]
        p[2] = [0.1 * (q[3] - q[1]), 0.2 * (q[2] - q[0])]
        p[3] = [0.02 * q[0], -0.03 * q[3]]
        p[2:] += rng.normal(scale=1e-3, size=(6, 2))
        y, _, _ = evaluate(p, np.linspace(0, 1, 200), 1.0)
        demos.append((np.linspace(0, 1.0, 200), y))
        rows.append(q)
    return PhaseModel(n_harmonics=6, variable_names=('x', 'z'), condition_names=NAMES,
                      name='down').fit(demos, np.array(rows))


Q = np.array([0.01, 1.02, 0.38, 0.52])
DURATION = 0.9


def state(p, tau):
    return basis(tau, p.shape[0] - 2)[0] @ p, basis_derivative(tau, p.shape[0] - 2)[0] @ p


@pytest.mark.parametrize('mode', REPLAN_MODES)
@pytest.mark.parametrize('keep_velocity', [True, False])
def test_passes_through_the_new_state_and_target(model, mode, keep_velocity):
    p = model.coefficients(Q)
    tau1 = 0.37
    dy = np.array([0.012, -0.02])
    dyf = np.array([-0.05, 0.03])
    res = model.replanner(mode, keep_velocity).correct(p, tau1, dy, dyf, Q)
    y_old, v_old = state(p, tau1)
    y_new, v_new = state(res.coefficients, tau1)
    assert_allclose(y_new, y_old + dy, atol=1e-12)
    assert_allclose(state(res.coefficients, 1.0)[0], state(p, 1.0)[0] + dyf, atol=1e-12)
    if keep_velocity:
        assert_allclose(v_new, v_old, atol=1e-12)
    else:
        assert not np.allclose(v_new, v_old, atol=1e-6)
    assert_allclose(res.conditions[2:], Q[2:] + dyf, atol=1e-15)
    assert res.mode == mode and res.tau == tau1


def test_minimal_mode_is_the_minimum_norm_change_per_variable(model):
    p = model.coefficients(Q)
    tau1, dy, dyf = 0.5, np.array([0.01, 0.0]), np.array([0.0, -0.04])
    res = model.replanner('minimal', keep_velocity=False).correct(p, tau1, dy, dyf)
    a = np.vstack([basis(tau1, 6), basis(1.0, 6)])          # [Phi(tau1) Phi(1)]^T, eq. 10
    assert_allclose(res.coefficients - p, np.linalg.pinv(a) @ np.vstack([dy, dyf]), atol=1e-14)
    assert res.hyperplane_residual == 0.0 and res.conditions is None


def test_hyperplane_mode_moves_along_the_regression(model):
    p = model.coefficients(Q)
    # Four free conditions, four rows (2 variables x state and target): met on the hyperplane.
    res = model.replanner('hyperplane', keep_velocity=False).correct(
        p, 0.4, [0.01, -0.01], [0.02, 0.03], Q)
    assert res.hyperplane_residual <= 1e-12
    assert_allclose(res.coefficients, model.coefficients(res.conditions), atol=1e-12)


def test_hyperplane_mode_falls_back_to_exactness_and_reports_the_miss(model):
    p = model.coefficients(Q)
    res = model.replanner('hyperplane', free=('end.x', 'end.z')).correct(
        p, 0.4, [0.01, -0.01], [0.02, 0.03], Q)
    assert res.hyperplane_residual > 1e-6
    assert_allclose(state(res.coefficients, 0.4)[0], state(p, 0.4)[0] + [0.01, -0.01],
                    atol=1e-12)
    assert_allclose(state(res.coefficients, 0.4)[1], state(p, 0.4)[1], atol=1e-12)


def test_splice_leaves_earlier_samples_bit_identical(model):
    traj = model.generate(Q, DURATION, rate_hz=200.0)
    tau1 = 0.41
    res = model.replanner().correct(traj.coefficients, tau1, [0.02, 0.01], [0.05, -0.02], Q)
    new = splice(traj, res)
    first = int(np.searchsorted(traj.time, tau1 * DURATION))
    assert first > 0
    for name in ('positions', 'velocities', 'accelerations'):
        old_a, new_a = getattr(traj, name), getattr(new, name)
        assert old_a[:first].tobytes() == new_a[:first].tobytes()
        assert not np.allclose(old_a[first:], new_a[first:])
    assert_array_equal(new.time, traj.time)
    y, v, a = evaluate(res.coefficients, traj.tau[first:], DURATION)
    assert_array_equal(new.positions[first:], y)
    assert_allclose(new.positions[-1], Q[2:] + [0.05, -0.02], atol=1e-12)
    # Target change only (no deviation), replanned at a sample: the hand-off sample keeps the
    # planned position and velocity, and later steps are bounded by the accelerations.
    k = 82
    res2 = model.replanner().correct(traj.coefficients, traj.tau[k], None, [0.05, -0.02], Q)
    new2 = splice(traj, res2)
    assert_allclose(new2.positions[k], traj.positions[k], atol=1e-12)
    assert_allclose(new2.velocities[k], traj.velocities[k], atol=1e-12)
    dt = traj.time[1] - traj.time[0]
    a_max = np.abs(new2.accelerations).max()
    assert np.abs(np.diff(new2.velocities, axis=0)).max() <= a_max * dt * 1.01


def test_samples_from_returns_only_the_future(model):
    p = model.coefficients(Q)
    times = np.linspace(0.0, DURATION, 91)
    t, y, v, a = samples_from(p, DURATION, times, 0.5)
    assert t[0] >= 0.5 * DURATION and t.shape[0] == y.shape[0] == 46
    assert_array_equal(t, times[45:])


@settings(max_examples=40, deadline=None, derandomize=True)
@given(tau1=st.floats(0.0, 0.95), dy=st.lists(st.floats(-0.1, 0.1), min_size=2, max_size=2),
       dyf=st.lists(st.floats(-0.2, 0.2), min_size=2, max_size=2),
       mode=st.sampled_from(REPLAN_MODES))
def test_replanning_invariants(model, tau1, dy, dyf, mode):
    p = model.coefficients(Q)
    planner = model.replanner(mode=mode)
    res = planner.correct(p, tau1, dy, dyf, Q)
    y_old, v_old = state(p, tau1)
    y_new, v_new = state(res.coefficients, tau1)
    scale = 1e-9 / (1.0 - tau1) ** 2
    assert_allclose(y_new, y_old + dy, atol=scale)
    assert_allclose(v_new, v_old, atol=scale * 10)
    assert_allclose(state(res.coefficients, 1.0)[0], state(p, 1.0)[0] + dyf, atol=scale)


def test_replanner_is_reusable_and_matches_a_fresh_one(model):
    p = model.coefficients(Q)
    planner = model.replanner()
    a = planner.correct(p, 0.3, [0.01, 0.0], [0.0, 0.02])
    b = planner.correct(p, 0.3, [0.01, 0.0], [0.0, 0.02])
    assert_array_equal(a.coefficients, b.coefficients)
    fresh = model.replanner().correct(p, 0.3, [0.01, 0.0], [0.0, 0.02])
    assert_array_equal(a.coefficients, fresh.coefficients)


@pytest.mark.parametrize('kwargs, match', [
    ({'tau1': 1.0}, r'tau_1 must be in \[0, 1\)'),
    ({'tau1': -0.1}, r'tau_1 must be in \[0, 1\)'),
    ({'state_deviation': [0.1]}, r'state_deviation must have shape \(2,\)'),
    ({'target_change': [0.1, np.nan]}, 'target_change contains NaN'),
    ({'mode': 'best'}, 'mode must be one of'),
])
def test_bad_replanning_requests(model, kwargs, match):
    args = {'tau1': 0.5, 'state_deviation': [0.0, 0.0], 'target_change': [0.0, 0.0]}
    args.update(kwargs)
    mode = args.pop('mode', DEFAULT_REPLAN_MODE)
    with pytest.raises(ReplanError, match=match):
        model.replanner(mode).correct(model.coefficients(Q), **args)


def test_bad_coefficients_and_conditions(model):
    with pytest.raises(ReplanError, match='coefficients must have shape'):
        model.replanner().correct(np.zeros((5, 2)), 0.5)
    with pytest.raises(ConditionError, match=r'expected 4 condition values \(start.x'):
        model.replanner().correct(model.coefficients(Q), 0.5, conditions=Q[:3])
    with pytest.raises(ConditionError, match="condition 'end.z' is NaN"):
        model.replanner().correct(model.coefficients(Q), 0.5, conditions=[*Q[:3], np.nan])


def test_free_conditions_and_kept_velocities_are_named(model):
    # By name, as the final-velocity constraint and GenerateTrajectory take them.
    with pytest.raises(ConditionError, match=r"phase 'down': unknown free condition\(s\) "
                       r"\['end.y'\]; the conditions are \('start.x'"):
        model.replanner('hyperplane', free=['end.x', 'end.y'])
    with pytest.raises(InputError, match=r"phase 'down': unknown variable\(s\) \['y'\] in "
                       'final_velocity'):
        model.replanner(final_velocity=['y'])
    with pytest.raises(ReplanError, match='needs at least one free condition'):
        model.replanner('hyperplane', free=[])
    # Only the named conditions move on the hyperplane (the ends are set to the new target):
    # freeing start.x leaves start.z where it was.
    res = model.replanner('hyperplane', free=['start.x']).correct(
        model.coefficients(Q), 0.4, [0.01, -0.01], [0.0, 0.0], Q)
    assert res.conditions[1:].tolist() == Q[1:].tolist()
    assert abs(res.conditions[0] - Q[0]) > 1e-6


# -- the smooth mode -------------------------------------------------------------------------

@pytest.mark.parametrize('order', [1, 2, 3])
@pytest.mark.parametrize('tau1', [0.0, 0.3, 0.77, 0.999])
def test_derivative_gram_is_the_integral(order, tau1):
    n = 9
    nodes, weights = np.polynomial.legendre.leggauss(60)
    tau = tau1 + (1.0 - tau1) * (nodes + 1.0) / 2.0
    rows = basis_higher_derivative(tau, n, order)
    quadrature = (rows * (weights * (1.0 - tau1) / 2.0)[:, None]).T @ rows
    gram = derivative_gram(tau1, n, order)
    assert_allclose(gram, quadrature, rtol=1e-11, atol=1e-11 * np.abs(gram).max())
    assert_array_equal(gram, gram.T)


def test_higher_derivatives_match_basis_all():
    tau = np.linspace(0.0, 1.0, 17)
    phi, dphi, ddphi = basis_all(tau, 7)
    for order, expected in enumerate((phi, dphi, ddphi)):
        assert_allclose(basis_higher_derivative(tau, 7, order), expected, atol=1e-12)
    # Third derivative by differencing the second.
    h = 1e-5
    diff = (basis_higher_derivative(tau + h, 7, 2) - basis_higher_derivative(tau - h, 7, 2))
    assert_allclose(basis_higher_derivative(tau, 7, 3), diff / (2 * h), rtol=1e-6, atol=1e-3)


def _energy(delta, tau1, order=2):
    """Integral over [tau_1, 1] of |Delta Y^(order)|^2 by Gauss-Legendre quadrature."""
    nodes, weights = np.polynomial.legendre.leggauss(80)
    tau = tau1 + (1.0 - tau1) * (nodes + 1.0) / 2.0
    values = basis_higher_derivative(tau, delta.shape[0] - 2, order) @ delta
    return float(np.sum(weights[:, None] * values ** 2) * (1.0 - tau1) / 2.0)


def test_smooth_is_the_least_acceleration_energy_correction(model):
    p = model.coefficients(Q)
    tau1, dyf = 0.45, np.array([0.05, -0.03])
    smooth = model.replanner('smooth').correct(p, tau1, None, dyf).coefficients - p
    minimal = model.replanner('minimal').correct(p, tau1, None, dyf).coefficients - p
    best = _energy(smooth, tau1)
    assert best < 0.5 * _energy(minimal, tau1)
    # Brute force: every feasible correction is smooth + a null-space direction of the rows;
    # none of many random ones (nor small steps along them) has less energy.
    rows = np.vstack([basis(tau1, 6), basis(1.0, 6), basis_derivative(tau1, 6)])
    null = np.linalg.svd(rows)[2][3:].T
    rng = np.random.default_rng(1)
    for _ in range(200):
        step = null @ rng.normal(size=(null.shape[1], 2)) * rng.choice([1e-4, 1e-2, 1.0])
        assert _energy(smooth + step, tau1) >= best * (1.0 - 1e-9)
    assert model.replanner('smooth').correct(p, tau1).coefficients.tobytes() == p.tobytes()


@pytest.mark.parametrize('mode', REPLAN_MODES)
@pytest.mark.parametrize('tau1', [0.0, 0.3, 0.6, 0.8, 0.95])
def test_every_mode_is_continuous_at_the_hand_off_and_keeps_the_past(model, mode, tau1):
    traj = model.generate(Q, DURATION, rate_hz=200.0)
    res = model.replanner(mode).correct(traj.coefficients, tau1, None, [0.05, -0.1], Q)
    new = splice(traj, res)
    first = int(np.searchsorted(traj.time, tau1 * DURATION))
    for name in ('positions', 'velocities', 'accelerations'):
        assert getattr(traj, name)[:first].tobytes() == getattr(new, name)[:first].tobytes()
    # Position and velocity [m/s] at tau_1 of the old and the new plan.
    old = evaluate(traj.coefficients, [tau1], DURATION)
    after = evaluate(res.coefficients, [tau1], DURATION)
    assert_allclose(after[0], old[0], atol=1e-12)
    assert_allclose(after[1], old[1], atol=1e-11)
    assert_allclose(new.positions[-1], Q[2:] + [0.05, -0.1], atol=1e-12)


@pytest.mark.parametrize('mode', REPLAN_MODES)
def test_every_mode_keeps_a_constrained_final_velocity(model, mode):
    p = model.coefficients(Q)
    res = model.replanner(mode, final_velocity=['z']).correct(
        p, 0.5, [0.01, 0.0], [0.04, -0.02], Q)
    end_old, end_new = state(p, 1.0)[1], state(res.coefficients, 1.0)[1]
    assert_allclose(end_new[1], end_old[1], atol=1e-11)
    assert abs(end_new[0] - end_old[0]) > 1e-6        # x is free to change its end velocity
    assert_allclose(state(res.coefficients, 0.5)[0], state(p, 0.5)[0] + [0.01, 0.0],
                    atol=1e-12)
    assert_allclose(state(res.coefficients, 1.0)[0], state(p, 1.0)[0] + [0.04, -0.02],
                    atol=1e-12)


def test_smooth_is_the_default_and_jerk_energy_is_available(model):
    assert DEFAULT_REPLAN_MODE == 'smooth' and model.replanner().mode == 'smooth'
    p = model.coefficients(Q)
    jerk = model.replanner(energy_order=3).correct(p, 0.4, None, [0.05, 0.0]).coefficients - p
    acc = model.replanner().correct(p, 0.4, None, [0.05, 0.0]).coefficients - p
    assert _energy(jerk, 0.4, 3) < _energy(acc, 0.4, 3)
    assert _energy(acc, 0.4, 2) < _energy(jerk, 0.4, 2)
    with pytest.raises(ReplanError, match='energy_order'):
        model.replanner(energy_order=4)


def test_smooth_correction_meets_given_slopes():
    delta = smooth_correction(6, 0.3, [0.0, 0.01], [0.0, 0.0], [0.2, -0.1], [0.5, 0.0], [0])
    ends = np.array([0.3, 1.0])
    y, dy = basis(ends, 6) @ delta, basis_derivative(ends, 6) @ delta
    assert_allclose(y, [[0.0, 0.01], [0.0, 0.0]], atol=1e-13)
    assert_allclose(dy[0], [0.2, -0.1], atol=1e-12)
    assert_allclose(dy[1, 0], 0.5, atol=1e-12)
