"""Vendor FMUs used as they come (real FMUs through FMPy, built in the tests by pythonfmu or cc):
the nominal model checked against the FMU, the state read back after initialisation, an FMU's request to
terminate, an autonomous leader FMU, and a native crash in process."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import zipfile
from pathlib import Path

import numpy as np
import pytest

from cosim.build import NominalModelError, build_design, build_plants, check_nominal_models
from cosim.fmu.build import build_vendor_fmu, fmi_headers_dir
from cosim.inprocess import run_inprocess
from cosim.log import read_log
from cosim.plants import PlantError
from cosim.scenario import parse_scenario

ROOT = Path(__file__).resolve().parents[2]
PYFMUS = Path(__file__).resolve().parent / "pyfmus"
CFMU = Path(__file__).resolve().parent / "cfmu"
PAPER = (ROOT / "examples" / "paper_static.toml").read_text()


def scenario(tmp_path: Path, agent: str, plant: str, *, t_end: float, drop_leader_law: bool = False,
             name: str = "s.toml"):
    """paper_static with agent ``agent``'s table followed by ``plant`` (an [agents.plant] table body)."""
    text = PAPER.replace("t_end = 50.0", f"t_end = {t_end}")
    m = re.search(rf'\[\[agents\]\]\nname = "{agent}"\n(role = "leader"\n)?x0 = \[[^\]]*\]\n', text)
    block = m.group(0)
    rest = text[m.end():]
    if drop_leader_law:  # an autonomous leader has no K_j and no w_j
        rest = re.sub(r"^K = .*\n^input = .*\n", "", rest, count=1, flags=re.M)
    text = text[:m.start()] + block + "[agents.plant]\n" + plant + rest
    path = tmp_path / name
    path.write_text(text)
    return parse_scenario(text, path)


def source(name: str) -> str:
    return f'type = "fmu"\nsource = "{PYFMUS / name}"\n'


def test_nominal_mismatch_is_refused_with_both_models(tmp_path):
    """A pythonfmu plant with A = [[0, 1], [-4, -2]] declared as the paper's agent: refused before the run
    with both matrices and eigenvalues; nominal_check = "warn" runs it and the log says so."""
    plant = source("other_plant.py") + 'inputs = ["u"]\noutputs = ["x1", "x2"]\nstates = ["x1", "x2"]\n'
    s = scenario(tmp_path, "3", plant, t_end=0.2)
    with pytest.raises(NominalModelError) as e:
        run_inprocess(s, out=tmp_path / "a.mcap", progress=False)
    msg = str(e.value)
    assert "agent '3'" in msg and "FMU:     A = [[" in msg and "-4, -2]]" in msg.replace("-4, -2.0000", "-4, -2")
    assert "nominal: A = [[0, 1], [-1, 1]]" in msg and "eig(A) = [-1-1.732j, -1+1.732j]" in msg
    assert not (tmp_path / "a.mcap").exists()
    s = scenario(tmp_path, "3", plant + 'nominal_check = "warn"\n', t_end=0.2)
    r = run_inprocess(s, out=tmp_path / "b.mcap", progress=False)
    log = read_log(tmp_path / "b.mcap")
    assert log.complete and r.steps == s.steps
    warned = [e["message"] for e in log.events if e["kind"] == "warning"]
    assert any("nominal_check = 'warn'" in w and "-1+1.732j" in w for w in warned), warned


def test_state_overwritten_at_initialisation_is_refused_by_name(tmp_path):
    plant = source("overwrite_state.py") + 'inputs = ["u"]\noutputs = ["x1", "x2"]\nstates = ["x1", "x2"]\n'
    s = scenario(tmp_path, "3", plant, t_end=0.1)
    with pytest.raises(PlantError) as e:
        build_plants(s)
    msg = str(e.value)
    assert "agent '3': after initialisation the FMU's state ['x1', 'x2'] = [0.0, 0.0] but x0 = [1.345416, 1.374016]" in msg
    assert "parameters = { x1_0 = 1.345416, x2_0 = 1.374016 }, and apply_x0 = false" in msg
    fixed = plant + "parameters = { x1_0 = 1.345416, x2_0 = 1.374016 }\napply_x0 = false\n"
    plants = build_plants(scenario(tmp_path, "3", fixed, t_end=0.1))
    try:
        np.testing.assert_array_equal(plants["3"].get_state(), [1.345416, 1.374016])
    finally:
        for p in plants.values():
            p.close()


def test_fmu_termination_ends_the_run_cleanly(tmp_path):
    """A pythonfmu FMU that asks to stop at t = 2 s: the run ends there, says who and when, log complete."""
    plant = source("terminating.py") + 'inputs = ["u"]\noutputs = ["x1", "x2"]\nstates = ["x1", "x2"]\n'
    s = scenario(tmp_path, "3", plant, t_end=3.0)
    r = run_inprocess(s, out=tmp_path / "t.mcap", progress=False)
    assert r.steps == 2000
    assert any("agent '3': the FMU requested termination at t = 2 s" in w for w in r.warnings)
    log = read_log(tmp_path / "t.mcap")
    assert log.complete and log.summary["status"] == "terminated" and log.summary["agent"] == "3"
    t, _ = log.signals("1", "y")
    assert t[-1] == 2_000_000_000


@pytest.mark.distributed
def test_fmu_termination_ends_a_distributed_run_cleanly(tmp_path):
    """The same FMU with plant 3 in its own process: the scheduler ends the run at the plant's step (not a
    failure), the warning and the log's `terminated` event name the agent and the time, the log is complete
    and holds every step that all nodes finished."""
    from cosim.runtime import run_distributed

    plant = source("terminating.py") + 'inputs = ["u"]\noutputs = ["x1", "x2"]\nstates = ["x1", "x2"]\n'
    s = scenario(tmp_path, "3", plant, t_end=3.0)
    r = run_distributed(s, out=tmp_path / "t.mcap", progress=False)
    assert any("the FMU requested termination at t = 2 s" in w and "agent '3'" in w for w in r.warnings), r.warnings
    assert 1900 <= r.steps <= 2000
    log = read_log(tmp_path / "t.mcap")
    assert log.complete and log.summary["status"] == "terminated" and log.summary["agent"] == "3"
    assert float(log.summary["t_terminated"]) == pytest.approx(2.0)
    ev = [e for e in log.events if e["kind"] == "terminated"]
    assert ev and ev[0]["agent"] == "3" and "t = 2" in ev[0]["message"]
    assert not [e for e in log.events if e["kind"] == "fault"]
    t, _ = log.signals("1", "y")
    assert r.steps - s.log_every() < t[-1] // 1_000_000 <= r.steps  # recorded to the last complete step


@pytest.mark.distributed
def test_node_crashing_at_exit_after_a_complete_run_is_reported(tmp_path):
    """Plant 3's process ends with status 7 at exit (as a library crashing in its teardown would): every
    step is in the log, and the run says which process ended how, in the result and as a log event."""
    from cosim.runtime import run_distributed

    plant = source("exit_status.py") + 'inputs = ["u"]\noutputs = ["x1", "x2"]\nstates = ["x1", "x2"]\n'
    s = scenario(tmp_path, "3", plant, t_end=0.2)
    r = run_distributed(s, out=tmp_path / "e.mcap", progress=False)
    assert r.steps == s.steps
    said = [w for w in r.warnings if "plant 3 ended with exit status 7 after the run completed" in w]
    assert said, r.warnings
    log = read_log(tmp_path / "e.mcap")
    assert log.complete and log.summary["status"] == "completed"
    assert any(e["kind"] == "warning" and said[0] in e["message"] for e in log.events)


@pytest.mark.slow
def test_autonomous_leader_fmu_contains_the_followers(tmp_path):
    """Leader 7 is a Van der Pol oscillator FMU with no inputs: its gamma is estimated from its run (said
    so in the design), and the followers end in the hull of the leaders."""
    from controllers.hull import distance_to_hull

    plant = f'type = "fmu"\nsource = "{ROOT / "fmus" / "vendor" / "oscillator.py"}"\n' + 'inputs = []\noutputs = ["x1", "x2"]\nstates = ["x1", "x2"]\n'
    s = scenario(tmp_path, "7", plant, t_end=20.0, drop_leader_law=True)
    d = build_design(s)
    assert any(n.startswith("leader 7: plant is an autonomous FMU; gamma_7 is an ESTIMATE") for n in d.notes)
    assert d.gammas["7"] > 0
    r = run_inprocess(s, out=tmp_path / "l.mcap", progress=False)
    log = read_log(tmp_path / "l.mcap")
    assert any("ESTIMATE" in n for n in log.design["notes"])
    t, x7 = log.signals("7", "x")
    assert np.ptp(x7[:, 0]) > 2.0  # the leader moved on its own (no input applied)
    V = np.stack([log.signals(j, "x")[1] for j in ("7", "8")], axis=1)
    late = t >= 15e9
    for i in s.followers:
        dist = distance_to_hull(log.signals(i, "x")[1][late], V[late])
        assert dist.max() < 0.1, (i, dist.max())


def _segv_fmu(tmp_path: Path) -> Path:
    lib = tmp_path / "segv_fmu.so"
    subprocess.run(["cc", "-shared", "-fPIC", "-O0", "-I", str(fmi_headers_dir()), "-o", str(lib),
                    str(CFMU / "segv_fmu.c")], check=True, capture_output=True)
    fmu = tmp_path / "segv_fmu.fmu"
    with zipfile.ZipFile(fmu, "w") as zf:
        zf.write(CFMU / "modelDescription.xml", "modelDescription.xml")
        zf.write(lib, "binaries/linux64/segv_fmu.so")
    return fmu


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the test FMU is built for linux64")
def test_native_crash_in_process_names_the_agent_and_keeps_the_log(tmp_path):
    fmu = _segv_fmu(tmp_path)
    plant = f'type = "fmu"\npath = "{fmu}"\ninputs = ["u"]\noutputs = ["x1", "x2"]\nstates = ["x1", "x2"]\n'
    plant += "parameters = { crash_at = 15.0 }\n"
    scenario(tmp_path, "3", plant, t_end=20.0)
    out = tmp_path / "c.mcap"
    env = dict(os.environ, CI="true")
    res = subprocess.run([sys.executable, "-m", "cosim", "run", str(tmp_path / "s.toml"), "--mode", "inprocess",
                          "--out", str(out), "--no-progress"], capture_output=True, text=True, timeout=600,
                         env=env, stdin=subprocess.DEVNULL)
    assert res.returncode == -11, (res.returncode, res.stderr[-2000:])
    assert "Fatal Python error: Segmentation fault" in res.stderr
    assert "in step_of_agent_3" in res.stderr
    log = read_log(out)  # no footer: read up to the last flushed chunk, the step before the crash
    t, y = log.signals("1", "y")
    assert len(t) > 0 and t[-1] == 15e9


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the test FMU is built for linux64")
def test_native_crash_in_process_early_in_the_run_keeps_every_recorded_step(tmp_path):
    """The crash at t = 1 s of a 3 s run (well under a second of wall time): the log still holds every
    recorded step up to the one before the crashing doStep (t = 1 s), for every agent."""
    fmu = _segv_fmu(tmp_path)
    plant = f'type = "fmu"\npath = "{fmu}"\ninputs = ["u"]\noutputs = ["x1", "x2"]\nstates = ["x1", "x2"]\n'
    s = scenario(tmp_path, "3", plant + "parameters = { crash_at = 1.0 }\n", t_end=3.0)
    out = tmp_path / "c.mcap"
    res = subprocess.run([sys.executable, "-m", "cosim", "run", str(tmp_path / "s.toml"), "--mode", "inprocess",
                          "--out", str(out), "--no-progress"], capture_output=True, text=True, timeout=600,
                         env=dict(os.environ, CI="true"), stdin=subprocess.DEVNULL, check=False)
    assert res.returncode == -11, (res.returncode, res.stderr[-2000:])
    log = read_log(out)
    every = s.log_every()
    for agent in s.agent_names:
        t, _ = log.signals(agent, "x")
        np.testing.assert_array_equal(t, np.arange(0, 1000 // every + 1) * every * 1_000_000)
    # analyze says where the log ends; the record is judged as far as it goes
    res = subprocess.run([sys.executable, "-m", "cosim", "analyze", str(out), "--json"], capture_output=True,
                         text=True, timeout=600, stdin=subprocess.DEVNULL, check=False)
    assert res.returncode == 0, res.stderr[-2000:]
    assert "the log ends at step 1000 (t = 1 s)" in json.loads(res.stdout)["run"]["banner"]
    assert "problem(s)" not in res.stdout + res.stderr


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the test FMU is built for linux64")
def test_analyze_after_a_crash_before_the_second_recorded_step(tmp_path):
    """A native crash at t = 5 ms in process leaves one recorded step (t = 0): analyze reads it and says
    there is nothing to judge, instead of failing on an empty window."""
    fmu = _segv_fmu(tmp_path)
    plant = f'type = "fmu"\npath = "{fmu}"\ninputs = ["u"]\noutputs = ["x1", "x2"]\nstates = ["x1", "x2"]\n'
    scenario(tmp_path, "3", plant + "parameters = { crash_at = 0.005 }\n", t_end=1.0)
    out = tmp_path / "c.mcap"
    res = subprocess.run([sys.executable, "-m", "cosim", "run", str(tmp_path / "s.toml"), "--mode", "inprocess",
                          "--out", str(out), "--no-progress"], capture_output=True, text=True, timeout=600,
                         env=dict(os.environ, CI="true"), stdin=subprocess.DEVNULL, check=False)
    assert res.returncode == -11, (res.returncode, res.stderr[-2000:])
    assert read_log(out).signals("1", "x")[0].tolist() == [0]
    res = subprocess.run([sys.executable, "-m", "cosim", "analyze", str(out), "--json"], capture_output=True,
                         text=True, timeout=600, stdin=subprocess.DEVNULL, check=False)
    assert res.returncode == 0, res.stderr[-2000:]
    run = json.loads(res.stdout)
    assert "the log ends at step 0 (t = 0 s)" in run["run"]["banner"]
    assert run["verdict"]["reason"] == "one recorded step: nothing to judge"


def test_leader_input_from_a_signal_fmu_equals_the_analytic_input(tmp_path):
    """Leader 8's w_j(t) = 2 cos(t) from a pythonfmu signal FMU output: the run equals paper_static."""
    text = PAPER.replace("t_end = 50.0", "t_end = 1.0")
    ref = parse_scenario(text, tmp_path / "ref.toml")
    fmu_term = f'input = [{{ kind = "fmu", source = "{PYFMUS / "cos_signal.py"}", output = "w" }}]'
    text = text.replace('input = [{ kind = "cos", amplitude = 2.0, omega = 1.0 }]', fmu_term)
    assert fmu_term in text
    s = parse_scenario(text, tmp_path / "sig.toml")
    run_inprocess(ref, out=tmp_path / "ref.mcap", progress=False)
    run_inprocess(s, out=tmp_path / "sig.mcap", progress=False)
    la, lb = read_log(tmp_path / "sig.mcap"), read_log(tmp_path / "ref.mcap")
    for agent in ref.agent_names:
        for sig in lb.agent_signals(agent):
            va, vb = la.signals(agent, sig)[1], lb.signals(agent, sig)[1]
            assert np.abs(va - vb).max() <= 1e-9 * max(np.abs(vb).max(), 1.0), (agent, sig)


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the test FMU is built for linux64")
def test_isolated_plant_crash_is_a_named_error_with_a_complete_log(tmp_path):
    """plant.isolate = true: the same native crash kills only the plant's child process; the run stops
    with an error naming the agent and the signal, and the log is finished (status failed)."""
    fmu = _segv_fmu(tmp_path)
    plant = f'type = "fmu"\npath = "{fmu}"\ninputs = ["u"]\noutputs = ["x1", "x2"]\nstates = ["x1", "x2"]\n'
    s = scenario(tmp_path, "3", plant + "parameters = { crash_at = 0.5 }\nisolate = true\n", t_end=1.0)
    with pytest.raises(PlantError) as e:
        run_inprocess(s, out=tmp_path / "i.mcap", progress=False)
    assert "agent '3': the FMU plant's process (plant.isolate = true) was killed by SIGSEGV" in str(e.value)
    assert "t = 0.5 s" in str(e.value)
    log = read_log(tmp_path / "i.mcap")
    assert log.complete and log.summary["status"] == "failed"
    t, x = log.signals("3", "x")
    assert t[-1] == 500_000_000 and np.all(np.isfinite(x))


@pytest.mark.skipif(not sys.platform.startswith("linux"), reason="the test FMU is built for linux64")
def test_isolated_plant_is_linearised_apart_and_a_crash_there_is_named(tmp_path):
    """plant.isolate = true: the nominal check linearises the FMU in a child process too, so a native crash
    in its first doStep kills only that child; the check says it cannot decide and why, the extraction
    folder is gone, and the run then fails naming the agent and the signal."""
    import tempfile

    fmu = _segv_fmu(tmp_path)
    plant = f'type = "fmu"\npath = "{fmu}"\ninputs = ["u"]\noutputs = ["x1", "x2"]\nstates = ["x1", "x2"]\n'
    s = scenario(tmp_path, "3", plant + "parameters = { crash_at = 0.0 }\nisolate = true\n", t_end=0.1)
    before = set(Path(tempfile.gettempdir()).glob("cosim_isolated_lin_*"))
    said = check_nominal_models(s)
    assert len(said) == 1 and "agent '3': plant.nominal_check cannot decide: the FMU could not be linearised " \
        "(linearize segv_fmu.fmu: the linearising process (plant.isolate = true) was killed by SIGSEGV (a native " \
        "crash in the FMU))" in said[0], said
    assert set(Path(tempfile.gettempdir()).glob("cosim_isolated_lin_*")) <= before
    with pytest.raises(PlantError, match=r"agent '3': the FMU plant's process \(plant.isolate = true\) was killed by "
                                         r"SIGSEGV .* at t = 0 s"):
        run_inprocess(s, out=tmp_path / "i.mcap", progress=False)


def test_instantiation_failure_carries_the_fmus_own_message(tmp_path):
    """A pythonfmu FMU whose model raises when instantiated: the error quotes the FMU's own log."""
    fmu = build_vendor_fmu(ROOT / "tests" / "fmu" / "pyfmus" / "bad_init.py", tmp_path / "bad_init.fmu")
    from cosim.plants.fmu import FMUPlant

    with pytest.raises(PlantError) as e:
        FMUPlant("4", fmu, ["u"], ["y"])
    assert "agent '4': fmi2Instantiate failed (returned NULL); the FMU says:" in str(e.value)
    assert "license server not reachable" in str(e.value)


def test_two_pythonfmu_versions_in_one_process_are_refused_by_name(tmp_path):
    """A Python FMU whose shipped pythonfmu runtime is another version than the one already loaded in this
    process (the FMU's version stamp edited to 0.6.0: the only difference between the two exports that the
    check reads) is refused with both versions and the fix."""
    from cosim.plants.fmu import FMUPlant

    good = build_vendor_fmu(ROOT / "fmus" / "vendor" / "vendor_plant.py")
    first = FMUPlant("1", good, ["u"], ["x1", "x2"])  # loads this process's pythonfmu runtime
    other = tmp_path / "old_export.fmu"
    with zipfile.ZipFile(good) as zin, zipfile.ZipFile(other, "w") as zout:
        for item in zin.infolist():
            data = zin.read(item.filename)
            if item.filename == "resources/pythonfmu/_version.py":
                data = b'__version__ = "0.6.0"\n'
            zout.writestr(item, data)
    try:
        with pytest.raises(PlantError) as e:
            FMUPlant("2", other, ["u"], ["x1", "x2"])
        msg = str(e.value)
        assert "agent '2': the FMU old_export.fmu was exported by pythonfmu 0.6.0, but pythonfmu 0.7" in msg
        assert "--mode distributed (with group_size = 1) or plant.isolate = true" in msg
    finally:
        first.close()


def test_fmu_stdout_goes_to_stderr_not_into_the_json_summary(tmp_path):
    """`cosim run --json` in process with a pythonfmu plant that prints at every step: stdout is the JSON
    summary only, the FMU's prints are on stderr."""
    import json

    plant = source("chatty.py") + 'inputs = ["u"]\noutputs = ["x1", "x2"]\nstates = ["x1", "x2"]\n'
    scenario(tmp_path, "3", plant, t_end=0.05)
    res = subprocess.run([sys.executable, "-m", "cosim", "run", str(tmp_path / "s.toml"), "--mode", "inprocess",
                          "--json", "--out", str(tmp_path / "j.mcap")], capture_output=True, text=True,
                         timeout=600, stdin=subprocess.DEVNULL, env=dict(os.environ, CI="true"))
    assert res.returncode == 0, res.stderr[-2000:]
    summary = json.loads(res.stdout)
    assert summary["steps"] == 50
    assert "chatty FMU: step at t = 0.000" in res.stderr


@pytest.mark.distributed
def test_fmu_stdout_of_a_distributed_plant_lands_in_the_nodes_stderr(tmp_path):
    """A distributed run with the printing pythonfmu plant: its prints are in plant 3's stderr file (the
    node's stdout goes where its stderr goes), not dropped."""
    from cosim.runtime import run_distributed

    plant = source("chatty.py") + 'inputs = ["u"]\noutputs = ["x1", "x2"]\nstates = ["x1", "x2"]\n'
    s = scenario(tmp_path, "3", plant, t_end=0.05)
    r = run_distributed(s, out=tmp_path / "d.mcap", progress=False, node_log_dir=tmp_path / "nodes")
    assert r.steps == s.steps
    logs = {p.name: p.read_text() for p in (tmp_path / "nodes").glob("*.log")}
    said = [n for n, text in logs.items() if "chatty FMU: step at t = 0.049" in text]
    assert said and all("3" in n for n in said), sorted(logs)


@pytest.mark.parametrize("mode", ["inprocess", "isolate", pytest.param("distributed", marks=pytest.mark.distributed)])
def test_fmu_error_at_one_second_keeps_every_recorded_step_in_a_finished_log(tmp_path, mode):
    """A pythonfmu plant whose doStep raises at t = 1 s of a 3 s run (an error status, not a native crash):
    the run fails naming agent 3, and the log is finished (status failed) with every recorded step up to
    the failing one, for every agent; analyze says where it ends and lists no graph problems."""
    from cosim.runtime import run_distributed

    plant = source("raising.py") + 'inputs = ["u"]\noutputs = ["x1", "x2"]\nstates = ["x1", "x2"]\n'
    plant += "isolate = true\n" if mode == "isolate" else ""
    s = scenario(tmp_path, "3", plant, t_end=3.0)
    out = tmp_path / "r.mcap"
    run = run_distributed if mode == "distributed" else run_inprocess
    with pytest.raises(Exception) as e:
        run(s, out=out, progress=False)
    assert "3" in str(e.value)
    log = read_log(out)
    assert log.complete and log.summary["status"] == "failed"
    last = int(log.summary["last_complete_step"])
    every = s.log_every()
    assert log.summary["failed_step"] == "1000"
    # in process every step before the failing doStep is in the log; distributed, every step all nodes
    # acknowledged (docs/PROTOCOL.md)
    assert last == 999 if mode != "distributed" else 0 < last <= 999
    for agent in s.agent_names:  # the recorded steps 0, every, ... up to the one after the last complete step
        t, _ = log.signals(agent, "x")
        np.testing.assert_array_equal(t, np.arange(0, (last + 1) // every + 1) * every * 1_000_000)
    res = subprocess.run([sys.executable, "-m", "cosim", "analyze", str(out), "--json"], capture_output=True,
                         text=True, timeout=600, stdin=subprocess.DEVNULL, check=False)
    assert res.returncode == 0, res.stderr[-2000:]
    assert json.loads(res.stdout)["run"]["banner"].startswith("run failed at step")
    assert "problem(s)" not in res.stdout + res.stderr
