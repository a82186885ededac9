"""Log-only post analysis of cosim runs: containment metrics, DataFrames, plots, HTML report,
log comparison and controller replay. Everything reads only the MCAP log (see ``cosim.log``).

    from cosim.analysis import analyze, format_text
    a = analyze("logs/run.mcap", tol=1e-2)          # Analysis; a.to_dict() is JSON-ready
    print(format_text(a))

    from cosim.analysis import load, compare
    dfs = load("logs/run.mcap")                     # {"x": DataFrame(index t [s], columns "1.x[0]"...), ...}
    r = compare.compare_logs("a.mcap", "b.mcap", atol=1e-9, rtol=1e-6); r.passed
"""

from .containment import Analysis, RunData, analyze, format_text, hull_distance, load_run
from .frames import export, load

__all__ = ["Analysis", "RunData", "analyze", "export", "format_text", "hull_distance", "load", "load_run"]
