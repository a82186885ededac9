"""The log size docs/SCENARIO.md states for ``log.max_records`` (a 500,000-step run of the 8-agent observer
example, 20,000 records), checked by scaling a short run: size = fixed part + records x bytes per record."""

from __future__ import annotations

import re
from pathlib import Path

from cosim.analysis.metrics import write_metrics
from cosim.inprocess import run_inprocess
from cosim.scenario import load_scenario, parse_scenario

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "examples" / "paper_observer.toml"
DOC = ROOT / "docs" / "SCENARIO.md"


def _size(tmp_path: Path, records: int) -> int:
    """The log of the observer example recording ``records`` steps (every 25th of 25 x records steps, the
    decimation max_records = 20,000 gives a 500,000-step run), as ``cosim run`` writes it (with metrics)."""
    base = load_scenario(EXAMPLE)
    text = re.sub(r"every = 10 .*", "every = 25", base.source_text)
    s = parse_scenario(text, EXAMPLE).with_overrides(t_end=records * 25 * 1e-3)
    out = tmp_path / f"r{records}.mcap"
    run_inprocess(s, out=out, progress=False, log_finish=[write_metrics])
    return out.stat().st_size


def test_documented_log_size_of_max_records(tmp_path):
    m = re.search(r"a 500,000-step run of the 8-agent observer example makes ~([\d.]+) MB", DOC.read_text())
    assert m, "SCENARIO.md no longer states the size"
    stated_mb = float(m.group(1))
    small, large = _size(tmp_path, 200), _size(tmp_path, 1000)
    per_record = (large - small) / 800
    estimate_mb = (small + (20_000 - 200) * per_record) / 1e6
    assert abs(estimate_mb - stated_mb) <= 0.1 * estimate_mb, f"measured ~{estimate_mb:.1f} MB, the doc says {stated_mb}"
