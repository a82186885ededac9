"""Which Dask worker runs which node of a run on a cluster (``cosim run --cluster``, ``[placement]``).

A *target* in ``[placement]`` is a worker's name (``dask worker --name hostB``), a worker's address
(``tcp://10.0.0.2:40123``) or ``resource:NAME`` (the workers that declare the Dask resource NAME,
``dask worker --resources "NAME=1"``; the nodes are spread over them in turn). Defaults: the
controllers are spread over all workers in the order of their names, and each plant goes where its
agent's controller goes (their y/u exchange then stays on one host).

    [placement]
    controllers = { hostB = ["1", "2", "3", "4"], hostC = "*" }   # "*": every agent not placed before
    plants = { hostA = "*" }
"""

from __future__ import annotations

from dataclasses import dataclass

from cosim.errors import CosimError

RESOURCE_PREFIX = "resource:"


class PlacementError(CosimError, ValueError):
    """A ``[placement]`` that the cluster cannot satisfy: names the role, the agent and the target."""


@dataclass(frozen=True)
class WorkerInfo:
    """One Dask worker as the scheduler reports it."""

    address: str  # tcp://HOST:PORT
    name: str
    resources: frozenset[str] = frozenset()

    @property
    def host(self) -> str:
        """The worker's IP address or host name (the host part of its address)."""
        rest = self.address.split("://", 1)[-1]
        return rest.rsplit(":", 1)[0].strip("[]")

    @property
    def label(self) -> str:
        """How messages name the worker: its name, else its address."""
        return self.name or self.address


def workers_from_info(info: dict) -> list[WorkerInfo]:
    """The workers of ``Client.scheduler_info()``, ordered by name (then address)."""
    out = [WorkerInfo(addr, str(w.get("name", addr)), frozenset((w.get("resources") or {}).keys()))
           for addr, w in (info.get("workers") or {}).items()]
    return sorted(out, key=lambda w: (w.name, w.address))


def _matching(target: str, workers: list[WorkerInfo]) -> list[WorkerInfo]:
    if target.startswith(RESOURCE_PREFIX):
        res = target[len(RESOURCE_PREFIX):]
        return [w for w in workers if res in w.resources]
    return [w for w in workers if target in (w.name, w.address)]


def _explicit(role: str, table: dict[str, list[str] | str], agents: list[str], workers: list[WorkerInfo],
              ) -> dict[str, WorkerInfo]:
    """Agent -> worker for the agents ``table`` (target -> agents or ``"*"``) places."""
    placed: dict[str, WorkerInfo] = {}
    names = ", ".join(w.label for w in workers) or "none"
    for target, which in table.items():
        pool = _matching(target, workers)
        if not pool:
            raise PlacementError(f"[placement] {role}: no Dask worker matches {target!r} (workers: {names})")
        chosen = [a for a in agents if a not in placed] if which == "*" else [str(a) for a in which]
        for i, a in enumerate(chosen):
            if a not in agents:
                raise PlacementError(f"[placement] {role}: agent {a!r} (placed on {target!r}) is not an agent "
                                     f"of the scenario")
            if a in placed:
                raise PlacementError(f"[placement] {role}: agent {a!r} is placed twice")
            placed[a] = pool[i % len(pool)]
    return placed


def place_nodes(agents: list[str], workers: list[WorkerInfo], controllers: dict | None = None,
                plants: dict | None = None) -> dict[str, WorkerInfo]:
    """Process name (``"plant 3"``, ``"controller 3"``) -> the worker that runs it.

    ``controllers`` / ``plants``: the ``[placement]`` tables (target -> list of agents or ``"*"``).
    Controllers not placed there are spread over every worker in turn; plants not placed there go
    with their agent's controller."""
    if not workers:
        raise PlacementError("the Dask cluster has no workers")
    ctrl = _explicit("controllers", controllers or {}, agents, workers)
    rest = [a for a in agents if a not in ctrl]
    for i, a in enumerate(rest):
        ctrl[a] = workers[i % len(workers)]
    plant = _explicit("plants", plants or {}, agents, workers)
    out: dict[str, WorkerInfo] = {}
    for a in agents:
        out[f"plant {a}"] = plant.get(a, ctrl[a])
        out[f"controller {a}"] = ctrl[a]
    return out


__all__ = ["RESOURCE_PREFIX", "PlacementError", "WorkerInfo", "place_nodes", "workers_from_info"]
