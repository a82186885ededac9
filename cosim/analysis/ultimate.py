"""The containment verdict of a run, judged so that it does not depend on the horizon.

A boundary-layer law (Theorems 2-4) does not drive the followers into the leaders' hull: they settle
into a band around it whose width is periodic in the leaders' inputs. Judging "the last time above
``tol``" moves with the horizon when that band pokes above ``tol`` (the last period before t_end is
always the last time above). Here instead (docs/STUDIES.md, "The containment verdict"):

* the **window** is the leaders' common period: ``2 pi / omega_0`` where ``omega_0`` is the
  greatest common divisor of the angular frequencies of the leaders' ``sin``/``cos`` input terms and
  of the undamped modes of their closed loops ``A + B K_j`` (:func:`leader_window`); with no
  periodic input, or frequencies that have no common period within :data:`MAX_PERIODS` times the
  longest one, the longest period or :data:`FALLBACK_FRACTION` of the record;
* the **ultimate band** is the maximum of the worst follower's hull distance over the last window
  of the record; the band is **settled** when the window before has a maximum within
  :data:`MARGIN` x ``tol`` of it (a run shorter than two windows has its halves compared instead);
* **contained** means: the run finished, the band is settled and the band is at most ``tol``;
* the **entry time** is the first time after which the worst hull distance stays at or below the
  entry level ``max(tol, band + MARGIN x tol)`` to the end of the record (None when not settled).
  The steady state lies strictly below that level, so a converged run extended by more periods keeps
  the same band, the same level and the same entry time.
"""

from __future__ import annotations

import math
from fractions import Fraction
from typing import Any

import numpy as np

__all__ = ["FALLBACK_FRACTION", "MARGIN", "MAX_PERIODS", "band", "entry_time", "leader_window", "verdict"]

MARGIN = 0.1  # of tol: the settle test and the entry level's head room above the band
MAX_PERIODS = 12  # a common period longer than this many of the longest single period is not used
FALLBACK_FRACTION = 0.1  # window without a periodic leader input: this fraction of the record


def _omegas(scenario: dict[str, Any]) -> tuple[list[float], bool]:
    """Angular frequencies of the leaders' periodic motion, and whether an input is of unknown form."""
    out: list[float] = []
    unknown = False
    model = scenario.get("model") or {}
    A, B = model.get("A"), model.get("B")
    for a in scenario.get("agents") or []:
        if not isinstance(a, dict) or a.get("role") != "leader":
            continue
        for term in a.get("input") or []:
            if not isinstance(term, dict):
                continue
            if term.get("kind") in ("sin", "cos"):
                w = term.get("omega")
                if isinstance(w, (int, float)) and math.isfinite(w) and w > 0 and term.get("amplitude") not in (0, 0.0):
                    out.append(float(w))
            elif term.get("kind") != "const":
                unknown = True  # an FMU input: no known period
        try:  # undamped modes of the leader's own loop, x' = (A + B K_j) x (+ B w)
            K = a.get("K")
            Acl = np.asarray(A, float) + (np.asarray(B, float) @ np.asarray(K, float) if K is not None else 0.0)
            for lam in np.linalg.eigvals(Acl):
                if abs(lam.real) <= 1e-9 * max(1.0, abs(lam)) and lam.imag > 1e-12:
                    out.append(float(lam.imag))
        except (TypeError, ValueError, np.linalg.LinAlgError):
            pass  # no model in the log's scenario: the inputs alone
    return out, unknown


def _common_period(omegas: list[float]) -> float | None:
    """``2 pi / gcd(omegas)`` when the frequencies are commensurate (ratios p/q with q <= 64)."""
    ref = min(omegas)
    ratios = []
    for w in omegas:
        f = Fraction(w / ref).limit_denominator(64)
        if abs(float(f) - w / ref) > 1e-9 * (w / ref):
            return None
        ratios.append(f)
    lcm_den = math.lcm(*(f.denominator for f in ratios))
    nums = [int(f * lcm_den) for f in ratios]
    base = ref * math.gcd(*nums) / lcm_den
    return 2 * math.pi / base


def leader_window(scenario: dict[str, Any] | None, span_s: float) -> tuple[float | None, str]:
    """``(window [s] or None, how it was chosen)`` from the scenario the log holds (module docstring)."""
    omegas, unknown = _omegas(scenario or {})
    if omegas and not unknown:
        longest = 2 * math.pi / min(omegas)
        P = _common_period(omegas)
        freqs = ", ".join(f"{w:g}" for w in sorted(set(omegas)))
        if P is not None and P <= MAX_PERIODS * longest * (1 + 1e-12):
            return P, f"the leaders' common period (omega {freqs} rad/s)"
        return longest, f"the leaders' longest period (omega {freqs} rad/s have no short common period)"
    if span_s > 0:
        why = "a leader input of unknown form" if unknown else "no periodic leader input"
        return FALLBACK_FRACTION * span_s, f"{FALLBACK_FRACTION:.0%} of the record ({why})"
    return None, "no record"


def band(t: np.ndarray, v: np.ndarray, window: float) -> dict[str, Any]:
    """Maximum of ``v`` over the last ``window`` seconds of ``t`` and over the window before."""
    t_last = float(t[-1])
    span = t_last - float(t[0])
    short = span < 2 * window
    w = span / 2 if short else window
    last = t > t_last - w
    prev = (t > t_last - 2 * w) & ~last
    b1 = float(np.max(v[last])) if last.any() else math.nan
    b0 = float(np.max(v[prev])) if prev.any() else math.nan
    return {"value": b1, "previous": b0, "window_s": w, "from_s": t_last - w, "to_s": t_last,
            "shortened": short}


def entry_time(t: np.ndarray, v: np.ndarray, level: float) -> float | None:
    """First time after which ``v <= level`` holds to the end of the record (None: never)."""
    outside = np.flatnonzero(~(v <= level))
    if outside.size == 0:
        return float(t[0])
    return None if outside[-1] == v.size - 1 else float(t[outside[-1] + 1])


def _judge(t: np.ndarray, v: np.ndarray, window: float, tol: float) -> dict[str, Any]:
    """Band, settle test, entry level and entry time of one series (module docstring)."""
    b = band(t, v, window)
    settled = bool(math.isfinite(b["value"]) and math.isfinite(b["previous"])
                   and abs(b["value"] - b["previous"]) <= MARGIN * tol)
    level = max(tol, b["value"] + MARGIN * tol) if math.isfinite(b["value"]) else math.nan
    return {"band": b, "settled": settled, "entry_level": level,
            "entry_time_s": entry_time(t, v, level) if settled else None}


def verdict(t: np.ndarray, dist: np.ndarray, xi: np.ndarray | None, tol: float, window: float | None,
            window_source: str, finished: bool, bound: dict[str, Any] | None = None) -> dict[str, Any]:
    """The verdict of a run: ``dist (T, M)`` hull distances, ``xi (T,)`` ``||xi||`` (eq. (change)) or None,
    ``bound`` the run's own theorem bound row of the analysis (``name``, ``bound_xi_norm``)."""
    worst = dist.max(axis=1)
    if window is None or not t.size or window <= 0:
        return {"contained": False, "entry_time_s": None, "reason": "no record to judge"}
    if t.size < 2:  # e.g. a run that crashed before its second recorded step: no band to measure
        return {"contained": False, "entry_time_s": None, "reason": "one recorded step: nothing to judge"}
    j = _judge(t, worst, window, tol)
    b = j["band"]
    if not finished:
        ok, reason = False, "the run did not finish"
    elif not j["settled"]:
        ok = False
        reason = ("the band has not settled: the last two windows' maxima "
                  f"{b['previous']:.4g} and {b['value']:.4g} differ by more than {MARGIN:g} x tol"
                  + (" (the record is shorter than two windows)" if b["shortened"] else ""))
    elif b["value"] <= tol:
        ok, reason = True, f"the ultimate band {b['value']:.4g} is within tol {tol:g}"
    else:
        ok, reason = False, f"the followers settle into a band of {b['value']:.4g} around the hull, above tol {tol:g}"
    out: dict[str, Any] = {
        "contained": ok, "entry_time_s": j["entry_time_s"], "reason": reason, "tol": tol,
        "ultimate_band": b["value"], "band_previous_window": b["previous"], "settled": j["settled"],
        "window_s": b["window_s"], "window_from_s": b["from_s"], "window_to_s": b["to_s"],
        "window_source": window_source + (" (shortened: the record is shorter than two windows)"
                                          if b["shortened"] else ""),
        "entry_level": j["entry_level"], "margin": MARGIN,
        "followers_ultimate": [float(x) for x in dist[t > b["from_s"]].max(axis=0)],
    }
    if xi is not None:
        xb = band(t, xi, b["window_s"])["value"]
        out["xi_ultimate_band"] = xb
        if bound and bound.get("bound_xi_norm") is not None:
            out["bound_name"] = bound["name"]
            out["bound_xi_norm"] = bound["bound_xi_norm"]
            out["within_bound"] = bool(xb <= bound["bound_xi_norm"]) if math.isfinite(xb) else False
    return out


def follower_entry(t: np.ndarray, d: np.ndarray, window: float | None, tol: float) -> tuple[float | None, float | None]:
    """``(ultimate band, entry time)`` of one follower's hull distance, by the same rule."""
    if window is None or not t.size:
        return None, None
    j = _judge(t, d, window, tol)
    return j["band"]["value"], j["entry_time_s"]
