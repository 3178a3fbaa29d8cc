"""Tracker-to-robot calibration: a known transform recovered, residuals named, bad sets refused.

The tracker's sensor on the Panda's hand at eight joint configurations: the robot's points are
its forward kinematics, the tracker's the same points seen from a frame turned and moved (and,
for Umeyama, scaled), with 0.5 mm of noise. The fit must recover the transform to well under
the noise, report each point's residual, find the one point that was knocked, and refuse sets
that cannot fix a rotation.
"""

from motion_model.core.rotations import angle_between, rotation_matrix
from motion_model.robot import Kinematics, ParameterError
from motion_model.robot.calibration import calibrate
from motion_model.robot.descriptions import example_robot_data
from motion_model.robot.joint_space import base_transform
import numpy as np
from numpy.testing import assert_allclose
import pytest


@pytest.fixture(scope='module')
def pairs():
    panda = Kinematics.from_urdf(example_robot_data('panda_description/urdf/panda.urdf'),
                                 'panda_link0', 'panda_hand_tcp')
    rng = np.random.default_rng(7)
    rest = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
    robot = np.array([panda.forward(rest + rng.uniform(-0.5, 0.5, 7)) for _ in range(8)])
    rotation = rotation_matrix([0.2, -0.4, 1.1])
    translation = np.array([0.7, -0.3, 0.1])
    # tracker = R^T (robot - t): robot = R tracker + t
    tracker = (robot - translation) @ rotation + rng.normal(0.0, 0.0005, robot.shape)
    return tracker, robot, rotation, translation


def test_a_known_transform_is_recovered_with_each_points_residual(pairs):
    tracker, robot, rotation, translation = pairs
    fit = calibrate(tracker, robot)
    assert angle_between(fit.rotation, rotation) < np.radians(0.1)
    assert_allclose(fit.translation, translation, atol=1e-3)
    assert fit.scale == 1.0
    assert fit.residuals.shape == (8,) and fit.rms < 1.5e-3
    assert_allclose(fit.apply(tracker), robot, atol=3e-3)
    lines = fit.describe()
    assert lines[1].startswith('residual rms') and len(lines) == 2 + 8
    # The base pose in the tracker's frame is the inverse, as JointSpace's base_pose reads it.
    base_rotation, base_translation = base_transform(fit.base_pose())
    assert_allclose(base_rotation, fit.rotation.T, atol=1e-9)
    assert_allclose(base_translation, -fit.rotation.T @ fit.translation, atol=1e-9)


def test_a_knocked_point_stands_out_and_a_scale_is_found(pairs):
    tracker, robot, _, _ = pairs
    knocked = tracker.copy()
    knocked[5] += [0.0, 0.02, 0.0]
    fit = calibrate(knocked, robot)
    # Least squares spreads the 2 cm over the others (residuals of 1 to 5 mm); fitted without
    # it, the knocked point is 2 cm off, and every other within the noise.
    assert int(np.argmax(fit.residuals)) == 5
    assert fit.left_out[5] > 0.015
    assert np.all(np.delete(fit.left_out, 5) < 0.012)
    assert np.all(calibrate(tracker, robot).left_out < 3e-3)
    scaled = calibrate(tracker * 1.25, robot, with_scale=True)
    assert scaled.scale == pytest.approx(0.8, rel=2e-3)


def test_sets_that_cannot_fix_a_rotation_are_refused(pairs):
    tracker, robot, _, _ = pairs
    with pytest.raises(ParameterError, match='2 point pairs, need at least 3'):
        calibrate(tracker[:2], robot[:2])
    line = np.outer(np.linspace(0.0, 0.3, 5), [1.0, 0.5, 0.0])
    with pytest.raises(ParameterError, match='the tracker points lie on one line'):
        calibrate(line, robot[:5])
    with pytest.raises(ParameterError, match='the robot points are all within'):
        calibrate(tracker[:4], np.tile(robot[0], (4, 1)))
    with pytest.raises(ParameterError, match=r'two \(k, 3\) point sets of the same size'):
        calibrate(tracker, robot[:5])


def _points_file(path, entries, **extra):
    import yaml
    path.write_text(yaml.safe_dump({**extra, 'points': entries}))
    return str(path)


def test_the_calibrate_command_recovers_the_base_pose_from_joint_configurations(tmp_path,
                                                                                capsys):
    # What a lab records: the Panda's joints and the tracker's sensor on its hand, 2 cm out
    # along the hand's z axis; the tracker's frame is the robot base turned and moved.
    import yaml

    from motion_model.cli.commands import main
    panda = Kinematics.from_urdf(example_robot_data('panda_description/urdf/panda.urdf'),
                                 'panda_link0', 'panda_hand_tcp')
    rng = np.random.default_rng(3)
    rest = np.array([0.0, -0.785, 0.0, -2.356, 0.0, 1.571, 0.785])
    rotation = rotation_matrix([0.0, 0.0, 0.6])
    translation = np.array([0.4, -0.2, 0.05])
    offset = np.array([0.0, 0.0, 0.02])
    entries = []
    for _ in range(6):
        q = rest + rng.uniform(-0.5, 0.5, 7)
        position, axes = panda.forward_pose(q)
        sensor = position + axes @ offset
        entries.append({'joints': q.tolist(),
                        'tracker': ((sensor - translation) @ rotation).tolist()})
    points = _points_file(tmp_path / 'points.yaml', entries, sensor_offset=offset.tolist())
    out = tmp_path / 'base_pose.yaml'
    assert main(['calibrate', points, '--robot', 'panda', '-o', str(out)]) == 0
    printed = capsys.readouterr().out
    assert '6 points, panda (panda_link0 -> panda_hand_tcp)' in printed
    assert 'point 5:' in printed and 'fitted without it' in printed
    pose = yaml.safe_load(out.read_text())['trajectory_server']['ros__parameters']['base_pose']
    # The base in the tracker's frame: the inverse of robot = R tracker + t.
    turn, shift = base_transform(pose)
    assert_allclose(turn, rotation.T, atol=1e-5)
    assert_allclose(shift, -rotation.T @ translation, atol=1e-5)


def test_the_calibrate_command_refuses_bad_points_naming_them(tmp_path, capsys):
    from motion_model.cli.commands import main
    wrong = _points_file(tmp_path / 'wrong.yaml', [{'joints': [0.1, 0.2], 'tracker': [0, 0, 0]}])
    assert main(['calibrate', wrong, '--robot', 'panda']) == 1
    assert 'points[0]: joints (panda_joint1' in capsys.readouterr().err
    line = [{'robot': [0.1 * i, 0.0, 0.0], 'tracker': [0.1 * i, 0.0, 0.0]} for i in range(4)]
    assert main(['calibrate', _points_file(tmp_path / 'line.yaml', line)]) == 1
    assert 'line' in capsys.readouterr().err
    assert main(['calibrate', str(tmp_path / 'missing.yaml')]) == 1
    assert 'cannot be read' in capsys.readouterr().err
