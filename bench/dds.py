"""
The node over real DDS on localhost: drops, end-to-end latency and CPU share at kHz rates.

Each case runs three processes (``bench/dds_publisher.py``), all with
``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`` and a ``ROS_DOMAIN_ID`` of this run's own:

- the detector, ``python -m collision_detector.ros.node --ros-args --params-file
  config/paper_robot.yaml``, or the baseline relay (WrenchStamped in, the same out,
  ``rclpy.spin``);
- the cell's driver: ``wrench`` at the case's rate and ``joint_states`` at 500 Hz, computed
  first, then published on the wall clock with the wall clock as header stamps;
- a receiver of ``~/compensated_wrench`` (matched to the publication by its header stamp:
  the end-to-end latency) and ``~/collision`` (one per processed wrench).

The driver warms up, pauses the wrenches briefly (the node's queue drains), then streams the
measured wrenches. This module samples the processes' CPU times from ``/proc`` meanwhile.
"""

import json
import os
from pathlib import Path
import pstats
import signal
import subprocess
import sys
import tempfile
import time

import numpy as np

from . import common

FULL = {'warm': 2.0, 'gap': 0.5, 'measure': 10.0, 'rates': (1000, 2000, 5000),
        'relay': True, 'search': 3, 'profile': True}
QUICK = {'warm': 0.5, 'gap': 0.3, 'measure': 1.0, 'rates': (1000,), 'relay': False,
         'search': 0, 'profile': False}
KEEP_UP_DROPS = 1.0  # %: a rate is sustained below this share of dropped wrenches
KEEP_UP_PUBLISHER = 0.98  # and when the driver achieved this share of the nominal rate
NODE_TOPICS = ('/collision_detector/compensated_wrench', '/collision_detector/collision')
RELAY_TOPIC = '/relay/out'
LABELS = {('node', True): 'node, take_all true (after)',
          ('node', False): 'node, take_all false (before)',
          ('relay', True): 'minimal rclpy relay (baseline)'}
STOP_TIMEOUT = 5.0


def _domain(k: int) -> int:
    """Return the ROS_DOMAIN_ID of case k: 120-169, from this process's id."""
    return 120 + (os.getpid() + k) % 50


def _env(domain: int) -> dict:
    env = dict(os.environ)
    env.update(ROS_AUTOMATIC_DISCOVERY_RANGE='LOCALHOST', ROS_DOMAIN_ID=str(domain),
               PYTHONPATH=os.pathsep.join(filter(None, (str(common.REPO_ROOT),
                                                        env.get('PYTHONPATH')))),
               PYTHONUNBUFFERED='1')
    env.setdefault('RMW_IMPLEMENTATION', 'rmw_fastrtps_cpp')
    env.pop('ROS_LOCALHOST_ONLY', None)
    return env


def _start(command, env, log: Path) -> subprocess.Popen:
    with open(log, 'wb') as stream:
        return subprocess.Popen(command, env=env, cwd=common.REPO_ROOT, stdout=stream,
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


def _ticks(pid: int) -> float:
    """Return the CPU time (user + system, s) a process has used, from /proc."""
    try:
        with open(f'/proc/{pid}/stat', encoding='ascii') as stream:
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


def _case(kind: str, rate: int, take_all: bool, plan: dict, domain: int, work: Path,
          profile: Path = None) -> dict:
    """Run one case (node or relay at one rate) and return its figures."""
    env = _env(domain)
    tag = f"{kind}_{rate}_{'all' if take_all else 'one'}{'_prof' if profile else ''}"
    py = sys.executable
    if kind == 'node':
        command = [py] + (['-m', 'cProfile', '-o', str(profile)] if profile else []) + [
            '-m', 'collision_detector.ros.node', '--ros-args', '--params-file',
            str(common.CONFIGS['paper'])]
        stamped, count = NODE_TOPICS
    else:
        command = [py, '-m', 'bench.dds_publisher', 'relay']
        stamped, count = RELAY_TOPIC, ''
    ready, received, published = (work / f'{tag}.ready', work / f'{tag}_recv.npz',
                                  work / f'{tag}_pub.npz')
    logs = {name: work / f'{tag}_{name}.log' for name in ('target', 'receiver', 'driver')}
    processes = {}
    load = os.getloadavg()[0]
    try:
        processes['target'] = _start(command, env, logs['target'])
        processes['receiver'] = _start(
            [py, '-m', 'bench.dds_publisher', 'receive', '--stamped', stamped, '--count',
             count, '--ready', str(ready), '--out', str(received)], env, logs['receiver'])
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
             str(plan['warm']), '--gap', str(plan['gap']), '--measure', str(plan['measure']),
             '--joints', '1' if kind == 'node' else '0', '--out', str(published)],
            env, logs['driver'])
        cpu, others = [], []  # (wall ns, {process: CPU s}), (wall ns, {pid: CPU s})
        deadline = time.monotonic() + 90.0 + plan['warm'] + plan['gap'] + plan['measure']
        while processes['driver'].poll() is None:
            cpu.append((time.time_ns(), {name: _ticks(p.pid)
                                         for name, p in processes.items()}))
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
    result = _figures(kind, rate, take_all, np.load(published), np.load(received), cpu,
                      others)
    result['load'] = load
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


def _figures(kind, rate, take_all, pub, rec, cpu, others) -> dict:
    stamps, sent, measured = pub['due'], pub['published'], pub['measured']
    window = (float(sent[measured][0]), float(sent[measured][-1]))
    index = np.clip(np.searchsorted(stamps, rec['stamps']), 0, stamps.size - 1)
    matched = (stamps[index] == rec['stamps']) & measured[index]
    latency = (rec['arrivals'][matched] - sent[index[matched]]) * 1e-6  # ms
    compensated = int(matched.sum())
    if kind == 'node':
        after = rec['counted'] >= pub['gap_middle']
        processed = int(after.sum())
        flagged = int(rec['flags'][after].sum())
    else:
        processed, flagged = compensated, 0
    published = int(measured.sum())
    late = (sent - stamps) * 1e-3  # µs behind schedule
    span = (window[1] - window[0]) * 1e-9
    node_cpu = _cpu_share(cpu, 'target', window)
    return {
        'cpu_per_wrench': 1e4 * node_cpu * span / max(processed, 1),  # µs
        'kind': kind, 'rate': rate, 'take_all': take_all, 'published': published,
        'processed': processed, 'compensated': compensated,
        'dropped': 100.0 * (published - processed) / max(published, 1),
        'faults': processed - compensated if kind == 'node' else 0,
        'flagged': flagged,
        'latency_median': common.percentile(latency, 50),
        'latency_p99': common.percentile(latency, 99),
        'latency_max': common.finite_max(latency),
        'cpu': node_cpu,
        'cpu_driver': _cpu_share(cpu, 'driver', window),
        'cpu_receiver': _cpu_share(cpu, 'receiver', window),
        'cpu_other': _others_share(others, window),
        'achieved': (published - 1) / span if span > 0 else float('nan'),
        'late_p99': common.percentile(late[pub['measured']], 99),
        'late_max': common.finite_max(late[pub['measured']]),
    }


def _sustained(result: dict) -> bool:
    return (result['dropped'] < KEEP_UP_DROPS
            and result['achieved'] >= KEEP_UP_PUBLISHER * result['rate'])


def _search(grid: list, run, steps: int) -> list:
    """Bisect (500 Hz steps) between the highest sustained and the lowest failing rate."""
    extra = []
    for _ in range(steps):
        tried = sorted(grid + extra, key=lambda r: r['rate'])
        good = [r['rate'] for r in tried if _sustained(r)]
        bad = [r['rate'] for r in tried if not _sustained(r) and r['rate'] > max(good or [0])]
        if not good:
            low, high = 0, min(r['rate'] for r in tried)
        elif not bad:
            low, high = max(good), 2 * max(good)
        else:
            low, high = max(good), min(bad)
        rate = int(round((low + high) / 1000.0) * 500)
        if rate in (low, high) or rate <= 0:
            break
        extra.append(run(rate))
    return extra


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

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(12, 4.6))
    fig.subplots_adjust(bottom=0.22, wspace=0.28)
    styles = {('node', True): ('tab:blue', 'o-'), ('node', False): ('tab:orange', 's--'),
              ('relay', True): ('tab:gray', '^:')}
    for key, (color, style) in styles.items():
        series = sorted((r for r in results if (r['kind'], r['take_all']) == key),
                        key=lambda r: r['rate'])
        if not series:
            continue
        rates = [r['rate'] / 1e3 for r in series]
        ax1.plot(rates, [r['latency_p99'] for r in series], style, color=color,
                 label=LABELS[key])
        ax2.plot(rates, [r['dropped'] for r in series], style, color=color, label=LABELS[key])
    ax1.axhline(2.0, color='tab:red', lw=0.8, ls='-.', label='goal at 1 kHz: 2 ms')
    ax1.set_yscale('log')
    ax1.set_xlabel('wrench rate (kHz), joint states 500 Hz')
    ax1.set_ylabel('p99 end-to-end latency (ms)')
    ax1.set_title('Publication of a wrench → its output at the receiver', fontsize=9)
    ax2.axhline(KEEP_UP_DROPS, color='tab:red', lw=0.8, ls='-.', label='1 % (sustained)')
    ax2.set_xlabel('wrench rate (kHz), joint states 500 Hz')
    ax2.set_ylabel('wrenches dropped (%)')
    ax2.set_title('Measured wrenches without an output', fontsize=9)
    for ax in (ax1, ax2):
        ax.grid(True, which='both', alpha=0.3)
        ax.legend(fontsize=7)
    fig.text(0.005, 0.005, f'{common.machine_line(facts)}\n{settings}', fontsize=6.5,
             va='bottom', ha='left', color='0.3')
    fig.savefig(path, dpi=110)
    plt.close(fig)


def run(out, figures, facts: dict, quick: bool = False) -> str:
    """Run the DDS cases, write ``figures/dds.png`` and return the section's markdown."""
    plan = QUICK if quick else FULL
    out, figures = Path(out), Path(figures)
    started = time.perf_counter()
    counter = iter(range(1000))
    results, profile_result, profile_stats = [], None, None
    with tempfile.TemporaryDirectory(prefix='dds_bench_') as tmp:
        work = Path(tmp)

        def case(kind, rate, take_all=True, profile=None):
            result = _case(kind, rate, take_all, plan, _domain(next(counter)), work, profile)
            label = LABELS[(kind, take_all)]
            print(f'[bench] dds {label} {rate} Hz: dropped '
                  f"{result['dropped']:.1f} %, p99 {result['latency_p99']:.2f} ms "
                  f'({time.perf_counter() - started:.0f} s)', file=sys.stderr)
            return result

        for rate in plan['rates']:
            results.append(case('node', rate, True))
            if plan['relay']:
                results.append(case('relay', rate))
        grid = [r for r in results if r['kind'] == 'node' and r['take_all']]
        grid += _search(grid, lambda rate: case('node', rate, True), plan['search'])
        results = [r for r in results if r not in grid] + grid
        sustained = [r['rate'] for r in grid if _sustained(r)]
        top = max(sustained) if sustained else min(r['rate'] for r in grid)
        if plan['profile']:
            path = work / 'node.prof'
            profile_result = case('node', top, True, profile=path)
            profile_stats = pstats.Stats(str(path))
    seconds = time.perf_counter() - started
    settings = (f"warm-up {plan['warm']} s, wrench pause {plan['gap']} s, measured "
                f"{plan['measure']} s per case; driver, node and receiver in three processes; "
                'Fast DDS on localhost')
    _fig(results, facts, figures / 'dds.png', settings)
    headline = _headline(results, grid, sustained)
    sections = out / 'sections'
    sections.mkdir(parents=True, exist_ok=True)
    (sections / 'dds.json').write_text(json.dumps(
        {'headline': headline, 'results': results, 'seconds': seconds, 'facts': facts},
        indent=1, default=float), encoding='utf-8')
    return _markdown(results, grid, sustained, top, profile_result, profile_stats, plan,
                     settings, facts, seconds, headline)


def _headline(results, grid, sustained) -> dict:
    at_1k = [r for r in grid if r['rate'] == 1000]
    return {'p99_1khz': at_1k[0]['latency_p99'] if at_1k else float('nan'),
            'sustained': max(sustained) if sustained else 0,
            'tried': sorted(r['rate'] for r in grid)}


def _row(r: dict) -> list:
    return [LABELS[(r['kind'], r['take_all'])], f"{r['rate'] / 1e3:g} kHz", r['published'],
            r['processed'], common.fmt(r['dropped'], 1), r['faults'] if r['kind'] == 'node'
            else '–', common.fmt(r['latency_median'], 2), common.fmt(r['latency_p99'], 2),
            common.fmt(r['latency_max'], 1), common.fmt(r['cpu'], 0),
            common.fmt(r['cpu_per_wrench'], 0),
            f"{r['achieved']:.0f}", common.fmt(r['late_p99'] / 1e3, 2),
            common.fmt(r['cpu_driver'], 0), common.fmt(r['cpu_receiver'], 0),
            common.fmt(r['cpu_other'], 0), f"{r['load']:.2f}"]


def _markdown(results, grid, sustained, top, profile_result, stats, plan, settings, facts,
              seconds, headline) -> str:
    md = [f"**Headline: p99 end-to-end latency at 1 kHz {common.fmt(headline['p99_1khz'], 2)}"
          f' ms (goal < 2 ms); highest sustained wrench rate '
          f"{headline['sustained'] / 1e3:g} kHz** (< {KEEP_UP_DROPS:g} % dropped, tried "
          f"{', '.join(f'{r / 1e3:g}' for r in headline['tried'])} kHz; goal 5 kHz).\n",
          f'{settings}; {seconds:.0f} s in all. Each case starts its own processes in a '
          'ROS domain of its own (`ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST`): the detector '
          '(`python -m collision_detector.ros.node --ros-args --params-file '
          'config/paper_robot.yaml`, `-p input.take_all:=false` for "before"), the driver '
          "(`bench/dds_publisher.py publish`: the paper robot's motion cycle from "
          '`SimulatedCell`, no push, computed and turned into messages first, then '
          '`wrench` at the rate and `joint_states` at 500 Hz, reliable, depth 100, on an '
          'absolute wall-clock schedule, sleeping until 60 µs before each message and '
          'spinning the rest; header stamps = the wall-clock time (`time.time_ns()`) each '
          'sample is due, i.e. its acquisition time as a driver stamps it, the actual '
          'publication time being recorded apart: stamping with the publication time '
          "would pair a late sample's content with a later time, and the compensation "
          'error of that mismatch raised false collisions at the rates where the driver '
          'runs late) and the '
          'receiver (`bench/dds_publisher.py receive`: raw takes on a wait set of its own, '
          'reliable, depth 1000). Latency = arrival of `~/compensated_wrench` at the '
          "receiver − the wrench's publication (matched by stamp), so it includes both DDS hops "
          "and the receiver's wake-up. `~/collision` (Bool, no stamp) is published right "
          'before `~/compensated_wrench` in the same callback, so its latency is the same '
          'to within one publish call; it is counted: one per processed wrench. '
          '"processed" = `~/collision` messages after the wrench pause, "dropped" = '
          "measured wrenches without one (the node's input queue, best effort depth 200, "
          'overflowed), "faults" = processed wrenches without a compensated wrench '
          '(fail-safe samples). CPU = % of one core over the measured window (from '
          '`/proc/<pid>/stat`, all threads, DDS\'s included); "others" = every other process '
          '(`/proc/*/stat`, sampled every 0.5 s, over a span covering the window), i.e. '
          'other work sharing the 2 cores. "driver rate" is the rate the driver achieved; "late '
          'p99" how far behind its schedule it published. The '
          'baseline relay (`bench/dds_publisher.py relay`) is a minimal rclpy node: '
          '`wrench` in (same QoS as the node), the same WrenchStamped out '
          '(stamped, so its latency is measured the same way), `rclpy.spin`.\n']
    order = {('node', True): 0, ('node', False): 1, ('relay', True): 2}
    rows = [_row(r) for r in sorted(
        results, key=lambda r: (r['rate'], order[(r['kind'], r['take_all'])]))]
    md.append(common.md_table(
        ['case', 'wrench rate', 'published', 'processed', 'dropped (%)', 'faults',
         'latency median (ms)', 'p99 (ms)', 'max (ms)', 'node CPU (%)',
         'node CPU per wrench (µs)', 'driver rate (Hz)',
         'driver late p99 (ms)', 'driver CPU (%)', 'receiver CPU (%)', 'others CPU (%)',
         'load (1 min)'], rows, 'l' + 'r' * 16))
    busy = [r for r in results if r['cpu_other'] > 20.0]
    if busy:
        md.append('\n**Disturbed: other work used more than 20 % of a core during ' + ', '.join(
            f"{LABELS[(r['kind'], r['take_all'])]} {r['rate'] / 1e3:g} kHz "
            f"({r['cpu_other']:.0f} %)" for r in busy) + '; on 2 cores that competes '
            'directly with the node, driver and receiver. Rerun on a quiet machine '
            '(`bash scripts/bench.sh --only dds`) before quoting these.**')
    flagged = [r for r in results if r['flagged']]
    if flagged:
        md.append('\nSamples flagged as collisions (no push in these streams: false '
                  'alarms or fail-safe): ' + ', '.join(
                      f"{LABELS[(r['kind'], r['take_all'])]} {r['rate'] / 1e3:g} kHz: "
                      f"{r['flagged']}" for r in flagged) + '.')
    md.append('\n![dds](figures/dds.png)\n')
    md.append(_verdict(grid, sustained, top, results))
    if stats is not None:
        md.append(_profile_md(stats, profile_result, top))
    return '\n'.join(md) + '\n'


def _verdict(grid, sustained, top, grid_all) -> str:
    lines = ['### Highest sustained rate\n']
    if not sustained:
        return '\n'.join(lines + ['No rate tried was sustained.\n'])
    failing = [r for r in grid if not _sustained(r) and r['rate'] > top]
    driver_short = [r for r in grid if r['achieved'] < KEEP_UP_PUBLISHER * r['rate']]
    text = (f'With `input.take_all` true the node keeps up (< {KEEP_UP_DROPS:g} % dropped) '
            f'up to {top / 1e3:g} kHz of the rates tried')
    if failing:
        first = min(failing, key=lambda r: r['rate'])
        text += (f"; at {first['rate'] / 1e3:g} kHz it drops {first['dropped']:.0f} % with "
                 f"{common.fmt(first['cpu'], 0)} % CPU: it processes "
                 f"{first['processed'] / first['published'] * first['rate']:.0f} wrenches/s")
    text += '.'
    relay = [r for r in grid_all if r['kind'] == 'relay' and not _sustained(r)]
    if relay:
        worst = max(relay, key=lambda r: r['rate'])
        text += (' The minimal relay, which only takes and publishes, is bounded alike: at '
                 f"{worst['rate'] / 1e3:g} kHz it passes "
                 f"{worst['processed'] / worst['published'] * worst['rate']:.0f} wrenches/s "
                 f"at {common.fmt(worst['cpu'], 0)} % CPU "
                 f"({common.fmt(worst['cpu_per_wrench'], 0)} µs of CPU per wrench, the "
                 'node at its top rate ' + common.fmt(min(
                     (r for r in grid if r['rate'] == top), key=lambda r: r['dropped'])[
                         'cpu_per_wrench'], 0) + ' µs).')
    if driver_short:
        text += (' The driver itself fell short of the nominal rate at ' + ', '.join(
            f"{r['rate'] / 1e3:g} kHz ({r['achieved']:.0f} Hz)" for r in driver_short)
            + ': there the test, not the node, is the limit.')
    lines.append(text + '\n')
    return '\n'.join(lines)


def _profile_md(stats, result, rate) -> str:
    totals, rows = _categories(stats)
    idle = totals.get('idle (waiting in the wait set)', 0.0)
    busy = sum(totals.values()) - idle
    md = [f'### Profile of the node at {rate / 1e3:g} kHz (take_all true, cProfile)\n',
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
