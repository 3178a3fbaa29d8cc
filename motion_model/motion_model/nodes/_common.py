"""What every node shares: message <-> array conversion, QoS profiles, parameter tables, main loop.

Kept here so each node stays a thin adapter over the ROS-free code.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
import dataclasses
import os
import signal
import socket
import struct
import threading
import time
from typing import Any, NamedTuple, Tuple

from ament_index_python.packages import get_package_share_directory

from diagnostic_msgs.msg import KeyValue
from geometry_msgs.msg import Point, PointStamped, PoseStamped, TwistStamped, Vector3Stamped
import numpy as np
from numpy.typing import ArrayLike
from rcl_interfaces.msg import FloatingPointRange, IntegerRange, ParameterDescriptor
import rclpy
from rclpy.context import Context
from rclpy.executors import Executor, ExternalShutdownException, SingleThreadedExecutor
from rclpy.impl.implementation_singleton import rclpy_implementation as _rclpy
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.qos import qos_profile_sensor_data
from rclpy.serialization import deserialize_message
from rclpy.signals import SignalHandlerOptions
from rclpy.task import Future

__all__ = [
    'LATCHED', 'PHASE_QOS', 'RELIABLE', 'SENSOR', 'STREAM_IN', 'Param', 'Stamp', 'StampedXYZ',
    'TrajectoryArrays', 'chosen', 'declare_parameters', 'default_executor', 'default_task_file',
    'diagnostic_values', 'duration_to_seconds', 'fed', 'feeding', 'joint_trajectory_arrays',
    'point_msg',
    'point_stamped', 'point_to_array', 'pose_stamped', 'pose_to_array', 'run_node',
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


# How long one spin_once may wait for work before run_node checks for shutdown [s].
_SPIN_TIMEOUT_S = 0.5


def default_executor(context: Context | None = None) -> Executor:
    """Return the executor the nodes spin on: rclpy's EventsExecutor where it exists.

    The EventsExecutor dispatches from C++ and costs about a quarter of the
    SingleThreadedExecutor per timer tick, and nothing per message beyond the callback (the
    SingleThreadedExecutor rebuilds its wait set in Python for every one).  But it resumes a
    pending coroutine (a Task that awaits something) without pause, a whole core for as long as
    it waits: a node on it keeps none pending (the trajectory_server's goals: see
    :mod:`motion_model.nodes._server_runs`).  ``MOTION_MODEL_EXECUTOR=single`` picks the
    SingleThreadedExecutor, the tested fallback, as do rclpy releases without
    ``rclpy.experimental.EventsExecutor``; ``events`` (the default) the EventsExecutor.
    """
    choice = os.environ.get('MOTION_MODEL_EXECUTOR', 'events')
    if choice not in ('events', 'single'):
        raise ValueError(f"MOTION_MODEL_EXECUTOR must be 'events' or 'single', got {choice!r}")
    if choice == 'events':
        try:
            from rclpy.experimental import EventsExecutor
        except ImportError:
            pass
        else:
            return EventsExecutor(context=context)
    return SingleThreadedExecutor(context=context)


def _is_shutdown_error(error: BaseException) -> bool:
    """Tell whether `error`, raised by rclpy, is the context shutting down under it."""
    if isinstance(error, (KeyboardInterrupt, ExternalShutdownException)):
        return True
    # The context can still be shut down under a callback that is publishing ("context is
    # invalid", an RCLError) or while the executor takes a message (take_message's "Unable to
    # convert call argument '0'", a RuntimeError): by another thread, or by rclpy's signal
    # handler where something installed it.  Those are the shutdown, not a failure.  The same
    # errors in a running node are real.
    return isinstance(error, (_rclpy.RCLError, RuntimeError)) and not rclpy.ok()


# How long a node's before_exit and what it waits for may take [s]: `ros2 launch` sends SIGTERM
# 5 s after SIGINT, and SIGKILL 5 s after that.
_BEFORE_EXIT_S = 2.0
# How often the wait after before_exit asks the node whether it is done [s], also when no
# callback ran meanwhile (what tells may change without one).
_BEFORE_EXIT_POLL_S = 0.01


def _nothing() -> None:
    """Do nothing: a task that makes spin_once return."""


class _StopSignals:
    """SIGINT and SIGTERM as a flag the main loop reads, the ROS context left valid.

    In place of rclpy's signal handler, which shuts the context down at once: after it nothing
    can be published, so a node could not tell an arm to stop.  CPython runs a Python signal
    handler in the main thread only, once it is back in Python, and spin_once may wait in C for
    its whole timeout; so CPython's C handler also writes the signal to a socket (the wakeup
    fd), and a thread reading it hands the executor an empty task: spin_once returns at once,
    also on an idle node, with either executor (the EventsExecutor has no guard conditions,
    and the SingleThreadedExecutor's own wake() only makes it wait again).
    """

    def __init__(self) -> None:
        self.received: int | None = None
        self._reader, self._writer = socket.socketpair()
        self._writer.setblocking(False)
        self._thread: threading.Thread | None = None
        signal.set_wakeup_fd(self._writer.fileno(), warn_on_full_buffer=False)
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, self._on_signal)

    def _on_signal(self, signum: int, frame: Any) -> None:
        # A second one (a terminal's Ctrl-C and `ros2 launch` each send SIGINT) changes nothing.
        if self.received is None:
            self.received = signum

    def wake(self, spinner: Executor) -> None:
        """Make every signal from now on (and one already received) wake `spinner`."""
        self._thread = threading.Thread(target=self._wake, args=(spinner,), daemon=True,
                                        name='run_node signals')
        self._thread.start()

    def _wake(self, spinner: Executor) -> None:
        while self._reader.recv(1):
            spinner.create_task(_nothing)

    def close(self) -> None:
        """Ignore SIGINT and SIGTERM from now on; end the thread."""
        for sig in (signal.SIGINT, signal.SIGTERM):
            signal.signal(sig, signal.SIG_IGN)
        signal.set_wakeup_fd(-1)
        self._writer.close()        # the thread reads the end of the stream and returns
        if self._thread is not None:
            self._thread.join()
        self._reader.close()


def _before_exit(node: Node, spinner: Executor, signum: int) -> None:
    """Call the node's ``before_exit()``, then spin until what it returns tells it is done.

    And until what the node's callbacks queued meanwhile has run (an action server's result
    response).  At most _BEFORE_EXIT_S in all; a warning says when that was not enough.
    """
    hook = getattr(node, 'before_exit', None)
    if hook is None:
        return
    name = signal.Signals(signum).name
    deadline = time.monotonic() + _BEFORE_EXIT_S
    node.get_logger().info(f'{name}: stopping')
    done = hook()
    # Two empty tasks, the second made once the first has run: every task made before the first
    # has run by then.  rclpy runs tasks in the order they were made (Kilted) or, in Humble and
    # Jazzy, the newest first but a round's tasks before those of the next round.
    markers: list[Future] = []
    while len(markers) < 2 or not markers[-1].done():
        if markers[-1].done() if markers else done():
            markers.append(spinner.create_task(_nothing))
            continue
        left = deadline - time.monotonic()
        if left <= 0.0 or not rclpy.ok():
            node.get_logger().warning(f'{name}: exiting before what was sent was handled '
                                      f'(waited {_BEFORE_EXIT_S:g} s)')
            return
        spinner.spin_once(timeout_sec=min(left, _BEFORE_EXIT_POLL_S))


def run_node(factory: Callable[[], Node], args: list[str] | None = None,
             executor: Callable[[], Executor] = default_executor) -> None:
    """Init rclpy, spin the node `factory()` builds until SIGINT, SIGTERM or shutdown, clean up.

    `executor` builds the executor after ``rclpy.init`` (a MultiThreadedExecutor cannot be
    built before).  SIGINT and SIGTERM end the spinning within a tick, also while the node is
    idle, with the context still valid (not rclpy's signal handler, which shuts it down at
    once): a node with a ``before_exit()`` method gets it called then.  It does what must
    happen before the process exits (the trajectory_server holds the arm) and returns a
    callable that tells when that is done; run_node spins the node until it says so and what
    its callbacks queued meanwhile has run, for at most 2 s, so that the node hears the
    answers to what it sent and its action server's results go out.  A KeyboardInterrupt or
    an ExternalShutdownException ends the node too, as in ros2/demos, and so does an rclpy
    error raised because the context was shut down meanwhile.  A further signal changes
    nothing during ``before_exit``, and SIGINT and SIGTERM are ignored during the clean-up:
    Ctrl-C in a terminal signals the whole process group and ``ros2 launch`` forwards it
    again, so a node gets SIGINT twice, and the second must not interrupt
    ``destroy_node()``.  The process is ending then; run_node leaves them ignored.  Works the
    same on Humble, Jazzy and Kilted.
    """
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    signals = _StopSignals()
    node = None
    try:
        node = factory()
        spinner = executor()
        spinner.add_node(node)
        node.get_logger().info(f'spinning on the {type(spinner).__name__}')
        signals.wake(spinner)
        # Not spinner.spin(): rclpy's EventsExecutor.spin() (Kilted 10.0) never fires a timer;
        # its spin_once() does.
        while rclpy.ok() and signals.received is None:
            spinner.spin_once(timeout_sec=_SPIN_TIMEOUT_S)
        if signals.received is not None and rclpy.ok():
            _before_exit(node, spinner, signals.received)
    except BaseException as error:
        if not _is_shutdown_error(error):
            raise
    finally:
        signals.close()
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
