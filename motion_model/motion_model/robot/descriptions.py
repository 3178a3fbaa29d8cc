"""Where robot descriptions come from: the package's own URDFs and the example-robot-data ones.

The real arms the demo and the tests drive (the Franka Panda, the UR5, the Kinova Jaco, ...) are
the URDFs of the ``example-robot-data`` distribution (BSD-3 and Apache-2.0, see each robot's
``LICENSE``; pinned in requirements.txt), which installs them as data under its ``cmeel``
prefix, with their meshes. On a robot, the description comes from the robot's own package
(``robot_description``), not from here.
"""

from __future__ import annotations

import importlib.metadata
import pathlib

from motion_model.robot.errors import URDFError

__all__ = ['example_robot_data']

_PREFIX = 'cmeel.prefix/share/example-robot-data/robots'


def example_robot_data(relative: str) -> pathlib.Path:
    """
    Path of a file of the ``example-robot-data`` distribution.

    Parameters
    ----------
    relative : str
        Path under its ``robots/`` folder, e.g. ``'panda_description/urdf/panda.urdf'``.

    Returns
    -------
    pathlib.Path

    Raises
    ------
    URDFError
        When the distribution is not installed, or has no such file (naming both).
    """
    try:
        distribution = importlib.metadata.distribution('example-robot-data')
    except importlib.metadata.PackageNotFoundError:
        raise URDFError(f'{relative}: the example-robot-data distribution is not installed '
                        '(pip install example-robot-data==6.0.0, as requirements.txt pins it)'
                        ) from None
    path = pathlib.Path(str(distribution.locate_file(f'{_PREFIX}/{relative}')))
    if not path.is_file():
        raise URDFError(f'example-robot-data {distribution.version} has no {relative} '
                        f'(looked for {path})')
    return path
