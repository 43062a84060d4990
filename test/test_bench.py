"""The benchmark code runs on a tiny case and writes its report and figures (no timing)."""

import json
import re

import pytest

PNG_MAGIC = b'\x89PNG\r\n\x1a\n'
FIGURES = ('table2_position_vs_distance.png', 'sweep_noise.png', 'sweep_wander.png',
           'sweep_model.png', 'false_alarms_latency.png', 'trace.png', 'speed.png')


@pytest.fixture(scope='module')
def quick_report(tmp_path_factory):
    """Run ``bench.run --quick`` once into a temporary directory; return that directory."""
    from bench import run

    out = tmp_path_factory.mktemp('bench')
    assert run.main(['--quick', '--out', str(out)]) == 0
    return out


def _table_rows(report: str, heading: str) -> list:
    """Return the body rows of the first markdown table after ``heading``."""
    section = report.split(heading, 1)[1]
    rows = []
    for line in section.splitlines():
        if line.startswith('|'):
            rows.append(line)
        elif rows:
            break
    return rows[2:]


def test_report_and_figures_exist(quick_report):
    report = (quick_report / 'REPORT.md').read_text(encoding='utf-8')
    assert "## Accuracy: the seed's Table 2, side by side" in report
    for method in ('least_squares', 'projection'):
        rows = _table_rows(report, f'### Table 2, `{method}`')
        assert len(rows) in (1, 10), rows
    assert '## Speed: the core alone' in report
    assert '## Node over DDS' in report and 'bench/dds.py' in report
    assert re.search(r'\| CPU \| .+ \|', report)
    for name in FIGURES:
        path = quick_report / 'figures' / name
        assert path.read_bytes()[:8] == PNG_MAGIC, name
        assert f'figures/{name}' in report, name


def test_quick_push_is_detected_and_located(quick_report):
    # The quick run's one push (Table 2 push 1, 100 N, 153 mm from the sensor) must be
    # detected and located by the default method to within 5 % of its distance.
    headline = json.loads((quick_report / 'sections' / 'accuracy.json').read_text(
        encoding='utf-8'))['headline']
    table2 = headline['table2']['least_squares']
    assert table2['missed'] == 0
    assert table2['wrong_link'] == 0
    assert table2['position'] < 5.0
    assert table2['force'] < 5.0
    assert 0.0 < headline['latency']['median'] < 0.05


def test_quick_dds_case_runs(quick_report):
    # The quick run's one DDS case (the node at 1 kHz, take_all true, real processes on
    # localhost) reports a row and its figure; no timing is asserted.
    report = (quick_report / 'REPORT.md').read_text(encoding='utf-8')
    rows = _table_rows(report, '## Node over DDS')
    assert rows and rows[0].startswith('| node, take_all true (after) | 1 kHz |'), rows
    assert (quick_report / 'figures' / 'dds.png').read_bytes()[:8] == PNG_MAGIC
