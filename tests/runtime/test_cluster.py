"""Runs whose nodes run on a Dask cluster (``cosim run --cluster``, docs/DISTRIBUTED.md).

* A hand-started local cluster (``dask scheduler`` + two ``dask worker`` on 127.0.0.1, no root): the log
  equals the in-process log, a killed node and a killed worker are named, a failing node's stderr reaches
  the log, Ctrl-C leaves nothing running, bad addresses and placements are clear errors.
* Network namespaces as hosts (root; skipped with the reason otherwise): the Dask scheduler and the cosim
  scheduler in one namespace, a worker in each of two others, plants on one host and controllers on the
  other; the log equals the in-process log; a killed controller is named with its host.
"""

from __future__ import annotations

import json
import re
import os
import signal
import subprocess
import sys
import time
import uuid

import pytest

from runtime_helpers import EXAMPLES, ROOT, assert_no_leftovers, procs_with

sys.path.insert(0, str(ROOT / "bench"))
from netns_hosts import DaskCluster, NetnsHosts, netns_unavailable  # noqa: E402

pytestmark = pytest.mark.distributed

PLACE_SPLIT = '\n[placement]\nplants = { hostA = "*" }\ncontrollers = { hostB = "*" }\n'


def _scenario(tmp_path, extra: str = "") -> tuple:
    """paper_observer.toml under a unique run name (its run id then names only this test's processes)."""
    name = f"cl{uuid.uuid4().hex[:8]}"
    text = (EXAMPLES / "paper_observer.toml").read_text().replace('name = "paper_observer"', f'name = "{name}"', 1)
    path = tmp_path / f"{name}.toml"
    path.write_text(text + extra)
    return path, name


def _cosim(args: list[str], cwd, prefix: list[str] | None = None, **kw) -> subprocess.Popen:
    env = dict(os.environ, PYTHONPATH=str(ROOT))
    return subprocess.Popen((prefix or []) + [sys.executable, "-m", "cosim", *args], cwd=cwd, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True, start_new_session=True, **kw)


def _same_as_inprocess(log, path, t_end: float, tmp_path) -> None:
    from cosim.analysis.compare import compare_logs
    from cosim.inprocess import run_inprocess
    from cosim.scenario import load_scenario

    ref = tmp_path / "ref.mcap"
    run_inprocess(load_scenario(path).with_overrides(t_end=t_end), out=ref, progress=False)
    c = compare_logs(log, ref)
    assert c.passed, [(f.agent, f.signal, f.max_abs) for f in c.failures]


def _kill_when_stepping(proc: subprocess.Popen, pattern: str, timeout_s: float = 240.0) -> int:
    """SIGKILL the node whose command line holds ``pattern`` once the run steps (its progress line)."""
    deadline = time.monotonic() + timeout_s
    seen = ""
    while time.monotonic() < deadline:
        line = proc.stderr.readline()
        seen += line
        if "stepping:" in line:
            break
        assert line or proc.poll() is None, seen
    pids = procs_with(pattern)
    assert pids, f"no process with {pattern!r}"
    os.kill(pids[0], signal.SIGKILL)
    return pids[0]


# ------------------------------------------------------------------------------------------ placement


def test_default_placement_spreads_controllers_and_keeps_plants_with_them():
    from cosim.runtime.placement import WorkerInfo, place_nodes

    ws = [WorkerInfo("tcp://10.0.0.2:1", "hostA"), WorkerInfo("tcp://10.0.0.3:1", "hostB")]
    where = place_nodes(["1", "2", "3"], ws)
    assert [where[f"controller {a}"].name for a in "123"] == ["hostA", "hostB", "hostA"]
    assert all(where[f"plant {a}"] == where[f"controller {a}"] for a in "123")


def test_placement_by_name_resource_and_errors():
    from cosim.runtime.placement import PlacementError, WorkerInfo, place_nodes

    ws = [WorkerInfo("tcp://10.0.0.2:1", "hostA"), WorkerInfo("tcp://10.0.0.3:1", "hostB", frozenset({"fmu"})),
          WorkerInfo("tcp://10.0.0.4:1", "hostC", frozenset({"fmu"}))]
    where = place_nodes(["1", "2", "3"], ws, controllers={"hostA": ["1"], "tcp://10.0.0.3:1": "*"},
                        plants={"resource:fmu": "*"})
    assert [where[f"controller {a}"].name for a in "123"] == ["hostA", "hostB", "hostB"]
    assert [where[f"plant {a}"].name for a in "123"] == ["hostB", "hostC", "hostB"]
    with pytest.raises(PlacementError, match=r"controllers: no Dask worker matches 'hostZ' \(workers: hostA, "):
        place_nodes(["1"], ws, controllers={"hostZ": "*"})
    with pytest.raises(PlacementError, match="agent '9' .* is not an agent"):
        place_nodes(["1"], ws, plants={"hostA": ["9"]})


def test_placement_table_in_a_scenario(tmp_path):
    from cosim.scenario import ScenarioError, load_scenario

    path, _ = _scenario(tmp_path, '\n[placement]\ncontrollers = { hostB = [1, 2] }\n')
    assert load_scenario(path).spec.placement.controllers == {"hostB": ["1", "2"]}
    bad, _ = _scenario(tmp_path, '\n[placement]\nplant = { hostB = "*" }\n')
    with pytest.raises(ScenarioError, match="placement.plant"):
        load_scenario(bad)


# ------------------------------------------------------------------------------------ a local cluster


@pytest.fixture(scope="module")
def local_cluster(tmp_path_factory):
    d = tmp_path_factory.mktemp("dask")
    cluster = DaskCluster(None, "127.0.0.1", {"w1": (None, "127.0.0.1"), "w2": (None, "127.0.0.1")}, d)
    try:
        yield cluster
    finally:
        cluster.close()


@pytest.mark.timeout(900)
def test_cluster_run_equals_inprocess(tmp_path, local_cluster):
    """`cosim run examples/paper_observer.toml --cluster tcp://127.0.0.1:PORT --t-end 2` (the docs' command)."""
    path, name = _scenario(tmp_path)
    out = tmp_path / "cluster.mcap"
    p = _cosim(["run", str(path), "--cluster", local_cluster.address, "--t-end", "2", "--out", str(out), "--json"],
               tmp_path)
    so, se = p.communicate(timeout=600)
    assert p.returncode == 0, se[-3000:]
    res = json.loads(so)
    assert res["mode"] == "distributed" and res["run_id"].startswith(name)
    assert_no_leftovers(res["run_id"], timeout_s=10.0)
    from cosim.log.reader import read_log

    assert read_log(out).meta.get("cluster") == local_cluster.address
    _same_as_inprocess(out, path, 2.0, tmp_path)


@pytest.mark.timeout(900)
def test_killed_node_is_named_with_its_worker(tmp_path, local_cluster):
    path, name = _scenario(tmp_path)
    p = _cosim(["run", str(path), "--cluster", local_cluster.address, "--t-end", "30", "--out",
                str(tmp_path / "k.mcap")], tmp_path)
    _kill_when_stepping(p, f"controller --agent 3 --run-id {name}-")
    _, se = p.communicate(timeout=300)
    assert p.returncode == 1, se[-3000:]
    # default placement: controllers spread over the workers in name order (w1: 1, 3, 5, 7)
    assert "controller 3 on worker w1 died at step " in se, se[-3000:]
    assert "killed by SIGKILL" in se
    assert_no_leftovers(f"--run-id {name}-", timeout_s=10.0)


@pytest.mark.timeout(900)
def test_ctrl_c_leaves_nothing_on_the_workers(tmp_path, local_cluster):
    path, name = _scenario(tmp_path)
    p = _cosim(["run", str(path), "--cluster", local_cluster.address, "--t-end", "30", "--out",
                str(tmp_path / "c.mcap")], tmp_path)
    deadline = time.monotonic() + 240
    while time.monotonic() < deadline and "stepping:" not in p.stderr.readline():
        assert p.poll() is None
    os.kill(p.pid, signal.SIGINT)
    _, se = p.communicate(timeout=120)
    assert p.returncode == 130, se[-3000:]
    assert_no_leftovers(f"{name}-", timeout_s=10.0)  # nodes and the workers' fork servers


# ------------------------------------------------------------------------------ namespaces as hosts


@pytest.mark.timeout(1200)
def test_plants_and_controllers_on_two_hosts(tmp_path):
    why = netns_unavailable()
    if why:
        pytest.skip(f"no network namespaces here ({why}); the local-cluster tests cover --cluster")
    hosts = cluster = None
    try:
        hosts = NetnsHosts(["hostA", "hostB"])
        cluster = DaskCluster(hosts.ns["sched"], hosts.ip["sched"],
                              {h: (hosts.ns[h], hosts.ip[h]) for h in ("hostA", "hostB")}, tmp_path)
        path, name = _scenario(tmp_path, PLACE_SPLIT)
        out = tmp_path / "netns.mcap"
        p = _cosim(["run", str(path), "--cluster", cluster.address, "--t-end", "1", "--out", str(out), "--json"],
                   tmp_path, prefix=hosts.exec_prefix("sched"))
        so, se = p.communicate(timeout=600)
        assert p.returncode == 0, se[-3000:]
        run_id = json.loads(so)["run_id"]
        assert_no_leftovers(run_id, timeout_s=10.0)
        _same_as_inprocess(out, path, 1.0, tmp_path)
        # each node listened on its worker's address (mesh links), which exists only in that host's namespace
        from cosim.log.reader import read_log

        assert read_log(out).meta.get("cluster") == cluster.address
        # a controller on host B killed mid-run is named with its host
        p = _cosim(["run", str(path), "--cluster", cluster.address, "--t-end", "30", "--out",
                    str(tmp_path / "k.mcap")], tmp_path, prefix=hosts.exec_prefix("sched"))
        _kill_when_stepping(p, f"controller --agent 3 --run-id {name}-")
        _, se = p.communicate(timeout=300)
        assert p.returncode == 1, se[-3000:]
        assert "controller 3 on worker hostB died at step " in se, se[-3000:]
        assert_no_leftovers(f"--run-id {name}-", timeout_s=10.0)
    finally:
        if cluster is not None:
            cluster.close()
        if hosts is not None:
            hosts.close()


@pytest.mark.timeout(600)
def test_unreachable_cluster_and_unmatched_placement_are_clear_errors(tmp_path, local_cluster):
    path, _ = _scenario(tmp_path)
    p = _cosim(["run", str(path), "--cluster", "tcp://127.0.0.1:9", "--t-end", "0.01", "--out",
                str(tmp_path / "x.mcap")], tmp_path)
    _, se = p.communicate(timeout=300)
    assert p.returncode == 1 and "cannot reach the Dask scheduler at tcp://127.0.0.1:9" in se, se[-2000:]
    bad, _ = _scenario(tmp_path, '\n[placement]\ncontrollers = { hostZ = "*" }\n')
    p = _cosim(["run", str(bad), "--cluster", local_cluster.address, "--t-end", "0.01", "--out",
                str(tmp_path / "y.mcap")], tmp_path)
    _, se = p.communicate(timeout=300)
    assert p.returncode == 1, se[-2000:]
    assert "[placement] controllers: no Dask worker matches 'hostZ' (workers: w1, w2)" in se, se[-2000:]


@pytest.mark.timeout(600)
def test_a_failing_node_s_stderr_reaches_the_log(tmp_path, local_cluster):
    from cosim.log.reader import read_log

    fault = ('\n[[manipulators]]\nkind = "fault"\naction = "raise"\nrole = "controller"\nagents = ["3"]\n'
             'step = 300\n')
    path, _ = _scenario(tmp_path, fault)
    out = tmp_path / "f.mcap"
    p = _cosim(["run", str(path), "--cluster", local_cluster.address, "--t-end", "1", "--out", str(out)], tmp_path)
    _, se = p.communicate(timeout=300)
    assert p.returncode == 1 and "controller 3 on worker w1" in se, se[-2000:]
    texts = [e["message"] for e in read_log(out).events if e.get("node") == "controller 3" and e["kind"] == "info"]
    assert texts and texts[0].startswith("stderr of controller 3 on worker w1:\ncosim node: "), texts


@pytest.mark.timeout(900)
def test_a_worker_that_dies_mid_run_is_named(tmp_path):
    """SIGKILL of a whole `dask worker` process (a host going down): its nodes die with it (PDEATHSIG chain),
    the run names the worker, and nothing of the run is left."""
    cluster = DaskCluster(None, "127.0.0.1", {"w1": (None, "127.0.0.1"), "w2": (None, "127.0.0.1")}, tmp_path)
    try:
        path, name = _scenario(tmp_path)
        p = _cosim(["run", str(path), "--cluster", cluster.address, "--t-end", "30", "--out",
                    str(tmp_path / "w.mcap")], tmp_path)
        deadline = time.monotonic() + 240
        while time.monotonic() < deadline and "stepping:" not in p.stderr.readline():
            assert p.poll() is None
        cluster.kill_worker("w2")
        _, se = p.communicate(timeout=300)
        assert p.returncode == 1, se[-3000:]
        assert re.search(r"(plant|controller) \d on worker w2 died at step \d+ \(", se), se[-3000:]
        assert_no_leftovers(f"{name}-", timeout_s=10.0)
    finally:
        cluster.close()
