"""
The detector over a recording: the node's :class:`~.pipeline.Pipeline`, fed as the node feeds it.

:func:`replay` hands the bag's messages to one pipeline in the order the node handles them,
joint states through ``add_joint_state`` and ``settle``, wrenches through ``process``, with
the stamps and values the node would parse from the same messages, and pairs the settled
compensated wrenches with their samples as the node does before publishing them; its rows
are therefore what the node publishes: the flag for every wrench sample, its compensated
wrench where the node publishes one (the settled one, once joint states cover the sample),
the contact point while a collision is active. :func:`events` condenses them into
collision events; :func:`write_csv` writes the contract's CSV and :func:`plot` the trace
picture.

The node handles a message when it arrives while it keeps up (the bag's order: ``queued``
False), but when it drains a backlog (after a stall, a burst, or a bag played faster than
it judges) it takes each wrench after the queued joint states stamped up to
:data:`JOINTS_AHEAD` past it (``queued`` True). The two orders give the same settled
compensated wrench for every sample both publish one for; the flag and the contact point
of a sample can differ: its immediate prediction is extrapolated from the newest joint
state in the first case and interpolated between the two around its stamp in the second,
more of the settled samples have been judged when it is, and the point is placed at the
newest joint state's pose. What neither models, as it depends on the wall clock: a sample
that waited longer than the node's stale limit is flagged unsafe unjudged, and a wake-up
whose work budget runs out in the middle of the joint states a wrench needs judges that
wrench with fewer of them.
"""

from collections import deque
from dataclasses import dataclass
from typing import Optional, Sequence, Tuple

import numpy as np

from .bag import JointStateSample, Recording
from .pipeline import Pipeline, SampleResult

# s; a node draining a backlog takes the queued joint states up to this far past the wrench
# it judges next (the settled look-ahead and any clock offset between the streams).
JOINTS_AHEAD = 0.1
CSV_HEADER = ('stamp', 'fx', 'fy', 'fz', 'mx', 'my', 'mz', 'collision', 'px', 'py', 'pz')


@dataclass(frozen=True)
class Row:
    """
    What the node publishes for one wrench sample.

    Attributes
    ----------
    sec, nanosec : int
        The sample's header stamp.
    result : SampleResult
        The pipeline's immediate judgement (flag, thresholds, contact, fault).
    active : bool
        Whether a collision is active after it (the flag also rises for unknown state,
        fail-safe; this does not).
    compensated : numpy.ndarray or None
        (6,) what ``~/compensated_wrench`` publishes for it, N and N m: its settled
        compensated wrench; None where the node publishes none (a fault, or the recording
        ended before joint states covered it).

    """

    sec: int
    nanosec: int
    result: SampleResult
    active: bool
    compensated: Optional[np.ndarray] = None

    @property
    def stamp(self) -> float:
        """Header stamp, s (sec + nanosec 1e-9)."""
        return self.sec + self.nanosec * 1e-9


@dataclass(frozen=True)
class Event:
    """
    One collision: from the flag's rise to its fall.

    Attributes
    ----------
    start : float
        Stamp of the first flagged sample, s.
    end : float or None
        Stamp of the first sample after it no longer flagged, s (None: still active when
        the recording ends).
    peak_force : float
        Largest compensated force magnitude during it, N.
    point : numpy.ndarray or None
        (3,) the last contact point estimated during it, sensor frame, m.

    """

    start: float
    end: Optional[float]
    peak_force: float
    point: Optional[np.ndarray]


def replay(recording: Recording, pipeline: Pipeline, queued: bool = False) -> Tuple[Row, ...]:
    """
    Run the recording through the pipeline, message by message as the node handles them.

    Parameters
    ----------
    recording : Recording
        The bag's messages.
    pipeline : Pipeline
        A fresh detector.
    queued : bool
        False: in the bag's order (the node keeping up); True: as the node drains a
        backlog, each wrench after the joint states stamped up to :data:`JOINTS_AHEAD`
        past it (module docstring).

    Returns
    -------
    tuple of Row
        One per wrench message, in order.

    """
    judged = []
    published = {}
    # The node's pairing of settled wrenches with the samples they belong to.
    headers: deque = deque(maxlen=2 * pipeline.config.max_pending)

    def publish(settled):
        for stamp, compensated in settled:
            while headers and headers[0][0] < stamp:
                headers.popleft()
            if headers and headers[0][0] == stamp:
                published[headers.popleft()[1]] = compensated

    def add(message):
        pipeline.add_joint_state(message.stamp, message.names, message.positions,
                                 message.velocities)
        publish(pipeline.settle())

    if queued:
        # Each topic's queue in the bag's order, as the node's two subscriptions hold them.
        joint_states = deque(m for m in recording.messages if isinstance(m, JointStateSample))
        order = [m for m in recording.messages if not isinstance(m, JointStateSample)]
    else:
        joint_states, order = deque(), recording.messages
    for message in order:
        if isinstance(message, JointStateSample):
            add(message)
            continue
        while joint_states and joint_states[0].stamp <= message.stamp + JOINTS_AHEAD:
            add(joint_states.popleft())
        result = pipeline.process(message.stamp, message.wrench, message.frame_id)
        if result.compensated is not None:
            headers.append((message.stamp, len(judged)))
        publish(result.settled)
        judged.append((message, result, pipeline.collision))
    while joint_states:
        add(joint_states.popleft())
    return tuple(Row(sec=message.sec, nanosec=message.nanosec, result=result, active=active,
                     compensated=published.get(k))
                 for k, (message, result, active) in enumerate(judged))


def events(rows: Sequence[Row]) -> Tuple[Event, ...]:
    """Collision events of a replay: each run of samples with a collision active."""
    found = []
    start, peak, point = None, 0.0, None
    for row in rows:
        result = row.result
        if row.active:
            if start is None:
                start, peak, point = row.stamp, 0.0, None
            if row.compensated is not None:
                peak = max(peak, float(np.linalg.norm(row.compensated[:3])))
            if result.contact is not None:
                point = np.array(result.contact.point, dtype=float)
        elif start is not None:
            found.append(Event(start=start, end=row.stamp, peak_force=peak, point=point))
            start = None
    if start is not None:
        found.append(Event(start=start, end=None, peak_force=peak, point=point))
    return tuple(found)


def csv_rows(rows: Sequence[Row]):
    """Yield the contract's CSV lines (no header): empty fields where nothing is published."""
    for row in rows:
        result = row.result
        wrench = ([f'{v:.9g}' for v in row.compensated] if row.compensated is not None
                  else [''] * 6)
        point = ([f'{v:.9g}' for v in result.contact.point] if result.contact is not None
                 else [''] * 3)
        yield ','.join([f'{row.sec}.{row.nanosec:09d}', *wrench,
                        '1' if result.collision else '0', *point])


def write_csv(stream, rows: Sequence[Row]):
    """Write the CSV (header and one line per wrench sample) to an open text stream."""
    stream.write(','.join(CSV_HEADER) + '\n')
    for line in csv_rows(rows):
        stream.write(line + '\n')


def plot(path, rows: Sequence[Row], title: str = ''):
    """
    Save the trace picture: compensated force and moment with threshold bands, flag, contacts.

    Parameters
    ----------
    path : str or pathlib.Path
        PNG to write.
    rows : sequence of Row
        A replay.
    title : str
        Figure title.

    """
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    stamps = np.array([row.stamp for row in rows])
    t0 = stamps[0] if stamps.size else 0.0
    t = stamps - t0
    nan6 = np.full(6, np.nan)
    wrench = np.array([r.compensated if r.compensated is not None else nan6
                       for r in rows]).reshape(-1, 6)
    bands = np.array([r.result.thresholds if r.result.thresholds is not None else nan6
                      for r in rows]).reshape(-1, 6)
    flag = np.array([r.result.collision for r in rows], dtype=bool)
    points = np.array([r.result.contact.point if r.result.contact is not None
                       else np.full(3, np.nan) for r in rows]).reshape(-1, 3)
    figure, axes = plt.subplots(3, 1, sharex=True, figsize=(10, 8))
    colours = ('tab:red', 'tab:green', 'tab:blue')
    for panel, offset, unit in ((0, 0, 'force, N'), (1, 3, 'moment, N m')):
        ax = axes[panel]
        for k, (axis, colour) in enumerate(zip('xyz', colours)):
            ax.plot(t, wrench[:, offset + k], color=colour, lw=0.6,
                    label=('f' if offset == 0 else 'm') + axis)
            ax.fill_between(t, -bands[:, offset + k], bands[:, offset + k], color=colour,
                            alpha=0.08, lw=0)
        ax.set_ylabel(unit)
        ax.legend(loc='upper right', fontsize=8, ncol=3)
    for ax in axes:
        ax.fill_between(t, 0, 1, where=flag, transform=ax.get_xaxis_transform(),
                        color='0.5', alpha=0.2, lw=0)
    for k, (axis, colour) in enumerate(zip('xyz', colours)):
        axes[2].plot(t, points[:, k], '.', ms=1.5, color=colour, label='p' + axis)
    axes[2].set_ylabel('contact point, m')
    axes[2].legend(loc='upper right', fontsize=8, ncol=3)
    axes[2].set_xlabel(f's after {t0:.3f} s (grey: collision flag; bands: thresholds)')
    if title:
        figure.suptitle(title)
    figure.tight_layout()
    figure.savefig(path, dpi=110)
    plt.close(figure)
