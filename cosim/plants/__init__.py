"""Agent plants: one interface (``base.Plant``), several backends (state-space, FMU)."""

from cosim.plants.base import Plant, PlantError
from cosim.plants.statespace import StateSpacePlant, zoh_discretize

__all__ = ["Plant", "PlantError", "StateSpacePlant", "zoh_discretize"]
