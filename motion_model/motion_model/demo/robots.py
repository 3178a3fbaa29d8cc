"""The arms the simulated loop can run on: config/robots/<name>.yaml, read and checked.

A robot definition names the arm's URDF and chain, the parameters its nodes take on top of
config/<node>.yaml, and how the person's task is retargeted onto it
(:class:`motion_model.core.retarget.Retarget`: the task file and the world scaled with it). The
demo (`--robot`), juggling_sim.launch.py (`robot:=`) and the tests read them here.

A URDF is a path, ``package://<package>/<file>`` (the ament index) or
``example-robot-data:<file under its robots/>``
(:func:`motion_model.robot.descriptions.example_robot_data`).
"""

from __future__ import annotations

from dataclasses import dataclass, field
import pathlib
from typing import Any, Dict, Mapping, Tuple

from ament_index_python.packages import get_package_share_directory, PackageNotFoundError
from motion_model.core.errors import InputError
from motion_model.core.retarget import Retarget
from motion_model.robot.descriptions import example_robot_data
from motion_model.robot.errors import URDFError
import yaml

__all__ = ['RobotDefinition', 'RobotError', 'load_robot', 'robot_names', 'resolve_urdf',
           'NODES']

#: The nodes a definition may give parameters to.
NODES = ('arm_sim', 'trajectory_server', 'juggling_world')
_EXAMPLE_ROBOT_DATA = 'example-robot-data:'


class RobotError(ValueError):
    """A robot definition that cannot be read (the message names the file and the key)."""


def _robots_dir() -> pathlib.Path:
    installed = pathlib.Path(get_package_share_directory('motion_model')) / 'config' / 'robots'
    source = pathlib.Path(__file__).resolve().parents[2] / 'config' / 'robots'
    return installed if installed.is_dir() else source


def robot_names() -> Tuple[str, ...]:
    """Return the names of the bundled robot definitions (config/robots/*.yaml)."""
    return tuple(sorted(p.stem for p in _robots_dir().glob('*.yaml')))


def resolve_urdf(urdf: str) -> pathlib.Path:
    """Return the file a definition's ``urdf`` names (see the module's description).

    Raises
    ------
    motion_model.robot.URDFError
        A package the ament index does not know, or a file that is not there.
    """
    if urdf.startswith(_EXAMPLE_ROBOT_DATA):
        return example_robot_data(urdf[len(_EXAMPLE_ROBOT_DATA):])
    if urdf.startswith('package://'):
        package, _, rest = urdf[len('package://'):].partition('/')
        try:
            path = pathlib.Path(get_package_share_directory(package)) / rest
        except PackageNotFoundError:
            raise URDFError(f'{urdf}: no package {package!r} in the ament index') from None
    else:
        path = pathlib.Path(urdf)
    if not path.is_file():
        raise URDFError(f'{urdf}: no such file ({path})')
    return path


@dataclass(frozen=True)
class RobotDefinition:
    """An arm for the simulated loop.

    Attributes
    ----------
    name : str
    urdf : pathlib.Path
        Its URDF file.
    base_link, tip_link : str
        The chain.
    nodes : dict
        Node name -> the parameters it takes on top of its config YAML.
    retarget : Retarget or None
        How the person's task maps onto it; None: as demonstrated.
    source : str
        The definition's file, for messages.
    """

    name: str
    urdf: pathlib.Path
    base_link: str
    tip_link: str
    nodes: Dict[str, Dict[str, Any]] = field(default_factory=dict)
    retarget: Retarget | None = None
    source: str = '<memory>'

    def node_parameters(self, node: str) -> Dict[str, Any]:
        """Return the parameters `node` takes from the definition (the arm's chain included)."""
        params = dict(self.nodes.get(node, {}))
        if node in ('arm_sim', 'trajectory_server'):
            params.update(robot_description_file=str(self.urdf), base_link=self.base_link,
                          tip_link=self.tip_link)
        return params


def _retarget(data: Any, where: str) -> Retarget | None:
    if data is None:
        return None
    if not isinstance(data, Mapping):
        raise RobotError(f'{where}: expected a mapping, got {data!r}')
    known = {'velocity_scale', 'acceleration_scale', 'scale', 'time_scale', 'origin', 'to'}
    unknown = sorted(set(data) - known)
    if unknown:
        raise RobotError(f'{where}: unknown keys {", ".join(unknown)} (expected '
                         f'{", ".join(sorted(known))})')
    try:
        if 'velocity_scale' in data or 'acceleration_scale' in data:
            if 'scale' in data or 'time_scale' in data:
                raise RobotError(f'{where}: give velocity_scale and acceleration_scale, or '
                                 'scale and time_scale, not both')
            return Retarget.similar(float(data.get('velocity_scale', 1.0)),
                                    float(data.get('acceleration_scale', 1.0)),
                                    data.get('origin', (0.0, 0.0, 0.0)),
                                    data.get('to', (0.0, 0.0, 0.0)))
        return Retarget.from_dict(data)
    except (InputError, TypeError, ValueError) as error:
        raise RobotError(f'{where}: {error}') from None


def load_robot(name: str) -> RobotDefinition:
    """Read a robot definition: a bundled one by name, or a YAML file by path.

    Raises
    ------
    RobotError
        No such robot (naming the bundled ones), a malformed file, a missing key, a URDF that
        is not there.
    """
    path = pathlib.Path(name)
    if not (name.endswith('.yaml') or path.is_file()):
        path = _robots_dir() / f'{name}.yaml'
        if not path.is_file():
            raise RobotError(f'no robot {name!r}; the bundled ones are '
                             f'{", ".join(robot_names())}, or give a YAML file')
    try:
        data = yaml.safe_load(path.read_text(encoding='utf-8'))
    except (OSError, yaml.YAMLError) as error:
        raise RobotError(f'robot definition {path}: cannot be read: {error}') from None
    where = f'robot definition {path}'
    if not isinstance(data, Mapping):
        raise RobotError(f'{where}: expected a mapping')
    unknown = sorted(set(data) - {'robot', 'urdf', 'base_link', 'tip_link', 'retarget', *NODES})
    if unknown:
        raise RobotError(f'{where}: unknown keys {", ".join(unknown)}')
    for key in ('robot', 'urdf', 'base_link', 'tip_link'):
        if not isinstance(data.get(key), str) or not data[key]:
            raise RobotError(f'{where}: {key!r}: expected a non-empty string')
    nodes: Dict[str, Dict[str, Any]] = {}
    for node in NODES:
        section = data.get(node) or {}
        if not isinstance(section, Mapping):
            raise RobotError(f'{where}: {node}: expected a mapping of parameters')
        nodes[node] = dict(section)
    try:
        urdf = resolve_urdf(data['urdf'])
    except URDFError as error:
        raise RobotError(f'{where}: urdf: {error}') from None
    return RobotDefinition(str(data['robot']), urdf, str(data['base_link']),
                           str(data['tip_link']), nodes,
                           _retarget(data.get('retarget'), f'{where}: retarget'), str(path))
