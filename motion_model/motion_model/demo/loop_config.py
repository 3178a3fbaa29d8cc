"""The simulated loop's configuration, shared by the demo, its lockstep mode and the soak.

Where the installed config files are, the bundled recording, the parameters the demo sets on
top of config/ (the configuration `juggling_sim.launch.py` uses too), the simulated arm as its
config/arm_sim.yaml describes it, and how the demo and the soak take their command line: the
options they share, with their defaults, and their parsers (:class:`LoopCommand`).
"""

from __future__ import annotations

import argparse
from dataclasses import dataclass
import pathlib
import sys
from typing import Any, Callable, Dict, Sequence

from ament_index_python.packages import get_package_share_directory
from motion_model import robot as robot_module
from motion_model.core.retarget import Retarget
from motion_model.core.segmentation import TaskSpec
from motion_model.demo.domain_ids import claim_domain_id, DomainIdError
from motion_model.demo.robots import load_robot
from motion_model.sim.world import WorldParams
import numpy as np
import yaml

__all__ = ['config_dir', 'default_bag', 'default_task', 'yaml_parameters', 'loop_overrides',
           'world_parameters', 'retargeted_world', 'arm_kinematics', 'LoopCommand',
           'add_loop_arguments',
           'with_loop_defaults', 'run_domain_id']


def config_dir() -> pathlib.Path:
    """Return the installed package's config directory (share/motion_model/config)."""
    return pathlib.Path(get_package_share_directory('motion_model')) / 'config'


def default_bag() -> pathlib.Path:
    """Return the bundled demonstrations: share/motion_model/data, else the source tree's."""
    installed = pathlib.Path(get_package_share_directory('motion_model')) / 'data'
    source = pathlib.Path(__file__).resolve().parents[3] / 'data'
    for root in (installed, source):
        if (root / 'juggling_demonstrations').exists():
            return root / 'juggling_demonstrations'
    return installed / 'juggling_demonstrations'


def default_task() -> pathlib.Path:
    """Return the package's juggling task file (config/juggling_task.yaml)."""
    return config_dir() / 'juggling_task.yaml'


def yaml_parameters(node: str, directory: pathlib.Path | None = None) -> Dict[str, Any]:
    """Return the parameters of `node` in its config YAML (``/node: ros__parameters:``).

    Parameters
    ----------
    node : str
        Node name; its file is ``<directory>/<node>.yaml``.
    directory : pathlib.Path, optional
        Where the file is (default the installed :func:`config_dir`).
    """
    path = (config_dir() if directory is None else directory) / f'{node}.yaml'
    document = yaml.safe_load(path.read_text()) or {}
    section = document.get(f'/{node}', document.get(node, {})) or {}
    return dict(section.get('ros__parameters', {}) or {})


def loop_overrides(model_path: pathlib.Path, seed: int, task: str | None = None,
                   robot: str = 'planar') -> Dict[str, Dict[str, Any]]:
    """Return the demo's parameter overrides of the loop's nodes, per node name.

    The model, the task it was trained for, the seed, and the robot's (config/robots/): its
    URDF and chain for the arm and the server, where the arm starts, and for a retargeted task
    the world scaled with it (:meth:`motion_model.sim.world.WorldParams.retargeted`). The rest
    comes from config/<node>.yaml, the configuration juggling_sim.launch.py uses too.
    """
    task_file = pathlib.Path(task) if task else default_task()
    TaskSpec.load(task_file)    # a bad task file fails here, before any process starts
    definition = load_robot(robot)
    overrides = {node: definition.node_parameters(node) for node in
                 ('juggling_world', 'arm_sim', 'trajectory_server')}
    overrides['trajectory_server'].update(model_file=str(model_path.resolve()),
                                          task_file=str(task_file.resolve()), seed=seed)
    # The world estimates the hand's motion with the task's filter: the robot's task file.
    overrides['juggling_world'].setdefault('task_file', str(task_file.resolve()))
    if definition.retarget is not None:
        world = {**world_parameters(), **overrides['juggling_world']}
        overrides['juggling_world'].update(retargeted_world(world, definition.retarget))
        server = {**yaml_parameters('trajectory_server'), **overrides['trajectory_server']}
        overrides['trajectory_server'].update(retargeted_workspace(server, definition.retarget))
    return overrides


def retargeted_workspace(parameters: Dict[str, Any], retarget: Retarget) -> Dict[str, Any]:
    """Return the server's workspace box moved with a retargeted task (none set: nothing).

    The box of config/trajectory_server.yaml is the demonstrated task's, in its frame: the
    retargeting maps its corners as it maps the task's points.
    """
    if 'workspace_min' not in parameters or 'workspace_max' not in parameters:
        return {}
    low, high = retarget.positions(np.array([parameters['workspace_min'],
                                             parameters['workspace_max']], dtype=float))
    return {'workspace_min': low.tolist(), 'workspace_max': high.tolist()}


def world_parameters() -> Dict[str, Any]:
    """Return config/juggling_world.yaml's parameters."""
    return yaml_parameters('juggling_world')


def retargeted_world(parameters: Dict[str, Any], retarget: Retarget) -> Dict[str, Any]:
    """Return the world's parameters that a retargeted task scales (gravity among them)."""
    fields = {name: parameters[name] for name in WorldParams.UNITS
              if name in parameters and name != 'gravity'}
    scaled = WorldParams(**fields).retargeted(retarget)
    return {name: getattr(scaled, name) for name in WorldParams.UNITS}


def arm_kinematics(robot: str = 'planar') -> robot_module.Kinematics:
    """Return a robot's :class:`motion_model.robot.Kinematics`, as its definition names it."""
    definition = load_robot(robot)
    return robot_module.Kinematics.from_urdf(definition.urdf, definition.base_link,
                                             definition.tip_link)


# -- the command line of the demo and the soak ------------------------------------------------
@dataclass(frozen=True)
class LoopCommand:
    """A command that runs the loop (the demo, the soak): its options, checks and run.

    Attributes
    ----------
    name : str
        The ``motion-model`` subcommand.
    summary : str
        Its line in ``motion-model --help``.
    doc : str
        Its module docstring: the first paragraph is the description.
    add_arguments : callable
        ``add_arguments(parser)`` adds its own options; :func:`add_loop_arguments` the shared
        ones.
    check : callable
        ``check(parser, args)`` refuses bad values with ``parser.error``.
    run : callable
        ``run(args) -> int``: runs with the checked options and the defaults filled in.
    startup_timeout_s : float
        The default of ``--startup-timeout`` [s].
    """

    name: str
    summary: str
    doc: str
    add_arguments: Callable[[argparse.ArgumentParser], None]
    check: Callable[[argparse.ArgumentParser, argparse.Namespace], None]
    run: Callable[[argparse.Namespace], int]
    startup_timeout_s: float

    def _options(self, parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
        self.add_arguments(parser)
        add_loop_arguments(parser, self.startup_timeout_s)
        parser.set_defaults(func=lambda args: self._run(parser, args))
        return parser

    def _run(self, parser: argparse.ArgumentParser, args: argparse.Namespace) -> int:
        try:
            checked = self.checked(parser, args)
        except DomainIdError as error:
            print(f'{self.name}: FAILED: {error}', file=sys.stderr)
            return 1
        return self.run(checked)

    def checked(self, parser: argparse.ArgumentParser,
                args: argparse.Namespace) -> argparse.Namespace:
        """Return parsed `args` checked, with the defaults filled in."""
        self.check(parser, args)
        return with_loop_defaults(args)

    def register(self, subparsers: Any) -> argparse.ArgumentParser:
        """Add the subcommand to ``motion-model``'s `subparsers`; return its parser."""
        return self._options(subparsers.add_parser(
            self.name, help=self.summary, description=self.doc.split('\n\n')[0],
            formatter_class=argparse.ArgumentDefaultsHelpFormatter))

    def main(self, argv: Sequence[str] | None = None) -> int:
        """Run the command with the command-line options `argv`; return the exit code."""
        parser = self._options(argparse.ArgumentParser(
            prog=f'motion-model {self.name}', description=self.doc.split('\n\n')[0],
            formatter_class=argparse.ArgumentDefaultsHelpFormatter))
        args = parser.parse_args(argv)
        return int(args.func(args))


def add_loop_arguments(parser: argparse.ArgumentParser, startup_timeout_s: float) -> None:
    """Add what the demo and the soak both take: the training, the model, the DDS domain.

    Their defaults that depend on the installation (the bundled bag, the package's task file)
    and the domain derived from the pid are filled in by :func:`with_loop_defaults`, after
    parsing: ``--help`` and the generated docs show no path of this machine.
    """
    group = parser.add_argument_group(
        'the model and the loop', 'as `motion-model demo` and `motion-model soak` both take them')
    group.add_argument('--bag', default=None,
                       help='demonstrations to train from (rosbag2 directory; default: the '
                       'bundled data/juggling_demonstrations)')
    group.add_argument('--task', default=None,
                       help="task file (default: the package's config/juggling_task.yaml)")
    group.add_argument('--model', default=None,
                       help='use this model file instead of training from the bag')
    group.add_argument('--domain-id', type=int, default=None,
                       help='ROS_DOMAIN_ID of the run (default: a free one no other run holds)')
    group.add_argument('--startup-timeout', type=float, default=startup_timeout_s,
                       help='seconds for the processes to come up and connect')


def with_loop_defaults(args: argparse.Namespace) -> argparse.Namespace:
    """Fill in the defaults of :func:`add_loop_arguments` left open; return `args`."""
    if args.bag is None:
        args.bag = str(default_bag())
    if args.task is None:
        args.task = str(default_task())
    args.domain_id = run_domain_id(args.domain_id)
    return args


def run_domain_id(requested: int | None = None) -> int:
    """Return `requested`, or a ROS_DOMAIN_ID no other run holds, held until this process ends.

    Raises
    ------
    motion_model.demo.domain_ids.DomainIdError
        When every ID of the range is held (the message names the range and the lock files).
    """
    return requested if requested is not None else claim_domain_id(keep=True).domain
