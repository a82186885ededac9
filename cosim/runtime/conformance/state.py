"""The state of one check session, declared once: :class:`~.session.Session` sets it, the mixins
:class:`~.messages.MessageChecks` and :class:`~.judges.Judges` read and update it."""

from __future__ import annotations

import subprocess
from collections import deque
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:
    from cosim.runtime import protocol as P
    from cosim.runtime.conformance.delay import DelayMeter
    from cosim.runtime.conformance.inject import Injector
    from cosim.runtime.conformance.matching import SubscriptionProbe
    from cosim.runtime.conformance.options import CheckOptions
    from cosim.runtime.conformance.reference import Reference
    from cosim.runtime.conformance.rules import Report
    from cosim.runtime.integrity import Integrity
    from cosim.runtime.transport import Transport


class SessionState:
    """What the node under test did so far and what the checker sent (attributes, and two facts
    derived from them)."""

    # the run the checker plays
    ref: Reference
    s: Any  # the scenario (cosim.scenario.Scenario)
    role: str
    agent: str
    opts: CheckOptions
    end: str  # "stop" or "vanish"
    report: Report
    label: str  # "[stop session] ": the prefix of every finding
    run_id: str
    keys: P.Keys
    N: int
    h_ns: int
    every: int
    W: int  # window
    A: int  # ack_every
    early: bool  # observer laws: v_i(t_{k+1}) published at the end of step k
    n: int
    p: int
    q: int
    endpoint: str
    secret: bytes | None
    integrity: Integrity | None
    events: deque[tuple[float, str, str | None, Any]]
    t: Transport
    pubs: dict[str, Any]  # the partners' publishers, per key
    nb_in: list[str]
    sub_probe: SubscriptionProbe
    delay: DelayMeter
    inject: Injector
    primary_input: str
    # the node under test
    proc: subprocess.Popen[bytes] | None
    node_key: str
    node_token: str
    tok_seen: dict[str, float]
    tok_gone: dict[str, float]
    ready_info: dict[str, Any] | None
    ready_text: str
    unreadable_ready: bool
    layout: list[tuple[str, int]]
    t_ready: float | None
    t_config: float | None
    t_start: float
    wall_start: float
    t_stop: float | None
    t_vanish: float | None
    t_exit: float | None
    t_msg: float  # arrival time of the message being handled
    last_step: dict[str, int]
    sent_values: dict[str, dict[int, np.ndarray]]
    resent: dict[str, int]
    acked: int
    acks: list[tuple[float, int]]
    heartbeats: dict[str, list[tuple[float, int]]]
    hb_seq: dict[str, int]
    fails: list[tuple[str, int, str]]
    err: dict[str, float]
    # the checker's side
    granted: int
    grants: list[tuple[float, int]]  # (time, step) of every GRANT sent
    y_next: int
    u_seen: int
    v_next: int

    def _layout(self) -> list[tuple[str, int]]:
        """The READY records layout the node must announce (section 3, READY)."""
        from cosim.lockstep.rules import controller_record_layout, plant_record_layout

        if self.role == "plant":
            return plant_record_layout(self.q, self.n)
        return controller_record_layout(self.ref.kind, self.ref.roles[self.agent], self.p, self.n)

    def _need_keys(self) -> list[str]:
        """The DATA keys the node must hear (section 2, information discipline)."""
        k, a = self.keys, self.agent
        return [k.u(a)] if self.role == "plant" else [k.y(a)] + [k.v(j) for j in self.nb_in]


__all__ = ["SessionState"]
