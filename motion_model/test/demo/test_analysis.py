"""Tests of what a run did: its log, the shape distance, the metrics, their lines, pictures."""

import math
import re

from motion_model.demo.metrics import (cycle_metrics, CycleMetrics, demonstrated_catch_range,
                                       quality_targets, summarize)
from motion_model.demo.pictures import animate_run, arm_points, plot_trajectories
from motion_model.demo.report_text import cycle_line, refusal_line, summary_line, target_lines
from motion_model.demo.run_log import (AnalysisError, EventMark, load_log, longest_gaps,
                                       PhaseMark, RunLog, save_log, series)
from motion_model.demo.shape import cut_at_end, ShapeTemplate
from motion_model.robot import Kinematics, planar_arm_urdf
from motion_model.sim.arm import forward_kinematics
import numpy as np
import pytest

PHASES = ('toss', 'down', 'catch', 'return')


def _path(start, end, bump, duration=0.5, n=120, skew=0.0):
    """Return a path from start to end with a sine bump in z, sampled unevenly in time."""
    rng = np.random.default_rng(0)
    t = np.sort(np.concatenate([[0.0, duration], rng.uniform(0.0, duration, n - 2)]))
    tau = t / duration
    y = np.asarray(start) + tau[:, None] * (np.asarray(end) - np.asarray(start))
    y[:, 1] += bump * np.sin(np.pi * tau) + skew * np.sin(2 * np.pi * tau)
    return t, y


def test_shape_distance_is_zero_for_the_mean_shape_anywhere():
    demos = [_path((0.5, 0.0), (0.4, -0.3), 0.03, duration=0.4, n=400),
             _path((0.55, 0.05), (0.45, -0.25), 0.05, duration=0.6, n=500)]
    template = ShapeTemplate.from_demonstrations('down', demos)
    # The mean residual is a 4 cm bump; a path elsewhere with that bump matches it.
    t, y = _path((0.3, 0.2), (0.6, 0.1), 0.04, duration=1.1, n=2000)
    assert template.distance(t, y) < 2e-5
    np.testing.assert_allclose(template.expected((0.0, 0.0), (1.0, 0.0))[[0, -1]],
                               [[0.0, 0.0], [1.0, 0.0]], atol=1e-12)


def test_shape_distance_of_a_known_difference():
    template = ShapeTemplate.from_demonstrations('catch', [_path((0, 0), (1, 0), 0.0)])
    t, y = _path((0.2, -0.1), (0.4, 0.3), 0.01, n=4000)
    # The mean of |0.01 sin(pi tau)| over the tau grid (about 0.02 / pi).
    expected = float(np.mean(0.01 * np.sin(np.pi * np.linspace(0.0, 1.0, 200))))
    assert template.distance(t, y) == pytest.approx(expected, rel=1e-4)


def test_opposite_residuals_average_out():
    demos = [_path((0, 0), (1, 0), 0.0, skew=0.02), _path((0, 0), (1, 0), 0.0, skew=-0.02)]
    template = ShapeTemplate.from_demonstrations('toss', demos)
    assert np.max(np.abs(template.residual)) < 1e-3


@pytest.mark.parametrize('times, positions, match', [
    ([0.0, 1.0], [[0, 0], [1, 1]], 'at least 3 samples'),
    ([0.0, 0.5, 1.0], [[0, 0, 0], [1, 1, 1], [2, 2, 2]], r'positions \(m, 2\)'),
    ([0.0, 0.5, math.nan], [[0, 0], [1, 1], [2, 2]], 'finite'),
])
def test_bad_paths_are_refused(times, positions, match):
    template = ShapeTemplate.from_demonstrations('down', [_path((0, 0), (1, 0), 0.01)])
    with pytest.raises(AnalysisError, match=match):
        template.distance(times, positions)
    with pytest.raises(AnalysisError, match="phase 'x'"):
        ShapeTemplate.from_demonstrations('x', [(times, positions)])


def _synthetic_run():
    """Two cycles of four 0.5 s phases: the first catches, the second drops the ball."""
    dt = 0.004
    t = np.arange(0.0, 4.0 + dt / 2, dt)
    ee = np.column_stack([0.5 + 0.1 * np.cos(np.pi * t), 0.1 * np.sin(np.pi * t)])
    # Tracking error 3 mm in the first cycle, 4 mm in the second.
    error = np.where((t < 2.0)[:, None], [[0.003, 0.0]], [[0.0, 0.004]])
    joints = np.column_stack([0.1 * t, -1.0 + 0.0 * t])
    ball = ee + [0.0, 0.05]
    marks = []
    for k, phase in enumerate(PHASES * 2):
        marks += [PhaseMark(0.5 * k, phase, 'start'),
                  PhaseMark(0.5 * k + 0.5, phase, 'end', 'position_reached')]
    events = [EventMark(0.45, 'toss', np.array([0.5, 0.1]), np.array([-0.3, 3.0])),
              # a catch just after the catch phase ended (late message): still cycle 1
              EventMark(1.52, 'catch', np.array([0.4, -0.1]), np.array([-0.3, -3.0])),
              # the world's criterion fires at the end of the return: a stray toss and catch
              EventMark(1.97, 'toss', np.array([0.5, 0.0]), np.array([0.0, 0.4])),
              EventMark(2.03, 'catch', np.array([0.5, 0.0]), np.array([0.0, -0.1])),
              EventMark(2.45, 'toss', np.array([0.5, 0.1]), np.array([-0.3, 2.5])),
              EventMark(3.4, 'drop', np.array([0.2, -0.5]), np.array([-0.3, -5.0]))]
    return RunLog(ee=series(t, ee), setpoint=series(t, ee + error),
                  tracking_error=series(t, error), joints=series(t, joints),
                  ball=series(t, ball), phases=marks[::-1], events=events,
                  replan_times=np.array([0.2, 0.3, 2.7]))


def test_cycle_metrics_and_summary_line():
    log = _synthetic_run()
    straight = {p: ShapeTemplate('p', np.zeros((50, 2))) for p in PHASES}
    metrics = cycle_metrics(log, 'toss', straight)
    assert [m.index for m in metrics] == [1, 2]
    first, second = metrics
    assert (first.tossed, first.caught, first.dropped) == (True, True, False)
    assert (second.tossed, second.caught, second.dropped) == (True, False, True)
    assert first.catch_time == pytest.approx(1.52)
    # Where the hand was at the catch event (not the ball, 5 cm above it).
    assert first.catch_x == pytest.approx(0.5 + 0.1 * math.cos(np.pi * 1.52), abs=1e-4)
    assert second.catch_x is None
    assert 'caught at 1.52 s (x 0.51 m)' in cycle_line(first, 20, PHASES)
    assert (first.stray_tosses, second.stray_tosses) == (1, 0)
    assert first.release_velocity.tolist() == [-0.3, 3.0]
    assert first.tracking_rms == pytest.approx(0.003, abs=1e-5)
    assert second.tracking_rms == pytest.approx(0.004, abs=1e-5)
    assert (first.replans, second.replans) == (2, 1)
    assert first.durations == pytest.approx(dict.fromkeys(PHASES, 0.5))
    assert set(first.shape_distances) == set(PHASES)
    # A circle arc is not straight: the distance to a straight template is well above zero.
    assert first.shape_distance > 0.01
    assert second.closest_approach == pytest.approx(0.05, abs=1e-6)

    summary = summarize(log, metrics, cycles=3)
    line = summary_line(summary)
    assert re.fullmatch(r'demo: catches 1/3, tosses 2/3, tracking rms 3\.5 mm, replans 3, '
                        r'shape distance \d+\.\d mm', line), line
    assert summary.tracking_rms == pytest.approx(math.sqrt((0.003 ** 2 + 0.004 ** 2) / 2),
                                                 rel=1e-2)
    assert summarize(log, metrics, cycles=2, replans=37).replans == 37
    text = cycle_line(second, 20, PHASES)
    assert text.startswith('cycle  2/20: toss vz 2.50 m/s, DROPPED (closest 50 mm), phases '
                           '0.50 0.50 0.50 0.50 s (ended by pos/pos/pos/pos), tracking rms '
                           '4.0 mm'), text
    assert '1 stray toss(es)' in cycle_line(first, 20, PHASES)


def test_the_refused_phases_get_a_line_of_their_own():
    log = _synthetic_run()
    metrics = cycle_metrics(log, 'toss')
    assert refusal_line(summarize(log, metrics, cycles=3)) == 'refused phases: 0'
    refusals = ["cycle 3, catch: joint 'shoulder' speed 11.5 rad/s beyond its limit 10 rad/s",
                'cycle 9, toss: cannot meet the limits']
    summary = summarize(log, metrics, cycles=3, refusals=refusals)
    assert summary.refusals == tuple(refusals)
    assert refusal_line(summary) == (
        "refused phases: 2 (cycle 3, catch: joint 'shoulder' speed 11.5 rad/s beyond its limit "
        '10 rad/s; cycle 9, toss: cannot meet the limits)')
    # The last line stays as it was.
    assert summary_line(summary) == summary_line(summarize(log, metrics, cycles=3))


def test_a_release_from_a_still_hand_is_no_toss():
    log = _synthetic_run()
    slow = [e._replace(velocity=np.array([0.0, 0.2])) if e.name == 'toss' else e
            for e in log.events]
    metrics = cycle_metrics(RunLog(ee=log.ee, tracking_error=log.tracking_error,
                                   phases=log.phases, events=slow), 'toss')
    assert not any(m.tossed or m.caught for m in metrics)
    assert 'NO TOSS (released at vz 0.20 m/s)' in cycle_line(metrics[0], 2, PHASES)


def test_an_unfinished_phase_and_an_empty_log():
    log = RunLog(phases=[PhaseMark(0.0, 'toss', 'start'), PhaseMark(0.4, 'toss', 'end'),
                         PhaseMark(0.4, 'down', 'start')])
    metrics = cycle_metrics(log, 'toss')
    assert len(metrics) == 1 and list(metrics[0].durations) == ['toss']
    assert math.isnan(metrics[0].tracking_rms)
    assert summary_line(summarize(RunLog(), [], cycles=20)) == (
        'demo: catches 0/20, tosses 0/20, tracking rms nan mm, replans 0, shape distance '
        'nan mm')
    with pytest.raises(AnalysisError, match="'start' or 'end'"):
        RunLog(phases=[PhaseMark(0.0, 'toss', 'begin')])
    with pytest.raises(AnalysisError, match=r'3 times but values of shape \(2, 2\)'):
        series([0, 1, 2], [[0, 0], [1, 1]], 'ee')


def _planar_chain():
    arm = Kinematics.from_urdf(planar_arm_urdf(), 'base_link', 'hand')
    return arm.chain_points


def test_arm_points_end_at_the_forward_kinematics():
    q = np.array([[0.3, -1.2], [1.0, -2.0]])
    points = arm_points(q, _planar_chain())
    # Base, shoulder (at the base), elbow, hand.
    assert points.shape == (2, 4, 2)
    for row, joint in zip(points, q):
        np.testing.assert_allclose(row[0], [0.0, 0.0])
        np.testing.assert_allclose(row[1], [0.0, 0.0])
        assert np.linalg.norm(row[2]) == pytest.approx(0.5)
        np.testing.assert_allclose(row[3], forward_kinematics(joint, (0.5, 0.45)), atol=1e-12)


def test_pictures_are_written(tmp_path):
    from PIL import Image

    log = _synthetic_run()
    demos = {p: [_path((0.5, 0.0), (0.4, -0.2), 0.02)] for p in PHASES}
    png = tmp_path / 'trajectories.png'
    plot_trajectories(png, demos, log, PHASES, title='test')
    assert png.read_bytes()[:8] == b'\x89PNG\r\n\x1a\n'
    gif = tmp_path / 'juggling.gif'
    frames = animate_run(gif, log, _planar_chain(), 0.0, 0.5, fps=10, size_px=120,
                         phase_order=PHASES)
    assert frames == 5
    with Image.open(gif) as image:
        assert image.format == 'GIF' and image.size == (120, 120)
        assert image.n_frames == 5
    with pytest.raises(AnalysisError, match='no joint states'):
        animate_run(gif, RunLog(), _planar_chain(), 0.0, 1.0)


def test_log_round_trip(tmp_path):
    log = _synthetic_run()
    save_log(tmp_path / 'log.json', log)
    back = load_log(tmp_path / 'log.json')
    np.testing.assert_array_equal(back.ee.values, log.ee.values)
    np.testing.assert_array_equal(back.replan_times, log.replan_times)
    assert back.phases == log.phases
    assert [e.name for e in back.events] == [e.name for e in log.events]
    (tmp_path / 'bad.json').write_text('{"ee": 1}')
    with pytest.raises(AnalysisError, match='not a run log'):
        load_log(tmp_path / 'bad.json')


def test_longest_gaps_show_a_stalled_stream():
    log = _synthetic_run()
    assert longest_gaps(log) == pytest.approx({'setpoint': 0.004, 'ee': 0.004})
    times = log.setpoint.times
    stalled = np.concatenate([times[:100], times[130:]])      # 30 samples missing
    log.setpoint = series(stalled, log.setpoint.values[np.r_[0:100, 130:times.size]])
    assert longest_gaps(log)['setpoint'] == pytest.approx(0.124)
    assert longest_gaps(RunLog()) == {'setpoint': 0.0, 'ee': 0.0}
    with pytest.raises(AnalysisError, match="no stream 'nope'"):
        longest_gaps(log, ('nope',))


def _creeping(start, end, duration, bump, rate_hz=240.0):
    """Return a minimum-jerk reach with a bump whose last 1.5 cm take a third of its time."""
    t = np.arange(0.0, duration + 0.5 / rate_hz, 1.0 / rate_hz)
    tau = t / duration
    fast = 10 * tau ** 3 - 15 * tau ** 4 + 6 * tau ** 5
    a, b = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
    y = a + fast[:, None] * (b - a)
    y[:, 0] += bump * np.sin(np.pi * tau)
    return t, y


def test_cut_at_end_keeps_the_path_up_to_the_first_sample_within_the_radius():
    t = np.arange(6.0)
    y = np.column_stack([[0.0, 0.1, 0.2, 0.25, 0.28, 0.3], np.zeros(6)])
    tt, yy = cut_at_end(t, y, 0.05)
    np.testing.assert_array_equal(tt, [0.0, 1.0, 2.0, 3.0])
    np.testing.assert_array_equal(yy, y[:4])
    assert cut_at_end(t, y, 0.0)[0].size == 6
    with pytest.raises(AnalysisError, match='radius must be a finite number >= 0'):
        cut_at_end(t, y, -0.01)


def test_one_shape_distance_for_the_robot_and_the_demonstrations():
    demos = [_creeping((0.5, 0.2), (0.45, -0.15), 0.35 + 0.02 * k, 0.02 + 0.004 * k)
             for k in range(5)]
    full = ShapeTemplate.from_demonstrations('down', demos)
    cut = ShapeTemplate.from_demonstrations('down', demos, end_radius=0.01)
    assert cut.end_radius == 0.01 and full.end_radius is None
    # own_distances: each demonstration against the template, cut the same way.
    np.testing.assert_allclose(full.own_distances, [full.distance(t, y) for t, y in demos])
    np.testing.assert_allclose(cut.own_distances,
                               [cut.distance(*cut_at_end(t, y, 0.01)) for t, y in demos])
    assert np.allclose(cut.residual, ShapeTemplate.from_demonstrations(
        'down', [cut_at_end(t, y, 0.01) for t, y in demos]).residual)
    # A robot that moves exactly like demonstration 2, ended by position_reached (1 cm), has
    # that demonstration's own distance under the one definition; against the uncut template
    # the missing last centimetre alone would make it look several times less human.
    robot = cut_at_end(*demos[2], 0.01)
    assert cut.distance(*robot) == pytest.approx(cut.own_distances[2], rel=1e-9)
    assert full.distance(*robot) > 3.0 * full.own_distances[2]
    with pytest.raises(AnalysisError, match=r"phase 'down' demonstration 0 cut 0.5 m before"):
        ShapeTemplate.from_demonstrations('down', demos, end_radius=0.5)


def _cycle(index, vx, vz, catch_x):
    return CycleMetrics(
        index=index, start=2.0 * index, end=2.0 * index + 1.9, tossed=True,
        caught=catch_x is not None, dropped=catch_x is None,
        release_velocity=np.array([vx, vz]), catch_time=None if catch_x is None else 1.1,
        closest_approach=None, stray_tosses=0, durations={}, reasons={}, tracking_rms=0.002,
        tracking_max=0.01, shape_distances={}, replans=0, catch_x=catch_x)


def test_quality_targets_from_a_known_run():
    # 20 cycles: release speeds 3.00..3.19 m/s (|(-0.2, vz)|), median 3.095; one catch at
    # x = 0.60 outside the demonstrated 0.30..0.55 m (the range's ends count as inside).
    vz = [math.sqrt((3.0 + 0.01 * k) ** 2 - 0.04) for k in range(20)]
    xs = [0.30 + 0.0125 * k for k in range(20)]
    xs[5] = 0.60
    metrics = [_cycle(k + 1, -0.2, vz[k], xs[k]) for k in range(20)]
    planned = {'x': -0.2, 'z': math.sqrt(2.95 ** 2 - 0.04)}     # |v| = 2.95 m/s
    targets = quality_targets(metrics, 20, planned, (0.30, 0.55), 0.0096, 0.0066)
    release, catch, shape = targets
    # (3.095 - 2.95) / 2.95 = +4.9 %
    assert release.met and release.components == ('x', 'z') and len(release.speeds) == 20
    assert release.median == pytest.approx(3.095) and release.planned == pytest.approx(2.95)
    assert release.error == pytest.approx(3.095 / 2.95 - 1.0)
    assert catch.met and (catch.inside, catch.needed, catch.cycles) == (19, 19, 20)
    assert shape.met and shape.ratio == pytest.approx(0.0096 / 0.0066)
    release_line, catch_line, shape_line = target_lines(targets)
    assert release_line == ('target: release speed: median |v| 3.095 m/s over 20 tosses '
                            '(3.00..3.19), planned 2.950 m/s, +4.9 % (target: within 5 %): met')
    assert catch_line == ('target: catch x: 19/20 inside the demonstrated 0.30..0.55 m, caught '
                          'at 0.30..0.60 m (target: at least 19/20): met')
    assert shape_line == ("target: shape distance: 9.6 mm, 1.45 x the demonstrations' own "
                          '6.6 mm (target: at most 1.5 x): met')


def test_quality_targets_that_are_missed_say_so():
    vz = [3.2] * 20
    xs = [0.40] * 18 + [0.60, None]
    metrics = [_cycle(k + 1, 0.0, vz[k], xs[k]) for k in range(20)]
    targets = quality_targets(metrics, 20, {'z': 3.0}, (0.30, 0.55), 0.0107, 0.007)
    release, catch, shape = targets
    release_line, catch_line, shape_line = target_lines(targets)
    # Only vz is planned: the speed compared is |vz|, 3.2 against 3.0, +6.7 %.
    assert not release.met and release.median == pytest.approx(3.2)
    assert release_line.startswith('target: release speed: median |vz| 3.200 m/s')
    assert release_line.endswith('+6.7 % (target: within 5 %): NOT met')
    assert not catch.met and catch.inside == 18 and catch.needed == 19
    assert catch_line.startswith('target: catch x: 18/20 inside')
    assert catch_line.endswith('(target: at least 19/20): NOT met')
    assert not shape.met and '1.53 x' in shape_line and shape_line.endswith('NOT met')
    # Fewer cycles than asked: the missing ones count as missed catches.
    assert not quality_targets(metrics[:18], 20, {'z': 3.0}, (0.3, 0.55), 0.007, 0.007).catch.met
    unplanned = quality_targets([], 20, {}, (0.3, 0.55), 0.007, 0.007)
    assert not unplanned.release.met
    assert target_lines(unplanned)[0] == (
        'target: release speed: no planned release velocity (the task does not constrain the '
        'toss) (target: within 5 %): NOT met')
    no_toss = quality_targets([], 20, {'z': 3.0}, (0.3, 0.55), 0.007, 0.007)
    assert not no_toss.release.met and math.isnan(no_toss.release.median)
    assert 'release speed: no toss, planned 3.000 m/s' in target_lines(no_toss)[0]
    with pytest.raises(AnalysisError, match='planned_release'):
        quality_targets(metrics, 20, {'y': 1.0}, (0.3, 0.55), 0.007, 0.007)


def test_the_demonstrated_catch_range_is_where_the_catch_phases_end():
    demos = [(np.arange(3.0), np.array([[0.4, -0.1], [0.38, -0.05], [x, 0.0]]))
             for x in (0.33, 0.52, 0.41)]
    assert demonstrated_catch_range(demos) == (0.33, 0.52)
    with pytest.raises(AnalysisError, match='no catch demonstrations'):
        demonstrated_catch_range([])


def test_set_overrides_parse_as_ros_parameters():
    import argparse

    from motion_model.demo.run import _override
    assert _override('trajectory_server.acceleration_limits=[15, 7.5, 10]') == (
        'trajectory_server', 'acceleration_limits', [15.0, 7.5, 10.0])
    assert _override('arm_sim.rate_hz=250') == ('arm_sim', 'rate_hz', 250)
    assert _override('juggling_world.names=[a, b]')[2] == ['a', 'b']
    with pytest.raises(argparse.ArgumentTypeError, match='NODE.NAME=VALUE'):
        _override('rate_hz=250')


def test_a_whole_number_set_for_a_float_parameter_is_a_float():
    # rclpy refuses an integer for a double parameter: rate_hz=200 must arrive as 200.0.
    from motion_model.demo.run import _apply_sets, DemoError
    nodes = {'trajectory_server': {}, 'arm_sim': {}}
    _apply_sets([('trajectory_server', 'trajectory_tick_hz', 200),
                 ('trajectory_server', 'seed', 3),
                 ('arm_sim', 'use_acceleration_feedforward', False)], nodes)
    value = nodes['trajectory_server']['trajectory_tick_hz']
    assert value == 200.0 and isinstance(value, float)
    assert isinstance(nodes['trajectory_server']['seed'], int)     # an integer parameter
    assert nodes['arm_sim']['use_acceleration_feedforward'] is False
    with pytest.raises(DemoError, match='no such node; expected one of trajectory_server'):
        _apply_sets([('juggling_wrld', 'seed', 1)], nodes)


@pytest.mark.parametrize('name', ['planar', 'panda', 'ur5'])
def test_the_servers_workspace_moves_with_a_retargeted_task(name):
    # A box left in the demonstration's frame refuses every target of a robot's task.
    import pathlib

    from motion_model.demo.loop_config import loop_overrides, yaml_parameters
    from motion_model.demo.robots import load_robot
    server = {**yaml_parameters('trajectory_server'),
              **loop_overrides(pathlib.Path('model.json'), 0, None, name)['trajectory_server']}
    low, high = np.array(server['workspace_min']), np.array(server['workspace_max'])
    retarget = load_robot(name).retarget
    demonstrated = np.array([0.45, 0.0, 0.0])      # within the demonstrations' catches
    point = demonstrated if retarget is None else retarget.positions(demonstrated)
    assert np.all(low < point) and np.all(point < high), (low, point, high)
