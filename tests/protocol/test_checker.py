"""`cosim protocol check` against real node processes: the project's own plant and controller nodes
and the example plant pass; deliberately broken nodes fail, naming the broken rule."""

from __future__ import annotations

import subprocess
import sys

import pytest
from protocol_helpers import EXAMPLES, ROOT, example_plant_cmd, project_node_cmd

from cosim.runtime.conformance import CheckOptions, check_node

pytestmark = pytest.mark.distributed


def _check(s, role, agent, cmd, ends=("stop", "vanish"), **kw):
    return check_node(s, role, agent, CheckOptions(node_cmd=cmd, ends=ends, **kw))


@pytest.mark.parametrize("role", ["plant", "controller"])
def test_project_nodes_pass(short_observer, role):
    """Agent 3 has graph neighbours both ways: its controller hears v_j and is heard. Both ends
    (STOP and a vanished scheduler) are checked; values equal the reference exactly."""
    r = _check(short_observer, role, "3", project_node_cmd(role, "3"))
    assert r.passed, r.text()
    for rule in ("connect", "tokens", "header", "ready", "grant", "data", "values", "ack", "heartbeat", "stop",
                 "vanish"):
        assert r.rules[rule].checked, (rule, r.text())


def test_example_plant_passes(short_observer):
    r = _check(short_observer, "plant", "3", example_plant_cmd("3"))
    assert r.passed, r.text()
    assert r.rules["values"].checked and r.rules["ack"].checked and r.rules["vanish"].checked


@pytest.mark.parametrize("fault, rule, kw", [
    ("version", "header", {}),
    ("no-ack", "ack", {"progress_timeout_s": 5.0}),
    ("late-heartbeat", "heartbeat", {}),
    ("beyond-grant", "grant", {}),
    ("bad-tag", "integrity", {}),
])
def test_broken_nodes_fail_naming_the_rule(short_observer, fault, rule, kw):
    r = _check(short_observer, "plant", "3", example_plant_cmd("3", fault), ends=("stop",), **kw)
    assert not r.passed
    assert r.rules[rule].failures, r.text()
    assert f"FAIL: plant 3 breaks" in r.text() and rule in r.text().splitlines()[-1]
    if fault == "late-heartbeat":  # everything else about this node is right
        assert not r.rules["values"].failures and not r.rules["ack"].failures, r.text()


def test_cli_exit_status_and_verdict_line(tmp_path):
    """The CLI ends with the verdict line and exit status 1 for a broken node; 2 for bad input."""
    cmd = [sys.executable, "-m", "cosim", "protocol", "check", "plant", str(EXAMPLES / "paper_observer.toml"),
           "--agent", "3", "--t-end", "0.01", "--end", "stop", "--node-cmd", example_plant_cmd("3", "version")]
    p = subprocess.run(cmd, cwd=ROOT, capture_output=True, text=True, timeout=300)
    assert p.returncode == 1, p.stderr[-2000:]
    last = p.stdout.strip().splitlines()[-1]
    assert last.startswith("FAIL: plant 3 breaks") and "header" in last, p.stdout
    assert "speaks protocol 3, this run protocol 2" in p.stdout  # the finding says what was wrong
    bad = subprocess.run(cmd[:7] + ["--agent", "99", "--end", "stop"], cwd=ROOT, capture_output=True, text=True,
                         timeout=120)
    assert bad.returncode == 2 and "agent '99': not in the scenario" in bad.stderr, bad.stderr
