"""
Reading (and, for tests and benchmarks, writing) rosbag2 recordings of the detector's inputs.

The one reading path of every offline tool: a bag directory as ``ros2 bag record /wrench
/joint_states`` writes it (storage ``mcap`` or ``sqlite3``), read with ``rosbags`` (pure
Python: no ROS install needed). Messages come out in the bag's order (receive time), which
is the order the node would have handled them in. Every problem (no such bag, a topic
missing or of another type, a file cut mid-write) raises :class:`BagError` with one line
that says what is wrong.
"""

from dataclasses import dataclass
from pathlib import Path
from typing import Iterable, Optional, Sequence, Tuple, Union

import numpy as np

WRENCH_TYPE = 'geometry_msgs/msg/WrenchStamped'
JOINT_STATE_TYPE = 'sensor_msgs/msg/JointState'
WRENCH_TOPIC = '/wrench'
JOINT_STATES_TOPIC = '/joint_states'
STORAGES = ('mcap', 'sqlite3')


class BagError(ValueError):
    """A recording cannot be used; the message says why, in one line."""


@dataclass(frozen=True)
class WrenchSample:
    """
    One ``WrenchStamped`` message.

    Attributes
    ----------
    sec, nanosec : int
        Header stamp.
    frame_id : str
        Header frame.
    wrench : numpy.ndarray
        (6,) [force (N), moment (N m)] as read.

    """

    sec: int
    nanosec: int
    frame_id: str
    wrench: np.ndarray

    @property
    def stamp(self) -> float:
        """Header stamp in seconds, computed as the node does: sec + nanosec 1e-9."""
        return self.sec + self.nanosec * 1e-9


@dataclass(frozen=True)
class JointStateSample:
    """
    One ``JointState`` message.

    Attributes
    ----------
    sec, nanosec : int
        Header stamp.
    names : tuple of str
        Joint names, the message's order.
    positions, velocities : numpy.ndarray
        rad and rad/s in that order; velocities may be empty.

    """

    sec: int
    nanosec: int
    names: Tuple[str, ...]
    positions: np.ndarray
    velocities: np.ndarray

    @property
    def stamp(self) -> float:
        """Header stamp in seconds, computed as the node does: sec + nanosec 1e-9."""
        return self.sec + self.nanosec * 1e-9


Message = Union[WrenchSample, JointStateSample]


@dataclass(frozen=True)
class Recording:
    """
    The detector's two inputs from one bag.

    Attributes
    ----------
    path : str
        The bag.
    messages : tuple
        :class:`WrenchSample` and :class:`JointStateSample` in the bag's order.

    """

    path: str
    messages: Tuple[Message, ...]

    @property
    def wrenches(self) -> Tuple[WrenchSample, ...]:
        """Return the wrench messages, bag order."""
        return tuple(m for m in self.messages if isinstance(m, WrenchSample))

    @property
    def joint_states(self) -> Tuple[JointStateSample, ...]:
        """Return the joint-state messages, bag order."""
        return tuple(m for m in self.messages if isinstance(m, JointStateSample))

    def wrench_arrays(self) -> Tuple[np.ndarray, np.ndarray]:
        """
        Wrench stamps (m,) s and readings (m, 6) N and N m, sorted by stamp.

        Raises
        ------
        BagError
            No wrench message.

        """
        samples = self.wrenches
        if not samples:
            raise BagError(f'{self.path}: no wrench messages')
        stamps = np.array([s.stamp for s in samples])
        order = np.argsort(stamps, kind='stable')
        return stamps[order], np.array([s.wrench for s in samples])[order]

    def joint_arrays(self, joint_names: Sequence[str]) -> Tuple[np.ndarray, np.ndarray]:
        """
        Joint-state stamps (k,) s and positions (k, n) rad of ``joint_names``, sorted by stamp.

        Messages lacking one of the joints are skipped (another driver's joints on the same
        topic); other joints in a message are ignored, as the node does.

        Raises
        ------
        BagError
            No message names all of ``joint_names``.

        """
        stamps, rows = [], []
        seen = set()
        for sample in self.joint_states:
            seen.update(sample.names)
            index = {name: i for i, name in enumerate(sample.names)}
            if all(name in index for name in joint_names) \
                    and len(sample.positions) == len(sample.names):
                stamps.append(sample.stamp)
                rows.append([sample.positions[index[name]] for name in joint_names])
        if not stamps:
            missing = [name for name in joint_names if name not in seen]
            detail = (f'joints {missing} of the params file are in none of them'
                      if missing else 'none names all the joints with a position each')
            raise BagError(f'{self.path}: {len(self.joint_states)} joint-state messages, '
                           + detail)
        stamps = np.array(stamps)
        order = np.argsort(stamps, kind='stable')
        return stamps[order], np.array(rows, dtype=float)[order]


def _typestore():
    from rosbags.typesys import get_typestore, Stores

    return get_typestore(Stores.ROS2_JAZZY)


def read_bag(path, wrench_topic: str = WRENCH_TOPIC,
             joint_states_topic: str = JOINT_STATES_TOPIC) -> Recording:
    """
    Read the wrench and joint-state messages of a rosbag2 directory.

    Parameters
    ----------
    path : str or pathlib.Path
        The bag directory (with its ``metadata.yaml``).
    wrench_topic, joint_states_topic : str
        Topic names (``geometry_msgs/msg/WrenchStamped``, ``sensor_msgs/msg/JointState``).

    Raises
    ------
    BagError
        The bag cannot be read, a topic is missing or of another type, or it is empty.

    """
    from rosbags.highlevel import AnyReader

    path = Path(path)
    if not path.exists():
        raise BagError(f'{path}: no such bag')
    if path.is_dir() and not (path / 'metadata.yaml').exists():
        raise BagError(f'{path}: no metadata.yaml (a recording cut mid-write? '
                       '`ros2 bag reindex` rebuilds it)')
    wanted = {wrench_topic: WRENCH_TYPE, joint_states_topic: JOINT_STATE_TYPE}
    messages = []
    try:
        with AnyReader([path], default_typestore=_typestore()) as reader:
            connections = []
            for topic, msgtype in wanted.items():
                found = [c for c in reader.connections if c.topic == topic]
                if not found:
                    topics = sorted({c.topic for c in reader.connections})
                    raise BagError(f'{path}: no topic {topic} (the bag has {topics})')
                if any(c.msgtype != msgtype for c in found):
                    raise BagError(f'{path}: topic {topic} is {found[0].msgtype}, '
                                   f'expected {msgtype}')
                connections.extend(found)
            for connection, _, data in reader.messages(connections=connections):
                msg = reader.deserialize(data, connection.msgtype)
                if connection.topic == wrench_topic:
                    messages.append(_wrench(msg))
                else:
                    messages.append(_joint_state(msg))
    except BagError:
        raise
    except Exception as error:  # rosbags' and its storages' errors have no common base
        detail = ' '.join(str(error).split()) or type(error).__name__
        raise BagError(f'{path}: cannot be read ({detail}); a recording cut mid-write?'
                       ) from None
    for topic, kind in ((wrench_topic, WrenchSample), (joint_states_topic, JointStateSample)):
        if not any(isinstance(m, kind) for m in messages):
            raise BagError(f'{path}: topic {topic} has no messages')
    return Recording(path=str(path), messages=tuple(messages))


def _wrench(msg) -> WrenchSample:
    force, torque = msg.wrench.force, msg.wrench.torque
    return WrenchSample(sec=int(msg.header.stamp.sec), nanosec=int(msg.header.stamp.nanosec),
                        frame_id=str(msg.header.frame_id),
                        wrench=np.array([force.x, force.y, force.z,
                                         torque.x, torque.y, torque.z], dtype=float))


def _joint_state(msg) -> JointStateSample:
    stamp = msg.header.stamp
    return JointStateSample(sec=int(stamp.sec), nanosec=int(stamp.nanosec),
                            names=tuple(msg.name),
                            positions=np.asarray(msg.position, dtype=float),
                            velocities=np.asarray(msg.velocity, dtype=float))


def _split_stamp(stamp: float) -> Tuple[int, int]:
    sec = int(np.floor(stamp))
    nanosec = int(round((stamp - sec) * 1e9))
    if nanosec >= 1_000_000_000:
        sec, nanosec = sec + 1, nanosec - 1_000_000_000
    return sec, nanosec


def write_bag(path, events: Iterable[tuple], storage: str = 'mcap',
              frame_id: str = 'ft_sensor', wrench_topic: str = WRENCH_TOPIC,
              joint_states_topic: str = JOINT_STATES_TOPIC,
              time_offset: float = 0.0) -> Optional[int]:
    """
    Record events as ``ros2 bag record`` would (for tests, benchmarks and the demo).

    Parameters
    ----------
    path : str or pathlib.Path
        The bag directory to create (must not exist).
    events : iterable of tuple
        ``('joint_state', stamp, names, q, dq)`` (dq may be None) and
        ``('wrench', stamp, wrench, ...)`` in receive order, as
        :meth:`~collision_detector.sim.cell.SimulatedCell.run` yields them.
    storage : str
        ``'mcap'`` or ``'sqlite3'``.
    frame_id : str
        The wrenches' header frame.
    wrench_topic, joint_states_topic : str
        Topic names.
    time_offset : float
        Added to every stamp, s (a real clock's epoch).

    Returns
    -------
    int
        Number of messages written.

    """
    from rosbags.rosbag2 import StoragePlugin, Writer

    if storage not in STORAGES:
        raise ValueError(f'storage must be one of {STORAGES}, got {storage!r}')
    plugin = StoragePlugin.MCAP if storage == 'mcap' else StoragePlugin.SQLITE3
    store = _typestore()
    types = store.types
    header, time = types['std_msgs/msg/Header'], types['builtin_interfaces/msg/Time']
    vector, wrench_type = types['geometry_msgs/msg/Vector3'], types['geometry_msgs/msg/Wrench']
    count = 0
    with Writer(Path(path), version=9, storage_plugin=plugin) as writer:
        wrench_connection = writer.add_connection(wrench_topic, WRENCH_TYPE, typestore=store)
        joint_connection = writer.add_connection(joint_states_topic, JOINT_STATE_TYPE,
                                                 typestore=store)
        for event in events:
            stamp = event[1] + time_offset
            sec, nanosec = _split_stamp(stamp)
            head = header(stamp=time(sec=sec, nanosec=nanosec),
                          frame_id=frame_id if event[0] == 'wrench' else '')
            if event[0] == 'wrench':
                w = [float(x) for x in event[2]]
                msg = types[WRENCH_TYPE](header=head, wrench=wrench_type(
                    force=vector(x=w[0], y=w[1], z=w[2]),
                    torque=vector(x=w[3], y=w[4], z=w[5])))
                connection = wrench_connection
            else:
                velocities = [] if event[4] is None else event[4]
                msg = types[JOINT_STATE_TYPE](
                    header=head, name=list(event[2]),
                    position=np.asarray(event[3], dtype=np.float64),
                    velocity=np.asarray(velocities, dtype=np.float64),
                    effort=np.zeros(0, dtype=np.float64))
                connection = joint_connection
            writer.write(connection, sec * 1_000_000_000 + nanosec,
                         store.serialize_cdr(msg, connection.msgtype))
            count += 1
    return count
