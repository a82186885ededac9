"""Agent plants: one interface (``base.Plant``), several backends (state-space, FMU).

The ``[agents.plant]`` table is ``spec.PlantSpec``, a union on ``type`` with one spec class per backend; each
backend (``backend.Backend``: ``statespace_backend``, ``fmu_backend``) is registered by name in ``registry``.
``make_plant`` (``cosim.plants.factory``) turns a table into a plant; ``FMUPlant`` (``cosim.plants.fmu``,
imported lazily: it loads FMPy) runs any FMI 2.0/3.0 FMU.
"""

from cosim.plants.base import Plant, PlantError
from cosim.plants.statespace import StateSpacePlant, zoh_discretize

__all__ = ["FMUPlant", "Plant", "PlantError", "StateSpacePlant", "check_plant_spec", "make_plant", "nominal_model",
           "zoh_discretize"]


def __getattr__(name: str):
    if name == "FMUPlant":
        from cosim.plants.fmu import FMUPlant

        return FMUPlant
    if name in ("make_plant", "check_plant_spec", "nominal_model"):
        from cosim.plants import factory

        return getattr(factory, name)
    raise AttributeError(f"module 'cosim.plants' has no attribute {name!r}")
