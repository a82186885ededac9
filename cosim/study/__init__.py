"""Studies: sweeps and Monte Carlo over scenarios, run on Dask, tabulated in Parquet.

    from cosim.study import run_study, load_study
    table = run_study("examples/studies/kappa_sweep.toml", out="logs/studies/kappa")  # pandas DataFrame
    # one row per run: its factors, status/error, the containment metrics of `cosim analyze`, wall time

A study file names a base scenario and its factors (``[grid]``, ``[random]``, ``[initial_states]``,
``[graphs]``); see ``docs/STUDIES.md``. Modules: ``spec`` (the file), ``expand`` (runs),
``execute`` (one run -> one row), ``table`` (Parquet folder), ``runner`` (Dask), ``report``.
"""

from .expand import PlannedRun, expand_runs
from .runner import dask_client, run_sequential, run_study
from .spec import Study, StudyError, load_study, parse_study
from .table import read_table, scenario_text

__all__ = ["PlannedRun", "Study", "StudyError", "dask_client", "expand_runs", "load_study", "parse_study",
           "read_table", "run_sequential", "run_study", "scenario_text"]
