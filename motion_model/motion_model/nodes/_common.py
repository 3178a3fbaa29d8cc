"""What every node shares: message <-> array conversion, QoS profiles, parameter tables.

Kept here so each node stays a thin adapter over the ROS-free code; the main loop every node
spins in is :mod:`motion_model.nodes._spin`.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
import dataclasses
import os
import struct
from typing import Any, NamedTuple, Tuple

from ament_index_python.packages import get_package_share_directory

from diagnostic_msgs.msg import KeyValue
from geometry_msgs.msg import Point, PointStamped, PoseStamped, TwistStamped, Vector3Stamped
import numpy as np
from numpy.typing import ArrayLike
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.qos import qos_profile_sensor_data
from rclpy.serialization import deserialize_message

__all__ = [
    'LATCHED', 'PHASE_QOS', 'RELIABLE', 'SENSOR', 'STREAM_IN', 'Param', 'Stamp', 'StampedXYZ',
    'TrajectoryArrays', 'chosen', 'declare_parameters', 'default_task_file',
    'diagnostic_values', 'duration_to_seconds', 'fed', 'feeding', 'joint_trajectory_arrays',
    'point_msg',
    'point_stamped', 'point_to_array', 'pose_stamped', 'pose_to_array',
    'stamp_to_seconds', 'stamped_xyz', 'twist_stamped', 'twist_to_array', 'vector3_stamped',
    'vector3_to_array',
]

SENSOR = qos_profile_sensor_data
# Latched state (the current phase, the planned path): late joiners get the last message.
LATCHED = QoSProfile(depth=1, reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL, history=HistoryPolicy.KEEP_LAST)
# Setpoints, targets, events: every message matters, none is old news to a late joiner.
RELIABLE = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE, history=HistoryPolicy.KEEP_LAST)
# Streams read for their latest sample (hand poses, tracking errors, setpoints): best effort
# matches reliable and sensor-data publishers alike.
STREAM_IN = QoSProfile(depth=10, reliability=ReliabilityPolicy.BEST_EFFORT,
                       history=HistoryPolicy.KEEP_LAST)
# Phase boundaries (PhaseEvent), published and read alike: nothing lost, the latest few kept
# for late joiners, so a boundary published before discovery completed still arrives and an END
# is never overwritten by the START that follows it.
PHASE_QOS = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL,
                       history=HistoryPolicy.KEEP_LAST)


# ------------------------------------------------------------------------------- parameters
@dataclasses.dataclass(frozen=True)
class Param:
    """One row of a node's parameter table: what the node declares and the docs list.

    Attributes
    ----------
    name : str
        The parameter's name.
    default : bool, int, float, str or list
        Its default; its type is the parameter's type.
    description : str
        What it does, with its unit.
    bounds : tuple of (number, number), optional
        The range it is declared with (inclusive; floating or integer as the default).
    read_only : bool
        Taken at start only: a change needs a restart.
    choices : tuple of str
        The values a string parameter may take (checked by :func:`chosen`).
    feeds : str
        The settings object whose field of the same name it sets (``'ExecutorConfig'``,
        ``'ArmParams'``, ...), which validates it; '' for none (the node reads it itself).
    """

    name: str
    default: Any
    description: str
    bounds: tuple[float, float] | None = None
    read_only: bool = False
    choices: tuple[str, ...] = ()
    feeds: str = ''

    def descriptor(self) -> ParameterDescriptor:
        """Return the ParameterDescriptor it is declared with."""
        descriptor = ParameterDescriptor(description=self.description, read_only=self.read_only)
        if self.choices:
            descriptor.additional_constraints = 'one of ' + ', '.join(map(repr, self.choices))
        if self.bounds is not None:
            low, high = self.bounds
            if isinstance(self.default, int) and not isinstance(self.default, bool):
                descriptor.integer_range = [IntegerRange(from_value=int(low), to_value=int(high),
                                                         step=0)]
            else:
                descriptor.floating_point_range = [FloatingPointRange(
                    from_value=float(low), to_value=float(high), step=0.0)]
        return descriptor


def declare_parameters(node: Node, table: Sequence[Param]) -> None:
    """Declare every parameter of `table` on `node`, in its order."""
    for param in table:
        node.declare_parameter(param.name, param.default, param.descriptor())


def chosen(node: Node, param: Param) -> str:
    """Return the value of a parameter with choices; ValueError when it is none of them."""
    value = str(node.get_parameter(param.name).value)
    if value not in param.choices:
        raise ValueError(f"{param.name} must be one of {', '.join(param.choices)}, got "
                         f'{value!r}')
    return value


def feeding(table: Sequence[Param], settings: str) -> tuple[str, ...]:
    """Return the names of the parameters that feed `settings`' fields, in the table's order."""
    return tuple(p.name for p in table if p.feeds == settings)


def fed(table: Sequence[Param], settings: str, values: Mapping[str, Any],
        writable_only: bool = False) -> dict[str, Any]:
    """Return the entries of `values` (parameter name -> value) that feed `settings`' fields.

    With `writable_only`, only those of parameters that may change at runtime.
    """
    names = {p.name for p in table
             if p.feeds == settings and not (writable_only and p.read_only)}
    return {name: value for name, value in values.items() if name in names}


# ------------------------------------------------------------------------------ conversions
def stamp_to_seconds(stamp: Any) -> float:
    """Return a builtin_interfaces/Time as seconds [s]."""
    return float(stamp.sec) + 1e-9 * float(stamp.nanosec)


def duration_to_seconds(duration: Any) -> float:
    """Return a builtin_interfaces/Duration as seconds [s]."""
    return duration.sec + 1e-9 * duration.nanosec


def _xyz(values: ArrayLike) -> tuple[float, float, float]:
    arr = np.asarray(values, dtype=float).ravel()
    if arr.shape[0] == 2:   # the x-z plane of the juggling task: y = 0
        return float(arr[0]), 0.0, float(arr[1])
    if arr.shape[0] != 3:
        raise ValueError(f'expected 2 (x, z) or 3 (x, y, z) values, got {arr.shape[0]}')
    return float(arr[0]), float(arr[1]), float(arr[2])


def point_msg(values: ArrayLike) -> Point:
    """Return a geometry_msgs/Point from (x, y, z) or, in the x-z plane, (x, z) [m]."""
    x, y, z = _xyz(values)
    return Point(x=x, y=y, z=z)


def pose_stamped(stamp: Any, frame_id: str, position: ArrayLike) -> PoseStamped:
    """Return a PoseStamped at `position` [m] with the identity orientation."""
    msg = PoseStamped()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.pose.position = point_msg(position)
    msg.pose.orientation.w = 1.0
    return msg


def point_stamped(stamp: Any, frame_id: str, position: ArrayLike) -> PointStamped:
    """Return a PointStamped at `position` [m]."""
    msg = PointStamped()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.point = point_msg(position)
    return msg


def twist_stamped(stamp: Any, frame_id: str, velocity: ArrayLike) -> TwistStamped:
    """Return a TwistStamped with linear velocity `velocity` [m/s] and no rotation."""
    msg = TwistStamped()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    x, y, z = _xyz(velocity)
    msg.twist.linear.x, msg.twist.linear.y, msg.twist.linear.z = x, y, z
    return msg


def vector3_stamped(stamp: Any, frame_id: str, vector: ArrayLike) -> Vector3Stamped:
    """Return a Vector3Stamped of `vector`."""
    msg = Vector3Stamped()
    msg.header.stamp = stamp
    msg.header.frame_id = frame_id
    msg.vector.x, msg.vector.y, msg.vector.z = _xyz(vector)
    return msg


def pose_to_array(msg: PoseStamped) -> np.ndarray:
    """Return the position of a PoseStamped as an array, shape (3,) [m]."""
    p = msg.pose.position
    return np.array([p.x, p.y, p.z])


def point_to_array(msg: Any) -> np.ndarray:
    """Return a Point or PointStamped as an array, shape (3,) [m]."""
    p = getattr(msg, 'point', msg)
    return np.array([p.x, p.y, p.z])


def vector3_to_array(msg: Any) -> np.ndarray:
    """Return a Vector3 or Vector3Stamped as an array, shape (3,)."""
    v = getattr(msg, 'vector', msg)
    return np.array([v.x, v.y, v.z])


def twist_to_array(msg: TwistStamped) -> np.ndarray:
    """Return the linear velocity of a TwistStamped, shape (3,) [m/s]."""
    return vector3_to_array(msg.twist.linear)


# ------------------------------------------------------------------- serialized messages
# A high-rate stream read from its serialized form (a subscription with raw=True): rclpy turns
# a PoseStamped into six Python objects through their checking setters, 20-60 us a message,
# about as long as what the node then does with it.  A serialized message starts with its
# encapsulation (2 bytes, big endian) and 2 of options; plain little-endian CDR (XCDR1) is what
# rmw_fastrtps and rmw_cyclonedds send, and it aligns each number to its size, counted from
# the byte after those 4.  Anything else is deserialized by rclpy.
_CDR_LE = b'\x00\x01'


class Stamp(NamedTuple):
    """A header stamp (what builtin_interfaces/Time carries)."""

    sec: int
    nanosec: int


class StampedXYZ(NamedTuple):
    """A stamped message's header and its three numbers (a position, a vector)."""

    stamp: Stamp
    frame_id: str
    x: float
    y: float
    z: float


def _doubles_after_header(data: bytes) -> Tuple[Stamp, str, int]:
    """Return the header of a little-endian CDR message and the offset of the first double."""
    sec, nanosec, length = struct.unpack_from('<iII', data, 4)
    end = 16 + length                       # the string's length counts its closing NUL
    frame_id = data[16:end - 1].decode()
    return Stamp(sec, nanosec), frame_id, end + (4 - end) % 8


def stamped_xyz(data: bytes, msg_type: Any) -> StampedXYZ:
    """Return the header and the three numbers of a serialized stamped message.

    Parameters
    ----------
    data : bytes
        A geometry_msgs/PoseStamped (its position [m]), PointStamped (its point) or
        Vector3Stamped (its vector), serialized (a subscription's message with raw=True).
    msg_type : type
        Its type, for a message in another encoding than plain little-endian CDR.
    """
    if data[:2] == _CDR_LE:
        stamp, frame_id, offset = _doubles_after_header(data)
        return StampedXYZ(stamp, frame_id, *struct.unpack_from('<3d', data, offset))
    msg = deserialize_message(data, msg_type)
    if msg_type is PoseStamped:
        xyz = msg.pose.position
    elif msg_type is PointStamped:
        xyz = msg.point
    else:
        xyz = msg.vector
    return StampedXYZ(Stamp(msg.header.stamp.sec, msg.header.stamp.nanosec),
                      msg.header.frame_id, xyz.x, xyz.y, xyz.z)


class TrajectoryArrays(NamedTuple):
    """A trajectory_msgs/JointTrajectory as lists, in the order robot.validate_trajectory takes.

    Per point as the message has them, unchecked: ``robot.validate_trajectory(expected,
    *joint_trajectory_arrays(msg))`` checks them and orders the columns.
    """

    joint_names: list[str]
    times_from_start: list[float]           # (k,) [s]
    positions: list[list[float]]            # (k, n) [rad]
    velocities: list[list[float]] | None    # None: no point has any (the message left them out)
    accelerations: list[list[float]] | None


def joint_trajectory_arrays(msg: Any) -> TrajectoryArrays:
    """Return a JointTrajectory's joint names, times and per-point values as lists."""
    points = msg.points
    velocities = [list(p.velocities) for p in points]
    accelerations = [list(p.accelerations) for p in points]
    return TrajectoryArrays(list(msg.joint_names),
                            [duration_to_seconds(p.time_from_start) for p in points],
                            [list(p.positions) for p in points],
                            velocities if any(velocities) else None,
                            accelerations if any(accelerations) else None)


def diagnostic_values(**values: Any) -> list[KeyValue]:
    """Return keyword arguments as a DiagnosticStatus's key-value pairs (bools as true/false)."""
    out = []
    for key, value in values.items():
        text = ('true' if value else 'false') if isinstance(value, bool) else str(value)
        out.append(KeyValue(key=key, value=text))
    return out


def default_task_file() -> str:
    """Return the installed task file ``share/motion_model/config/juggling_task.yaml``."""
    return os.path.join(get_package_share_directory('motion_model'), 'config',
                        'juggling_task.yaml')
