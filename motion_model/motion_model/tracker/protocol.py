"""Polhemus serial protocol: models, record layouts, command encoding and record (de)coding.

A record layout follows from the model (LIBERTY, PATRIOT, FASTRAK), the output format (binary
or ASCII) and the output list (the item codes of the ``O`` command).  :class:`RecordLayout`
compiles that into a fixed size and a parser, so decoding one record is one ``struct`` call
(binary) or one pass over fixed-width fields (ASCII; never split on whitespace, since negative
values run together).

Quaternions are w, x, y, z on the wire for every family and stay in that order here
(:attr:`PoseRecord.orientation_wxyz`); positions leave this module in metres.

The LIBERTY/PATRIOT ASCII field widths are not documented in the references this package was
written from: they are collected in :data:`LIBERTY_ASCII_FIELDS` so that a real unit which
differs needs a change in one table.
"""

from __future__ import annotations

from dataclasses import dataclass
import enum
import math
import re
import struct
from typing import Callable, NamedTuple, TypeVar

from motion_model.tracker.errors import ConfigurationError, ProtocolError

__all__ = [
    'Model',
    'OutputFormat',
    'Units',
    'Field',
    'PoseRecord',
    'Rejection',
    'StationMap',
    'Bandwidth',
    'RecordLayout',
    'UNIT_SCALE_M',
    'LIBERTY_ASCII_FIELDS',
    'FASTRAK_ASCII_FIELDS',
    'parse_model',
    'parse_output_format',
    'parse_units',
    'parse_hemisphere',
    'max_stations',
    'update_rate_hz',
    'driver_output_list',
    'power_up_output_list',
    'bandwidth',
    'quaternion_from_euler_deg',
    'euler_deg_from_quaternion',
    'command_single',
    'command_continuous',
    'command_format',
    'command_units',
    'command_output_list',
    'command_hemisphere',
    'command_station_state',
    'command_station_map',
    'command_reinitialise',
    'encode_station_map',
    'parse_station_map',
]


class Model(str, enum.Enum):
    """Tracker family; the value is the ROS parameter spelling."""

    LIBERTY = 'liberty'
    PATRIOT = 'patriot'
    FASTRAK = 'fastrak'


class OutputFormat(str, enum.Enum):
    """Record encoding selected with ``F``/``f`` (FASTRAK) or ``F0``/``F1`` (LIBERTY)."""

    BINARY = 'binary'
    ASCII = 'ascii'


class Units(str, enum.Enum):
    """Position units of the device (``U``/``u`` or ``U0``/``U1``)."""

    INCHES = 'inches'
    CENTIMETERS = 'centimeters'


#: Metres per device unit.
UNIT_SCALE_M = {Units.INCHES: 0.0254, Units.CENTIMETERS: 0.01}


class Field(enum.Enum):
    """What an output-list item contributes to a record."""

    SPACE = 'space'
    CRLF = 'crlf'
    POSITION = 'position'
    EULER = 'euler'
    QUATERNION = 'quaternion'
    TIMESTAMP = 'timestamp'
    FRAME_COUNT = 'frame_count'


# Item codes of the O command; LIBERTY/PATRIOT codes 7, 8, 9 come from driver code (unverified).
_LIBERTY_ITEMS = {0: Field.SPACE, 1: Field.CRLF, 2: Field.POSITION, 4: Field.EULER,
                  7: Field.QUATERNION, 8: Field.TIMESTAMP, 9: Field.FRAME_COUNT}
_FASTRAK_ITEMS = {0: Field.SPACE, 1: Field.CRLF, 2: Field.POSITION, 4: Field.EULER,
                  11: Field.QUATERNION}
_ITEMS = {Model.LIBERTY: _LIBERTY_ITEMS, Model.PATRIOT: _LIBERTY_ITEMS,
          Model.FASTRAK: _FASTRAK_ITEMS}
_PREAMBLE = {Model.LIBERTY: b'LY', Model.PATRIOT: b'PA'}
_MAX_STATIONS = {Model.LIBERTY: 16, Model.PATRIOT: 2, Model.FASTRAK: 4}

_BINARY_FORMAT = {Field.SPACE: 'c', Field.CRLF: '2s', Field.POSITION: '3f', Field.EULER: '3f',
                  Field.QUATERNION: '4f', Field.TIMESTAMP: 'I', Field.FRAME_COUNT: 'I'}
_BINARY_COUNT = {Field.SPACE: 1, Field.CRLF: 1, Field.POSITION: 3, Field.EULER: 3,
                 Field.QUATERNION: 4, Field.TIMESTAMP: 1, Field.FRAME_COUNT: 1}

#: ASCII fields as (values, width, decimals); decimals None marks an unsigned integer.
#: FASTRAK from its manual: x y z and angles ``Sxxx.xx``, quaternion ``Sx.xxxx``.
FASTRAK_ASCII_FIELDS: dict[Field, tuple[int, int, int | None]] = {
    Field.SPACE: (1, 1, None), Field.CRLF: (1, 2, None), Field.POSITION: (3, 7, 2),
    Field.EULER: (3, 7, 2), Field.QUATERNION: (4, 7, 4)}
#: LIBERTY/PATRIOT ASCII (unverified): x y z and angles ``Sxxx.xxxx``, quaternion
#: ``Sx.xxxxxx``, timestamp and frame count right-justified in 11 characters.
LIBERTY_ASCII_FIELDS: dict[Field, tuple[int, int, int | None]] = {
    Field.SPACE: (1, 1, None), Field.CRLF: (1, 2, None), Field.POSITION: (3, 9, 4),
    Field.EULER: (3, 9, 4), Field.QUATERNION: (4, 9, 6), Field.TIMESTAMP: (1, 11, None),
    Field.FRAME_COUNT: (1, 11, None)}

# A decoded position beyond this many device units is garbage (the field reaches ~5 m).
_MAX_ABS_POSITION = 1000.0
# A received quaternion this far from unit norm is garbage, not rounding.
_QUATERNION_NORM_TOLERANCE = 0.05
_NUMBER_CHARS = b' +-0123456789.'


class PoseRecord(NamedTuple):
    """One decoded station record.

    Attributes
    ----------
    station : int
        Station (sensor) number, 1-based.
    position_m : tuple of 3 float
        x, y, z in the transmitter frame [m].
    orientation_wxyz : tuple of 4 float
        Unit quaternion, scalar first (w, x, y, z).
    timestamp_ms : int or None
        Device timestamp [ms] (uint32, wraps), None when the output list has none.
    error : int
        0 for no error, else the error byte (binary) or the code of the error letter (ASCII).
    command : str
        Initiating command (``'C'`` continuous, ``'P'`` single); ``''`` where the record
        does not carry it (FASTRAK).
    """

    station: int
    position_m: tuple[float, float, float]
    orientation_wxyz: tuple[float, float, float, float]
    timestamp_ms: int | None
    error: int
    command: str


class Rejection(NamedTuple):
    """Why bytes at a candidate position are not a record.

    Attributes
    ----------
    station : int or None
        The station the header named, None when the header itself was unreadable.
    reason : str
        What failed and what was expected.
    """

    station: int | None
    reason: str


class StationMap(NamedTuple):
    """Stations the device reports (``^U0`` on LIBERTY/PATRIOT, ``l1`` on FASTRAK)."""

    detected: frozenset[int]
    active: frozenset[int]


class Bandwidth(NamedTuple):
    """Serial bandwidth check: does the configured stream fit through the line.

    Attributes
    ----------
    needed_bytes_per_s : float
        Stations x record size x per-station rate.
    capacity_bytes_per_s : float
        Baud rate / 10 (8N1: one start bit, eight data bits, one stop bit).
    fits : bool
        Whether needed <= capacity.
    message : str
        A sentence for logs and diagnostics.
    """

    needed_bytes_per_s: float
    capacity_bytes_per_s: float
    fits: bool
    message: str


_E = TypeVar('_E', bound=enum.Enum)


def _parse_enum(enum_type: type[_E], value: object, what: str) -> _E:
    if isinstance(value, enum_type):
        return value
    try:
        return enum_type(str(value).lower())
    except ValueError:
        choices = ', '.join(repr(m.value) for m in enum_type)
        raise ConfigurationError(f'{what} {value!r}: expected one of {choices}') from None


def parse_model(value: object) -> Model:
    """Return the :class:`Model` named by `value` (``'liberty'``, ``'patriot'``, ``'fastrak'``)."""
    return _parse_enum(Model, value, 'model')


def parse_output_format(value: object) -> OutputFormat:
    """Return the :class:`OutputFormat` named by `value` (``'binary'``, ``'ascii'``)."""
    return _parse_enum(OutputFormat, value, 'output_format')


def parse_units(value: object) -> Units:
    """Return the :class:`Units` named by `value` (``'inches'``, ``'centimeters'``)."""
    return _parse_enum(Units, value, 'units')


_HEMISPHERES = {'+x': (1, 0, 0), '-x': (-1, 0, 0), '+y': (0, 1, 0), '-y': (0, -1, 0),
                '+z': (0, 0, 1), '-z': (0, 0, -1)}


def parse_hemisphere(value: str) -> tuple[int, int, int]:
    """Return the hemisphere vector for ``'+x'``, ``'-x'``, ``'+y'``, ``'-y'``, ``'+z'``, ``'-z'``.

    Parameters
    ----------
    value : str
        Axis of the transmitter frame the sensors stay on the positive side of.

    Returns
    -------
    tuple of 3 int
        The vector sent with the ``H`` command.
    """
    key = value.strip().lower()
    if key in ('x', 'y', 'z'):
        key = '+' + key
    if key not in _HEMISPHERES:
        raise ConfigurationError(f'hemisphere {value!r}: expected one of '
                                 f'{", ".join(sorted(_HEMISPHERES))}')
    return _HEMISPHERES[key]


def max_stations(model: Model) -> int:
    """Return the number of sensor ports of `model`."""
    return _MAX_STATIONS[model]


def update_rate_hz(model: Model, n_stations: int) -> float:
    """Return the per-station update rate [Hz] of `model` with `n_stations` active.

    FASTRAK shares 120 Hz between its stations; LIBERTY runs 240 Hz and PATRIOT 60 Hz
    (unverified) whatever the number of stations.
    """
    if model is Model.FASTRAK:
        return 120.0 / max(1, n_stations)
    return 240.0 if model is Model.LIBERTY else 60.0


def driver_output_list(model: Model, output_format: OutputFormat) -> tuple[int, ...]:
    """Return the output list the driver configures: position, quaternion (+ timestamp).

    LIBERTY/PATRIOT: ``2,7,8,0`` binary (41 B), ``2,7,8,1`` ASCII; FASTRAK: ``2,11,0`` binary
    (32 B), ``2,4,1`` ASCII (47 B, the factory list: Euler angles, converted on decoding).
    """
    if model is Model.FASTRAK:
        return (2, 11, 0) if output_format is OutputFormat.BINARY else (2, 4, 1)
    return (2, 7, 8, 0) if output_format is OutputFormat.BINARY else (2, 7, 8, 1)


def power_up_output_list(model: Model) -> tuple[int, ...]:
    """Return the output list after power-up or ``^Y``: position, Euler angles, CR LF."""
    return (2, 4, 1)


def bandwidth(model: Model, output_format: OutputFormat, n_stations: int, baud_rate: int,
              items: tuple[int, ...] | None = None) -> Bandwidth:
    """Check that `n_stations` records at the model's rate fit through `baud_rate`.

    Parameters
    ----------
    model, output_format : Model, OutputFormat
        Select the record layout.
    n_stations : int
        Active stations.
    baud_rate : int
        Line speed [bit/s], 8N1.
    items : tuple of int, optional
        Output list; default :func:`driver_output_list`.

    Returns
    -------
    Bandwidth
    """
    layout = RecordLayout(model, output_format, items)
    rate = update_rate_hz(model, n_stations)
    needed = n_stations * layout.size * rate
    capacity = baud_rate / 10.0
    fits = needed <= capacity
    message = (f'{n_stations} station(s) x {layout.size} B x {rate:g} Hz = {needed:.0f} B/s '
               f'{"fits in" if fits else "exceeds"} the {capacity:.0f} B/s of {baud_rate} baud')
    if not fits:
        message += ': records will queue up and be lost; use fewer stations or a faster line'
    return Bandwidth(needed, capacity, fits, message)


def quaternion_from_euler_deg(azimuth: float, elevation: float, roll: float
                              ) -> tuple[float, float, float, float]:
    """Return the unit quaternion (w, x, y, z) of Polhemus Euler angles [deg].

    The rotation is ``Rz(azimuth) @ Ry(elevation) @ Rx(roll)`` (intrinsic z-y-x).
    """
    hz = math.radians(azimuth) / 2.0
    hy = math.radians(elevation) / 2.0
    hx = math.radians(roll) / 2.0
    cz, sz = math.cos(hz), math.sin(hz)
    cy, sy = math.cos(hy), math.sin(hy)
    cx, sx = math.cos(hx), math.sin(hx)
    return (cz * cy * cx + sz * sy * sx,
            cz * cy * sx - sz * sy * cx,
            cz * sy * cx + sz * cy * sx,
            sz * cy * cx - cz * sy * sx)


def euler_deg_from_quaternion(q_wxyz: tuple[float, float, float, float]
                              ) -> tuple[float, float, float]:
    """Return Polhemus Euler angles (azimuth, elevation, roll) [deg] of a quaternion (w, x, y, z).

    Inverse of :func:`quaternion_from_euler_deg`; elevation in [-90, 90].
    """
    w, x, y, z = q_wxyz
    n = math.sqrt(w * w + x * x + y * y + z * z)
    if not n > 0.0:
        raise ProtocolError(f'quaternion {q_wxyz}: expected a non-zero norm')
    w, x, y, z = w / n, x / n, y / n, z / n
    azimuth = math.atan2(2.0 * (w * z + x * y), 1.0 - 2.0 * (y * y + z * z))
    elevation = math.asin(max(-1.0, min(1.0, 2.0 * (w * y - z * x))))
    roll = math.atan2(2.0 * (w * x + y * z), 1.0 - 2.0 * (x * x + y * y))
    return math.degrees(azimuth), math.degrees(elevation), math.degrees(roll)


ParseResult = PoseRecord | Rejection


@dataclass(frozen=True)
class _AsciiField:
    field: Field
    offset: int
    count: int
    width: int
    decimals: int | None


class RecordLayout:
    """The fixed layout of one station record, compiled from model, format and output list.

    Parameters
    ----------
    model : Model
    output_format : OutputFormat
    items : tuple of int, optional
        Output-list item codes; default :func:`driver_output_list`.  The list must contain a
        position, an orientation (quaternion or Euler angles) and end with a space or CR LF.

    Attributes
    ----------
    size : int
        Bytes per station record.
    header_size : int
        Bytes before the first item.
    fields : tuple of Field
        The items in record order.
    """

    def __init__(self, model: Model, output_format: OutputFormat,
                 items: tuple[int, ...] | None = None) -> None:
        self.model = model
        self.output_format = output_format
        self.items = tuple(items) if items is not None else driver_output_list(
            model, output_format)
        table = _ITEMS[model]
        unknown = [i for i in self.items if i not in table]
        if unknown:
            raise ConfigurationError(
                f'output list {self.items} for {model.value}: item(s) {unknown} not supported '
                f'(supported: {sorted(table)})')
        self.fields = tuple(table[i] for i in self.items)
        if Field.POSITION not in self.fields or not (
                Field.QUATERNION in self.fields or Field.EULER in self.fields):
            raise ConfigurationError(
                f'output list {self.items} for {model.value}: expected a position (2) and an '
                f'orientation item')
        if self.fields[-1] not in (Field.SPACE, Field.CRLF):
            raise ConfigurationError(
                f'output list {self.items}: expected a space (0) or CR LF (1) last, as the '
                f'framing check')
        self._liberty = model is not Model.FASTRAK
        self._max_station = _MAX_STATIONS[model]
        self._finder: Callable[[bytearray | bytes, int], int]
        if output_format is OutputFormat.BINARY:
            self._compile_binary()
        else:
            self._compile_ascii()

    def __repr__(self) -> str:
        """Return e.g. ``RecordLayout(liberty, binary, items=(2, 7, 8, 0), size=41)``."""
        return (f'RecordLayout({self.model.value}, {self.output_format.value}, '
                f'items={self.items}, size={self.size})')

    # ----------------------------------------------------------------------------- compile
    def _compile_binary(self) -> None:
        fmt = '<2sBcBBh' if self._liberty else '<ccc'
        index = 6 if self._liberty else 3
        self._index: dict[Field, int] = {}
        self._terminators: list[tuple[int, bytes]] = []
        for field in self.fields:
            if field in (Field.SPACE, Field.CRLF):
                self._terminators.append((index, b' ' if field is Field.SPACE else b'\r\n'))
            else:
                self._index.setdefault(field, index)
            fmt += _BINARY_FORMAT[field]
            index += _BINARY_COUNT[field]
        self._struct = struct.Struct(fmt)
        self.size = self._struct.size
        self.header_size = 8 if self._liberty else 3
        # The LIBERTY size field counts the payload or the whole record (unverified): accept
        # either.
        self._sizes = (self.size - self.header_size, self.size)
        if self._liberty:
            preamble = _PREAMBLE[self.model]
            self._finder = lambda buf, pos: buf.find(preamble, pos)
            self.sync_length = 2
        else:
            self._finder = _regex_finder(rb'0[1-4][ A-Za-z]')
            self.sync_length = 3

    def _compile_ascii(self) -> None:
        widths = LIBERTY_ASCII_FIELDS if self._liberty else FASTRAK_ASCII_FIELDS
        self.header_size = 4 if self._liberty else 3
        offset = self.header_size
        ascii_fields = []
        for field in self.fields:
            if field not in widths:
                raise ConfigurationError(
                    f'output list {self.items}: item {field.value} has no ASCII layout for '
                    f'{self.model.value}')
            count, width, decimals = widths[field]
            ascii_fields.append(_AsciiField(field, offset, count, width, decimals))
            offset += count * width
        self._ascii_fields = tuple(ascii_fields)
        self.size = offset
        if self._liberty:
            self._finder = _regex_finder(rb'[0-9]{2}[CP][ A-Za-z]')
        else:
            self._finder = _regex_finder(rb'0[1-4][ A-Za-z]')
        self.sync_length = 4 if self._liberty else 3

    # ------------------------------------------------------------------------------ decode
    def find(self, buf: bytearray | bytes, pos: int) -> int:
        """Return the index of the next possible record start at or after `pos`, or -1."""
        return self._finder(buf, pos)

    def parse(self, buf: bytearray | bytes, offset: int, scale_m: float) -> ParseResult:
        """Check and decode the record at ``buf[offset:offset + size]``.

        Parameters
        ----------
        buf : bytes or bytearray
            Holds at least :attr:`size` bytes from `offset`.
        offset : int
            Where the record starts.
        scale_m : float
            Metres per device unit (:data:`UNIT_SCALE_M`).

        Returns
        -------
        PoseRecord or Rejection
            A record that passed every check (its ``error`` may be non-zero: the framing was
            right but the device flagged the data), or why the bytes are not a record.
        """
        if len(buf) - offset < self.size:
            return Rejection(None, f'{len(buf) - offset} bytes, expected {self.size}')
        if self.output_format is OutputFormat.BINARY:
            return self._parse_binary(buf, offset, scale_m)
        return self._parse_ascii(buf, offset, scale_m)

    def _parse_binary(self, buf: bytearray | bytes, offset: int, scale_m: float
                      ) -> ParseResult:
        values = self._struct.unpack_from(buf, offset)
        if self._liberty:
            preamble, station, command_b, error, _reserved, size = values[:6]
            if preamble != _PREAMBLE[self.model]:
                return Rejection(None, f'preamble {preamble!r}, expected '
                                       f'{_PREAMBLE[self.model]!r}')
            if not 1 <= station <= self._max_station:
                return Rejection(None, f'station {station}, expected 1-{self._max_station}')
            if size not in self._sizes:
                return Rejection(station, f'size field {size}, expected {self._sizes[0]} or '
                                          f'{self._sizes[1]}')
            if command_b not in (b'C', b'P'):
                return Rejection(station, f'command {command_b!r}, expected C or P')
            command = command_b.decode()
        else:
            record_type, station_b, error_b = values[:3]
            station = station_b[0] - 48
            if record_type != b'0' or not 1 <= station <= self._max_station:
                return Rejection(None, f'header {record_type + station_b!r}, expected 0 and '
                                       f'a station 1-{self._max_station}')
            error = 0 if error_b == b' ' else error_b[0]
            command = ''
        for index, expected in self._terminators:
            if values[index] != expected:
                return Rejection(station, f'terminator {values[index]!r}, expected '
                                          f'{expected!r}')
        position = values[self._index[Field.POSITION]:self._index[Field.POSITION] + 3]
        if Field.QUATERNION in self._index:
            i = self._index[Field.QUATERNION]
            quaternion: tuple[float, ...] | None = values[i:i + 4]
            euler = None
        else:
            quaternion = None
            i = self._index[Field.EULER]
            euler = values[i:i + 3]
        timestamp = values[self._index[Field.TIMESTAMP]] if Field.TIMESTAMP in self._index \
            else None
        return _finish(station, position, quaternion, euler, timestamp, error, command, scale_m)

    def _parse_ascii(self, buf: bytearray | bytes, offset: int, scale_m: float) -> ParseResult:
        raw = bytes(buf[offset:offset + self.size])
        if self._liberty:
            if not raw[:2].isdigit() or raw[2:3] not in (b'C', b'P'):
                return Rejection(None, f'header {raw[:4]!r}, expected a 2-digit station and '
                                       f'C or P')
            station = int(raw[:2])
            command = chr(raw[2])
            error_char = raw[3]
        else:
            station = raw[1] - 48
            if raw[0:1] != b'0':
                return Rejection(None, f'record type {raw[0:1]!r}, expected b"0"')
            command = ''
            error_char = raw[2]
        if not 1 <= station <= self._max_station:
            return Rejection(None, f'station {station}, expected 1-{self._max_station}')
        if error_char == 0x20:
            error = 0
        elif 0x41 <= error_char <= 0x5a or 0x61 <= error_char <= 0x7a:
            error = error_char
        else:
            return Rejection(station, f'error indicator {bytes([error_char])!r}, expected a '
                                      f'space or a letter')
        numbers: dict[Field, tuple[float, ...]] = {}
        timestamp: int | None = None
        for spec in self._ascii_fields:
            text = raw[spec.offset:spec.offset + spec.count * spec.width]
            if spec.field is Field.SPACE:
                if text != b' ':
                    return Rejection(station, f'terminator {text!r}, expected b" "')
            elif spec.field is Field.CRLF:
                if text != b'\r\n':
                    return Rejection(station, f'terminator {text!r}, expected b"\\r\\n"')
            elif spec.decimals is None:
                digits = text.strip()
                if not digits.isdigit():
                    return Rejection(station, f'{spec.field.value} {text!r}, expected digits')
                if spec.field is Field.TIMESTAMP:
                    timestamp = int(digits)
            else:
                parsed = _parse_fixed(text, spec.count, spec.width, spec.decimals)
                if parsed is None:
                    return Rejection(station, f'{spec.field.value} {text!r}, expected '
                                              f'{spec.count} fixed-width numbers with '
                                              f'{spec.decimals} decimals')
                numbers[spec.field] = parsed
        return _finish(station, numbers[Field.POSITION], numbers.get(Field.QUATERNION),
                       numbers.get(Field.EULER), timestamp, error, command, scale_m)

    # ------------------------------------------------------------------------------ encode
    def encode(self, station: int, position_m: tuple[float, float, float],
               orientation_wxyz: tuple[float, float, float, float], units: Units,
               timestamp_ms: int = 0, error: int = 0, command: str = 'C',
               frame_count: int = 0) -> bytes:
        """Return the bytes of one record, as the device would send it.

        Parameters
        ----------
        station : int
            1-based station number.
        position_m : tuple of 3 float
            Position [m], converted to `units`.
        orientation_wxyz : tuple of 4 float
            Quaternion (w, x, y, z); Euler items get the matching angles [deg].
        units : Units
            Device units of the record.
        timestamp_ms, frame_count : int
            uint32 counters, wrapped.
        error : int
            Error byte (binary) or letter code (ASCII); 0 for none.
        command : str
            ``'C'`` or ``'P'`` (LIBERTY/PATRIOT only).

        Returns
        -------
        bytes
            :attr:`size` bytes.
        """
        if not 1 <= station <= self._max_station:
            raise ProtocolError(f'station {station}: expected 1-{self._max_station}')
        scale = UNIT_SCALE_M[units]
        position = tuple(p / scale for p in position_m)
        values: dict[Field, tuple[float, ...]] = {
            Field.POSITION: position, Field.QUATERNION: tuple(orientation_wxyz)}
        if Field.EULER in self.fields:
            values[Field.EULER] = euler_deg_from_quaternion(orientation_wxyz)
        counters = {Field.TIMESTAMP: timestamp_ms & 0xFFFFFFFF,
                    Field.FRAME_COUNT: frame_count & 0xFFFFFFFF}
        if self.output_format is OutputFormat.BINARY:
            return self._encode_binary(station, values, counters, error, command)
        return self._encode_ascii(station, values, counters, error, command)

    def _encode_binary(self, station: int, values: dict[Field, tuple[float, ...]],
                       counters: dict[Field, int], error: int, command: str) -> bytes:
        args: list[object]
        if self._liberty:
            args = [_PREAMBLE[self.model], station, command.encode(), error, 0,
                    self.size - self.header_size]
        else:
            args = [b'0', bytes([48 + station]), b' ' if not error else bytes([error])]
        for field in self.fields:
            if field is Field.SPACE:
                args.append(b' ')
            elif field is Field.CRLF:
                args.append(b'\r\n')
            elif field in counters:
                args.append(counters[field])
            else:
                args.extend(values[field])
        return self._struct.pack(*args)

    def _encode_ascii(self, station: int, values: dict[Field, tuple[float, ...]],
                      counters: dict[Field, int], error: int, command: str) -> bytes:
        error_char = ' ' if not error else chr(error)
        out = [f'{station:02d}{command}{error_char}' if self._liberty
               else f'0{station}{error_char}']
        for spec in self._ascii_fields:
            if spec.field is Field.SPACE:
                out.append(' ')
            elif spec.field is Field.CRLF:
                out.append('\r\n')
            elif spec.decimals is None:
                out.append(f'{counters[spec.field]:{spec.width}d}')
            else:
                for value in values[spec.field]:
                    text = f'{value:{spec.width}.{spec.decimals}f}'
                    if len(text) != spec.width:
                        raise ProtocolError(
                            f'{spec.field.value} {value!r} does not fit the ASCII field of '
                            f'{spec.width} characters')
                    out.append(text)
        data = ''.join(out).encode('ascii')
        if len(data) != self.size:
            raise ProtocolError(f'encoded {len(data)} bytes, expected {self.size}')
        return data


def _regex_finder(pattern: bytes) -> Callable[[bytearray | bytes, int], int]:
    regex = re.compile(pattern)

    def find(buf: bytearray | bytes, pos: int) -> int:
        match = regex.search(buf, pos)
        return match.start() if match else -1
    return find


def _parse_fixed(text: bytes, count: int, width: int, decimals: int) -> tuple[float, ...] | None:
    if text.translate(None, _NUMBER_CHARS):
        return None
    point = width - decimals - 1
    out = []
    for k in range(count):
        chunk = text[k * width:(k + 1) * width]
        if chunk[point] != 0x2e:
            return None
        try:
            out.append(float(chunk))
        except ValueError:
            return None
    return tuple(out)


def _finish(station: int, position: tuple[float, ...], quaternion: tuple[float, ...] | None,
            euler: tuple[float, ...] | None, timestamp: int | None, error: int, command: str,
            scale_m: float) -> ParseResult:
    x, y, z = position
    if not (abs(x) <= _MAX_ABS_POSITION and abs(y) <= _MAX_ABS_POSITION
            and abs(z) <= _MAX_ABS_POSITION):
        if not error:
            return Rejection(station, f'position {position}: expected finite values within '
                                      f'+-{_MAX_ABS_POSITION:g} device units')
    if quaternion is None:
        # The layout guarantees an orientation item: Euler angles when there is no quaternion.
        angles = euler if euler is not None else (math.nan,) * 3
        if not error and not all(abs(a) <= 360.0 for a in angles):
            return Rejection(station, f'Euler angles {angles}: expected [-360, 360] deg')
        quaternion = quaternion_from_euler_deg(*angles)
    w, qx, qy, qz = quaternion
    norm = math.sqrt(w * w + qx * qx + qy * qy + qz * qz)
    if abs(norm - 1.0) <= _QUATERNION_NORM_TOLERANCE:
        orientation = (w / norm, qx / norm, qy / norm, qz / norm)
    elif error:
        orientation = (w, qx, qy, qz)
    else:
        return Rejection(station, f'quaternion norm {norm:.4g}, expected 1 +- '
                                  f'{_QUATERNION_NORM_TOLERANCE}')
    return PoseRecord(station, (x * scale_m, y * scale_m, z * scale_m), orientation,
                      timestamp, error, command)


# ------------------------------------------------------------------------------- commands
def command_single(model: Model) -> bytes:
    """Return the command for one record per active station (``P``, no CR)."""
    return b'P'


def command_continuous(model: Model, on: bool) -> bytes:
    """Return the command that starts (`on`) or stops continuous output.

    LIBERTY/PATRIOT stop with ``P`` (which also answers one frame); FASTRAK with ``c``.
    """
    if model is Model.FASTRAK:
        return b'C' if on else b'c'
    return b'C\r' if on else b'P'


def command_format(model: Model, output_format: OutputFormat) -> bytes:
    """Return the command selecting binary or ASCII records."""
    binary = output_format is OutputFormat.BINARY
    if model is Model.FASTRAK:
        return b'f' if binary else b'F'
    return b'F1\r' if binary else b'F0\r'


def command_units(model: Model, units: Units) -> bytes:
    """Return the command selecting inches or centimetres."""
    cm = units is Units.CENTIMETERS
    if model is Model.FASTRAK:
        return b'u' if cm else b'U'
    return b'U1\r' if cm else b'U0\r'


def command_output_list(model: Model, items: tuple[int, ...], station: int | None = None
                        ) -> bytes:
    """Return the ``O`` command; `station` None means all stations (LIBERTY/PATRIOT only)."""
    target = _station_target(model, station)
    return f'O{target},{",".join(str(i) for i in items)}\r'.encode()


def command_hemisphere(model: Model, vector: tuple[int, int, int], station: int | None = None
                       ) -> bytes:
    """Return the ``H`` command; `station` None means all stations (LIBERTY/PATRIOT only)."""
    target = _station_target(model, station)
    return f'H{target},{vector[0]},{vector[1]},{vector[2]}\r'.encode()


def command_station_state(model: Model, station: int, active: bool) -> bytes:
    """Return the command that switches `station` on or off (``^U`` or FASTRAK ``l``)."""
    _check_station(model, station)
    prefix = 'l' if model is Model.FASTRAK else '\x15'
    return f'{prefix}{station},{int(active)}\r'.encode()


def command_station_map(model: Model) -> bytes:
    """Return the station-map query (``^U0`` on LIBERTY/PATRIOT, ``l1`` on FASTRAK)."""
    return b'l1\r' if model is Model.FASTRAK else b'\x150\r'


def command_reinitialise(model: Model) -> bytes:
    """Return ``^Y``, which re-initialises the unit to its power-up settings."""
    return b'\x19' if model is Model.FASTRAK else b'\x19\r'


def _station_target(model: Model, station: int | None) -> str:
    if station is None:
        if model is Model.FASTRAK:
            raise ConfigurationError('FASTRAK commands need a station number, not "*"')
        return '*'
    _check_station(model, station)
    return str(station)


def _check_station(model: Model, station: int) -> None:
    if not 1 <= station <= _MAX_STATIONS[model]:
        raise ConfigurationError(f'station {station} of {model.value}: expected '
                                 f'1-{_MAX_STATIONS[model]}')


_MAP_STRUCT = struct.Struct('<2sBBBBhHH')
_FASTRAK_MAP = re.compile(rb'2[1-4]l([01]{4})\r\n')


def encode_station_map(model: Model, detected: frozenset[int], active: frozenset[int]
                       ) -> bytes:
    """Return the device's reply to :func:`command_station_map`.

    LIBERTY/PATRIOT (binary mode): an 8-byte header (station 0, command ``^U``, size 4) and
    two uint16 bitmaps, detected then active (bit 0 = station 1).  FASTRAK: ``2`` ``1`` ``l``
    and one ``'0'``/``'1'`` per station, CR LF (it reports active stations only).
    """
    if model is Model.FASTRAK:
        flags = ''.join('1' if s in active else '0' for s in range(1, 5))
        return f'21l{flags}\r\n'.encode()
    return _MAP_STRUCT.pack(_PREAMBLE[model], 0, 0x15, 0, 0, 4, _bits(detected), _bits(active))


def parse_station_map(model: Model, data: bytes) -> StationMap | None:
    """Find the station-map reply in `data` (other bytes around it are ignored).

    Returns
    -------
    StationMap or None
        None when `data` holds no complete reply.
    """
    if model is Model.FASTRAK:
        match = _FASTRAK_MAP.search(data)
        if match is None:
            return None
        active = frozenset(i + 1 for i, c in enumerate(match.group(1)) if c == 0x31)
        return StationMap(active, active)
    header = _PREAMBLE[model] + b'\x00'
    start = data.find(header)
    while start >= 0:
        if len(data) - start < _MAP_STRUCT.size:
            return None
        _, _, _, error, _, size, detected, active = _MAP_STRUCT.unpack_from(data, start)
        if size == 4 and error == 0:
            return StationMap(_stations(detected), _stations(active))
        start = data.find(header, start + 1)
    return None


def _bits(stations: frozenset[int]) -> int:
    return sum(1 << (s - 1) for s in stations)


def _stations(bits: int) -> frozenset[int]:
    return frozenset(i + 1 for i in range(16) if bits >> i & 1)
