"""No function (or method) in cosim/ or controllers/ is longer than 80 lines, from its ``def`` line to its
last line (docstring included, decorators not): a longer one is split into named helpers (issue 22)."""

from __future__ import annotations

import ast
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MAX_LINES = 80


def _lengths() -> list[tuple[int, str]]:
    """``(lines, "file:line name")`` of every function definition in the two packages."""
    out = []
    for pkg in ("cosim", "controllers"):
        for path in sorted((ROOT / pkg).rglob("*.py")):
            tree = ast.parse(path.read_text(encoding="utf-8"), filename=str(path))
            for node in ast.walk(tree):
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    assert node.end_lineno is not None
                    where = f"{path.relative_to(ROOT)}:{node.lineno} {node.name}"
                    out.append((node.end_lineno - node.lineno + 1, where))
    return out


def test_the_scan_sees_the_packages():
    lengths = _lengths()
    assert len(lengths) > 500 and any("run_inprocess" in w for _, w in lengths)


def test_no_function_is_longer_than_80_lines():
    long = sorted(((n, w) for n, w in _lengths() if n > MAX_LINES), reverse=True)
    assert not long, f"{len(long)} functions over {MAX_LINES} lines:\n" + "\n".join(f"  {n:4d}  {w}" for n, w in long)
