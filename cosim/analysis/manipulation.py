"""Containment per manipulation window (docs/MANIPULATORS.md): what a run did while a manipulator acted.

The windows come from the log alone: the ``manipulator`` events on ``/run/events`` (one at each window's
start and end, written by every runner, :func:`cosim.manipulators.log_windows`). For each window, over
the followers it concerns (all followers for a switching graph or a manipulator of every agent):

* the hull distance and ``||xi_i||`` (containment error of eq. (change), Lemma 1) at the window's start,
  their maxima over the window, and at its end;
* the time to recover after the window (``recovered_after_s``): from ``t_end`` until the worst concerned
  follower's hull distance is within the recovery level (``recovery_level``: the run's entry level of
  :mod:`cosim.analysis.ultimate`, ``max(tol, ultimate band + 0.1 tol)``, or ``tol`` when the run's band has
  not settled) and stays there up to the start of the next window (of any
  manipulator) or the end of the record, so a later window's disturbance is attributed to that window
  (None: not before then; ``recovery_until_s`` says up to when it was judged).
"""

from __future__ import annotations

from typing import Any

import numpy as np

__all__ = ["log_windows", "per_window", "format_rows"]


def log_windows(events: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The manipulators' windows recorded in a log's events, by manipulator index."""
    out: dict[int, dict[str, Any]] = {}
    for e in events:
        if e.get("kind") != "manipulator" or "index" not in e:
            continue
        w = out.setdefault(int(e["index"]), {k: e.get(k) for k in ("index", "manipulator", "target", "description",
                                                                   "agents", "edges")})
        w["t_start_s" if e.get("phase") == "start" else "t_end_s"] = int(e["t_ns"]) * 1e-9
    return [out[i] for i in sorted(out)]


def _concerned(w: dict[str, Any], followers: list[str]) -> list[str]:
    names = set()
    if w.get("agents"):
        names |= set(w["agents"])
    for _a, b in w.get("edges") or ():
        names.add(b)  # the receiver of the edge
    if not names:
        return list(followers)
    picked = [f for f in followers if f in names]
    return picked or list(followers)  # a leader's manipulation concerns every follower


def per_window(t: np.ndarray, dist: np.ndarray, xin: np.ndarray | None, followers: list[str],
               windows: list[dict[str, Any]], tol: float) -> list[dict[str, Any]]:
    """Containment figures per window (``t (T,)`` s, ``dist``/``xin`` ``(T, M)``; see the module docstring);
    ``tol`` is the level of recovery (the analysis passes the verdict's entry level)."""
    rows = []
    for w in windows:
        t0 = w.get("t_start_s", 0.0)
        t1 = w.get("t_end_s", float(t[-1]) if t.size else t0)
        who = _concerned(w, followers)
        cols = [followers.index(f) for f in who]
        inside = (t >= t0) & (t <= t1)
        row: dict[str, Any] = {**{k: w.get(k) for k in ("index", "manipulator", "description")},
                               "t_start_s": t0, "t_end_s": t1, "followers": who}
        if not inside.any():
            row["note"] = "no recorded sample in the window"
            rows.append(row)
            continue
        d = dist[:, cols].max(axis=1)
        i0 = int(np.searchsorted(t, t0))
        i1 = min(int(np.searchsorted(t, t1, side="right")) - 1, t.size - 1)
        row.update(hull_distance_start=float(d[i0]), hull_distance_max=float(d[inside].max()),
                   hull_distance_end=float(d[i1]))
        if xin is not None:
            x = np.sqrt(np.sum(xin[:, cols] ** 2, axis=1))
            row.update(xi_norm_start=float(x[i0]), xi_norm_max=float(x[inside].max()), xi_norm_end=float(x[i1]))
        # judged up to the next window that is active after this one ends, else the end of the record
        until = min((max(o.get("t_start_s", 0.0), t1) for o in windows if o is not w
                     and o.get("t_end_s", float("inf")) > t1 and o.get("t_start_s", 0.0) >= t0), default=None)
        after = (t >= t1) & ((t <= until) if until is not None else True)
        row["recovery_until_s"] = until if until is not None else (float(t[-1]) if t.size else t1)
        reentered = None
        if after.any():
            ta, da = t[after], d[after]
            outside = np.flatnonzero(~(da <= tol))
            if outside.size == 0:
                reentered = 0.0
            elif outside[-1] < da.size - 1:
                reentered = float(ta[outside[-1] + 1] - t1)
        if reentered is None and until is not None:
            row["note"] = f"not back within {tol:.4g} before the next window (t = {until:g} s)"
        row["recovered_after_s"] = reentered
        row["recovery_level"] = tol
        rows.append(row)
    return rows


def format_rows(rows: list[dict[str, Any]], f) -> tuple[list[str], list[list[str]]]:
    """Header and rows of the text report's table (``f`` formats a number)."""
    header = ["#", "manipulator", "window [s]", "dist max", "|xi| max", "dist end", "recovery [s]",
              "until [s]"]
    out = []
    for r in rows:
        out.append([str(r["index"]), r.get("description") or r.get("manipulator") or "?",
                    f"{r['t_start_s']:g} .. {r['t_end_s']:g}", f(r.get("hull_distance_max")),
                    f(r.get("xi_norm_max")), f(r.get("hull_distance_end")),
                    "never" if r.get("hull_distance_max") is not None and r.get("recovered_after_s") is None
                    else f(r.get("recovered_after_s"), ".4g"), f(r.get("recovery_until_s"), "g")])
    return header, out
