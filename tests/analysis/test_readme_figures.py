"""Figures quoted in README.md are the tools' own: each is read from the README and compared with what
the code gives, so a changed design, advisor or example cannot leave the README behind."""

from __future__ import annotations

import re
from pathlib import Path

import numpy as np
import pytest

from cosim.inprocess import run_inprocess
from cosim.log import read_log
from cosim.scenario import load_scenario

ROOT = Path(__file__).resolve().parents[2]
README = (ROOT / "README.md").read_text(encoding="utf-8")


def _quoted(pattern: str) -> float:
    m = re.search(pattern, README, flags=re.DOTALL)
    assert m, f"README.md no longer has {pattern!r}"
    return float(m.group(1))


def _sig(x: float, digits: int) -> str:
    return f"{x:.{digits - 1}e}"


def test_readme_h_faithful_is_what_cosim_design_prints() -> None:
    from typer.testing import CliRunner

    from cosim.cli import app

    quoted = _quoted(r"faithful limit for them \(([0-9.e+-]+) s")
    r = CliRunner().invoke(app, ["design", str(ROOT / "examples" / "paper_gains_adaptive.toml"), "--json",
                                 "--no-progress"])
    assert r.exit_code == 0, r.output
    import json

    message = json.loads(r.stdout)["step_check"]["message"]
    tool = float(re.search(r"h_faithful = ([0-9.e+-]+) s", message).group(1))
    digits = len(re.sub(r"[^0-9]", "", str(quoted).split("e")[0]).lstrip("0"))
    assert _sig(quoted, digits) == _sig(tool, digits), (quoted, tool, message)


def _peak(name: str, tmp_path: Path) -> tuple[float, float]:
    s = load_scenario(ROOT / "examples" / name).with_overrides(t_end=0.1)  # the peak comes at t ~ 0.03 s
    out = tmp_path / f"{name}.mcap"
    run_inprocess(s, out=out, progress=False)
    t, d = read_log(out).signals("1", "d")
    k = int(np.argmax(d[:, 0]))
    return float(d[k, 0]), t[k] * 1e-9


def test_readme_d1_peaks_are_the_examples(tmp_path: Path) -> None:
    peak, at = _peak("paper_gains_adaptive.toml", tmp_path)
    quoted_peak = _quoted(r"d_1 peaks at ([0-9.]+) at t")
    quoted_at = _quoted(r"d_1 peaks at [0-9.]+ at t = ([0-9.]+) s")
    assert (f"{peak:.1f}", f"{at:.2f}") == (f"{quoted_peak:.1f}", f"{quoted_at:.2f}")
    lmi, _ = _peak("paper_adaptive.toml", tmp_path)
    assert f"{lmi:.1f}" == f"{_quoted(r'peak d_1 ([0-9.]+)[)]'):.1f}"


@pytest.mark.slow
def test_readme_observer_band_is_the_analysis(tmp_path: Path) -> None:
    """docs/STUDIES.md quotes the observer example's band (0.070) and entry time (12.8 s)."""
    from cosim.analysis import analyze

    docs = (ROOT / "docs" / "STUDIES.md").read_text(encoding="utf-8")
    band = float(re.search(r"band ([0-9.]+), entry ([0-9.]+) s for t_end", docs).group(1))
    entry = float(re.search(r"band [0-9.]+, entry ([0-9.]+) s for t_end", docs).group(1))
    out = tmp_path / "obs.mcap"
    run_inprocess(load_scenario(ROOT / "examples" / "paper_observer.toml"), out=out, progress=False)
    a = analyze(out)
    assert f"{a.verdict['ultimate_band']:.4f}" == f"{band:.4f}" and f"{a.entry_time_s:.1f}" == f"{entry:.1f}"
