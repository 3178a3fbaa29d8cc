"""``motion-model retarget``: a demonstrated task scaled onto a robot, as a new task file.

Positions map to ``to + scale (p - origin)`` and durations scale by ``time_scale``, so speeds
scale by ``scale / time_scale`` and accelerations by ``scale / time_scale^2``
(:mod:`motion_model.core.retarget`). Every number of the task file scales by its unit and the
file records the mapping; ``motion-model train`` then maps the recording by it before it
segments it, so the model learnt is the demonstrated movement, dynamically similar, on the
robot. The mapping comes from a robot definition (``--robot``: its ``retarget`` block) or from
the options.
"""

from __future__ import annotations

import argparse
import pathlib
from typing import Any

from motion_model.core.errors import InputError
from motion_model.core.retarget import Retarget
from motion_model.core.segmentation import retargeted, TaskSpec, TaskSpecError
from motion_model.demo.robots import load_robot, robot_names, RobotError
import yaml

__all__ = ['register_cli', 'run', 'RetargetInputError']


class RetargetInputError(ValueError):
    """The options, the robot or the task cannot give a mapping; the message says which."""


def register_cli(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``retarget`` subcommand (its ``func`` default runs :func:`run`)."""
    p = subparsers.add_parser(
        'retarget', help='scale a demonstrated task onto a robot (a new task file)',
        description='Write the task file of a demonstrated task scaled onto a robot: '
        'positions to + scale (p - origin), durations times time_scale; every number of the '
        'file scaled by its unit, the mapping recorded (motion-model train applies it to the '
        "recording). The mapping: a robot definition's retarget block (--robot), or "
        '--velocity-scale and --acceleration-scale (or --scale and --time-scale) with '
        '--origin and --to.')
    p.add_argument('task', metavar='TASK.yaml', help='the demonstrated task file')
    p.add_argument('-o', '--output', metavar='OUT.yaml', required=True,
                   help='the retargeted task file')
    p.add_argument('--robot', help=f'take the mapping of a robot definition '
                   f'({", ".join(robot_names())} or a YAML file)')
    p.add_argument('--velocity-scale', type=float, help='speeds times this')
    p.add_argument('--acceleration-scale', type=float, help='accelerations times this')
    p.add_argument('--scale', type=float, help='lengths times this')
    p.add_argument('--time-scale', type=float, help='durations times this')
    p.add_argument('--origin', type=float, nargs=3, default=[0.0, 0.0, 0.0],
                   metavar=('X', 'Y', 'Z'), help='the demonstrated point that maps to --to [m]')
    p.add_argument('--to', type=float, nargs=3, default=[0.0, 0.0, 0.0],
                   metavar=('X', 'Y', 'Z'), help='where --origin goes on the robot [m]')
    p.add_argument('--name', help="the new task's name (default: the task's, with _retargeted)")
    p.set_defaults(func=run)
    return p


def mapping(args: argparse.Namespace) -> Retarget:
    """Return the mapping the options give.

    Raises
    ------
    RetargetInputError
        None given, or two kinds mixed (naming them), or values a mapping refuses.
    """
    similar = (args.velocity_scale, args.acceleration_scale)
    plain = (args.scale, args.time_scale)
    given = [name for name, value in (('--velocity-scale', similar[0]),
                                      ('--acceleration-scale', similar[1]),
                                      ('--scale', plain[0]), ('--time-scale', plain[1]))
             if value is not None]
    if args.robot is not None:
        if given:
            raise RetargetInputError(f'--robot gives the mapping: not also {", ".join(given)}')
        try:
            definition = load_robot(args.robot)
        except RobotError as error:
            raise RetargetInputError(str(error)) from None
        if definition.retarget is None:
            raise RetargetInputError(f'robot {definition.name!r} ({definition.source}) has no '
                                     'retarget block: it runs the demonstrated task as it is')
        return definition.retarget
    if not given:
        raise RetargetInputError('no mapping: give --robot, or --velocity-scale and '
                                 '--acceleration-scale, or --scale and --time-scale')
    if any(v is not None for v in similar) and any(v is not None for v in plain):
        raise RetargetInputError(f'{", ".join(given)}: give the speed and acceleration '
                                 'scales, or the length and time scales, not both')
    try:
        if any(v is not None for v in similar):
            return Retarget.similar(1.0 if similar[0] is None else similar[0],
                                    1.0 if similar[1] is None else similar[1],
                                    args.origin, args.to)
        return Retarget.from_dict({'scale': 1.0 if plain[0] is None else plain[0],
                                   'time_scale': 1.0 if plain[1] is None else plain[1],
                                   'origin': args.origin, 'to': args.to})
    except (InputError, ValueError) as error:
        raise RetargetInputError(str(error)) from None


def run(args: argparse.Namespace) -> int:
    """Run ``motion-model retarget``; return 0 (a refusal raises a user error)."""
    r = mapping(args)
    try:
        spec = TaskSpec.load(args.task)
        scaled = retargeted(spec, r, name=args.name or f'{spec.name}_retargeted')
    except (TaskSpecError, InputError) as error:
        raise RetargetInputError(str(error)) from None
    out = pathlib.Path(args.output)
    out.write_text(yaml.safe_dump(scaled.to_dict(), sort_keys=False), encoding='utf-8')
    print(f'{spec.name} -> {scaled.name} ({out}): lengths x{r.scale:.4g}, durations '
          f'x{r.time_scale:.4g}, speeds x{r.velocity_scale:.4g}, accelerations '
          f'x{r.acceleration_scale:.4g}')
    return 0
