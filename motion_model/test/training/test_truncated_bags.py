"""A recording cut off by a crash: `motion-model train` uses what is there, says what is lost.

The bundled bag is cut at eleven points found from its own structure (inside the magic, the
header, its chunks, between records, in the summary, in the closing magic); each copy trains
with a warning naming the messages and the time range lost, or fails with a clear error when
too little is left; ``--strict`` refuses each.  The salvaged messages are checked against the
intact bag: exactly the messages before the cut, counted here from the intact file's own
records, and a prefix of its poses and events.

"Before the cut" is what the cut leaves whole.  A chunk is zstd-compressed, and a compressed
block decodes only whole, so in the chunk the file ends inside, a message counts when its record
ends within the blocks that lie whole before the cut (:func:`_messages_before`).
"""

import argparse
import io
import json
import pathlib
import re
import shutil

from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, DataEnd, Header
from mcap.stream_reader import StreamReader
from motion_model.cli import train as train_cli
from motion_model.core import TaskModel
from motion_model.training import bag, pipeline as training
import numpy as np
import pytest
import zstandard

REPO = pathlib.Path(__file__).resolve().parents[3]
BUNDLED = REPO / 'data' / 'juggling_demonstrations'
MCAP = 'juggling_demonstrations.mcap'
TASK = REPO / 'motion_model' / 'config' / 'juggling_task.yaml'


def _zstd_blocks(data):
    """Return, per block of a one-frame zstd `data`, (its end in `data`, its decoded bytes).

    The frame's layout per RFC 8878 (section 3.1.1): the header, then blocks of a 3-byte
    header (bit 0 last, bits 1-2 the type, the rest the size) and their content.  What each
    block decodes to is taken from the intact data, fed one whole block after another.
    """
    assert data[:4] == b'\x28\xb5\x2f\xfd'
    descriptor = data[4]
    single_segment = descriptor >> 5 & 1
    position = (5 + (0 if single_segment else 1) + (0, 1, 2, 4)[descriptor & 3]
                + (single_segment, 2, 4, 8)[descriptor >> 6])
    ends = []
    while True:
        header = int.from_bytes(data[position:position + 3], 'little')
        position += 3 + (1 if header >> 1 & 3 == 1 else header >> 3)     # RLE: one byte
        ends.append(position)
        if header & 1:
            break
    decoder = zstandard.ZstdDecompressor().decompressobj()
    decoded, start = [], 0
    for end in ends:
        decoded.append(len(decoder.decompress(data[start:end])))
        start = end
    return list(zip(ends, decoded))


def _chunk_messages(chunk):
    """Return (channel id, end of its record in the decoded chunk) of each message, in order."""
    data = zstandard.ZstdDecompressor().decompress(chunk.data,
                                                   max_output_size=chunk.uncompressed_size)
    position, messages = 0, []
    while position < len(data):
        opcode, length = data[position], int.from_bytes(data[position + 1:position + 9], 'little')
        position += 9 + length
        if opcode == Opcode.MESSAGE:    # its channel id comes first
            messages.append((int.from_bytes(data[position - length:position - length + 2],
                                            'little'), position))
    return messages


def _layout():
    """Return the intact file's structure.

    (end of the header record, [(start, end) of each chunk], end of DataEnd, size, topics by
    channel id, and per chunk: where its compressed data starts in the file, its zstd blocks
    (:func:`_zstd_blocks`) and its messages (:func:`_chunk_messages`)).
    """
    spans, header_end, data_end, topics, chunks = [], None, None, {}, []
    with open(BUNDLED / MCAP, 'rb') as stream:
        start = 8
        for record in StreamReader(stream, emit_chunks=True).records:
            end = stream.tell()
            if isinstance(record, Header):
                header_end = end
            elif isinstance(record, Chunk):
                spans.append((start, end))
                assert record.compression == 'zstd'
                data_start = end - len(record.data)
                chunks.append((data_start, _zstd_blocks(record.data), _chunk_messages(record)))
                assert sum(size for _, size in chunks[-1][1]) == record.uncompressed_size
            elif isinstance(record, DataEnd):
                data_end = end
            elif isinstance(record, Channel):
                topics[record.id] = record.topic
            start = end
    return header_end, spans, data_end, (BUNDLED / MCAP).stat().st_size, topics, chunks


HEADER_END, CHUNKS, DATA_END, SIZE, TOPICS, CHUNK_CONTENTS = _layout()
# (name, byte count kept): the cuts.
CUTS = [
    ('in the opening magic', 4),
    ('in the header record', HEADER_END - 5),
    ('early in chunk 1', CHUNKS[0][0] + 200),
    ('a fifth into chunk 1', CHUNKS[0][0] + (CHUNKS[0][1] - CHUNKS[0][0]) // 5),
    ('in the middle of chunk 1', (CHUNKS[0][0] + CHUNKS[0][1]) // 2),
    ('right after chunk 1', CHUNKS[0][1]),
    ('in the message index after chunk 1', CHUNKS[0][1] + 1000),
    ('in the middle of chunk 2', (CHUNKS[1][0] + CHUNKS[1][1]) // 2),
    ('late in chunk 3', CHUNKS[2][1] - 2000),
    ('in the summary', DATA_END + 100),
    ('in the closing magic', SIZE - 3),
]


def _messages_before(keep):
    """Return {topic: messages} that a file cut after `keep` bytes holds whole.

    Every message of a chunk that ends before the cut; in the chunk the cut falls inside, the
    messages whose record ends within its zstd blocks that lie whole before the cut.
    """
    counts = dict.fromkeys(TOPICS.values(), 0)
    for (start, end), (data_start, blocks, messages) in zip(CHUNKS, CHUNK_CONTENTS):
        if keep >= end:
            decoded = sum(size for _, size in blocks)
        elif keep > data_start:
            decoded = sum(size for block_end, size in blocks if data_start + block_end <= keep)
        else:
            decoded = 0
        for channel, record_end in messages:
            counts[TOPICS[channel]] += record_end <= decoded
    return counts


def _run(argv):
    parser = argparse.ArgumentParser(prog='motion-model')
    train_cli.register_cli(parser.add_subparsers(dest='command', required=True))
    args = parser.parse_args(['train', *argv])
    out, err = io.StringIO(), io.StringIO()
    status = args.func(args, out=out, err=err)
    return status, out.getvalue(), err.getvalue()


def _cut_copy(tmp_path, keep):
    path = tmp_path / 'cut'
    shutil.copytree(BUNDLED, path)
    (path / MCAP).write_bytes((BUNDLED / MCAP).read_bytes()[:keep])
    return path


@pytest.fixture(scope='module')
def intact():
    return bag.read_recording(BUNDLED)


def test_the_cuts_are_where_they_say():
    assert len(CHUNKS) >= 3
    assert 8 < HEADER_END <= CHUNKS[0][0] and CHUNKS[-1][1] < DATA_END < SIZE
    assert len({keep for _, keep in CUTS}) == len(CUTS) >= 10
    assert all(0 < keep < SIZE for _, keep in CUTS)


def test_the_messages_before_each_cut_are_counted_from_the_file(intact):
    # After the last chunk: all of them, as the bag reader counts them.
    assert _messages_before(DATA_END) == {'/tracker/pose_1': intact.times.size,
                                          '/events': len(intact.events)}
    # Between chunks: the chunks before.  Inside one: some of its messages, more the later the
    # cut, none before its first whole block.
    first = _messages_before(CHUNKS[0][1])['/tracker/pose_1']
    inside = [_messages_before(keep)['/tracker/pose_1'] for _, keep in CUTS[2:5]]
    assert inside[0] == 0 and 0 < inside[1] < inside[2] < first
    assert 0 < _messages_before((CHUNKS[1][0] + CHUNKS[1][1]) // 2)['/tracker/pose_1'] - first


@pytest.mark.parametrize('where, keep', CUTS, ids=[name for name, _ in CUTS])
def test_a_cut_bag_trains_on_its_complete_messages_or_says_why_not(tmp_path, intact, where,
                                                                   keep):
    path = _cut_copy(tmp_path, keep)
    model_path = tmp_path / 'model.json'
    status, out, err = _run([str(path), '--task', str(TASK), '-o', str(model_path),
                             '--no-progress', '-q'])
    before = _messages_before(keep)
    poses, events = before['/tracker/pose_1'], before['/events']
    with pytest.warns(bag.DamagedBagWarning) if poses else \
            pytest.raises(bag.CorruptBagError, match='before its first complete message'):
        salvaged = bag.read_recording(path, strict=False)
    if not poses:
        # Nothing complete: a clear error, no model.
        assert status == 1 and not model_path.exists()
        assert err.startswith(f'motion-model train: error: {path}: cut off before its first '
                              'complete message'), err
        return
    # What was read is exactly what the cut left whole, and what the intact bag has first: no
    # message lost that the cut left, no byte of garbage.
    k = salvaged.times.size
    assert (k, len(salvaged.events)) == (poses, events)
    np.testing.assert_array_equal(salvaged.times, intact.times[:k])
    np.testing.assert_array_equal(salvaged.positions, intact.positions[:k])
    assert [e.name for e in salvaged.events] == [e.name for e in intact.events[:len(
        salvaged.events)]]
    lost = (intact.times.size - k) + (len(intact.events) - len(salvaged.events))
    # The warning names the cut, the counts and the time range lost.
    warning = [line for line in err.splitlines() if ' warning: ' in line]
    assert len(warning) == 1, err
    assert f'{path}: cut off ({MCAP}: the file ends at byte {keep}' in warning[0]
    assert (f'read {k} of {intact.times.size} messages on /tracker/pose_1 and '
            f'{len(salvaged.events)} of {len(intact.events)} messages on /events') in warning[0]
    assert f'lost {lost} messages' in warning[0]
    if lost:
        last = max(salvaged.times[-1], salvaged.events[-1].time if salvaged.events else 0.0)
        assert (f"logged after {last:.3f} s up to the recording's end at "
                f'{intact.times[-1]:.3f} s') in warning[0]
    else:
        assert 'nothing of the topics read is missing' in warning[0]
    if status == 0:
        model = TaskModel.load(model_path)
        assert model.extra['damaged_sources'] == [
            {'source': str(path), 'damage': warning[0].split(f'{path}: ', 1)[1]}]
    else:
        # Too little left to fit every phase: the pipeline's own error, after the warning.
        error = err.splitlines()[-1]
        assert re.match(r'motion-model train: error: .*(phase|demonstration)', error), err
        assert salvaged.times[-1] < 30.0, 'a third of the bag should be enough to train'


@pytest.mark.parametrize('where, keep', CUTS, ids=[name for name, _ in CUTS])
def test_strict_refuses_every_cut_bag(tmp_path, where, keep):
    path = _cut_copy(tmp_path, keep)
    status, out, err = _run([str(path), '--task', str(TASK), '-o', str(tmp_path / 'm.json'),
                             '--strict'])
    assert (status, out) == (1, '')
    assert err.startswith(f'motion-model train: error: {path}: cut off'), err
    assert ' warning: ' not in err
    assert not (tmp_path / 'm.json').exists()


def test_an_intact_bag_gives_no_warning_and_the_same_model(tmp_path):
    status, out, err = _run([str(BUNDLED), '--task', str(TASK), '-o', str(tmp_path / 'm.json'),
                             '--no-progress'])
    assert status == 0 and err == ''
    salvaging = json.loads((tmp_path / 'm.json').read_text())
    strict = training.train_files([BUNDLED], TASK, progress=False, strict=True, ridge='auto')
    strict.task_model.save(tmp_path / 'strict.json', include_training=True)
    reference = json.loads((tmp_path / 'strict.json').read_text())
    for model in (salvaging, reference):
        model['metadata'].pop('created')
        model['metadata']['extra'].pop('training_time_s')
    assert 'damaged_sources' not in salvaging['metadata']['extra']
    assert salvaging == reference


def test_the_bundled_bag_as_sqlite3_with_a_torn_last_page_trains(tmp_path, intact):
    path = bag.write_recording(
        tmp_path / 'sqlite', intact.times, intact.positions,
        [(e.time, e.name, e.position, e.velocity) for e in intact.events], storage='sqlite3')
    data_file = next(path.glob('*.db3'))
    data = data_file.read_bytes()
    page = int.from_bytes(data[16:18], 'big')
    data_file.write_bytes(data[:len(data) - page // 2])
    status, out, err = _run([str(path), '--task', str(TASK), '-o', str(tmp_path / 'm.json'),
                             '--no-progress', '-q'])
    assert status == 0 and 'the last of them torn' in err, err
    with pytest.warns(bag.DamagedBagWarning):
        salvaged = bag.read_recording(path, strict=False)
    # Only rows of complete pages: SQLite would read the torn page's cells from zeros.
    k = salvaged.times.size
    assert intact.times.size - 200 < k < intact.times.size
    np.testing.assert_array_equal(salvaged.times, intact.times[:k])
    np.testing.assert_array_equal(salvaged.positions, intact.positions[:k])
    status, _, err = _run([str(path), '--task', str(TASK), '-o', str(tmp_path / 's.json'),
                           '--strict'])
    assert status == 1 and 'cut off' in err
