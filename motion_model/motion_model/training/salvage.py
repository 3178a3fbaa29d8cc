"""
What is left of a cut-off rosbag2 storage file: every complete message, read in file order.

A recorder that crashes, loses power or fills the disk leaves a storage file without its end:
an mcap without its summary and footer (often ending inside a chunk), a sqlite3 database whose
last page is torn.  The seeking readers (rosbags) refuse such files.  Here they are read
front to back, the formats parsed by maintained libraries, not by hand:

- mcap with the `mcap` package's :class:`~mcap.stream_reader.StreamReader`, which yields the
  records in file order until the file ends.  A chunk the file ends inside is opened with the
  same package's record readers and decompressed as far as its bytes go (zstd and lz4 decode
  block by block), so its complete messages are kept too.  Chunk CRCs are checked where the
  writer stored them.
- sqlite3 with the :mod:`sqlite3` module, rows in insertion order until the first page that
  is not there; ``writable_schema`` lets SQLite open a file shorter than its header says (on a
  read-only, immutable connection, so nothing is written).

A file that is damaged in another way (a CRC mismatch, a record that does not parse before the
file ends) raises :class:`SalvageError`: it is not a truncation, and reading past it would
train on garbage.
"""

from __future__ import annotations

import io
import pathlib
import sqlite3
import struct
import tempfile
from typing import Callable, Dict, List, NamedTuple

import lz4.frame
from mcap.data_stream import ReadDataStream
from mcap.exceptions import EndOfFile, McapError
from mcap.opcode import Opcode
from mcap.records import Channel, Chunk, Footer, Message, Schema
from mcap.stream_reader import breakup_chunk, StreamReader
from rosbags.interfaces import Connection, ConnectionExtRosbag2, MessageDefinition
from rosbags.interfaces import MessageDefinitionFormat
import zstandard

__all__ = ['SalvageError', 'Salvaged', 'TopicFilter', 'is_short_sqlite3', 'salvage_file']

#: Predicate on a topic name (as stored): keep the messages of this topic.
TopicFilter = Callable[[str], bool]

_FORMATS = {'ros2msg': MessageDefinitionFormat.MSG, 'ros2idl': MessageDefinitionFormat.IDL}

# A record header inside a chunk: opcode (1 byte) and length (8 bytes).
_RECORD_HEADER = 9


class SalvageError(Exception):
    """The file is damaged in a way other than being cut off, or is not a storage file."""


class Salvaged(NamedTuple):
    """The complete messages of one storage file, and where it ends.

    Attributes
    ----------
    connections : list of rosbags.interfaces.Connection
        Every topic the file declares (before its end), ``msgcount`` = messages read.
    messages : list of (int, int, bytes)
        ``(connection id, log time [ns], CDR bytes)`` of the kept topics, in file order.
    truncated : bool
        The file ends before its format's end (no mcap footer; a sqlite3 file shorter than its
        header says, or one that stops on a missing page).
    problem : str
        Where and how the file ends, in words ('' when it is intact).
    cut_chunk_end_ns : int or None
        Log time [ns] of the last message of the mcap chunk the file ends inside, when that
        chunk's header survived: the lost messages reach at least this far.
    """

    connections: List[Connection]
    messages: List[tuple[int, int, bytes]]
    truncated: bool
    problem: str
    cut_chunk_end_ns: int | None


def _connection(cid: int, topic: str, msgtype: str, encoding: str, definition: str,
                serialization: str) -> Connection:
    """Return a rosbags connection, so that the bag module's topic lookup and decoding apply."""
    msgdef = MessageDefinition(_FORMATS.get(encoding, MessageDefinitionFormat.NONE), definition)
    return Connection(id=cid, topic=topic, msgtype=msgtype, msgdef=msgdef, digest='',
                      msgcount=0, ext=ConnectionExtRosbag2(serialization, []), owner=None)


class _McapState:
    """Schemas, channels and kept messages of an mcap, as its records arrive."""

    def __init__(self, keep: TopicFilter) -> None:
        self.keep = keep
        self.schemas: Dict[int, Schema] = {}
        self.channels: Dict[int, Channel] = {}
        self.counts: Dict[int, int] = {}
        self.messages: List[tuple[int, int, bytes]] = []

    def add(self, record: object) -> None:
        if isinstance(record, Schema):
            self.schemas[record.id] = record
        elif isinstance(record, Channel):
            self.channels[record.id] = record
        elif isinstance(record, Message):
            channel = self.channels.get(record.channel_id)
            if channel is None:
                raise SalvageError(f'a message on channel {record.channel_id}, which no '
                                   'channel record declared before it')
            self.counts[record.channel_id] = self.counts.get(record.channel_id, 0) + 1
            if self.keep(channel.topic):
                self.messages.append((record.channel_id, record.log_time, record.data))

    def connections(self) -> List[Connection]:
        out = []
        for channel in self.channels.values():
            schema = self.schemas.get(channel.schema_id)
            if schema is None:
                continue
            conn = _connection(channel.id, channel.topic, schema.name, schema.encoding,
                               schema.data.decode('utf-8', errors='replace'),
                               channel.message_encoding)
            out.append(conn._replace(msgcount=self.counts.get(channel.id, 0)))
        return out


def _decompress_prefix(chunk: Chunk) -> bytes:
    """Return as much of a cut chunk's records as its compressed bytes decode to."""
    if chunk.compression == '':
        return chunk.data
    try:
        if chunk.compression == 'zstd':
            return zstandard.ZstdDecompressor().decompressobj().decompress(chunk.data)
        if chunk.compression == 'lz4':
            return lz4.frame.LZ4FrameDecompressor().decompress(chunk.data)
    except (zstandard.ZstdError, RuntimeError):
        return b''  # cut inside the compressed frame's header: nothing decodes
    raise SalvageError(f"a chunk compressed with '{chunk.compression}', which cannot be read")


def _complete_records_of(data: bytes, state: _McapState) -> int:
    """Add the complete schema, channel and message records of a chunk prefix; return them."""
    stream = ReadDataStream(io.BytesIO(data))
    n = 0
    while len(data) - stream.count >= _RECORD_HEADER:
        opcode = stream.read1()
        length = stream.read8()
        if length > len(data) - stream.count:
            break  # the record the bytes end inside
        if opcode == Opcode.MESSAGE:
            state.add(Message.read(stream, length))
        elif opcode == Opcode.CHANNEL:
            state.add(Channel.read(stream))
        elif opcode == Opcode.SCHEMA:
            state.add(Schema.read(stream))
        else:
            stream.read(length)
        n += 1
    return n


def _salvage_mcap(path: pathlib.Path, keep: TopicFilter) -> Salvaged:
    size = path.stat().st_size
    state = _McapState(keep)
    with open(path, 'rb') as stream:
        end_of_last_record = 0
        last: object = None
        try:
            for record in StreamReader(stream, emit_chunks=True, validate_crcs=True).records:
                if isinstance(record, Chunk):
                    try:
                        inner = breakup_chunk(record, validate_crc=True)
                    except (McapError, ValueError, struct.error) as err:
                        # A whole chunk whose records do not parse: its bytes changed.
                        raise SalvageError(f'the chunk ending at byte {stream.tell()} of '
                                           f'{size} is damaged ({type(err).__name__}: '
                                           f'{err})') from None
                    for item in inner:
                        state.add(item)
                else:
                    state.add(record)
                end_of_last_record, last = stream.tell(), record
        except (EndOfFile, struct.error) as err:
            # A short read: truncation when it is the file's end, damage anywhere else.
            if stream.tell() < size:
                raise SalvageError(f'damaged after byte {end_of_last_record} of {size} '
                                   f'({type(err).__name__}: {err})') from None
        except (McapError, ValueError) as err:
            # ValueError includes a CRC mismatch: bytes changed, not cut off.
            raise SalvageError(f'damaged after byte {end_of_last_record} of {size} '
                               f'({type(err).__name__}: {err})') from None
        else:
            return Salvaged(state.connections(), state.messages, False, '', None)
        if end_of_last_record == 0:
            return Salvaged(state.connections(), state.messages, True,
                            f'the file ends at byte {size}, inside its header', None)
        if isinstance(last, Footer):
            return Salvaged(state.connections(), state.messages, True,
                            f'the file ends at byte {size}, inside its closing magic', None)
        if end_of_last_record == size:
            return Salvaged(state.connections(), state.messages, True,
                            f'the file ends at byte {size}, after a complete record', None)
        # The record the file ends inside: a chunk keeps its complete messages.
        stream.seek(end_of_last_record)
        records = ReadDataStream(stream)
        cut_end: int | None = None
        what = 'a record'
        try:
            opcode = records.read1()
            records.read8()
            if opcode == Opcode.CHUNK:
                what = 'a chunk (none of its messages complete)'
                chunk = Chunk.read(records)  # the data field is as long as the file allows
                cut_end = chunk.message_end_time
                before = len(state.messages)
                _complete_records_of(_decompress_prefix(chunk), state)
                if len(state.messages) > before:
                    what = f'a chunk (its first {len(state.messages) - before} messages kept)'
        except (EndOfFile, struct.error):
            pass  # the cut is inside the record's header: nothing of it is readable
        except (McapError, ValueError) as err:
            raise SalvageError(f'the file ends at byte {size} inside a record that does not '
                               f'decode ({type(err).__name__}: {err})') from None
    return Salvaged(state.connections(), state.messages, True,
                    f'the file ends at byte {size}, inside {what} starting at byte '
                    f'{end_of_last_record}', cut_end)


def _sqlite3_header(path: pathlib.Path) -> tuple[int, int, int]:
    """Return (file size, pages the header says, page size) of a sqlite3 database."""
    size = path.stat().st_size
    with open(path, 'rb') as raw:
        header = raw.read(100)
    if len(header) < 100 or not header.startswith(b'SQLite format 3\x00'):
        raise SalvageError(f'not a sqlite3 database ({size} bytes, no SQLite header)')
    page_size = int.from_bytes(header[16:18], 'big')
    page_size = 65536 if page_size == 1 else page_size
    return size, int.from_bytes(header[28:32], 'big'), page_size


def is_short_sqlite3(path: pathlib.Path) -> bool:
    """Return whether a sqlite3 file is shorter than its header says (its end was cut off).

    Parameters
    ----------
    path : pathlib.Path
        A ``.db3`` file; one that cannot be read or is no database is not called short (the
        reader says what is wrong with it).

    Returns
    -------
    bool
    """
    try:
        size, pages, page_size = _sqlite3_header(path)
    except (SalvageError, OSError):
        return False
    return size < pages * page_size or size % page_size != 0


def _salvage_sqlite3(path: pathlib.Path, keep: TopicFilter) -> Salvaged:
    size, pages, page_size = _sqlite3_header(path)
    if size % page_size == 0:
        return _read_sqlite3(path, path, keep, size, pages, page_size)
    # SQLite zero-fills a torn page and reads its cells, garbage where the bytes are missing
    # (cells fill a page from its end): read a copy of the complete pages only.
    with tempfile.TemporaryDirectory(prefix='motion_model_salvage_') as tmp:
        whole_pages = pathlib.Path(tmp) / path.name
        with open(path, 'rb') as source, open(whole_pages, 'wb') as copy:
            left = size // page_size * page_size
            while left > 0:
                block = source.read(min(left, 1 << 20))
                copy.write(block)
                left -= len(block)
        return _read_sqlite3(path, whole_pages, keep, size, pages, page_size)


def _read_sqlite3(path: pathlib.Path, readable: pathlib.Path, keep: TopicFilter, size: int,
                  pages: int, page_size: int) -> Salvaged:
    """Read ``readable`` (``path`` or its complete pages) in insertion order until it fails."""
    short = size < pages * page_size or size % page_size != 0
    uri = readable.resolve().as_uri() + '?mode=ro&immutable=1'
    con = sqlite3.connect(uri, uri=True)
    try:
        # Without it SQLite refuses a file shorter than its header says; read-only, immutable.
        con.execute('PRAGMA writable_schema = ON')
        try:
            topics = con.execute('SELECT id, name, type, serialization_format FROM topics '
                                 'ORDER BY id').fetchall()
            tables = {row[0] for row in con.execute(
                "SELECT name FROM sqlite_master WHERE type = 'table'")}
            definitions: Dict[str, tuple[str, str]] = {}
            if 'message_definitions' in tables:
                for msgtype, encoding, text in con.execute(
                        'SELECT topic_type, encoding, encoded_message_definition '
                        'FROM message_definitions'):
                    definitions[str(msgtype)] = (str(encoding), str(text))
        except sqlite3.Error as err:
            if not short:
                raise SalvageError(f'the topics table cannot be read ({err})') from None
            return Salvaged([], [], True, f'the file has {size} bytes, its header says {pages} '
                            f'pages of {page_size}; its topics table is not there ({err})', None)
        if not all(isinstance(name, str) and isinstance(msgtype, str)
                   for _, name, msgtype, _ in topics):
            raise SalvageError(f'the topics table is not readable ({size} bytes)')
        conns = [_connection(int(cid), name, msgtype, *definitions.get(msgtype, ('', '')),
                             str(fmt)) for cid, name, msgtype, fmt in topics]
        wanted = [conn.id for conn in conns if keep(conn.topic)]
        messages: List[tuple[int, int, bytes]] = []
        stopped = ''
        if wanted:
            query = ('SELECT topic_id, timestamp, data FROM messages WHERE topic_id IN '
                     f"({', '.join('?' * len(wanted))}) ORDER BY id")
            try:
                # Insertion order: what the recorder wrote before the pages that are missing.
                for cid, stamp, data in con.execute(query, wanted):
                    messages.append((int(cid), int(stamp), bytes(data)))
            except sqlite3.Error as err:
                stopped = f'; reading stops at a page that is not there ({err})'
    finally:
        con.close()
    counts: Dict[int, int] = {}
    for cid, _, _ in messages:
        counts[cid] = counts.get(cid, 0) + 1
    conns = [conn._replace(msgcount=counts.get(conn.id, 0)) for conn in conns]
    truncated = short or bool(stopped)
    torn = (f', the last of them torn ({size % page_size} of its bytes there, not read)'
            if size % page_size else '')
    problem = (f'the file has {size} bytes, its header says {pages} pages of {page_size} '
               f'({pages * page_size} bytes){torn}{stopped}' if truncated else '')
    return Salvaged(conns, messages, truncated, problem, None)


def salvage_file(path: pathlib.Path, keep: TopicFilter) -> Salvaged:
    """Read the complete messages of one storage file, however it ends.

    Parameters
    ----------
    path : pathlib.Path
        An ``.mcap`` or ``.db3`` file.
    keep : callable (str) -> bool
        Which topics' messages to keep (the others are only counted, for mcap).

    Returns
    -------
    Salvaged

    Raises
    ------
    SalvageError
        The file is damaged otherwise than cut off, or has an unknown suffix.
    OSError
        The file cannot be read.
    """
    if path.suffix == '.mcap':
        return _salvage_mcap(path, keep)
    if path.suffix == '.db3':
        return _salvage_sqlite3(path, keep)
    raise SalvageError(f"unknown storage file '{path.name}' (expected .mcap or .db3)")
