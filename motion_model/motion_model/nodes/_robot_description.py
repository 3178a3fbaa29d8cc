"""Where a node gets the arm's URDF: a parameter, a file, or the `robot_description` topic.

As ros2_control and MoveIt take it: the `robot_description` parameter (the URDF's XML), else the
`robot_description_file` parameter (a path), else the `robot_description` topic as
robot_state_publisher publishes it (std_msgs/String, reliable, transient local: a late joiner
gets the latest one). There is no default arm: with none of the three, the node says what it
waits for, and never commands an arm it has no description of.
"""

from __future__ import annotations

from collections.abc import Callable
import pathlib

from motion_model import robot
from motion_model.nodes._common import Param
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from std_msgs.msg import String

__all__ = ['RobotDescription', 'DESCRIPTION_PARAMETERS', 'TOPIC', 'resolve_package_path']

#: The topic a robot_state_publisher publishes the URDF on.
TOPIC = 'robot_description'
_LATCHED_IN = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.TRANSIENT_LOCAL,
                         history=HistoryPolicy.KEEP_LAST)
_RESTART = ' (read only: restart to change)'

#: The parameters every node with an arm declares (robot_description first).
DESCRIPTION_PARAMETERS: tuple[Param, ...] = (
    Param('robot_description', '', "The arm's URDF as XML text (as robot_state_publisher and "
          "ros2_control take it); '': robot_description_file, else the robot_description "
          'topic (transient local)' + _RESTART, read_only=True),
    Param('robot_description_file', '', "The arm's URDF file when robot_description is '' "
          '(a path, or package://<package>/<file>)' + _RESTART, read_only=True),
    Param('base_link', 'base_link', 'URDF link at the root of the chain (the robot base)'
          + _RESTART, read_only=True),
    Param('tip_link', '', 'URDF link that follows the plan (the hand or tool); required'
          + _RESTART, read_only=True),
    Param('joint_names', [''], "The chain's joints in the order joint messages list them; [''] "
          'or []: the URDF chain order' + _RESTART, read_only=True),
)


def resolve_package_path(path: str) -> str:
    """Return a file path, a ``package://<package>/<file>`` URI resolved (as ROS tools do).

    Raises
    ------
    motion_model.robot.URDFError
        For a package the ament index does not know.
    """
    if not path.startswith('package://'):
        return path
    package, _, rest = path[len('package://'):].partition('/')
    from ament_index_python.packages import (get_package_share_directory,
                                             PackageNotFoundError)
    try:
        return str(pathlib.Path(get_package_share_directory(package)) / rest)
    except PackageNotFoundError:
        raise robot.URDFError(f'{path}: no package {package!r} in the ament index (is its '
                              'workspace sourced?)') from None


class RobotDescription:
    """The arm's URDF for `node`: from its parameters, or from the topic when it comes.

    Parameters
    ----------
    node : rclpy.node.Node
        A node that declared :data:`DESCRIPTION_PARAMETERS`.
    on_arrival : callable, optional
        Called once when the description arrives on the topic (not when a parameter gave it).
    """

    def __init__(self, node: Node, on_arrival: Callable[[], None] | None = None) -> None:
        self._node = node
        text = str(node.get_parameter('robot_description').value)
        path = str(node.get_parameter('robot_description_file').value)
        self._on_arrival = on_arrival
        self.text: str | None = text or None
        self.source = 'robot_description' if text else None
        if not text and path:
            self.text, self.source = resolve_package_path(path), f'robot_description_file {path!r}'
        self._subscription = None
        if self.text is None:
            self._subscription = node.create_subscription(String, TOPIC, self._on_topic,
                                                          _LATCHED_IN)

    @property
    def waiting_for(self) -> str:
        """Say where the description is expected from."""
        return (f'no robot description: set robot_description or robot_description_file, or '
                f'publish the URDF on {self._node.resolve_topic_name(TOPIC)} '
                '(std_msgs/String, transient local, as robot_state_publisher does)')

    def _on_topic(self, msg: String) -> None:
        first = self.text is None
        if not first or not msg.data.strip():
            return
        self.text, self.source = str(msg.data), f'the {TOPIC} topic'
        self._node.get_logger().info(f'robot description received on {TOPIC} '
                                     f'({len(self.text)} characters)')
        if self._on_arrival is not None:
            self._on_arrival()

    def kinematics(self, acceleration_limits: list[float] | None = None) -> robot.Kinematics:
        """Read the chain the parameters name.

        Raises
        ------
        motion_model.robot.RobotError
            No description yet (the message says where one is expected), a tip_link not
            given, or a URDF that cannot be read or lacks the chain (naming what is wrong).
        """
        if self.text is None:
            raise robot.URDFError(self.waiting_for)
        node = self._node
        tip = str(node.get_parameter('tip_link').value)
        if not tip:
            raise robot.ChainError('tip_link is not set: name the URDF link that follows the '
                                   'plan (the hand or tool flange)')
        names = [n for n in node.get_parameter('joint_names').value if n]
        # Its messages name the file, or 'URDF string' for the XML of the parameter or topic.
        return robot.Kinematics.from_urdf(self.text, str(node.get_parameter('base_link').value),
                                          tip, names or None, acceleration_limits)
