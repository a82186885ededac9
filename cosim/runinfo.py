"""What a log records about the run itself, the same for every runner: the ``cosim.run`` metadata
record and the scenario text as stored (passwords redacted). Shared by the in-process runner and the
distributed execution, so that the runtime need not import the in-process runner."""

from __future__ import annotations

from cosim.scenario import Scenario

__all__ = ["redacted_source", "run_meta"]


def redacted_source(s: Scenario) -> str:
    """The scenario text as stored in logs: passwords redacted (issue 9)."""
    from cosim.runtime.integrity import REDACTED, redact_toml

    text = redact_toml(s.source_text)
    pw = s.spec.network.password
    return text.replace(pw, REDACTED) if pw and len(pw) >= 4 else text


def run_meta(s: Scenario, mode: str, run_id: str, every: int) -> dict[str, str]:
    """The ``cosim.run`` metadata record: enough to know what was run and how it was recorded."""
    from importlib.metadata import PackageNotFoundError, version

    def ver(pkg: str) -> str:
        try:
            return version(pkg)
        except PackageNotFoundError:
            return "unknown"

    meta = {
        "run_id": run_id,
        "name": s.name,
        "mode": mode,
        "law": s.spec.law.kind,
        "h_ns": str(s.h_ns),
        "steps": str(s.steps),
        "t_end": repr(s.spec.run.t_end),
        "seed": str(s.spec.run.seed),
        "log_every": str(every),
        "decimation": f"every {every} macro step(s) ({every * s.h_ns * 1e-9:g} s) and the last step",
        "followers": ",".join(s.followers),
        "leaders": ",".join(s.leaders),
        "cosim_version": ver("cosim"),
        "fmpy_version": ver("fmpy"),
        "numpy_version": ver("numpy"),
    }
    if s.multirate:  # only then: the logs of single-rate runs keep their metadata byte for byte
        import json

        meta["agent_periods"] = json.dumps({i: [s.period_of(i), s.phase_of(i)] for i in s.agent_names},
                                           separators=(",", ":"))
    return meta
