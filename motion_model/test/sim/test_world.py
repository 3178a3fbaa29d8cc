"""Tests of the juggling world: ballistic formulas, toss, catch and drop rules, catch target."""

import math

from hypothesis import given, settings
from hypothesis import strategies as st
from motion_model.sim.errors import ParameterError, StateError
from motion_model.sim.world import (
    ball_state, BallState, GRAVITY, JugglingWorld, time_to_height, WorldParams)
import numpy as np
from numpy.testing import assert_allclose
import pytest
from scipy.integrate import solve_ivp


def minimum_jerk(p0, p1, duration, t):
    """Return position, velocity, acceleration (2,) of a rest-to-rest minimum-jerk motion."""
    p0, p1 = np.asarray(p0, float), np.asarray(p1, float)
    s = min(max(t / duration, 0.0), 1.0)
    d = p1 - p0
    return (p0 + d * (10 * s**3 - 15 * s**4 + 6 * s**5),
            d * (30 * s**2 - 60 * s**3 + 30 * s**4) / duration,
            d * (60 * s - 180 * s**2 + 120 * s**3) / duration**2)


TOSS_START, TOSS_END, TOSS_DURATION = (0.50, -0.15), (0.42, 0.15), 0.24


def toss_world(params=None, rate_hz=240.0):
    """Run the scripted minimum-jerk toss until the world releases; return world and event."""
    world = JugglingWorld(params)
    dt = 1.0 / rate_hz
    for k in range(int(TOSS_DURATION * rate_hz) + 1):
        t = k * dt
        p, v, a = minimum_jerk(TOSS_START, TOSS_END, TOSS_DURATION, t)
        events = world.step(t, p, v, a)
        if events:
            return world, events[0]
    raise AssertionError('the toss criterion never fired')


# -- ballistic formulas ---------------------------------------------------------------------
def test_ball_state_matches_hand_computed_values():
    p, v = ball_state([0.1, 0.2], [1.0, GRAVITY / 2.0], 1.0)
    assert_allclose(p, [1.1, 0.2], atol=1e-15)
    assert_allclose(v, [1.0, -GRAVITY / 2.0], atol=1e-15)
    p, v = ball_state([0.0, 0.0], [0.0, 0.0], 2.0)
    assert_allclose(p, [0.0, -2.0 * GRAVITY], atol=1e-15)
    assert_allclose(v, [0.0, -2.0 * GRAVITY], atol=1e-15)


def test_ball_state_vectorised_over_times():
    times = np.array([0.0, 0.1, 0.7])
    p, v = ball_state([0.3, 0.0], [-0.5, 2.5], times)
    assert p.shape == v.shape == (3, 2)
    for k, t in enumerate(times):
        pk, vk = ball_state([0.3, 0.0], [-0.5, 2.5], t)
        assert_allclose(p[k], pk)
        assert_allclose(v[k], vk)


def test_ball_state_rejects_bad_shapes():
    with pytest.raises(ParameterError, match='p0: expected an \\[x, z\\] array'):
        ball_state([0.0, 0.0, 0.0], [0.0, 0.0], 1.0)
    with pytest.raises(ParameterError, match='v0: expected finite'):
        ball_state([0.0, 0.0], [math.nan, 0.0], 1.0)


def test_time_to_height_cases():
    # Up and back to the release height: t = 2 v / g.
    assert time_to_height([0.0, 0.0], [0.3, 2.0], 0.0) == pytest.approx(4.0 / GRAVITY)
    # The descending root, not the ascending one.
    t = time_to_height([0.0, 0.0], [0.0, 3.0], 0.2)
    assert t == pytest.approx((3.0 + math.sqrt(9.0 - 2 * GRAVITY * 0.2)) / GRAVITY)
    # Apex below the height.
    assert time_to_height([0.0, 0.0], [0.0, 1.0], 1.0) is None
    # Already below and falling: the descending crossing was in the past.
    assert time_to_height([0.0, 0.0], [0.0, -1.0], 0.01) is None
    # Falling from rest.
    assert time_to_height([0.0, 1.0], [0.0, 0.0], 0.0) == pytest.approx(
        math.sqrt(2.0 / GRAVITY))
    with pytest.raises(ParameterError, match='z: expected a finite height'):
        time_to_height([0.0, 0.0], [0.0, 1.0], math.inf)


@settings(max_examples=200, deadline=None)
@given(z0=st.floats(-1.0, 1.0), vx=st.floats(-3.0, 3.0), vz=st.floats(-4.0, 4.0),
       z=st.floats(-1.0, 1.0))
def test_time_to_height_lands_on_the_height_descending(z0, vx, vz, z):
    t = time_to_height([0.0, z0], [vx, vz], z)
    apex = z0 + max(vz, 0.0) ** 2 / (2 * GRAVITY)
    if t is None:
        assert apex < z + 1e-9 or (vz <= 0.0 and z0 < z + 1e-9)
        return
    assert t >= 0.0
    p, v = ball_state([0.0, z0], [vx, vz], t)
    assert p[1] == pytest.approx(z, abs=1e-9)
    assert v[1] <= 1e-9


# -- parameters and inputs -------------------------------------------------------------------
@pytest.mark.parametrize('field, value', [
    ('toss_acceleration_threshold', 5.0), ('catch_radius', 0.0), ('reset_delay_s', -1.0),
    ('catch_height', math.nan), ('filter_cutoff_hz', -3.0)])
def test_world_params_are_checked(field, value):
    with pytest.raises(ParameterError, match=f'WorldParams.{field}'):
        WorldParams(**{field: value})


def test_step_rejects_backwards_time_and_bad_hand():
    world = JugglingWorld()
    world.step(1.0, [0.4, 0.0])
    with pytest.raises(StateError, match='time went backwards'):
        world.step(0.5, [0.4, 0.0])
    with pytest.raises(ParameterError, match='hand_position'):
        world.step(2.0, [0.4])
    world.step(2.0, [0.4, 0.0, 0.1])  # [x, y, z] accepted, y ignored
    assert_allclose(world.ball_position, [0.4, 0.1])


# -- release ------------------------------------------------------------------------------
def test_held_ball_moves_with_the_hand():
    world = JugglingWorld()
    assert world.state is BallState.HELD
    world.step(0.0, [0.4, 0.0], [0.1, 0.0], [0.0, 0.0])
    world.step(0.01, [0.401, 0.0], [0.1, 0.0], [0.0, 0.0])
    assert_allclose(world.ball_position, [0.401, 0.0])
    assert_allclose(world.ball_velocity, [0.1, 0.0])
    assert world.catch_target() is None


def test_toss_criterion_releases_with_the_hand_velocity():
    world, event = toss_world()
    assert event.name == 'toss'
    assert world.state is BallState.FLYING
    assert_allclose(event.position, world.hand_position)
    assert_allclose(event.velocity, world.hand_velocity)
    assert world.hand_acceleration[1] < WorldParams().toss_acceleration_threshold
    assert event.velocity[1] > 2.0  # released while still going up fast, past the peak speed
    assert world.last_release == event


def test_toss_threshold_is_configurable():
    _, early = toss_world(WorldParams(toss_acceleration_threshold=-10.0))
    _, late = toss_world(WorldParams(toss_acceleration_threshold=-20.0))
    assert early.time < late.time
    assert early.velocity[1] > late.velocity[1]


@pytest.mark.parametrize('case', ['too_early', 'moving_down', 'acceleration_above'])
def test_toss_criterion_does_not_fire(case):
    world = JugglingWorld()
    velocity = {'too_early': 2.0, 'moving_down': -2.0, 'acceleration_above': 2.0}[case]
    acceleration = -8.0 if case == 'acceleration_above' else -30.0
    n = 5 if case == 'too_early' else 50  # 5 samples at 240 Hz: 17 ms < min_toss_duration_s
    for k in range(n):
        assert world.step(k / 240.0, [0.4, 0.0], [0.0, velocity], [0.0, acceleration]) == []
    assert world.in_hand


def test_toss_clock_restarts_when_the_hand_stops_rising():
    world = JugglingWorld()
    world.step(0.00, [0.4, 0.0], [0.0, 1.0], [0.0, 0.0])
    world.step(0.04, [0.4, 0.0], [0.0, 0.0], [0.0, 0.0])  # stops: clock off
    world.step(0.06, [0.4, 0.0], [0.0, 1.0], [0.0, 0.0])  # rises again at 0.06 s
    assert world.step(0.10, [0.4, 0.0], [0.0, 1.0], [0.0, -30.0]) == []  # only 40 ms in
    assert world.step(0.12, [0.4, 0.0], [0.0, 1.0], [0.0, -30.0])[0].name == 'toss'


def test_explicit_release_is_the_fallback():
    world = JugglingWorld()
    with pytest.raises(StateError, match='call step'):
        world.release()
    world.step(0.0, [0.4, 0.1], [0.2, 1.5], [0.0, 0.0])
    event = world.release()
    assert event is not None and event.name == 'toss' and event.time == 0.0
    assert_allclose(event.velocity, [0.2, 1.5])
    assert world.state is BallState.FLYING
    assert world.release() is None  # already flying: a no-op


def test_internal_filter_estimates_the_acceleration_and_fires():
    world = JugglingWorld()
    events = []
    for k in range(int(TOSS_DURATION * 240) + 1):
        t = k / 240.0
        p, _, _ = minimum_jerk(TOSS_START, TOSS_END, TOSS_DURATION, t)
        events += world.step(t, p)
    assert [e.name for e in events] == ['toss']
    _, v, _ = minimum_jerk(TOSS_START, TOSS_END, TOSS_DURATION, events[0].time)
    # The causal estimate lags, but the ball leaves at nearly the hand's true speed.
    assert_allclose(events[0].velocity, v, atol=0.25)


# -- flight, catch, drop ----------------------------------------------------------------------
def flying_world(params=None, p0=(0.4, 0.0), v0=(0.0, 2.0)):
    """Return a world whose ball was just released at time 0 from p0 with v0."""
    world = JugglingWorld(params)
    world.step(0.0, p0, v0, (0.0, 0.0))
    world.release()
    return world


def test_catch_target_matches_an_independent_integration():
    world = flying_world(WorldParams(catch_height=-0.1), v0=(-0.6, 2.4))
    away = [1.5, 1.5]  # the hand stays out of the way
    for k in range(1, 30):
        world.step(k / 240.0, away)
    target = world.catch_target()
    assert target is not None
    release = world.last_release

    def hit(t, y):
        return y[1] + 0.1
    hit.terminal, hit.direction = True, -1.0
    sol = solve_ivp(lambda t, y: [y[2], y[3], 0.0, -GRAVITY], (0.0, 2.0),
                    [*release.position, *release.velocity], events=hit, rtol=1e-11, atol=1e-12)
    assert target.time == pytest.approx(sol.t_events[0][0], abs=1e-8)
    assert_allclose(target.point, sol.y_events[0][0][:2], atol=1e-8)
    # And the simulated ball does cross there: bracket the crossing between two steps.
    t, before = world.time, world.ball_position
    while world.ball_position[1] > -0.1:
        before, t = world.ball_position, world.time
        world.step(t + 1 / 240.0, away)
    after = world.ball_position
    assert before[1] > -0.1 >= after[1]
    assert before[0] >= target.point[0] >= after[0]


def test_catch_target_defaults_to_the_hand_height():
    world = flying_world()
    world.step(0.1, [0.9, -0.2])
    target = world.catch_target()
    assert target is not None and target.point[1] == -0.2
    assert world.catch_target(height=0.5) is None  # above the apex (0.2 m above the release)
    assert world.catch_target(height=0.1).time < target.time


def test_no_catch_while_the_ball_rises():
    world = flying_world()
    for k in range(1, 20):  # the hand rides with the rising ball
        t = k / 240.0
        p, _ = ball_state([0.4, 0.0], [0.0, 2.0], t)
        assert world.step(t, p) == []
    assert world.state is BallState.FLYING


def test_catch_within_radius_while_descending():
    world = flying_world()
    hand = np.array([0.4, -0.1])
    events = []
    for k in range(1, 240):
        events += world.step(k / 240.0, hand)
        if events:
            break
    assert [e.name for e in events] == ['catch']
    catch = events[0]
    assert np.linalg.norm(catch.position - hand) <= 0.05 + 1e-12
    assert np.linalg.norm(catch.position - hand) > 0.04  # caught on entering the radius
    assert catch.velocity[1] < 0.0
    assert world.state is BallState.CAUGHT and world.in_hand


def test_fast_ball_is_caught_between_two_samples():
    # 20 Hz: the ball moves ~0.2 m per step; sub-steps still see it pass through the hand.
    world = flying_world(v0=(0.0, 3.0))
    hand = [0.4, -0.15]
    events = []
    for k in range(1, 40):
        events += world.step(k * 0.05, hand)
    assert [e.name for e in events] == ['catch']


def test_no_catch_outside_radius_and_drop_below_floor():
    params = WorldParams(floor_z=-0.5, reset_delay_s=0.5)
    world = flying_world(params)
    hand = np.array([0.4 + 0.06, -0.1])  # 6 cm beside the ball's vertical path
    events = []
    for k in range(1, 240):
        events += world.step(k / 240.0, hand)
    assert [e.name for e in events] == ['drop']
    drop = events[0]
    fall = time_to_height([0.4, 0.0], [0.0, 2.0], -0.5)
    assert drop.time == pytest.approx(fall)
    assert_allclose(drop.position, [0.4, -0.5])
    assert drop.velocity[1] == pytest.approx(2.0 - GRAVITY * fall)
    assert world.state is BallState.DROPPED
    assert_allclose(world.ball_position, [0.4, -0.5])
    # Back in the hand after the delay, without another event.
    t = drop.time + 0.49
    assert world.step(t, hand) == [] and world.state is BallState.DROPPED
    assert world.step(drop.time + 0.51, hand) == [] and world.state is BallState.HELD
    assert_allclose(world.ball_position, hand)


def test_full_toss_and_catch_with_a_scripted_hand():
    """Two cycles: a minimum-jerk toss, a reach to the predicted catch point, the catch."""
    world = JugglingWorld(WorldParams(catch_height=-0.05))
    rate, t = 240.0, 0.0
    names = []
    for _ in range(2):
        start = world.hand_position if world.time is not None else np.array(TOSS_START)
        toss_start_time = t
        released = None
        while released is None and t < toss_start_time + 1.0:
            p, v, a = minimum_jerk(start, TOSS_END, TOSS_DURATION, t - toss_start_time)
            events = world.step(t, p, v, a)
            names += [e.name for e in events]
            released = next((e for e in events if e.name == 'toss'), None)
            t += 1 / rate
        assert released is not None
        target = world.catch_target()
        assert target is not None and target.time > t
        # Reach the catch point in 70 % of the remaining flight, then wait there.
        reach_from, reach_start = world.hand_position, t
        reach_duration = 0.7 * (target.time - t)
        caught = None
        while caught is None and t < target.time + 0.5:
            p, v, a = minimum_jerk(reach_from, target.point, reach_duration, t - reach_start)
            events = world.step(t, p, v, a)
            names += [e.name for e in events]
            caught = next((e for e in events if e.name == 'catch'), None)
            t += 1 / rate
        assert caught is not None
        # Caught on entering the radius, shortly before the ball reaches the target point.
        assert target.time - 0.05 < caught.time <= target.time
        # The hand descended from the toss to a point below it, then a new cycle starts there.
        assert world.state is BallState.CAUGHT
        t += 0.5  # a pause at rest before the next toss
        world.step(t, target.point, (0.0, 0.0), (0.0, 0.0))
        t += 1 / rate
    assert names == ['toss', 'catch', 'toss', 'catch']


def test_replaced_params_apply_from_the_next_step():
    world = JugglingWorld()
    for k in range(20):
        assert world.step(k / 240.0, [0.4, 0.0], [0.0, 2.0], [0.0, -15.0]) == []
        if k == 0:
            world.params = WorldParams(toss_acceleration_threshold=-20.0)
    world.params = WorldParams()
    assert world.step(20 / 240.0, [0.4, 0.0], [0.0, 2.0], [0.0, -15.0])[0].name == 'toss'


def test_a_retargeted_world_flies_the_ball_as_the_person_did_in_the_robots_scale():
    from motion_model.core.retarget import Retarget
    from motion_model.sim.world import time_to_height
    retarget = Retarget.similar(0.28, 0.25, origin=(0.45, 0.0, 0.0), to=(0.5, 0.0, 0.35))
    params = WorldParams().retargeted(retarget)
    assert params.gravity == pytest.approx(9.81 * 0.25)
    assert params.catch_radius == pytest.approx(0.05 * retarget.scale)
    assert params.floor_z == pytest.approx(0.35 + retarget.scale * (-0.5))
    assert params.toss_acceleration_threshold == pytest.approx(-12.0 * 0.25)
    # A release scaled by the velocity scale lands after the duration scaled by time_scale.
    person = time_to_height([0.45, 0.0], [0.3, 3.0], 0.0)
    robot = time_to_height([0.5, 0.35], [0.3 * 0.28, 3.0 * 0.28], 0.35, params.gravity)
    assert robot == pytest.approx(person * retarget.time_scale)
    with pytest.raises(ParameterError, match='gravity: expected > 0'):
        WorldParams(gravity=0.0)
