"""The bag read with numpy against rosbags' reader and deserialiser, message by message.

``read_recording`` parses the chunks of an indexed mcap file and the CDR bytes of PoseStamped
messages of one layout with array operations, and leaves everything else to rosbags. Here the
poses, events and targets it decodes (in reading order, before sorting) must be, bit for bit,
what rosbags' ``Reader.messages`` and ``deserialize_cdr`` give, on every layout the fast path
reads and on those it hands back; a malformed message or chunk must be refused with rosbags'
own error, and a cut-off bag must keep the messages it kept before.
"""

import pathlib
import shutil
import struct
import zlib

from motion_model.training import bag, salvage
import numpy as np
import pytest
from rosbags.rosbag2 import CompressionFormat, CompressionMode, Reader, StoragePlugin, Writer
from rosbags.serde import SerdeError
from rosbags.typesys import get_types_from_msg, get_typestore, Stores
import yaml

REPO = pathlib.Path(__file__).resolve().parents[3]
POSE_TOPIC = '/tracker/pose_1'


# -- what rosbags reads --------------------------------------------------------------------
class Read:
    """Decoded messages in reading order: stamps (k,) [ns], values (k, 7), events, targets."""

    def __init__(self, stamps, values, events, targets, frame_id):
        self.stamps = np.asarray(stamps, dtype=np.int64)
        self.values = np.asarray(values, dtype=float).reshape(-1, 7)
        self.events, self.targets, self.frame_id = events, targets, frame_id


def rosbags_read(path, topics, store=None):
    """Decode the messages of ``topics`` with rosbags alone, in its reading order."""
    store = store or bag.typestore()
    stamps, values, events, targets, frame_id = [], [], [], [], None
    with Reader(path) as reader:
        wanted = [c for c in reader.connections if c.topic in topics]
        for conn, _, raw in reader.messages(connections=wanted):
            msg = store.deserialize_cdr(raw, conn.msgtype)
            stamp = msg.header.stamp.sec * 10**9 + msg.header.stamp.nanosec
            if conn.msgtype == bag.POSE_TYPE:
                position, turn = msg.pose.position, msg.pose.orientation
                stamps.append(stamp)
                values.append((position.x, position.y, position.z,
                               turn.x, turn.y, turn.z, turn.w))
                frame_id = msg.header.frame_id if frame_id is None else frame_id
            elif conn.msgtype == bag.TARGET_TYPE:
                targets.append((stamp, conn.topic, (msg.point.x, msg.point.y, msg.point.z)))
            else:
                events.append((stamp, msg.name,
                               (msg.position.x, msg.position.y, msg.position.z),
                               (msg.velocity.x, msg.velocity.y, msg.velocity.z)))
    return Read(stamps, values, events, targets, frame_id)


def ours(path, targets=()):
    """Return what the project's read decodes, and the ways it took (fast or rosbags')."""
    taken = []
    chunked, fields = bag.chunked_messages, bag.pose_fields

    def spy_chunked(*args):
        found = chunked(*args)
        taken.append('chunks' if found is not None else 'rosbags reader')
        return found

    def spy_fields(*args):
        found = fields(*args)
        taken.append('cdr' if found is not None else 'rosbags deserialiser')
        return found
    try:
        bag.chunked_messages, bag.pose_fields = spy_chunked, spy_fields
        read = bag._read_whole(pathlib.Path(path), POSE_TOPIC, 'events', False, False,
                               targets)
    finally:
        bag.chunked_messages, bag.pose_fields = chunked, fields
    events = [(s, name, tuple(p.tolist()), tuple(v.tolist()))
              for s, name, p, v in read.events_raw]
    return Read(read.stamps, np.hstack([read.xyz, read.quaternions]), events,
                [(s, topic, tuple(point.tolist())) for s, topic, point in read.targets_raw],
                read.frame_id), taken


def assert_reads_as_rosbags(path, taken, targets=(), store=None):
    """Check the read against rosbags' and the ways it took; return the poses read."""
    read, ways = ours(path, targets)
    expected = rosbags_read(path, {POSE_TOPIC, '/events', *targets}, store)
    assert ways == list(taken)
    assert read.frame_id == expected.frame_id
    assert read.stamps.dtype == np.int64 and np.array_equal(read.stamps, expected.stamps)
    # Bit for bit (NaN payloads and -0.0 included), in reading order.
    assert read.values.tobytes() == expected.values.tobytes()
    assert read.events == expected.events
    assert read.targets == expected.targets
    return read.stamps.size


FAST = ('chunks', 'cdr')


# -- bags of any layout ----------------------------------------------------------------------
def pose_cdr(sec, nsec, frame, values, big=False, trail=b'', encapsulation=None):
    """Return a PoseStamped's CDR bytes, written by hand (any frame_id bytes, any padding)."""
    order = '>' if big else '<'
    if encapsulation is None:
        encapsulation = b'\x00\x00\x00\x00' if big else b'\x00\x01\x00\x00'
    name = frame + b'\0'
    body = struct.pack(order + 'iII', sec, nsec, len(name)) + name
    body += b'\0' * (-len(body) % 8)
    return encapsulation + body + struct.pack(order + '7d', *values) + trail


def raw_bag(path, messages, storage='mcap', compression=None, store=None):
    """Write ``(log time, bytes)`` pose messages as they are."""
    writer = Writer(path, version=9, storage_plugin=(StoragePlugin.MCAP if storage == 'mcap'
                                                     else StoragePlugin.SQLITE3))
    if compression is not None:
        writer.set_compression(compression, CompressionFormat.ZSTD)
    writer.open()
    conn = writer.add_connection(POSE_TOPIC, bag.POSE_TYPE,
                                 typestore=store or bag.typestore())
    for log_time, raw in messages:
        writer.write(conn, log_time, raw)
    writer.close()
    return path


def values(n, seed=0):
    out = np.random.default_rng(seed).normal(size=(n, 7))
    out[::97] = [np.nan, -0.0, np.inf, -np.inf, 0.0, 1e-310, -1e300]
    return out


def poses(n, frame=b'world', seed=0, **options):
    v = values(n, seed)
    return [(k, pose_cdr(k // 240, (k % 240) * 4_166_667, frame, v[k], **options))
            for k in range(n)]


def recording(n=30000):
    times = 3.5 + np.arange(n) / 240.0
    positions = np.random.default_rng(1).normal(size=(n, 3))
    events = [(times[i], 'catch', [0.1, 0.2, 0.3], [1.0, 2.0, 3.0]) for i in range(0, n, 997)]
    targets = [(times[i], np.random.default_rng(i).normal(size=3)) for i in range(5, n, 1499)]
    return times, positions, events, targets


@pytest.mark.parametrize('name', ['juggling_demonstrations', 'reaching_demonstrations'])
def test_the_bundled_bags_read_as_rosbags_reads_them(name):
    targets = ('/target',) if name.startswith('reaching') else ()
    assert assert_reads_as_rosbags(REPO / 'data' / name, FAST, targets) > 20000


@pytest.mark.parametrize('storage, compress, taken', [
    ('mcap', False, FAST), ('mcap', True, FAST), ('sqlite3', False, ('rosbags reader', 'cdr'))])
def test_written_recordings_of_several_chunks_read_as_rosbags_reads_them(
        tmp_path, storage, compress, taken):
    times, positions, events, targets = recording()
    path = bag.write_recording(tmp_path / 'b', times, positions, events, storage=storage,
                               compress=compress, targets=targets)
    if storage == 'mcap':
        with Reader(path) as reader:
            assert len(reader.storage.storages[0].chunks) > 2
    assert assert_reads_as_rosbags(path, taken, ('/target',)) == 30000


@pytest.mark.parametrize('frame', [b'', b'a', b'abc', b'abcd', b'abcdefg', b'abcdefgh',
                                   b'x' * 13, 'wörld'.encode(), b'a\0b'])
@pytest.mark.parametrize('trail', [b'', b'\0', b'\1\2\3'])
def test_every_frame_id_length_and_padding_reads_as_rosbags_reads_it(tmp_path, frame, trail):
    path = raw_bag(tmp_path / 'b', poses(300, frame, trail=trail))
    assert assert_reads_as_rosbags(path, FAST) == 300


def test_log_times_out_of_order_across_chunks_read_in_rosbags_order(tmp_path):
    # The chunks' log times overlap, with ties: rosbags merges them by log time, then chunk.
    logs = np.random.default_rng(2).permutation(40000) // 3
    v = values(40000)
    path = raw_bag(tmp_path / 'b', [(int(logs[k]), pose_cdr(k // 1000, k, b'w', v[k]))
                                    for k in range(40000)])
    assert assert_reads_as_rosbags(path, FAST) == 40000


def test_a_bag_split_into_two_files_reads_as_rosbags_reads_it(tmp_path):
    times, positions, events, _ = recording()
    parts = [bag.write_recording(tmp_path / name, times[part], positions[part], events)
             for name, part in (('a', slice(0, 15000)), ('b', slice(15000, None)))]
    split = tmp_path / 'split'
    split.mkdir()
    infos = [yaml.safe_load((part / 'metadata.yaml').read_text())['rosbag2_bagfile_information']
             for part in parts]
    for number, part in enumerate(parts):
        shutil.copy(part / f'{part.name}.mcap', split / f'split_{number}.mcap')
        infos[number]['files'][0]['path'] = f'split_{number}.mcap'
    info = infos[0]
    info['relative_file_paths'] = ['split_0.mcap', 'split_1.mcap']
    info['files'] = [infos[0]['files'][0], infos[1]['files'][0]]
    (split / 'metadata.yaml').write_text(yaml.safe_dump({'rosbag2_bagfile_information': info}))
    assert assert_reads_as_rosbags(split, FAST) == 30000


@pytest.mark.parametrize('case', ['big-endian', 'one big-endian', 'two frame_ids',
                                  'message compression', 'file compression',
                                  'own PoseStamped'])
def test_layouts_the_fast_path_does_not_know_are_read_by_rosbags(tmp_path, case):
    messages = poses(400)
    store, compression = None, None
    taken = ('chunks', 'rosbags deserialiser')
    if case == 'big-endian':
        messages = poses(400, big=True)
    elif case == 'one big-endian':
        messages[200] = poses(400, big=True)[200]
    elif case == 'two frame_ids':
        messages[200] = poses(400, frame=b'other')[200]
    elif case == 'message compression':
        compression, taken = CompressionMode.MESSAGE, ('rosbags reader', 'cdr')
    elif case == 'file compression':
        compression, taken = CompressionMode.FILE, FAST
    else:
        # The bag defines PoseStamped with one more field (its messages carry it): decoded
        # with the bag's definition, by rosbags.
        store = get_typestore(Stores.EMPTY)
        kilted = bag.typestore()
        store.register({**{name: kilted.fielddefs[name] for name in bag._POSE_PARTS[1:]},
                        **get_types_from_msg('std_msgs/Header header\ngeometry_msgs/Pose '
                                             'pose\nfloat64 extra\n', bag.POSE_TYPE)})
        messages = [(k, raw + struct.pack('<d', 1.5)) for k, raw in messages]
        taken = ('chunks',)
    path = raw_bag(tmp_path / 'b', messages, compression=compression, store=store)
    assert assert_reads_as_rosbags(path, taken, store=store) == 400


# -- what is malformed ------------------------------------------------------------------------
def _rosbags_error(raw):
    with pytest.raises(SerdeError) as raised:
        bag.typestore().deserialize_cdr(raw, bag.POSE_TYPE)
    return str(raised.value)


@pytest.mark.parametrize('storage', ['mcap', 'sqlite3'])
@pytest.mark.parametrize('change', [
    lambda raw: raw + b'\0' * 4,                                   # one padding too many
    lambda raw: raw[:-9],                                          # cut short
    lambda raw: b'\x01' + raw[1:],                                 # no CDR encapsulation
    lambda raw: raw[:21] + b'X' + raw[22:],                        # no terminating NUL
    lambda raw: raw[:12] + struct.pack('<I', 2**30) + raw[16:],    # a length past the end
    lambda raw: raw[:12] + struct.pack('<I', 0) + raw[16:],        # a string without its NUL
    lambda raw: raw[:16] + b'\xff\xfe\xfd\xfc\xfb' + raw[21:],     # a frame_id not UTF-8
], ids=['long', 'short', 'encapsulation', 'terminator', 'length', 'empty', 'utf-8'])
def test_a_malformed_pose_message_is_refused_with_rosbags_error(tmp_path, storage, change):
    messages = poses(400, frame=b'world')
    messages[123] = (123, change(messages[123][1]))
    path = raw_bag(tmp_path / 'b', messages, storage=storage)
    message = _rosbags_error(messages[123][1])
    for strict in (True, False):
        with pytest.raises(bag.CorruptBagError, match='cannot read the messages') as raised:
            bag.read_recording(path, events_topic=None, strict=strict)
        assert message in str(raised.value)


def _first_chunk_records(data):
    """Return where the first chunk's records begin in the file, and how many bytes."""
    position = 8
    while data[position] != 0x06:
        position += 9 + struct.unpack_from('<Q', data, position + 1)[0]
    body = position + 9
    assert struct.unpack_from('<I', data, body + 28)[0] == 0       # not compressed
    return body, body + 40, struct.unpack_from('<Q', data, body + 32)[0]


def _nth_message(records, n):
    position, seen = 0, -1
    while True:
        if records[position] == 0x05:
            seen += 1
            if seen == n:
                return position
        position += 9 + struct.unpack_from('<Q', records, position + 1)[0]


def _shorten(records):
    struct.pack_into('<Q', records, _nth_message(records, 100) + 1, 10)


def _misalign(records):
    at = _nth_message(records, 50)
    struct.pack_into('<Q', records, at + 1, struct.unpack_from('<Q', records, at + 1)[0] - 3)


def _overlong(records):
    struct.pack_into('<Q', records, _nth_message(records, 30) + 1, 2**40)


def _unknown_channel(records):
    struct.pack_into('<H', records, _nth_message(records, 70) + 9, 77)


def _late(records):
    struct.pack_into('<Q', records, _nth_message(records, 90) + 15, 2**62)


@pytest.mark.parametrize('edit, refused', [
    (_shorten, True), (_misalign, True), (_overlong, True),
    (_unknown_channel, False), (_late, False)],
    ids=['record too short', 'misaligned records', 'record past the chunk',
         'unknown channel', 'log time outside the chunk'])
def test_a_chunk_that_does_not_parse_is_read_by_rosbags(tmp_path, edit, refused):
    times, positions, events, _ = recording(20000)
    path = bag.write_recording(tmp_path / 'b', times, positions, events)
    storage = path / 'b.mcap'
    data = bytearray(storage.read_bytes())
    body, start, size = _first_chunk_records(data)
    records = bytearray(data[start:start + size])
    edit(records)
    data[start:start + size] = records
    struct.pack_into('<I', data, body + 24, zlib.crc32(bytes(records)))   # a valid CRC
    storage.write_bytes(bytes(data))
    if not refused:
        # rosbags skips the message: so does the read, and nothing else is lost.
        assert assert_reads_as_rosbags(path, FAST) == 19999
        return
    with pytest.raises(Exception) as expected:
        rosbags_read(path, {POSE_TOPIC, '/events'})
    with pytest.raises(bag.CorruptBagError, match='cannot read the messages') as raised:
        bag.read_recording(path)
    assert str(expected.value) in str(raised.value)


def test_a_chunk_whose_crc_does_not_match_is_refused_as_rosbags_refuses_it(tmp_path):
    times, positions, events, _ = recording(20000)
    path = bag.write_recording(tmp_path / 'b', times, positions, events)
    storage = path / 'b.mcap'
    data = bytearray(storage.read_bytes())
    body, start, size = _first_chunk_records(data)
    # rosbags writes no CRC (0: none); one that is not the records' is a damaged chunk.
    assert struct.unpack_from('<I', data, body + 24)[0] == 0
    struct.pack_into('<I', data, body + 24, zlib.crc32(bytes(data[start:start + size])) ^ 1)
    storage.write_bytes(bytes(data))
    with pytest.raises(Exception, match='checksum') as expected:
        rosbags_read(path, {POSE_TOPIC})
    with pytest.raises(bag.CorruptBagError, match='cannot read the messages') as raised:
        bag._read_whole(path, POSE_TOPIC, 'events', False, False)
    assert str(expected.value) in str(raised.value)
    # Damaged, not cut off: refused even when a cut-off bag would be read.
    for strict in (True, False):
        with pytest.raises(bag.CorruptBagError, match='b.mcap: the chunk .* is damaged'):
            bag.read_recording(path, strict=strict)


@pytest.mark.parametrize('keep', [0.05, 0.5, 0.9])
def test_a_cut_bag_keeps_every_complete_message_decoded_as_rosbags_decodes_it(tmp_path, keep):
    times, positions, events, _ = recording()
    path = bag.write_recording(tmp_path / 'b', times, positions, events)
    storage = path / 'b.mcap'
    data = storage.read_bytes()
    storage.write_bytes(data[:int(len(data) * keep)])
    with pytest.warns(bag.DamagedBagWarning):
        read = bag.read_recording(path, strict=False)
    # The salvaged messages, each decoded by rosbags' deserialiser.
    part = salvage.salvage_file(storage, lambda topic: topic in (POSE_TOPIC, '/events'))
    ids = {c.id for c in part.connections if c.topic == POSE_TOPIC}
    store = bag.typestore()
    decoded = [store.deserialize_cdr(raw, bag.POSE_TYPE) for cid, _, raw in part.messages
               if cid in ids]
    assert len(decoded) == read.times.size + read.n_duplicates > 0
    expected = np.array([(m.pose.position.x, m.pose.position.y, m.pose.position.z)
                         for m in decoded])
    assert read.positions.tobytes() == expected.tobytes()
    assert read.damage.n_read[POSE_TOPIC] == len(decoded)
