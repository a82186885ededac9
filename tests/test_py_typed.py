"""Both packages are marked as typed (PEP 561): a ``py.typed`` next to their ``__init__.py``, and the
package data of pyproject.toml ships it (an installed copy carries it, so type checkers use the hints)."""

from __future__ import annotations

import importlib.resources
import tomllib
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


@pytest.mark.parametrize("package", ["cosim", "controllers"])
def test_py_typed_marker(package):
    marker = importlib.resources.files(package).joinpath("py.typed")
    assert marker.is_file(), f"{package} has no py.typed"
    config = tomllib.loads((ROOT / "pyproject.toml").read_text(encoding="utf-8"))
    data = config["tool"]["setuptools"].get("package-data", {})
    assert "py.typed" in data.get(package, []), f"pyproject.toml does not ship {package}/py.typed"
