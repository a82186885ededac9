"""Small dense matrix-vector products compiled to Python float arithmetic, for the per-step hot path.

For the 2 x 2 and 2 x 1 matrices of containment examples a numpy/BLAS call costs a microsecond or more,
far more than its few multiply-adds; a generic ``sum(map(mul, row, z))`` still pays an iterator per row.
:func:`affine` compiles, once per matrix, a function whose body is the products written out with the
entries as literals (``repr`` of a float round-trips exactly), e.g. for ``M = [[a, b, c], [d, e, f]]``
over the parts ``(x: 2, u: 1)``::

    lambda x, u: (a*x[0] + b*x[1] + c*u[0], d*x[0] + e*x[1] + f*u[0])

Each row is summed left to right (the order of a textbook dot product). Entries that are exactly 0 are
left out and entries 1 and -1 are not multiplied, which changes no finite result except possibly the
sign of a zero. Every runner uses the same compiled function, so they compute the same bits. The
arguments may be tuples, lists or 1-D arrays.
"""
from __future__ import annotations

from collections.abc import Callable, Sequence
from typing import Any

import numpy as np

__all__ = ["affine", "dot_rows"]


def _term(c: float, ref: str) -> str:
    if c == 1.0:
        return f"+ {ref}"
    if c == -1.0:
        return f"- {ref}"
    return f"- {-c!r}*{ref}" if c < 0 else f"+ {c!r}*{ref}"


def dot_rows(M: np.ndarray, parts: Sequence[tuple[str, int]]) -> list[str]:
    """The source of each row of ``M [part_1; part_2; ...]`` (``parts`` = (argument name, length))."""
    M = np.atleast_2d(np.asarray(M, dtype=float))
    refs = [f"{name}[{i}]" for name, size in parts for i in range(size)]
    if M.shape[1] != len(refs):
        raise ValueError(f"matrix has {M.shape[1]} columns, the parts {list(parts)} have {len(refs)} entries")
    if not np.all(np.isfinite(M)):
        raise ValueError("matrix entries must be finite")
    rows = []
    for r in M.tolist():
        terms = [_term(c, ref) for c, ref in zip(r, refs, strict=True) if c != 0.0]
        if not terms:
            rows.append("0.0")
            continue
        src = " ".join(terms)
        # a leading '+ ' is dropped; a leading '- ' is a negation
        rows.append(src[2:] if src.startswith("+ ") else "-" + src[2:])
    return rows


def affine(M: np.ndarray, parts: Sequence[tuple[str, int]], *, scalar: bool = False,
           args: str | None = None) -> Callable[..., Any]:
    """``f(*parts) = M [part_1; part_2; ...]`` as a tuple of floats (a float if ``scalar`` and M has 1 row).

    ``parts`` names the entries (``("x", 2)`` is ``x[0], x[1]``; a name may index, ``("V[1]", 2)`` is
    ``V[1][0], V[1][1]``); ``args`` is the argument list (default: the part names, comma-separated).
    """
    rows = dot_rows(M, parts)
    args = ", ".join(name for name, _ in parts) if args is None else args
    if scalar:
        if len(rows) != 1:
            raise ValueError(f"scalar=True needs one row, the matrix has {len(rows)}")
        body = rows[0]
    else:
        body = "(" + ", ".join(rows) + ("," if len(rows) == 1 else "") + ")"
    src = f"def _f({args}):\n    return {body}\n"
    ns: dict = {}
    exec(compile(src, f"<affine {np.shape(M)}>", "exec"), ns)  # noqa: S102 - source built from floats only
    f = ns["_f"]
    f.__doc__ = src
    return f
