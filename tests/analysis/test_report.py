"""What the report (text and HTML) shows first and which bounds it shows: by the run's law, a
failed or interrupted run's banner, and only the timing that was measured."""

from __future__ import annotations

import math
import re
from pathlib import Path

import numpy as np
import pytest

from cosim.analysis import analyze, format_text, load_run
from cosim.analysis.plots import make_figures
from cosim.analysis.report import render_html
from cosim.log import read_log

EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


def _inprocess(tmp_path, name: str, t_end: float, on_step=None) -> Path:
    from cosim.inprocess import run_inprocess
    from cosim.scenario import load_scenario

    s = load_scenario(EXAMPLES / name).with_overrides(t_end=t_end)
    out = tmp_path / f"{name}.mcap"
    run_inprocess(s, out=out, progress=False, on_step=on_step)
    return out


@pytest.fixture(scope="module")
def observer_log(tmp_path_factory):
    return _inprocess(tmp_path_factory.mktemp("obs"), "paper_observer.toml", 0.5)


def _html_sections(html: str) -> tuple[str, str]:
    """(everything outside <details>, what is folded away inside it)."""
    folded = "".join(re.findall(r"<details>.*?</details>", html, flags=re.S))
    return re.sub(r"<details>.*?</details>", "", html, flags=re.S), folded


def test_observer_run_shows_only_its_own_bound_with_its_formula(observer_log):
    a = analyze(observer_log)
    own = [b["name"] for b in a.bounds if b["applies"]]
    assert own == ["theorem4.static"]  # the observer law: Theorem 4 with the static (D1) bound
    b = a.bounds[0]
    assert "lambda_max(P)" in b["formula"] and "Theorem 4" in b["formula"]
    text = format_text(a)
    table = text[text.index("bound of the observer law"):text.index("bounds of other laws")]
    assert "theorem4.static" in table and "lambda_max(P)" in table
    for other in ("theorem1", "theorem2_D1", "theorem3_D2", "theorem4.adaptive"):
        assert other not in table, other
    assert "theorem1" in text[text.index("bounds of other laws"):]  # folded to one line, named
    html = render_html(observer_log, a, figures={})
    shown, folded = _html_sections(html)
    assert "theorem4.static" in shown and "lambda_max(P)" in shown
    assert "theorem1" not in shown and "theorem3_D2.paper" not in shown
    assert "theorem1" in folded and "theorem2_D1" in folded
    # red is a verdict only: no red cell for the bounds of other laws, nor for 'applies'
    assert 'class="bad"' not in folded
    # ... coloured are the run's own bounds and the containment verdict (contained: yes/no)
    assert len(re.findall(r'class="(?:bad|ok)"', shown)) == len([x for x in a.bounds if x["applies"]
                                                                 and x["holds"] is not None]) + 1


def test_adaptive_law_shows_theorem3_paper_and_rigorous(syn):
    a = analyze(syn[0])  # the synthetic log's law is adaptive: Theorem 3's D2
    assert [b["name"] for b in a.bounds if b["applies"]] == ["theorem3_D2.paper", "theorem3_D2.rigorous"]
    text = format_text(a)
    assert "bound of the adaptive law" in text and "theorem3_D2.rigorous" in text
    shown, _ = _html_sections(render_html(syn[0], a, figures={}))
    assert "theorem3_D2.rigorous" in shown and "theorem2_D1" not in shown


def test_text_tables_are_left_aligned_and_within_the_page(observer_log):
    from cosim.analysis.containment import TEXT_WIDTH

    text = format_text(analyze(observer_log))
    lines = text.splitlines()
    assert all(len(l) <= TEXT_WIDTH for l in lines), max(lines, key=len)
    head = next(i for i, l in enumerate(lines) if l.strip().startswith("follower"))
    rows = lines[head:head + 7]
    assert all(r.startswith("  ") and not r.startswith("   ") for r in rows)  # first column flush left
    col = rows[0].index("dist final")
    assert all(r[col] != " " and r[col - 1] == " " for r in rows[1:])  # numbers start under the header


def test_failed_run_gets_a_banner_first(tmp_path):
    def on_step(k):
        if k == 250:
            raise RuntimeError("plant 3: fmi2DoStep returned fmi2Error")

    with pytest.raises(RuntimeError):
        _inprocess(tmp_path, "paper_observer.toml", 0.5, on_step)
    log = tmp_path / "paper_observer.toml.mcap"
    assert read_log(log).summary["status"] == "failed"
    a = analyze(log)
    assert a.run["status"] == "failed"
    first = format_text(a).splitlines()[0]
    assert first.startswith("*** run failed at step 250: plant 3: fmi2DoStep returned fmi2Error"), first
    html = render_html(log, a, figures={})
    banner = html.index('class="banner"')
    assert banner < html.index("<h2>") and "run failed at step 250: plant 3" in html[banner:html.index("<h2>")]


def test_completed_run_has_no_banner(observer_log):
    a = analyze(observer_log)
    assert a.run["status"] == "completed" and a.run["banner"] is None
    assert not format_text(a).startswith("***") and 'class="banner"' not in render_html(observer_log, a, figures={})


def test_inprocess_timing_records_compute_and_leaves_out_lateness(observer_log):
    tm = read_log(observer_log).timing
    comp = tm["compute"][1:]
    assert np.all(np.isfinite(comp)) and np.all(comp > 0)  # measured: mean step time since the last record
    assert np.all(np.isnan(tm["lateness"]))  # not measured in process (no deadlines): NaN, not 0
    a = analyze(observer_log)
    assert "compute_s" in a.timing and a.timing["compute_s"]["p50"] > 0
    assert "lateness_s" not in a.timing and "overruns" not in a.timing
    assert "lateness" not in format_text(a) and "lateness_s" not in render_html(observer_log, a, figures={})
    fig = make_figures(load_run(observer_log), a)["timing"]
    assert len(fig.axes) == 1 and "compute" in fig.axes[0].get_xlabel()


def test_old_logs_with_zero_timing_show_none(tmp_path):
    """Logs written before compute was measured hold zeros: left out, not shown as measurements."""
    from cosim.log import RunLogWriter

    p = tmp_path / "zeros.mcap"
    with RunLogWriter(p, run_meta={"followers": "f", "leaders": "a,b"}) as w:
        for k in range(20):
            for name, x in (("f", [0.3, 0.1]), ("a", [0.0, 0.0]), ("b", [1.0, 0.0])):
                w.write_sample(w.channel(name, "x"), k * 1000, np.array(x))
            w.write_timing(k * 1000, k, k * 1e-4, 0.0, 0.0)
    a = analyze(p)
    assert a.timing["records"] == 20 and "compute_s" not in a.timing and "lateness_s" not in a.timing
    assert "timing" not in make_figures(load_run(p), a)
    assert not math.isnan(a.timing["steps_per_s"])
