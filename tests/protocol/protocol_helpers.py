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


def example_controller_cmd(agent: str) -> str:
    return (f"{sys.executable} {EXAMPLES / 'nodes' / 'controller.py'} --agent {agent} --run-id {{run_id}} "
            "--connect {endpoint}")
