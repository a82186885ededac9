"""run_steps on toy lanes: the step order, the recorded steps, an input source, the step left on a failure."""

from __future__ import annotations

import pytest

from cosim.lockstep import Lane, LoopState, gather, run_steps
from cosim.lockstep.rules import recorded_steps

H_NS = 1_000_000


class Toy:
    """A scalar plant x' = u (x_{k+1} = x_k + h u_k) with u = -(x - mean of the neighbours' values)."""

    def __init__(self, x0: float, calls: list, name: str) -> None:
        self.x, self.calls, self.name, self.u = x0, calls, name, 0.0
        self.k = 0  # a controller participant's step counter (set by the loop from an input source)

    def outputs(self) -> tuple[float]:
        self.calls.append(("y", self.name))
        return (self.x,)

    def exchanged(self, y):
        return y

    def command(self, t, y, V):
        self.calls.append(("u", self.name))
        return (-(y[0] - sum(v[0] for v in V) / len(V)),) if V else (0.0,)

    def set_inputs(self, u) -> None:
        self.u = u[0]

    def step(self, t_ns: int, h_ns: int) -> None:
        self.calls.append(("step", self.name, t_ns))
        self.x += h_ns * 1e-9 * self.u

    def advance(self, h, y, u) -> None:
        self.calls.append(("advance", self.name, h))


def _lanes(toys, nbrs):
    return [Lane(i, gather(nb), t.outputs, t.exchanged, t.command, t.set_inputs, t.step, t.advance, t)
            for i, (t, nb) in enumerate(zip(toys, nbrs, strict=True))]


class Seen:
    def __init__(self) -> None:
        self.steps: list[int] = []
        self.U: list[list] = []

    def recorded(self, k, t_ns, t, Y, V, U) -> None:
        assert t_ns == k * H_NS and t == t_ns * 1e-9
        self.steps.append(k)
        self.U.append(list(U))


@pytest.mark.parametrize("every, steps", [(1, 5), (3, 10), (4, 4), (7, 30)])
def test_jacobi_order_and_recorded_steps(every, steps):
    calls: list = []
    toys = [Toy(1.0, calls, "a"), Toy(-1.0, calls, "b")]
    seen = Seen()
    state = LoopState(2, 1)
    run_steps(_lanes(toys, [[1], [0]]), state, steps=steps, h_ns=H_NS, every=every, observer=seen)
    assert seen.steps == recorded_steps(every, steps) and state.k == steps
    # every step: both outputs, then both commands (Jacobi: from the values of step k), then both steps
    first = calls[:6]
    assert [c[0] for c in first] == ["y", "y", "u", "u", "step", "advance"]
    assert sum(1 for c in calls if c[0] == "step") == 2 * steps  # no step after the last one
    # the toy's closed loop: the difference x_a - x_b shrinks by (1 - 2h) per step
    assert toys[0].x - toys[1].x == pytest.approx(2.0 * (1 - 2e-3) ** steps, rel=1e-12)


def test_the_step_in_progress_is_left_in_the_state():
    calls: list = []
    toys = [Toy(1.0, calls, "a")]

    class Boom(Seen):
        def recorded(self, k, t_ns, t, Y, V, U) -> None:
            if k == 6:
                raise RuntimeError("stop here")

    state = LoopState(1, 1)
    with pytest.raises(RuntimeError):
        run_steps(_lanes(toys, [[]]), state, steps=20, h_ns=H_NS, every=3, observer=Boom())
    assert state.k == 6


def test_an_input_source_sets_times_counters_and_the_spacing():
    calls: list = []
    toy = Toy(0.0, calls, "a")

    class Source:
        t_ns = [0, 3 * H_NS, 4 * H_NS, 9 * H_NS]

        def __init__(self) -> None:
            self.begun: list[int] = []

        def begin(self, j: int) -> None:
            self.begun.append(j)
            assert toy.k != self.t_ns[j] // H_NS or j == 0  # the counter is set after begin

    src = Source()
    seen_k: list[int] = []

    class Obs:
        def recorded(self, k, t_ns, t, Y, V, U) -> None:
            seen_k.append((k, t_ns, toy.k))

    run_steps(_lanes([toy], [[]]), LoopState(1, 1), steps=99, h_ns=H_NS, every=50, observer=Obs(), inputs=src)
    assert src.begun == [0, 1, 2, 3]  # every recorded step, whatever steps and every said
    assert seen_k == [(0, 0, 0), (1, 3 * H_NS, 3), (2, 4 * H_NS, 4), (3, 9 * H_NS, 9)]
    hs = [c[2] for c in calls if c[0] == "advance"]
    assert hs == [3e-3, 1e-3, 5e-3]  # advance over the recorded spacing; none after the last
