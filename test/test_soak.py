"""
Soak: the simulated cell at 1 kHz and the detector, as two processes, for a long run.

Opt-in (marker ``soak``; skipped unless selected with ``-m soak``): ``scripts/soak.sh``, or
``scripts/test.sh -m soak``. The duration is ``SOAK_SECONDS`` (default 600 s).

The cell plays the seed's motion cycle without pushes (``pushes:=none``, endless); the
detector runs with the paper robot's params file. This process counts the wrenches the cell
publishes and the ``~/collision`` flags the detector publishes (one per wrench it takes),
samples the detector's resident memory every 10 s, and counts rising edges of the flag
after the warm-up: with no push, each is a false event. It asserts flat memory (growth
after the first minute under 10 MB: bounded buffers), under 0.1 % of the wrenches without
a flag (dropped) and no false event, and prints the figures.
"""

import os
from pathlib import Path
import signal
import subprocess
import sys
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import WrenchStamped
import numpy as np
import pytest
import rclpy
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy
import ros_helpers as rh
from std_msgs.msg import Bool

pytestmark = pytest.mark.soak

REPO_ROOT = Path(__file__).resolve().parent.parent
PAPER_ROBOT = REPO_ROOT / 'config' / 'paper_robot.yaml'
DOMAIN = rh.domain_id(4)
SAMPLE_PERIOD = 10.0  # s, between memory samples
WARM_UP = 10.0  # s after the first 'false' flag before false events count
MAX_GROWTH_KB = 10 * 1024
MAX_DROP_FRACTION = 0.001
RELIABLE = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)
PERIOD = 1e-3  # s, the cell's wrench period (1 kHz, no clock error)
LATE = 0.1  # s


@pytest.fixture(autouse=True)
def _opt_in(request):
    """Skip unless the soak was asked for with ``-m soak`` (it runs for minutes)."""
    expression = request.config.getoption('-m') or ''
    if 'soak' not in expression.replace('not soak', ''):
        pytest.skip('opt-in: run with -m soak (scripts/soak.sh)')


def rss_kb(pid: int) -> int:
    """Return a process's resident set size (VmRSS), kB."""
    for line in Path(f'/proc/{pid}/status').read_text().splitlines():
        if line.startswith('VmRSS:'):
            return int(line.split()[1])
    raise RuntimeError(f'no VmRSS for process {pid}')


class Counter:
    """Counts the wrenches, the flags and the flag's rising edges, from the subscriptions."""

    def __init__(self, node):
        self.lock = threading.Lock()
        self.wrenches = 0
        self.first_stamp = self.last_stamp = None
        self.flags = 0
        self.flags_true = 0
        self.false_events = []  # wall-clock times of rising edges after the warm-up
        self.calm_since = None  # wall clock of the first 'false' flag
        self.previous = True
        self.samples_processed = None
        self.late = 0  # wrenches arriving more than LATE s after their stamp
        self.worst_delay = 0.0
        node.create_subscription(WrenchStamped, '/wrench', self._wrench, RELIABLE)
        node.create_subscription(Bool, '/collision_detector/collision', self._flag, RELIABLE)
        node.create_subscription(DiagnosticArray, '/diagnostics', self._diagnostics, 100)

    def _wrench(self, msg):
        stamp = rh.stamp_of(msg)
        # The cell stamps with the system clock when a sample is due: a late arrival means
        # the cell (or this monitor) was starved and published a backlog in a burst.
        delay = time.time() - stamp
        with self.lock:
            if delay > LATE:
                self.late += 1
            self.worst_delay = max(self.worst_delay, delay)
            self.wrenches += 1
            if self.first_stamp is None:
                self.first_stamp = stamp
            self.last_stamp = stamp

    def _flag(self, msg):
        now = time.monotonic()
        with self.lock:
            self.flags += 1
            if msg.data:
                self.flags_true += 1
            if not msg.data and self.calm_since is None:
                self.calm_since = now
            warm = self.calm_since is not None and now - self.calm_since > WARM_UP
            if msg.data and not self.previous and warm:
                self.false_events.append(now)
            self.previous = msg.data

    def _diagnostics(self, msg):
        for status in msg.status:
            values = {entry.key: entry.value for entry in status.values}
            if 'samples processed' in values:
                self.samples_processed = int(values['samples processed'])

    def snapshot(self):
        """Return (wrenches, flags, newest wrench stamp) counted so far."""
        with self.lock:
            return self.wrenches, self.flags, self.last_stamp


def _start(args, env, log):
    return subprocess.Popen([sys.executable, '-m'] + args, env=env, stdout=log,
                            stderr=subprocess.STDOUT)


def _stop(process):
    if process.poll() is None:
        process.send_signal(signal.SIGINT)
        try:
            process.wait(timeout=10.0)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def _tail(path, lines=20):
    return '\n'.join(Path(path).read_text(errors='replace').splitlines()[-lines:])


def test_soak_memory_drops_and_false_events(tmp_path):
    duration = float(os.environ.get('SOAK_SECONDS', '600'))
    env = rh.isolate(DOMAIN)
    env['PYTHONPATH'] = os.pathsep.join(
        p for p in (str(REPO_ROOT), env.get('PYTHONPATH', '')) if p)
    env['PYTHONUNBUFFERED'] = '1'
    detector_log, cell_log = tmp_path / 'detector.log', tmp_path / 'cell.log'
    with rh.ros_context(DOMAIN) as context:
        node = rclpy.create_node('soak_monitor', context=context)
        counter = Counter(node)
        spinner = rh.Spinner(context, [node])
        detector = cell = None
        try:
            with open(detector_log, 'w') as log:
                detector = _start(['collision_detector.ros.node', '--ros-args', '--params-file',
                                   str(PAPER_ROBOT)], env, log)
            assert rh.wait_for(lambda: node.count_publishers(
                '/collision_detector/collision') > 0, 30.0), _tail(detector_log)
            with open(cell_log, 'w') as log:
                cell = _start(['collision_detector.sim.cell_node', '--ros-args', '-p',
                               f'robot_file:={PAPER_ROBOT}', '-p', 'pushes:=none', '-p',
                               'cycles:=0'], env, log)
            assert rh.wait_for(lambda: counter.calm_since is not None, 30.0), \
                'the detector never judged a sample clear:\n' + _tail(detector_log)
            assert rh.wait_for(lambda: counter.last_stamp is not None, 30.0), \
                'no wrench reached this monitor:\n' + _tail(cell_log)

            started = time.monotonic()
            load_before = os.getloadavg()[0]
            memory = []  # (s since start, kB)
            counts = []  # (s since start, wrenches, flags)
            while True:
                elapsed = time.monotonic() - started
                memory.append((elapsed, rss_kb(detector.pid)))
                counts.append((elapsed,) + counter.snapshot())
                assert detector.poll() is None, 'the detector died:\n' + _tail(detector_log)
                assert cell.poll() is None, 'the cell died:\n' + _tail(cell_log)
                print(f'[soak] {elapsed:6.1f} s  detector RSS {memory[-1][1] / 1024:7.1f} MB  '
                      f'wrenches {counts[-1][1]}  flags {counts[-1][2]}  '
                      f'false events {len(counter.false_events)}', flush=True)
                if elapsed >= duration:
                    break
                time.sleep(min(SAMPLE_PERIOD, duration - elapsed + 0.01))
            _stop(cell)
            time.sleep(2.0)  # the detector takes what is still queued
            assert detector.poll() is None, 'the detector died:\n' + _tail(detector_log)
            final = counter.snapshot()
            processed = counter.samples_processed
            load_after = os.getloadavg()[0]
        finally:
            for process in (cell, detector):
                if process is not None:
                    _stop(process)
            spinner.shutdown()

    # Counted from the measurement's start (both counters read at the same instant) to
    # the end, after the cell stopped and the detector flushed. What the cell published
    # follows from the stamps (the monitor may miss some itself).
    wrenches = int(round((final[2] - counts[0][3]) / PERIOD))
    received = final[0] - counts[0][1]
    flags = final[1] - counts[0][2]
    drops = wrenches - flags
    baseline_at = min(60.0, duration / 2.0)
    baseline = [kb for t, kb in memory if t >= baseline_at][0]
    rss = np.array([kb for _, kb in memory])
    growth = int(rss[-1]) - baseline
    summary = {
        'duration (s)': round(memory[-1][0], 1),
        'detector RSS start / after 1 min / end / max (MB)': '{:.1f} / {:.1f} / {:.1f} / {:.1f}'
        .format(rss[0] / 1024, baseline / 1024, rss[-1] / 1024, rss.max() / 1024),
        'RSS growth after the first minute (MB)': round(growth / 1024, 2),
        'wrenches published in the window (from the stamps)': wrenches,
        'wrenches received by this monitor': received,
        f'wrenches arriving > {LATE} s after their stamp (cell starved)': counter.late,
        'worst wrench delay (s)': round(counter.worst_delay, 3),
        '~/collision flags received in the window': flags,
        'drops (wrenches without a flag)': drops,
        'drop fraction (%)': round(100.0 * drops / max(wrenches, 1), 4),
        'detector samples processed (diagnostics)': processed,
        'flags true after the start (fail-safe warm-up included)': counter.flags_true,
        'false collision events after the warm-up': len(counter.false_events),
        'load average (1 min) at start / end': f'{load_before:.2f} / {load_after:.2f}',
    }
    print('\n[soak] figures:')
    for key, value in summary.items():
        print(f'[soak]   {key}: {value}')
    warnings = [line for line in Path(detector_log).read_text(errors='replace').splitlines()
                if '[WARN]' in line or '[ERROR]' in line]
    print(f'[soak] detector warnings ({len(warnings)}, throttled):')
    for line in warnings[:10]:
        print(f'[soak]   {line}')

    assert wrenches > 0.9 * duration / PERIOD, f'the cell published only {wrenches} wrenches'
    assert growth < MAX_GROWTH_KB, f'detector RSS grew {growth / 1024:.1f} MB after 1 min'
    assert drops <= MAX_DROP_FRACTION * wrenches, \
        f'{drops} of {wrenches} wrenches without a ~/collision flag'
    assert not counter.false_events, f'{len(counter.false_events)} false collision events'
