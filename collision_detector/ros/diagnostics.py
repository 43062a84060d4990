"""
The node's ``/diagnostics`` status: what it counts between two reports, and the report.

diagnostic_updater is not on PyPI, so the ``DiagnosticArray`` is built here: one status
named :data:`NAME`, its level from what went wrong in the period (ERROR: faulted samples or
a stopped wrench stream; WARN: joint-state problems, a poorly conditioned contact point;
STALE: no wrench yet), and key/value pairs a user reads with ``ros2 topic echo``.
"""

from collections import deque
import time
from typing import List, Optional

from diagnostic_msgs.msg import DiagnosticArray
from diagnostic_msgs.msg import DiagnosticStatus
from diagnostic_msgs.msg import KeyValue
import numpy as np

NAME = 'collision_detector: detector'
# s; the wrench stream counts as stopped after max(this, 5 median sample periods).
WRENCH_STOP_AGE = 0.5


class Diagnostics:
    """Counters of one report period and the lasting facts a report shows."""

    def __init__(self):
        self.collisions = 0
        self.samples = 0
        self.input_frame = ''
        self.last_fault = ''
        self.last_joint_problem = ''
        self.last_contact = None
        self.faulted = False
        self._wrench_stamps = deque(maxlen=65)
        self._wrench_received: Optional[float] = None
        self._joints_received: Optional[float] = None
        self._start_period(time.monotonic())

    def _start_period(self, now: float):
        self._period_start = now
        self._wrenches = self._joints = self._faults = self._joint_problems = 0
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
            self._wrench_stamps.append(stamp)
            self.input_frame = frame_id
        self.faulted = fault is not None
        if self.faulted:
            self.last_fault = fault
            self._faults += 1

    def contact(self, contact):
        """Remember the latest contact estimate."""
        self.last_contact = contact
        if not contact.well_conditioned:
            self._poor = True

    def report(self, active: bool, bias: np.ndarray, hardware_id: str) -> DiagnosticArray:
        """Build the status of the period now ending and start a new period."""
        now = time.monotonic()
        elapsed = max(now - self._period_start, 1e-9)
        status = DiagnosticStatus(name=NAME, hardware_id=hardware_id or self.input_frame)
        errors: List[str] = []
        doubts: List[str] = []
        wrench_age = None if self._wrench_received is None else now - self._wrench_received
        stopped = False
        if wrench_age is not None:
            stop_age = WRENCH_STOP_AGE
            if len(self._wrench_stamps) >= 3:
                stop_age = max(stop_age, 5.0 * float(np.median(np.diff(self._wrench_stamps))))
            stopped = wrench_age > stop_age
            if stopped:
                errors.append(f'wrench stream stopped: no wrench for {wrench_age:.2f} s')
        if self._faults or self.faulted:
            errors.append(f'{self._faults} of {self._wrenches} wrench samples '
                          f'faulted in the last {elapsed:.1f} s, last: {self.last_fault}')
        if self._joint_problems:
            doubts.append(f'{self._joint_problems} joint states with problems, last: '
                          f'{self.last_joint_problem}')
        if self._poor:
            doubts.append('contact point poorly conditioned (not fixed along the line of '
                          'action)')
        if wrench_age is None:
            status.level, status.message = DiagnosticStatus.STALE, 'no wrench received yet'
        elif errors:
            status.level, status.message = DiagnosticStatus.ERROR, '; '.join(errors)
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
                         self._values(elapsed, now, wrench_age, state, bias)]
        self._start_period(now)
        return DiagnosticArray(status=[status])

    def _values(self, elapsed, now, wrench_age, state, bias):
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
            ('samples processed', str(self.samples)),
            ('bias (N, N m)', _vector(bias)),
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
