"""
The CDR reader and writer of collision_detector.ros.cdr against rclpy's own serialization.

The last test runs the node (test_node.py's harness) with malformed serialized input.

rclpy's serialize_message leaves alignment padding uninitialized (whatever the buffer held)
and may hand back a buffer longer than the message (rmw's size estimate), so the byte-wise
comparisons skip the padding positions and the tail; :class:`Writer` below, an independent
CDR writer, says where those are and writes the big-endian form rclpy never produces.
"""

import math
import struct
import time

from builtin_interfaces.msg import Time
from collision_detector.ros import cdr
from diagnostic_msgs.msg import DiagnosticStatus
from geometry_msgs.msg import PointStamped
from geometry_msgs.msg import WrenchStamped
from hypothesis import given
from hypothesis import settings
from hypothesis import strategies as st
import pytest
from rclpy.serialization import deserialize_message
from rclpy.serialization import serialize_message
import ros_helpers as rh
from sensor_msgs.msg import JointState
from std_msgs.msg import Bool
import test_node as tn

PROPERTY = settings(max_examples=200, derandomize=True, deadline=None)
ORDERS = ('<', '>')

stamps = st.tuples(st.integers(-2 ** 31, 2 ** 31 - 1), st.integers(0, 2 ** 32 - 1))
frame_ids = st.text(st.characters(codec='utf-8', exclude_characters='\x00'), max_size=40)
floats = st.floats(allow_nan=True, allow_infinity=True, width=64)
float_lists = st.lists(floats, max_size=8)
names = st.lists(frame_ids, max_size=8)


class Writer:
    """A plain CDR writer: the bytes, and which of them are alignment padding."""

    def __init__(self, order: str = '<'):
        self.order = order
        self.data = bytearray(b'\x00\x01\x00\x00' if order == '<' else b'\x00\x00\x00\x00')
        self.padding = set()

    def align(self, size: int):
        while (len(self.data) - 4) % size:
            self.padding.add(len(self.data))
            self.data.append(0)

    def put(self, fmt: str, *values):
        self.align(struct.calcsize(fmt.lstrip('0123456789')[0]))
        self.data += struct.pack(self.order + fmt, *values)

    def string(self, text: str):
        encoded = text.encode('utf-8') + b'\x00'
        self.put('I', len(encoded))
        self.data += encoded

    def doubles(self, values):
        self.put('I', len(values))
        if values:
            self.put(f'{len(values)}d', *values)

    def header(self, sec: int, nanosec: int, frame_id: str):
        self.put('iI', sec, nanosec)
        self.string(frame_id)


def wrench_bytes(order, sec, nanosec, frame_id, wrench) -> Writer:
    writer = Writer(order)
    writer.header(sec, nanosec, frame_id)
    writer.put('6d', *wrench)
    return writer


def joint_state_bytes(order, sec, nanosec, frame_id, name, position, velocity,
                      effort) -> Writer:
    writer = Writer(order)
    writer.header(sec, nanosec, frame_id)
    writer.put('I', len(name))
    for text in name:
        writer.string(text)
    for values in (position, velocity, effort):
        writer.doubles(values)
    return writer


def same_floats(got, expected) -> bool:
    """Compare float sequences: NaN equals NaN, and the sign of zero counts."""
    return len(got) == len(expected) and all(
        (math.isnan(a) and math.isnan(b)) or (a == b and math.copysign(1, a) ==
                                              math.copysign(1, b))
        for a, b in zip(got, expected))


def same_but_padding(got: bytes, reference: Writer) -> bool:
    """Compare bytes with a reference's, up to its length, skipping its padding."""
    expected = bytes(reference.data)
    return len(got) >= len(expected) and all(
        got[i] == expected[i] for i in range(len(expected)) if i not in reference.padding)


def wrench_msg(sec, nanosec, frame_id, wrench) -> WrenchStamped:
    msg = WrenchStamped()
    msg.header.stamp = Time(sec=sec, nanosec=nanosec)
    msg.header.frame_id = frame_id
    (msg.wrench.force.x, msg.wrench.force.y, msg.wrench.force.z, msg.wrench.torque.x,
     msg.wrench.torque.y, msg.wrench.torque.z) = wrench
    return msg


def wrench_of(msg: WrenchStamped):
    force, torque = msg.wrench.force, msg.wrench.torque
    return (force.x, force.y, force.z, torque.x, torque.y, torque.z)


def assert_truncations_raise(parse, data: bytes, end: int):
    for length in range(end):
        with pytest.raises(ValueError):
            parse(data[:length])


@PROPERTY
@given(stamp=stamps, frame_id=frame_ids, wrench=st.tuples(*[floats] * 6))
def test_wrench_stamped_round_trip(stamp, frame_id, wrench):
    sec, nanosec = stamp
    serialized = serialize_message(wrench_msg(sec, nanosec, frame_id, wrench))
    got = cdr.parse_wrench_stamped(serialized)
    assert got[:3] == (sec, nanosec, frame_id)
    assert same_floats(got[3], wrench)

    reference = wrench_bytes('<', sec, nanosec, frame_id, wrench)
    ours = cdr.serialize_wrench_stamped(sec, nanosec, frame_id, wrench)
    assert ours == bytes(reference.data), 'not the plain CDR layout, padding zero'
    assert len(ours) == len(serialized) and same_but_padding(serialized, reference)
    back = deserialize_message(ours, WrenchStamped)
    assert (back.header.stamp.sec, back.header.stamp.nanosec, back.header.frame_id) == \
        (sec, nanosec, frame_id)
    assert same_floats(wrench_of(back), wrench)

    big = bytes(wrench_bytes('>', sec, nanosec, frame_id, wrench).data)
    got = cdr.parse_wrench_stamped(big)
    assert got[:3] == (sec, nanosec, frame_id) and same_floats(got[3], wrench)
    for data in (serialized, big):
        assert_truncations_raise(cdr.parse_wrench_stamped, data, len(reference.data))


@PROPERTY
@given(stamp=stamps, frame_id=frame_ids, name=names, position=float_lists,
       velocity=st.one_of(st.just([]), float_lists), effort=float_lists)
def test_joint_state_round_trip(stamp, frame_id, name, position, velocity, effort):
    sec, nanosec = stamp
    msg = JointState(name=name, position=position, velocity=velocity, effort=effort)
    msg.header.stamp = Time(sec=sec, nanosec=nanosec)
    msg.header.frame_id = frame_id
    serialized = serialize_message(msg)
    reference = joint_state_bytes('<', sec, nanosec, frame_id, name, position, velocity,
                                  effort)
    assert same_but_padding(serialized, reference), 'the reference writer is wrong'

    big = bytes(joint_state_bytes('>', sec, nanosec, frame_id, name, position, velocity,
                                  effort).data)
    for data in (serialized, big):
        got = cdr.parse_joint_state(data)
        assert got[:4] == (sec, nanosec, frame_id, tuple(name))
        assert same_floats(got[4], position) and same_floats(got[5], velocity)
        assert_truncations_raise(cdr.parse_joint_state, data, len(reference.data))


@pytest.mark.parametrize('value', [False, True])
def test_bool(value):
    ours = cdr.BOOL_TRUE if value else cdr.BOOL_FALSE
    serialized = serialize_message(Bool(data=value))
    assert len(ours) == len(serialized) == 8
    assert ours[:5] == serialized[:5] and ours[5:] == b'\x00\x00\x00'  # then padding
    assert deserialize_message(ours, Bool).data is value


def test_empty_sequences_are_not_aligned():
    # frame 'abcd': the position count ends at 28, not a multiple of 8 after the header
    msg = JointState(name=[], position=[], velocity=[3.0], effort=[])
    msg.header.frame_id = 'abcd'
    assert cdr.parse_joint_state(serialize_message(msg))[4:] == ((), (3.0,))


def test_serialize_refuses_what_cdr_cannot_say():
    with pytest.raises(ValueError, match='NUL'):
        cdr.serialize_wrench_stamped(1, 0, 'a\x00b', [0.0] * 6)
    with pytest.raises(ValueError):
        cdr.serialize_wrench_stamped(2 ** 31, 0, 'a', [0.0] * 6)
    with pytest.raises(ValueError):
        cdr.serialize_wrench_stamped(1, -1, 'a', [0.0] * 6)
    with pytest.raises(ValueError):
        cdr.serialize_wrench_stamped(1, 0, 'a', [0.0] * 5)


def valid_wrench() -> bytearray:
    return bytearray(serialize_message(wrench_msg(5, 6, 'ft_sensor', (1.0,) * 6)))


def valid_joint_state() -> bytearray:
    msg = JointState(name=['joint1', 'joint2'], position=[0.1, 0.2], velocity=[0.0, 0.0])
    msg.header.frame_id = 'base'
    return bytearray(serialize_message(msg))


@pytest.mark.parametrize('parse, valid', [(cdr.parse_wrench_stamped, valid_wrench),
                                          (cdr.parse_joint_state, valid_joint_state)])
def test_malformed_input_raises_value_error(parse, valid):
    parse(bytes(valid()))
    for encapsulation in (b'\x00\x02', b'\x01\x01', b'\xff\xff'):
        data = valid()
        data[:2] = encapsulation
        with pytest.raises(ValueError, match='encapsulation'):
            parse(bytes(data))
    data = valid()
    data[12:16] = struct.pack('<I', 0xFFFFFFFF)  # frame_id's length
    with pytest.raises(ValueError, match='truncated'):
        parse(bytes(data))
    data = valid()
    data[12:16] = struct.pack('<I', 3)  # frame_id's NUL falls inside the text
    with pytest.raises(ValueError, match='NUL'):
        parse(bytes(data))
    data = valid()
    data[17] = 0  # a NUL inside frame_id
    with pytest.raises(ValueError, match='NUL'):
        parse(bytes(data))
    data = valid()
    data[16] = 0xFF  # not UTF-8
    with pytest.raises(ValueError, match='UTF-8'):
        parse(bytes(data))


def test_remembered_frame_ids_and_names_never_stand_in_for_other_bytes():
    # A stream repeats its frame id and names: the parser reuses what it decoded, but a
    # message with other bytes there (same lengths), another byte order or too few bytes
    # is read afresh.
    def joints(frame_id, name, position, order='<'):
        return bytes(joint_state_bytes(order, 1, 2, frame_id, name, position, [], []).data)

    first = joints('base', ['joint1', 'joint2'], [0.1, 0.2])
    assert cdr.parse_joint_state(first)[2:5] == ('base', ('joint1', 'joint2'), (0.1, 0.2))
    assert cdr.parse_joint_state(joints('base', ['joint1', 'joint2'], [0.3, 0.4]))[2:5] \
        == ('base', ('joint1', 'joint2'), (0.3, 0.4))
    assert cdr.parse_joint_state(joints('link', ['jointA', 'joint2'], [0.5, 0.6]))[2:5] \
        == ('link', ('jointA', 'joint2'), (0.5, 0.6))
    assert cdr.parse_joint_state(joints('link', ['joint1', 'joint2'], [0.7, 0.8], '>'))[2:5] \
        == ('link', ('joint1', 'joint2'), (0.7, 0.8))
    cdr.parse_joint_state(first)
    assert_truncations_raise(cdr.parse_joint_state, first, len(first))
    for k in range(200):  # more frame ids than are remembered
        frame_id = f'frame{k}'
        assert cdr.parse_wrench_stamped(bytes(wrench_bytes('<', 1, 2, frame_id, [float(k)] * 6)
                                              .data))[2:] == (frame_id, (float(k),) * 6)


def test_joint_state_huge_counts_raise():
    data = valid_joint_state()
    # header 4, stamp 8, frame 'base': length 4 + 5 bytes + 3 padding -> names at 24
    assert struct.unpack_from('<I', data, 24)[0] == 2
    for offset in (24,):
        corrupt = bytearray(data)
        corrupt[offset:offset + 4] = struct.pack('<I', 0xFFFFFFFF)
        with pytest.raises(ValueError, match='names'):
            cdr.parse_joint_state(bytes(corrupt))
    msg = JointState(position=[1.0])
    data = bytearray(serialize_message(msg))
    assert struct.unpack_from('<I', data, 24)[0] == 1  # empty frame: 1 byte + 3 padding
    data[24:28] = struct.pack('<I', 0x20000000)
    with pytest.raises(ValueError, match='position'):
        cdr.parse_joint_state(bytes(data))


@PROPERTY
@given(data=st.one_of(st.binary(max_size=200),
                      st.binary(max_size=200).map(lambda b: b'\x00\x01\x00\x00' + b)))
def test_arbitrary_bytes_parse_or_raise_value_error(data):
    for parse in (cdr.parse_wrench_stamped, cdr.parse_joint_state):
        try:
            parse(data)
        except ValueError:
            pass


# -- the node with malformed input ---------------------------------------------------------

DOMAIN = rh.domain_id(9)
make_cell = tn.make_cell


@pytest.fixture(scope='module')
def context():
    """Give the node test an rclpy context of its own on an isolated domain."""
    with rh.ros_context(DOMAIN) as ros_context:
        yield ros_context


def test_node_treats_malformed_messages_as_invalid_input(make_cell):
    cell = make_cell(diagnostics__period=0.2)
    load = tn.static_load_at_zero()
    tn.preroll(cell, tn.T0)
    stamp = tn.feed_static(cell, tn.T0, 50, load)
    assert not any(cell.drain())

    # A truncated wrench: fail-safe for that sample, no compensated wrench, an error.
    cell.wrench_pub.publish(serialize_message(rh.wrench_msg(stamp, load))[:30])
    cell.sent += 1
    assert cell.drain()[-1], 'a malformed wrench was not judged fail-safe'
    status, values = cell.diagnostic_after(len(cell.diagnostics))
    assert status.level == DiagnosticStatus.ERROR and 'malformed wrench' in status.message
    assert values['last fault'].startswith('malformed wrench message: truncated')
    assert rh.wait_for(lambda: len(cell.compensated) == 50, 2.0)
    time.sleep(0.05)
    assert len(cell.compensated) == 50

    # A joint state in an unknown encapsulation: a joint-state problem, nothing reset.
    cell.joint_pub.publish(b'\x00\x05\x00\x00' + bytes(40))
    sent = cell.sent
    stamp = tn.feed_static(cell, stamp, 50, load)
    assert not any(cell.drain()[sent:])
    assert rh.wait_for(lambda: len(cell.compensated) == 100, 2.0)
    for msg in cell.compensated:
        force, torque = msg.wrench.force, msg.wrench.torque
        assert math.hypot(force.x, force.y, force.z) < 1e-6
        assert math.hypot(torque.x, torque.y, torque.z) < 1e-6
        assert msg.header.frame_id == 'ft_sensor'
    assert [rh.stamp_of(m) for m in cell.compensated] == pytest.approx(
        [tn.T0 + k * tn.DT for k in range(50)] + [stamp - (50 - k) * tn.DT for k in range(50)],
        abs=1e-9)
    status, values = cell.diagnostic_after(len(cell.diagnostics))
    assert 'malformed joint state' in values['last joint_states problem']


@PROPERTY
@given(stamp=stamps, frame_id=frame_ids, point=st.tuples(*[floats] * 3))
def test_point_stamped_serialization(stamp, frame_id, point):
    sec, nanosec = stamp
    reference = Writer('<')
    reference.header(sec, nanosec, frame_id)
    reference.put('3d', *point)
    ours = cdr.serialize_point_stamped(sec, nanosec, frame_id, point)
    assert ours == bytes(reference.data), 'not the plain CDR layout, padding zero'
    msg = PointStamped()
    msg.header.stamp = Time(sec=sec, nanosec=nanosec)
    msg.header.frame_id = frame_id
    msg.point.x, msg.point.y, msg.point.z = point
    assert len(ours) == len(serialize_message(msg))
    assert same_but_padding(serialize_message(msg), reference)
    back = deserialize_message(ours, PointStamped)
    assert (back.header.stamp.sec, back.header.stamp.nanosec, back.header.frame_id) == \
        (sec, nanosec, frame_id)
    assert same_floats((back.point.x, back.point.y, back.point.z), point)


def test_point_stamped_serialization_refuses_what_it_cannot_write():
    for args in ((1, 0, 'a\x00b', [0.0] * 3), (2 ** 31, 0, 'a', [0.0] * 3),
                 (1, 0, 'a', [0.0] * 6)):
        with pytest.raises(ValueError):
            cdr.serialize_point_stamped(*args)
