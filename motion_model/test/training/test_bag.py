"""rosbag2 input and output: round trips in both storages, topic lookup, and every error."""

import json
import pathlib

from motion_model.training import bag
import numpy as np
import pytest
from rosbags.rosbag2 import Writer
from rosbags.typesys import get_types_from_msg

REPO = pathlib.Path(__file__).resolve().parents[3]
STORAGES = ('mcap', 'sqlite3')
STORAGE_FILE = {'mcap': '.mcap', 'sqlite3': '.db3'}


def _recording(n=500, seed=0):
    rng = np.random.default_rng(seed)
    times = 12.5 + np.arange(n) / 240.0
    positions = np.column_stack([np.cumsum(rng.normal(size=n)) * 1e-3, np.zeros(n),
                                 1.0 + np.cumsum(rng.normal(size=n)) * 1e-3])
    events = [(times[n // 5], 'toss', [0.1, 1.2], [0.3, 2.9]),
              (times[3 * n // 5], 'catch', [0.2, 0.0, 0.9], [0.3, 0.0, -2.5])]
    return times, positions, events


def _storage_file(path, storage):
    return next(path.glob('*' + STORAGE_FILE[storage]))


@pytest.mark.parametrize('storage', STORAGES)
def test_round_trip_keeps_positions_exactly_and_stamps_to_the_nanosecond(tmp_path, storage):
    times, positions, events = _recording()
    path = bag.write_recording(tmp_path / 'demo', times, positions, events, storage=storage)
    assert (path / 'metadata.yaml').exists()
    rec = bag.read_recording(path)
    stamps = np.array([round(t * 1e9) for t in times], dtype=np.int64)
    assert rec.epoch_ns == 12 * 10**9
    np.testing.assert_array_equal(rec.times, (stamps - rec.epoch_ns) * 1e-9)
    np.testing.assert_array_equal(rec.positions, positions)
    assert rec.pose_topic == '/tracker/pose_1'
    assert rec.events_topic == '/events'
    assert rec.frame_id == 'world'
    assert [e.name for e in rec.events] == ['toss', 'catch']
    assert rec.events[0].time == pytest.approx(times[100] - 12.0, abs=1e-9)
    np.testing.assert_array_equal(rec.events[0].position, [0.1, 0.0, 1.2])
    np.testing.assert_array_equal(rec.events[1].velocity, [0.3, 0.0, -2.5])
    assert bag.list_topics(path) == {'/tracker/pose_1': bag.POSE_TYPE,
                                     '/events': bag.WORLD_EVENT_TYPE}
    # The storage file alone is a bag too.
    np.testing.assert_array_equal(bag.read_recording(_storage_file(path, storage)).positions,
                                  positions)


def test_compressed_mcap_reads_back_the_same(tmp_path):
    times, positions, events = _recording()
    plain = bag.read_recording(bag.write_recording(tmp_path / 'a', times, positions, events))
    packed = bag.read_recording(bag.write_recording(tmp_path / 'b', times, positions, events,
                                                    compress=True))
    np.testing.assert_array_equal(plain.times, packed.times)
    np.testing.assert_array_equal(plain.positions, packed.positions)


def _write_raw(path, storage, messages, topic='/tracker/pose_1', msgtype=bag.POSE_TYPE):
    """Write pre-built messages, bypassing write_recording's ordering."""
    store = bag.typestore()
    plugin = {'mcap': 1, 'sqlite3': 0}[storage]
    from rosbags.rosbag2 import StoragePlugin
    writer = Writer(path, version=9,
                    storage_plugin=StoragePlugin.MCAP if plugin else StoragePlugin.SQLITE3)
    writer.open()
    conn = writer.add_connection(topic, msgtype, typestore=store)
    for log_time, msg in messages:
        writer.write(conn, log_time, store.serialize_cdr(msg, msgtype))
    writer.close()


def _pose(store, stamp_ns, x):
    t = store.types
    return t[bag.POSE_TYPE](
        header=t['std_msgs/msg/Header'](
            stamp=t['builtin_interfaces/msg/Time'](sec=stamp_ns // 10**9,
                                                   nanosec=stamp_ns % 10**9),
            frame_id='tracker'),
        pose=t['geometry_msgs/msg/Pose'](
            position=t['geometry_msgs/msg/Point'](x=x, y=0.0, z=0.0),
            orientation=t['geometry_msgs/msg/Quaternion'](x=0.0, y=0.0, z=0.0, w=1.0)))


def test_times_come_from_header_stamps_sorted_and_deduplicated(tmp_path):
    store = bag.typestore()
    # Received out of order and once twice; the log times say nothing about the samples.
    stamps = [3_000_000_000, 1_000_000_000, 2_000_000_000, 2_000_000_000, 4_000_000_000]
    _write_raw(tmp_path / 'b', 'mcap', [(k, _pose(store, s, float(s) / 1e9))
                                        for k, s in enumerate(stamps)])
    rec = bag.read_recording(tmp_path / 'b', events_topic=None)
    np.testing.assert_array_equal(rec.times, [0.0, 1.0, 2.0, 3.0])
    np.testing.assert_array_equal(rec.positions[:, 0], [1.0, 2.0, 3.0, 4.0])
    assert rec.n_duplicates == 1
    assert rec.frame_id == 'tracker'
    assert rec.events == ()


def test_relative_topic_matches_a_namespaced_one_unless_ambiguous(tmp_path):
    times, positions, events = _recording(20)
    bag.write_recording(tmp_path / 'ns', times, positions, events,
                        pose_topic='/rig/tracker/pose_1')
    assert bag.read_recording(tmp_path / 'ns').pose_topic == '/rig/tracker/pose_1'
    store = bag.typestore()
    writer = Writer(tmp_path / 'two', version=9)
    writer.open()
    for topic in ('/a/tracker/pose_1', '/b/tracker/pose_1'):
        conn = writer.add_connection(topic, bag.POSE_TYPE, typestore=store)
        writer.write(conn, 1, store.serialize_cdr(_pose(store, 1, 0.0), bag.POSE_TYPE))
    writer.close()
    with pytest.raises(bag.TopicNotFoundError, match='ambiguous.*/a/tracker/pose_1'):
        bag.read_recording(tmp_path / 'two')


@pytest.mark.parametrize('storage', STORAGES)
def test_missing_topic_lists_the_topics_that_are_there(tmp_path, storage):
    times, positions, events = _recording(20)
    path = bag.write_recording(tmp_path / 'b', times, positions, events, storage=storage)
    with pytest.raises(bag.TopicNotFoundError) as info:
        bag.read_recording(path, pose_topic='tracker/pose_2')
    message = str(info.value)
    assert str(path) in message
    assert "no topic 'tracker/pose_2'" in message
    assert '/tracker/pose_1 (geometry_msgs/msg/PoseStamped)' in message
    assert '/events (motion_model_interfaces/msg/WorldEvent)' in message


def test_missing_events_topic_is_an_error_only_when_required(tmp_path):
    times, positions, events = _recording(20)
    path = bag.write_recording(tmp_path / 'b', times, positions, events, events_topic='world')
    assert bag.read_recording(path).events == ()
    with pytest.raises(bag.TopicNotFoundError, match="no topic 'events'.*/world"):
        bag.read_recording(path, events_required=True)


def test_wrong_message_type_names_topic_found_and_expected_type(tmp_path):
    times, positions, events = _recording(20)
    path = bag.write_recording(tmp_path / 'b', times, positions, events)
    with pytest.raises(bag.MessageTypeError,
                       match="'/events' has type motion_model_interfaces/msg/WorldEvent, "
                             'expected geometry_msgs/msg/PoseStamped'):
        bag.read_recording(path, pose_topic='events')
    with pytest.raises(bag.MessageTypeError, match="'/tracker/pose_1' has type"):
        bag.read_recording(path, events_topic='tracker/pose_1')


@pytest.mark.parametrize('storage', STORAGES)
@pytest.mark.parametrize('keep', [0.02, 0.5, 0.98])
def test_truncated_bag_is_refused_when_strict_naming_the_file(tmp_path, storage, keep):
    times, positions, events = _recording(2000)
    path = bag.write_recording(tmp_path / 'b', times, positions, events, storage=storage)
    data_file = _storage_file(path, storage)
    data = data_file.read_bytes()
    data_file.write_bytes(data[:int(len(data) * keep)])
    with pytest.raises(bag.CorruptBagError, match=f'{path}: cut off'):
        bag.read_recording(path)


@pytest.mark.parametrize('compress', [False, True])
def test_a_cut_mcap_reads_a_prefix_of_its_messages_and_says_what_is_lost(tmp_path, compress):
    times, positions, events = _recording(20000)
    path = bag.write_recording(tmp_path / 'b', times, positions, events, compress=compress)
    whole = bag.read_recording(path)
    data_file = _storage_file(path, 'mcap')
    data = data_file.read_bytes()
    for keep in (0.3, 0.6, 0.9):
        data_file.write_bytes(data[:int(len(data) * keep)])
        with pytest.warns(bag.DamagedBagWarning, match='cut off'):
            rec = bag.read_recording(path, strict=False)
        k = rec.times.size
        assert 0 < k < 20000
        np.testing.assert_array_equal(rec.times, whole.times[:k])
        np.testing.assert_array_equal(rec.positions, whole.positions[:k])
        assert rec.damage.n_read == {'/tracker/pose_1': k, '/events': len(rec.events)}
        assert rec.damage.n_lost == 20000 + 2 - k - len(rec.events)
        assert rec.damage.read_until_s == pytest.approx(times[k - 1] - times[0], abs=1e-9)
        assert rec.damage.lost_until_is_end
        assert rec.damage.lost_until_s == pytest.approx(times[-1] - times[0], abs=1e-9)


def test_a_cut_mcap_without_metadata_says_what_is_unknown(tmp_path):
    times, positions, events = _recording(20000)
    path = bag.write_recording(tmp_path / 'b', times, positions, events, compress=True)
    data = _storage_file(path, 'mcap').read_bytes()
    lone = tmp_path / 'lone.mcap'
    lone.write_bytes(data[:len(data) // 2])
    with pytest.warns(bag.DamagedBagWarning) as caught:
        rec = bag.read_recording(lone, strict=False)
    assert rec.damage.n_recorded is None and rec.damage.n_lost is None
    message = str(caught[0].message)
    assert 'how many were lost is unknown' in message
    # The cut chunk's header tells how far the lost stretch reaches at least.
    assert rec.damage.lost_until_s > rec.damage.read_until_s
    assert 'at least up to' in message
    with pytest.raises(bag.CorruptBagError, match='cut off'):
        bag.read_recording(lone)


@pytest.mark.parametrize('storage', STORAGES)
def test_a_bag_its_recorder_did_not_close_is_read_with_what_is_unknown(tmp_path, storage):
    times, positions, events = _recording(5000)
    path = bag.write_recording(tmp_path / 'b', times, positions, events, storage=storage)
    whole = bag.read_recording(path)
    # ros2 bag record writes metadata.yaml when it closes the bag; a crash leaves none.
    (path / 'metadata.yaml').unlink()
    data_file = _storage_file(path, storage)
    if storage == 'mcap':
        data = data_file.read_bytes()
        data_file.write_bytes(data[:len(data) // 2])
    with pytest.raises(bag.CorruptBagError, match='no metadata.yaml: the recorder did not '
                                                  'close the bag'):
        bag.read_recording(path)
    with pytest.warns(bag.DamagedBagWarning, match='how many were lost is unknown'):
        rec = bag.read_recording(path, strict=False)
    k = rec.times.size
    assert 0 < k <= 5000 and (k < 5000) == (storage == 'mcap')
    np.testing.assert_array_equal(rec.times, whole.times[:k])
    np.testing.assert_array_equal(rec.positions, whole.positions[:k])
    assert rec.damage.n_recorded is None and rec.custom_data == {}


@pytest.mark.parametrize('cut', ['half of the last page', 'a page and a bit', 'many pages'])
def test_a_sqlite3_bag_with_a_torn_end_reads_the_rows_of_its_complete_pages(tmp_path, cut):
    times, positions, events = _recording(5000)
    path = bag.write_recording(tmp_path / 'b', times, positions, events, storage='sqlite3')
    whole = bag.read_recording(path)
    data_file = _storage_file(path, 'sqlite3')
    data = data_file.read_bytes()
    page = int.from_bytes(data[16:18], 'big')
    drop = {'half of the last page': page // 2, 'a page and a bit': page + 100,
            'many pages': 10 * page + 7}[cut]
    data_file.write_bytes(data[:len(data) - drop])
    with pytest.raises(bag.CorruptBagError, match='cut off'):
        bag.read_recording(path)
    with pytest.warns(bag.DamagedBagWarning, match='sqlite3|db3'):
        rec = bag.read_recording(path, strict=False)
    k = rec.times.size
    # No row of a torn page (SQLite would zero-fill it): exactly the first k poses.
    assert 4000 < k < 5000
    np.testing.assert_array_equal(rec.times, whole.times[:k])
    np.testing.assert_array_equal(rec.positions, whole.positions[:k])
    assert rec.damage.n_lost == 5000 + 2 - k - len(rec.events)


@pytest.mark.parametrize('storage', STORAGES)
def test_overwritten_bytes_are_a_corrupt_bag_error(tmp_path, storage):
    times, positions, events = _recording(2000)
    path = bag.write_recording(tmp_path / 'b', times, positions, events, storage=storage)
    data_file = _storage_file(path, storage)
    data = bytearray(data_file.read_bytes())
    rng = np.random.default_rng(0)
    for k in rng.integers(len(data) // 8, len(data), size=300):
        data[k] ^= 0xA5
    data_file.write_bytes(bytes(data))
    with pytest.raises(bag.CorruptBagError, match=str(path)):
        bag.read_recording(path)
    # Changed bytes are no cut: not read past, even when cut-off bags are.
    with pytest.raises(bag.CorruptBagError, match=str(path)):
        bag.read_recording(path, strict=False)


def test_unreadable_metadata_and_non_bags(tmp_path):
    times, positions, events = _recording(20)
    path = bag.write_recording(tmp_path / 'b', times, positions, events)
    (path / 'metadata.yaml').write_text('rosbag2_bagfile_information: {version: 9')
    with pytest.raises(bag.CorruptBagError, match='metadata.yaml'):
        bag.read_recording(path)
    (tmp_path / 'empty').mkdir()
    with pytest.raises(bag.CorruptBagError, match='no metadata.yaml'):
        bag.read_recording(tmp_path / 'empty')
    with pytest.raises(bag.BagError, match='no such bag'):
        bag.read_recording(tmp_path / 'nothing')
    (tmp_path / 'notes.txt').write_text('hello')
    with pytest.raises(bag.CorruptBagError, match='notes.txt'):
        bag.read_recording(tmp_path / 'notes.txt')
    with pytest.raises(bag.BagError, match='no bag given'):
        bag.read_recordings([])


def test_writer_rejects_bad_input(tmp_path):
    times, positions, events = _recording(20)
    with pytest.raises(bag.BagError, match=r'positions \(m, 3\)'):
        bag.write_recording(tmp_path / 'a', times, positions[:, :2])
    with pytest.raises(bag.BagError, match='unknown storage'):
        bag.write_recording(tmp_path / 'a', times, positions, storage='rosbag1')
    with pytest.raises(bag.BagError, match='event 0 position'):
        bag.write_recording(tmp_path / 'a', times, positions, [(0.0, 'toss', [1.0], [0, 0])])
    bag.write_recording(tmp_path / 'a', times, positions)
    with pytest.raises(bag.BagError, match='exists already'):
        bag.write_recording(tmp_path / 'a', times, positions)


def test_progress_bar_goes_to_stderr_only_when_asked(tmp_path, capsys):
    times, positions, events = _recording(50)
    path = bag.write_recording(tmp_path / 'b', times, positions, events)
    bag.read_recording(path)
    assert capsys.readouterr().err == ''   # not a terminal
    bag.read_recording(path, progress=True)
    captured = capsys.readouterr()
    assert 'msg' in captured.err and captured.out == ''


def test_embedded_world_event_matches_the_interfaces_package():
    source = REPO / 'motion_model_interfaces' / 'msg' / 'WorldEvent.msg'
    assert (get_types_from_msg(source.read_text(), bag.WORLD_EVENT_TYPE)
            == get_types_from_msg(bag.WORLD_EVENT_MSG, bag.WORLD_EVENT_TYPE))
    # The type hash ROS computed when building the package is the one written into bags.
    from ament_index_python.packages import get_package_share_directory
    share = pathlib.Path(get_package_share_directory('motion_model_interfaces'))
    description = json.loads((share / 'msg' / 'WorldEvent.json').read_text())
    hashes = {h['type_name']: h['hash_string'] for h in description['type_hashes']}
    assert bag.typestore().hash_rihs01(bag.WORLD_EVENT_TYPE) == hashes[bag.WORLD_EVENT_TYPE]


def test_messages_serialized_by_ros_decode_with_the_bag_typestore():
    from geometry_msgs.msg import PoseStamped
    from motion_model_interfaces.msg import WorldEvent
    from rclpy.serialization import serialize_message

    event = WorldEvent(name='catch')
    event.header.stamp.sec, event.header.stamp.nanosec = 7, 250
    event.header.frame_id = 'world'
    event.position.x, event.position.z, event.velocity.z = 0.25, 0.9, -2.75
    decoded = bag.typestore().deserialize_cdr(serialize_message(event), bag.WORLD_EVENT_TYPE)
    assert decoded.name == 'catch' and decoded.header.frame_id == 'world'
    assert (decoded.header.stamp.sec, decoded.header.stamp.nanosec) == (7, 250)
    assert (decoded.position.x, decoded.position.z, decoded.velocity.z) == (0.25, 0.9, -2.75)
    pose = PoseStamped()
    pose.pose.position.y = -1.5
    assert bag.typestore().deserialize_cdr(serialize_message(pose),
                                           bag.POSE_TYPE).pose.position.y == -1.5


@pytest.mark.parametrize('storage', STORAGES)
def test_orientations_and_target_messages_round_trip(tmp_path, storage):
    times, positions, events = _recording()
    rng = np.random.default_rng(1)
    quaternions = rng.normal(size=(times.size, 4))
    quaternions /= np.linalg.norm(quaternions, axis=1, keepdims=True)
    targets = [(times[50], [0.6, 0.1, -0.1]), (times[80] + 1e-4, [0.6, -0.05, -0.1])]
    path = bag.write_recording(tmp_path / 'reach', times, positions, events, storage=storage,
                               orientations=quaternions, targets=targets)
    assert bag.list_topics(path)['/target'] == bag.TARGET_TYPE
    rec = bag.read_recording(path, target_topics=['target'])
    np.testing.assert_array_equal(rec.orientations, quaternions)
    assert [(t.topic, t.point.tolist()) for t in rec.targets] == [
        ('/target', [0.6, 0.1, -0.1]), ('/target', [0.6, -0.05, -0.1])]
    assert rec.targets[1].time == pytest.approx(times[80] + 1e-4 - 12.0, abs=1e-9)
    assert rec.events_topic == '/events'
    # Read without asking for them, the targets are left alone; without orientations given,
    # the identity is written.
    assert bag.read_recording(path).targets == ()
    plain = bag.read_recording(bag.write_recording(tmp_path / 'plain', times, positions))
    np.testing.assert_array_equal(plain.orientations, np.tile([0.0, 0.0, 0.0, 1.0],
                                                              (times.size, 1)))
    assert '/target' not in bag.list_topics(tmp_path / 'plain')
    with pytest.raises(bag.TopicNotFoundError, match="no topic 'target' "
                       r'\(geometry_msgs/msg/PointStamped\)'):
        bag.read_recording(tmp_path / 'plain', target_topics=['target'])


def test_writer_rejects_bad_orientations_and_targets(tmp_path):
    times, positions, _ = _recording(n=10)
    with pytest.raises(bag.BagError, match=r'expected finite orientations \(10, 4\)'):
        bag.write_recording(tmp_path / 'a', times, positions, orientations=np.ones((10, 3)))
    with pytest.raises(bag.BagError, match='unit quaternions'):
        bag.write_recording(tmp_path / 'b', times, positions, orientations=np.ones((10, 4)))
    with pytest.raises(bag.BagError, match='target 0: expected 2'):
        bag.write_recording(tmp_path / 'c', times, positions, targets=[(13.0, [0.1])])
    with pytest.raises(bag.BagError, match='target times must be >= 0'):
        bag.write_recording(tmp_path / 'd', times, positions, targets=[(-1.0, [0.1, 0, 0])])
