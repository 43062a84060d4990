"""
The node over real DDS on localhost: drops, latency and CPU share at kHz rates, with pushes.

Each case runs three processes (``bench/dds_publisher.py``), all with
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and a ``ROS_DOMAIN_ID`` of this run's own:

- the detector, ``python -m collision_detector.ros.node --ros-args --params-file
  config/paper_robot.yaml``, from this tree or (side by side, ``baseline``) from a worktree
  of today's code; or the minimal relay (WrenchStamped in, the same out, ``rclpy.spin``);
  or the contract relay (what any node meeting the contract must do, without computation:
  both inputs taken as the detector takes them, one Bool and one WrenchStamped out per
  wrench, serialized as the detector does, waiting as the detector waits); or, at 1 kHz,
  the detector with its core stubbed (its own cost without the judgement) and the detector
  pinned to one CPU (``taskset -c``: all its threads on one core);
- the cell's driver: ``wrench`` at the case's rate and ``joint_states`` at 500 Hz, computed
  first, then published on the wall clock with the wall clock as header stamps; in the
  "pushes" cases with pushes of 20, 5 and 1 N in turn during the measurement;
- a receiver of ``~/compensated_wrench`` (matched to the publication by its header stamp:
  the end-to-end latency) and ``~/collision`` (one per processed wrench; its first true
  after a push's onset gives the latency from onset).

The driver warms up, pauses the wrenches briefly (the node's queue drains), then streams the
measured wrenches. This module samples the processes' CPU times from ``/proc`` meanwhile.
"""

import json
import os
from pathlib import Path
import pstats
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from typing import Optional

import numpy as np

from . import common, onset_floor

FULL = {'warm': 2.0, 'gap': 0.5, 'measure': 10.0, 'push_measure': {1000: 30.0},
        'rates': (1000, 5000, 7000), 'relay': True, 'profile': 1000}
QUICK = {'warm': 0.5, 'gap': 0.3, 'measure': 1.0, 'push_measure': {1000: 1.5},
         'rates': (1000,), 'relay': False, 'profile': None}
KEEP_UP_DROPS = 1.0  # %: a rate is sustained below this share of dropped wrenches
KEEP_UP_PUBLISHER = 0.98  # and when the driver achieved this share of the nominal rate
NODE_TOPICS = ('/collision_detector/compensated_wrench', '/collision_detector/collision')
RELAY_TOPIC = '/relay/out'
CONTRACT_TOPICS = ('/contract_relay/compensated_wrench', '/contract_relay/collision')
LABELS = {'node': 'node (this tree)', 'baseline': "node (today's code)",
          'relay': 'minimal rclpy relay', 'contract': 'contract relay',
          'framework': 'node, core stubbed', 'pinned': 'node pinned to one CPU'}
STOP_TIMEOUT = 5.0
ONSET_WINDOW = 0.1e9  # ns after a push's release within which its flag still counts
MAGNITUDES = (20.0, 5.0, 1.0)


def _domain(k: int) -> int:
    """
    Return the ROS_DOMAIN_ID of case k.

    ``COLLISION_DETECTOR_BENCH_DOMAIN_BASE`` set: base to base + 19 (runs side by side on
    one machine pick bases 20 apart, away from their tests' domains); else 120-169, from
    this process's id.
    """
    base = os.environ.get('COLLISION_DETECTOR_BENCH_DOMAIN_BASE')
    if base:
        return int(base) + k % 20
    return 120 + (os.getpid() + k) % 50


def _env(domain: int, root: Path) -> dict:
    env = dict(os.environ)
    env.update(ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_DOMAIN_ID=str(domain),
               PYTHONPATH=os.pathsep.join(filter(None, (str(root), env.get('PYTHONPATH')))),
               PYTHONUNBUFFERED='1')
    env.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
    env.pop('ROS_LOCALHOST_ONLY', None)
    return env


def _start(command, env, log: Path, cwd: Path = common.REPO_ROOT) -> subprocess.Popen:
    with open(log, 'wb') as stream:
        return subprocess.Popen(command, env=env, cwd=cwd, stdout=stream,
                                stderr=subprocess.STDOUT)


def _stop(process: subprocess.Popen):
    """End a process of ours: SIGINT, then kill after STOP_TIMEOUT."""
    if process.poll() is None:
        process.send_signal(signal.SIGINT)
        try:
            process.wait(STOP_TIMEOUT)
        except subprocess.TimeoutExpired:
            process.kill()
            process.wait()


def _ticks(pid: int, thread: Optional[int] = None) -> float:
    """Return the CPU time (user + system, s) a process (or one thread of it) used, /proc."""
    path = f'/proc/{pid}/stat' if thread is None else f'/proc/{pid}/task/{thread}/stat'
    try:
        with open(path, encoding='ascii') as stream:
            fields = stream.read().rsplit(')', 1)[1].split()
    except OSError:
        return float('nan')
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def _others_ticks(ours) -> dict:
    """Return the CPU time (s) of every other process on the machine, by pid."""
    ticks = {}
    for entry in os.listdir('/proc'):
        if entry.isdigit() and int(entry) not in ours:
            ticks[int(entry)] = _ticks(int(entry))
    return ticks


def _others_share(snapshots, window) -> float:
    """Return the CPU use of the other processes over the window, % of one core."""
    before = [s for s in snapshots if s[0] <= window[0]]
    after = [s for s in snapshots if s[0] >= window[1]]
    if not before or not after:
        return float('nan')
    (t0, a), (t1, b) = before[-1], after[0]
    used = sum(v - a.get(pid, 0.0) for pid, v in b.items() if np.isfinite(v))
    return 100.0 * used / ((t1 - t0) * 1e-9)


def _tail(path: Path, lines: int = 8) -> str:
    try:
        return '\n'.join(path.read_text(errors='replace').splitlines()[-lines:])
    except OSError:
        return ''


def _node_command(root: Path, profile: Optional[Path]) -> list:
    """Return the detector's command line from the tree at ``root`` (ros/ or older)."""
    new_layout = (root / 'collision_detector' / 'ros' / 'node.py').exists()
    module = 'collision_detector.ros.node' if new_layout else 'collision_detector.node'
    return [sys.executable] + (['-m', 'cProfile', '-o', str(profile)] if profile else []) + [
        '-m', module, '--ros-args', '--params-file', str(root / 'config' / 'paper_robot.yaml')]


def _case(kind: str, rate: int, pushes: bool, plan: dict, domain: int, work: Path,
          tree: Optional[Path] = None, profile: Optional[Path] = None) -> dict:
    """Run one case (a node or the relay at one rate, with or without pushes)."""
    root = tree if kind == 'baseline' else common.REPO_ROOT
    env, bench_env = _env(domain, root), _env(domain, common.REPO_ROOT)
    tag = f"{kind}_{rate}{'_push' if pushes else ''}{'_prof' if profile else ''}"
    py = sys.executable
    measure = plan['push_measure'].get(rate, plan['measure']) if pushes else plan['measure']
    if kind == 'relay':
        command = [py, '-m', 'bench.dds_publisher', 'relay']
        stamped, count = RELAY_TOPIC, ''
    elif kind == 'contract':
        command = [py, '-m', 'bench.dds_publisher', 'contract']
        stamped, count = CONTRACT_TOPICS
    elif kind == 'framework':
        command = [py, '-m', 'bench.dds_publisher', 'framework', '--params',
                   str(root / 'config' / 'paper_robot.yaml')]
        stamped, count = NODE_TOPICS
    elif kind == 'pinned':
        # The last CPU this process may use: the first is where the kernel's and the
        # benchmark's other work tends to go.
        command = (['taskset', '-c', str(max(os.sched_getaffinity(0)))]
                   + _node_command(root, profile))
        stamped, count = NODE_TOPICS
    else:
        command = _node_command(root, profile)
        stamped, count = NODE_TOPICS
    ready, received, published = (work / f'{tag}.ready', work / f'{tag}_recv.npz',
                                  work / f'{tag}_pub.npz')
    logs = {name: work / f'{tag}_{name}.log' for name in ('target', 'receiver', 'driver')}
    processes = {}
    load = os.getloadavg()[0]
    try:
        processes['target'] = _start(command, env, logs['target'], cwd=root)
        processes['receiver'] = _start(
            [py, '-m', 'bench.dds_publisher', 'receive', '--stamped', stamped, '--count',
             count, '--ready', str(ready), '--out', str(received)], bench_env,
            logs['receiver'])
        deadline = time.monotonic() + 60.0
        while not ready.exists():
            for name, process in processes.items():
                if process.poll() is not None:
                    raise RuntimeError(f'{tag}: {name} exited ({process.returncode}): '
                                       f'{_tail(logs[name])}')
            if time.monotonic() > deadline:
                raise RuntimeError(f'{tag}: the receiver never matched the outputs')
            time.sleep(0.05)
        processes['driver'] = _start(
            [py, '-m', 'bench.dds_publisher', 'publish', '--rate', str(rate), '--warm',
             str(plan['warm']), '--gap', str(plan['gap']), '--measure', str(measure),
             '--joints', '0' if kind == 'relay' else '1', '--pushes', '1' if pushes else '0',
             '--out', str(published)], bench_env, logs['driver'])
        cpu, others = [], []  # (wall ns, {process: CPU s}), (wall ns, {pid: CPU s})
        deadline = time.monotonic() + 90.0 + plan['warm'] + plan['gap'] + measure
        while processes['driver'].poll() is None:
            shares = {name: _ticks(p.pid) for name, p in processes.items()}
            # The main thread alone: the Python side (executor, callbacks, publish calls).
            shares['target_main'] = _ticks(processes['target'].pid, processes['target'].pid)
            cpu.append((time.time_ns(), shares))
            if len(cpu) % 10 == 1:
                ours = {os.getpid()} | {p.pid for p in processes.values()}
                others.append((time.time_ns(), _others_ticks(ours)))
            if time.monotonic() > deadline:
                raise RuntimeError(f'{tag}: the driver did not finish')
            time.sleep(0.05)
        if processes['driver'].returncode != 0:
            raise RuntimeError(f"{tag}: driver exited ({processes['driver'].returncode}): "
                               f"{_tail(logs['driver'])}")
        others.append((time.time_ns(), _others_ticks(
            {os.getpid()} | {p.pid for p in processes.values()})))
        time.sleep(0.7)  # the node's last outputs arrive
        _stop(processes['receiver'])
        _stop(processes['target'])
        if processes['target'].returncode != 0:
            raise RuntimeError(f"{tag}: {kind} exited ({processes['target'].returncode}): "
                               f"{_tail(logs['target'])}")
        if not received.exists():
            raise RuntimeError(f"{tag}: no receiver output: {_tail(logs['receiver'])}")
    finally:
        for process in processes.values():
            _stop(process)
    result = _figures(kind, rate, np.load(published), np.load(received), cpu, others)
    result.update(load=load, pushes=pushes)
    return result


def _cpu_share(cpu, name: str, window) -> float:
    """Return a process's CPU use over the window, in % of one core (interpolated)."""
    walls = np.array([wall for wall, _ in cpu], dtype=float)
    used = np.array([shares.get(name, np.nan) for _, shares in cpu], dtype=float)
    good = np.isfinite(used)
    if good.sum() < 2:
        return float('nan')
    a, b = np.interp(window, walls[good], used[good])
    return 100.0 * (b - a) / ((window[1] - window[0]) * 1e-9)


def _cpu_in(cpu, name: str, windows) -> float:
    """Return a process's CPU use summed over several windows, % of one core."""
    walls = np.array([wall for wall, _ in cpu], dtype=float)
    used = np.array([shares.get(name, np.nan) for _, shares in cpu], dtype=float)
    good = np.isfinite(used)
    if good.sum() < 2 or not len(windows):
        return float('nan')
    starts = np.interp([w[0] for w in windows], walls[good], used[good])
    ends = np.interp([w[1] for w in windows], walls[good], used[good])
    span = sum(w[1] - w[0] for w in windows) * 1e-9
    return 100.0 * float(np.sum(ends - starts)) / span


def _figures(kind, rate, pub, rec, cpu, others) -> dict:
    stamps, sent, measured = pub['due'], pub['published'], pub['measured']
    window = (float(sent[measured][0]), float(sent[measured][-1]))
    index = np.clip(np.searchsorted(stamps, rec['stamps']), 0, stamps.size - 1)
    matched = (stamps[index] == rec['stamps']) & measured[index]
    latency = (rec['arrivals'][matched] - sent[index[matched]]) * 1e-6  # ms
    compensated = int(matched.sum())
    onsets = pub['push_onsets']
    if kind != 'relay':
        after = rec['counted'] >= pub['gap_middle']
        processed = int(after.sum())
        flagged = int(rec['flags'][after].sum()) if not len(onsets) else 0
    else:
        processed, flagged = compensated, 0
    published = int(measured.sum())
    # The flags carry no stamp, but the node publishes exactly one per wrench, in order:
    # the k-th flag after the pause answers the k-th measured wrench when they number the
    # measured wrenches (none lost before the node, none of the warm-up's still coming);
    # the matching is unsound otherwise, and the flags' latency is then not given (NaN).
    flag_latency = np.full(stamps.size, np.nan)  # ms, per wrench published
    flags_matched = kind != 'relay' and processed == published
    if flags_matched:
        flag_latency[measured] = (rec['counted'][after] - sent[measured]) * 1e-6
    late = (sent - stamps) * 1e-3  # µs behind schedule
    span = (window[1] - window[0]) * 1e-9
    node_cpu = _cpu_share(cpu, 'target', window)
    result = {
        'cpu_per_wrench': 1e4 * node_cpu * span / max(processed, 1),  # µs
        'kind': kind, 'rate': rate, 'published': published,
        'processed': processed, 'compensated': compensated,
        'dropped': 100.0 * (published - processed) / max(published, 1),
        'faults': processed - compensated if kind != 'relay' else 0,
        'flagged': flagged,
        'latency_median': common.percentile(latency, 50),
        'latency_p99': common.percentile(latency, 99),
        'latency_max': common.finite_max(latency),
        'flags_matched': flags_matched,
        'flag_latency_median': common.percentile(flag_latency[measured], 50),
        'flag_latency_p99': common.percentile(flag_latency[measured], 99),
        'cpu': node_cpu,
        'cpu_main': _cpu_share(cpu, 'target_main', window),
        'cpu_driver': _cpu_share(cpu, 'driver', window),
        'cpu_receiver': _cpu_share(cpu, 'receiver', window),
        'cpu_other': _others_share(others, window),
        'achieved': (published - 1) / span if span > 0 else float('nan'),
        'late_p99': common.percentile(late[pub['measured']], 99),
        'late_max': common.finite_max(late[pub['measured']]),
    }
    if len(onsets):
        result.update(_push_figures(pub, rec, cpu, stamps, sent, index, matched,
                                    flag_latency))
    return result


def _push_figures(pub, rec, cpu, stamps, sent, index, matched, flag_latency) -> dict:
    """
    Latency from each push's onset to the flag; drops, latencies and CPU while pushed.

    ``flag_latency``: ms from each published wrench to its ``~/collision`` flag (NaN where
    unknown, see :func:`_figures`).
    """
    onsets, releases = pub['push_onsets'], pub['push_releases']
    arrivals, flags = rec['counted'], rec['flags'].astype(bool)
    from_onset, up_at_onset = [], 0
    for onset, release in zip(onsets, releases):
        i = int(np.searchsorted(arrivals, onset))
        if i > 0 and flags[i - 1]:
            up_at_onset += 1  # still flagged from before: not a new detection
            from_onset.append(np.nan)
            continue
        j = int(np.searchsorted(arrivals, release + ONSET_WINDOW))
        hit = np.flatnonzero(flags[i:j])
        from_onset.append((arrivals[i + hit[0]] - onset) * 1e-6 if hit.size else np.nan)
    # Flag onsets outside every push (and its release): false events.
    rises = arrivals[1:][np.diff(flags.astype(int)) == 1]
    rises = rises[rises >= pub['gap_middle']]
    inside = np.zeros(rises.size, bool)
    for onset, release in zip(onsets, releases):
        inside |= (rises >= onset) & (rises <= release + ONSET_WINDOW)
    # While pushed: the wrenches due inside a push.
    pushed = np.zeros(stamps.size, bool)
    for onset, release in zip(onsets, releases):
        pushed |= (stamps >= onset) & (stamps <= release)
    pushed &= pub['measured']
    got = np.zeros(stamps.size, bool)
    got[index[matched]] = True
    in_push = matched & pushed[index]
    latency = (rec['arrivals'][in_push] - sent[index[in_push]]) * 1e-6
    return {
        'magnitudes': pub['push_magnitudes'].tolist(), 'from_onset': from_onset,
        'up_at_onset': up_at_onset, 'false_events': int((~inside).sum()),
        'pushed_published': int(pushed.sum()),
        'pushed_dropped': 100.0 * float((pushed & ~got).sum()) / max(int(pushed.sum()), 1),
        'pushed_latency_median': common.percentile(latency, 50),
        'pushed_latency_p99': common.percentile(latency, 99),
        'pushed_flag_latency_median': common.percentile(flag_latency[pushed], 50),
        'pushed_flag_latency_p99': common.percentile(flag_latency[pushed], 99),
        'pushed_cpu': _cpu_in(cpu, 'target', list(zip(onsets.tolist(), releases.tolist()))),
    }


def onset_floors(plan: dict, rate: int = 1000) -> dict:
    """
    Return the latency from onset that physics leaves, per push of the pushes case at ``rate``.

    The case's own pushes (the driver's schedule) without noise and exactly predicted,
    sampled at the driver's stamps, against the paper robot's nominal thresholds δ_f, δ_m
    per axis: ``threshold`` is the second sample of the first run beyond them (a single
    sample never raises the flag: two samples at the least); ``rule`` the first sample at
    which the detector's own sequential test (:mod:`collision_detector.detection`: its
    noise margin ``excess_scale`` and ``debounce_time``) flags it. No detector that keeps
    the two-sample minimum and those levels can flag a push earlier after its onset.

    Returns
    -------
    dict
        magnitude (N) -> {'threshold': (k,) s, 'rule': (k,) s} over that magnitude's pushes.

    """
    from collision_detector import config
    from collision_detector.detection import CollisionDetector, judge
    from collision_detector.model.description import description_from_params
    from collision_detector.model.dynamics import RobotDynamics
    from collision_detector.model.validation import load_params_file
    from collision_detector.sim.cell import CellConfig, SimulatedCell
    from collision_detector.sim.trajectory import MotionCycle

    from .dds_publisher import JOINT_STATE_RATE, push_schedule

    params = load_params_file(common.CONFIGS['paper'])
    dynamics = RobotDynamics(description_from_params(params))
    detection = config.read_pipeline_config(params).detection
    nominal = detection.thresholds
    start = plan['warm'] + plan['gap']
    pushes = push_schedule(dynamics, MotionCycle(), start + 0.3,
                           start + plan['push_measure'].get(rate, plan['measure']))
    cell = SimulatedCell(dynamics, MotionCycle(), pushes,
                         CellConfig(wrench_rate=rate, joint_state_rate=JOINT_STATE_RATE))
    floors: dict = {}
    for k, push in enumerate(pushes):
        samples = cell.samples(push.onset, push.onset + 2.0 * push.rise)
        on = samples.push_index == k
        wrench = np.zeros((on.size, 6))
        wrench[on, :3] = samples.force[on]
        wrench[on, 3:] = np.cross(samples.point[on], samples.force[on])
        stamps = samples.wrench_stamps
        beyond = np.flatnonzero((np.abs(wrench) > nominal).any(axis=1))
        threshold = (stamps[beyond[0] + 1] - push.onset
                     if beyond.size and beyond[0] + 1 < stamps.size else np.nan)
        detector, rule = CollisionDetector(detection), np.nan
        for stamp, sample in zip(stamps.tolist(), wrench):
            if detector.update(stamp, *judge(sample, nominal, nominal, detection.release_ratio)):
                rule = stamp - push.onset
                break
        entry = floors.setdefault(push.magnitude, {'threshold': [], 'rule': []})
        entry['threshold'].append(threshold)
        entry['rule'].append(rule)
    return {m: {key: np.array(v) for key, v in entry.items()} for m, entry in floors.items()}


def _sustained(result: dict) -> bool:
    return (result['dropped'] < KEEP_UP_DROPS
            and result['achieved'] >= KEEP_UP_PUBLISHER * result['rate'])


def _categories(stats: pstats.Stats) -> tuple:
    """Split a profile's own time: idle wait, rclpy, messages, our code, the rest."""
    totals, rows = {}, []
    for (filename, line, name), (_, calls, own, cumulative, _) in stats.stats.items():
        label = f'{name}' if filename == '~' else f'{Path(filename).name}:{line}({name})'
        if filename == '~' and '_rclpy' in name and name.endswith(('.wait>', "'wait'")):
            category = 'idle (waiting in the wait set)'
        elif 'take_message' in name:
            category = 'rclpy take (rmw take, CDR deserialization, to Python)'
        elif '_rclpy' in name and name.endswith(('.publish>', "'publish'", '.publish_raw>',
                                                 "'publish_raw'")):
            category = 'rclpy publish (from Python, CDR serialization, rmw write)'
        elif '/rclpy/' in filename or (filename == '~' and '_rclpy' in name):
            category = 'rclpy executor and wrappers (wait-set build, dispatch, handles)'
        elif '/msg/_' in filename or '/srv/_' in filename:
            category = 'message classes (Python field access, construction)'
        elif 'collision_detector' in filename:
            category = 'our code (collision_detector.*, own Python)'
        elif filename == '~' and ('numpy' in name or 'pinocchio' in name
                                  or 'Boost.Python' in name):
            category = 'numpy / Pinocchio calls (from our code)'
        elif 'numpy' in filename:
            category = 'numpy / Pinocchio calls (from our code)'
        else:
            category = 'other (interpreter, threading, logging, …)'
        totals[category] = totals.get(category, 0.0) + own
        rows.append((own, calls, cumulative, label, category))
    rows.sort(reverse=True)
    return totals, rows


def _fig(results, facts, path, settings):
    import matplotlib.pyplot as plt

    fig, (ax1, ax2, ax3) = plt.subplots(1, 3, figsize=(15, 4.6))
    fig.subplots_adjust(bottom=0.22, wspace=0.3)
    styles = {('node', False): ('tab:blue', 'o-'), ('node', True): ('tab:blue', 'o--'),
              ('baseline', False): ('tab:orange', 's-'),
              ('baseline', True): ('tab:orange', 's--'), ('relay', False): ('tab:gray', '^:'),
              ('contract', False): ('tab:green', 'v:')}
    for (kind, pushes), (color, style) in styles.items():
        series = sorted((r for r in results if (r['kind'], r['pushes']) == (kind, pushes)),
                        key=lambda r: r['rate'])
        if not series:
            continue
        label = LABELS[kind] + (', pushes' if pushes else '')
        rates = [r['rate'] / 1e3 for r in series]
        ax1.plot(rates, [r['latency_p99'] for r in series], style, color=color, label=label)
        ax2.plot(rates, [max(r['dropped'], 1e-3) for r in series], style, color=color,
                 label=label)
        ax3.plot(rates, [r['cpu'] for r in series], style, color=color, label=label)
    ax1.set_yscale('log')
    ax1.set_ylabel('p99 publication → output (ms)')
    ax1.set_title('End-to-end latency', fontsize=9)
    ax2.axhline(KEEP_UP_DROPS, color='tab:red', lw=0.8, ls='-.', label='1 % (sustained)')
    ax2.set_yscale('log')
    ax2.set_ylabel('wrenches dropped (%, 0 drawn at 0.001)')
    ax2.set_title('Measured wrenches without an output', fontsize=9)
    ax3.axhline(55.0, color='tab:red', lw=0.8, ls='-.', label='goal at 1 kHz: 55 %')
    ax3.set_ylabel('CPU (% of one core)')
    ax3.set_title('Process CPU over the measurement', fontsize=9)
    for ax in (ax1, ax2, ax3):
        ax.set_xlabel('wrench rate (kHz), joint states 500 Hz')
        ax.grid(True, which='both', alpha=0.3)
        ax.legend(fontsize=7)
    fig.text(0.005, 0.005, f'{common.machine_line(facts)}\n{settings}', fontsize=6.5,
             va='bottom', ha='left', color='0.3')
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _latency_fig(results, facts, path, settings):
    """Histogram of the latency from onset per push magnitude at 1 kHz, per code."""
    import matplotlib.pyplot as plt

    cases = [r for r in results if r['pushes'] and r['rate'] == 1000]
    fig, axes = plt.subplots(1, len(MAGNITUDES), figsize=(15, 4.2))
    fig.subplots_adjust(bottom=0.24, wspace=0.25)
    bins = np.arange(0.0, 30.5, 0.5)
    colors = {'node': 'tab:blue', 'baseline': 'tab:orange'}
    for ax, magnitude in zip(axes, MAGNITUDES):
        for r in cases:
            values = _onset_latencies(r, magnitude)
            ax.hist(values[np.isfinite(values)], bins=bins, alpha=0.55,
                    color=colors[r['kind']], label=f"{LABELS[r['kind']]} (n = {values.size})")
        ax.set_title(f'{magnitude:g} N pushes (20 ms raised-cosine rise), 1 kHz', fontsize=9)
        ax.set_xlabel('push onset → ~/collision true at the receiver (ms)')
        ax.grid(True, alpha=0.3)
        ax.legend(fontsize=7)
    axes[0].set_ylabel('pushes')
    fig.text(0.005, 0.005, f'{common.machine_line(facts)}\n{settings}', fontsize=6.5,
             va='bottom', ha='left', color='0.3')
    fig.savefig(path, dpi=110)
    plt.close(fig)


def _onset_latencies(result: dict, magnitude: float) -> np.ndarray:
    """Latencies from onset (ms, NaN: missed or flagged before) of one push size."""
    return np.array([lat for lat, m in zip(result.get('from_onset', ()),
                                           result.get('magnitudes', ())) if m == magnitude],
                    dtype=float)


def run(out, figures, facts: dict, quick: bool = False, baseline: Optional[dict] = None
        ) -> str:
    """
    Run the DDS cases, write the figures and return the section's markdown.

    ``baseline`` ({'tree': path, 'ref': label}) runs today's node from that tree in every
    node case too, right after this tree's.
    """
    plan = QUICK if quick else FULL
    out, figures = Path(out), Path(figures)
    started = time.perf_counter()
    counter = iter(range(1000))
    tree = Path(baseline['tree']) if baseline else None
    kinds = ('node',) + (('baseline',) if baseline else ())
    results, profile_result, profile_stats = [], None, None
    with tempfile.TemporaryDirectory(prefix='dds_bench_') as tmp:
        work = Path(tmp)

        def case(kind, rate, pushes=False, profile=None):
            result = _case(kind, rate, pushes, plan, _domain(next(counter)), work, tree,
                           profile)
            print(f'[bench] dds {LABELS[kind]} {rate} Hz{" pushes" if pushes else ""}: '
                  f"dropped {result['dropped']:.1f} %, p99 {result['latency_p99']:.2f} ms, "
                  f"CPU {result['cpu']:.0f} % ({time.perf_counter() - started:.0f} s)",
                  file=sys.stderr)
            return result

        for rate in plan['rates']:
            for kind in kinds:
                results.append(case(kind, rate))
                results.append(case(kind, rate, pushes=True))
            if plan['relay']:
                results.append(case('relay', rate))
                results.append(case('contract', rate))
                if rate == 1000:
                    results.append(case('framework', rate))
                    if shutil.which('taskset'):
                        results.append(case('pinned', rate))
        if plan['profile']:
            path = work / 'node.prof'
            profile_result = case('node', plan['profile'], profile=path)
            profile_stats = pstats.Stats(str(path))
    seconds = time.perf_counter() - started
    settings = (f"warm-up {plan['warm']} s, wrench pause {plan['gap']} s, measured "
                f"{plan['measure']} s per case (with pushes at 1 kHz "
                f"{plan['push_measure'].get(1000, plan['measure'])} s); driver, node and "
                'receiver in three processes; Fast DDS on localhost')
    _fig(results, facts, figures / 'dds.png', settings)
    _latency_fig(results, facts, figures / 'dds_latency.png', settings)
    headline = _headline(results)
    floors = onset_floors(plan) if any(r['pushes'] for r in results) else {}
    if floors:
        bounded = onset_floor.bounded_floors(plan, magnitudes=tuple(floors))
        for magnitude, entry in floors.items():
            entry['bounded'] = bounded[magnitude]['two']
            entry['bounded_rule'] = bounded[magnitude]['rule']
    headline['onset_floors'] = {f'{m:g}N': {key: {'median': common.percentile(v * 1e3, 50),
                                                  'max': common.finite_max(v * 1e3)}
                                            for key, v in entry.items()}
                                for m, entry in floors.items()}
    sections = out / 'sections'
    sections.mkdir(parents=True, exist_ok=True)
    (sections / 'dds.json').write_text(json.dumps(
        {'headline': headline, 'results': results, 'seconds': seconds, 'facts': facts,
         'baseline': baseline['ref'] if baseline else None}, indent=1, default=float),
        encoding='utf-8')
    return _markdown(results, profile_result, profile_stats, plan, settings, seconds,
                     headline, baseline)


def _find(results, kind, rate, pushes):
    found = [r for r in results if (r['kind'], r['rate'], r['pushes']) == (kind, rate, pushes)]
    return found[0] if found else None


def _headline(results) -> dict:
    headline = {}
    for kind in ('node', 'baseline'):
        free_1k, push_1k = _find(results, kind, 1000, False), _find(results, kind, 1000, True)
        push_5k, free_7k = _find(results, kind, 5000, True), _find(results, kind, 7000, False)
        if free_1k is None:
            continue
        entry = {'cpu_1khz': free_1k['cpu'], 'p99_1khz': free_1k['latency_p99']}
        if push_1k is not None:
            for magnitude in MAGNITUDES:
                values = _onset_latencies(push_1k, magnitude)
                entry[f'onset_{magnitude:g}N'] = {
                    'median': common.percentile(values, 50),
                    'p99': common.percentile(values, 99), 'max': common.finite_max(values),
                    'count': int(values.size), 'missed': int(np.isnan(values).sum())}
            entry['false_events_1khz'] = push_1k['false_events']
        if push_5k is not None:
            entry['pushed_5khz'] = {k: push_5k[k] for k in (
                'pushed_dropped', 'pushed_latency_p99', 'pushed_flag_latency_p99',
                'pushed_cpu', 'dropped', 'latency_p99', 'flag_latency_p99')}
        if free_7k is not None:
            entry['free_7khz'] = {'dropped': free_7k['dropped'],
                                  'latency_p99': free_7k['latency_p99'], 'cpu': free_7k['cpu']}
        headline[kind] = entry
    relay = _find(results, 'relay', 1000, False)
    if relay is not None:
        headline['relay_cpu_1khz'] = relay['cpu']
    for r in results:
        if r['kind'] == 'contract':
            headline.setdefault('contract', {})[str(r['rate'])] = {
                'cpu': r['cpu'], 'cpu_main': r['cpu_main'], 'dropped': r['dropped'],
                'latency_median': r['latency_median']}
    return headline


def _row(r: dict) -> list:
    return [LABELS[r['kind']], 'pushes' if r['pushes'] else 'free', f"{r['rate'] / 1e3:g} kHz",
            r['published'], r['processed'], common.fmt(r['dropped'], 1),
            r['faults'] if r['kind'] != 'relay' else '–',
            common.fmt(r.get('flag_latency_median', np.nan), 2),
            common.fmt(r.get('flag_latency_p99', np.nan), 2), common.fmt(r['latency_median'], 2),
            common.fmt(r['latency_p99'], 2), common.fmt(r['latency_max'], 1),
            common.fmt(r['cpu'], 0), common.fmt(r['cpu_per_wrench'], 0),
            f"{r['achieved']:.0f}", common.fmt(r['late_p99'] / 1e3, 2),
            common.fmt(r['cpu_driver'], 0), common.fmt(r['cpu_receiver'], 0),
            common.fmt(r['cpu_other'], 0), f"{r['load']:.2f}"]


def _goal(value, limit, fmt_digits=1, below=True) -> str:
    if value is None or not np.isfinite(value):
        return '–'
    met = value <= limit if below else value < limit
    return f"{common.fmt(value, fmt_digits)} ({'met' if met else 'not met'})"


def _goals_table(headline, baseline) -> str:
    rows = []
    sides = [k for k in ('baseline', 'node') if k in headline]

    def cell(kind, getter, limit, digits=1, strict=False):
        try:
            return _goal(getter(headline[kind]), limit, digits, below=not strict)
        except KeyError:
            return '–'
    specs = [
        ('latency from onset, 20 N pushes, 1 kHz: median (ms)', 2.5,
         lambda h: h['onset_20N']['median'], False),
        ('latency from onset, 20 N pushes, 1 kHz: p99 (ms)', 3.5,
         lambda h: h['onset_20N']['p99'], False),
        ('latency from onset, 1 N pushes, 1 kHz: max (ms)', 15.0,
         lambda h: h['onset_1N']['max'], False),
        ('node CPU, 1 kHz + 500 Hz joint states, free (% of one core)', 55.0,
         lambda h: h['cpu_1khz'], False),
        ('5 kHz while pushed: dropped (%)', 1.0,
         lambda h: h['pushed_5khz']['pushed_dropped'], True),
        ('5 kHz while pushed: p99 latency of ~/collision (ms)', 5.0,
         lambda h: h['pushed_5khz']['pushed_flag_latency_p99'], False),
        ('7 kHz free motion: dropped (%)', 1.0, lambda h: h['free_7khz']['dropped'], True),
    ]
    for label, limit, getter, strict in specs:
        rows.append([label, f'{limit:g}'] + [cell(kind, getter, limit, 2, strict)
                                             for kind in sides])
    header = ['goal', 'limit'] + [LABELS[k] for k in sides]
    md = common.md_table(header, rows, 'lr' + 'r' * len(sides))
    relay = headline.get('relay_cpu_1khz')
    if relay is not None:
        md += (f'\n\nThe minimal rclpy relay of the same wrench stream takes '
               f'{common.fmt(relay, 0)} % of a core at 1 kHz (one executor callback and one '
               'Python message each way per sample).')
    contract = headline.get('contract', {}).get('1000')
    if contract is not None:
        md += (f' The contract relay, what any node meeting the contract must do without '
               f"computation, takes {common.fmt(contract['cpu'], 0)} % at 1 kHz + 500 Hz "
               'joint states: the CPU floor the 55 % goal is measured against (see '
               '"Floors", with the node whose core is stubbed).')
    return md


def _floors_md(results, headline) -> str:
    """Describe the CPU floor (contract relay) and the latency floor from onset, and judge."""
    md = ['The contract relay (`bench/dds_publisher.py contract`) does what any node meeting '
          'the contract must do, with no computation: it takes `wrench` and `joint_states` '
          "as the detector does (raw, the detector's QoS and executor, and its wake-ups: "
          '`collision_detector.ros.overload.serve`, the queued samples taken in a loop, then '
          'the next wrench waited for without the executor) and publishes one `~/collision` '
          'Bool and one `~/compensated_wrench` per wrench, parsed and serialized with '
          "`collision_detector.ros.cdr`, the detector's QoS, in the detector's bursts. Its "
          "CPU (below, per rate) is what the middleware and rclpy cost for the contract's "
          'traffic alone. "core stubbed" (1 kHz): the detector node itself with a stub for '
          'its core (every sample free, settled at once, joint states ignored), so that '
          'node − core stubbed is what the judgement costs inside the node, and core '
          'stubbed − contract relay what the node costs of its own. "pinned" (1 kHz): the '
          'detector with all its threads on one CPU (`taskset -c`, as a real-time deployment '
          'places a node): they never migrate between the cores.\n']
    rows = []
    for rate in sorted({r['rate'] for r in results if r['kind'] == 'contract'}):
        contract = _find(results, 'contract', rate, False)
        node = _find(results, 'node', rate, False)
        relay = _find(results, 'relay', rate, False)
        stubbed = _find(results, 'framework', rate, False)
        pinned = _find(results, 'pinned', rate, False)
        rows.append([f'{rate / 1e3:g} kHz', common.fmt(contract['cpu'], 0),
                     common.fmt(contract['cpu_main'], 0), common.fmt(contract['dropped'], 1),
                     common.fmt(contract['latency_median'], 2),
                     common.fmt(stubbed['cpu'], 0) if stubbed else '–',
                     common.fmt(node['cpu'], 0) if node else '–',
                     common.fmt(node['dropped'], 1) if node else '–',
                     common.fmt(pinned['cpu'], 0) if pinned else '–',
                     common.fmt(pinned['flag_latency_median'], 2) if pinned else '–',
                     common.fmt(relay['cpu'], 0) if relay else '–'])
    if rows:
        md.append(common.md_table(
            ['wrench rate', 'contract relay CPU (%)', 'its main thread (%)', 'dropped (%)',
             'latency median (ms)', 'node, core stubbed CPU (%)', 'node CPU (%)',
             'node dropped (%)', 'node pinned to one CPU: CPU (%)',
             'its ~/collision latency median (ms)', 'minimal relay CPU (%)'], rows) + '\n')
    floors = headline.get('onset_floors', {})
    if not floors:
        return '\n'.join(md)
    contract = _find(results, 'contract', 1000, False)
    transport = contract['latency_median'] if contract else np.nan
    md.append("Latency floor from onset at 1 kHz: the push case's own pushes (20 ms "
              'raised-cosine rise) without noise and exactly predicted, sampled at the '
              "driver's stamps, against the paper robot's nominal thresholds "
              '(δ_f = 0.4923 N, δ_m = 0.05 N·m per axis). "threshold": the second sample of '
              'the first run beyond them (never fewer than two samples); "rule": the first '
              "sample the detector's own sequential test flags (noise margin: both samples "
              'half a threshold beyond it at 1 kHz). "q̈-bounded": the second sample of the '
              'first run of the same pushes outside the wrenches that a contact-free motion '
              "within the q̈ estimate's guaranteed error can give (`bench/onset_floor.py`: "
              "B e + s with |e_j| the causal fit's J ∫|K|, J × the newest joint state's age "
              'and a part of its noise, |s| within the nominal thresholds), which a sound '
              'immediate check must let pass. "+ transport" adds the contract relay\'s '
              'median latency (driver → relay → receiver, both DDS hops): '
              f'{common.fmt(transport, 2)} ms. A goal below the threshold floor plus '
              'transport is out of reach by physics, whatever the node costs; below the '
              'q̈-bounded one, for any check that stays sound under the jerk bound.\n')
    goals = {'20N': (('median', 2.5), ('max', 3.5)), '1N': (('max', 15.0),)}
    rows = []
    for name, entry in floors.items():
        threshold, rule = entry['threshold'], entry['rule']
        bounded = entry.get('bounded', {'median': np.nan, 'max': np.nan})
        verdicts = []
        for key, limit in goals.get(name, ()):
            floor = threshold[key] + transport
            sound = bounded[key] + transport
            label = 'median' if key == 'median' else 'p99/max'
            if floor > limit:
                verdict = f'out of reach by physics (floor {common.fmt(floor, 1)})'
            elif sound > limit:
                verdict = f'out of reach by the q̈ bound (floor {common.fmt(sound, 1)})'
            else:
                verdict = f'reachable (floor {common.fmt(max(floor, sound), 1)})'
            verdicts.append(f'{label} ≤ {limit:g}: {verdict}')
        measured = headline.get('node', {}).get(f'onset_{name}', {})
        rows.append([name.replace('N', ' N'),
                     f"{common.fmt(threshold['median'], 2)} / {common.fmt(threshold['max'], 2)}",
                     f"{common.fmt(rule['median'], 2)} / {common.fmt(rule['max'], 2)}",
                     f"{common.fmt(threshold['median'] + transport, 2)} / "
                     f"{common.fmt(threshold['max'] + transport, 2)}",
                     f"{common.fmt(bounded['median'], 2)} / {common.fmt(bounded['max'], 2)}",
                     f"{common.fmt(bounded['median'] + transport, 2)} / "
                     f"{common.fmt(bounded['max'] + transport, 2)}",
                     f"{common.fmt(measured.get('median', np.nan), 1)} / "
                     f"{common.fmt(measured.get('p99', np.nan), 1)} / "
                     f"{common.fmt(measured.get('max', np.nan), 1)}",
                     '; '.join(verdicts) or '–'])
    md.append(common.md_table(
        ['push', 'threshold floor median / max (ms)', 'rule floor median / max (ms)',
         'threshold floor + transport (ms)', 'q̈-bounded floor median / max (ms)',
         'q̈-bounded floor + transport (ms)', 'node measured median / p99 / max (ms)',
         'goal'], rows))
    return '\n'.join(md)


def _push_table(results) -> str:
    rows = []
    for r in sorted((r for r in results if r['pushes']), key=lambda r: (r['rate'], r['kind'])):
        cells = [LABELS[r['kind']], f"{r['rate'] / 1e3:g} kHz"]
        for magnitude in MAGNITUDES:
            values = _onset_latencies(r, magnitude)
            cells.append(f'{int(np.isfinite(values).sum())}/{values.size}: '
                         f'{common.fmt(common.percentile(values, 50), 1)} / '
                         f'{common.fmt(common.percentile(values, 99), 1)}')
        cells += [r['up_at_onset'], r['false_events'], r['pushed_published'],
                  common.fmt(r['pushed_dropped'], 1),
                  common.fmt(r['pushed_flag_latency_median'], 2),
                  common.fmt(r['pushed_flag_latency_p99'], 2),
                  common.fmt(r['pushed_latency_median'], 2),
                  common.fmt(r['pushed_latency_p99'], 2), common.fmt(r['pushed_cpu'], 0),
                  common.fmt(r['cpu'], 0)]
        rows.append(cells)
    return common.md_table(
        ['case', 'wrench rate'] + [f'{m:g} N: detected / pushes: median / p99 from onset (ms)'
                                   for m in MAGNITUDES]
        + ['flag up at onset', 'false events', 'wrenches while pushed',
           'dropped while pushed (%)', '~/collision latency while pushed median (ms)',
           'p99 (ms)', 'compensated wrench latency while pushed median (ms)', 'p99 (ms)',
           'node CPU while pushed (%)', 'node CPU whole run (%)'], rows)


def _cpu_table(results) -> str:
    rows = []
    for rate in sorted({r['rate'] for r in results}):
        floor = _find(results, 'contract', rate, False)
        cells = [f'{rate / 1e3:g} kHz']
        for kind in ('baseline', 'node', 'contract', 'relay'):
            r = _find(results, kind, rate, False)
            cells += [common.fmt(r['cpu'], 0) if r else '–',
                      common.fmt(r.get('cpu_main', np.nan), 0) if r else '–',
                      common.fmt(r['dropped'], 1) if r else '–']
        for kind in ('baseline', 'node'):
            r = _find(results, kind, rate, False)
            cells.append(common.fmt(r['cpu'] - floor['cpu'], 0) if r and floor else '–')
        rows.append(cells)
    header = ['wrench rate']
    for kind in ('baseline', 'node', 'contract', 'relay'):
        header += [f'{LABELS[kind]} CPU (%)', 'its main thread (%)', 'dropped (%)']
    return common.md_table(header + ["today's node − contract relay", 'node − contract relay'],
                           rows)


def _markdown(results, profile_result, stats, plan, settings, seconds, headline,
              baseline) -> str:
    ref = baseline['ref'] if baseline else None
    md = [f'{settings}; {seconds:.0f} s in all. '
          + (f"\"today's code\" is `{ref}`, run from a git worktree of it in the same run, "
             'each of its cases right after the same case of this tree. ' if ref else '')
          + 'Each case starts its own processes in a ROS domain of its own '
          '(`ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`): the detector '
          '(`python -m collision_detector.ros.node --ros-args --params-file '
          'config/paper_robot.yaml`), the driver (`bench/dds_publisher.py publish`: the '
          "paper robot's motion cycle from `SimulatedCell`, computed and turned into "
          'messages first, then `wrench` at the rate and `joint_states` at 500 Hz, '
          'reliable, depth 100, on an absolute wall-clock schedule; header stamps = the '
          'wall-clock time each sample is due, its acquisition time; "pushes": pushes of '
          '20, 5 and 1 N in turn, 0.3 s each, one every 0.45 s, the Table 2 rise of 20 ms '
          '(raised cosine), into the links in the Table 2 layout) and the receiver '
          '(`bench/dds_publisher.py receive`: raw takes on a wait set of its own, reliable, '
          'depth 1000). Latency of `~/collision` = arrival of each flag at the receiver − '
          "the publication of the wrench it answers: the safety signal's latency (the "
          'flags carry no stamp; the node publishes exactly one per wrench, in order, so the '
          'k-th flag after the pause answers the k-th measured wrench, a matching sound only '
          'when every measured wrench got a flag: where some were lost before the node it '
          'is not given, "–"). Latency of the compensated wrench = arrival of '
          "`~/compensated_wrench` − the wrench's publication (matched by stamp), which by "
          'design comes a settled look-ahead (about 25 ms) after the sample. Both include '
          "both DDS hops and the receiver's wake-up; latency from onset = arrival of the "
          'first true `~/collision` '
          "after a push's onset − the onset (the wall-clock time the push starts in the "
          'driver\'s schedule). "processed" = `~/collision` messages after the wrench '
          'pause, "dropped" = measured wrenches without one, "faults" = processed wrenches '
          'without a compensated wrench. CPU = % of one core over the measured window '
          "(`/proc/<pid>/stat`, all threads, DDS's included); \"others\" = every other "
          'process on the machine over the window: other work sharing the 2 cores. '
          'The relay (`bench/dds_publisher.py relay`) is a minimal rclpy node: `wrench` in '
          '(same QoS as the node), the same WrenchStamped out, `rclpy.spin`.\n',
          '### Goals\n', _goals_table(headline, baseline) + '\n',
          '### Floors\n', _floors_md(results, headline) + '\n',
          '### Pushes during the run\n',
          'Latency from onset per push size (detected / pushes: median / p99, ms); "flag up '
          "at onset\": the previous push's flag had not yet been released; while pushed: "
          "the wrenches due between a push's onset and release.\n",
          _push_table(results) + '\n',
          '![latency from onset](figures/dds_latency.png)\n',
          '### Node CPU against the floors, free motion\n',
          'CPU of each process over the measured window (all threads) and of its main '
          "thread alone (the Python side: executor, callbacks, rclpy's take and publish "
          "calls; the rest is the middleware's own threads).\n",
          _cpu_table(results) + '\n',
          '### Every case\n']
    order = {'baseline': 0, 'node': 1, 'pinned': 2, 'framework': 3, 'contract': 4,
             'relay': 5}
    rows = [_row(r) for r in sorted(
        results, key=lambda r: (r['rate'], r['pushes'], order[r['kind']]))]
    md.append(common.md_table(
        ['case', 'stream', 'wrench rate', 'published', 'processed', 'dropped (%)', 'faults',
         '~/collision latency median (ms)', 'p99 (ms)',
         'compensated wrench latency median (ms)', 'p99 (ms)', 'max (ms)', 'node CPU (%)',
         'node CPU per wrench (µs)', 'driver rate (Hz)', 'driver late p99 (ms)',
         'driver CPU (%)', 'receiver CPU (%)', 'others CPU (%)', 'load (1 min)'], rows,
        'll' + 'r' * 18))
    busy = [r for r in results if r['cpu_other'] > 20.0]
    if busy:
        md.append('\n**Disturbed: other work used more than 20 % of a core during ' + ', '.join(
            f"{LABELS[r['kind']]} {r['rate'] / 1e3:g} kHz{' pushes' if r['pushes'] else ''} "
            f"({r['cpu_other']:.0f} %)" for r in busy) + '; on 2 cores that competes '
            'directly with the node, driver and receiver.**')
    flagged = [r for r in results if r['flagged']]
    if flagged:
        md.append('\nSamples flagged as collisions in the free-motion streams (false alarms '
                  'or fail-safe): ' + ', '.join(
                      f"{LABELS[r['kind']]} {r['rate'] / 1e3:g} kHz: {r['flagged']}"
                      for r in flagged) + '.')
    unmatched = [r for r in results if r['kind'] != 'relay' and not r['flags_matched']]
    if unmatched:
        md.append('\nLatency of `~/collision` not given where the flags after the pause do '
                  'not number the measured wrenches (some lost before the node, or flags of '
                  'the warm-up still coming after the pause), so that they cannot be matched '
                  'to the wrenches by order: ' + ', '.join(
                      f"{LABELS[r['kind']]} {r['rate'] / 1e3:g} kHz"
                      f"{' pushes' if r['pushes'] else ''} ({r['dropped']:.1f} % dropped)"
                      for r in unmatched) + '.')
    md.append('\n![dds](figures/dds.png)\n')
    if stats is not None:
        md.append(_profile_md(stats, profile_result, plan['profile']))
    return '\n'.join(md) + '\n'


def _profile_md(stats, result, rate) -> str:
    totals, rows = _categories(stats)
    idle = totals.get('idle (waiting in the wait set)', 0.0)
    busy = sum(totals.values()) - idle
    md = [f'### Profile of the node at {rate / 1e3:g} kHz, free motion (cProfile)\n',
          f'`python -m cProfile -o … -m collision_detector.ros.node …` for the whole case '
          f'(warm-up, pause, measurement; the node exits with status 0 on SIGINT and the '
          f'profile is written). Under the profiler the node dropped '
          f"{result['dropped']:.1f} % at {common.fmt(result['cpu'], 0)} % CPU (cProfile "
          f"slows Python code, not C), p99 {common.fmt(result['latency_p99'], 2)} ms. Own "
          f'time per category, as a share of the busy time ({busy:.1f} s; the main '
          f"thread's wait in the wait set, {idle:.1f} s, is idle). C calls count as their "
          "own time: rclpy's take and publish include rmw, the CDR (de)serialization and "
          "the conversion between Python and C messages (the message classes' Python "
          'setters called from that conversion are counted apart).\n']
    shares = sorted(((v, k) for k, v in totals.items() if k != 'idle (waiting in the wait '
                     'set)'), reverse=True)
    md.append(common.md_table(['category', 'own time (s)', 'share of busy time'],
                              [[k, f'{v:.2f}', f'{100 * v / max(busy, 1e-9):.0f} %']
                               for v, k in shares], 'lrr'))
    md.append('\nTop functions by own time:\n')
    md.append(common.md_table(
        ['function', 'calls', 'own (s)', 'cumulative (s)', 'category'],
        [[f'`{label}`', calls, f'{own:.2f}', f'{cumulative:.2f}', category]
         for own, calls, cumulative, label, category in rows[:14]], 'lrrrl'))
    return '\n'.join(md) + '\n'
