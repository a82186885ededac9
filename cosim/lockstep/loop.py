"""The one stepping loop: :func:`run_steps`, the Jacobi lockstep of docs/ARCHITECTURE.md over all agents.

At macro step k, for every agent i (a :class:`Lane`: its participants' calls, hoisted):

1. ``y = outputs()`` (``y_i(t_k)``), then ``v = exchanged(y)`` (``v_i(t_k)``), for all agents first;
2. ``u = command(t_k, y, gather(V))`` with ``V`` the table of exchanged values;
3. at recorded steps (:func:`cosim.lockstep.rules.is_recorded`) the observer sees ``Y``, ``V``, ``U``
   (check for divergence, record);
4. ``set_inputs(u); step(t_k_ns, h_ns); advance(h, y, u)`` (not after the last step).

The in-process runner, replay (over recorded inputs: a :class:`StepInputs` source) and the protocol
checker's reference run call it. Between recorded steps the loop is a tight pass over tuples of bound
methods and Python floats (no numpy, no wrapper without manipulators): it is the in-process speed.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any, Protocol

from cosim.lockstep.participants import ControllerParticipant, PlantParticipant, gather
from cosim.lockstep.rules import next_recorded

__all__ = ["Lane", "LoopState", "StepInputs", "StepObserver", "lane", "run_steps"]


@dataclass(frozen=True)
class Lane:
    """One agent's step calls (without manipulators: the law's and the plant's own bound methods).

    ``ctrl``: the controller participant whose step counter ``k`` the loop sets from a
    :class:`StepInputs` source (replay); unused otherwise (the participant counts its own steps)."""

    index: int  # the agent's row in the Y and V tables
    gather: Callable[[Sequence[Any]], Sequence[Any]]  # V -> the values of its in-neighbours, in law order
    outputs: Callable[[], Any]
    exchanged: Callable[[Any], Any]
    command: Callable[[float, Any, Any], Any]
    set_inputs: Callable[[Any], None]
    step: Callable[[int, int], None]
    advance: Callable[[float, Any, Any], None]
    ctrl: ControllerParticipant | None = None


def lane(index: int, plant: PlantParticipant, ctrl: ControllerParticipant, neighbors: Sequence[int]) -> Lane:
    """The lane of an agent with plant participant ``plant`` and controller participant ``ctrl``, its
    in-neighbours at rows ``neighbors`` of the value table."""
    return Lane(index, gather(list(neighbors)), plant.outputs, ctrl.exchanged, ctrl.command, plant.set_inputs,
                plant.step, ctrl.advance, ctrl)


class LoopState:
    """What the loop leaves behind: ``k`` (the step in progress, or the last step once done) and the
    tables ``Y`` (measurements) and ``V`` (exchanged values) of that step, one row per lane index."""

    def __init__(self, n_agents: int, exchange_dim: int) -> None:
        self.k = 0
        self.Y: list[Any] = [None] * n_agents
        self.V: list[Any] = [(0.0,) * exchange_dim] * n_agents  # v_j(t_k), the only thing neighbours see


class StepObserver(Protocol):
    """Sees every recorded step after the commands are computed (checks, records); watches only."""

    def recorded(self, k: int, t_ns: int, t: float, Y: list[Any], V: list[Any], U: list[Any]) -> None: ...


class StepInputs(Protocol):
    """A source of recorded inputs (replay): the loop runs over its steps instead of ``0..steps``.

    ``t_ns``: the time of each loop step (every loop step is recorded; the ``h`` handed to ``advance``
    is the spacing to the next); ``begin(j)`` makes loop step j's recorded values current (the lanes
    reading them are the source's). The loop sets each lane's controller step counter to
    ``t_ns[j] // h_ns``."""

    t_ns: Sequence[int]

    def begin(self, j: int) -> None: ...


class _Stop(Protocol):
    pending: Any

    def check(self) -> None: ...


def run_steps(lanes: Sequence[Lane], state: LoopState, *, steps: int, h_ns: int, every: int = 1,
              observer: StepObserver | None = None, inputs: StepInputs | None = None, stop: _Stop | None = None,
              progress: Callable[[int], None] | None = None, on_step: Callable[[int], None] | None = None) -> None:
    """Step ``lanes`` through macro steps ``0..steps`` (``steps`` records only, no advance), recording every
    ``every``-th step and the last (the observer's :meth:`~StepObserver.recorded`).

    ``inputs``: run over recorded inputs instead (see :class:`StepInputs`; ``steps`` and ``every`` are then
    the source's). ``stop``: checked between steps (:class:`cosim.runstop.StopBetweenSteps`).
    ``progress(k + 1)`` every 1000 steps; ``on_step(k)`` after each step. ``state.k`` names the step in
    progress when an exception leaves the loop."""
    h = h_ns * 1e-9
    Y, V = state.Y, state.V
    # the lanes' calls hoisted out of the loop (locals, tuples): this loop is the in-process speed
    hot = [(ln.index, ln.gather, ln.outputs, ln.exchanged, ln.command, ln.set_inputs, ln.step, ln.advance)
           for ln in lanes]
    times = None if inputs is None else inputs.t_ns
    counters = [ln.ctrl for ln in lanes if ln.ctrl is not None]
    if times is not None:
        steps, every = len(times) - 1, 1
    rec = 0  # the next recorded step
    k = 0
    try:
        for k in range(steps + 1):
            if stop is not None and stop.pending is not None:
                stop.check()
            if times is None:
                t_ns = k * h_ns
            else:
                t_ns = int(times[k])
                inputs.begin(k)  # type: ignore[union-attr]  # times is inputs.t_ns
                for c in counters:
                    c.k = t_ns // h_ns
            t = t_ns * 1e-9
            for i, _, output_values, exchanged, _, _, _, _ in hot:
                y = output_values()
                Y[i] = y
                V[i] = exchanged(y)
            if k == rec:  # recorded (with a log) and checked for divergence
                rec = next_recorded(k, every, steps)
                U = [command(t, Y[i], pick(V)) for i, pick, _, _, command, _, _, _ in hot]
                if observer is not None:
                    observer.recorded(k, t_ns, t, Y, V, U)
                if k == steps:
                    break
                if times is not None:
                    h = (int(times[k + 1]) - t_ns) * 1e-9
                for (i, _, _, _, _, set_inputs, step, advance), u in zip(hot, U, strict=True):
                    set_inputs(u)
                    step(t_ns, h_ns)
                    advance(h, Y[i], u)
            else:
                for i, pick, _, _, command, set_inputs, step, advance in hot:
                    y = Y[i]
                    u = command(t, y, pick(V))
                    set_inputs(u)
                    step(t_ns, h_ns)
                    advance(h, y, u)
            if progress is not None and k % 1000 == 999:  # step k done: the plants are at t_{k+1}
                progress(k + 1)
            if on_step is not None:
                on_step(k)
    finally:
        state.k = k  # the step in progress when an exception left the loop (no store per step: speed)
