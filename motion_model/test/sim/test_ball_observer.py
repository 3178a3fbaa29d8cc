"""Tests of the simulated ball tracker: noisy observations and the catch point they predict."""

from motion_model.sim.ball_observer import BallObserver
from motion_model.sim.errors import ParameterError, StateError
from motion_model.sim.world import ball_state, time_to_height
import numpy as np
from numpy.testing import assert_allclose
import pytest

RELEASE, VELOCITY, HEIGHT, RATE = np.array([0.55, 0.2]), np.array([-0.3, 3.0]), -0.13, 250.0


def true_target():
    delay = time_to_height(RELEASE, VELOCITY, HEIGHT)
    point, _ = ball_state(RELEASE, VELOCITY, delay)
    return point, delay


def observe_flight(observer, samples):
    """Observe the first `samples` points of the flight at RATE; return the last time."""
    t = 0.0
    for k in range(samples):
        t = k / RATE
        position, _ = ball_state(RELEASE, VELOCITY, t)
        observer.observe(t, position)
    return t


def test_without_noise_the_prediction_is_the_true_crossing():
    observer = BallObserver(0.0)
    observe_flight(observer, 2)
    assert observer.catch_target(HEIGHT) is None          # 2 < min_observations
    observer = BallObserver(0.0)
    observe_flight(observer, 3)
    point, delay = true_target()
    target = observer.catch_target(HEIGHT)
    assert_allclose(target.point, [point[0], HEIGHT], atol=1e-9)
    assert target.time == pytest.approx(delay, abs=1e-9)
    # The ball never gets as high as 5 m: no crossing to catch at.
    assert observer.catch_target(5.0) is None


def test_with_noise_the_prediction_converges_as_the_ball_flies():
    point, delay = true_target()
    errors = {5: [], 30: [], 100: []}
    for seed in range(30):
        for samples in errors:
            observer = BallObserver(0.005, seed=seed)
            observe_flight(observer, samples)
            target = observer.catch_target(HEIGHT)
            errors[samples].append(np.linalg.norm(target.point - [point[0], HEIGHT]))
    early, middle, late = (float(np.median(errors[n])) for n in (5, 30, 100))
    # A few frames after the release the catch point is centimetres off; near the end of the
    # flight (100 of ~170 frames) it is within a few millimetres.
    assert early > 0.02
    assert early > 3 * middle > 3 * late
    assert late < 0.005


def test_reset_starts_a_new_flight_and_bad_input_is_refused():
    observer = BallObserver(0.001)
    t = observe_flight(observer, 10)
    assert observer.observations == 10
    with pytest.raises(StateError, match='not after the last observation'):
        observer.observe(t, RELEASE)
    observer.reset()
    assert observer.observations == 0 and observer.catch_target(HEIGHT) is None
    observer.observe(t, RELEASE)      # a new flight may start at any time
    with pytest.raises(ParameterError, match='noise_m'):
        BallObserver(-0.1)
    with pytest.raises(ParameterError, match='min_observations'):
        BallObserver(0.0, min_observations=1)


def test_the_fit_is_reused_until_the_next_observation():
    observer = BallObserver(0.003, seed=1)
    t = observe_flight(observer, 10)
    assert observer.last_time == t
    first = observer.estimate()
    assert observer.estimate() is first          # asked again: the same fit, not refitted
    observer.observe(t + 1.0 / RATE, ball_state(RELEASE, VELOCITY, t + 1.0 / RATE)[0])
    assert observer.estimate() is not first
    observer.reset()
    assert observer.last_time is None and observer.estimate() is None
