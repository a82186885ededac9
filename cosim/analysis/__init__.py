"""Log-only post analysis of cosim runs: containment metrics, DataFrames, plots, HTML report,
log comparison and controller replay. Everything reads only the MCAP log (see ``cosim.log``).

    from cosim.analysis import analyze, format_text
    a = analyze("logs/run.mcap", tol=1e-2)          # Analysis; a.to_dict() is JSON-ready
    print(format_text(a))

    from cosim.analysis import load, compare
    dfs = load("logs/run.mcap")                     # {"x": DataFrame(index t [s], columns "1.x[1]"...), ...}
    r = compare.compare_logs("a.mcap", "b.mcap", atol=1e-9, rtol=1e-6); r.passed
"""

from __future__ import annotations

from typing import TYPE_CHECKING, Any

if TYPE_CHECKING:
    from .containment import Analysis, RunData, analyze, format_text, hull_distance, load_run
    from .frames import export, load

# resolved on first use (PEP 562): `cosim run` writes metrics with cosim.analysis.metrics at the end of a
# run and must not load pandas (cosim.analysis.frames, ~0.5 s of CPU) before the run starts
_EXPORTS = {"Analysis": "containment", "RunData": "containment", "analyze": "containment",
            "format_text": "containment", "hull_distance": "containment", "load_run": "containment",
            "export": "frames", "load": "frames"}


def __getattr__(name: str) -> Any:
    mod = _EXPORTS.get(name)
    if mod is None:
        raise AttributeError(f"module 'cosim.analysis' has no attribute {name!r}")
    import importlib

    return getattr(importlib.import_module(f"{__name__}.{mod}"), name)


__all__ = ["Analysis", "RunData", "analyze", "export", "format_text", "hull_distance", "load", "load_run"]
