"""``cosim layout``: the file is Foxglove's exported-layout JSON and names only topics in the log."""

from __future__ import annotations

import json
from pathlib import Path

from live_helpers import EXAMPLES, cli

from cosim.live.layout import layout_topics
from cosim.log import read_log


def panel_ids(node) -> list[str]:
    if isinstance(node, str):
        return [node]
    assert set(node) >= {"direction", "first", "second"}, node
    assert node["direction"] in ("row", "column")
    assert 0 < node["splitPercentage"] < 100
    return panel_ids(node["first"]) + panel_ids(node["second"])


def check_layout_file(path: Path) -> dict:
    layout = json.loads(path.read_text())  # valid JSON
    assert set(layout) == {"configById", "globalVariables", "userNodes", "playbackConfig", "layout"}
    ids = panel_ids(layout["layout"])
    assert sorted(ids) == sorted(layout["configById"]), "every panel in the tree has a config and back"
    for pid, cfg in layout["configById"].items():
        kind = pid.split("!")[0]
        assert kind in ("Plot", "Log"), pid
        if kind == "Plot":
            assert cfg["paths"] and all(p["value"].startswith("/") for p in cfg["paths"])
    return layout


def test_layout_of_a_log_names_only_its_topics(adaptive_log: Path, tmp_path: Path) -> None:
    out = tmp_path / "layout.json"
    r = cli("layout", str(adaptive_log), "-o", str(out))
    assert r.returncode == 0, r.stderr
    layout = check_layout_file(out)
    topics = set(read_log(adaptive_log).topics)
    named = layout_topics(layout)
    assert named <= topics, named - topics
    cfg = layout["configById"]
    # Fig. 2: one plot per state component, leaders dashed; Fig. 3: the gains of all 6 followers
    assert {"Plot!cosim_state0", "Plot!cosim_state1", "Plot!cosim_gains", "Plot!cosim_containment",
            "Plot!cosim_phase", "Log!cosim_events"} == set(cfg)
    state0 = cfg["Plot!cosim_state0"]["paths"]
    assert {p["value"] for p in state0} == {f"/agent/{i}/x.value[0]" for i in range(1, 9)}
    assert {p["label"] for p in state0 if p.get("lineStyle") == "dashed"} == {"leader 7", "leader 8"}
    assert [p["value"] for p in cfg["Plot!cosim_gains"]["paths"]] == [f"/agent/{i}/d.value[0]" for i in range(1, 7)]
    phase = cfg["Plot!cosim_phase"]
    assert phase["xAxisVal"] == "custom" and all("xValuePath" in p for p in phase["paths"])
    assert cfg["Log!cosim_events"]["topicToRender"] == "/run/log"
    assert {f"/metrics/{i}/hull_distance" for i in range(1, 7)} <= named


def test_layout_of_a_scenario_matches_its_runs(adaptive_log: Path, tmp_path: Path) -> None:
    out = tmp_path / "layout.json"
    r = cli("layout", str(EXAMPLES / "paper_adaptive.toml"), "-o", str(out))
    assert r.returncode == 0, r.stderr
    named = layout_topics(check_layout_file(out))
    assert named <= set(read_log(adaptive_log).topics)


def test_layout_of_a_non_adaptive_log_has_no_gain_panel(tmp_path: Path) -> None:
    log = tmp_path / "static.mcap"
    assert cli("run", str(EXAMPLES / "paper_static.toml"), "--mode", "inprocess", "--t-end", "0.1",
               "--out", str(log)).returncode == 0
    out = tmp_path / "layout.json"
    assert cli("layout", str(log), "-o", str(out)).returncode == 0
    layout = check_layout_file(out)
    assert "Plot!cosim_gains" not in layout["configById"]
    assert layout_topics(layout) <= set(read_log(log).topics)


def test_layout_of_a_missing_file_is_a_clear_error(tmp_path: Path) -> None:
    r = cli("layout", str(tmp_path / "nope.mcap"), "-o", str(tmp_path / "l.json"))
    assert r.returncode == 2 and "no such file" in r.stderr
