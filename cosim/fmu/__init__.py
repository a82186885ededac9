"""The project's own FMUs (build), and tools for any FMU: ``info`` (interface) and ``linearize``."""

from cosim.fmu.build import FMUBuildError, build_linear_fmu, build_vendor_fmu, linear_fmu_names

__all__ = ["FMUBuildError", "build_linear_fmu", "build_vendor_fmu", "linear_fmu_names"]
