"""Multi-rate agents: each controller at its own period, a whole number of macro steps (docs/SCENARIO.md,
Multi-rate agents; docs/ARCHITECTURE.md, Jacobi lockstep).

An agent's ``[[agents]] period = n`` (default 1) and ``phase = m`` (default 0, ``0 <= m < n``) make its
controller act at the base steps k with ``controller_acts(k, n, m)`` (:mod:`cosim.lockstep.rules`): k >= m
and (k - m) % n == 0. Its plant still steps at every base step h. Between its steps the controller holds:

* its command ``u_i`` (zero before its first step): the plant's input is a zero-order hold over n h;
* its exchanged value ``v_i`` (before its first step: its initial value, ``v_i(0)`` of an observer law, the
  measurement ``y_i(0)`` of a state-feedback law): a receiver reads the last value its sender sent;
* its internal states (observer ``v_i``, adaptive gain ``d_i``), advanced at its step k exactly over its own
  period n h with ``y_i(t_k)`` and ``u_i(t_k)`` held (the law's ZOH maps for n h, :func:`cosim.build.zoh_maps`);
  the logged internals are those of its last step (held, like ``u`` and ``v``).

The rule is applied in one place, :class:`HeldController`, a wrapper of the controller participant that
:func:`cosim.lockstep.participants.make_controllers` puts around the controller of every agent whose
period is not 1. Every runner -- the in-process loop, the distributed nodes, replay, the protocol checker's
reference -- steps the participants, so a multi-rate run gives the same log in each; an agent with period
1 gets no wrapper (the single-rate fast path, today's logs bit for bit). The nodes still exchange values
at every base step (a held value is sent again), so the wire protocol is unchanged.

Manipulators (docs/MANIPULATORS.md, Multi-rate agents) count base steps: the wrapper sits outside the
manipulated participant, hands it the base step, and at the steps it skips calls its ``idle`` (the wires and
the fault of that step), so a wire sees every value as sent, held ones included, and the law reads its
manipulated inputs at its own steps.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from typing import TYPE_CHECKING, Any

from cosim.lockstep.rules import controller_acts
from cosim.manipulators.base import window_ns

if TYPE_CHECKING:
    from cosim.manipulators.spec import ManipulatorSpec
    from cosim.scenario import Scenario, ScenarioModel

__all__ = ["HeldController", "Window", "acting_steps", "agent_h", "agent_rates", "is_multirate", "rate_at",
           "rate_problems", "rate_windows", "step_windows", "window_periods", "wrap_controllers"]

NS_PER_S = 1_000_000_000


def agent_rates(spec: ScenarioModel) -> dict[str, tuple[int, int]]:
    """``{name: (period, phase)}`` of every agent of ``spec``."""
    return {a.name: (a.period, a.phase) for a in spec.agents}


def is_multirate(spec: ScenarioModel) -> bool:
    """Whether some agent's controller does not act at every base step."""
    return any(a.period != 1 for a in spec.agents)


def agent_h(s: Scenario, name: str) -> float:
    """Agent ``name``'s controller period in seconds, ``period * h`` (integer nanoseconds first: the same
    float in every runner and in CONFIG; with period 1 exactly the run's ``h_ns * 1e-9``)."""
    return (s.period_of(name) * s.h_ns) * 1e-9


def rate_problems(spec: ScenarioModel) -> list[str]:
    """The checks of ``period`` / ``phase`` across tables (the first round checks each is a whole number,
    period >= 1, phase >= 0): phase below the period, the horizon a whole number of periods, and what does
    not support multi-rate agents (the discontinuous law)."""
    out: list[str] = []
    h_ns = round(spec.run.step * NS_PER_S)
    steps = round(spec.run.t_end * NS_PER_S) // h_ns if h_ns > 0 else 0
    for i, a in enumerate(spec.agents):
        where = f"agents[{i} (name {a.name!r})]"
        if a.phase >= a.period:
            out.append(f"{where}.phase: {a.phase} must be below the period ({a.period}): the controller acts at the "
                       f"steps k >= phase with (k - phase) % period == 0")
        if steps and steps % a.period:
            k = steps // a.period
            near = [f"{v * a.period * h_ns / NS_PER_S:.9g}" for v in (k, k + 1) if v > 0]
            out.append(f"{where}.period: run.t_end = {spec.run.t_end:.9g} s is {steps} macro steps, not a whole number "
                       f"of this agent's periods of {a.period} steps; use t_end = {' or '.join(near)}")
        if a.period != 1 and a.role == "follower" and spec.law.kind == "discontinuous":
            out.append(f"{where}.period: the discontinuous law (sscdis) cannot run at a period of {a.period} steps: "
                       "its g_hat has infinite gain at w = 0, so no hold time is faithful (it chatters at any macro "
                       "step and the chattering grows with the hold); use period = 1 or a continuous law")
    return out + _window_problems(spec, h_ns, steps)


def rate_windows(spec: ScenarioModel) -> dict[str, list[tuple[int, int | None, int, int]]]:
    """Each agent's ``rate`` manipulator windows (:mod:`cosim.manipulators.rate`), ``(k0, k1, period, phase)``
    in base steps: the steps ``k0 <= k < k1`` (``k1`` None: to the end) with the first base step at or after
    the window's times, as every manipulator's window (:class:`cosim.manipulators.Manipulation`)."""
    return step_windows(spec.manipulators, round(spec.run.step * NS_PER_S))


Window = tuple[int, int | None, int, int]  # (k0, k1, period, phase): a rate window in base steps


def window_periods(s: Scenario, name: str) -> list[int]:
    """The periods (in base steps, ascending, each once) other than agent ``name``'s own that its ``rate``
    windows set: the periods beyond its own its law steps over, whose maps the scheduler computes
    (:func:`cosim.build.zoh_maps`) and ships (CONFIG ``node.agents[i].rate_maps``). Empty without a window."""
    own = s.period_of(name)
    return sorted({q for _k0, _k1, q, _m in rate_windows(s.spec).get(name, ()) if q != own})


def step_windows(manipulators: Iterable[ManipulatorSpec], h_ns: int) -> dict[str, list[Window]]:
    """:func:`rate_windows` of a list of manipulator tables and a base step ``h_ns`` (a log's scenario: the
    analysis, :mod:`cosim.analysis.rates`)."""
    out: dict[str, list[Window]] = {}
    for m in manipulators:
        if m.kind != "rate" or m.period is None or h_ns <= 0:
            continue
        t0, t1 = window_ns(m)
        k0, k1 = -(-t0 // h_ns), (None if t1 is None else -(-t1 // h_ns))
        for a in m.agents or ():
            out.setdefault(a, []).append((k0, k1, int(m.period), int(m.phase or 0)))
    return out


def rate_at(k: int, period: int, phase: int, windows: Sequence[Window] = ()) -> tuple[int, int]:
    """The (period, phase) active at step ``k``: a ``rate`` window's in it, else the agent's ``period``/``phase``."""
    for k0, k1, q, m in windows:
        if k >= k0 and (k1 is None or k < k1):
            return q, m
    return period, phase


def acting_steps(period: int, phase: int, windows: Sequence[Window], steps: int) -> list[int]:
    """The base steps ``k < steps`` at which the controller acts (:func:`controller_acts` at :func:`rate_at`)."""
    return [k for k in range(int(steps)) if controller_acts(k, *rate_at(k, period, phase, windows))]


def _window_problems(spec: ScenarioModel, h_ns: int, steps: int) -> list[str]:
    """A ``rate`` window must start and end on the agent's own step grid and on the grid of the period it sets,
    so that every hold -- the last one before the window, those in it, the first one after it -- is whole;
    and the period must be one the law supports (the checks of a static period)."""
    out: list[str] = []
    agents = {a.name: a for a in spec.agents}
    busy: dict[str, list[tuple[int, tuple[int, int]]]] = {}  # agent -> (manipulator, its window [k0, end))
    for i, m in enumerate(spec.manipulators):
        if m.kind != "rate" or m.period is None or not steps:
            continue
        at, q, ph = f"manipulators[{i}]", int(m.period), int(m.phase or 0)
        if ph >= q:
            out.append(f"{at}.phase: {ph} must be below the period ({q}): over the window the controller acts at "
                       "the steps k >= phase with (k - phase) % period == 0")
            continue
        t0, t1 = window_ns(m)
        k0, k1 = -(-t0 // h_ns), (None if t1 is None else -(-t1 // h_ns))
        end = steps if k1 is None or k1 >= steps else k1
        if k0 >= steps:  # it never acts in this run (a horizon warning says so)
            continue
        for name in m.agents or ():
            a = agents.get(name)
            if a is None:  # named by the manipulator checks
                continue
            out += _grid_problems(at, name, (a.period, a.phase), (q, ph), k0, end, end < steps, h_ns)
            if q != 1 and a.role == "follower" and spec.law.kind == "discontinuous":
                out.append(f"{at}.period: the discontinuous law (sscdis) cannot run agent {name}'s controller at a "
                           f"period of {q} steps: its g_hat has infinite gain at w = 0, so no hold time is faithful; "
                           "use period = 1 or a continuous law")
            for j, (b0, b1) in busy.get(name, []):
                if k0 < b1 and b0 < end:
                    out.append(f"{at}.window: overlaps manipulators[{j}]'s rate window for agent {name}")
            busy.setdefault(name, []).append((i, (k0, end)))
    return out


def _grid_problems(at: str, name: str, own: tuple[int, int], new: tuple[int, int], k0: int, end: int,
                   ends_early: bool, h_ns: int) -> list[str]:
    """The window ``[k0, end)`` on agent ``name``'s own grid ``own`` and on the grid ``new`` it sets."""
    out: list[str] = []
    (P, p), (q, ph) = own, new
    t = lambda k: f"{k * h_ns / NS_PER_S:.9g} s"  # noqa: E731
    if not controller_acts(k0, P, p):
        out.append(f"{at}.window: it starts at step {k0} (t = {t(k0)}), not a step of agent {name}'s controller "
                   f"(period {P}, phase {p}): its hold before the window would be cut short")
    if not controller_acts(k0, q, ph):
        out.append(f"{at}.window: it starts at step {k0} (t = {t(k0)}), not a step of its period {q} with phase "
                   f"{ph}: agent {name}'s controller would not act when the window opens")
    if (end - k0) % q:
        what = f"its end (step {end}, t = {t(end)})" if ends_early else f"the run's end (step {end})"
        out.append(f"{at}.window: from its start to {what} is {end - k0} steps, not a whole number of its "
                   f"periods of {q} steps: agent {name}'s last hold in the window would be cut short")
    elif ends_early and not controller_acts(end, P, p):
        out.append(f"{at}.window: it ends at step {end} (t = {t(end)}), not a step of agent {name}'s controller "
                   f"(period {P}, phase {p}): the controller would not act when the window closes")
    return out


class HeldController:
    """A controller participant acting only at its own steps (``controller_acts(k, period, phase)``) and
    holding its command, exchanged value and logged internals in between (module docstring).

    The same interface as :class:`~cosim.lockstep.participants.ControllerParticipant` (``exchanged``,
    ``command``, ``advance``, ``internals``, ``neighbors``, ``k``, ``law``, ``laws``); ``advance`` ignores the
    ``h`` it is handed and advances the law over its own period ``period * h``. ``windows``: the ``rate``
    manipulators of this agent, ``(k0, k1, period, phase)`` (``k1`` None: to the end), each giving the
    (period, phase) active at its steps ``k0 <= k < k1`` (:mod:`cosim.manipulators.rate`).

    With manipulators the inner participant sees every base step: at a step this controller skips, its
    ``idle(y, V)`` runs the wires and the fault of the step (docs/MANIPULATORS.md, Multi-rate agents)."""

    def __init__(self, inner: Any, period: int, phase: int, h_ns: int, p: int,
                 windows: Sequence[tuple[int, int | None, int, int]] = ()) -> None:
        self.inner = inner
        self.period, self.phase = int(period), int(phase)
        self.h_ns = int(h_ns)
        self.h = (self.period * h_ns) * 1e-9  # agent_h: the key of the law's ZOH maps
        self.windows = [(int(k0), None if k1 is None else int(k1), int(q), int(m)) for k0, k1, q, m in windows]
        self.agent, self.role = inner.agent, inner.role
        self.exchange_dim = inner.exchange_dim
        self.neighbors: tuple[str, ...] = tuple(inner.neighbors)
        self.k = 0  # the step in progress (a replay sets it)
        self._idle = getattr(inner, "idle", None)  # a manipulated participant's skipped step (else None)
        self._v: Any = None  # the held exchanged value (None: not yet sent)
        self._u: Any = (0.0,) * p  # the held command: zero before the first step
        self._held: dict[str, Any] = inner.internals()

    @property
    def law(self) -> Any:
        return self.inner.law

    @property
    def laws(self) -> list[Any]:
        return self.inner.laws

    def rate(self, k: int) -> tuple[int, int]:
        """The (period, phase) active at step ``k``: a ``rate`` manipulator's in its window, else the agent's."""
        return rate_at(k, self.period, self.phase, self.windows)

    def acts(self, k: int) -> bool:
        """Whether this controller acts at step ``k``."""
        if not self.windows:  # the usual case: its own period only
            return controller_acts(k, self.period, self.phase)
        return controller_acts(k, *self.rate(k))

    def _sync(self) -> None:
        self.inner.k = self.k  # the inner participant's wires count base steps, not this controller's steps

    def exchanged(self, y: Any) -> Any:
        if self._v is None or self.acts(self.k):
            self._sync()
            self._v = self.inner.exchanged(y)
        return self._v

    def command(self, t: float, y: Any, V: Sequence[Any]) -> Any:
        self._sync()
        if self.acts(self.k):
            self._u = self.inner.command(t, y, V)
            self._held = self.inner.internals()
        elif self._idle is not None:
            self._idle(y, V)
        return self._u

    def advance(self, h: float, y: Any, u: Any) -> None:
        q, m = self.rate(self.k)
        if controller_acts(self.k, q, m):
            self._sync()
            self.inner.advance(self.h if q == self.period else (q * self.h_ns) * 1e-9, y, u)
        self.k += 1

    def internals(self) -> dict[str, Any]:
        return self._held


def wrap_controllers(s: Scenario, ctrls: Mapping[str, Any]) -> dict[str, Any]:
    """``ctrls`` with every controller whose agent's period is not 1, or that a ``rate`` manipulator re-times,
    wrapped in a :class:`HeldController` (the others as they are: the single-rate path)."""
    windows = rate_windows(s.spec)
    if not windows and not s.multirate:
        return dict(ctrls)
    p = int(s.model_matrices()["B"].shape[1])
    return {i: c if s.period_of(i) == 1 and i not in windows
            else HeldController(c, s.period_of(i), s.phase_of(i), s.h_ns, p, windows.get(i, ()))
            for i, c in ctrls.items()}
