"""``motion-model calibrate``: the tracker's frame in the robot's, from a few poses of the arm.

A lab puts the tracker's sensor on the robot's hand, moves the arm to a handful of joint
configurations, and records at each the joints and the sensor's position. This command reads
those pairs from a YAML file, puts the joints through the arm's forward kinematics (its URDF),
fits the rigid transform (or with ``--scale`` the similarity) that maps the tracker's points
onto the hand's by least squares (:func:`motion_model.robot.calibrate`), prints each point's
residual, and writes the ``base_pose`` the trajectory server takes as a ROS parameter file.

The points file::

    # The sensor's offset from tip_link, in tip_link's frame [m] (optional, default 0).
    sensor_offset: [0.0, 0.0, 0.02]
    points:
      - joints: [0.0, -0.3, 0.0, -2.2, 0.0, 1.9, 0.8]   # [rad], the chain's order
        tracker: [0.512, 0.031, 0.402]                  # the sensor's mean position [m]
      - robot: [0.40, 0.10, 0.30]      # or the point in the base frame, measured otherwise
        tracker: [0.398, 0.128, 0.301]
"""

from __future__ import annotations

import argparse
import pathlib
from typing import Any, Mapping

from motion_model.demo.robots import load_robot, robot_names, RobotError
from motion_model.robot import Kinematics, RobotError as ChainError
from motion_model.robot.calibration import calibrate
import numpy as np
import yaml

__all__ = ['register_cli', 'run', 'read_points', 'CalibrationInputError']


class CalibrationInputError(ValueError):
    """The points file or the arm cannot be read; the message says what and where."""


def register_cli(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``calibrate`` subcommand (its ``func`` default runs :func:`run`)."""
    p = subparsers.add_parser(
        'calibrate', help="fit the tracker's frame in the robot's from recorded arm poses",
        description="Fit the transform from the tracker's frame to the robot's base by least "
        "squares (Kabsch; Umeyama with --scale) from the sensor's positions on the robot's "
        'hand at a few joint configurations; print the residual of each point and the one '
        'with the transform fitted without it (a knocked point stands out there), and write '
        "the trajectory server's base_pose. Refuses fewer than three points, and points on "
        'one line or in one place.')
    p.add_argument('points', metavar='POINTS.yaml',
                   help='the recorded pairs: points[] of {joints or robot, tracker}')
    p.add_argument('--robot', default='planar',
                   help=f'the arm: {", ".join(robot_names())} or a robot definition YAML '
                   '(its URDF, base_link and tip_link)')
    p.add_argument('--scale', action='store_true',
                   help='fit a scale too (the tracker mis-scaled, or a retargeting)')
    p.add_argument('-o', '--output', metavar='PARAMS.yaml',
                   help="write the server's base_pose as a ROS parameter file")
    p.set_defaults(func=run)
    return p


def read_points(path: pathlib.Path, kinematics: Kinematics) -> tuple[np.ndarray, np.ndarray]:
    """Return the tracker's points and the hand's (k, 3) from a points file.

    Raises
    ------
    CalibrationInputError
        An unreadable file, a missing or malformed entry (naming it), joints the chain cannot
        take.
    """
    try:
        data = yaml.safe_load(path.read_text(encoding='utf-8'))
    except (OSError, UnicodeDecodeError, yaml.YAMLError) as error:
        raise CalibrationInputError(f'{path}: cannot be read: {error}') from None
    if not isinstance(data, Mapping) or not isinstance(data.get('points'), list):
        raise CalibrationInputError(f'{path}: expected a mapping with a list points[]')
    unknown = sorted(set(data) - {'points', 'sensor_offset'})
    if unknown:
        raise CalibrationInputError(f'{path}: unknown keys {", ".join(unknown)}')
    offset = _vector(data.get('sensor_offset', [0.0, 0.0, 0.0]), 3, f'{path}: sensor_offset')
    tracker, hand = [], []
    for i, entry in enumerate(data['points']):
        where = f'{path}: points[{i}]'
        if not isinstance(entry, Mapping) or 'tracker' not in entry or (
                ('joints' in entry) == ('robot' in entry)):
            raise CalibrationInputError(f'{where}: expected tracker and one of joints, robot')
        tracker.append(_vector(entry['tracker'], 3, f'{where}: tracker'))
        if 'robot' in entry:
            hand.append(_vector(entry['robot'], 3, f'{where}: robot'))
            continue
        q = _vector(entry['joints'], kinematics.size, f'{where}: joints '
                    f'({", ".join(kinematics.joint_names)})')
        try:
            position, rotation = kinematics.forward_pose(q)
        except ChainError as error:
            raise CalibrationInputError(f'{where}: {error}') from None
        hand.append(position + rotation @ offset)
    return np.array(tracker).reshape(-1, 3), np.array(hand).reshape(-1, 3)


def _vector(value: Any, size: int, where: str) -> np.ndarray:
    try:
        array = np.asarray(value, dtype=float)
    except (TypeError, ValueError):
        array = np.empty(0)
    if array.shape != (size,) or not np.all(np.isfinite(array)):
        raise CalibrationInputError(f'{where}: expected {size} finite numbers, got {value!r}')
    return array


def run(args: argparse.Namespace) -> int:
    """Run ``motion-model calibrate``; return 0 (a refusal raises a user error)."""
    try:
        robot = load_robot(args.robot)
        kinematics = Kinematics.from_urdf(robot.urdf, robot.base_link, robot.tip_link)
        tracker, hand = read_points(pathlib.Path(args.points), kinematics)
        fit = calibrate(tracker, hand, with_scale=args.scale)
    except (RobotError, ChainError) as error:
        raise CalibrationInputError(str(error)) from None
    print(f'{tracker.shape[0]} points, {robot.name} ({robot.base_link} -> {robot.tip_link})')
    for line in fit.describe():
        print(line)
    pose = [round(v, 6) for v in fit.base_pose()]
    print(f'base_pose (the base in the tracker frame: x, y, z, roll, pitch, yaw): {pose}')
    if args.output:
        document = {'trajectory_server': {'ros__parameters': {'base_pose': pose}}}
        out = pathlib.Path(args.output)
        out.write_text('# motion-model calibrate ' + str(args.points) + '\n'
                       + yaml.safe_dump(document, default_flow_style=None, sort_keys=False),
                       encoding='utf-8')
        print(f'-> {out}')
    return 0
