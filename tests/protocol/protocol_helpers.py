"""Helpers of the protocol-checker tests: the commands that start the nodes under test."""

from __future__ import annotations

import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "examples"
HERE = Path(__file__).resolve().parent


def project_node_cmd(role: str, agent: str) -> str:
    return f"{sys.executable} -m cosim node {role} --agent {agent} --run-id {{run_id}} --connect {{endpoint}}"


def example_plant_cmd(agent: str, fault: str | None = None) -> str:
    script = f"{HERE / 'broken_plant.py'} {fault}" if fault else str(EXAMPLES / "nodes" / "plant.py")
    return f"{sys.executable} {script} --agent {agent} --run-id {{run_id}} --connect {{endpoint}}"


def patched_example(tmp_dir: Path, node: str, old: str, new: str) -> Path:
    """A copy of ``examples/nodes/<node>.py`` in ``tmp_dir`` with one text substitution (a deliberate
    fault); the replaced text must occur exactly once, so the fault is really made."""
    src = (EXAMPLES / "nodes" / f"{node}.py").read_text()
    assert src.count(old) == 1, f"examples/nodes/{node}.py: the text to replace is not there once: {old!r}"
    out = Path(tmp_dir) / f"{node}_broken.py"
    out.write_text(src.replace(old, new))
    return out


def script_cmd(script: Path, agent: str) -> str:
    return f"{sys.executable} {script} --agent {agent} --run-id {{run_id}} --connect {{endpoint}}"


def example_controller_cmd(agent: str) -> str:
    return (f"{sys.executable} {EXAMPLES / 'nodes' / 'controller.py'} --agent {agent} --run-id {{run_id}} "
            "--connect {endpoint}")
