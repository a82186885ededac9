"""Helpers of the Foxglove tests (fixtures: ``conftest.py``)."""

from __future__ import annotations

import subprocess
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "examples"


def cli(*args: str) -> subprocess.CompletedProcess:
    """``cosim ARGS`` through the typer app in this process (same code as the console script)."""
    from typer.testing import CliRunner

    from cosim.cli import app

    r = CliRunner().invoke(app, list(args))
    if r.exception is not None and not isinstance(r.exception, SystemExit):
        raise r.exception
    return subprocess.CompletedProcess(args, r.exit_code, r.stdout, r.stderr)
