"""
Serialized (CDR) ROS 2 messages without rclpy's Python message objects.

rclpy turns every message taken or published into a Python object field by field, and at kHz
rates that costs more than the detector itself. The node therefore takes its inputs and
publishes its per-sample outputs serialized, and this module reads and writes those bytes:
``geometry_msgs/WrenchStamped`` and ``sensor_msgs/JointState`` in, ``std_msgs/Bool``,
``geometry_msgs/WrenchStamped`` and ``geometry_msgs/PointStamped`` out.

The format is XCDR1 (plain CDR) as rmw_fastrtps writes it: a 4-byte encapsulation header
(``00 01``: little endian, ``00 00``: big endian, then two option bytes), then the fields,
each aligned to its size (4 for int32, uint32, string and sequence lengths, 8 for float64),
counted from the byte after the header. A string is its uint32 length including the NUL
terminator, its UTF-8 bytes and the NUL; a sequence is its uint32 element count and the
elements (an empty sequence of float64 has no alignment padding). Bytes after the last
field (rmw may pad the buffer) are ignored.

Malformed or truncated input raises :class:`ValueError` with what was wrong; a parser never
returns part of a message.

A stream repeats its frame ids and its joint names: the parsers keep the frame ids already
decoded (an LRU cache on their bytes) and the last joint-name block (its bytes and where
it starts), and reuse them when the same bytes come again (the checks were made on those
bytes).
"""

from functools import lru_cache
import struct
from typing import Sequence, Tuple

# Encapsulation header -> struct byte order.
_ORDERS = {b'\x00\x01': '<', b'\x00\x00': '>'}
_LE_HEADER = b'\x00\x01\x00\x00'
_HEAD = {order: struct.Struct(order + 'iII') for order in '<>'}  # sec, nanosec, strlen
_UINT32 = {order: struct.Struct(order + 'I') for order in '<>'}
_WRENCH = {order: struct.Struct(order + '6d') for order in '<>'}
_PREFIX = 4  # bytes of the encapsulation header
_STAMP_AND_LENGTH = _PREFIX + 12  # sec, nanosec, frame_id's length

# std_msgs/Bool as serialize_message writes it: the header, the byte, padding to 4.
BOOL_TRUE = _LE_HEADER + b'\x01\x00\x00\x00'
BOOL_FALSE = _LE_HEADER + b'\x00\x00\x00\x00'

Wrench = Tuple[float, float, float, float, float, float]


def _order(data: bytes) -> str:
    if len(data) < _PREFIX:
        raise ValueError(f'truncated CDR message: {len(data)} bytes, no encapsulation header')
    order = _ORDERS.get(bytes(data[:2]))
    if order is None:
        raise ValueError(f'unsupported CDR encapsulation {bytes(data[:2]).hex()} '
                         '(expected 0000 or 0001, plain CDR)')
    return order


def _align(offset: int, size: int) -> int:
    """Return ``offset`` (absolute) aligned to ``size`` relative to the header's end."""
    return offset + (-(offset - _PREFIX) % size)


def _string(data: bytes, offset: int, length: int, what: str) -> str:
    """Decode a CDR string of ``length`` bytes (NUL included) at ``offset``."""
    if length == 0:  # some writers send an empty string without its NUL
        return ''
    end = offset + length
    if end > len(data):
        raise ValueError(f'truncated CDR message: {what} needs {length} bytes at {offset}, '
                         f'message has {len(data)}')
    if data[end - 1] != 0:
        raise ValueError(f'malformed CDR message: {what} is not NUL-terminated')
    text = bytes(data[offset:end - 1])
    if b'\x00' in text:  # a C string would end there: not what the sender meant
        raise ValueError(f'malformed CDR message: {what} contains a NUL character')
    try:
        return text.decode('utf-8')
    except UnicodeDecodeError as error:
        raise ValueError(f'malformed CDR message: {what} is not UTF-8 ({error})') from None


def _uint32(data: bytes, offset: int, order: str, what: str) -> Tuple[int, int]:
    """Read an aligned uint32 at or after ``offset``; return it and the offset after it."""
    offset = _align(offset, 4)
    if offset + 4 > len(data):
        raise ValueError(f'truncated CDR message: no room for {what} at {offset}, message '
                         f'has {len(data)} bytes')
    return _UINT32[order].unpack_from(data, offset)[0], offset + 4


@lru_cache(maxsize=64)
def _doubles(order: str, count: int) -> struct.Struct:
    return struct.Struct(f'{order}{count}d')


def _float64s(data: bytes, offset: int, order: str, what: str,
              skip: bool = False) -> Tuple[Tuple[float, ...], int]:
    """Read a sequence of float64; return it (empty when ``skip``) and the offset after it."""
    count, offset = _uint32(data, offset, order, f'the length of {what}')
    if count == 0:
        return (), offset
    offset = _align(offset, 8)
    end = offset + 8 * count
    if end > len(data):
        raise ValueError(f'truncated CDR message: {what} has {count} elements, needs '
                         f'{8 * count} bytes at {offset}, message has {len(data)}')
    if skip:
        return (), end
    return _doubles(order, count).unpack_from(data, offset), end


# The last joint-name block parsed: (byte order, offset, its bytes, the names).
_last_names: Tuple[str, int, bytes, Tuple[str, ...]] = ('', -1, b'', ())


def _header(data: bytes, order: str) -> Tuple[int, int, str, int]:
    """Read std_msgs/Header; return sec, nanosec, frame_id and the offset after it."""
    if len(data) < _STAMP_AND_LENGTH:
        raise ValueError(f'truncated CDR message: {len(data)} bytes, the header needs '
                         f'at least {_STAMP_AND_LENGTH}')
    sec, nanosec, length = _HEAD[order].unpack_from(data, _PREFIX)
    end = _STAMP_AND_LENGTH + length
    if end > len(data):
        _string(data, _STAMP_AND_LENGTH, length, 'header.frame_id')  # raises: truncated
    return sec, nanosec, _frame_id(bytes(data[_STAMP_AND_LENGTH:end])), end


@lru_cache(maxsize=64)
def _frame_id(raw: bytes) -> str:
    """Decode a frame id from its bytes (NUL included); ValueError when malformed."""
    return _string(raw, 0, len(raw), 'header.frame_id')


def parse_stamp(data: bytes) -> float:
    """
    Return the header stamp (s) of a serialized stamped message (one that opens with a Header).

    Raises
    ------
    ValueError
        The bytes are truncated or malformed.

    """
    sec, nanosec, _, _ = _header(data, _order(data))
    return sec + nanosec * 1e-9


def parse_wrench_stamped(data: bytes) -> Tuple[int, int, str, Wrench]:
    """
    Parse a serialized geometry_msgs/WrenchStamped.

    Returns
    -------
    tuple
        ``(stamp_sec, stamp_nanosec, frame_id, (fx, fy, fz, tx, ty, tz))``.

    Raises
    ------
    ValueError
        The bytes are truncated or malformed.

    """
    order = _order(data)
    sec, nanosec, frame_id, offset = _header(data, order)
    offset = _align(offset, 8)
    if offset + 48 > len(data):
        raise ValueError(f'truncated CDR message: the wrench needs 48 bytes at {offset}, '
                         f'message has {len(data)}')
    return sec, nanosec, frame_id, _WRENCH[order].unpack_from(data, offset)


def parse_joint_state(data: bytes) -> Tuple[int, int, str, Tuple[str, ...],
                                            Tuple[float, ...], Tuple[float, ...]]:
    """
    Parse a serialized sensor_msgs/JointState (the efforts are checked, not returned).

    The sequences are returned as the message has them, whatever their lengths.

    Returns
    -------
    tuple
        ``(stamp_sec, stamp_nanosec, frame_id, names, positions, velocities)``.

    Raises
    ------
    ValueError
        The bytes are truncated or malformed.

    """
    global _last_names
    order = _order(data)
    sec, nanosec, frame_id, offset = _header(data, order)
    last_order, start, block, names = _last_names
    if start == offset and last_order == order and data[offset:offset + len(block)] == block:
        offset += len(block)
    else:
        names, end = _names(data, offset, order)
        _last_names = (order, offset, bytes(data[offset:end]), names)
        offset = end
    position, offset = _float64s(data, offset, order, 'position')
    velocity, offset = _float64s(data, offset, order, 'velocity')
    _float64s(data, offset, order, 'effort', skip=True)
    return sec, nanosec, frame_id, names, position, velocity


def _names(data: bytes, offset: int, order: str) -> Tuple[Tuple[str, ...], int]:
    """Read a sequence of strings (the joint names); return it and the offset after it."""
    count, offset = _uint32(data, offset, order, 'the number of names')
    if count > (len(data) - offset) // 4:  # every string has at least its length
        raise ValueError(f'truncated CDR message: {count} names cannot fit in '
                         f'{len(data)} bytes')
    names = []
    for k in range(count):
        what = f'name[{k}]'
        length, offset = _uint32(data, offset, order, f'the length of {what}')
        names.append(_string(data, offset, length, what))
        offset += length
    return tuple(names), offset


@lru_cache(maxsize=16)
def _stamped_writer(frame_id: str, count: int) -> Tuple[struct.Struct, bytes]:
    """Writer of a Header followed by ``count`` float64 (WrenchStamped 6, PointStamped 3)."""
    if '\x00' in frame_id:
        raise ValueError('frame_id contains a NUL character')
    encoded = frame_id.encode('utf-8')
    length = len(encoded) + 1  # the NUL
    padding = -(12 + length) % 8
    return struct.Struct(f'<4siII{length}s{padding}x{count}d'), encoded


def _serialize_stamped(what: str, count: int, sec: int, nanosec: int, frame_id: str,
                       values: Sequence[float]) -> bytes:
    writer, encoded = _stamped_writer(frame_id, count)
    try:
        return writer.pack(_LE_HEADER, sec, nanosec, len(encoded) + 1, encoded, *values)
    except struct.error as error:
        raise ValueError(f'cannot serialize the {what}: {error}') from None


def serialize_bool(value: bool) -> bytes:
    """Serialize a std_msgs/Bool as rclpy's serialize_message does."""
    return BOOL_TRUE if value else BOOL_FALSE


def serialize_wrench_stamped(sec: int, nanosec: int, frame_id: str,
                             wrench: Sequence[float]) -> bytes:
    """
    Serialize a geometry_msgs/WrenchStamped (little endian, as rmw_fastrtps does).

    The bytes equal rclpy's serialize_message but for the alignment padding (zeros here,
    whatever was in the buffer there).

    Raises
    ------
    ValueError
        A stamp out of range, a wrench not of 6 floats, or a frame_id with a NUL.

    """
    return _serialize_stamped('WrenchStamped', 6, sec, nanosec, frame_id, wrench)


def serialize_point_stamped(sec: int, nanosec: int, frame_id: str,
                            point: Sequence[float]) -> bytes:
    """
    Serialize a geometry_msgs/PointStamped (little endian), as :func:`serialize_wrench_stamped`.

    Raises
    ------
    ValueError
        A stamp out of range, a point not of 3 floats, or a frame_id with a NUL.

    """
    return _serialize_stamped('PointStamped', 3, sec, nanosec, frame_id, point)
