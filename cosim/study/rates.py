"""Studies over an agent's controller period (issue 27): the advisor's per-agent columns and the period sweep.

A study varies one agent's period with the key ``"agents.<name>.period"`` (``examples/studies/
period_sweep.toml``). For a multi-rate run, :func:`rate_advice_columns` adds to its row the per-agent
verdict of :func:`controllers.advisor_rates.advise_per_agent`: ``step_advice`` (ok | warn | refuse,
each agent at its own sampling step), ``limiting_agent``, ``rho_multirate`` and, per follower f,
``max_period:f`` -- the largest period (base steps) the advisor accepts as faithful for f -- and, for
the followers whose period is not 1 and the limiting one, ``max_stable_period:f`` -- the largest period
of f (the others as in the run) at which the lifted multi-rate network is stable
(:func:`controllers.advisor_rates.largest_stable_period`).
:func:`period_sweep` summarises the table: the ultimate hull band (:mod:`cosim.analysis.ultimate`)
against the period, and :func:`fig_period` draws it with the advisor's limits as vertical lines.
"""
from __future__ import annotations

import math
import re
from dataclasses import dataclass
from typing import Any

import numpy as np
import pandas as pd
from matplotlib.figure import Figure

__all__ = ["PeriodSweep", "fig_period", "period_factor", "period_sweep", "rate_advice_columns"]

_PERIOD_KEY = re.compile(r"^agents\.(.+)\.period$")


def rate_advice_columns(design: Any, scenario: Any) -> dict[str, Any]:
    """The per-agent advisor's columns of a multi-rate run's row; ``{}`` for a single-rate run."""
    from controllers.advisor_rates import advise_per_agent, check_per_agent
    from cosim.build import build_graph

    if not scenario.multirate:
        return {}
    periods = {a: (scenario.period_of(a), scenario.phase_of(a)) for a in scenario.agent_names}
    law = scenario.spec.law
    adv_graph = build_graph(scenario)
    adv = advise_per_agent(design, adv_graph, scenario.spec.run.step, periods, law.kind,
                           kappa=law.kappa, d0=law.d0)
    level, _ = check_per_agent(adv)
    out: dict[str, Any] = {"step_advice": level, "limiting_agent": adv.limiting or "",
                           "rho_multirate": math.nan if adv.rho_multirate is None else adv.rho_multirate}
    for a, r in adv.agents.items():
        if r.role == "follower":
            out[f"max_period:{a}"] = math.nan if r.max_period is None else float(r.max_period)
    if adv.base.law_kind != "discontinuous":
        from controllers.advisor_rates import largest_stable_period

        G = np.asarray(adv.base.details["layer_gain"], dtype=float)
        for a, r in adv.agents.items():  # the slowed followers and the limiting one (a scan each: ~0.4 s)
            if r.role == "follower" and (r.period != 1 or a == adv.limiting):
                q = largest_stable_period(design, adv_graph, G, scenario.spec.run.step, periods, a, law.kind)
                out[f"max_stable_period:{a}"] = math.nan if q is None else float(q)
    return out


def period_factor(factors: list[str]) -> tuple[str, str] | None:
    """``(factor column, agent)`` of the study's period factor ``"agents.<agent>.period"``, if any."""
    for f in factors:
        m = _PERIOD_KEY.match(f)
        if m:
            return f, m.group(1)
    return None


@dataclass
class PeriodSweep:
    """The ultimate band per period of one agent, and the advisor's largest faithful period for it."""

    agent: str
    h_s: float | None
    rows: pd.DataFrame  # index period: runs, band_mean, band_worst, contained, advice
    max_period: float | None
    max_stable_period: float | None = None  # the lifted network's stability limit for the agent

    def to_dict(self) -> dict[str, Any]:
        return {"agent": self.agent, "h_s": self.h_s, "max_period": self.max_period,
                "max_stable_period": self.max_stable_period,
                "rows": [{"period": int(p), **{k: (None if isinstance(v, float) and not math.isfinite(v) else v)
                                                for k, v in r.items()}}
                         for p, r in self.rows.iterrows()]}

    def statement(self) -> str:
        parts = [f"period {int(p)} ({int(p) * self.h_s * 1e3:.4g} ms): band {r['band_mean']:.4g}, "
                 f"contained {r['contained']:.0%}, advice {r['advice']}" if self.h_s else
                 f"period {int(p)}: band {r['band_mean']:.4g}" for p, r in self.rows.iterrows()]
        lim = ("the advisor accepts periods up to "
               f"{self.max_period:g} base steps for agent {self.agent} as faithful" if self.max_period is not None
               else "no advisor limit recorded")
        if self.max_stable_period is not None:
            lim += (f", and predicts chatter (the lifted multi-rate network unstable) above "
                    f"{self.max_stable_period:g}")
        return f"ultimate hull band against the period of agent {self.agent} ({lim}):\n  " + "\n  ".join(parts)


def period_sweep(df: pd.DataFrame, factors: list[str]) -> PeriodSweep | None:
    """The period sweep of a study table (None without a period factor or finished runs)."""
    pf = period_factor(factors)
    if pf is None or df.empty:
        return None
    col, agent = pf
    ok = df[df["status"].isin(["ok", "diverged"])]
    if ok.empty:
        return None
    g = ok.groupby(col)
    rows = pd.DataFrame({
        "runs": g.size(),
        "band_mean": g["ultimate_band"].mean(),
        "band_worst": g["ultimate_band"].max(),
        "contained": g["contained"].apply(lambda s: float(s.fillna(False).astype(bool).mean())),
        "advice": g["step_advice"].agg(lambda s: ",".join(sorted(set(map(str, s))))),
    }).sort_index()
    def med(c: str) -> float | None:
        return float(ok[c].median()) if c in ok and ok[c].notna().any() else None

    return PeriodSweep(agent, med("h_s"), rows, med(f"max_period:{agent}"), med(f"max_stable_period:{agent}"))


def fig_period(ps: PeriodSweep) -> Figure:
    """Ultimate band against the agent's period (log-log), the advisor's largest faithful period dashed."""
    fig = Figure(figsize=(7.0, 4.2), layout="constrained")
    ax = fig.subplots()
    r = ps.rows
    ax.errorbar(r.index, r["band_mean"], yerr=[r["band_mean"] * 0, r["band_worst"] - r["band_mean"]], fmt="o-",
                capsize=3, label="observed ultimate hull band (worst follower)")
    if ps.max_period is not None:
        ax.axvline(ps.max_period, color="k", ls="--",
                   label=f"advisor: largest faithful period {ps.max_period:g}")
    if ps.max_stable_period is not None:
        ax.axvline(ps.max_stable_period, color="#c22", ls=":",
                   label=f"advisor: largest stable period {ps.max_stable_period:g} (lifted network)")
    ax.set_xscale("log")
    if (r["band_mean"] > 0).all():
        ax.set_yscale("log")
    unit = f" (base step {ps.h_s * 1e3:g} ms)" if ps.h_s else ""
    ax.set_xlabel(f"controller period of agent {ps.agent} [base steps]{unit}")
    ax.set_ylabel("ultimate band (max hull distance, last window)")
    ax.set_title(f"ultimate hull band vs the period of agent {ps.agent}", fontsize=10)
    ax.grid(alpha=0.3, which="both")
    ax.legend(fontsize=8)
    return fig
