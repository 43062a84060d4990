"""
Accuracy benchmarks on the simulated cell: Table 2, sweeps, false alarms, the tuning trace.

Every number comes from the offline replay of :class:`SimulatedCell` events through the
core :class:`Pipeline`, scored by :mod:`collision_detector.sim.evaluation` (the demo's and
the tests' scoring). Table 2 replays the whole ten-cycle run, as
``python -m collision_detector.sim.demo --offline`` does; the sweeps replay each push from
``LEAD`` s before its onset to ``TAIL`` s after its release with a fresh pipeline (the
detector's state between pushes does not carry over: it is idle then), which is what makes
dozens of configurations affordable.
"""

from dataclasses import replace
import math
import pickle

from collision_detector.model.dynamics import RobotDynamics
from collision_detector.pipeline import Pipeline
from collision_detector.sim.cell import (CellConfig, SimulatedCell, TABLE2_DISTANCES,
                                         table2_pushes)
from collision_detector.sim.evaluation import (judge_events, replay, Scorer,
                                               SEED_FORCE_ERROR, SEED_POSITION_ERROR)
import numpy as np

from . import common

LEAD = 0.5
TAIL = 0.05
DEFAULT_CELL = CellConfig()
MOMENT_PER_FORCE = DEFAULT_CELL.moment_noise / DEFAULT_CELL.force_noise  # 0.04 m
DEFAULT_CELL_WANDER = 5.0

FULL = {
    'noise': (0.01, 0.02, 0.05, 0.1, 0.2, 0.5, 1.0),
    'noise_seeds': (0, 1),
    'wander': (0.0, 1.0, 2.0, 5.0, 10.0, 20.0, 30.0),
    'model': (0.0, 0.01, 0.02, 0.05, 0.10),
    'model_seeds': (0, 1, 2),
    'pushes': tuple(range(10)),
    'fa_cycles_default': 40,
    'fa_cycles_per_task': 10,
    'fa_cycles_sweep': 2,
    'table2_cycles': 10,
}
QUICK = {
    'noise': (0.05, 0.5),
    'noise_seeds': (0,),
    'wander': (5.0,),
    'model': (0.05,),
    'model_seeds': (0,),
    'pushes': (0,),
    'fa_cycles_default': 0.1,
    'fa_cycles_per_task': 0.1,
    'fa_cycles_sweep': 0.05,
    'table2_cycles': 1,
}


def _cell_config(sigma_f: float = DEFAULT_CELL.force_noise, seed: int = 0) -> CellConfig:
    return replace(DEFAULT_CELL, force_noise=sigma_f, moment_noise=sigma_f * MOMENT_PER_FORCE,
                   seed=seed)


def _detector(model):
    """Return the detector's dynamics: the true robot, or (level, seed) perturbed."""
    if model is None or model[0] == 0.0:
        return common.dynamics('paper')
    return RobotDynamics(common.perturbed_description('paper', *model))


def _push_row(push, method: str) -> dict:
    return {
        'method': method, 'index': push.index, 'link': push.link, 'true_link': push.true_link,
        'distance': push.distance if np.all(np.isfinite(push.true_point)) else math.nan,
        'force_error': push.force_error, 'position_error': push.position_error,
        'position_error_mm': 1e3 * push.position_error_m,
        'seed_force_error': push.seed_force_error,
        'seed_position_error': push.seed_position_error, 'latency': push.latency,
        'well_conditioned': bool(push.well_conditioned), 'conditioning': push.conditioning,
        'detected': bool(np.isfinite(push.latency)),
    }


def table2_task(method: str, cycles: int) -> dict:
    """Replay the ten-cycle Table 2 run (or its first ``cycles``) with one localizer."""
    dynamics = common.dynamics('paper')
    motion = common.cycle('paper')
    pushes = table2_pushes(dynamics, motion)[:cycles]
    cell = SimulatedCell(dynamics, motion, pushes, DEFAULT_CELL)
    t_end = cycles * motion.period if cycles > 1 else pushes[0].release + 0.3
    pipeline = Pipeline(common.dynamics('paper'), common.pipeline_config('paper', method))
    score = replay(pipeline, cell.run(t_end), pushes)
    return {'rows': [_push_row(push, method) for push in score.pushes],
            'false_events': len(score.false_events), 'free_time': score.free_time,
            'free_rms': score.free_rms.tolist(), 'samples': score.samples}


def push_task(sigma_f: float, seed: int, wander_deg: float, indices, model=None) -> list:
    """
    Replay each chosen Table 2 push in its own window, with both localizers.

    Parameters
    ----------
    sigma_f : float
        Sensor force noise, N (moment noise in the default proportion).
    seed : int
        Cell noise seed; the pushes' wander seeds start at 100 seed.
    wander_deg : float
        Spread of each push's force direction, degrees.
    indices : sequence of int
        Pushes (0-9) to replay.
    model : tuple or None
        (level, seed) of the detector's model error; None for the true model.

    """
    dynamics = common.dynamics('paper')
    motion = common.cycle('paper')
    pushes = table2_pushes(dynamics, motion, wander_deg=wander_deg, seed=100 * seed)
    rows = []
    for index in indices:
        push = pushes[index]
        cell = SimulatedCell(dynamics, motion, (push,), _cell_config(sigma_f, seed))
        events = list(cell.run(push.release + TAIL, t_start=push.onset - LEAD))
        for method in common.METHODS:
            pipeline = Pipeline(_detector(model), common.pipeline_config('paper', method))
            score = replay(pipeline, events, (push,))
            row = _push_row(score.pushes[0], method)
            row['index'] = index
            row['false_events'] = len(score.false_events)
            rows.append(row)
    return rows


def free_task(sigma_f: float, seed: int, t_start: float, t_end: float, model=None) -> dict:
    """Replay collision-free motion; count false events, flagged time and residual RMS."""
    dynamics = common.dynamics('paper')
    motion = common.cycle('paper')
    cell = SimulatedCell(dynamics, motion, (), _cell_config(sigma_f, seed))
    pipeline = Pipeline(_detector(model), common.pipeline_config('paper'))
    scorer = Scorer(())
    flagged = 0
    for stamp, result, truth in judge_events(pipeline, cell.run(t_end, t_start=t_start)):
        scorer.add(stamp, result.collision, result.compensated, result.contact, truth,
                   result.fault)
        flagged += bool(result.collision and result.fault is None)
    score = scorer.score()
    return {'false_events': len(score.false_events), 'free_time': score.free_time,
            'free_rms': score.free_rms.tolist(), 'free_max': score.free_max.tolist(),
            'flagged': flagged / max(score.samples - score.faults, 1),
            'samples': score.samples}


def trace_task(index: int, quick: bool) -> dict:
    """Record the compensated wrench, thresholds and flag over one cycle with one push."""
    dynamics = common.dynamics('paper')
    motion = common.cycle('paper')
    push = table2_pushes(dynamics, motion)[index]
    cycle_start = math.floor(push.onset / motion.period) * motion.period
    push = replace(push, onset=push.onset - cycle_start)
    cell = SimulatedCell(dynamics, motion, (push,), DEFAULT_CELL)
    t_start, t_end = (push.onset - 0.3, push.release + 0.3) if quick else (0.0, motion.period)
    pipeline = Pipeline(common.dynamics('paper'), common.pipeline_config('paper'))
    stamps, compensated, thresholds, flags, contact = [], [], [], [], []
    for stamp, result, truth in judge_events(pipeline, cell.run(t_end, t_start=t_start)):
        if result.compensated is None:
            continue
        stamps.append(stamp)
        compensated.append(result.compensated)
        thresholds.append(result.thresholds)
        flags.append(result.collision)
        contact.append(truth.in_contact)
    return {'stamp': np.array(stamps), 'compensated': np.array(compensated),
            'thresholds': np.array(thresholds), 'collision': np.array(flags),
            'in_contact': np.array(contact), 'push': push, 'index': index,
            'period': motion.period}


# ---------------------------------------------------------------------------- summaries


def _summary(rows, method: str) -> dict:
    rows = [r for r in rows if r['method'] == method]
    error = np.array([r['position_error'] for r in rows])
    latency = np.array([r['latency'] for r in rows])
    return {
        'median': float(np.nanmedian(error)) if np.any(np.isfinite(error)) else math.nan,
        'worst': common.finite_max(error),
        'estimated': int(np.sum(np.isfinite(error))),
        'count': len(rows),
        'well': float(np.mean([r['well_conditioned'] for r in rows])) if rows else math.nan,
        'detected': float(np.mean([r['detected'] for r in rows])) if rows else math.nan,
        'latency_median': common.percentile(latency, 50),
        'latency_p99': common.percentile(latency, 99),
        'force_worst': common.finite_max([r['force_error'] for r in rows]),
        'false_events': int(sum(r.get('false_events', 0) for r in rows)),
    }


def _fa_rate(events: int, seconds: float) -> str:
    if seconds <= 0:
        return '–'
    rate = 3600.0 * events / seconds
    if events == 0:
        return f'0 (< {3600.0 * 3.0 / seconds:.0f} at 95 %)'
    return f'{rate:.0f}'


# ---------------------------------------------------------------------------- figures


def _caption(fig, facts: dict, settings: str):
    fig.text(0.005, 0.005, f'{common.machine_line(facts)}\n{settings}', fontsize=6.5,
             va='bottom', ha='left', color='0.3')


def _save(fig, path):
    fig.savefig(path, dpi=110)
    import matplotlib.pyplot as plt
    plt.close(fig)


def _fig_distance(table2, facts, path, settings):
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7.5, 4.6))
    fig.subplots_adjust(bottom=0.2)
    ax.plot(np.array(TABLE2_DISTANCES) * 1e3, SEED_POSITION_ERROR, 'ks--',
            label="seed's Table 2 (its ΔP_D)")
    styles = {'least_squares': ('tab:blue', 'o'), 'projection': ('tab:orange', '^')}
    for method in common.METHODS:
        rows = table2[method]['rows']
        color, marker = styles[method]
        d = np.array([r['distance'] for r in rows]) * 1e3
        ax.plot(d, [r['position_error'] for r in rows], marker, color=color, ls='none',
                label=f'ours, {method} (Euclidean %)')
        ax.plot(d, [r['seed_position_error'] for r in rows], marker, color=color, ls='none',
                mfc='none', label=f"ours, {method} (seed's ΔP_D)")
    ax.set_yscale('log')
    ax.set_xlabel('distance of the contact from the sensor (mm)')
    ax.set_ylabel('position error (% of distance)')
    ax.set_title('Table 2 pushes: position error against distance')
    ax.grid(True, which='both', alpha=0.3)
    ax.legend(fontsize=7)
    _caption(fig, facts, settings)
    _save(fig, path)


def _fig_sweep(x, series, facts, path, title, xlabel, settings, extra=None, logx=False):
    """Plot median and worst position error per method, and optional extra panels."""
    import matplotlib.pyplot as plt

    panels = 1 + len(extra or ())
    fig, axes = plt.subplots(1, panels, figsize=(5.2 * panels, 4.4), squeeze=False)
    fig.subplots_adjust(bottom=0.24, wspace=0.35)
    ax = axes[0, 0]
    colors = {'least_squares': 'tab:blue', 'projection': 'tab:orange'}
    for method in common.METHODS:
        ax.plot(x, [s[method]['median'] for s in series], 'o-', color=colors[method],
                label=f'{method}, median')
        ax.plot(x, [s[method]['worst'] for s in series], 's--', color=colors[method],
                mfc='none', label=f'{method}, worst')
    ax.axhline(max(SEED_POSITION_ERROR), color='k', ls=':', lw=1, label="seed's worst 8.7 %")
    ax.set_yscale('log')
    if logx:
        ax.set_xscale('log')
    ax.set_xlabel(xlabel)
    ax.set_ylabel('position error (% of distance)')
    ax.set_title(title, fontsize=10)
    ax.grid(True, which='both', alpha=0.3)
    ax.legend(fontsize=7)
    for k, (label, values, ylabel, log) in enumerate(extra or (), start=1):
        ax = axes[0, k]
        for name, ys in values.items():
            ax.plot(x, ys, 'o-', label=name)
        if log:
            ax.set_yscale('symlog', linthresh=1.0)
        if logx:
            ax.set_xscale('log')
        ax.set_xlabel(xlabel)
        ax.set_ylabel(ylabel)
        ax.set_title(label, fontsize=10)
        ax.grid(True, which='both', alpha=0.3)
        ax.legend(fontsize=7)
    _caption(fig, facts, settings)
    _save(fig, path)


def _fig_false_alarms(sigmas, fa, latency, facts, path, settings):
    import matplotlib.pyplot as plt

    fig, (ax1, ax2) = plt.subplots(1, 2, figsize=(11.5, 4.4))
    fig.subplots_adjust(bottom=0.24, wspace=0.45)
    rates = [3600.0 * f['false_events'] / f['free_time'] for f in fa]
    bounds = [3600.0 * 3.0 / f['free_time'] for f in fa]
    seen = [i for i, f in enumerate(fa) if f['false_events'] > 0]
    none = [i for i, f in enumerate(fa) if f['false_events'] == 0]
    ax1.plot([sigmas[i] for i in seen], [rates[i] for i in seen], 'ro-',
             label='false events / h')
    ax1.plot([sigmas[i] for i in none], [bounds[i] for i in none], 'gv', ls='none',
             label='none seen: 95 % upper bound')
    ax1.set_xscale('log')
    ax1.set_yscale('log')
    ax1.set_ylim(1.0, 10.0 * max(rates + bounds))
    twin = ax1.twinx()
    twin.plot(sigmas, [100.0 * f['flagged'] for f in fa], 'k.:', lw=1,
              label='time flagged (%, right axis)')
    twin.set_ylim(-2, 102)
    twin.set_ylabel('time flagged in free motion (%)')
    twin.legend(fontsize=7, loc='center left')
    ax1.axvline(DEFAULT_CELL.force_noise, color='0.6', lw=1, ls='--')
    ax1.set_xlabel('sensor force noise σ_F (N), σ_M = 0.04 m × σ_F')
    ax1.set_ylabel('per hour of collision-free motion')
    ax1.set_title("False collision events at the paper's thresholds", fontsize=10)
    ax1.grid(True, which='both', alpha=0.3)
    ax1.legend(fontsize=7, loc='lower right')
    ax2.plot(sigmas, [1e3 * x['latency_median'] for x in latency], 'o-', label='median')
    ax2.plot(sigmas, [1e3 * x['latency_p99'] for x in latency], 's--', label='p99')
    ax2.set_xscale('log')
    ax2.axvline(DEFAULT_CELL.force_noise, color='0.6', lw=1, ls='--')
    ax2.set_xlabel('sensor force noise σ_F (N)')
    ax2.set_ylabel('detection latency from push onset (ms)')
    ax2.set_title('Detection latency (100 N pushes, 20 ms rise; no point: flag already up)',
                  fontsize=9)
    ax2.grid(True, which='both', alpha=0.3)
    ax2.legend(fontsize=7)
    _caption(fig, facts, settings)
    _save(fig, path)


def _fig_trace(trace, nominal, facts, path, settings):
    import matplotlib.pyplot as plt

    t = trace['stamp']
    comp, thr = trace['compensated'], trace['thresholds']
    fig, axes = plt.subplots(4, 1, figsize=(10, 9), sharex=True,
                             gridspec_kw={'height_ratios': [1.2, 2, 2, 0.8]})
    fig.subplots_adjust(bottom=0.1, hspace=0.12, top=0.94)
    names = ('x', 'y', 'z')
    colors = ('tab:red', 'tab:green', 'tab:blue')
    for k in range(3):
        axes[0].plot(t, comp[:, k], color=colors[k], lw=0.8, label=f'F{names[k]}')
    axes[0].set_ylabel('F (N), full scale')
    axes[0].legend(fontsize=7, ncol=3, loc='upper left')
    for row, offset, unit, limit in ((1, 0, 'N', 1.5), (2, 3, 'N m', 0.15)):
        ax = axes[row]
        for k in range(3):
            ax.plot(t, comp[:, offset + k], color=colors[k], lw=0.6,
                    label=f'{"F" if offset == 0 else "M"}{names[k]}')
            ax.fill_between(t, -thr[:, offset + k], thr[:, offset + k], color=colors[k],
                            alpha=0.08, lw=0)
        band = nominal[offset]
        ax.axhline(band, color='k', ls='--', lw=0.8, label=f'nominal ±{band:g} {unit}')
        ax.axhline(-band, color='k', ls='--', lw=0.8)
        ax.plot(t, np.max(thr[:, offset:offset + 3], axis=1), color='0.4', lw=0.6,
                label='widest immediate threshold (shaded: per axis)')
        ax.set_ylim(-limit, limit)
        ax.set_ylabel(f'compensated {"force" if offset == 0 else "moment"} ({unit})')
        ax.legend(fontsize=6.5, ncol=3, loc='upper left')
    axes[3].fill_between(t, 0, trace['in_contact'].astype(float), step='post', color='0.8',
                         label='push on (truth)')
    axes[3].step(t, trace['collision'].astype(float), where='post', color='tab:red',
                 label='collision flag')
    axes[3].set_yticks([0, 1])
    axes[3].set_ylabel('flag')
    axes[3].set_xlabel('time in the cycle (s)')
    axes[3].legend(fontsize=7, loc='upper left')
    for ax in axes:
        ax.grid(True, alpha=0.3)
    push = trace['push']
    axes[0].set_title(f"One motion cycle, Table 2 push {trace['index'] + 1} (100 N on link "
                      f'{push.link}, onset {push.onset:.2f} s); shaded bands: the immediate '
                      "stage's widened thresholds", fontsize=9)
    _caption(fig, facts, settings)
    _save(fig, path)


# ---------------------------------------------------------------------------- the part


def run(out, figures, facts: dict, quick: bool = False, jobs: int = 2,
        reuse: bool = False) -> dict:
    """
    Run every accuracy benchmark; write the figures; return markdown and headline figures.

    Parameters
    ----------
    out : pathlib.Path
        Report directory.
    figures : pathlib.Path
        Figure directory (inside ``out``).
    facts : dict
        :func:`common.machine` facts, quoted in each figure.
    quick : bool
        A tiny case (one push, one or two sweep points).
    jobs : int
        Worker processes.
    reuse : bool
        Rebuild the section from the raw results of the last run (``sections/
        accuracy_raw.pickle``) instead of replaying.

    """
    plan = QUICK if quick else FULL
    period = common.cycle('paper').period
    indices = plan['pushes']
    tasks = []  # (kind, key, function, args)
    for method in common.METHODS:
        tasks.append(('table2', method, table2_task, (method, plan['table2_cycles'])))
    for sigma in plan['noise']:
        for seed in plan['noise_seeds']:
            tasks.append(('noise', (sigma, seed), push_task,
                          (sigma, seed, DEFAULT_CELL_WANDER, indices)))
    for wander in plan['wander']:
        tasks.append(('wander', wander, push_task, (DEFAULT_CELL.force_noise, 0, wander,
                                                    indices)))
    for level in plan['model']:
        for seed in plan['model_seeds'] if level > 0 else (0,):
            tasks.append(('model', (level, seed), push_task,
                          (DEFAULT_CELL.force_noise, 0, DEFAULT_CELL_WANDER, indices,
                           (level, seed))))
            tasks.append(('model_free', (level, seed), free_task,
                          (DEFAULT_CELL.force_noise, 0, 0.0,
                           period if not quick else 0.05 * period, (level, seed))))
    # Collision-free motion: long at the default noise (split across workers), short else.
    per_task = plan['fa_cycles_per_task']
    chunks = max(1, int(round(plan['fa_cycles_default'] / per_task)))
    for k in range(chunks):
        tasks.append(('fa', (DEFAULT_CELL.force_noise, k), free_task,
                      (DEFAULT_CELL.force_noise, 0, k * per_task * period,
                       (k + 1) * per_task * period)))
    for sigma in plan['noise']:
        if sigma != DEFAULT_CELL.force_noise:
            tasks.append(('fa', (sigma, 0), free_task,
                          (sigma, 0, 0.0, plan['fa_cycles_sweep'] * period)))
    tasks.append(('trace', 4 if not quick else 0, trace_task, (4 if not quick else 0,
                                                               quick)))
    raw = out / 'sections' / 'accuracy_raw.pickle'
    if reuse and raw.exists():
        with open(raw, 'rb') as stream:
            by_kind = pickle.load(stream)
        return _report(by_kind, plan, figures, facts, quick)
    # Longest first, so the two workers finish together.
    order = sorted(range(len(tasks)), key=lambda i: tasks[i][0] not in ('table2', 'trace'))
    results = common.run_tasks(_call, [(tasks[i][2], tasks[i][3]) for i in order], jobs)
    by_kind = {}
    for i, result in zip(order, results):
        kind, key = tasks[i][0], tasks[i][1]
        by_kind.setdefault(kind, {})[key] = result
    raw.parent.mkdir(parents=True, exist_ok=True)
    with open(raw, 'wb') as stream:
        pickle.dump(by_kind, stream)
    return _report(by_kind, plan, figures, facts, quick)


def _call(function, args):
    return function(*args)


def _report(r: dict, plan: dict, figures, facts: dict, quick: bool) -> dict:
    md = []
    headline = {}
    cell = DEFAULT_CELL
    settings_cell = (f'cell: σ_F {cell.force_noise} N, σ_M {cell.moment_noise} N m, '
                     f'encoders {cell.position_noise} rad / {cell.velocity_noise} rad/s, '
                     f'{cell.wrench_rate:.0f} Hz wrench / {cell.joint_state_rate:.0f} Hz joint '
                     "states; paper's thresholds 0.4923 N / 0.05 N m")

    _table2_section(r['table2'], figures, facts, settings_cell, md, headline)
    sweeps = _sweeps_section(r, plan, figures, facts, settings_cell, md)
    _false_alarm_section(r, plan, sweeps, figures, facts, settings_cell, md, headline)
    _trace_section(r['trace'], figures, facts, settings_cell, md)
    return {'markdown': '\n'.join(md), 'headline': headline}


def _table2_section(table2, figures, facts, settings_cell, md, headline):
    """Append the seed's Table 2 side by side, for both methods, with its figure."""
    md.append("## Accuracy: the seed's Table 2, side by side\n")
    md.append(
        "The ten benchmark pushes (`table2_pushes`: 100 N in the directions of the seed's "
        "Table 2, into the surface of the links at the seed's distances, direction wander "
        f'5°, push i in motion cycle i), replayed through the core exactly as '
        '`python -m collision_detector.sim.demo --offline` does, '
        f'{settings_cell}. "ours" = |error vector| / |truth|; "ΔF_D", "ΔP_D" = the seed\'s '
        'own definitions (difference of magnitudes; sum of absolute component errors over '
        'the distance). Scored at the last sample at full force (before the release ramp). '
        'Latency: from push onset to the collision flag. "cond.": the estimate\'s '
        'conditioning figure (`least_squares`: √(λ_min/λ_max) of the stacked frames; '
        '`projection`: sine of the angle between the two frames it pairs). The cell and '
        'the detector share one exact model here, so these errors are those of noise and '
        "q̈ estimation alone; the seed's come from a real robot. How a wrong model "
        'degrades them is the model-error sweep below.\n')
    worst = {}
    for method in common.METHODS:
        rows = table2[method]['rows']
        body = []
        for row in rows:
            i = row['index']
            link = (f"{row['link']}" if row['link'] == row['true_link']
                    else f"{row['link']} (true {row['true_link']})")
            body.append([i + 1, link, common.fmt(1e3 * row['distance'], 0),
                         common.fmt(row['force_error']), common.fmt(row['seed_force_error']),
                         f'{SEED_FORCE_ERROR[i]:.2f}', common.fmt(row['position_error']),
                         common.fmt(row['seed_position_error']),
                         f'{SEED_POSITION_ERROR[i]:.2f}', common.fmt(1e3 * row['latency'], 1),
                         'yes' if row['well_conditioned'] else 'no',
                         common.fmt(row['conditioning'], 3)])
        md.append(f'### Table 2, `{method}`'
                  + (' (default)' if method == 'least_squares' else " (the seed's method)")
                  + '\n')
        md.append(common.md_table(
            ['push', 'link', 'dist (mm)', 'F ours %', 'F ΔF_D %', 'F seed %', 'P ours %',
             'P ΔP_D %', 'P seed %', 'latency (ms)', 'well-cond.', 'cond.'], body))
        w = {
            'position': common.finite_max([x['position_error'] for x in rows]),
            'position_seed_def': common.finite_max([x['seed_position_error'] for x in rows]),
            'force': common.finite_max([x['force_error'] for x in rows]),
            'force_seed_def': common.finite_max([x['seed_force_error'] for x in rows]),
            'missed': sum(not x['detected'] for x in rows),
            'wrong_link': sum(x['link'] != x['true_link'] for x in rows),
            'latency_median': common.percentile([x['latency'] for x in rows], 50),
            'latency_max': common.finite_max([x['latency'] for x in rows]),
        }
        worst[method] = w
        run_fa = table2[method]
        md.append(
            f"\nWorst of the {len(rows)} pushes: position {common.fmt(w['position'])} % "
            f"(ΔP_D {common.fmt(w['position_seed_def'])} %), force {common.fmt(w['force'])} % "
            f"(ΔF_D {common.fmt(w['force_seed_def'])} %); wrong link {w['wrong_link']}, "
            f"missed {w['missed']}; false events {run_fa['false_events']} over "
            f"{run_fa['free_time']:.0f} s of collision-free motion.\n")
    headline['table2'] = worst
    n_rows = len(table2['least_squares']['rows'])
    strict = {m: (max(worst[m]['position'], worst[m]['position_seed_def']),
                  max(worst[m]['force'], worst[m]['force_seed_def'])) for m in common.METHODS}
    headline['strict'] = strict
    md.append(
        f'**Headline (worst of the {n_rows} pushes, stricter of the two definitions).** '
        f"`least_squares`: position {common.fmt(strict['least_squares'][0])} %, force "
        f"{common.fmt(strict['least_squares'][1])} %; `projection`: position "
        f"{common.fmt(strict['projection'][0])} %, force {common.fmt(strict['projection'][1])} "
        f'%; the seed reports {max(SEED_POSITION_ERROR):.1f} % and '
        f'{max(SEED_FORCE_ERROR):.1f} %.\n')
    md.append(_projection_findings(table2['projection']['rows']))
    _fig_distance(table2, facts, figures / 'table2_position_vs_distance.png',
                  settings_cell + '; whole ten-cycle replay')
    md.append('![position error against distance](figures/table2_position_vs_distance.png)\n')


def _sweeps_section(r, plan, figures, facts, settings_cell, md) -> dict:
    """Append the noise, wander and model-error sweeps; return what the next section needs."""
    md.append('## Accuracy: sweeps\n')
    md.append(
        f'Each point replays the pushes {_pushes_text(plan)} from {LEAD} s before onset to '
        f'{TAIL} s after release with a fresh pipeline; "median" and "worst" are over those '
        "pushes. Thresholds stay at the paper's values throughout.\n")

    sigmas = list(plan['noise'])
    noise_series, latency_series = [], []
    for sigma in sigmas:
        rows = sum((r['noise'][(sigma, seed)] for seed in plan['noise_seeds']), [])
        noise_series.append({m: _summary(rows, m) for m in common.METHODS})
        latency_series.append(_summary(rows, 'least_squares'))
    fa = []
    for sigma in sigmas:
        parts = [v for (s, _), v in r['fa'].items() if s == sigma]
        fa.append(_merge_free(parts))
    _fig_sweep(sigmas, noise_series, facts, figures / 'sweep_noise.png',
               'Position error against sensor noise', 'σ_F (N), σ_M = 0.04 m × σ_F',
               f'{settings_cell.split(";")[0]} varied; wander 5°, seeds '
               f'{plan["noise_seeds"]} (pushes per point: '
               f'{len(plan["pushes"]) * len(plan["noise_seeds"])})', logx=True)
    md.append('### Position error against sensor noise\n')
    md.append(f'Pushes per point: {len(plan["pushes"])} × seeds {plan["noise_seeds"]}. '
              "The projection method's worst case is dominated by pushes during motion (see "
              '"Why the projection method fails on some pushes" above).\n')
    body = []
    for sigma, s in zip(sigmas, noise_series):
        body.append([f'{sigma:g}', f'{sigma * MOMENT_PER_FORCE:.4g}',
                     common.fmt(s['least_squares']['median']),
                     common.fmt(s['least_squares']['worst']),
                     f"{100 * s['least_squares']['well']:.0f} %",
                     common.fmt(s['projection']['median']), common.fmt(s['projection']['worst']),
                     f"{100 * s['least_squares']['detected']:.0f} %"])
    md.append(common.md_table(['σ_F (N)', 'σ_M (N m)', 'LS median %', 'LS worst %',
                               'LS well-cond.', 'proj. median %', 'proj. worst %',
                               'detected'], body))
    md.append('\n![position error against noise](figures/sweep_noise.png)\n')

    wanders = list(plan['wander'])
    wander_series = [{m: _summary(r['wander'][w], m) for m in common.METHODS} for w in wanders]
    _fig_sweep(wanders, wander_series, facts, figures / 'sweep_wander.png',
               'Position error against force-direction spread', 'wander (degrees)',
               settings_cell,
               extra=[('Fraction of pushes well conditioned',
                       {m: [s[m]['well'] for s in wander_series] for m in common.METHODS},
                       'fraction', False)])
    md.append('### Position error against the spread of force directions\n')
    md.append('At 0° on a still robot (the pushes during the holds: 2, 6, 9, 10) every frame '
              'has the same line of action, so the point is undetermined along it: '
              '`least_squares` then marks it poorly conditioned and places it where the '
              "line enters the link's tube (`skeleton.radius`, 40 mm in "
              "`config/paper_robot.yaml`: exact for the cell's radial pushes, not for "
              'slanted ones); the projection method has no such fallback (it always claims '
              'an estimate).\n')
    body = []
    for w, s in zip(wanders, wander_series):
        body.append([f'{w:g}', common.fmt(s['least_squares']['median']),
                     common.fmt(s['least_squares']['worst']),
                     f"{100 * s['least_squares']['well']:.0f} %",
                     common.fmt(s['projection']['median']),
                     common.fmt(s['projection']['worst'])])
    md.append(common.md_table(['wander (°)', 'LS median %', 'LS worst %', 'LS well-cond.',
                               'proj. median %', 'proj. worst %'], body))
    md.append('\n![position error against wander](figures/sweep_wander.png)\n')

    levels = list(plan['model'])
    model_series, model_free = [], []
    for level in levels:
        seeds = plan['model_seeds'] if level > 0 else (0,)
        rows = sum((r['model'][(level, seed)] for seed in seeds), [])
        model_series.append({m: _summary(rows, m) for m in common.METHODS})
        model_free.append(_merge_free([r['model_free'][(level, seed)] for seed in seeds]))
    pct = [100 * level for level in levels]
    _fig_sweep(pct, model_series, facts, figures / 'sweep_model.png',
               'Position error against model error', 'model error (± %, masses and CoMs)',
               settings_cell + f'; model seeds {plan["model_seeds"]}; free motion: one cycle',
               extra=[('Free-motion compensated RMS (worst axis)',
                       {'force (N)': [max(f['free_rms'][:3]) for f in model_free],
                        'moment (N m) × 10': [10 * max(f['free_rms'][3:]) for f in model_free],
                        'force threshold': [0.4923] * len(levels)}, 'RMS', False),
                      ('False events and flagged time (free motion)',
                       {'false events / h': [3600 * f['false_events']
                                             / max(f['free_time'], 1e-9)
                                             for f in model_free],
                        'time flagged (%)': [100 * f['flagged'] for f in model_free]},
                       'per hour / %', True)])
    md.append('### Position error, residual and false alarms against model error\n')
    md.append("The detector's model has every moving link's mass and each centre-of-mass "
              'component scaled by (1 + u), u uniform in ±level (seeded; inertias and the '
              'base part kept); the cell keeps the true model. A wrong model shows first as '
              "a residual in free motion and thus as false alarms at the paper's thresholds, "
              'long before it spoils the localization of a 100 N push. Where the flag is '
              "already up at a push's onset, the localizer has been fed since the flag rose "
              f'(here: since the replay window began, {LEAD} s before onset), so those '
              'position errors depend on the window and only say that the estimate is '
              'spoiled.\n')
    body = []
    for level, s, f in zip(levels, model_series, model_free):
        body.append([f'{100 * level:g}', common.fmt(s['least_squares']['median']),
                     common.fmt(s['least_squares']['worst']),
                     common.fmt(s['projection']['median']), common.fmt(s['projection']['worst']),
                     f"{100 * s['least_squares']['detected']:.0f} %",
                     common.fmt(max(f['free_rms'][:3]), 3),
                     common.fmt(max(f['free_max'][:3]), 2),
                     common.fmt(max(f['free_rms'][3:]), 4),
                     _fa_rate(f['false_events'], f['free_time']),
                     f"{100 * f['flagged']:.1f} %"])
    md.append(common.md_table(['model error ± %', 'LS median %', 'LS worst %',
                               'proj. median %', 'proj. worst %', 'pushes flagged at onset',
                               'free F RMS (N)', 'free |F| max (N)', 'free M RMS (N m)',
                               'false events / h', 'time flagged'], body))
    md.append('\n"pushes flagged at onset": a push counts as detected when the flag rises '
              'after its onset; a flag already up (a false alarm that never released) '
              'makes it undetectable as a new event.\n')
    md.append('![position error against model error](figures/sweep_model.png)\n')

    return {'sigmas': sigmas, 'fa': fa, 'latency_series': latency_series}


def _false_alarm_section(r, plan, sweeps, figures, facts, settings_cell, md, headline):
    """Append the false alarms and latency against sensor noise."""
    sigmas, fa, latency_series = sweeps['sigmas'], sweeps['fa'], sweeps['latency_series']
    md.append('## False alarms and detection latency against sensor noise\n')
    default_fa = fa[sigmas.index(DEFAULT_CELL.force_noise)] if (
        DEFAULT_CELL.force_noise in sigmas) else _merge_free(list(r['fa'].values()))
    md.append(
        f'Collision-free motion (`SimulatedCell(dynamics, cycle, (), config)`): at the '
        f"default noise {default_fa['free_time']:.0f} s ({default_fa['free_time'] / 60:.1f} "
        f'min, {plan["fa_cycles_default"]} cycles in chunks of {plan["fa_cycles_per_task"]} '
        f'with a fresh pipeline each), at the other noise levels '
        f'{plan["fa_cycles_sweep"]} cycles. Latency: from push onset to the flag, over the '
        f'noise sweep\'s pushes (so p99 of {len(plan["pushes"]) * len(plan["noise_seeds"])} '
        'pushes is about the worst). With no event seen the rate is given with its 95 % upper '
        'bound (3 / duration).\n')
    body = []
    for sigma, f, lat in zip(sigmas, fa, latency_series):
        body.append([f'{sigma:g}', f'{f["free_time"]:.0f}', f['false_events'],
                     _fa_rate(f['false_events'], f['free_time']),
                     f"{100 * f['flagged']:.2f} %", common.fmt(max(f['free_rms'][:3]), 3),
                     common.fmt(1e3 * lat['latency_median'], 1),
                     common.fmt(1e3 * lat['latency_p99'], 1),
                     f"{100 * lat['detected']:.0f} %"])
    md.append(common.md_table(['σ_F (N)', 'free motion (s)', 'false events', 'per hour',
                               'time flagged', 'free F RMS (N)', 'latency median (ms)',
                               'latency p99 (ms)', 'pushes detected'], body))
    high = [s for s, f in zip(sigmas, fa) if f['false_events'] > 0]
    if high:
        clean = [s for s, f in zip(sigmas, fa) if f['false_events'] == 0 and s < min(high)]
        md.append(f"\n**The paper's thresholds are not false-alarm free at high noise**: "
                  f'from σ_F = {min(high):g} N on (threshold 0.4923 N) the flag rises in '
                  'free motion and mostly stays up, so the pushes are no longer detected as '
                  'new events' + (f'; none was seen up to σ_F = {max(clean):g} N' if clean
                                  else '') + '. A sensor that noisy needs wider thresholds '
                  '(or filtering), which this sweep keeps fixed on purpose.\n')
    _fig_false_alarms(sigmas, fa, latency_series, facts, figures / 'false_alarms_latency.png',
                      settings_cell.split(';')[-1].strip() + '; σ varied, encoders default')
    md.append('\n![false alarms and latency](figures/false_alarms_latency.png)\n')
    headline['false_alarms'] = {'events': default_fa['false_events'],
                                'seconds': default_fa['free_time'],
                                'rate': _fa_rate(default_fa['false_events'],
                                                 default_fa['free_time'])}
    default_lat = latency_series[sigmas.index(DEFAULT_CELL.force_noise)] if (
        DEFAULT_CELL.force_noise in sigmas) else latency_series[0]
    headline['latency'] = {'median': default_lat['latency_median'],
                           'p99': default_lat['latency_p99']}


def _trace_section(traces, figures, facts, settings_cell, md):
    """Append the tuning picture: one cycle's compensated wrench, thresholds and flag."""
    trace = traces[next(iter(traces))]
    nominal = (0.4923, 0, 0, 0.05)
    _fig_trace(trace, nominal, facts, figures / 'trace.png', settings_cell)
    md.append('## The tuning picture: compensated wrench over one cycle\n')
    md.append(
        'One motion cycle of the paper robot with one push, the compensated force and '
        'moment per axis, the nominal thresholds (dashed; the settled stage compares with '
        "them, widened only by the small centred-q̈ uncertainty) and the immediate stage's "
        'widened thresholds (shaded, per axis: they open up while q̈ changes, at the steps '
        'of the bang-bang profile), and the collision flag against the truth.\n')
    on = trace['collision'] & ~trace['in_contact']
    md.append(f'Flagged samples outside the push and its release: '
              f"{int(np.sum(on & (trace['stamp'] > trace['push'].release + 0.3)))}; "
              f'compensated |F| outside it: max '
              f"{np.max(np.abs(trace['compensated'][~trace['in_contact'], :3])):.3f} N.\n")
    md.append('![compensated wrench trace](figures/trace.png)\n')


def _travel(push) -> float:
    """How far the contact point moves in the sensor frame while a push is at full force, m."""
    dynamics = common.dynamics('paper')
    motion = common.cycle('paper')
    points = []
    for t in np.linspace(push.onset + push.rise, push.release - push.rise, 40):
        placement = dynamics.sensor_M_links(motion.state(t)[0])[push.link]
        points.append(placement[:3, :3] @ push.point + placement[:3, 3])
    points = np.array(points)
    return float(np.max(np.linalg.norm(points - points[-1], axis=1)))


def _projection_findings(rows) -> str:
    """Explain the projection method's large errors: a moving point and nearly parallel lines."""
    pushes = table2_pushes(common.dynamics('paper'), common.cycle('paper'))
    body = []
    for row in rows:
        push = pushes[row['index']]
        travel = _travel(push)
        sine = row['conditioning']
        body.append([row['index'] + 1, common.cycle('paper').phase(push.onset),
                     common.fmt(row['position_error_mm'], 1), common.fmt(sine, 3),
                     common.fmt(1e3 * travel, 1),
                     common.fmt(1e3 * travel / sine if sine > 0 else math.nan, 0)])
    return ('\n#### Why the projection method fails on some pushes\n\n'
            "The seed's method intersects two frames' lines of action in the sensor frame, "
            'which assumes the contact point is fixed in the sensor frame. While the robot '
            'moves, the point travels with its link; the two lines then cross near neither '
            'position, and the miss is amplified by 1 / sin(angle between them) (the '
            'direction wander is only ±2.5° per axis, so the sine is small). The table: '
            "the error of each push against the point's travel in the sensor frame over "
            'the push at full force, and travel / sine, the scale of the error that alone '
            'predicts. On a still robot (the holds) the travel is zero and the method is '
            "fine; `least_squares` solves in the link's frame and does not have the "
            'problem.\n\n'
            + common.md_table(['push', 'phase', 'projection error (mm)', 'sine of pair angle',
                               'contact travel (mm)', 'travel / sine (mm)'], body) + '\n')


def _pushes_text(plan) -> str:
    pushes = plan['pushes']
    return 'all ten' if len(pushes) == 10 else f'{[p + 1 for p in pushes]}'


def _merge_free(parts) -> dict:
    """Combine collision-free runs: events and time add, RMS by time weight."""
    time = sum(p['free_time'] for p in parts)
    weight = [p['free_time'] / max(time, 1e-12) for p in parts]
    rms = np.sqrt(sum(w * np.square(p['free_rms']) for w, p in zip(weight, parts)))
    return {'false_events': sum(p['false_events'] for p in parts), 'free_time': time,
            'free_rms': rms.tolist(),
            'free_max': np.max([p['free_max'] for p in parts], axis=0).tolist(),
            'flagged': sum(w * p['flagged'] for w, p in zip(weight, parts))}
