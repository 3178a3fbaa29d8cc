"""Retargeting: a task scaled in space and time segments and trains as the demonstrated one.

A recording mapped by a :class:`~motion_model.core.retarget.Retarget` and segmented with the
retargeted task file must give the same phases, boundary for boundary, as the original with the
original task file; the model trained on it is the demonstrated movement scaled (its positions
by ``scale`` about the mapped origin, its durations by ``time_scale``, its release velocity by
``scale / time_scale``); the task file round-trips with its ``retarget`` record, and two
retargetings compose.
"""

import pathlib

from motion_model.core.errors import InputError
from motion_model.core.retarget import Retarget
from motion_model.core.segmentation import compose, retargeted, segment_recording, TaskSpec
from motion_model.core.segmentation.errors import TaskSpecError
from motion_model.training.pipeline import load_recordings, retargeted_recording, train
import numpy as np
from numpy.testing import assert_allclose
import pytest
import yaml

ROOT = pathlib.Path(__file__).resolve().parents[3]
TASK = ROOT / 'motion_model' / 'config' / 'juggling_task.yaml'
BAG = ROOT / 'data' / 'juggling_demonstrations'
PANDA = Retarget.similar(0.28, 0.25, origin=(0.45, 0.0, 0.0), to=(0.5, 0.0, 0.35))


@pytest.fixture(scope='module')
def recording():
    spec = TaskSpec.load(TASK)
    return load_recordings([BAG], pose_topic=spec.pose_topic, events_topic=spec.events_topic,
                           events_required=True, progress=False)[0]


def test_the_scales_follow_from_the_speeds_and_accelerations():
    assert PANDA.scale == pytest.approx(0.28 ** 2 / 0.25)
    assert PANDA.time_scale == pytest.approx(0.28 / 0.25)
    assert PANDA.velocity_scale == pytest.approx(0.28)
    assert PANDA.acceleration_scale == pytest.approx(0.25)
    assert PANDA.quantity(-12.0, 'm/s^2') == pytest.approx(-3.0)
    assert PANDA.quantity(0.25, 's') == pytest.approx(0.28)
    assert_allclose(PANDA.positions([0.45, 0.0, 0.0]), [0.5, 0.0, 0.35])
    with pytest.raises(InputError, match="no scaling known for the unit 'kg'"):
        PANDA.quantity(1.0, 'kg')
    with pytest.raises(InputError, match='retarget.scale: expected a number > 0'):
        Retarget(scale=0.0)
    with pytest.raises(InputError, match='unknown keys gravity'):
        Retarget.from_dict({'scale': 0.5, 'gravity': 2.0})


def test_segmentation_is_the_same_before_and_after(recording):
    spec = TaskSpec.load(TASK)
    robot = retargeted(spec, PANDA, name='juggling_panda')
    moved = retargeted_recording(recording, PANDA)
    before = segment_recording(spec, recording.times, recording.positions, recording.events)
    after = segment_recording(robot, moved.times, moved.positions, moved.events)
    assert len(after) == len(before) > 100
    for a, b in zip(before, after):
        assert (a.phase, a.valid, a.reason) == (b.phase, b.valid, b.reason)
        assert a.times.shape == b.times.shape                # the same samples
        axes = [('x', 'y', 'z').index(v) for v in spec.phase(a.phase).variables]
        for column, axis in enumerate(axes):
            assert_allclose([PANDA.component(v, axis) for v in a.positions[:, column]],
                            b.positions[:, column], atol=1e-12)


def test_a_retargeted_model_is_the_demonstrated_movement_scaled(recording):
    spec = TaskSpec.load(TASK)
    plain = train([recording], spec).task_model
    scaled = train([recording], retargeted(spec, PANDA)).task_model
    for name in plain.phase_names:
        a, b = plain.phases[name].training, scaled.phases[name].training
        assert_allclose(b.durations_mean, PANDA.time_scale * a.durations_mean, rtol=1e-9)
        # Conditions are positions (start.x, end.z, ...): moved with the points.
        axes = [('x', 'y', 'z').index(c.split('.')[1]) for c in plain.phases[name].condition_names]
        expected = [PANDA.component(v, axis) for v, axis in zip(a.conditions_mean, axes)]
        assert_allclose(b.conditions_mean, expected, atol=1e-12)
    release = plain.extra['constraints']['toss']['final_velocity']
    robot_release = scaled.extra['constraints']['toss']['final_velocity']
    for variable in release:
        assert robot_release[variable] == pytest.approx(PANDA.velocity_scale * release[variable],
                                                        rel=1e-6)


def test_the_task_file_round_trips_and_retargetings_compose(tmp_path):
    spec = TaskSpec.load(TASK)
    robot = retargeted(spec, PANDA)
    path = tmp_path / 'robot_task.yaml'
    path.write_text(yaml.safe_dump(robot.to_dict(), sort_keys=False))
    again = TaskSpec.load(path)
    assert again.retarget == robot.retarget
    toss = again.phase('toss')
    assert toss.min_duration_s == pytest.approx(PANDA.quantity(0.25, 's'))
    assert toss.end[0].threshold == pytest.approx(PANDA.quantity(-12.0, 'm/s^2'))
    assert again.filter_spec.outlier_gate_m == pytest.approx(0.01 * PANDA.scale)
    half = Retarget(scale=0.5, time_scale=0.8, origin=(0.45, 0.0, 0.0), to=(0.1, 0.0, 0.2))
    twice = retargeted(retargeted(spec, half), PANDA)
    once = compose(half, PANDA)
    assert twice.retarget == once
    point = np.array([0.3, 0.0, -0.1])
    assert_allclose(once.positions(point), PANDA.positions(half.positions(point)))
    assert twice.phase('down').end[0].radius == pytest.approx(0.01 * half.scale * PANDA.scale)
    bad = robot.to_dict()
    bad['retarget'] = {'scale': -1}
    with pytest.raises(TaskSpecError, match='retarget: retarget.scale: expected a number > 0'):
        TaskSpec.from_dict(bad)


def test_the_reaching_task_segments_the_same_after_a_retargeting_too():
    # Speed criteria (onset, offset at a fraction of the running peak, hold times) and the
    # target topic: the small arm's version of the reaching task cuts the same phases.
    spec = TaskSpec.load(ROOT / 'motion_model' / 'config' / 'reaching_task.yaml')
    small = Retarget(scale=0.5, time_scale=0.8, origin=(0.3, 0.0, 0.0), to=(0.2, 0.0, 0.1))
    recording = load_recordings([ROOT / 'data' / 'reaching_demonstrations'],
                                pose_topic=spec.pose_topic, events_topic=spec.events_topic,
                                target_topics=spec.target_topics, progress=False)[0]
    moved = retargeted_recording(recording, small)
    before = segment_recording(spec, recording.times, recording.positions, recording.events,
                               targets=recording.targets)
    after = segment_recording(retargeted(spec, small), moved.times, moved.positions,
                              moved.events, targets=moved.targets)
    assert len(before) == len(after) > 100
    assert [(s.phase, s.valid, s.reason, s.times.size) for s in before] == \
        [(s.phase, s.valid, s.reason, s.times.size) for s in after]


def test_the_retarget_command_writes_the_robots_task_and_refuses_mixed_options(
        tmp_path, capsys):
    from motion_model.cli.commands import main
    from motion_model.demo.robots import load_robot
    out = tmp_path / 'panda_task.yaml'
    assert main(['retarget', str(TASK), '--robot', 'panda', '-o', str(out)]) == 0
    assert 'speeds x0.28, accelerations x0.25' in capsys.readouterr().out
    written = TaskSpec.load(out)
    expected = retargeted(TaskSpec.load(TASK), load_robot('panda').retarget,
                          name='juggling_retargeted')
    assert written.to_dict() == expected.to_dict()
    # The same mapping from the options.
    r = load_robot('panda').retarget
    by_hand = tmp_path / 'by_hand.yaml'
    assert main(['retarget', str(TASK), '-o', str(by_hand), '--velocity-scale', '0.28',
                 '--acceleration-scale', '0.25', '--origin', *map(str, r.origin),
                 '--to', *map(str, r.to)]) == 0
    assert_allclose(TaskSpec.load(by_hand).retarget.scale, r.scale)
    for options, message in (
            (['--robot', 'panda', '--scale', '2'], '--robot gives the mapping'),
            (['--scale', '2', '--velocity-scale', '0.5'], 'not both'),
            ([], 'no mapping'),
            (['--robot', 'planar'], 'has no retarget block')):
        assert main(['retarget', str(TASK), '-o', str(tmp_path / 'x.yaml'), *options]) == 1
        assert message in capsys.readouterr().err
