"""Every scenario in examples/ runs (short horizon) in process and writes a complete, readable log."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cosim.inprocess import run_inprocess
from cosim.log import read_log
from cosim.scenario import load_scenario

EXAMPLES = Path(__file__).resolve().parents[1] / "examples"


@pytest.mark.parametrize("path", sorted(EXAMPLES.glob("*.toml")), ids=lambda p: p.name)
def test_example_runs(tmp_path: Path, path: Path) -> None:
    s = load_scenario(path)
    s = s.with_overrides(t_end=min(s.spec.run.t_end, 200 * s.spec.run.step))
    out = tmp_path / "ex.mcap"
    result = run_inprocess(s, out=out, progress=False)
    assert result.steps == s.steps
    log = read_log(out)
    assert log.complete and not log.warnings
    assert set(log.agents) == set(s.agent_names)
    t, y = log.signals(s.followers[0], "y")
    assert t[0] == 0 and t[-1] == s.steps * s.h_ns
    assert np.all(np.isfinite(y))


ROBUST = {"robust_delay.toml": ("delay", "1"), "robust_loss.toml": ("loss", None),
          "robust_dropout.toml": ("dropout", "3"), "robust_switching.toml": ("switching", None)}


@pytest.mark.parametrize("name", sorted(ROBUST))
def test_robust_example_and_its_analysis(tmp_path: Path, name: str) -> None:
    """Each manipulated example runs to its horizon; ``cosim analyze`` names every manipulator window with
    containment figures, and the manipulated run differs from the unmanipulated one."""
    from cosim.analysis.containment import analyze, format_text

    kind, follower = ROBUST[name]
    s = load_scenario(EXAMPLES / name)
    out = tmp_path / "robust.mcap"
    run_inprocess(s, out=out, progress=False)
    a = analyze(out)
    assert a.manipulation and all(w["manipulator"] == kind for w in a.manipulation)
    assert [w["index"] for w in a.manipulation] == list(range(len(s.spec.manipulators)))
    for w in a.manipulation:
        assert w["hull_distance_max"] >= w["hull_distance_end"] >= 0.0 and w["xi_norm_max"] > 0.0
        if follower is not None:
            assert w["followers"] == [follower]
    text = format_text(a)
    assert "containment per manipulation window" in text and (f"{kind} on" in text or f"{kind} to" in text)
    assert a.to_dict()["manipulation"][0]["t_start_s"] == s.spec.manipulators[0].window[0]
    from cosim.analysis.report import render_html

    assert "Containment per manipulation window" in render_html(out, a, figures={})
    # against the same scenario without its manipulators
    plain = tmp_path / "plain.mcap"
    text_plain = s.source_text[: s.source_text.index("[[manipulators]]")]
    from cosim.scenario import parse_scenario

    run_inprocess(parse_scenario(text_plain, s.path), out=plain, progress=False)
    p = analyze(plain)
    w0 = a.manipulation[0]
    t = a.series["t"]
    inside = (t >= w0["t_start_s"]) & (t <= w0["t_end_s"])
    assert not np.array_equal(a.series["hull_distance"][inside], p.series["hull_distance"][inside])
    if kind == "dropout":  # a drop-out shows in the hull distance, and the follower comes back
        assert w0["hull_distance_max"] > 10 * p.series["hull_distance"][inside, 2].max()
        assert w0["recovered_after_s"] is not None
