"""The task executor without ROS: phases, conditions, constraints, replanning, pose fallback."""

import dataclasses
import math

from motion_model.core.basis import basis, basis_derivative
from motion_model.core.errors import ModelError
from motion_model.core.execution import (demonstrated_final_velocity, draw_conditions,
                                         ExecutionError, ExecutorConfig, FinishedNotice,
                                         PhaseNotice, PlanNotice, TaskExecutor)
from motion_model.core.phase_model import band_factor
from motion_model.core.segmentation import TaskSpec
import numpy as np
from numpy.testing import assert_allclose
import pytest
from server_fixtures import synthetic_model

RATE = 200.0
DT = 1.0 / RATE


def make(model, spec, **config):
    return TaskExecutor(model, spec, ExecutorConfig(rate_hz=RATE, **config))


def run_until(ex, t, stop, record=None, max_s=10.0, pose=None):
    """Step every DT from t until stop(ex, notices) is true; return the new t and notices."""
    notices = []
    end = t + max_s
    while t < end:
        if pose is not None:
            ex.on_pose(t, pose(t))
        sp = ex.step(t)
        if record is not None and sp is not None:
            record.append((t, sp.position.copy(), sp.velocity.copy(), sp.phase, sp.tau))
        notices += ex.drain()
        if stop(ex, notices):
            return t, notices
        t += DT
    pytest.fail(f'condition not reached within {max_s} s; notices: {notices}')


def copy_plan(view):
    """Return a PlanView whose arrays do not follow later replans."""
    return view._replace(**{f: getattr(view, f).copy() for f in
                            ('times', 'positions', 'velocities', 'taus', 'coefficients',
                             'conditions')})


def phase_started(name):
    return lambda ex, notices: any(isinstance(n, PhaseNotice) and n.kind == 'start'
                                   and n.phase == name for n in notices)


def finished(ex, notices):
    return any(isinstance(n, FinishedNotice) for n in notices)


def test_a_cycle_runs_every_phase_in_order_on_its_own_setpoints(model, spec):
    ex = make(model, spec)
    ex.start(0.0, cycles=2)
    record = []
    _, notices = run_until(ex, 0.0, finished, record)
    phases = [(n.kind, n.phase) for n in notices if isinstance(n, PhaseNotice)]
    expected = [(k, p) for p in spec.phase_names for k in ('start', 'end')] * 2
    assert phases == expected
    done = notices[-1]
    assert isinstance(done, FinishedNotice) and done.success and done.cycles_completed == 2
    assert [n.segment_index for n in notices if isinstance(n, PhaseNotice)
            and n.kind == 'start'] == list(range(8))
    # Consecutive setpoints of a phase are close: no jumps inside a phase.
    positions = np.array([r[1] for r in record])
    same_phase = np.array([a[3] == b[3] for a, b in zip(record, record[1:])])
    steps = np.linalg.norm(np.diff(positions, axis=0), axis=1)[same_phase]
    assert steps.max() < 0.05
    assert not ex.running
    held = ex.step(100.0)
    assert held.phase == '' and np.all(held.velocity == 0.0)
    assert_allclose(held.position, record[-1][1])


def test_the_first_phase_starts_where_the_arm_is(model, spec):
    ex = make(model, spec)
    arm = np.array([0.47, 0.0, 0.02])
    ex.on_pose(0.0, arm)
    ex.start(0.0)
    assert ex.step(0.001) is None       # nothing to send before the arm's next pose
    ex.on_pose(0.004, arm)
    sp = ex.step(0.005)
    assert_allclose(sp.position, arm)
    start = [n for n in ex.drain() if isinstance(n, PhaseNotice)][0]
    assert start.phase == 'toss' and start.kind == 'start'
    assert_allclose(start.conditions[:2], arm[[0, 2]])


def test_a_plan_far_outside_the_training_is_reported(model, spec):
    def start_notice(arm):
        ex = make(model, spec)
        ex.on_pose(0.0, arm)
        ex.start(0.0)
        ex.on_pose(0.004, arm)
        ex.step(0.005)
        return next(n for n in ex.drain() if isinstance(n, PlanNotice) and n.cause == 'start')

    toss = model['toss'].training
    inside = np.array([toss.conditions_mean[0], 0.0, toss.conditions_mean[1]])
    assert start_notice(inside).far_outside == ()
    # An arm 1.5 range widths beyond the demonstrated start.x: the model extrapolates.
    width = toss.conditions_max[0] - toss.conditions_min[0]
    far = inside + np.array([toss.conditions_max[0] + 1.5 * width - inside[0], 0.0, 0.0])
    notice = start_notice(far)
    assert notice.far_outside[0].startswith('start.x=')
    assert 'training' in notice.far_outside[0]
    # The toss's final-velocity constraint from there lies far from the training too (eq. 9
    # closest to the training distribution still has to reach the release velocity: in x the
    # end follows the start out).
    assert notice.far_outside[-1].startswith('final-velocity constraint at Mahalanobis')
    assert all(note.startswith(('end.', 'final-velocity')) for note in notice.far_outside[1:])


def test_without_any_pose_the_first_phase_starts_at_the_training_mean(model, spec):
    ex = make(model, spec)
    ex.start(0.0)
    sp = ex.step(0.0)
    assert_allclose(sp.position[[0, 2]], model['toss'].training.conditions_mean[:2])


def test_the_toss_meets_the_demonstrated_final_velocity(model, spec):
    ex = make(model, spec)
    ex.start(0.0)
    ex.step(0.0)
    plan = ex.plan()
    assert plan.phase == 'toss'
    wanted = demonstrated_final_velocity(model['toss'])
    assert ex.final_velocity('toss') == {'x': pytest.approx(wanted[0]),
                                         'z': pytest.approx(wanted[1])}
    # Met in x and z at the plan's end: the plan has the duration the constraint chose (with
    # the drawn one the coefficients would end at another velocity).
    assert_allclose(plan.velocities[-1, [0, 2]], wanted, atol=1e-6)
    # The mean conditions' velocity is what the demonstrations end with: ~2 dz / T for tau^2.
    assert 0.5 < wanted[1] < 2.5
    # The start did not move to meet it; the end and the duration did, to the point closest to
    # the training distribution given the start (whatever end and duration were drawn).
    assert_allclose(plan.positions[0], ex.step(0.0).position)
    toss = model['toss']
    closest = toss.constrain_final_velocity(plan.conditions, toss.training.durations_mean,
                                            ex.final_velocity('toss'),
                                            free=('end.x', 'end.z', 'duration'))
    assert plan.duration == pytest.approx(closest.duration, rel=1e-9)
    assert_allclose(plan.conditions, closest.conditions, atol=1e-9)
    assert closest.mahalanobis < closest.mahalanobis_threshold


def test_a_toss_with_a_fixed_duration_keeps_the_drawn_one(model, spec):
    data = spec.to_dict()
    data['phases'][0]['constraints']['free_conditions'] = ['end.x', 'end.z']
    durations = []
    for seed in (1, 2):
        ex = make(model, TaskSpec.from_dict(data), seed=seed)
        ex.start(0.0)
        ex.step(0.0)
        plan = ex.plan()
        assert_allclose(plan.velocities[-1, [0, 2]],
                        demonstrated_final_velocity(model['toss']), atol=1e-6)
        durations.append(plan.duration)
    summary = model['toss'].training
    assert all(summary.durations_min <= d <= summary.durations_max for d in durations)
    assert durations[0] != pytest.approx(durations[1])


def test_a_final_velocity_given_as_a_number_is_met(model, spec):
    data = spec.to_dict()
    data['phases'][0]['constraints']['final_velocity'] = {'z': 0.0}
    ex = make(model, TaskSpec.from_dict(data))
    ex.start(0.0)
    ex.step(0.0)
    plan = ex.plan()
    assert plan.velocities[-1, 2] == pytest.approx(0.0, abs=1e-6)
    assert ex.final_velocity('toss') == {'z': 0.0}


def test_random_targets_and_durations_come_from_the_training_range(model, spec):
    rng = np.random.default_rng(0)
    down = model['down']
    draws = np.array([[d['end.x'], d['end.z']]
                      for d in (draw_conditions(down, rng, ['end.x', 'end.z'])
                                for _ in range(200))])
    summary = down.training
    assert np.all(draws >= summary.conditions_min[2:] - 1e-12)
    assert np.all(draws <= summary.conditions_max[2:] + 1e-12)
    assert np.std(draws[:, 1]) > 0.3 * summary.conditions_std[3]
    ex = make(model, spec, seed=3)
    ex.start(0.0, phase='down')
    ex.step(0.0)
    plan = ex.plan()
    assert summary.durations_min <= plan.duration <= summary.durations_max
    again = make(model, spec, seed=3)
    again.start(0.0, phase='down')
    again.step(0.0)
    assert_allclose(again.plan().positions, plan.positions)


def _start_down(model, spec, **config):
    ex = make(model, spec, **config)
    ex.start(0.0, phase='down')
    record = []
    t, _ = run_until(ex, 0.0, lambda e, n: e.tau > 0.4, record)
    return ex, t, record


def state_at(plan, row):
    """Return position and velocity of the plan's current coefficients at a row, (d,) each."""
    n = plan.coefficients.shape[0] - 2
    tau = plan.taus[row]
    position = basis(tau, n)[0] @ plan.coefficients
    velocity = basis_derivative(tau, n)[0] @ plan.coefficients / plan.duration
    return position, velocity


@pytest.mark.parametrize('mode', ['smooth', 'minimal', 'hyperplane'])
def test_a_moved_target_is_reached_at_tau_1_without_a_jump(model, timed_spec, mode):
    ex, t, record = _start_down(model, timed_spec, replan_mode=mode)
    before = copy_plan(ex.plan())
    sent = before.positions[:before.handed_out].copy()
    new_end = before.positions[-1] + np.array([0.06, 0.0, -0.04])
    assert ex.on_target(t, new_end)
    after = ex.plan()
    # Rows handed out are unchanged, bit for bit; the plan now ends on the new target.
    assert np.array_equal(after.positions[:after.handed_out], sent)
    assert_allclose(after.positions[-1], new_end, atol=1e-9)
    assert after.taus[-1] == 1.0
    # The new curve leaves the last row sent at that row's position and velocity ...
    last = after.handed_out - 1
    position, velocity = state_at(after, last)
    assert_allclose(position, sent[last, [0, 2]], atol=1e-9)
    assert_allclose(velocity, before.velocities[last, [0, 2]], atol=1e-9)
    # ... so the next step is what that velocity covers (2 mm of curvature, not 7 cm).
    step = after.positions[last + 1] - after.positions[last]
    assert_allclose(step, before.velocities[last] * DT, atol=2e-3)
    _, notices = run_until(ex, t + DT, finished, record)
    assert [n.cause for n in notices if isinstance(n, PlanNotice)] == ['target']
    assert record[-1][4] == 1.0
    assert_allclose(record[-1][1], new_end, atol=1e-9)
    assert ex.replans == 0      # the run is over; its count was reported
    done = notices[-1]
    assert done.replans == 1


def test_without_velocity_continuity_the_velocity_jumps(model, spec):
    ex, t, _ = _start_down(model, spec, velocity_continuity=False,
                           tracking_error_threshold_m=0.01)
    before = copy_plan(ex.plan())
    assert ex.on_target(t, before.positions[-1] + np.array([0.06, 0.0, -0.04]))
    after = copy_plan(ex.plan())
    last = after.handed_out - 1
    position, velocity = state_at(after, last)
    assert_allclose(position, before.positions[last, [0, 2]], atol=1e-9)
    assert np.linalg.norm(velocity - before.velocities[last, [0, 2]]) > 1e-3
    # A restart from the arm's state makes a kink without the velocity row.
    assert ex.on_tracking_error(t, np.array([0.0, 0.0, 0.03]))
    _, kinked = state_at(ex.plan(), last)
    assert np.linalg.norm(kinked - velocity) > 0.02


def test_a_target_within_the_deadband_or_too_late_changes_nothing(model, timed_spec):
    ex, t, _ = _start_down(model, timed_spec)
    plan = ex.plan()
    assert not ex.on_target(t, plan.positions[-1] + 1e-5)
    late = make(model, timed_spec)
    late.start(0.0, phase='down')
    t, _ = run_until(late, 0.0, lambda e, n: e.tau > 0.98)
    end = late.plan().positions[-1].copy()
    assert not late.on_target(t, end + 0.05)
    assert_allclose(late.plan().positions[-1], end)


@pytest.mark.parametrize('delay', [0.15, -0.05])
def test_a_target_with_a_reach_time_re_times_the_phase(model, timed_spec, delay):
    ex, t, _ = _start_down(model, timed_spec)
    before = copy_plan(ex.plan())
    k = before.handed_out
    reach = before.times[-1] + delay
    new_end = before.positions[-1] + np.array([0.0, 0.0, 0.03])
    assert ex.on_target(t, new_end, reach_time=reach)
    after = ex.plan()
    assert after.times[-1] == pytest.approx(reach)
    assert after.taus[-1] == 1.0
    assert_allclose(after.positions[-1], new_end, atol=1e-9)
    assert np.array_equal(after.positions[:k], before.positions[:k])
    assert np.array_equal(after.times[:k], before.times[:k])
    steps = np.diff(after.times[k - 1:])
    assert_allclose(steps[:-1], DT, atol=1e-9)
    assert 0.0 < steps[-1] <= DT + 1e-9
    # Position and velocity in m/s are continuous across the re-timing.
    position, velocity = state_at(after, k - 1)
    assert_allclose(position, before.positions[k - 1, [0, 2]], atol=1e-9)
    assert_allclose(velocity, before.velocities[k - 1, [0, 2]], atol=1e-9)
    # The state machine's tau_complete now waits for the new end.
    _, notices = run_until(ex, t + DT, finished)
    end = [n for n in notices if isinstance(n, PhaseNotice) and n.kind == 'end'][0]
    assert end.reason == 'tau_complete'
    assert end.time == pytest.approx(reach, abs=DT)


def test_the_plan_band_is_the_models_at_the_planned_conditions_once_per_plan(
        model, timed_spec, monkeypatch):
    down = model['down']
    predicted = []

    def predict(conditions):
        predicted.append(np.array(conditions, dtype=float))
        return type(down).predict(down, conditions)

    monkeypatch.setattr(down, 'predict', predict)
    ex = make(model, timed_spec, replan_mode='hyperplane')
    assert ex.plan_band() is None     # nothing runs
    ex.start(0.0, phase='down')
    t, _ = run_until(ex, 0.0, lambda e, n: e.tau > 0.4)
    before = copy_plan(ex.plan())
    band = ex.plan_band()
    # The 95% band of the model's predictive distribution at the plan's conditions, per row;
    # y is not planned (0), nor is the start, which the conditions set exactly.
    prediction = type(down).predict(down, before.conditions)
    factor = band_factor(0.95, float(np.min(prediction.dof)))
    assert 1.96 < factor < 2.3
    assert band.shape == before.positions.shape and not band.flags.writeable
    assert_allclose(band[:, [0, 2]],
                    factor * down.positions_std(prediction.covariance, before.taus),
                    rtol=1e-12, atol=1e-15)
    assert np.all(band[:, 1] == 0.0) and np.all(band[0] == 0.0)
    assert np.all(band[1:-1, [0, 2]] > 0.0)
    assert np.all(ex.plan_band(0.5)[1:-1, [0, 2]] < band[1:-1, [0, 2]])
    # A re-timed replan towards a moved target: new rows, new conditions (the hyperplane
    # mode moves them), but the band's width stays the planned conditions' at the new taus.
    reach = before.times[-1] + 0.15
    assert ex.on_target(t, before.positions[-1] + np.array([0.04, 0.0, 0.03]),
                        reach_time=reach)
    after = ex.plan()
    assert after.times.shape[0] > before.times.shape[0]
    assert np.linalg.norm(after.conditions - before.conditions) > 0.01
    kept = ex.plan_band()
    assert kept.shape == after.positions.shape
    assert_allclose(kept[:, [0, 2]],
                    factor * down.positions_std(prediction.covariance, after.taus),
                    rtol=1e-12, atol=1e-15)
    # Once per plan: one prediction for this phase's plan, however often it was asked for.
    assert len(predicted) == 1 and np.array_equal(predicted[0], before.conditions)
    # Asked for only after the replan, the band is still the planned conditions'.
    late = make(model, timed_spec, replan_mode='hyperplane')
    late.start(0.0, phase='down')
    run_until(late, 0.0, lambda e, n: e.tau > 0.4)
    assert late.on_target(t, before.positions[-1] + np.array([0.04, 0.0, 0.03]),
                          reach_time=reach)
    assert np.array_equal(late.plan().conditions, after.conditions)
    assert_allclose(late.plan_band(), kept, rtol=1e-12, atol=1e-15)
    assert np.array_equal(predicted[1], before.conditions)
    with pytest.raises(ModelError, match='level must be in'):
        ex.plan_band(1.5)


def test_a_tracking_error_restarts_the_plan_from_the_arm(model, spec):
    ex = make(model, spec, tracking_error_threshold_m=0.02)
    ex.start(0.0, phase='down')
    lag = np.array([0.0, 0.0, 0.03])
    arm = {}

    def pose(t):
        # The arm lags 3 cm behind the last setpoint.
        plan = ex.plan()
        if plan is None:
            arm['p'] = np.array([0.40, 0.0, 0.25])
        else:
            arm['p'] = plan.positions[max(plan.handed_out - 1, 0)] + lag
        return arm['p']

    t, _ = run_until(ex, 0.0, lambda e, n: e.tau > 0.3, pose=pose)
    plan = copy_plan(ex.plan())
    # A small error does nothing.
    assert not ex.on_tracking_error(t, np.array([0.0, 0.0, 0.01]))
    assert ex.on_tracking_error(t, -lag)
    after = ex.plan()
    k = after.handed_out
    # The new plan starts from the arm's actual position (where the last row was sent) ...
    position, velocity = state_at(after, k - 1)
    assert_allclose(position, arm['p'][[0, 2]], atol=1e-9)
    assert_allclose(velocity, plan.velocities[k - 1, [0, 2]], atol=1e-9)
    assert np.linalg.norm(after.positions[k] - arm['p']) < 0.015
    # ... keeps its target and what was sent.
    assert_allclose(after.positions[-1], plan.positions[-1], atol=1e-9)
    assert np.array_equal(after.positions[:k], plan.positions[:k])
    # The arm needs time to follow: another error right away is not acted upon.
    assert not ex.on_tracking_error(t + DT, -lag)
    assert ex.on_tracking_error(t + 0.2, -lag)
    assert any(isinstance(n, PlanNotice) and n.cause == 'tracking_error' for n in ex.drain())


def test_a_setpoint_applies_at_its_rows_time_and_never_before_the_last(model, spec):
    ex = make(model, spec)
    ex.start(0.0, phase='down')
    ex.on_pose(0.0, np.array([0.40, 0.0, 0.25]))
    t, _ = run_until(ex, 0.0, lambda e, n: e.tau > 0.3)
    plan = copy_plan(ex.plan())
    # Ticks that come late or early by up to 40 % of a row: the setpoint is the nearest row,
    # and it applies when that row does, not when the tick ran.
    times = []
    for jitter in (0.4, -0.4, 0.3, 0.0, -0.2):
        t += DT
        sp = ex.step(t + jitter * DT)
        k = int(np.argmin(np.abs(plan.times - (t + jitter * DT))))
        assert_allclose(sp.position, plan.positions[k], atol=1e-12)
        assert sp.time == plan.times[k] != t + jitter * DT
        times.append(sp.time)
    assert times == sorted(times)
    # Past the plan's end, holding: the tick's time, and never earlier than the last.
    end = plan.times[-1] + 1.0
    ex.on_pose(end, plan.positions[-1])
    held = ex.step(end)
    assert held.time == end and held.time >= times[-1]


def test_a_late_pose_is_compared_with_the_row_planned_for_its_own_time(model, spec):
    # A pose measured 40 ms ago, 3 cm behind what was due then: the arm lags 3 cm, not 3 cm
    # plus the 40 ms the plan has moved on since (what comparing it with now's row would say).
    ex = make(model, spec, tracking_error_threshold_m=0.02)
    ex.start(0.0, phase='down')
    ex.on_pose(0.0, np.array([0.40, 0.0, 0.25]))
    t, _ = run_until(ex, 0.0, lambda e, n: e.tau > 0.3)
    plan = copy_plan(ex.plan())
    k = plan.handed_out
    late = t - 0.04
    row = int(np.argmin(np.abs(plan.times - late)))
    lag = np.array([0.0, 0.0, 0.03])
    assert np.linalg.norm(plan.positions[k - 1] - plan.positions[row]) > 0.02
    ex.on_pose(late, plan.positions[row] + lag)
    assert ex.on_tracking_error(t, -lag)
    after = ex.plan()
    position, velocity = state_at(after, k - 1)
    assert_allclose(position, (plan.positions[k - 1] + lag)[[0, 2]], atol=1e-9)
    assert_allclose(velocity, plan.velocities[k - 1, [0, 2]], atol=1e-9)


@pytest.mark.parametrize('trajectories', [True, False])
def test_an_arm_with_whole_trajectories_is_at_the_clocks_row_between_ticks(model, spec,
                                                                           trajectories):
    # No tick for 48 ms, poses at 250 Hz meanwhile. An arm executing whole trajectories has
    # every row: a stop holds the row due at the stop, not the last tick's (and a pose is
    # compared with the row due at its time). A setpoint stream has only what the ticks
    # handed out.
    ex = make(model, spec, tracking_error_threshold_m=0.02, executes_trajectories=trajectories)
    ex.start(0.0, phase='down')
    ex.on_pose(0.0, np.array([0.40, 0.0, 0.25]))
    t, _ = run_until(ex, 0.0, lambda e, n: e.tau > 0.3)
    ticked = ex.plan().handed_out - 1
    later = t + 0.048               # 12 poses, no tick
    plan = copy_plan(ex.plan())
    for when in np.arange(t + 0.004, later + 1e-9, 0.004):
        row = int(np.argmin(np.abs(plan.times - when)))
        ex.on_pose(float(when), plan.positions[row])
    due = int(np.argmin(np.abs(plan.times - later)))
    assert due - ticked >= 9
    assert ex.plan().handed_out - 1 == (due if trajectories else ticked)
    ex.stop(later)
    assert_allclose(ex.hold, plan.positions[due if trajectories else ticked])


def test_without_a_pose_the_actual_state_is_the_setpoint_minus_the_error(model, spec):
    ex, t, _ = _start_down(model, spec, tracking_error_threshold_m=0.02)
    plan = copy_plan(ex.plan())
    last = plan.handed_out - 1
    error = np.array([0.03, 0.0, 0.0])
    assert ex.on_tracking_error(t, error)
    position, _ = state_at(ex.plan(), last)
    assert_allclose(position, (plan.positions[last] - error)[[0, 2]], atol=1e-9)


def test_end_criteria_use_the_arm_pose_when_it_is_fresh(model, spec):
    # The arm sits at the down phase's end point early: position_reached ends the phase then.
    ex = make(model, spec)
    ex.start(0.0, phase='down')
    ex.step(0.0)
    end = ex.plan().positions[-1].copy()
    duration = ex.plan().duration
    t, notices = run_until(ex, DT, finished, pose=lambda t: end)
    reason = [n.reason for n in notices if isinstance(n, PhaseNotice) and n.kind == 'end']
    assert reason == ['position_reached'] and t < 0.5 * duration
    # An arm that never gets there: the phase runs its whole plan (tau_complete).
    ex = make(model, spec)
    ex.start(0.0, phase='down')
    far = end + np.array([0.2, 0.0, 0.2])
    t, notices = run_until(ex, 0.0, finished, pose=lambda t: far)
    reason = [n.reason for n in notices if isinstance(n, PhaseNotice) and n.kind == 'end']
    assert reason == ['tau_complete']


def test_stale_poses_fall_back_to_the_setpoints(model, spec):
    ex = make(model, spec, pose_timeout_s=0.05)
    ex.on_pose(0.0, np.array([0.9, 0.0, 0.9]))   # one far-away pose, then silence
    ex.start(0.0, phase='down')
    ex.step(0.0)
    t, notices = run_until(ex, DT, finished)
    phases = [(n.kind, n.phase, n.reason) for n in notices if isinstance(n, PhaseNotice)]
    # The end criteria are fed the setpoints, which reach the bottom: position_reached fires.
    # Fed the stale pose (0.9 m away) instead, only tau_complete could end the phase.
    assert phases == [('start', 'down', ''), ('end', 'down', 'position_reached')]


def test_the_world_target_sets_the_catch_end_and_duration(model, spec):
    ex = make(model, spec)
    ex.start(0.0, phase='toss')
    ex.step(0.0)
    ex.on_event(0.1, 'toss')
    point = np.array([0.33, 0.0, 0.07])
    # While the ball flies a target is the catch's, not the running phase's.
    ex.step(0.1)
    toss_end = ex.plan().positions[-1].copy()
    assert not ex.on_target(0.1, point, reach_time=1.1)
    assert_allclose(ex.plan().positions[-1], toss_end)
    ex.start(0.2, phase='catch')
    ex.step(0.2)
    plan = ex.plan()
    assert_allclose(plan.positions[-1], point)
    assert plan.times[-1] == pytest.approx(1.1)
    # An update of the prediction while the catch runs replans it and re-times it.
    run_until(ex, 0.2 + DT, lambda e, n: e.tau > 0.3)
    assert ex.on_target(0.5, point + np.array([0.02, 0.0, 0.0]), reach_time=1.12)
    assert ex.plan().times[-1] == pytest.approx(1.12)
    ex.on_event(0.9, 'catch')
    assert not ex.ball_flying
    _, notices = run_until(ex, 0.9, finished)
    reason = [n.reason for n in notices if isinstance(n, PhaseNotice) and n.kind == 'end']
    assert reason == ['event:catch']


def test_a_single_phase_run_and_stop(model, spec):
    ex = make(model, spec)
    ex.start(0.0, phase='return')
    _, notices = run_until(ex, 0.0, finished)
    phases = [(n.kind, n.phase) for n in notices if isinstance(n, PhaseNotice)]
    assert phases == [('start', 'return'), ('end', 'return')]
    assert notices[-1].success and notices[-1].cycles_completed == 1
    ex.start(10.0, cycles=0)
    t, _ = run_until(ex, 10.0, phase_started('down'))
    ex.stop(t)
    notices = ex.drain()
    assert [(n.kind, n.reason) for n in notices if isinstance(n, PhaseNotice)] == \
        [('end', 'stopped')]
    assert isinstance(notices[-1], FinishedNotice) and not notices[-1].success
    assert not ex.running and ex.step(t + 1.0).phase == ''


def test_a_model_that_does_not_fit_the_task_is_refused(model, spec):
    ex = make(model, spec)
    data = spec.to_dict()
    data['phases'][1]['name'] = 'descend'
    with pytest.raises(ExecutionError, match="no phase 'descend'"):
        TaskExecutor(model, TaskSpec.from_dict(data))
    data = spec.to_dict()
    data['phases'][2]['conditions'] = ['start.x', 'start.z', 'end.z', 'end.x']
    with pytest.raises(ExecutionError, match="phase 'catch': the model has conditions"):
        TaskExecutor(model, TaskSpec.from_dict(data))
    assert ex.model is model


def test_a_new_model_applies_from_the_next_phase(model, spec):
    ex = make(model, spec)
    ex.start(0.0)
    ex.step(0.0)
    plan = ex.plan().positions.copy()
    other = synthetic_model(spec, seed=5)
    ex.set_model(other)
    assert_allclose(ex.plan().positions, plan)
    assert ex.model is other


@pytest.mark.parametrize('field, value', [
    ('rate_hz', 0.0), ('rate_hz', math.nan), ('replan_mode', 'best'),
    ('tracking_error_threshold_m', -1.0), ('pose_timeout_s', True)])
def test_bad_settings_are_refused(field, value):
    with pytest.raises(ExecutionError, match=field):
        ExecutorConfig(**{field: value})


def test_start_checks_its_arguments(model, spec):
    ex = make(model, spec)
    with pytest.raises(ExecutionError, match="unknown phase 'juggle'"):
        ex.start(0.0, phase='juggle')
    with pytest.raises(ExecutionError, match='cycles'):
        ex.start(0.0, cycles=-1)
    ex.configure(replan_mode='hyperplane', tracking_error_threshold_m=0.1)
    assert ex.config.replan_mode == 'hyperplane'
    with pytest.raises(ExecutionError):
        ex.configure(rate_hz=-5.0)
    assert dataclasses.asdict(ex.config)['rate_hz'] == RATE


# -- the trajectory-mode hand-off and the plan check ----------------------------------------------
@pytest.mark.parametrize('cause', ['target', 'tracking_error'])
def test_with_a_lead_a_replan_hands_off_that_far_ahead(model, timed_spec, cause):
    lead = 0.05
    ex, t, _ = _start_down(model, timed_spec, handoff_lead_s=lead)
    before = copy_plan(ex.plan())
    if cause == 'target':
        assert ex.on_target(t, before.positions[-1] + np.array([0.05, 0.0, -0.04]))
    else:
        assert ex.on_tracking_error(t, np.array([0.0, 0.0, 0.12]))
    after = ex.plan()
    h = after.handoff
    # The first row at least the lead ahead of now; everything before it is as it was.
    assert after.times[h] >= t + lead - 1e-9 > after.times[h - 1]
    assert h > before.handed_out
    assert np.array_equal(after.positions[:h], before.positions[:h])
    assert np.array_equal(after.velocities[:h], before.velocities[:h])
    if cause == 'target':
        # The new plan leaves the hand-off row with the old plan's position and velocity.
        assert_allclose(after.positions[h], before.positions[h], atol=1e-9)
        assert_allclose(after.velocities[h], before.velocities[h], atol=1e-9)
    else:
        # Restarted from the arm: the error now (12 cm below the plan) carried to the hand-off.
        assert_allclose(after.positions[h] - before.positions[h], [0.0, 0.0, -0.12],
                        atol=1e-9)
    # The accelerations are the plan's second derivative.
    n = after.coefficients.shape[0] - 2
    from motion_model.core.basis import basis_second_derivative
    expected = basis_second_derivative(after.taus[h + 1], n)[0] @ after.coefficients
    assert_allclose(after.accelerations[h + 1, [0, 2]], expected / after.duration ** 2,
                    atol=1e-9)


def test_without_a_lead_the_hand_off_is_the_last_row_handed_out(model, timed_spec):
    ex, t, _ = _start_down(model, timed_spec)
    sent = ex.plan().handed_out
    assert ex.on_target(t, ex.plan().positions[-1] + np.array([0.05, 0.0, 0.0]))
    assert ex.plan().handoff == sent - 1


def _check(verdicts, seen):
    """Return a plan check answering with `verdicts` in turn (then ok), recording the plans."""
    from motion_model.core.execution import PlanVerdict

    answers = list(verdicts)

    def check(view):
        seen.append(copy_plan(view)._replace(handoff=view.handoff,
                                             world_timed=view.world_timed))
        return answers.pop(0) if answers else PlanVerdict(True)
    return check


def test_a_plan_check_re_times_a_phase_slower_or_refuses_it(model, timed_spec):
    from motion_model.core.execution import PlanVerdict

    # Too fast by 1.5: the phase is planned 1.5 times slower, same path.
    seen = []
    ex = make(model, timed_spec)
    ex.set_plan_check(_check([PlanVerdict(False, 1.5, "joint 'elbow': velocity")], seen))
    ex.start(0.0, phase='down')
    _, notices = run_until(ex, 0.0, phase_started('down'))
    assert len(seen) == 2
    assert seen[1].duration == pytest.approx(1.5 * seen[0].duration)
    assert_allclose(seen[1].positions[-1], seen[0].positions[-1], atol=1e-12)
    assert_allclose(np.abs(seen[1].velocities).max() * 1.5, np.abs(seen[0].velocities).max(),
                    rtol=1e-2)
    plan_notice = next(n for n in notices if isinstance(n, PlanNotice))
    assert 're-timed 1.5 times slower' in plan_notice.message and 'elbow' in plan_notice.message
    # Refused at the start: the run ends, unsuccessfully, with the reason; nothing is planned.
    ex = make(model, timed_spec)
    ex.set_plan_check(_check([PlanVerdict(False, 1.0, "joint 'shoulder': position")], []))
    ex.start(0.0, phase='down')
    _, notices = run_until(ex, 0.0, finished)
    done = notices[-1]
    assert not done.success and "phase 'down' refused: joint 'shoulder': position" in \
        done.message
    assert ex.plan() is None and not ex.running
    assert not any(isinstance(n, PlanNotice) for n in notices)


def test_a_refused_replan_keeps_the_plan_before_it(model, timed_spec):
    from motion_model.core.execution import PlanVerdict

    seen = []
    ex, t, _ = _start_down(model, timed_spec, handoff_lead_s=0.05)
    before = copy_plan(ex.plan())
    ex.drain()
    ex.set_plan_check(_check([PlanVerdict(False, 1.0, 'unreachable')], seen))
    assert not ex.on_target(t, before.positions[-1] + np.array([0.3, 0.0, 0.0]))
    after = ex.plan()
    assert np.array_equal(after.positions, before.positions)
    assert np.array_equal(after.times, before.times)
    notice, = ex.drain()
    assert notice.cause == 'refused' and 'target replan refused: unreachable' in notice.message
    assert ex.replans == 0
    # Re-timed instead when the check says how much slower would do: the rest of the phase
    # from the hand-off takes 2 times as long.
    ex.set_plan_check(_check([PlanVerdict(False, 2.0, 'too fast')], seen))
    assert ex.on_target(t, before.positions[-1] + np.array([0.05, 0.0, 0.0]))
    after = ex.plan()
    h = after.handoff
    rest = before.times[-1] - before.times[h]
    assert after.times[-1] - after.times[h] == pytest.approx(2.0 * rest, abs=2 * DT)
    assert_allclose(after.velocities[h], before.velocities[h], atol=1e-9)
    assert ex.replans == 1


def test_in_the_world_timed_phase_a_replan_is_refused_not_re_timed(model, spec):
    from motion_model.core.execution import PlanVerdict

    ex = make(model, spec, handoff_lead_s=0.05)
    ex.on_event(0.0, 'toss')
    point = np.array([0.33, 0.0, 0.07])
    ex.on_target(0.0, point, reach_time=1.0)
    ex.start(0.05, phase='catch')
    run_until(ex, 0.05, lambda e, n: e.tau > 0.3)
    before = copy_plan(ex.plan())
    seen = []
    ex.set_plan_check(_check([PlanVerdict(False, 3.0, "joint 'shoulder': velocity")], seen))
    assert not ex.on_target(0.5, point + np.array([0.05, 0.0, 0.0]), reach_time=1.0)
    assert len(seen) == 1 and seen[0].world_timed
    assert np.array_equal(ex.plan().positions, before.positions)
    assert ex.plan().times[-1] == pytest.approx(1.0)
    assert [n.cause for n in ex.drain() if isinstance(n, PlanNotice)][-1] == 'refused'


def test_a_negative_lead_is_refused():
    with pytest.raises(ExecutionError, match='handoff_lead_s'):
        ExecutorConfig(handoff_lead_s=-0.01)


# -- degrade, never stop: a refused phase start ---------------------------------------------------
def _refusing(phase, reason, times=1):
    """Return a plan check refusing the first `times` fresh plans of `phase` (every one: None)."""
    from motion_model.core.execution import PlanVerdict

    refused = []

    def check(view):
        if view.phase == phase and view.handoff == 0 and (times is None or len(refused) < times):
            refused.append(view.phase)
            return PlanVerdict(False, 1.0, reason)
        return PlanVerdict(True)
    return check, refused


def test_a_refused_phase_start_holds_and_the_run_goes_on_with_the_next_cycle(model, spec):
    from motion_model.core.execution import RefusedNotice

    reason = "joint 'shoulder': speed 11.5 rad/s beyond its limit 10 rad/s"
    ex = make(model, spec)
    check, refused = _refusing('catch', reason)
    ex.set_plan_check(check)
    ex.start(0.0, cycles=2)
    t, notices = run_until(ex, 0.0, lambda e, n: any(isinstance(x, RefusedNotice) for x in n))
    refusal = notices[-1]
    assert refusal == RefusedNotice('catch', refusal.time, 0, reason)
    # Nothing of the catch started; the arm holds the last setpoint of 'down', still.
    assert [(n.kind, n.phase) for n in notices if isinstance(n, PhaseNotice)] == [
        ('start', 'toss'), ('end', 'toss'), ('start', 'down'), ('end', 'down')]
    assert ex.running and ex.phase is None and ex.plan() is None
    hold = ex.hold.copy()
    held = [ex.step(t + k * DT) for k in range(1, 20)]
    assert all(s.phase == '' and not s.velocity.any() for s in held)
    assert all(np.array_equal(s.position, hold) for s in held)
    # The next cycle starts from where the arm is, and runs every phase.
    t, notices = run_until(ex, t + 20 * DT, finished)
    starts = [n for n in notices if isinstance(n, PhaseNotice) and n.kind == 'start']
    assert [n.phase for n in starts] == list(spec.phase_names)
    assert starts[0].time >= refusal.time + 0.25
    toss = dict(zip(starts[0].condition_names, starts[0].conditions))
    assert (toss['start.x'], toss['start.z']) == pytest.approx((hold[0], hold[2]))
    done = notices[-1]
    assert isinstance(done, FinishedNotice) and done.success and not done.refused
    assert done.cycles_completed == 2
    assert done.refusals == (f'cycle 1, catch: {reason}',)
    assert done.message == '2 cycle(s) done, 1 of them ended by a refused phase'
    assert refused == ['catch']


def test_after_a_refused_phase_the_next_cycle_waits_for_the_ball(model, spec):
    from motion_model.core.execution import RefusedNotice

    ex = make(model, spec)
    ex.set_plan_check(_refusing('catch', 'too fast')[0])
    ex.start(0.0, cycles=2)
    t, _ = run_until(ex, 0.0, phase_started('down'))
    ex.on_event(t, 'toss')
    t, _ = run_until(ex, t, lambda e, n: any(isinstance(x, RefusedNotice) for x in n))
    # The ball still flies: no toss before it is down ('drop'), however long the hold.
    notices = []
    t_drop = t + 1.0
    while t < t_drop:
        ex.step(t)
        notices += ex.drain()
        t += DT
    assert ex.phase is None and not any(isinstance(n, PhaseNotice) for n in notices)
    ex.on_event(t, 'drop')
    _, notices = run_until(ex, t, phase_started('toss'), max_s=0.1)
    assert notices[-1].time >= t_drop


def test_a_start_refused_every_time_is_tried_a_few_times_a_second_not_at_every_sample(
        model, spec):
    from motion_model.core.execution import RefusedNotice

    ex = make(model, spec)
    check, refused = _refusing('toss', 'unreachable', times=None)
    ex.set_plan_check(check)
    ex.start(0.0, cycles=0)
    t, notices = 0.0, []
    while t < 2.0:
        ex.step(t)
        notices += ex.drain()
        t += DT
    refusals = [n for n in notices if isinstance(n, RefusedNotice)]
    assert 5 <= len(refusals) <= 9 and ex.running
    assert all(b.time - a.time >= 0.25 - 1e-9 for a, b in zip(refusals, refusals[1:]))
    assert not any(isinstance(n, PhaseNotice) for n in notices)
    ex.stop(t)
    done = ex.drain()[-1]
    assert len(done.refusals) == len(refusals) and done.refusals[0] == 'cycle 1, toss: unreachable'


def test_an_infeasible_plan_is_refused_like_a_limit(model, spec):
    from motion_model.core.execution import RefusedNotice

    from motion_model.core.execution import PlanVerdict

    def check(view):
        if view.phase == 'down':
            raise ExecutionError('no conditions meet the constraint')
        return PlanVerdict(True)

    ex = make(model, spec)
    ex.set_plan_check(check)
    ex.start(0.0, cycles=1)
    _, notices = run_until(ex, 0.0, finished)
    refusal, = [n for n in notices if isinstance(n, RefusedNotice)]
    assert refusal.phase == 'down' and refusal.reason == 'no conditions meet the constraint'
    assert notices[-1].success and notices[-1].cycles_completed == 1


# -- the world's catch target overtaken by its catch event ----------------------------------------
def _in_return(model, spec):
    """Run a cycle to its catch with the world's target; return executor, catch time, point."""
    ex = make(model, spec)
    ex.start(0.0, cycles=2)
    t, _ = run_until(ex, 0.0, phase_started('down'))
    ex.on_event(t, 'toss')
    point = np.array([0.43, 0.0, -0.14])
    reach = t + 0.7
    ex.on_target(t, point, reach_time=reach)
    t, _ = run_until(ex, t, phase_started('catch'))
    while t < reach - 0.02:
        ex.on_target(t, point, reach_time=reach)
        ex.step(t)
        ex.drain()
        t += DT
    ex.on_event(t, 'catch', stamp=t - 0.002)
    t, _ = run_until(ex, t, phase_started('return'))
    return ex, t, point, reach


def test_a_catch_target_that_comes_after_the_catch_does_not_replan_the_return(model, spec):
    from motion_model.core.execution import TargetNotice

    ex, t, point, reach = _in_return(model, spec)
    home = ex.plan().positions[-1].copy()
    ex.drain()
    # The world's last target, sent before the catch, handled after it (the race).
    assert not ex.on_target(t + DT, point, reach_time=reach)
    assert not ex.on_target(t + 2 * DT, point + [0.001, 0.0, 0.0], reach_time=reach)
    assert_allclose(ex.plan().positions[-1], home)
    notice, = ex.drain()      # said once
    assert isinstance(notice, TargetNotice) and notice.stale
    assert 'after the catch or drop' in notice.reason and 'dropped' in notice.reason
    # A late one, behind a long queue, due before the catch: the world's too.
    assert not ex.on_target(t + 0.5, point, reach_time=reach - 0.3)
    assert ex.drain() == [] and ex.replans == 0
    # A target for the return itself still replans it.
    assert ex.on_target(t + 0.3, home + [0.02, 0.0, 0.0])
    assert_allclose(ex.plan().positions[-1], home + [0.02, 0.0, 0.0])


def test_the_race_replayed_in_the_closed_loop_never_retargets_the_return(model, spec):
    """Every target the world sends reaches the executor up to 40 ms late, the events at once."""
    delay = 0.04
    for seed in range(3):
        ex, t, point, reach = _in_return(model, spec)
        rng = np.random.default_rng(seed)
        home = ex.plan().positions[-1].copy()
        late = [(t + rng.uniform(0.0, delay), point + rng.normal(0.0, 0.002, 3), reach)
                for _ in range(8)]
        for when, p, due in sorted(late, key=lambda x: x[0]):
            while t < when:
                ex.step(t)
                ex.drain()
                t += DT
            ex.on_target(t, p, reach_time=due)
        assert_allclose(ex.plan().positions[-1], home)
        assert ex.replans == 0


# -- the workspace --------------------------------------------------------------------------------
BOX = {'workspace_min': (0.1, -0.05, -0.45), 'workspace_max': (0.85, 0.05, 0.4)}


@pytest.mark.parametrize('point, why', [
    ((0.9, 0.0, 0.0), 'x 0.9 above 0.85'),
    ((0.5, 0.0, -0.6), 'z -0.6 below -0.45'),
    ((0.5, 0.2, 0.0), 'y 0.2 above 0.05'),
    ((3.0, 0.0, -2.0), 'x 3 above 0.85, z -2 below -0.45'),
    ((math.nan, 0.0, 0.0), 'is not finite'),
    ((0.5, 0.0, math.inf), 'is not finite'),
])
def test_a_target_outside_the_workspace_is_refused_and_nothing_is_planned(
        model, timed_spec, point, why):
    from motion_model.core.execution import TargetNotice

    ex, t, _ = _start_down(model, timed_spec, **BOX)
    before = copy_plan(ex.plan())
    ex.drain()
    assert not ex.on_target(t, np.array(point))
    notice, = ex.drain()
    assert isinstance(notice, TargetNotice) and not notice.stale and why in notice.reason
    if 'finite' not in why:
        assert 'outside the workspace (x 0.1..0.85, y -0.05..0.05, z -0.45..0.4 m)' in \
            notice.reason
    assert np.array_equal(ex.plan().positions, before.positions) and ex.replans == 0


def test_a_target_on_the_workspace_edge_is_taken(model, timed_spec):
    ex, t, _ = _start_down(model, timed_spec, **BOX)
    edge = np.array([0.85, 0.05, -0.45])
    assert ex.on_target(t, edge)
    assert_allclose(ex.plan().positions[-1, [0, 2]], edge[[0, 2]], atol=1e-9)
    assert not ex.drain()[-1].cause == 'refused'


def test_a_catch_target_outside_the_workspace_is_not_planned_to(model, spec):
    ex = make(model, spec, **BOX)
    ex.on_event(0.0, 'toss')
    assert not ex.on_target(0.0, np.array([1.2, 0.0, -0.14]), reach_time=1.0)
    ex.start(0.05, phase='catch')
    ex.step(0.05)
    assert ex.plan().positions[-1, 0] < 0.85
    ex.on_target(0.06, np.array([0.5, 0.0, -0.14]), reach_time=1.0)
    assert ex.plan().positions[-1, 0] == pytest.approx(0.5)


@pytest.mark.parametrize('corners, match', [
    ({'workspace_min': (0.0, 0.0)}, 'workspace_min must be 3 numbers'),
    ({'workspace_max': (1.0, math.nan, 1.0)}, 'workspace_max must be 3 numbers'),
    ({'workspace_min': (0.0, 0.0, 1.0), 'workspace_max': (1.0, 1.0, 0.5)}, 'must not exceed'),
    ({'workspace_min': (math.inf, 0.0, 0.0)}, 'must not exceed'),
])
def test_a_bad_workspace_is_refused_by_name(corners, match):
    with pytest.raises(ExecutionError, match=match):
        ExecutorConfig(**corners)
