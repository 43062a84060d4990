"""
Soak: the simulated cell and the detector as two processes, under real timing and stress.

Opt-in (marker ``soak``; skipped unless selected with ``-m soak``): ``scripts/soak.sh``, or
``scripts/test.sh -m soak``. The duration is ``SOAK_SECONDS`` (default 600 s, at least
150 s).

The cell plays the seed's motion cycle with the ten Table 2 pushes (one per cycle, then
motion alone), wrenches at 1 kHz, joint states at 125 Hz published 10 ms after their stamp
(a UR-like driver that publishes late); the detector runs with the paper robot's params
file. Meanwhile this process

* runs a CPU hog on one core for a minute (from 20 s into the measurement);
* freezes the detector for 0.5 s (SIGSTOP, SIGCONT) at 50 s: 500 wrenches queue up and
  come as one burst;
* calls the detector's parameter service every second and ``~/tare`` once (at 100 s),
  and records every ``/diagnostics`` arrival;
* samples the detector's resident memory every 10 s.

The flags are not stamped, but the detector's stamped outputs tell which samples it judged
(``~/compensated_wrench``: one per sample judged) and which of them it judged in collision
(``~/contact_point``: one per sample while a collision is active and located); the cell's
ground truth tells which stamps are in contact. A false all-clear is a sample judged more
than 100 ms into a push of 20 N and more (time for the collision and its first estimate)
without a contact point. Asserted: the detector never dies (and exits 0 on SIGINT), no
false all-clear, every push detected, every service call answered, diagnostics
throughout, flat memory. Wrenches lost in the detector's input queue when it cannot keep
up (the machine is shared) and contact points outside any push (false collisions) are
counted and printed: the first measure the machine, the second the estimation under this
timing, not the failure handling.
"""

from collections import deque
import os
from pathlib import Path
import signal
import subprocess
import sys
import threading
import time

from diagnostic_msgs.msg import DiagnosticArray
from geometry_msgs.msg import PointStamped
from geometry_msgs.msg import WrenchStamped
import numpy as np
import pytest
import rclpy
from rclpy.parameter_client import AsyncParameterClient
from rclpy.qos import QoSProfile
from rclpy.qos import ReliabilityPolicy
import ros_helpers as rh
from std_msgs.msg import Bool
from std_srvs.srv import Trigger

pytestmark = pytest.mark.soak

REPO_ROOT = Path(__file__).resolve().parent.parent
PAPER_ROBOT = REPO_ROOT / 'config' / 'paper_robot.yaml'
DOMAIN = rh.domain_id(4)
SAMPLE_PERIOD = 10.0  # s, between memory samples
MAX_GROWTH_KB = 10 * 1024
PERIOD = 1e-3  # s, the cell's wrench period
HOG_AT, HOG_FOR = 20.0, 60.0  # s into the measurement
FREEZE_AT, FREEZE_FOR = 50.0, 0.5
TARE_AT = 100.0
SERVICE_TIMEOUT = 5.0  # s; a call not answered by then counts as not answered
LATENCY_ALLOWANCE = 0.1  # s into a push before a sample without contact point is a miss
PUSH_FORCE = 20.0  # N
RELIABLE = QoSProfile(depth=5000, reliability=ReliabilityPolicy.RELIABLE)
HOG = 'import os\nos.sched_setaffinity(0, {0})\nwhile True:\n    pass\n'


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


class Recorder:
    """Wrench and flag counts, stamps judged and located, ground truth, diagnostics."""

    def __init__(self, node):
        self.lock = threading.Lock()
        self.wrenches = 0
        self.flags = 0
        self.judged = set()  # µs stamps of the compensated wrenches
        self.located = set()  # µs stamps of the contact points
        self.contact = {}  # µs stamp -> |F| of the true external force, N
        self.diagnostics = []  # monotonic arrival times
        self.samples_processed = None
        self.load_values = {}
        node.create_subscription(WrenchStamped, '/wrench', self._wrench, RELIABLE)
        node.create_subscription(Bool, '/collision_detector/collision', self._flag, RELIABLE)
        node.create_subscription(WrenchStamped, '/collision_detector/compensated_wrench',
                                 self._judged, RELIABLE)
        node.create_subscription(PointStamped, '/collision_detector/contact_point',
                                 self._located, RELIABLE)
        node.create_subscription(WrenchStamped, '/simulated_cell/ground_truth', self._truth,
                                 RELIABLE)
        node.create_subscription(DiagnosticArray, '/diagnostics', self._diagnostics, 100)

    def _wrench(self, msg):
        with self.lock:
            self.wrenches += 1

    def _flag(self, msg):
        with self.lock:
            self.flags += 1

    def _judged(self, msg):
        with self.lock:
            self.judged.add(round(rh.stamp_of(msg) * 1e6))

    def _located(self, msg):
        with self.lock:
            self.located.add(round(rh.stamp_of(msg) * 1e6))

    def _truth(self, msg):
        force = msg.wrench.force
        magnitude = float(np.linalg.norm([force.x, force.y, force.z]))
        if magnitude > 0.0:
            with self.lock:
                self.contact[round(rh.stamp_of(msg) * 1e6)] = magnitude

    def _diagnostics(self, msg):
        with self.lock:
            self.diagnostics.append(time.monotonic())
            for status in msg.status:
                values = {entry.key: entry.value for entry in status.values}
                if 'samples processed' in values:
                    self.samples_processed = int(values['samples processed'])
                if status.name.endswith(': load'):
                    self.load_values = values

    def counts(self):
        with self.lock:
            return self.wrenches, self.flags


class ServiceProbe:
    """Calls the detector's parameter service every second; records each response time."""

    def __init__(self, node):
        self.client = AsyncParameterClient(node, '/collision_detector')
        self.times = []  # s per answered call
        self.unanswered = 0
        self.stop = threading.Event()
        self.thread = threading.Thread(target=self._run, daemon=True)
        self.thread.start()

    def _run(self):
        while not self.stop.wait(1.0):
            started = time.monotonic()
            future = self.client.get_parameters(['detection.force_threshold'])
            if rh.wait_for(future.done, SERVICE_TIMEOUT, 0.002):
                self.times.append(time.monotonic() - started)
            else:
                self.unanswered += 1

    def end(self):
        self.stop.set()
        self.thread.join()


def _start(args, env, log):
    return subprocess.Popen([sys.executable] + args, env=env, stdout=log,
                            stderr=subprocess.STDOUT)


def _stop(process):
    if process.poll() is None:
        process.send_signal(signal.SIGINT)
        try:
            process.wait(timeout=10.0)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()
    return process.returncode


def _tail(path, lines=20):
    return '\n'.join(Path(path).read_text(errors='replace').splitlines()[-lines:])


def judge(judged, located, contact):
    """
    Judge the detector's located samples against the ground truth (µs stamps).

    Returns
    -------
    dict
        Pushes seen and detected (some sample of it located), samples judged more than
        ``LATENCY_ALLOWANCE`` into a push of ``PUSH_FORCE`` or more, false all-clears among
        them (judged but not located), and located samples more than 0.5 s away from any
        contact (false collisions).

    """
    stamps = np.array(sorted(contact))
    pushes = np.split(stamps, np.flatnonzero(np.diff(stamps) > 2000) + 1) if len(stamps) else []
    checked = false_all_clears = detected = 0
    for push in pushes:
        detected += any(stamp in located for stamp in push)
        for stamp in push:
            late = stamp - push[0] > LATENCY_ALLOWANCE * 1e6
            if late and contact[stamp] >= PUSH_FORCE and stamp in judged:
                checked += 1
                false_all_clears += stamp not in located
    spans = [(push[0] - 500_000, push[-1] + 500_000) for push in pushes]
    outside = sum(not any(a <= stamp <= b for a, b in spans) for stamp in located)
    return {'pushes': len(pushes), 'detected': detected, 'checked': checked,
            'false_all_clears': false_all_clears, 'located_outside': outside}


def test_soak_stress(tmp_path):
    duration = max(150.0, float(os.environ.get('SOAK_SECONDS', '600')))
    env = rh.isolate(DOMAIN)
    env['PYTHONPATH'] = os.pathsep.join(
        p for p in (str(REPO_ROOT), env.get('PYTHONPATH', '')) if p)
    env['PYTHONUNBUFFERED'] = '1'
    detector_log, cell_log = tmp_path / 'detector.log', tmp_path / 'cell.log'
    with rh.ros_context(DOMAIN) as context:
        node = rclpy.create_node('soak_monitor', context=context)
        recorder = Recorder(node)
        tare_client = node.create_client(Trigger, '/collision_detector/tare')
        spinner = rh.Spinner(context, [node])
        detector = cell = hog = probe = None
        tare_answer = None
        try:
            with open(detector_log, 'w') as log:
                detector = _start(['-m', 'collision_detector.ros.node', '--ros-args',
                                   '--params-file', str(PAPER_ROBOT)], env, log)
            assert rh.wait_for(lambda: node.count_publishers(
                '/collision_detector/collision') > 0, 30.0), _tail(detector_log)
            assert tare_client.wait_for_service(timeout_sec=30.0)
            with open(cell_log, 'w') as log:
                cell = _start(['-m', 'collision_detector.sim.cell_node', '--ros-args',
                               '-p', f'robot_file:={PAPER_ROBOT}', '-p', 'pushes:=table2',
                               '-p', 'cycles:=0', '-p', 'joint_state_rate:=125.0',
                               '-p', 'joint_state_lag:=0.01'], env, log)
            assert rh.wait_for(lambda: recorder.counts()[1] > 1000, 60.0), \
                'the detector judged no samples:\n' + _tail(detector_log) + _tail(cell_log)
            probe = ServiceProbe(node)
            started = time.monotonic()
            at_start = recorder.counts()
            memory = []  # (s since start, kB)
            events = deque([(HOG_AT, 'hog'), (HOG_AT + HOG_FOR, 'hog end'),
                            (FREEZE_AT, 'freeze'), (TARE_AT, 'tare')])
            events = deque(sorted(events))
            next_memory = 0.0
            while True:
                elapsed = time.monotonic() - started
                assert detector.poll() is None, 'the detector died:\n' + _tail(detector_log)
                assert cell.poll() is None, 'the cell died:\n' + _tail(cell_log)
                if elapsed >= next_memory:
                    memory.append((elapsed, rss_kb(detector.pid)))
                    wrenches, flags = recorder.counts()
                    print(f'[soak] {elapsed:6.1f} s  detector RSS {memory[-1][1] / 1024:6.1f} '
                          f'MB  wrenches {wrenches}  flags {flags}', flush=True)
                    next_memory += SAMPLE_PERIOD
                if events and elapsed >= events[0][0]:
                    _, what = events.popleft()
                    print(f'[soak] {elapsed:6.1f} s  {what}', flush=True)
                    if what == 'hog':
                        hog = subprocess.Popen([sys.executable, '-c', HOG])
                    elif what == 'hog end':
                        hog.kill()
                        hog.wait()
                        hog = None
                    elif what == 'freeze':
                        detector.send_signal(signal.SIGSTOP)
                        time.sleep(FREEZE_FOR)
                        detector.send_signal(signal.SIGCONT)
                    else:
                        future = tare_client.call_async(Trigger.Request())
                        assert rh.wait_for(future.done, 30.0), '~/tare not answered'
                        tare_answer = future.result()
                if elapsed >= duration:
                    break
                time.sleep(0.05)
            probe.end()
            _stop(cell)
            time.sleep(2.0)  # the detector takes what is still queued
            assert detector.poll() is None, 'the detector died:\n' + _tail(detector_log)
            wrenches, flags = recorder.counts()
            exit_status = _stop(detector)
        finally:
            for process in (hog, cell, detector):
                if process is not None and process.poll() is None:
                    process.kill()
                    process.wait()
            if probe is not None:
                probe.end()
            spinner.shutdown()

    with recorder.lock:
        verdict = judge(recorder.judged, recorder.located, recorder.contact)
        arrivals = np.array(recorder.diagnostics)
        load_values = dict(recorder.load_values)
    window = arrivals[arrivals >= started]
    diagnostics_gap = float(np.diff(window).max()) if len(window) > 1 else float('inf')
    baseline_at = min(60.0, duration / 2.0)
    baseline = [kb for t, kb in memory if t >= baseline_at][0]
    rss = np.array([kb for _, kb in memory])
    growth = int(rss[-1]) - baseline
    # Over the measurement (a few flags may be in flight when it starts).
    drops = (wrenches - at_start[0]) - (flags - at_start[1])
    summary = {
        'duration (s)': round(memory[-1][0], 1),
        'detector exit status on SIGINT': exit_status,
        'detector RSS start / after 1 min / end / max (MB)': '{:.1f} / {:.1f} / {:.1f} / {:.1f}'
        .format(rss[0] / 1024, baseline / 1024, rss[-1] / 1024, rss.max() / 1024),
        'RSS growth after the first minute (MB)': round(growth / 1024, 2),
        'wrenches received by this monitor': wrenches,
        '~/collision flags received': flags,
        'wrenches without a flag in the measurement (lost in the input queue)': drops,
        'pushes seen / detected': f"{verdict['pushes']} / {verdict['detected']}",
        f'samples judged > {LATENCY_ALLOWANCE * 1e3:.0f} ms into a push of >= '
        f'{PUSH_FORCE:.0f} N': verdict['checked'],
        'false all-clears among them': verdict['false_all_clears'],
        'samples located > 0.5 s from any contact (false collisions)':
            verdict['located_outside'],
        'parameter calls answered / unanswered': f'{len(probe.times)} / {probe.unanswered}',
        'parameter call response median / max (s)': '{:.3f} / {:.3f}'.format(
            float(np.median(probe.times)), float(np.max(probe.times))),
        '~/tare answer': None if tare_answer is None else
        f'{tare_answer.success}: {tare_answer.message}',
        'largest gap between /diagnostics (s)': round(diagnostics_gap, 2),
        'detector samples processed (diagnostics)': recorder.samples_processed,
        'load status at the end': load_values,
    }
    print('\n[soak] figures:')
    for key, value in summary.items():
        print(f'[soak]   {key}: {value}')
    warnings = [line for line in Path(detector_log).read_text(errors='replace').splitlines()
                if '[WARN]' in line or '[ERROR]' in line]
    print(f'[soak] detector warnings ({len(warnings)}, throttled):')
    for line in warnings[:12]:
        print(f'[soak]   {line}')

    assert exit_status == 0, _tail(detector_log)
    assert wrenches > 0.9 * duration / PERIOD, f'the cell published only {wrenches} wrenches'
    assert verdict['pushes'] >= 1 and verdict['detected'] == verdict['pushes'], verdict
    assert verdict['checked'] > 0
    assert verdict['false_all_clears'] == 0, verdict
    assert probe.unanswered == 0 and tare_answer is not None
    assert diagnostics_gap < 5.0, f'/diagnostics stopped for {diagnostics_gap:.1f} s'
    assert growth < MAX_GROWTH_KB, f'detector RSS grew {growth / 1024:.1f} MB after 1 min'
