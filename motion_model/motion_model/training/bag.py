"""
rosbag2 input and output of demonstration recordings, without a ROS installation.

A recording is the hand's pose stream (``geometry_msgs/msg/PoseStamped``, default topic
``tracker/pose_1``) plus the world's events (``motion_model_interfaces/msg/WorldEvent`` on
``events``) and, for a task whose world shows targets, the target's positions
(``geometry_msgs/msg/PointStamped`` on ``target``: one message when a target appears and one
when it moves, stamped when it did).  Both rosbag2 storage formats (``mcap`` and ``sqlite3``)
are read and written with the `rosbags` library; times come from the header stamps, not from
the recorder's receive time.
Every failure (a missing topic, a wrong message type, a corrupt or truncated file) is raised as a
:class:`BagError` that names the bag.

A recording cut off by a crash, a power loss or a full disk (a storage file without its end, a
bag directory without the metadata.yaml a recorder writes on closing) is refused by default; with
``strict=False`` its complete messages are read (:mod:`motion_model.training.salvage`), and the
result says what was lost (:class:`BagDamage`, also issued as a :class:`DamagedBagWarning`).
"""

from __future__ import annotations

import functools
import pathlib
import sqlite3
import struct
import sys
from typing import Any, Dict, Iterable, Iterator, List, NamedTuple, Sequence
from typing import Tuple
import warnings

import apsw
from motion_model.training import salvage
from motion_model.training.bag_chunks import (chunked_messages, pose_fields, Poses, Split,
                                              split_messages)
import numpy as np
from numpy.typing import ArrayLike, NDArray
from rosbags.interfaces import Connection, MessageDefinitionFormat
from rosbags.rosbag2 import CompressionFormat, CompressionMode, Reader, ReaderError
from rosbags.rosbag2 import StoragePlugin, Writer, WriterError
from rosbags.serde import SerdeError
from rosbags.typesys import get_types_from_idl, get_types_from_msg, get_typestore, Stores
from rosbags.typesys import TypesysError
from rosbags.typesys.store import Typestore
from tqdm import tqdm
import yaml

__all__ = [
    'BagError',
    'TopicNotFoundError',
    'MessageTypeError',
    'CorruptBagError',
    'DamagedBagWarning',
    'BagDamage',
    'POSE_TYPE',
    'TARGET_TYPE',
    'WORLD_EVENT_TYPE',
    'WORLD_EVENT_MSG',
    'DEFAULT_POSE_TOPIC',
    'DEFAULT_EVENTS_TOPIC',
    'DEFAULT_TARGET_TOPIC',
    'EventRecord',
    'TargetRecord',
    'BagRecording',
    'typestore',
    'list_topics',
    'write_recording',
    'read_recording',
    'read_recordings',
]

FloatArray = NDArray[np.float64]
PathLike = str | pathlib.Path

POSE_TYPE = 'geometry_msgs/msg/PoseStamped'
TARGET_TYPE = 'geometry_msgs/msg/PointStamped'
WORLD_EVENT_TYPE = 'motion_model_interfaces/msg/WorldEvent'
DEFAULT_POSE_TOPIC = 'tracker/pose_1'
DEFAULT_EVENTS_TOPIC = 'events'
DEFAULT_TARGET_TOPIC = 'target'

#: The fields of ``motion_model_interfaces/msg/WorldEvent.msg`` (a test checks that they match
#: the interfaces package), embedded so that bags are read and written without that package.
WORLD_EVENT_MSG = """\
std_msgs/Header header
string name
geometry_msgs/Point position
geometry_msgs/Vector3 velocity
"""

# Below this many messages a progress bar is only noise.
_PROGRESS_MIN_MESSAGES = 20000

# What rosbags and the storage back ends raise on a damaged file: apsw (rosbags' sqlite3) for a
# broken database, struct/EOF/Unicode errors from the mcap parser on a cut-off record, SerdeError
# for a message whose bytes do not decode.
_DAMAGE_ERRORS = (ReaderError, SerdeError, TypesysError, apsw.Error, sqlite3.Error, struct.error,
                  EOFError, UnicodeDecodeError, KeyError, IndexError, ValueError, OSError)


class BagError(Exception):
    """A bag cannot be read or written; the message names the bag."""


class TopicNotFoundError(BagError):
    """A requested topic is not in the bag; the message lists the topics that are."""


class MessageTypeError(BagError):
    """A topic carries another message type than the one expected."""


class CorruptBagError(BagError):
    """The bag is damaged, truncated, or not a rosbag2 recording at all."""


class DamagedBagWarning(UserWarning):
    """A cut-off bag was read up to its last complete message; the message says what was lost."""


class BagDamage(NamedTuple):
    """What a cut-off bag lost, as far as it can be known.

    Times are log times (when the recorder wrote the message) in seconds since the recording's
    start: ``starting_time`` of ``metadata.yaml``, or the first message read when there is none.

    Attributes
    ----------
    problems : tuple of str
        Where each damaged storage file ends, in words.
    n_read : dict of str to int
        Messages read, per topic read.
    n_recorded : dict of str to int or None
        Messages ``metadata.yaml`` says were recorded on those topics; None when unknown (no
        metadata.yaml, or one written before the messages, counting fewer than were read).
    read_until_s : float or None
        Log time of the last message read [s] (None: nothing read).
    lost_until_s : float or None
        Where the lost stretch ends [s]: the recording's end per ``metadata.yaml``, else the
        last message of the mcap chunk the file ends inside (then a lower bound), else None.
    lost_until_is_end : bool
        ``lost_until_s`` is the recording's end (not a lower bound).
    """

    problems: Tuple[str, ...]
    n_read: Dict[str, int]
    n_recorded: Dict[str, int] | None
    read_until_s: float | None
    lost_until_s: float | None
    lost_until_is_end: bool

    @property
    def n_lost(self) -> int | None:
        """Return the messages of the topics read that were recorded but not read, or None."""
        if self.n_recorded is None:
            return None
        return sum(self.n_recorded[topic] - self.n_read[topic] for topic in self.n_read)

    def describe(self) -> str:
        """Return what was read and what was lost, in one sentence for a warning."""
        if self.n_recorded is None:
            counts = ('read ' + ', '.join(f'{n} messages on {topic}'
                                          for topic, n in self.n_read.items())
                      + '; how many were lost is unknown (no message counts in metadata.yaml)')
        else:
            counts = ('read ' + ' and '.join(f'{n} of {self.n_recorded[topic]} messages on '
                                             f'{topic}' for topic, n in self.n_read.items())
                      + f'; lost {self.n_lost} messages')
        after = ('from the start' if self.read_until_s is None
                 else f'logged after {self.read_until_s:.3f} s')
        if self.lost_until_s is None:
            span = f'{after}, up to an unknown end (no metadata.yaml)'
        elif self.lost_until_is_end:
            span = f"{after} up to the recording's end at {self.lost_until_s:.3f} s"
        else:
            span = (f"{after}, at least up to {self.lost_until_s:.3f} s (the cut chunk's last "
                    "message; the recording's end is unknown without metadata.yaml)")
        if self.n_lost == 0:
            span = 'nothing of the topics read is missing'
        return f"cut off ({'; '.join(self.problems)}): {counts}, {span}"


class EventRecord(NamedTuple):
    """One world event: what happened, when and where.

    Attributes
    ----------
    time : float
        Header stamp [s], on the same time base as :attr:`BagRecording.times`.
    name : str
        Event name, e.g. ``'toss'``, ``'catch'``, ``'drop'``.
    position : ndarray, shape (3,)
        Where the object was [m].
    velocity : ndarray, shape (3,)
        How fast it moved [m/s].
    """

    time: float
    name: str
    position: FloatArray
    velocity: FloatArray


class TargetRecord(NamedTuple):
    """One message of a target topic: where the world's target is from ``time`` on.

    Attributes
    ----------
    time : float
        Header stamp [s], on the same time base as :attr:`BagRecording.times`.
    topic : str
        The topic, as stored in the bag.
    point : ndarray, shape (3,)
        [m].
    """

    time: float
    topic: str
    point: FloatArray


class BagRecording(NamedTuple):
    """The pose stream and the events of one bag, as arrays.

    Attributes
    ----------
    path : pathlib.Path
        The bag that was read.
    times : ndarray, shape (m,)
        Pose header stamps relative to ``epoch_ns`` [s], strictly increasing (computed as the
        ``phase_segmenter`` node does, so offline and live segmentation see the same numbers).
    positions : ndarray, shape (m, 3)
        Hand position ``[x, y, z]`` [m] in ``frame_id``.
    events : tuple of EventRecord
        The world events in stamp order (empty when no events topic was read).
    epoch_ns : int
        The whole second of the first pose's header stamp [ns on the recording's clock].
    frame_id : str
        Frame of the first pose message.
    pose_topic : str
        The topic the poses were read from, as stored in the bag.
    events_topic : str or None
        The topic the events were read from, or None.
    n_duplicates : int
        Pose messages dropped because their stamp repeated an earlier one.
    custom_data : dict of str to str
        The ``custom_data`` of ``metadata.yaml`` (empty when there is none).
    damage : BagDamage or None
        What was lost when the bag was cut off and read with ``strict=False``; None when the
        bag is whole.
    orientations : ndarray, shape (m, 4) or None
        The poses' orientations, quaternions ``[x, y, z, w]`` (same order as ``positions``).
    targets : tuple of TargetRecord
        The messages of the target topics read, in stamp order.
    """

    path: pathlib.Path
    times: FloatArray
    positions: FloatArray
    events: Tuple[EventRecord, ...]
    epoch_ns: int
    frame_id: str
    pose_topic: str
    events_topic: str | None
    n_duplicates: int
    custom_data: Dict[str, str]
    damage: BagDamage | None = None
    orientations: FloatArray | None = None
    targets: Tuple[TargetRecord, ...] = ()


def typestore() -> Typestore:
    """Return a typestore with the ROS 2 Kilted types and ``WorldEvent``.

    Returns
    -------
    rosbags.typesys.store.Typestore
        A new store; registering more types in it does not affect other callers.
    """
    store = get_typestore(Stores.ROS2_KILTED)
    store.register(get_types_from_msg(WORLD_EVENT_MSG, WORLD_EVENT_TYPE))
    return store


def _normalized(topic: str) -> str:
    """Return ``topic`` fully qualified (leading slash), as ``ros2 bag record`` stores it."""
    return topic if topic.startswith('/') else '/' + topic


def _stamp_ns(time_s: float) -> int:
    """Return a time [s] as integer nanoseconds (rounded half to even)."""
    return int(round(float(time_s) * 1e9))


def _point3(value: ArrayLike, what: str) -> FloatArray:
    """Return an event's point as (3,): ``[x, z]`` (the juggling plane) becomes ``[x, 0, z]``."""
    array = np.asarray(value, dtype=float).reshape(-1)
    if array.shape == (2,):
        array = np.array([array[0], 0.0, array[1]])
    if array.shape != (3,) or not np.all(np.isfinite(array)):
        raise BagError(f'{what}: expected 2 ([x, z]) or 3 finite numbers, got {array.tolist()}')
    return array


def _open_reader(path: pathlib.Path) -> Reader:
    """Open a rosbag2 directory, ``.mcap`` or ``.db3`` file, raising a BagError naming it."""
    if not path.exists():
        raise BagError(f'{path}: no such bag (expected a rosbag2 directory with metadata.yaml, '
                       'or an .mcap or .db3 file)')
    if path.is_dir() and not (path / 'metadata.yaml').exists():
        raise CorruptBagError(f'{path}: not a rosbag2 directory (no metadata.yaml)')
    try:
        reader = Reader(path)
        reader.open()
    except _DAMAGE_ERRORS as err:
        raise CorruptBagError(f'{path}: cannot open the bag ({type(err).__name__}: {err}); it is '
                              'corrupt, truncated or not a rosbag2 recording') from None
    return reader


def list_topics(path: PathLike) -> Dict[str, str]:
    """List the topics of a bag with their message types.

    Parameters
    ----------
    path : str or pathlib.Path
        A rosbag2 directory, or a single ``.mcap`` / ``.db3`` file.

    Returns
    -------
    dict of str to str
        Topic name (as stored, usually with a leading slash) -> message type.

    Raises
    ------
    BagError
        The bag does not exist or cannot be opened.
    """
    bag = pathlib.Path(path)
    reader = _open_reader(bag)
    try:
        return {conn.topic: conn.msgtype for conn in reader.connections}
    finally:
        reader.close()


def _describe_topics(connections: Iterable[Connection]) -> str:
    """Return 'name (type), ...' for an error message."""
    items = sorted({(conn.topic, conn.msgtype) for conn in connections})
    if not items:
        return 'the bag has no topics'
    return 'topics in the bag: ' + ', '.join(f'{topic} ({msgtype})' for topic, msgtype in items)


def _find_connections(path: pathlib.Path, connections: Sequence[Connection], topic: str,
                      msgtype: str) -> List[Connection]:
    """Return the connections of ``topic`` (exact, fully qualified, or a unique namespace suffix).

    Raises
    ------
    TopicNotFoundError
        No topic matches (the message lists the topics that are there) or several do.
    MessageTypeError
        The topic exists with another message type.
    """
    wanted = _normalized(topic)
    matches = [conn for conn in connections if _normalized(conn.topic) == wanted]
    if not matches and not topic.startswith('/'):
        # A relative name also matches the same topic under a namespace, as a remap would.
        matches = [conn for conn in connections if conn.topic.endswith(wanted)]
        if len({conn.topic for conn in matches}) > 1:
            names = ', '.join(sorted({conn.topic for conn in matches}))
            raise TopicNotFoundError(f"{path}: topic '{topic}' is ambiguous, it matches {names}; "
                                     'give the full name')
    if not matches:
        raise TopicNotFoundError(f"{path}: no topic '{topic}' ({msgtype}); "
                                 f'{_describe_topics(connections)}')
    wrong = sorted({conn.msgtype for conn in matches if conn.msgtype != msgtype})
    if wrong:
        raise MessageTypeError(f"{path}: topic '{matches[0].topic}' has type "
                               f"{', '.join(wrong)}, expected {msgtype}")
    return matches


# The types a PoseStamped is made of: where a bag defines them as ROS 2 does, its messages
# have the layout bag_chunks.pose_fields reads.
_POSE_PARTS = (POSE_TYPE, 'std_msgs/msg/Header', 'builtin_interfaces/msg/Time',
               'geometry_msgs/msg/Pose', 'geometry_msgs/msg/Point', 'geometry_msgs/msg/Quaternion')
Definitions = Tuple[Tuple[str, MessageDefinitionFormat, str], ...]


def _store_for(connections: Sequence[Connection]) -> Tuple[Typestore, bool]:
    """Return the typestore to decode ``connections``, and whether its PoseStamped is ROS 2's.

    The bag's own definitions win where it has them: a bag recorded by ROS 2 carries the
    definitions it was written with (an older WorldEvent would otherwise decode to garbage).
    """
    return _store_of(tuple((conn.msgtype, conn.msgdef.format, conn.msgdef.data)
                           for conn in connections))


@functools.lru_cache(maxsize=16)
def _store_of(definitions: Definitions) -> Tuple[Typestore, bool]:
    """:func:`_store_for` for the definitions' text (parsed once: bags of a kind repeat them)."""
    store = typestore()
    standard = {name: store.fielddefs.get(name) for name in _POSE_PARTS}
    types: Dict[str, Any] = {}
    for msgtype, form, text in definitions:
        if form == MessageDefinitionFormat.MSG and text:
            types.update(get_types_from_msg(text, msgtype))
        elif form == MessageDefinitionFormat.IDL and text:
            separator = '=' * 80 + '\n'
            for chunk in text.split(separator):
                if chunk.startswith('IDL: '):
                    chunk = chunk.split('\n', 1)[1]
                if chunk.strip():
                    types.update(get_types_from_idl(chunk))
    try:
        store.register(types)
    except TypesysError:
        # The bag's definitions differ from ours: decode with the bag's, completed by ours.
        base = store.fielddefs
        store = get_typestore(Stores.EMPTY)
        store.register(types)
        store.register({name: fields for name, fields in base.items()
                        if name not in store.fielddefs})
    return store, all(store.fielddefs.get(name) == standard[name] for name in _POSE_PARTS)


def _stamp_of(msg: Any) -> int:
    """Return a message's header stamp [ns]."""
    return int(msg.header.stamp.sec) * 1_000_000_000 + int(msg.header.stamp.nanosec)


class _Messages(NamedTuple):
    """The decoded messages of the topics read, before they become arrays."""

    pose_conns: List[Connection]
    event_conns: List[Connection]     # the events' and the targets' connections
    stamps: NDArray[np.int64]         # (k,) [ns], in reading order
    xyz: FloatArray                   # (k, 3)
    quaternions: FloatArray           # (k, 4)
    events_raw: List[Tuple[int, str, FloatArray, FloatArray]]
    targets_raw: List[Tuple[int, str, FloatArray]]
    frame_id: str | None
    custom: Dict[str, str]
    damage: BagDamage | None


def _select(bag: pathlib.Path, connections: Sequence[Connection], pose_topic: str,
            events_topic: str | None, events_required: bool,
            target_topics: Sequence[str] = ()) -> Tuple[List[Connection], List[Connection]]:
    """Return the pose connections, and those of the events and the targets.

    A missing target topic is an error (see :func:`_find_connections`).
    """
    pose_conns = _find_connections(bag, connections, pose_topic, POSE_TYPE)
    event_conns: List[Connection] = []
    if events_topic is not None:
        try:
            event_conns = _find_connections(bag, connections, events_topic, WORLD_EVENT_TYPE)
        except TopicNotFoundError:
            if events_required:
                raise
    for topic in target_topics:
        event_conns += _find_connections(bag, connections, topic, TARGET_TYPE)
    return pose_conns, event_conns


_Decoded = Tuple[NDArray[np.int64], FloatArray, FloatArray,
                 List[Tuple[int, str, FloatArray, FloatArray]], List[Tuple[int, str, FloatArray]],
                 str | None]


def _decode(bag: pathlib.Path, pose_conns: List[Connection], event_conns: List[Connection],
            split: Split) -> _Decoded:
    """Decode pose, event and target messages.

    Returns stamps [ns], positions, orientations, events, targets and the first frame_id.
    """
    store, standard = _store_for(pose_conns + event_conns)
    stamps, values, frame_id = _decode_poses(store, split.poses, standard)
    events_raw: List[Tuple[int, str, FloatArray, FloatArray]] = []
    targets_raw: List[Tuple[int, str, FloatArray]] = []
    for conn, raw in split.others:
        msg = store.deserialize_cdr(raw, conn.msgtype)
        if conn.msgtype == TARGET_TYPE:
            point = msg.point  # type: ignore[attr-defined]
            targets_raw.append((_stamp_of(msg), conn.topic,
                                np.array([point.x, point.y, point.z])))
        else:
            events_raw.append((
                _stamp_of(msg), str(msg.name),  # type: ignore[attr-defined]
                np.array([msg.position.x, msg.position.y,  # type: ignore[attr-defined]
                          msg.position.z]),  # type: ignore[attr-defined]
                np.array([msg.velocity.x, msg.velocity.y,  # type: ignore[attr-defined]
                          msg.velocity.z])))  # type: ignore[attr-defined]
    return stamps, values[:, :3], values[:, 3:], events_raw, targets_raw, frame_id


def _bar_over(bar: Any, items: Iterable[Any]) -> Iterator[Any]:
    """Yield ``items``, counting them on ``bar``."""
    for item in items:
        bar.update(1)
        yield item


def _progress(bag: pathlib.Path, total: int, progress: bool | None) -> Any:
    """Return a tqdm progress bar on stderr (disabled unless asked, or a terminal and long)."""
    show = (sys.stderr.isatty() and total >= _PROGRESS_MIN_MESSAGES
            if progress is None else progress)
    return tqdm(total=total, desc=bag.name, unit='msg', file=sys.stderr, disable=not show,
                leave=False)


def _decode_poses(store: Typestore, raws: NDArray[np.uint8] | List[bytes],
                  standard: bool) -> Poses:
    """Return the stamps [ns], the positions and orientations (k, 7) and the first frame_id.

    All at once (:func:`.bag_chunks.pose_fields`) when the bag defines PoseStamped as ROS 2 does
    (``standard``) and the messages share a layout, else message by message with rosbags,
    which raises a ``SerdeError`` on a malformed one.
    """
    fields = pose_fields(raws) if standard else None
    if fields is not None:
        return fields
    if isinstance(raws, np.ndarray):
        raws = [bytes(row) for row in raws]
    stamps = np.zeros(len(raws), dtype=np.int64)
    values = np.zeros((len(raws), 7))
    frame_id: str | None = None
    for i, raw in enumerate(raws):
        msg = store.deserialize_cdr(raw, POSE_TYPE)
        point = msg.pose.position  # type: ignore[attr-defined]
        turn = msg.pose.orientation  # type: ignore[attr-defined]
        stamps[i] = _stamp_of(msg)
        values[i] = (point.x, point.y, point.z, turn.x, turn.y, turn.z, turn.w)
        if frame_id is None:
            frame_id = str(msg.header.frame_id)  # type: ignore[attr-defined]
    return stamps, values, frame_id


def _read_whole(bag: pathlib.Path, pose_topic: str, events_topic: str | None,
                events_required: bool, progress: bool | None,
                target_topics: Sequence[str] = ()) -> _Messages:
    """Read a bag with rosbags' seeking reader (which refuses a cut-off file)."""
    reader = _open_reader(bag)
    try:
        connections = list(reader.connections)
        custom = getattr(getattr(reader.storage, 'metadata', None), 'custom', None) or {}
        pose_conns, event_conns = _select(bag, connections, pose_topic, events_topic,
                                          events_required, target_topics)
        wanted = pose_conns + event_conns
        pose_ids = {conn.id for conn in pose_conns}
        with _progress(bag, sum(conn.msgcount for conn in wanted), progress) as bar:
            split = chunked_messages(reader, wanted, pose_ids, bar)
            if split is None:
                bar.reset()
                messages = ((conn, raw) for conn, _, raw in reader.messages(connections=wanted))
                split = split_messages(_bar_over(bar, messages), pose_ids)
        decoded = _decode(bag, pose_conns, event_conns, split)
    except BagError:
        raise
    except _DAMAGE_ERRORS as err:
        raise CorruptBagError(f'{bag}: cannot read the messages ({type(err).__name__}: {err}); '
                              'the bag is corrupt or truncated') from None
    finally:
        reader.close()
    return _Messages(pose_conns, event_conns, *decoded,
                     {str(k): str(v) for k, v in dict(custom).items()}, None)


def _unclosed_files(bag: pathlib.Path) -> List[pathlib.Path]:
    """Return the storage files of a bag directory without metadata.yaml, in name order.

    ``ros2 bag record`` writes metadata.yaml when it closes the bag: a recorder that crashed
    leaves the storage files alone.
    """
    if not bag.is_dir() or (bag / 'metadata.yaml').exists():
        return []
    return sorted(file for file in bag.iterdir() if file.suffix in ('.mcap', '.db3'))


def _bag_files(bag: pathlib.Path) -> Tuple[List[pathlib.Path], Dict[str, Any]]:
    """Return a bag's storage files and its ``metadata.yaml`` information ({} without one).

    Raises
    ------
    CorruptBagError
        metadata.yaml does not parse, names no file, or a compressed bag (whole-file
        compression cannot be read front to back).
    """
    if not bag.is_dir():
        return [bag], {}
    unclosed = _unclosed_files(bag)
    if unclosed:
        return unclosed, {}
    try:
        info = yaml.safe_load((bag / 'metadata.yaml').read_text(encoding='utf-8'))
        info = info['rosbag2_bagfile_information']
        names = info.get('relative_file_paths') or [f['path'] for f in info['files']]
    except (OSError, yaml.YAMLError, KeyError, TypeError, UnicodeDecodeError) as err:
        raise CorruptBagError(f'{bag}: metadata.yaml cannot be read ({type(err).__name__}: '
                              f'{err})') from None
    if info.get('compression_mode') == 'FILE':
        raise CorruptBagError(f'{bag}: a file-compressed bag cannot be read past damage')
    return [bag / str(name) for name in names], info


def _topic_filter(*topics: str | None) -> salvage.TopicFilter:
    """Return a predicate for the topics :func:`_find_connections` could match."""
    wanted = [(_normalized(t), not t.startswith('/')) for t in topics if t is not None]
    return lambda topic: any(_normalized(topic) == name or (relative and topic.endswith(name))
                             for name, relative in wanted)


def _recorded_counts(info: Dict[str, Any], topics: Sequence[str],
                     n_read: Dict[str, int]) -> Dict[str, int] | None:
    """Return metadata.yaml's message count of every topic read, or None when it has none."""
    try:
        counts = {str(item['topic_metadata']['name']): int(item['message_count'])
                  for item in info['topics_with_message_count']}
    except (KeyError, TypeError, ValueError):
        return None
    if not all(topic in counts and counts[topic] >= n_read[topic] for topic in topics):
        return None  # written before the messages (a recorder that did not close): no count
    return {topic: counts[topic] for topic in topics}


def _read_salvaged(bag: pathlib.Path, pose_topic: str, events_topic: str | None,
                   events_required: bool, progress: bool | None,
                   target_topics: Sequence[str] = ()) -> _Messages | None:
    """Read the complete messages of a cut-off bag; None when it is not cut off.

    Raises
    ------
    CorruptBagError
        A storage file is damaged otherwise than cut off, or nothing complete is left of it.
    """
    files, info = _bag_files(bag)
    keep = _topic_filter(pose_topic, events_topic, *target_topics)
    parts = []
    for file in files:
        try:
            parts.append(salvage.salvage_file(file, keep))
        except (salvage.SalvageError, OSError) as err:
            raise CorruptBagError(f'{bag}: {file.name}: {err}') from None
    unclosed = ('no metadata.yaml: the recorder did not close the bag',) if (
        _unclosed_files(bag)) else ()
    if not unclosed and not any(part.truncated for part in parts):
        return None
    problems = unclosed + tuple(f'{file.name}: {part.problem}'
                                for file, part in zip(files, parts) if part.truncated)
    # Connection ids are per file: make them unique across the files of a split bag.
    connections: List[Connection] = []
    messages: List[Tuple[Connection, int, bytes]] = []
    for part in parts:
        by_id = {}
        for conn in part.connections:
            by_id[conn.id] = conn._replace(id=len(connections))
            connections.append(by_id[conn.id])
        messages += [(by_id[cid], stamp, raw) for cid, stamp, raw in part.messages
                     if cid in by_id]
    try:
        pose_conns, event_conns = _select(bag, connections, pose_topic, events_topic,
                                          events_required, target_topics)
    except TopicNotFoundError:
        if messages:
            raise
        raise CorruptBagError(f'{bag}: cut off before its first complete message '
                              f"({'; '.join(problems)}): there is nothing to read") from None
    wanted_ids = {conn.id for conn in pose_conns + event_conns}
    kept = [(conn, stamp, raw) for conn, stamp, raw in messages if conn.id in wanted_ids]
    try:
        with _progress(bag, len(kept), progress) as bar:
            split = split_messages(_bar_over(bar, ((c, raw) for c, _, raw in kept)),
                                   {conn.id for conn in pose_conns})
        decoded = _decode(bag, pose_conns, event_conns, split)
    except _DAMAGE_ERRORS as err:
        raise CorruptBagError(f'{bag}: cut off ({"; ".join(problems)}), and a message before '
                              f'the cut does not decode ({type(err).__name__}: {err})') from None
    if not len(decoded[0]):
        raise CorruptBagError(f'{bag}: cut off before its first complete message on '
                              f"'{pose_conns[0].topic}' ({'; '.join(problems)}): there is "
                              'nothing to read')
    topics = sorted({conn.topic for conn in pose_conns + event_conns},
                    key=lambda t: t != pose_conns[0].topic)
    n_read = {topic: sum(1 for conn, _, _ in kept if conn.topic == topic) for topic in topics}
    start = info.get('starting_time', {}).get('nanoseconds_since_epoch') if info else None
    duration = info.get('duration', {}).get('nanoseconds') if info else None
    log_times = [stamp for _, stamp, _ in kept]
    origin = int(start) if start is not None else min(log_times)
    cut_ends = [part.cut_chunk_end_ns for part in parts if part.cut_chunk_end_ns is not None]
    if start is not None and duration is not None:
        lost_until: float | None = int(duration) * 1e-9
        is_end = True
    else:
        lost_until = (max(cut_ends) - origin) * 1e-9 if cut_ends else None
        is_end = False
    damage = BagDamage(problems=problems, n_read=n_read,
                       n_recorded=_recorded_counts(info, topics, n_read) if info else None,
                       read_until_s=(max(log_times) - origin) * 1e-9,
                       lost_until_s=lost_until, lost_until_is_end=is_end)
    custom = info.get('custom_data') or {} if info else {}
    return _Messages(pose_conns, event_conns, *decoded,
                     {str(k): str(v) for k, v in dict(custom).items()}, damage)


def read_recording(path: PathLike, *, pose_topic: str = DEFAULT_POSE_TOPIC,
                   events_topic: str | None = DEFAULT_EVENTS_TOPIC,
                   events_required: bool = False,
                   progress: bool | None = None, strict: bool = True,
                   target_topics: Sequence[str] = ()) -> BagRecording:
    """Read the pose stream and the world events of one bag into arrays.

    Parameters
    ----------
    path : str or pathlib.Path
        A rosbag2 directory (mcap or sqlite3 storage), or a single ``.mcap`` / ``.db3`` file.
    pose_topic : str
        Topic of ``geometry_msgs/msg/PoseStamped`` messages.  A relative name matches the fully
        qualified one (``tracker/pose_1`` matches ``/tracker/pose_1``) and a unique namespaced
        one (``/rig/tracker/pose_1``).
    events_topic : str or None
        Topic of ``motion_model_interfaces/msg/WorldEvent`` messages; None reads no events.
    events_required : bool
        Raise when ``events_topic`` is not in the bag (a task whose phases end on world events
        cannot be segmented without it); otherwise a missing events topic gives no events.
    progress : bool or None
        Show a tqdm progress bar on stderr; None shows it only when stderr is a terminal and
        the bag is long.
    strict : bool
        Refuse a cut-off bag (default; the error says what would be lost): a storage file
        without its end, or a directory of storage files without metadata.yaml (a recorder
        that did not close the bag).  False reads its complete messages, sets
        :attr:`BagRecording.damage` and issues a :class:`DamagedBagWarning` saying what was
        lost.
    target_topics : sequence of str
        Topics of ``geometry_msgs/msg/PointStamped`` target messages to read (matched as
        ``pose_topic``); each must be in the bag.

    Returns
    -------
    BagRecording
        Times from the header stamps (sorted; repeated stamps dropped), positions (m, 3), events.

    Raises
    ------
    TopicNotFoundError
        A required topic is missing; the message lists the topics in the bag.
    MessageTypeError
        A topic has another message type than expected.
    CorruptBagError
        The bag is damaged, cut off (``strict``; without it: cut off before its first
        complete pose message), or a message does not decode.
    BagError
        The bag does not exist, or has no pose message.
    """
    bag = pathlib.Path(path)
    files = (sorted(bag.glob('*.db3')) if bag.is_dir() else [bag]) if bag.exists() else []
    if _unclosed_files(bag) or any(file.suffix == '.db3' and salvage.is_short_sqlite3(file)
                                   for file in files):
        # A bag its recorder did not close; rosbags may read a torn database without
        # noticing that its end is missing.
        read = _read_salvaged(bag, pose_topic, events_topic, events_required, progress,
                              target_topics)
    else:
        try:
            read = _read_whole(bag, pose_topic, events_topic, events_required, progress,
                               target_topics)
        except CorruptBagError:
            if bag.is_dir() and not (bag / 'metadata.yaml').exists():
                raise
            # Cut off, or damaged otherwise: the salvage says which (None: neither).
            read = _read_salvaged(bag, pose_topic, events_topic, events_required, progress,
                                  target_topics)
            if read is None:
                raise
    if read is None:
        raise CorruptBagError(f'{bag}: a storage file is shorter than its header says, yet '
                              'reads to its end')
    if read.damage is not None:
        if strict:
            raise CorruptBagError(f'{bag}: {read.damage.describe()}; refused (strict): read '
                                  'it with strict=False (`motion-model train` without --strict) '
                                  'to use its complete messages')
        warnings.warn(f'{bag}: {read.damage.describe()}', DamagedBagWarning, stacklevel=2)
    return _arrays(bag, read)


def _arrays(bag: pathlib.Path, read: _Messages) -> BagRecording:
    """Return the messages read as a BagRecording (sorted, deduplicated, whole-second base)."""
    if not len(read.stamps):
        raise BagError(f"{bag}: topic '{read.pose_conns[0].topic}' has no messages")
    stamp_array = read.stamps
    # Receive order is not stamp order when a driver batches; repeated stamps carry no new time.
    order = np.argsort(stamp_array, kind='stable')
    stamp_array = stamp_array[order]
    positions = read.xyz[order]
    orientations = read.quaternions[order]
    keep = np.concatenate(([True], np.diff(stamp_array) > 0))
    # Relative to a whole second, in integer nanoseconds: float64 seconds since 1970 would keep
    # only 0.2 us.
    epoch = int(stamp_array[0]) // 1_000_000_000 * 1_000_000_000
    times = np.asarray((stamp_array[keep] - epoch) * 1e-9, dtype=np.float64)
    events = tuple(
        EventRecord((stamp - epoch) * 1e-9, name, position, velocity)
        for stamp, name, position, velocity in sorted(read.events_raw, key=lambda item: item[0]))
    targets = tuple(TargetRecord((stamp - epoch) * 1e-9, topic, point)
                    for stamp, topic, point in sorted(read.targets_raw, key=lambda item: item[0]))
    event_conns = [conn for conn in read.event_conns if conn.msgtype == WORLD_EVENT_TYPE]
    return BagRecording(
        path=bag, times=times, positions=positions[keep], events=events, epoch_ns=epoch,
        frame_id=read.frame_id or '', pose_topic=read.pose_conns[0].topic,
        events_topic=event_conns[0].topic if event_conns else None,
        n_duplicates=int(np.count_nonzero(~keep)), custom_data=read.custom,
        damage=read.damage, orientations=orientations[keep], targets=targets)


def read_recordings(paths: Sequence[PathLike], **options: Any) -> List[BagRecording]:
    """Read several bags with :func:`read_recording` (same options), in the given order.

    Parameters
    ----------
    paths : sequence of str or pathlib.Path
        The bags.
    **options
        Keyword arguments of :func:`read_recording`.

    Returns
    -------
    list of BagRecording
        One per bag.
    """
    if not paths:
        raise BagError('no bag given: expected at least one rosbag2 directory or file')
    return [read_recording(path, **options) for path in paths]


_STORAGE = {'mcap': StoragePlugin.MCAP, 'sqlite3': StoragePlugin.SQLITE3}


def write_recording(path: PathLike, times: ArrayLike, positions: ArrayLike,
                    events: Iterable[Sequence[Any]] = (), *, storage: str = 'mcap',
                    pose_topic: str = DEFAULT_POSE_TOPIC,
                    events_topic: str = DEFAULT_EVENTS_TOPIC, frame_id: str = 'world',
                    compress: bool = False,
                    custom_data: Dict[str, str] | None = None,
                    orientations: ArrayLike | None = None,
                    targets: Iterable[Sequence[Any]] = (),
                    target_topic: str = DEFAULT_TARGET_TOPIC) -> pathlib.Path:
    """Write a demonstration recording as a rosbag2 directory.

    Parameters
    ----------
    path : str or pathlib.Path
        The bag directory to create; it must not exist.
    times : array_like, shape (m,)
        Sample times [s] (>= 0), written as header stamps and log times, rounded to 1 ns.
    positions : array_like, shape (m, 3)
        Hand positions ``[x, y, z]`` [m].
    events : iterable of (time, name, position, velocity)
        World events; ``position`` and ``velocity`` have 3 components, or 2 (``[x, z]`` of
        the juggling plane, y = 0).
    storage : {'mcap', 'sqlite3'}
        rosbag2 storage plugin.
    pose_topic, events_topic : str
        Topic names; written fully qualified (with a leading slash) as ``ros2 bag record`` does.
    frame_id : str
        ``header.frame_id`` of every message.
    compress : bool
        zstd chunk compression (mcap only; ``ros2 bag`` reads it natively).
    custom_data : dict of str to str, optional
        Written to ``custom_data`` of ``metadata.yaml`` (e.g. how the bag was made).
    orientations : array_like, shape (m, 4), optional
        Hand orientations, unit quaternions ``[x, y, z, w]``; default the identity.
    targets : iterable of (time, point)
        The world's target messages: time [s] and point ``[x, y, z]`` [m], written as
        ``geometry_msgs/msg/PointStamped`` on ``target_topic`` (a topic only when there are
        some).
    target_topic : str
        Its name.

    Returns
    -------
    pathlib.Path
        The bag directory.

    Raises
    ------
    BagError
        Bad shapes or values, an unknown storage, or the bag exists already.
    """
    bag = pathlib.Path(path)
    if storage not in _STORAGE:
        raise BagError(f"{bag}: unknown storage '{storage}', expected one of {sorted(_STORAGE)}")
    if compress and storage != 'mcap':
        raise BagError(f'{bag}: compression is only supported for mcap storage')
    time_array = np.asarray(times, dtype=float)
    position_array = np.asarray(positions, dtype=float)
    if time_array.ndim != 1 or position_array.shape != (time_array.size, 3):
        raise BagError(f'{bag}: expected times (m,) and positions (m, 3), got '
                       f'{time_array.shape} and {position_array.shape}')
    if not (np.all(np.isfinite(time_array)) and np.all(np.isfinite(position_array))):
        raise BagError(f'{bag}: times and positions must be finite')
    if time_array.size and time_array.min() < 0.0:
        raise BagError(f'{bag}: times must be >= 0 (they become header stamps), '
                       f'got {time_array.min()}')
    if orientations is None:
        quaternions = np.tile([0.0, 0.0, 0.0, 1.0], (time_array.size, 1))
    else:
        quaternions = np.asarray(orientations, dtype=float)
        if quaternions.shape != (time_array.size, 4) or not np.all(np.isfinite(quaternions)):
            raise BagError(f'{bag}: expected finite orientations ({time_array.size}, 4), got '
                           f'shape {quaternions.shape}')
        norms = np.linalg.norm(quaternions, axis=1)
        if quaternions.size and np.max(np.abs(norms - 1.0)) > 1e-6:
            raise BagError(f'{bag}: orientations must be unit quaternions [x, y, z, w]; norms '
                           f'range {norms.min():.6f}..{norms.max():.6f}')
    target_list = [(_stamp_ns(item[0]), _point3(item[1], f'{bag}: target {index}'))
                   for index, item in enumerate(targets)]
    if any(stamp < 0 for stamp, _ in target_list):
        raise BagError(f'{bag}: target times must be >= 0 (they become header stamps)')
    event_list = [(_stamp_ns(item[0]), str(item[1]),
                   _point3(item[2], f'{bag}: event {index} position'),
                   _point3(item[3], f'{bag}: event {index} velocity'))
                  for index, item in enumerate(events)]
    store = typestore()
    types = store.types
    header_t, time_t = types['std_msgs/msg/Header'], types['builtin_interfaces/msg/Time']
    point_t, vector_t = types['geometry_msgs/msg/Point'], types['geometry_msgs/msg/Vector3']
    pose_t, quat_t = types['geometry_msgs/msg/Pose'], types['geometry_msgs/msg/Quaternion']
    pose_stamped_t, event_t = types[POSE_TYPE], types[WORLD_EVENT_TYPE]
    point_stamped_t = types[TARGET_TYPE]

    def header(stamp: int) -> Any:
        return header_t(stamp=time_t(sec=stamp // 1_000_000_000, nanosec=stamp % 1_000_000_000),
                        frame_id=frame_id)

    # Merge both streams in stamp order, as a recorder would have received them.
    records: List[Tuple[int, int, Any]] = [
        (_stamp_ns(t), 0, pose_stamped_t(header=header(_stamp_ns(t)), pose=pose_t(
            position=point_t(x=p[0], y=p[1], z=p[2]),
            orientation=quat_t(x=q[0], y=q[1], z=q[2], w=q[3]))))
        for t, p, q in zip(time_array.tolist(), position_array.tolist(), quaternions.tolist())]
    records += [(stamp, 1, event_t(header=header(stamp), name=name,
                                   position=point_t(x=pos[0], y=pos[1], z=pos[2]),
                                   velocity=vector_t(x=vel[0], y=vel[1], z=vel[2])))
                for stamp, name, pos, vel in event_list]
    records += [(stamp, 2, point_stamped_t(header=header(stamp),
                                           point=point_t(x=pos[0], y=pos[1], z=pos[2])))
                for stamp, pos in target_list]
    records.sort(key=lambda item: (item[0], item[1]))
    try:
        writer = Writer(bag, version=Writer.VERSION_LATEST, storage_plugin=_STORAGE[storage])
        if compress:
            writer.set_compression(CompressionMode.STORAGE, CompressionFormat.ZSTD)
        for key, value in (custom_data or {}).items():
            writer.set_custom_data(str(key), str(value))
        writer.open()
    except WriterError as err:
        raise BagError(f'{bag}: cannot create the bag ({err})') from None
    try:
        pose_conn = writer.add_connection(_normalized(pose_topic), POSE_TYPE, typestore=store)
        event_conn = writer.add_connection(_normalized(events_topic), WORLD_EVENT_TYPE,
                                           typestore=store)
        conns = [(pose_conn, POSE_TYPE), (event_conn, WORLD_EVENT_TYPE)]
        if target_list:
            conns.append((writer.add_connection(_normalized(target_topic), TARGET_TYPE,
                                                typestore=store), TARGET_TYPE))
        for stamp, kind, msg in records:
            conn, typename = conns[kind]
            writer.write(conn, stamp, store.serialize_cdr(msg, typename))
        writer.close()
    except BaseException:
        writer.abort()
        raise
    return bag
