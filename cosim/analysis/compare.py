"""Compare two run logs signal by signal (e.g. the in-process and the distributed run of one
scenario, which must agree to round-off).

Signals are aligned by their time stamps (``log_time`` in ns). A signal passes when, at every
common time stamp and component, ``|a - b| <= atol + rtol * max(|a|, |b|)`` (NaN equals NaN). A
signal present in only one log, different vector lengths, or time stamps present in only one log
(unless ``common_times=True``) make the comparison fail; all of it is reported.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from cosim.log import RunLog, read_log

DEFAULT_ATOL = 1e-9
DEFAULT_RTOL = 1e-9

__all__ = ["DEFAULT_ATOL", "DEFAULT_RTOL", "CompareResult", "SignalDiff", "compare_logs", "format_text"]


@dataclass
class SignalDiff:
    agent: str
    signal: str
    n_a: int
    n_b: int
    n_common: int
    max_abs: float | None
    max_rel: float | None
    worst_t: float | None  # time [s] of the largest excess over the tolerance (or of max_abs)
    worst_component: int | None
    ok: bool
    note: str = ""


@dataclass
class CompareResult:
    a: str
    b: str
    atol: float
    rtol: float
    signals: list[SignalDiff]
    missing_in_a: list[str]
    missing_in_b: list[str]
    warnings: list[str] = field(default_factory=list)

    @property
    def passed(self) -> bool:
        return not self.missing_in_a and not self.missing_in_b and all(s.ok for s in self.signals)

    @property
    def failures(self) -> list[SignalDiff]:
        return [s for s in self.signals if not s.ok]

    def max_abs(self) -> float | None:
        vals = [s.max_abs for s in self.signals if s.max_abs is not None]
        return max(vals) if vals else None

    def to_dict(self) -> dict[str, Any]:
        return {
            "a": self.a, "b": self.b, "atol": self.atol, "rtol": self.rtol, "passed": self.passed,
            "max_abs": self.max_abs(), "missing_in_a": self.missing_in_a, "missing_in_b": self.missing_in_b,
            "signals": [_json_row(asdict(s)) for s in self.signals], "warnings": self.warnings,
        }


def _json_row(d: dict[str, Any]) -> dict[str, Any]:
    return {k: (None if isinstance(v, float) and not np.isfinite(v) else v) for k, v in d.items()}


def _diff(agent: str, signal: str, ta, va, tb, vb, atol: float, rtol: float, common_times: bool) -> SignalDiff:
    na, nb = ta.size, tb.size
    if va.shape[1:] != vb.shape[1:]:
        return SignalDiff(agent, signal, na, nb, 0, None, None, None, None, False,
                          f"vector length {va.shape[1]} vs {vb.shape[1]}")
    if na == nb and np.array_equal(ta, tb):
        t, A, B = ta, va, vb
        only_a = only_b = 0
    else:
        t, ia, ib = np.intersect1d(ta, tb, assume_unique=False, return_indices=True)
        A, B = va[ia], vb[ib]
        only_a, only_b = na - t.size, nb - t.size
    notes = []
    ok = True
    if only_a or only_b:
        notes.append(f"{only_a} time stamps only in A, {only_b} only in B")
        ok = common_times
    if t.size == 0:
        return SignalDiff(agent, signal, na, nb, 0, None, None, None, None, False,
                          "; ".join(notes + ["no common time stamps"]))
    both_nan = np.isnan(A) & np.isnan(B)
    with np.errstate(invalid="ignore"):
        err = np.where(both_nan, 0.0, np.abs(A - B))
    err = np.where(np.isnan(err), np.inf, err)  # one side NaN
    scale = np.maximum(np.abs(A), np.abs(B))
    scale = np.where(np.isfinite(scale), scale, 0.0)
    allowed = atol + rtol * scale
    excess = err - allowed
    with np.errstate(invalid="ignore", divide="ignore"):
        rel = np.where(scale > 0, err / np.where(scale > 0, scale, 1.0), np.where(err > 0, np.inf, 0.0))
    max_abs = float(err.max()) if err.size else 0.0
    max_rel = float(rel.max()) if rel.size else 0.0
    if A.shape[1] == 0 or max_abs == 0.0:
        return SignalDiff(agent, signal, na, nb, int(t.size), 0.0, 0.0, None, None, ok, "; ".join(notes))
    if np.any(excess > 0):
        ok = False
        notes.append(f"exceeds atol + rtol*|value| at {int(np.count_nonzero(excess > 0))} values")
        flat = int(np.argmax(excess))
    else:
        flat = int(np.argmax(err))
    k, c = divmod(flat, A.shape[1])
    return SignalDiff(agent, signal, na, nb, int(t.size), max_abs, max_rel, float(t[k] * 1e-9), int(c), ok,
                      "; ".join(notes))


def compare_logs(
    a: str | Path | RunLog,
    b: str | Path | RunLog,
    *,
    atol: float = DEFAULT_ATOL,
    rtol: float = DEFAULT_RTOL,
    signals: Iterable[str] | None = None,
    common_times: bool = False,
) -> CompareResult:
    """Maximum deviation per ``(agent, signal)`` between logs ``a`` and ``b``.

    ``signals`` restricts the signal names (default: all, ``y u v x d`` and any other);
    ``common_times=True`` compares only the common time stamps (e.g. a truncated run against a
    complete one, or different decimations) without failing on the others.
    """
    la = a if isinstance(a, RunLog) else read_log(a)
    lb = b if isinstance(b, RunLog) else read_log(b)
    want = set(signals) if signals is not None else None
    keys_a = {(ag, s) for ag in la.agents for s in la.agent_signals(ag) if want is None or s in want}
    keys_b = {(ag, s) for ag in lb.agents for s in lb.agent_signals(ag) if want is None or s in want}
    order = [k for k in _ordered(la) + _ordered(lb) if k in keys_a | keys_b]
    order = list(dict.fromkeys(order))
    rows = []
    for ag, s in order:
        if (ag, s) in keys_a and (ag, s) in keys_b:
            ta, va = la.signals(ag, s)
            tb, vb = lb.signals(ag, s)
            rows.append(_diff(ag, s, ta, va, tb, vb, atol, rtol, common_times))
    topic = lambda k: f"/agent/{k[0]}/{k[1]}"  # noqa: E731
    warns = [f"{w}" for w in la.warnings + lb.warnings]
    for lg, name in ((la, "A"), (lb, "B")):
        if not lg.complete:
            warns.append(f"log {name} ({lg.path}) is incomplete")
    return CompareResult(
        a=str(la.path), b=str(lb.path), atol=atol, rtol=rtol, signals=rows,
        missing_in_a=[topic(k) for k in order if k not in keys_a],
        missing_in_b=[topic(k) for k in order if k not in keys_b],
        warnings=warns,
    )


def _ordered(log: RunLog) -> list[tuple[str, str]]:
    return [(a, s) for a in log.agents for s in log.agent_signals(a)]


def format_text(r: CompareResult) -> str:
    def f(v: float | None) -> str:
        return "-" if v is None else f"{v:.3e}"

    lines = [f"A: {r.a}", f"B: {r.b}", f"tolerance |a-b| <= {r.atol:g} + {r.rtol:g} |value|"]
    lines.append(f"  {'signal':<16} {'n common':>9} {'max |a-b|':>10} {'max rel':>10} {'at t [s]':>10}  result")
    for s in r.signals:
        at = "-" if s.worst_t is None else f"{s.worst_t:.6g}"
        lines.append(
            f"  {f'/agent/{s.agent}/{s.signal}':<16} {s.n_common:>9} {f(s.max_abs):>10} {f(s.max_rel):>10} "
            f"{at:>10}  {'ok' if s.ok else 'DIFFER'}{(' (' + s.note + ')') if s.note else ''}"
        )
    for t in r.missing_in_a:
        lines.append(f"  {t}: missing in A")
    for t in r.missing_in_b:
        lines.append(f"  {t}: missing in B")
    for w in r.warnings:
        lines.append(f"warning: {w}")
    n_bad = len(r.failures) + len(r.missing_in_a) + len(r.missing_in_b)
    n_all = len(r.signals) + len(r.missing_in_a) + len(r.missing_in_b)
    lines.append("MATCH" if r.passed else f"DIFFER ({n_bad} of {n_all} signals)")
    return "\n".join(lines)
