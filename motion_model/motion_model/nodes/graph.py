"""The node graph as data: which node publishes and subscribes which topic, by default.

The one description of how the nodes connect. ``scripts/make_docs.py`` draws the diagram of
docs/nodes/README.md from it, and ``test/test_docs.py`` checks it against the publishers and
subscriptions each node really creates (with its default parameters), so a topic added to a
node without adding it here fails the test. Names are the defaults, relative to the node's
namespace unless they start with ``/``; every one of them is remappable.
"""

from __future__ import annotations

from typing import NamedTuple

__all__ = ['Endpoints', 'NODE_GRAPH', 'TOPIC_TYPES']


class Endpoints(NamedTuple):
    """The topics one node publishes and subscribes (default names)."""

    publishes: tuple[str, ...]
    subscribes: tuple[str, ...]


#: Topic name -> message type (``package/msg/Type``).
TOPIC_TYPES: dict[str, str] = {
    'tracker/pose_1': 'geometry_msgs/msg/PoseStamped',
    '/diagnostics': 'diagnostic_msgs/msg/DiagnosticArray',
    'phase': 'motion_model_interfaces/msg/PhaseEvent',
    'segment': 'motion_model_interfaces/msg/Segment',
    'events': 'motion_model_interfaces/msg/WorldEvent',
    'joint_trajectory': 'trajectory_msgs/msg/JointTrajectory',
    'cartesian_trajectory': 'trajectory_msgs/msg/MultiDOFJointTrajectory',
    'planned_path': 'nav_msgs/msg/Path',
    'planned_band_lower': 'nav_msgs/msg/Path',
    'planned_band_upper': 'nav_msgs/msg/Path',
    'ee_pose': 'geometry_msgs/msg/PoseStamped',
    'target': 'geometry_msgs/msg/PointStamped',
    'tracking_error': 'geometry_msgs/msg/Vector3Stamped',
    'joint_states': 'sensor_msgs/msg/JointState',
    'ball': 'geometry_msgs/msg/PointStamped',
}

#: Executable (node name) -> its topics. polhemus_driver creates ``tracker/pose_<station>``
#: at configure, one per station (default ``stations: [1]``). trajectory_server's band topics
#: are silent unless ``publish_band`` is on.
NODE_GRAPH: dict[str, Endpoints] = {
    'polhemus_driver': Endpoints(
        publishes=('tracker/pose_1', '/diagnostics'),
        subscribes=()),
    'phase_segmenter': Endpoints(
        publishes=('phase', 'segment'),
        subscribes=('tracker/pose_1', 'events')),
    'trajectory_server': Endpoints(
        publishes=('joint_trajectory', 'cartesian_trajectory', 'planned_path',
                   'planned_band_lower', 'planned_band_upper', 'phase', '/diagnostics'),
        subscribes=('joint_states', 'ee_pose', 'target', 'tracking_error', 'events')),
    'arm_sim': Endpoints(
        publishes=('joint_states', 'ee_pose', 'tracking_error'),
        subscribes=('joint_trajectory',)),
    'juggling_world': Endpoints(
        publishes=('events', 'ball', 'target'),
        subscribes=('ee_pose', 'phase')),
    'reaching_world': Endpoints(
        publishes=('target',),
        subscribes=('phase', 'ee_pose', 'cartesian_trajectory')),
}
