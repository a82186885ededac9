"""One self-contained HTML page per run: the analysis tables and the figures (base64 PNG)."""

from __future__ import annotations

import base64
import html
import io
import json
from pathlib import Path
from typing import Any

from matplotlib.figure import Figure

from .containment import Analysis, RunData, analyze, load_run

__all__ = ["render_html", "write_html"]

_CSS = """
body{font-family:system-ui,sans-serif;max-width:1100px;margin:2em auto;color:#222;padding:0 1em}
h1{font-size:1.4em} h2{font-size:1.15em;border-bottom:1px solid #ccc;padding-bottom:.2em;margin-top:1.6em}
table{border-collapse:collapse;margin:.5em 0;font-size:.9em;max-width:100%}
td,th{border:1px solid #ddd;padding:.25em .6em;text-align:left;vertical-align:top;overflow-wrap:anywhere}
th{background:#f4f4f4} td.n{text-align:right;white-space:nowrap;font-variant-numeric:tabular-nums}
.warn{color:#a40;} .bad{color:#b00;font-weight:bold} .ok{color:#070}
.banner{background:#fde8e8;border:2px solid #b00;color:#800;padding:.6em 1em;font-weight:bold}
details{margin:.5em 0} summary{cursor:pointer;color:#555}
img{max-width:100%;border:1px solid #eee;margin:.4em 0} code{background:#f6f6f6;padding:0 .2em}
"""


def _fmt(v: Any, judge: bool = False) -> str:
    """A cell's HTML; booleans are coloured only where they are a verdict (``judge``)."""
    if v is None:
        return "&ndash;"
    if isinstance(v, bool):
        if not judge:
            return "yes" if v else "no"
        return '<span class="ok">yes</span>' if v else '<span class="bad">no</span>'
    if isinstance(v, float):
        return f"{v:.4g}"
    if isinstance(v, (list, dict)):
        return html.escape(json.dumps(v))
    return html.escape(str(v))


def _table(rows: list[dict[str, Any]], cols: list[str] | None = None, judge: tuple[str, ...] = ()) -> str:
    """Text left-aligned, numbers right-aligned; the columns in ``judge`` are coloured verdicts."""
    if not rows:
        return "<p>&ndash;</p>"
    cols = cols or list(dict.fromkeys(k for r in rows for k in r))
    head = "".join(f"<th>{html.escape(c)}</th>" for c in cols)
    body = []
    for r in rows:
        cells = "".join(
            f'<td{_num_class(r.get(c))}>{_fmt(r.get(c), c in judge)}</td>' for c in cols
        )
        body.append(f"<tr>{cells}</tr>")
    return f"<table><tr>{head}</tr>{''.join(body)}</table>"


def _num_class(v: Any) -> str:
    return ' class="n"' if isinstance(v, (int, float)) and not isinstance(v, bool) else ""


def _kv(d: dict[str, Any]) -> str:
    return _table([{"key": k, "value": v} for k, v in d.items() if not isinstance(v, dict)])


def _png(fig: Figure | bytes, dpi: int = 110) -> str:
    if not isinstance(fig, bytes):
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=dpi)
        fig = buf.getvalue()
    return base64.b64encode(fig).decode("ascii")


def render_html(source, analysis: Analysis | None = None, figures: dict[str, Figure | bytes] | None = None) -> str:
    """The report page as a string (``source``: log path, RunLog or RunData; ``figures``:
    matplotlib figures or PNG bytes, default :func:`cosim.analysis.plots.make_figures`)."""
    from .plots import make_figures

    run = source if isinstance(source, RunData) else load_run(source)
    a = analysis or analyze(run)
    figs = figures if figures is not None else make_figures(run, a)
    d = a.to_dict()
    parts = [
        "<!DOCTYPE html><html><head><meta charset='utf-8'>",
        f"<title>cosim run {html.escape(str(d['run'].get('run_id') or Path(a.path).name))}</title>",
        f"<style>{_CSS}</style></head><body>",
        f"<h1>cosim run report: <code>{html.escape(Path(a.path).name)}</code></h1>",
    ]
    if d["run"].get("banner"):  # a failed or interrupted run says so before anything else
        parts.append(f'<p class="banner">{html.escape(d["run"]["banner"])}</p>')
    elif not d["run"]["complete"]:
        parts.append('<p class="bad">The log is incomplete (truncated or damaged); analysed up to its last complete record.</p>')
    if d["warnings"]:
        parts.append("<ul>" + "".join(f'<li class="warn">{html.escape(w)}</li>' for w in d["warnings"]) + "</ul>")
    parts += ["<h2>Run</h2>", _kv(d["run"])]
    if d["containment"]:
        parts += ["<h2>Containment</h2>", _kv(d["containment"])]
        rows = [{"follower": f, **r} for f, r in d["followers"].items()]
        parts.append(_table(rows))
    if d["gains"]:
        parts += ["<h2>Adaptive gains d<sub>i</sub></h2>", _table([{"follower": f, **g} for f, g in d["gains"].items()])]
    own = [b for b in d["bounds"] if b.get("applies")]
    other = [b for b in d["bounds"] if not b.get("applies")]
    if own:
        law = d["run"].get("law") or "this run's"
        parts += [
            f"<h2>Residual-set bound of the {html.escape(law)} law (design) vs observed ||&xi;||</h2>",
            _table(own, ["name", "bound_xi_norm", "observed_post_max", "observed_final", "holds", "ratio",
                         "formula", "judged_by"], judge=("holds",)),
        ]
    if other:
        parts += [
            f"<details><summary>Bounds of the other laws ({len(other)}; they do not apply to this run)</summary>",
            _table(other, ["name", "bound_xi_norm", "formula", "reason"]),
            "</details>",
        ]
    if d["timing"].get("records"):
        tm = dict(d["timing"])
        flat = {k: v for k, v in tm.items() if not isinstance(v, dict)}
        for k in ("compute_s", "lateness_s"):  # present only where the runner measured them
            for s, v in (tm.get(k) or {}).items():
                flat[f"{k}.{s}"] = v
        parts += ["<h2>Timing</h2>", _kv(flat)]
    if d.get("manipulation"):
        parts += ["<h2>Containment per manipulation window</h2>",
                  _table(d["manipulation"], ["index", "description", "t_start_s", "t_end_s", "followers",
                                             "hull_distance_max", "xi_norm_max", "hull_distance_end",
                                             "recovered_after_s", "recovery_until_s"])]
    ev = d["events"]
    parts += ["<h2>Events</h2>", _kv({**ev["counts"], "stop reason": ev["stop_reason"]})]
    if ev["faults"]:
        parts.append(_table(ev["faults"]))
    if d["summary"]:
        parts += ["<h2>Run summary (cosim.summary)</h2>", _kv(d["summary"])]
    parts.append("<h2>Figures</h2>")
    for name, fig in figs.items():
        parts.append(f"<h3>{html.escape(name)}</h3><img alt='{html.escape(name)}' src='data:image/png;base64,{_png(fig)}'>")
    parts.append("</body></html>")
    return "\n".join(parts)


def write_html(source, path: str | Path, analysis: Analysis | None = None,
               figures: dict[str, Figure | bytes] | None = None) -> Path:
    p = Path(path)
    p.parent.mkdir(parents=True, exist_ok=True)
    p.write_text(render_html(source, analysis, figures), encoding="utf-8")
    return p
