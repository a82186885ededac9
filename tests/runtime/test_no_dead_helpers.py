"""Every function, method and constant of the wire protocol and the transport is used somewhere (code,
tests, benchmarks or examples): dead helpers are removed, not kept (issue 12)."""

from __future__ import annotations

import ast
import re
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[2]


def _corpus() -> str:
    return "\n".join(p.read_text() for d in ("cosim", "tests", "bench", "examples") for p in (ROOT / d).rglob("*.py"))


@pytest.mark.parametrize("module", ["cosim/runtime/protocol.py", "cosim/runtime/transport.py"])
def test_no_unused_definitions(module):
    text = (ROOT / module).read_text()
    corpus = _corpus()
    unused = []
    for node in ast.walk(ast.parse(text)):
        if isinstance(node, (ast.FunctionDef, ast.ClassDef)):
            name = node.name
        elif isinstance(node, ast.Assign) and node.col_offset == 0 and isinstance(node.targets[0], ast.Name):
            name = node.targets[0].id
        else:
            continue
        if name.startswith("__") or name in ("to",):  # dunders; Lifecycle.to is the lifecycle itself
            continue
        defs = len(re.findall(rf"^\s*(?:def|class) {re.escape(name)}\b|^{re.escape(name)} =", corpus, flags=re.M))
        uses = len(re.findall(rf"\b{re.escape(name)}\b", corpus)) - defs - len(re.findall(rf'"{name}"', text))
        if uses <= 0:
            unused.append(name)
    assert not unused, f"{module}: defined but never used: {unused}"
