"""The normative docs say what the code does: the documented error output is the output, the CONFIG
reply's keys are the keys the scheduler sends."""

from __future__ import annotations

import re
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
DOCS = ROOT / "docs"


def _blocks(md: str) -> list[str]:
    return re.findall(r"^```\n(.*?)^```$", md, flags=re.S | re.M)


def _broken_static(misspelled: bool) -> str:
    """The file docs/SCENARIO.md describes: paper_static.toml, agent 2's x0 cut to one entry, the ring
    edge [3, 4] moved from graph.undirected to graph.edges (and kappa misspelled)."""
    t = (ROOT / "examples" / "paper_static.toml").read_text()
    for old, new in (("x0 = [1.550313, 0.493555]", "x0 = [1.550313]"), ("[2, 3], [3, 4], [4, 5]", "[2, 3], [4, 5]"),
                     ("edges = [[7, 1], [7, 2], [8, 4]]", "edges = [[7, 1], [7, 2], [8, 4], [3, 4]]")) + \
            ((("kappa = 0.1", "kapa = 0.1"),) if misspelled else ()):
        assert old in t, old
        t = t.replace(old, new)
    return t


def test_scenario_md_error_examples_are_what_cosim_run_prints(tmp_path):
    doc = (DOCS / "SCENARIO.md").read_text()
    blocks = [b for b in _blocks(doc) if b.startswith("cosim: error: invalid scenario:")]
    assert len(blocks) == 2, blocks
    for misspelled, block in ((False, blocks[0]), (True, blocks[1])):
        (tmp_path / "broken.toml").write_text(_broken_static(misspelled))
        r = subprocess.run([sys.executable, "-m", "cosim", "run", "broken.toml"], cwd=tmp_path, capture_output=True,
                           text=True, timeout=300, stdin=subprocess.DEVNULL)
        assert r.returncode == 2
        assert r.stderr == block, (r.stderr, block)




def test_protocol_md_config_keys_are_the_keys_sent():
    from dataclasses import fields

    from cosim.runtime.nodes import RunConfig

    doc = (DOCS / "PROTOCOL.md").read_text()
    cfg = doc.split("**CONFIG** — a JSON object with these top-level keys:", 1)[1].split("The **`node` section**", 1)[0]
    first_col = {k for row in re.findall(r"^\| ((?:`[a-z_]+`(?:, )?)+) \|", cfg, flags=re.M)
                 for k in re.findall(r"`([a-z_]+)`", row)}
    assert first_col == {f.name for f in fields(RunConfig)}


def test_protocol_md_node_section_keys_are_the_keys_sent():
    from cosim.build import build_design, build_graph
    from cosim.runtime.nodeconfig import node_section
    from cosim.scenario import load_scenario

    doc = (DOCS / "PROTOCOL.md").read_text()
    part = doc.split("The **`node` section**:", 1)[1].split("## 3a.", 1)[0]
    table, per_agent = part.split("Per agent:", 1)
    top = set(re.findall(r"^\| `([a-z_]+)` \|", table, flags=re.M))
    s = load_scenario(ROOT / "examples" / "paper_observer.toml").with_overrides(t_end=0.01)
    sec = node_section(s, build_graph(s), design=build_design(s), steps=s.steps, h_ns=s.h_ns, every=1, window=8, ack_every=2,
                       early_exchange=True)
    assert top == set(sec)
    said = set(re.findall(r"`([a-z_]+)`", per_agent.split("\n\n", 1)[0]))
    assert set(sec["agents"]["1"]) <= said, sorted(set(sec["agents"]["1"]) - said)
