"""Limits: peak velocity and acceleration over the rest of a phase, and re-timing to meet them."""

import math

from motion_model.core import evaluate, InputError, PhaseModel
from motion_model.core.limits import Limits, peaks, retime, stretch, within_limits
import numpy as np
from numpy.testing import assert_allclose
import pytest

NAMES = ('start.x', 'start.z', 'end.x', 'end.z')
Q = np.array([0.01, 1.02, 0.38, 0.52])
DURATION = 0.5


@pytest.fixture(scope='module')
def model():
    rng = np.random.default_rng(0)
    demos, rows = [], []
    for _ in range(20):
        q = rng.normal([0.0, 1.0, 0.4, 0.5], 0.1)
        p = np.zeros((10, 2))
        p[0], p[1] = q[:2], q[2:] - q[:2]
        p[2] = [0.1 * (q[3] - q[1]), 0.2 * (q[2] - q[0])]
        p[3] = [0.02 * q[0], -0.03 * q[3]]
        p[6] = [0.01, -0.015]
        p[2:] += rng.normal(scale=1e-3, size=(8, 2))
        y, _, _ = evaluate(p, np.linspace(0, 1, 200), 1.0)
        demos.append((np.linspace(0, 1.0, 200), y))
        rows.append(q)
    return PhaseModel(n_harmonics=8, variable_names=('x', 'z'), condition_names=NAMES,
                      name='down').fit(demos, np.array(rows))


def dense(p, duration, tau1, count=100001):
    _, v, a = evaluate(p, np.linspace(tau1, 1.0, count), duration)
    return v, a


@pytest.mark.parametrize('tau1', [0.0, 0.25, 0.7, 0.97])
def test_peaks_match_dense_sampling(model, tau1):
    p = model.coefficients(Q)
    found = peaks(p, DURATION, tau1)
    v, a = dense(p, DURATION, tau1)
    # Never below the densest sampling, and above it by no more than its own grid error.
    for value, exact in ((found.speed, np.linalg.norm(v, axis=1).max()),
                         (found.acceleration_norm, np.linalg.norm(a, axis=1).max())):
        assert exact - 1e-12 <= value <= exact * (1.0 + 1e-6)
    assert_allclose(found.velocity, np.abs(v).max(axis=0), rtol=1e-6)
    assert_allclose(found.acceleration, np.abs(a).max(axis=0), rtol=1e-6)
    assert tau1 <= found.tau_speed <= 1.0 and tau1 <= found.tau_acceleration <= 1.0
    at = evaluate(p, [found.tau_acceleration], DURATION)[2]
    assert_allclose(np.linalg.norm(at), found.acceleration_norm, rtol=1e-12)


def test_peaks_scale_with_the_duration(model):
    p = model.coefficients(Q)
    one, two = peaks(p, DURATION), peaks(p, 2 * DURATION)
    assert_allclose(two.speed, one.speed / 2, rtol=1e-12)
    assert_allclose(two.acceleration_norm, one.acceleration_norm / 4, rtol=1e-12)


def handoff(p, duration, p_new, duration_new, tau1):
    old = evaluate(p, [tau1], duration)
    new = evaluate(p_new, [tau1], duration_new)
    return old, new


@pytest.mark.parametrize('tau1', [0.0, 0.4, 0.8])
def test_retime_meets_the_limits_and_keeps_the_hand_off(model, tau1):
    p = model.replanner().correct(model.coefficients(Q), tau1, None, [0.08, -0.1]).coefficients
    before = peaks(p, DURATION, tau1)
    limits = Limits(math.inf, 0.5 * before.acceleration_norm)
    assert not within_limits(p, DURATION, limits, tau1)
    result = retime(p, DURATION, limits, tau1, final_velocity=[1])
    assert result.feasible and result.kept == 1.0 and result.duration > DURATION
    assert 're-timed' in result.reason
    v, a = dense(result.coefficients, result.duration, tau1)
    assert np.linalg.norm(a, axis=1).max() <= limits.max_acceleration
    assert within_limits(result.coefficients, result.duration, limits, tau1)
    old, new = handoff(p, DURATION, result.coefficients, result.duration, tau1)
    assert_allclose(new[0], old[0], atol=1e-12)            # position at tau_1
    assert_allclose(new[1], old[1], atol=1e-10)            # velocity [m/s] at tau_1
    end_old = evaluate(p, [1.0], DURATION)
    end_new = evaluate(result.coefficients, [1.0], result.duration)
    assert_allclose(end_new[0], end_old[0], atol=1e-12)    # the same end point
    assert_allclose(end_new[1][0, 1], end_old[1][0, 1], atol=1e-10)   # kept final vz
    # Not much longer than needed: 1 % shorter breaks the limit.
    shorter = retime(p, DURATION, limits, tau1, max_duration=0.99 * result.duration,
                     final_velocity=[1])
    assert not shorter.feasible


def test_a_plan_within_the_limits_is_unchanged(model):
    p = model.coefficients(Q)
    result = retime(p, DURATION, Limits(1e3, 1e4), 0.3)
    assert result.coefficients is p or result.coefficients.tobytes() == p.tobytes()
    assert result.duration == DURATION and result.feasible and result.reason == ''


def test_per_variable_limits(model):
    p = model.coefficients(Q)
    pk = peaks(p, DURATION)
    limits = Limits(np.array([np.inf, 0.8 * pk.velocity[1]]), np.array([np.inf, np.inf]))
    result = retime(p, DURATION, limits, 0.0, keep_velocity=False)
    assert result.feasible
    assert peaks(result.coefficients, result.duration).velocity[1] <= limits.max_velocity[1]
    assert_allclose(result.duration, DURATION / 0.8, rtol=2e-3)


def test_a_deadline_keeps_the_feasible_share_of_a_correction(model):
    base = model.coefficients(Q)
    tau1 = 0.5
    moved = model.replanner().correct(base, tau1, None, [0.15, 0.0]).coefficients
    low = peaks(base, DURATION, tau1).acceleration_norm
    high = peaks(moved, DURATION, tau1).acceleration_norm
    assert high > 1.1 * low
    limit = 0.5 * (low + high)
    limits = Limits(math.inf, limit)
    result = retime(moved, DURATION, limits, tau1, max_duration=DURATION, base=base)
    assert result.feasible and result.duration == DURATION and 0.0 < result.kept < 1.0
    assert 'deadline' in result.reason
    _, a = dense(result.coefficients, DURATION, tau1)
    assert np.linalg.norm(a, axis=1).max() <= limit
    expected = base + result.kept * (moved - base)
    assert_allclose(result.coefficients, expected, atol=1e-15)
    # A share slightly larger breaks the limit: the kept share is the largest one.
    more = base + min(result.kept + 0.01, 1.0) * (moved - base)
    assert not within_limits(more, DURATION, limits, tau1)


def test_an_impossible_plan_is_reported(model):
    p = model.coefficients(Q)
    pk = peaks(p, DURATION, 0.3)
    # The velocity at the hand-off is kept, so a limit below it cannot be met by any T'.
    hand_off = np.linalg.norm(evaluate(p, [0.3], DURATION)[1])
    result = retime(p, DURATION, Limits(0.5 * hand_off, math.inf), 0.3)
    assert not result.feasible and 'cannot meet the limits' in result.reason
    assert pk.speed >= hand_off


@pytest.mark.parametrize('kwargs, match', [
    ({'duration': 0.0}, 'duration'),
    ({'tau1': 1.0}, 'tau_1 must be < 1'),
    ({'limits': Limits(-1.0, 1.0)}, 'max_velocity must be > 0'),
    ({'limits': Limits(1.0, np.array([1.0, 2.0, 3.0]))}, 'max_acceleration must be'),
])
def test_bad_limit_requests(model, kwargs, match):
    args = {'coefficients': model.coefficients(Q), 'duration': DURATION,
            'limits': Limits(0.1, 0.1), 'tau1': 0.2}
    args.update(kwargs)
    with pytest.raises(InputError, match=match):
        retime(**args)


def test_peaks_of_random_plans_are_never_below_dense_sampling():
    rng = np.random.default_rng(7)
    for _ in range(30):
        n = int(rng.integers(1, 16))
        p = rng.normal(size=(n + 2, 3)) / (1.0 + np.arange(n + 2))[:, None] ** rng.uniform(0, 2)
        tau1 = float(rng.uniform(0.0, 0.95))
        found = peaks(p, 0.7, tau1)
        v, a = dense(p, 0.7, tau1, 20001)
        for value, exact in ((found.speed, np.linalg.norm(v, axis=1).max()),
                             (found.acceleration_norm, np.linalg.norm(a, axis=1).max())):
            assert exact * (1.0 - 1e-12) <= value <= exact * (1.0 + 1e-4)
        assert np.all(found.acceleration >= np.abs(a).max(axis=0) * (1.0 - 1e-12))


def test_stretch_keeps_the_hand_off_velocity_in_metres_per_second(model):
    p = model.coefficients(Q)
    slower = stretch(p, 0.4, 1.6, final_velocity=[0])
    old = evaluate(p, [0.4, 1.0], DURATION)
    new = evaluate(slower, [0.4, 1.0], 1.6 * DURATION)
    assert_allclose(new[0], old[0], atol=1e-12)
    assert_allclose(new[1][0], old[1][0], atol=1e-11)
    assert_allclose(new[1][1, 0], old[1][1, 0], atol=1e-11)
    assert stretch(p, 0.4, 1.0).tobytes() == p.tobytes()
    # Without keeping it, velocities simply scale down.
    assert_allclose(stretch(p, 0.4, 2.0, keep_velocity=False), p)
    with pytest.raises(InputError, match='factor'):
        stretch(p, 0.4, 0.0)
