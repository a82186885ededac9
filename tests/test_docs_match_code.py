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


def _table_keys(text: str) -> set[str]:
    """The backquoted names of a markdown table's first column (``| `a`, `b` | ...``)."""
    return {k for row in re.findall(r"^\| ((?:`[A-Za-z_0-9]+`(?:, )?)+) \|", text, flags=re.M)
            for k in re.findall(r"`([A-Za-z_0-9]+)`", row)}


def _node_section(example: str) -> dict:
    from cosim.build import build_design, build_graph
    from cosim.runtime.nodeconfig import node_section
    from cosim.scenario import load_scenario

    s = load_scenario(ROOT / "examples" / example).with_overrides(t_end=0.01)
    return node_section(s, build_graph(s), design=build_design(s), steps=s.steps, h_ns=s.h_ns, every=1, window=8,
                        ack_every=2, early_exchange=True)


def test_protocol_md_node_section_keys_are_the_keys_sent():
    """Every key of the node section, of an agent, of its plant entry and of its law is documented, and
    every documented one is sent (PROTOCOL.md section 3)."""
    from cosim.runtime.nodeconfig import LAW_KEYS

    doc = (DOCS / "PROTOCOL.md").read_text()
    part = doc.split("The **`node` section**:", 1)[1].split("## 3a.", 1)[0]
    top, rest = part.split("Per agent:", 1)
    per_agent, rest = rest.split("`plant`: ", 1)
    plant_text, law_text = rest.split("`law` (keys always present", 1)
    documented_plant = set(re.findall(r'"([a-z_0-9A-Z]+)"', plant_text.split("`law`")[0]))
    for example in ("paper_observer.toml", "paper_adaptive.toml", "paper_observer_fmu.toml"):
        sec = _node_section(example)
        assert _table_keys(top) == set(sec)
        for name, agent in sec["agents"].items():
            # rate_maps: only for an agent with a rate window of another period (tests/multirate/test_rate_maps.py)
            assert _table_keys(per_agent) - {"rate_maps"} == set(agent), (example, name)
            assert set(agent["plant"]) - {"type"} <= documented_plant, (example, sorted(set(agent["plant"])))
            assert _table_keys(law_text) == set(agent["law"]) == set(LAW_KEYS), (example, name)
            assert agent["law"]["v0"] is not None and len(agent["law"]["v0"]) == agent["n_states"]


def test_protocol_md_reject_reasons_are_the_reasons_counted():
    """The REJECT reasons PROTOCOL.md lists are the strings the receivers count, and a key nobody sends
    on is reported with sender null."""
    from cosim.runtime import integrity as I
    from cosim.runtime import protocol as P

    doc = (DOCS / "PROTOCOL.md").read_text()
    table = doc.split("**REJECT** — ", 1)[1].split("**CONFIG** — ", 1)[0]
    documented = set(re.findall(r"^\| `([^`]+)` \|", table, flags=re.M))
    root = "cosim/demo1"
    integ = I.Integrity(bytes(range(32)), root, session=bytes(16))
    y = f"{root}/agent/1/y"
    import numpy as np

    msg = P.encode_data(5, np.array([1.0, 2.0]))
    integ.open(f"{root}/junk/key", integ.seal(y, msg))
    integ.open(y, b"short")
    integ.open(y, msg + bytes(16))
    integ.open(y, b"cz\x01" + msg[3:] + bytes(16))
    integ.open_config(f"{root}/config", bytes(16), msg + bytes(16))
    got = {r.reason: r.sender for r in integ.rejected.items()}
    assert got["no cosim node publishes on this key"] is None
    as_documented = {r.replace("plant 1", "<sender>").replace("protocol 1,", "protocol N,") for r in got}
    assert as_documented | {"replayed heartbeat"} == documented, (sorted(as_documented), sorted(documented))
    assert '"replayed heartbeat"' in (ROOT / "cosim" / "runtime" / "scheduler.py").read_text()


def test_manipulators_md_random_draw_test_vector_is_the_code():
    """The counter-based draw of `loss` and `noise`, as MANIPULATORS.md writes it out, is the code's."""
    import hashlib

    from cosim.manipulators import gaussian, uniform

    doc = " ".join((DOCS / "MANIPULATORS.md").read_text().split("## Random draws", 1)[1].split("## In the log")[0].split())
    m = re.search(r"seed 0, index 2, wire `v:7>1`, k = 5, c = 0: key `0:2:v:7>1:5:0`, digest `([0-9a-f]{16})`, "
                  r"integer (\d+), `>> 11` = (\d+), U = ([0-9.]+)\.", doc)
    assert m, "the uniform test vector is not where it was"
    digest = hashlib.blake2b(b"0:2:v:7>1:5:0", digest_size=8).digest()
    assert digest.hex() == m[1] and int.from_bytes(digest, "little") == int(m[2])
    assert int(m[2]) >> 11 == int(m[3]) and int(m[3]) * 2.0**-53 == float(m[4])
    assert uniform(0, 2, "v:7>1", 5, 0) == float(m[4])
    g = re.search(r"keys `0:1:y:3:10:0` \(U1 = ([0-9.]+)\) and `0:1:y:3:10:1` \(U2 = ([0-9.]+)\), N\(0, 1\) draw "
                  r"(-?\d+\.\d+)", doc)
    assert g, "the noise test vector is not where it was"
    assert (uniform(0, 1, "y:3", 10, 0), uniform(0, 1, "y:3", 10, 1)) == (float(g[1]), float(g[2]))
    assert gaussian(0, 1, "y:3", 10, 0) == float(g[3])
