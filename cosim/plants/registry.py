"""The plant backends by name (the scenario's ``[agents.plant].type``): :data:`BACKENDS`, :func:`backend_of`.

A new backend is a spec class in :mod:`cosim.plants.spec` (one more ``Tag`` in the ``PlantSpec`` union and an
entry of ``PLANT_SPECS``) and a :class:`cosim.plants.backend.Backend` registered here under the same name.
"""

from __future__ import annotations

from cosim.plants.backend import Backend
from cosim.plants.fmu_backend import FMUBackend
from cosim.plants.spec import PLANT_SPECS, PlantSpecBase
from cosim.plants.statespace_backend import StateSpaceBackend

__all__ = ["BACKENDS", "backend", "backend_of", "register_backend"]

BACKENDS: dict[str, Backend] = {}


def register_backend(b: Backend) -> Backend:
    """Add ``b`` under ``b.name``; its spec class must be the union's member of that name."""
    if PLANT_SPECS.get(b.name) is not b.spec_class:
        raise ValueError(f"plant backend {b.name!r}: its spec class {b.spec_class.__name__} is not the "
                         f"PlantSpec union's member for type = {b.name!r}")
    BACKENDS[b.name] = b
    return b


def backend(name: str) -> Backend:
    """The backend of ``type = name``."""
    try:
        return BACKENDS[name]
    except KeyError:
        raise KeyError(f"no plant backend {name!r} (backends: {', '.join(BACKENDS)})") from None


def backend_of(spec: PlantSpecBase) -> Backend:
    """The backend that simulates a plant of this spec."""
    return backend(spec.type)


register_backend(StateSpaceBackend())
register_backend(FMUBackend())
