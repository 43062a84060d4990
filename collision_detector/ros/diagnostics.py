"""
The node's ``/diagnostics`` status: what it counts between two reports, and the report.

diagnostic_updater is not on PyPI, so the ``DiagnosticArray`` is built here, with two
statuses and key/value pairs a user reads with ``ros2 topic echo``:

* :data:`NAME`, the detection: its level from what went wrong in the period (ERROR:
  faulted samples, unexpected errors caught or a stopped wrench stream; WARN: joint-state
  problems, a poorly conditioned contact point, joint states where the motion broke the
  declared jerk bound (:func:`jerk_text`); STALE: no wrench yet);
* :data:`LOAD_NAME`, how the node keeps up with its input (WARN: samples judged late, the
  node falling behind), apart because it depends on the machine, not on the input.
"""

from collections import deque
from dataclasses import dataclass
import time
from typing import List, Optional

from diagnostic_msgs.msg import DiagnosticArray
from diagnostic_msgs.msg import DiagnosticStatus
from diagnostic_msgs.msg import KeyValue
import numpy as np

from ..pipeline import JerkReport

NAME = 'collision_detector: detector'
LOAD_NAME = 'collision_detector: load'
# s; the wrench stream counts as stopped after max(this, 5 median sample periods).
WRENCH_STOP_AGE = 0.5
# A stamp gap longer than this many sample periods counts the samples missing in it.
GAP_PERIODS = 1.5


@dataclass(frozen=True)
class Load:
    """
    How the node keeps up with its input, as the report shows it.

    Attributes
    ----------
    cut_short : int
        Wake-ups, since the start, that ended on the work budget with input still queued.
    late : int
        Samples, since the start, judged later than the node's lag bound.
    stale : int
        Samples, since the start, that waited so long they were flagged unsafe unjudged.
    worst_lag : float
        s, the largest lag behind the input in the period.
    late_after : float
        s, the lag bound.

    """

    cut_short: int = 0
    late: int = 0
    stale: int = 0
    worst_lag: float = 0.0
    late_after: float = float('inf')


class Diagnostics:
    """Counters of one report period and the lasting facts a report shows."""

    def __init__(self):
        self.collisions = 0
        self.samples = 0
        self.input_frame = ''
        self.last_fault = ''
        self.last_joint_problem = ''
        self.last_contact = None
        self.payload = 'none'
        self.joint_names: tuple = ()
        self.jerk_breaches = 0  # joint states beyond the jerk bound since the start
        self.jerk_doubt: Optional[str] = None  # the last report's jerk_text, if any
        self.faulted = False
        self.errors = 0
        self.last_error = ''
        self.deadlines_missed = 0  # ~/collision's offered deadline, as DDS counts it
        self.dropped = 0
        self._period: Optional[float] = None
        self._late_seen = self._cut_short_seen = 0  # the Load counts at the last report
        self._wrench_stamps = deque(maxlen=65)
        self._wrench_received: Optional[float] = None
        self._joints_received: Optional[float] = None
        self._start_period(time.monotonic())

    def _start_period(self, now: float):
        self._period_start = now
        self._wrenches = self._joints = self._faults = self._joint_problems = 0
        self._errors = 0
        self._poor = False

    def joint_state(self, problem: Optional[str]):
        """Count a joint-state message and what was wrong with it."""
        self._joints_received = time.monotonic()
        self._joints += 1
        if problem is not None:
            self.last_joint_problem = problem
            self._joint_problems += 1

    def wrench(self, stamp: Optional[float], frame_id: str, fault: Optional[str]):
        """Count a wrench message (stamp None: unparsable) and its fault."""
        self.samples += 1
        self._wrenches += 1
        self._wrench_received = time.monotonic()
        if stamp is not None:
            stamps, period = self._wrench_stamps, self._period
            if stamps and period is not None and stamp - stamps[-1] > GAP_PERIODS * period:
                # Samples lost on the way (the input queue overflowed, the sensor skipped).
                self.dropped += round((stamp - stamps[-1]) / period) - 1
            stamps.append(stamp)
            self.input_frame = frame_id
        self.faulted = fault is not None
        if self.faulted:
            self.last_fault = fault
            self._faults += 1

    def error(self, message: str):
        """Count an unexpected error caught at the callback boundary."""
        self.errors += 1
        self._errors += 1
        self.last_error = message

    def contact(self, contact):
        """Remember the latest contact estimate."""
        self.last_contact = contact
        if not contact.well_conditioned:
            self._poor = True

    def report(self, active: bool, bias: np.ndarray, hardware_id: str,
               load: Load = Load(), jerk: Optional[JerkReport] = None
               ) -> DiagnosticArray:
        """Build the status of the period now ending and start a new period."""
        now = time.monotonic()
        elapsed = max(now - self._period_start, 1e-9)
        status = DiagnosticStatus(name=NAME, hardware_id=hardware_id or self.input_frame)
        errors: List[str] = []
        doubts: List[str] = []
        wrench_age = None if self._wrench_received is None else now - self._wrench_received
        stopped = False
        if len(self._wrench_stamps) >= 3:
            self._period = float(np.median(np.diff(self._wrench_stamps)))
        if wrench_age is not None:
            stop_age = WRENCH_STOP_AGE
            if self._period is not None:
                stop_age = max(stop_age, 5.0 * self._period)
            stopped = wrench_age > stop_age
            if stopped:
                errors.append(f'wrench stream stopped: no wrench for {wrench_age:.2f} s')
        if self._faults or self.faulted:
            errors.append(f'{self._faults} of {self._wrenches} wrench samples '
                          f'faulted in the last {elapsed:.1f} s, last: {self.last_fault}')
        if self._errors:
            errors.append(f'{self._errors} unexpected errors caught in the last {elapsed:.1f} '
                          f's (samples judged unsafe), last: {self.last_error}')
        if self._joint_problems:
            doubts.append(f'{self._joint_problems} joint states with problems, last: '
                          f'{self.last_joint_problem}')
        self.jerk_doubt = None if jerk is None else jerk_text(jerk, self.joint_names)
        if jerk is not None:
            self.jerk_breaches += jerk.beyond
        if self.jerk_doubt is not None:
            doubts.append(self.jerk_doubt)
        if self._poor:
            doubts.append('contact point poorly conditioned (not fixed along the line of '
                          'action)')
        if errors:
            status.level, status.message = DiagnosticStatus.ERROR, '; '.join(errors)
        elif wrench_age is None:
            status.level, status.message = DiagnosticStatus.STALE, 'no wrench received yet'
        elif doubts:
            status.level, status.message = DiagnosticStatus.WARN, '; '.join(doubts)
        else:
            status.level = DiagnosticStatus.OK
            status.message = 'collision' if active else 'clear'
        if self.faulted or stopped:
            state = 'fault'
        else:
            state = 'collision' if active else 'clear'
        status.values = [KeyValue(key=key, value=value) for key, value in
                         self._values(elapsed, now, wrench_age, state, bias, jerk)]
        load_status = self._load_status(load, status.hardware_id)
        self._start_period(now)
        return DiagnosticArray(status=[status, load_status])

    def _load_status(self, load: Load, hardware_id: str) -> DiagnosticStatus:
        late, cut_short = load.late - self._late_seen, load.cut_short - self._cut_short_seen
        self._late_seen, self._cut_short_seen = load.late, load.cut_short
        status = DiagnosticStatus(name=LOAD_NAME, hardware_id=hardware_id,
                                  level=DiagnosticStatus.OK, message='keeping up')
        if late:
            status.level = DiagnosticStatus.WARN
            status.message = (f'falling behind the input: {late} samples judged more than '
                              f'{load.late_after * 1e3:.0f} ms after their arrival (worst '
                              f'{load.worst_lag * 1e3:.0f} ms), {cut_short} wake-ups left '
                              'input queued')
        status.values = [KeyValue(key=key, value=value) for key, value in (
            ('worst lag behind the input (s)', f'{load.worst_lag:.3f}'),
            ('late samples', str(load.late)),
            ('stale samples (flagged unsafe unjudged)', str(load.stale)),
            ('wake-ups cut short (input left queued)', str(load.cut_short)),
            ('wake-ups cut short in the period', str(cut_short)),
            ('dropped samples (stamp gaps)', str(self.dropped)),
            ('~/collision deadlines missed', str(self.deadlines_missed)),
        )]
        return status

    def _values(self, elapsed, now, wrench_age, state, bias, jerk):
        def age(value):
            return 'never' if value is None else f'{value:.3f}'

        contact = self.last_contact
        entries = [
            ('wrench rate (Hz)', f'{self._wrenches / elapsed:.1f}'),
            ('joint_states rate (Hz)', f'{self._joints / elapsed:.1f}'),
            ('wrench age (s)', age(wrench_age)),
            ('joint_states age (s)', age(
                None if self._joints_received is None else now - self._joints_received)),
            ('state', state),
            ('last fault', self.last_fault or 'none'),
            ('last joint_states problem', self.last_joint_problem or 'none'),
            ('collision count', str(self.collisions)),
            ('unexpected errors', str(self.errors)),
            ('last unexpected error', self.last_error or 'none'),
            ('samples processed', str(self.samples)),
            ('bias (N, N m)', _vector(bias)),
            ('payload in use', self.payload),
            ('joint states beyond the jerk bound', str(self.jerk_breaches)),
            ('worst joint acceleration disagreement / bound (period)',
             'none' if jerk is None or not jerk.checked else f'{jerk.worst_ratio:.3g}'),
        ]
        if contact is None:
            entries.append(('last contact point (m)', 'none'))
        else:
            entries += [
                ('last contact point (m)', _vector(contact.point)),
                ('last contact link', str(contact.link)),
                ('last contact residual (N m)', f'{contact.residual:.4g}'),
                ('last contact conditioning', f'{contact.conditioning:.4g}'),
                ('last contact well_conditioned', str(contact.well_conditioned).lower()),
            ]
        return entries


def _vector(values) -> str:
    return '[' + ', '.join(f'{v:.4f}' for v in values) + ']'


def jerk_text(jerk: JerkReport, joint_names=()) -> Optional[str]:
    """
    Say that the motion broke the declared jerk bound in a period, None if it did not.

    ``joint_names`` name the joints by index (a joint without one goes by its index).
    """
    if not jerk.beyond:
        return None
    joint = jerk.worst_joint
    name = joint_names[joint] if 0 <= joint < len(joint_names) else f'joint {joint}'
    return (f'{jerk.beyond} of {jerk.checked} joint states beyond the declared jerk bound '
            f'(worst at {name}: causal and centred accelerations {jerk.worst_ratio:.2f} '
            "times their bounds apart), the immediate check's widening too narrow there: "
            'raise joint_state_max_jerk to the peak jerk of the motion, or check the encoder '
            'noise')


def payload_text(payload, frame: str) -> str:
    """Describe a payload as given (:class:`RigidBody` in ``frame``; '' the last link's)."""
    if payload.mass == 0.0:
        return 'none'
    inertia = payload.inertia[np.triu_indices(3)]
    return (f'{payload.mass:.4g} kg, centre of mass {_vector(payload.com)} m, inertia '
            f'{_vector(inertia)} kg m^2 in {frame or "the last link frame"}')
