"""A bag's pose messages read fast: mcap chunks parsed with numpy, PoseStamped from its bytes.

What :func:`motion_model.training.bag.read_recording` reads the bundled and recorded bags
with: the chunks of an indexed mcap file parsed run by run of like records
(:func:`chunked_messages`), and the fields of PoseStamped messages of one layout read from
their CDR bytes at once (:func:`pose_fields`). Each returns None where it does not know the
layout, and :mod:`.bag` then reads with rosbags' reader and deserialiser as before, so that
the same messages come out, in the same order, and a damaged file raises rosbags' own error.
"""

from __future__ import annotations

import struct
from typing import Any, Dict, Iterable, List, NamedTuple, Sequence, Set, Tuple

import numpy as np
from numpy.typing import NDArray
from rosbags.interfaces import Connection
from rosbags.rosbag2 import Reader, storage_mcap

__all__ = ['Poses', 'Split', 'chunked_messages', 'pose_fields', 'split_messages']

FloatArray = NDArray[np.float64]

#: Pose messages decoded: the stamps (k,) [ns], positions and orientations (k, 7) (x y z, then
#: the quaternion's x y z w), the first message's frame_id.
Poses = Tuple[NDArray[np.int64], FloatArray, str | None]


def pose_fields(raws: NDArray[np.uint8] | List[bytes]) -> Poses | None:
    """Read the fields of little-endian CDR ``PoseStamped`` messages of one layout with numpy.

    The layout: a 4-byte encapsulation header (0, 1: little-endian CDR), the stamp (int32 sec,
    uint32 nanosec), the frame_id (uint32 length with its NUL, the bytes, the NUL), padding to
    8 bytes (counted after the header), seven float64 (position x y z, orientation x y z w),
    at most 3 bytes of padding. ``raws`` is the messages' bytes, or their rows when they have
    one size. Returns None unless every message is exactly that with the same valid frame_id,
    so that anything rosbags would refuse, or read otherwise, is left to it.
    """
    if not len(raws):
        return np.zeros(0, dtype=np.int64), np.zeros((0, 7)), None
    if isinstance(raws, np.ndarray):
        data = raws
    else:
        if any(len(raw) != len(raws[0]) for raw in raws):
            return None
        data = np.frombuffer(b''.join(raws), dtype=np.uint8).reshape(len(raws), -1)
    size = data.shape[1]
    if size < 16:
        return None
    length = int.from_bytes(data[0, 12:16].tobytes(), 'little')
    offset = 4 + (12 + length + 7) // 8 * 8     # position.x
    if length < 1 or not offset + 56 <= size <= offset + 59:
        return None
    header = data[:, :16].copy()
    name = data[:, 16:16 + length]
    if not (np.all(header[:, :2] == (0, 1)) and np.all(header[:, 12:16].view('<u4') == length)
            and name[0, -1] == 0 and np.all(name == name[0])):
        return None
    try:
        frame_id = bytes(name[0, :-1]).decode()
    except UnicodeDecodeError:
        return None
    stamps = (header[:, 4:8].view('<i4')[:, 0].astype(np.int64) * 1_000_000_000
              + header[:, 8:12].view('<u4')[:, 0].astype(np.int64))
    values = data[:, offset:offset + 56].copy().view('<f8').astype(float)
    return stamps, values, frame_id


_RECORD_HEADER = struct.Struct('<BQ')      # mcap: opcode, length
_MESSAGE_OPCODE = 0x05
# A message record: channel (uint16), sequence (uint32), log and publish time (uint64), data.
_MESSAGE_HEADER = 22


class Split(NamedTuple):
    """The messages read, in reading order: the poses' bytes apart from the others'."""

    poses: NDArray[np.uint8] | List[bytes]     # (k, size) when all have one size
    others: List[Tuple[Connection, bytes]]


def split_messages(messages: Iterable[Tuple[Connection, bytes]],
                   pose_ids: Set[int]) -> Split:
    """Return ``messages`` (connection, bytes) as a :class:`Split`."""
    poses: List[bytes] = []
    others: List[Tuple[Connection, bytes]] = []
    for conn, raw in messages:
        if conn.id in pose_ids:
            poses.append(raw)
        else:
            others.append((conn, raw))
    return Split(poses, others)


def _same_connection(stored: Connection, wanted: Connection) -> bool:
    """Apply rosbags' rule for a storage file's connection being one of the bag's."""
    return (wanted.topic == stored.topic and wanted.msgtype == stored.msgtype
            and wanted.ext == stored.ext
            and (not stored.digest or not wanted.digest or wanted.digest == stored.digest))


def chunked_messages(reader: Reader, wanted: Sequence[Connection], pose_ids: Set[int],
                     bar: Any) -> Split | None:
    """Return what ``reader.messages(connections=wanted)`` yields, for chunked mcap files.

    The same messages in the same order (by log time, then chunk, then place in the chunk),
    read with rosbags' chunk index and decompression (sizes and CRCs checked), the chunks'
    records with array operations instead of a Python step each. The chunks are decompressed
    in the order rosbags' merge decompresses them (by their first log time), so a damaged
    one raises the error rosbags raises. None when a file is not an indexed, chunked mcap,
    its index lists a chunk twice, or a record does not parse: then rosbags' reader reads the
    bag (and says what is wrong with it).
    """
    storage = reader.storage
    files = getattr(storage, 'storages', None)
    mapped = files is not None
    if files is None:
        files = [storage]
    elif getattr(storage.metadata, 'compression_mode', '') == 'message':
        return None
    poses: List[NDArray[np.uint8]] = []
    others: List[Tuple[Connection, bytes]] = []
    for file in files:
        if not isinstance(file, storage_mcap.McapReader) or not file.chunks or not file.bio:
            return None
        if mapped:
            connmap = {stored.id: conn for stored in file.connections
                       for conn in [next((c for c in wanted if _same_connection(stored, c)),
                                         None)] if conn is not None}
        else:
            connmap = {conn.id: conn for conn in wanted}
        if not connmap:
            continue
        chunks = [chunk for chunk in file.chunks
                  if any(chunk.channel_count.get(cid, 0) for cid in connmap)]
        if len({chunk.chunk_start_offset for chunk in chunks}) < len(chunks):
            return None     # rosbags' merge would order the copies' messages otherwise
        records = _Records(connmap, pose_ids)
        for chunk in sorted(chunks, key=lambda chunk: chunk.message_start_time):
            file.bio.seek(chunk.chunk_start_offset + 9 + 24)
            crc = int.from_bytes(storage_mcap.read_exact(file.bio, 4), 'little')
            file.bio.seek(chunk.chunk_start_offset + 9 + 40 + len(chunk.compression))
            raw = storage_mcap.decompress(
                storage_mcap.read_exact(file.bio, chunk.compressed_size), chunk.compression,
                chunk.uncompressed_size, crc)
            before = records.count
            if not records.add_chunk(raw, chunk.chunk_start_offset, chunk.message_start_time,
                                     chunk.message_end_time + 1):
                return None
            bar.update(records.count - before)
        pose_rows, other_messages = records.in_order()
        if pose_rows is None:
            return None
        if len(pose_rows):
            poses.append(pose_rows)
        others += other_messages
    if len({rows.shape[1] for rows in poses}) > 1:
        return Split([bytes(row) for rows in poses for row in rows], others)
    return Split(np.concatenate(poses) if poses else [], others)


class _Records:
    """The messages of one mcap file's chunks, gathered run by run of like records."""

    def __init__(self, connmap: Dict[int, Connection], pose_ids: Set[int]) -> None:
        self.connmap = connmap
        self.pose_ids = pose_ids
        self.count = 0
        # Per chunk: the poses' log times, the chunk's offset, their records' places and rows.
        self.pose_keys: List[Tuple[NDArray[np.uint64], int, NDArray[np.intp]]] = []
        self.pose_rows: List[NDArray[np.uint8]] = []
        self.pose_size: int | None = None       # the poses' bytes, if all have one size
        self.mixed = False                      # poses of several sizes
        self.other_keys: List[Tuple[int, int, int]] = []
        self.others: List[Tuple[Connection, bytes]] = []
        # Per kind of record (its first bytes), how many records its runs are first looked
        # at for: a little more than its last run had (the poses' runs between two events).
        self._guess: Dict[bytes, int] = {}

    def add_chunk(self, raw: bytes, chunk_offset: int, start: int, stop: int) -> bool:
        """Add a chunk's messages logged in [start, stop); False when a record does not parse."""
        position, size = 0, len(raw)
        runs: List[Tuple[int, int, int]] = []   # the pose runs: (first body, stride, count)
        while position < size:
            if size - position < 9:
                return False
            opcode, length = _RECORD_HEADER.unpack_from(raw, position)
            stride = 9 + length
            if position + stride > size or (opcode == _MESSAGE_OPCODE
                                            and length < _MESSAGE_HEADER):
                return False
            # Records with this opcode, length (and channel) follow one another: a run.
            width = 11 if opcode == _MESSAGE_OPCODE else 9
            kind = raw[position:position + width]
            count = _run_length(raw, position, stride, width, self._guess.get(kind, 16))
            self._guess[kind] = max(16, count + count // 4)
            if opcode == _MESSAGE_OPCODE:
                body = position + 9
                conn = self.connmap.get(int.from_bytes(raw[body:body + 2], 'little'))
                if conn is not None and conn.id in self.pose_ids:
                    runs.append((body, stride, count))
                elif conn is not None:
                    self._add_others(conn, raw, body, stride, count, chunk_offset, start,
                                     stop)
            position += stride * count
        if runs:
            self._add_poses(raw, runs, chunk_offset, start, stop)
        return True

    def _add_poses(self, raw: bytes, runs: List[Tuple[int, int, int]], chunk_offset: int,
                   start: int, stop: int) -> None:
        """Add the pose records of a chunk's runs (views into ``raw``, copied once)."""
        sizes = {stride - 9 - _MESSAGE_HEADER for _, stride, _ in runs}
        if self.pose_size is not None:
            sizes.add(self.pose_size)
        if len(sizes) > 1:
            self.mixed = True
            return
        width = self.pose_size = sizes.pop()
        log_times = np.concatenate([_rows(raw, body + 6, stride, count, 8)
                                    for body, stride, count in runs]).view('<u8')[:, 0]
        bodies = np.concatenate([body + stride * np.arange(count)
                                 for body, stride, count in runs])
        rows = np.concatenate([_rows(raw, body + _MESSAGE_HEADER, stride, count, width)
                               for body, stride, count in runs])
        keep = (log_times >= start) & (log_times < stop)
        if not keep.all():
            log_times, bodies, rows = log_times[keep], bodies[keep], rows[keep]
        self.count += bodies.size
        self.pose_keys.append((log_times, chunk_offset, bodies))
        self.pose_rows.append(rows)

    def _add_others(self, conn: Connection, raw: bytes, body: int, stride: int, count: int,
                    chunk_offset: int, start: int, stop: int) -> None:
        """Add the messages of a run on a connection that is not the poses', one by one."""
        for where in range(body, body + stride * count, stride):
            log_time = int.from_bytes(raw[where + 6:where + 14], 'little')
            if start <= log_time < stop:
                self.count += 1
                self.other_keys.append((log_time, chunk_offset, where))
                self.others.append((conn, raw[where + _MESSAGE_HEADER:where + stride - 9]))

    def in_order(self) -> Tuple[NDArray[np.uint8] | None, List[Tuple[Connection, bytes]]]:
        """Return the pose rows (None: not all of one size) and the others, in reading order."""
        others = [self.others[i] for i in sorted(range(len(self.others)),
                                                 key=self.other_keys.__getitem__)]
        if self.mixed:
            return None, others
        if not self.pose_rows:
            return np.zeros((0, 0), dtype=np.uint8), others
        log_times = np.concatenate([k[0] for k in self.pose_keys])
        offsets = np.concatenate([np.full(k[0].size, k[1]) for k in self.pose_keys])
        positions = np.concatenate([k[2] for k in self.pose_keys])
        order = np.lexsort((positions, offsets, log_times))
        rows = np.concatenate(self.pose_rows)
        # Usually in order already (a recorder logs as it receives).
        return (rows if np.all(order[1:] > order[:-1]) else rows[order]), others


def _rows(raw: bytes, first: int, stride: int, count: int, width: int) -> NDArray[np.uint8]:
    """Return a read-only view of ``count`` rows of ``width`` bytes of ``raw``, ``stride`` apart.

    numpy refuses rows that would end beyond ``raw``.
    """
    return np.ndarray((count, width), dtype=np.uint8, buffer=raw, offset=first,
                      strides=(stride, 1))


def _run_length(raw: bytes, position: int, stride: int, width: int, guess: int) -> int:
    """Return how many records from ``position`` on begin with the first's ``width`` bytes.

    Records of ``stride`` bytes each, every one ending within ``raw``: where a record's
    header repeats the first's, so does its length, so the next one begins ``stride`` later.
    ``guess`` records are looked at first (then twice as many, and so on).
    """
    pattern = np.frombuffer(raw, dtype=np.uint8, count=width, offset=position)
    count, window = 1, guess
    whole = (len(raw) - position) // stride      # the records that would end within raw
    while True:
        n = min(window, whole - count)
        if n <= 0:
            return count
        same = (_rows(raw, position + stride * count, stride, n, width) == pattern).all(axis=1)
        if not same.all():
            return count + int(np.argmin(same))
        count += n
        if n < window:
            return count
        window *= 2
