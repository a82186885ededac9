"""Import structure: no plants <-> fmu cycle, the runtime does not import the in-process runner, and a node
process loads neither the scheduler nor the MCAP writer (16 node processes start per run)."""

from __future__ import annotations

import ast
import json
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def _imports(package: str) -> dict[str, set[str]]:
    """module file -> every cosim module it imports (top level or inside functions)."""
    out: dict[str, set[str]] = {}
    for path in (ROOT / "cosim" / package).rglob("*.py"):
        mods: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                mods |= {a.name for a in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                mods.add(node.module)
                mods |= {f"{node.module}.{a.name}" for a in node.names}
        out[str(path.relative_to(ROOT))] = {m for m in mods if m.startswith("cosim")}
    return out


def test_fmu_package_does_not_import_plants():
    """cosim.plants uses cosim.fmu (FMU files, instances); the other way round would be a cycle."""
    bad = {f: sorted(m for m in mods if m.startswith("cosim.plants")) for f, mods in _imports("fmu").items()}
    assert not {f: m for f, m in bad.items() if m}


def test_runtime_does_not_import_the_inprocess_runner():
    bad = {f: sorted(m for m in mods if m.startswith("cosim.inprocess")) for f, mods in _imports("runtime").items()}
    assert not {f: m for f, m in bad.items() if m}


NODE_PROCESS = r"""
import json, sys
sys.argv = ["cosim", "node", "worker", "--name", "0"]
import cosim.cli                      # the entry point, as `python -m cosim node ...` loads it
import cosim.runtime.host             # run_host
from controllers.design import Design
from cosim.build import build_graph, build_laws, build_plant
from cosim.runtime.host import _zoh_maps
from cosim.scenario import load_scenario

# what Host.build does with the CONFIG reply: every plant and law of the run, with CONFIG's ZOH maps
s = load_scenario(PATH)
graph = build_graph(s)
maps = _zoh_maps(json.loads(NODE))
laws = build_laws(s, Design.from_dict(json.loads(DESIGN)), graph, maps)
plants = [build_plant(s, a, maps) for a in s.agent_names]
for a, plant in zip(s.agent_names, plants):  # one step each: the maps are used, nothing is computed
    y = plant.get_outputs()
    u = laws[a].command(0.0, y, [laws[j].exchanged(y) for j in laws[a].neighbors])
    laws[a].advance(s.h_ns * 1e-9, y, u)
    plant.set_inputs(u)
    plant.step(0, s.h_ns)
print(json.dumps(sorted(sys.modules)))
"""


def test_a_node_process_loads_no_scheduler_and_no_log_writer(tmp_path):
    from cosim.build import build_design, build_graph
    from cosim.runtime.nodeconfig import node_section
    from cosim.scenario import load_scenario

    path = ROOT / "examples" / "paper_observer.toml"
    s = load_scenario(path)
    design = build_design(s)
    node = node_section(s, build_graph(s), design=design, steps=s.steps, h_ns=s.h_ns, every=1, window=8,
                        ack_every=2, early_exchange=True)
    code = NODE_PROCESS.replace("PATH", repr(str(path))).replace("DESIGN", repr(json.dumps(design.to_dict())))
    code = code.replace("NODE", repr(json.dumps(node)))
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    loaded = set(json.loads(r.stdout.strip().splitlines()[-1]))
    assert {"cosim.runtime.nodes", "cosim.build", "controllers.laws"} <= loaded  # the test did load a node's code
    heavy = {"cosim.runtime.scheduler", "cosim.runtime.recorder", "cosim.runtime.execution", "cosim.log.writer",
             "cosim.log.reader", "mcap", "cosim.inprocess", "cosim.analysis", "pandas", "cvxpy",
             # ~0.2 s of CPU each per process; a node steps with the ZOH maps of CONFIG (no exponential)
             "scipy", "scipy.linalg"}
    assert not heavy & loaded, sorted(heavy & loaded)


def test_command_modules_name_every_command_of_their_module():
    """cosim.cli loads only the module of the command being run: its table must match what each module adds."""
    import typer
    from typer.main import get_command

    from cosim import cli

    for module in set(cli.COMMAND_MODULES.values()):
        app = typer.Typer(add_completion=False)
        __import__(f"cosim.cli.{module}", fromlist=["register"]).register(app)
        names = {c.name for c in app.registered_commands} | {g.name for g in app.registered_groups}
        assert names == {k for k, v in cli.COMMAND_MODULES.items() if v == module}, module
    assert set(cli.OWN_COMMANDS) | set(cli.COMMAND_MODULES) == set(get_command(cli.app).commands)


SCHEDULER_CLI = r"""
import json, sys
sys.argv = ["cosim", "run", "--help"]
import cosim.cli
print(json.dumps(sorted(sys.modules)))
"""

# `python -m cosim ARGV` with the node's body replaced by a report of what the process has loaded by then
LAUNCHED_NODE = r"""
import json, runpy, sys
import cosim.runtime.node_main as node_main
node_main.run_node = lambda *args: print(json.dumps(sorted(sys.modules))) or 0
sys.argv = ["cosim"] + ARGV
runpy.run_module("cosim", run_name="__main__")
"""


def _loaded(code: str) -> set[str]:
    r = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=300, cwd=ROOT)
    assert r.returncode == 0, r.stderr
    return set(json.loads(r.stdout.strip().splitlines()[-1]))


def test_cosim_run_loads_no_analysis():
    loaded = _loaded(SCHEDULER_CLI)
    assert "cosim.cli" in loaded and not {"pandas", "cosim.analysis", "cosim.cli.analysis_cmd"} & loaded


def test_a_launched_node_is_started_without_the_cli_framework():
    """The launcher's command line (cosim.runtime.execution.node_args) goes to cosim.runtime.node_main."""
    from cosim.runtime.execution import node_args
    from cosim.runtime.transport import NetworkOptions

    argv = ["node"] + node_args("plant 3", ["3"], [], "R1", NetworkOptions(mode="peer", connect=("tcp/127.0.0.1:1",),
                                listen=("tcp/127.0.0.1:2",)), startup_timeout=5) + ["--parent-pid", "1"]
    loaded = _loaded(LAUNCHED_NODE.replace("ARGV", repr(argv)))
    assert "cosim.runtime.node_main" in loaded and not {"typer", "click", "cosim.cli"} & loaded


FORK_SERVER_PRELOAD = r"""
import importlib, json, sys
from cosim.runtime.forkserver import PRELOAD
for name in PRELOAD:
    importlib.import_module(name)
print(json.dumps(sorted(sys.modules)))
"""


def test_the_fork_server_preloads_no_scheduler_and_no_log_writer():
    """What the fork server imports once is in every node it forks: the same lean set as an exec'd node."""
    loaded = _loaded(FORK_SERVER_PRELOAD)
    assert {"cosim.runtime.host", "cosim.scenario", "controllers.laws", "fmpy"} <= loaded
    heavy = {"cosim.runtime.scheduler", "cosim.runtime.recorder", "cosim.runtime.execution", "cosim.log.writer",
             "mcap", "cosim.inprocess", "cosim.analysis", "pandas", "cvxpy", "scipy", "typer"}
    assert not heavy & loaded, sorted(heavy & loaded)
