"""The CONFIG reply (``docs/PROTOCOL.md`` section 3, CONFIG): one builder for the scheduler of a run
(:mod:`cosim.runtime.execution`) and the conformance checker's fake scheduler
(:mod:`cosim.runtime.conformance.session`), so the two cannot drift apart."""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Any

from cosim.lockstep.rules import HEARTBEAT_S  # the heartbeat period of every host process
from cosim.runtime import integrity as I
from cosim.runtime import protocol as P
from cosim.runtime.nodeconfig import node_section
from cosim.runtime.nodes import RunConfig

if TYPE_CHECKING:
    from cosim.runtime.liveness import Timeouts


@dataclass(frozen=True)
class Flow:
    """The flow-control figures of a run, as CONFIG states them (top level and ``node`` section)."""

    steps: int  # N: steps 0..N are executed
    h_ns: int
    every: int
    window: int
    ack_every: int
    early_exchange: bool

    def as_dict(self) -> dict[str, Any]:
        return dict(steps=self.steps, h_ns=self.h_ns, every=self.every, window=self.window,
                    ack_every=self.ack_every, early_exchange=self.early_exchange)


def liveness_section(tmo: Timeouts, lease_ms: int, startup_s: float) -> dict[str, Any]:
    """CONFIG's ``liveness``: the failure detector's figures (``docs/PROTOCOL.md`` section 6)."""
    return {"heartbeat_period_s": HEARTBEAT_S, "heartbeat_timeout_s": tmo.heartbeat, "lease_ms": lease_ms,
            "step_timeout_s": tmo.step, "stall_timeout_s": tmo.stall, "startup_timeout_s": startup_s}


def config_reply(s: Any, *, run_id: str, design: Any, graph: Any, flow: Flow, liveness: dict[str, Any],
                 session: str, publish_state: bool = False) -> bytes:
    """The CONFIG message of run ``run_id`` for scenario ``s``: the validated scenario and its source
    text with passwords redacted, the designed gains, the ``node`` section (:mod:`.nodeconfig`), the
    ``liveness`` figures (:func:`liveness_section`) and the session nonce (hex; "" with integrity off)."""
    from cosim.runinfo import redacted_source

    spec = s.spec.model_dump(mode="json")
    if spec.get("network", {}).get("password") is not None:  # no password in CONFIG
        spec["network"]["password"] = I.REDACTED
    f = flow.as_dict()
    cfg = RunConfig(run_id=run_id, spec=spec, source_text=redacted_source(s),
                    path=str(s.path.resolve()) if s.path is not None else None, design=design.to_dict(),
                    publish_state=publish_state, node=node_section(s, graph, design=design, **f),
                    liveness=liveness, session=session, **f)
    return P.encode_control(P.Kind.CONFIG, 0, cfg.to_json())


__all__ = ["Flow", "config_reply", "liveness_section"]
