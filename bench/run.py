"""
Run the benchmarks and regenerate ``bench/REPORT.md`` and ``bench/figures/*.png``.

``bash scripts/bench.sh [--quick] [--only accuracy|speed|dds] [--out DIR] [--jobs N]
[--baseline REF]``

Each part writes its section to ``DIR/sections/<part>.md`` (and its headline figures to
``<part>.json``); the report is then assembled from every section present, so
``--only speed`` refreshes the speed section and keeps the last accuracy and DDS ones (each
section says when and by which command it was produced). The "Node over DDS" section comes
from ``bench/dds.py`` when that module exists: it is called as
``bench.dds.run(out=DIR, figures=DIR / 'figures', facts=machine facts, quick=bool)`` and
must return the section's markdown (a str).

``--baseline REF`` checks out REF (a commit: today's code) in a temporary git worktree and
has the speed and DDS parts measure it the same way in the same run, side by side.
"""

import argparse
from contextlib import contextmanager
import importlib.util
import json
from pathlib import Path
import re
import subprocess
import sys
import tempfile
import time
from typing import Optional

import matplotlib

matplotlib.use('Agg')

from . import common  # noqa: E402

PARTS = ('accuracy', 'speed', 'calibration', 'estimation')


def _section_header(part: str, facts: dict, seconds: float, reused: str = '') -> str:
    how = (f'rebuilt from the raw results of the run of {reused}' if reused
           else f'in {seconds:.0f} s')
    return (f'<!-- {part} section -->\n_Produced {facts["date"]} by `{facts["command"]}` '
            f'{how}; {common.machine_line(facts)}; load average at start '
            f'{facts["load"]}._\n')


@contextmanager
def _baseline_tree(ref: Optional[str]):
    """Yield {'tree': path, 'ref': label} of a temporary worktree of ``ref`` (None: none)."""
    if not ref:
        yield None
        return
    root = common.REPO_ROOT
    commit = subprocess.run(['git', '-C', str(root), 'rev-parse', '--short', ref], check=True,
                            capture_output=True, text=True).stdout.strip()
    with tempfile.TemporaryDirectory(prefix='bench_baseline_') as tmp:
        tree = Path(tmp) / 'tree'
        subprocess.run(['git', '-C', str(root), 'worktree', 'add', '--detach', str(tree),
                        commit], check=True, capture_output=True)
        try:
            yield {'tree': str(tree), 'ref': f'{ref} ({commit})' if ref != commit else commit}
        finally:
            subprocess.run(['git', '-C', str(root), 'worktree', 'remove', '--force',
                            str(tree)], check=False, capture_output=True)


def _run_part(part: str, out: Path, figures: Path, facts: dict, quick: bool, jobs: int,
              reuse: bool = False, baseline: Optional[dict] = None):
    started = time.perf_counter()
    if part == 'accuracy':
        from . import accuracy
        result = accuracy.run(out, figures, facts, quick=quick, jobs=jobs, reuse=reuse)
    elif part == 'calibration':
        from . import calibration
        result = calibration.run(out, figures, facts, quick=quick, jobs=jobs)
    elif part == 'estimation':
        from . import estimation
        result = estimation.run(out, figures, facts, quick=quick)
    else:
        from . import speed
        result = speed.run(out, figures, facts, quick=quick, baseline=baseline)
    seconds = time.perf_counter() - started
    sections = out / 'sections'
    sections.mkdir(parents=True, exist_ok=True)
    reused = ''
    previous = sections / f'{part}.json'
    if reuse and part == 'accuracy' and previous.exists():
        last = json.loads(previous.read_text(encoding='utf-8'))
        reused = f"{last['facts']['date']} ({last['seconds']:.0f} s)"
        seconds, facts = last['seconds'], dict(last['facts'], command=facts['command'])
    (sections / f'{part}.md').write_text(
        _section_header(part, facts, seconds, reused) + '\n' + result['markdown'] + '\n',
        encoding='utf-8')
    (sections / f'{part}.json').write_text(json.dumps(
        {'headline': result['headline'], 'seconds': seconds, 'facts': facts}, indent=1,
        default=float), encoding='utf-8')
    print(f'[bench] {part}: {seconds:.0f} s', file=sys.stderr)
    return seconds


def _dds_section(out: Path, figures: Path, facts: dict, quick: bool,
                 baseline: Optional[dict] = None) -> str:
    if importlib.util.find_spec('bench.dds') is None:
        return 'Not run: `bench/dds.py` does not exist yet.\n'
    from . import dds  # noqa: I100 (optional module)
    try:
        return dds.run(out=out, figures=figures, facts=facts, quick=quick, baseline=baseline)
    except Exception as exc:  # the rest of the report is still worth writing
        return f'Not run: `bench.dds.run` failed: {exc!r}\n'


def _closing(headlines: dict) -> str:
    lines = ['## Closing note: headline figures\n']
    accuracy = headlines.get('accuracy')
    if accuracy:
        h = accuracy['headline']
        strict = h['strict']
        lines.append(
            f"- Worst of the Table 2 pushes (stricter of our Euclidean and the seed's "
            f"definitions): `least_squares` position {common.fmt(strict['least_squares'][0])} "
            f"%, force {common.fmt(strict['least_squares'][1])} %; `projection` (the seed's "
            f"method) position {common.fmt(strict['projection'][0])} %, force "
            f"{common.fmt(strict['projection'][1])} %; the seed reports 8.7 % and 4.9 %.")
        fa = h['false_alarms']
        lines.append(f"- False collision events at the paper's thresholds, default noise: "
                     f"{fa['events']} in {fa['seconds']:.0f} s of collision-free motion, "
                     f"i.e. {fa['rate']} per hour.")
        lat = h['latency']
        lines.append(f'- Detection latency from push onset (offline, exact stamps): median '
                     f"{common.fmt(1e3 * lat['median'], 1)} ms, p99 "
                     f"{common.fmt(1e3 * lat['p99'], 1)} ms.")
    calibration = headlines.get('calibration')
    if calibration:
        h = calibration['headline']
        lines.append('- Identification from ±20 % prior error, '
                     + ', '.join(f'{common.ROBOT_LABELS[robot]}: free-motion RMS '
                                 f"{h['before_ratio'][robot]:.1f}× → "
                                 f"{h['after_ratio'][robot]:.2f}× the exact model's in "
                                 f"{h['seconds'][robot]:.0f} s" for robot in h['after_ratio'])
                     + f"; goal {'met' if h['goal_met'] else 'not met'} (see Calibration).")
    speed = headlines.get('speed')
    if speed:
        for robot, h in speed['headline'].items():
            if robot == 'baseline':  # today's code, quoted in its own section
                continue
            lines.append(
                f'- Core alone, {common.ROBOT_LABELS[robot]}: per 1 kHz wrench sample (incl. '
                f"½ joint state) median {common.fmt(h['free']['per_sample_median'], 0)} µs / "
                f"p99 {common.fmt(h['free']['per_sample_p99'], 0)} µs in free motion, "
                f"{common.fmt(h['collision']['per_sample_median'], 0)} / "
                f"{common.fmt(h['collision']['per_sample_p99'], 0)} µs during a collision; "
                f"sustained on one core: {h['free']['throughput'] / 1e3:.1f} kHz free, "
                f"{h['collision']['throughput'] / 1e3:.1f} kHz colliding; numpy seed "
                f"recursion {h['seed_ratio']:.1f}× Pinocchio's time per compensation.")
    estimation = headlines.get('estimation')
    if estimation:
        h = estimation['headline']
        for key, figures in h['published'].items():
            robot, motion = key.split('/', 1)
            f_rms, _, m_rms, _ = figures['published']
            lines.append(
                f'- Published compensated wrench, {common.ROBOT_LABELS[robot]}, {motion}: RMS '
                f'{common.fmt(f_rms, 3)} N / {common.fmt(m_rms, 4)} N·m (worst axis, sensor '
                f"noise included); {figures['events']} false events in "
                f"{figures['seconds']:.0f} s.")
        for magnitude, (median, worst, missed) in h['latency'].items():
            lines.append(f'- {magnitude} N push (20 ms rise): latency median '
                         f'{common.fmt(median, 1)} ms, max {common.fmt(worst, 1)} ms, '
                         f'{missed} missed.')
    lines.append('- p99 end-to-end latency at 1 kHz and the highest sustained rate over DDS: '
                 'see "Node over DDS".')
    return '\n'.join(lines) + '\n'


def assemble(out: Path, facts: dict, quick: bool, dds_markdown: str) -> Path:
    """Write ``out/REPORT.md`` from the sections present."""
    sections = out / 'sections'
    headlines, bodies = {}, {}
    for part in PARTS:
        md, js = sections / f'{part}.md', sections / f'{part}.json'
        if md.exists() and js.exists():
            bodies[part] = md.read_text(encoding='utf-8')
            headlines[part] = json.loads(js.read_text(encoding='utf-8'))
    lines = ['# collision_detector benchmarks\n',
             '_Generated by `bash scripts/bench.sh` (`python -m bench.run`); do not edit by '
             'hand._' + (' **Quick mode: a tiny case for the test suite, not the real '
                         'figures.**' if quick else '') + '\n',
             '## Machine\n',
             common.md_table(['', ''], [
                 ['CPU', facts['cpu']], ['cores', facts['cores']], ['OS', facts['os']],
                 ['Python', facts['python']], ['numpy', facts['numpy']],
                 ['pinocchio', facts['pinocchio']], ['matplotlib', facts['matplotlib']],
                 ['report assembled', facts['date']], ['command', f"`{facts['command']}`"],
                 ['load average at start', facts['load']]], 'll'),
             '\nThe machine is shared with other work while these run: timings are noisy, '
             'so medians and p99 are quoted, never single runs.\n']
    for part in PARTS:
        if part in headlines:
            lines.append(f"- {part}: {headlines[part]['seconds']:.0f} s "
                         f"({headlines[part]['facts']['date']})")
        else:
            lines.append(f'- {part}: not run yet')
    lines.append('')
    for part in PARTS:
        lines.append(bodies.get(part, f'## {part.capitalize()}\n\nNot run.\n'))
    lines.append('## Node over DDS\n')
    lines.append('Produced by `bench/dds.py` (the node over real DDS on localhost: rates, '
                 'drops, end-to-end latency, CPU share).\n')
    lines.append(dds_markdown)
    lines.append(_closing(headlines))
    report = out / 'REPORT.md'
    report.write_text('\n'.join(lines), encoding='utf-8')
    return report


def main(argv=None) -> int:
    """Parse the command line, run the chosen parts, write the report."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--quick', action='store_true',
                        help='a tiny case (few samples, one push, 1-2 sweep points)')
    parser.add_argument('--only', choices=PARTS + ('dds',),
                        help='run one part only (accuracy or speed alone keep the last DDS '
                             'section)')
    parser.add_argument('--out', type=Path, default=Path(__file__).resolve().parent,
                        help='report directory (default: bench/)')
    parser.add_argument('--jobs', type=int, default=None,
                        help='worker processes for the accuracy part (default: 2, quick: 1)')
    parser.add_argument('--reuse', action='store_true',
                        help='accuracy: rebuild the section from the last raw results')
    parser.add_argument('--baseline', default=None, metavar='REF',
                        help="speed and DDS: also measure commit REF (today's code) "
                             'in a temporary git worktree, side by side')
    args = parser.parse_args(argv)
    jobs = args.jobs if args.jobs is not None else (1 if args.quick else 2)
    out = args.out.resolve()
    figures = out / 'figures'
    figures.mkdir(parents=True, exist_ok=True)
    facts = common.machine()
    started = time.perf_counter()
    with _baseline_tree(args.baseline) as baseline:
        for part in PARTS if args.only is None else (p for p in PARTS if p == args.only):
            _run_part(part, out, figures, facts, args.quick, jobs, args.reuse, baseline)
        saved = out / 'sections' / 'dds.md'
        if args.only in PARTS:  # the last DDS run's section is kept
            dds_markdown = (saved.read_text(encoding='utf-8') if saved.exists() else
                            'Not run yet: `bash scripts/bench.sh --only dds`.\n')
        else:
            dds_markdown = _dds_section(out, figures, facts, args.quick, baseline)
            (out / 'sections').mkdir(parents=True, exist_ok=True)
            saved.write_text(dds_markdown, encoding='utf-8')
    report = assemble(out, facts, args.quick, dds_markdown)
    missing = _missing_figures(report)
    if missing:
        print(f'[bench] {report} refers to missing figures: {", ".join(missing)}',
              file=sys.stderr)
        return 1
    print(f'[bench] wrote {report} in {time.perf_counter() - started:.0f} s', file=sys.stderr)
    return 0


def _missing_figures(report: Path) -> list:
    """Return the figures the report shows that are not PNG files next to it."""
    names = re.findall(r'\(figures/([^)\s]+\.png)\)', report.read_text(encoding='utf-8'))
    return [name for name in names
            if not (report.parent / 'figures' / name).is_file()
            or (report.parent / 'figures' / name).read_bytes()[:8] != b'\x89PNG\r\n\x1a\n']


if __name__ == '__main__':
    sys.exit(main())
