"""Protocol conformance checker: plays the rest of a run against one node under test.

``cosim protocol check ROLE --agent I SCENARIO`` opens a hub session (the scheduler's place), serves the
run's CONFIG, declares the liveliness tokens of the node's partners and takes their part on the data
keys, so that one plant or controller node -- written in any language, started by the user or by the
checker (``--node-cmd``) -- runs exactly as in a real run. The partners' values come from a reference
computation with the project's own plant and law objects in the in-process order
(``docs/ARCHITECTURE.md``, Jacobi lockstep), so every value the node sends is compared with the value
it must have. Partners are open loop: a plant under test receives the reference ``u_i(t_k)``, a
controller under test the reference ``y_i(t_k)`` and ``v_j(t_k)``.

Every message goes through :mod:`cosim.runtime.protocol` (decoding, so the checker judges the same
bytes the scheduler would) and :class:`cosim.runtime.transport.Transport` (so the run's integrity
tags are added and checked like in a run). Rules are those of
``docs/PROTOCOL.md``; each finding names its rule (:data:`RULES`).

Modules: :mod:`.rules` (the rules and the report), :mod:`.reference` (the values the node must send),
:mod:`.options`, :mod:`.session` (one run of the node under test: the fake scheduler's conversation),
:mod:`.state` (what a session knows), :mod:`.messages` (each message as it arrives), :mod:`.judges`
(verdicts over a whole session). The CONFIG it serves is the run's (:mod:`cosim.runtime.config_reply`).
"""

from __future__ import annotations

from cosim.runtime.conformance.options import CheckOptions
from cosim.runtime.conformance.reference import Reference
from cosim.runtime.conformance.rules import RULES, Report
from cosim.runtime.conformance.session import Session


def check_node(scenario, role: str, agent: str, opts: CheckOptions) -> Report:
    """Check one node (``role`` plant or controller, agent ``agent``) of ``scenario`` against the protocol:
    one session per entry of ``opts.ends``. Returns the :class:`Report`."""
    if role not in ("plant", "controller"):
        raise ValueError(f"role {role!r}: use 'plant' or 'controller'")
    agent = str(agent)
    if agent not in scenario.agent_names:
        raise ValueError(f"agent {agent!r}: not in the scenario (agents: {', '.join(scenario.agent_names)})")
    for end in opts.ends:
        if end not in ("stop", "vanish"):
            raise ValueError(f"end {end!r}: use 'stop' or 'vanish'")
    ref = Reference(scenario)
    report = Report(role, agent)
    for end in opts.ends:
        Session(ref, scenario, role, agent, opts, end, report).run()
    return report


__all__ = ["RULES", "CheckOptions", "Reference", "Report", "Session", "check_node"]
