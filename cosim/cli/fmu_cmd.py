"""``cosim fmu ...``: build the project's FMUs, show any FMU's interface, linearise an FMU.

    cosim fmu build --n 2 --p 1 --q 1 --fmi 2 [-o fmus/build/linear.fmu] [--force] [--arrays]
    cosim fmu build-vendor [--script fmus/vendor/vendor_plant.py] [-o ...]
    cosim fmu info FILE [--all] [--json]
    cosim fmu linearize FILE [--at NAME=VALUE ...] [--state NAME[:START] ...] [--input NAME ...]
                        [--output NAME ...] [--param NAME=VALUE ...] [--structural NAME=INT ...]
                        [--event-limit N] [--proceed-after-event-limit] [--interface auto|cs|me]
                        [--method auto|directional|fd] [--json]
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import NoReturn

import typer

fmu_app = typer.Typer(help="Build the project's FMUs, inspect and linearise FMUs.", no_args_is_help=True,
                      add_completion=False)


def _fail(message: str, code: int = 2) -> NoReturn:
    typer.echo(f"cosim: error: {message}", err=True)
    raise typer.Exit(code)


def _parse_assignments(items: list[str] | None, what: str) -> dict[str, object]:
    out: dict[str, object] = {}
    for item in items or []:
        name, sep, value = item.rpartition("=")
        if not sep or not name:
            _fail(f"{what} {item!r}: expected NAME=VALUE (e.g. x1=0.5, or x=[0.1,0.2] for an FMI 3 array)")
        try:
            out[name] = json.loads(value)
        except json.JSONDecodeError:
            _fail(f"{what} {item!r}: the value {value!r} is not a number or a [list]")
    return out


@fmu_app.command("build")
def build_cmd(
    n: int = typer.Option(..., "--n", help="number of states"),
    p: int = typer.Option(..., "--p", help="number of inputs"),
    q: int = typer.Option(..., "--q", help="number of outputs"),
    fmi: int = typer.Option(2, "--fmi", help="FMI version: 2 or 3"),
    out: Path | None = typer.Option(None, "--out", "-o", help="output .fmu (default: the cache, fmus/build/)"),
    force: bool = typer.Option(False, "--force", help="rebuild even if a matching FMU exists"),
    arrays: bool = typer.Option(False, "--arrays", help="FMI 3: arrays sized by the structural parameters n, m, r "
                                "(set in Configuration Mode; --n/--p/--q are their start values)"),
) -> None:
    """Build (cached) the linear state-space FMU x' = A x + B u, y = C x + D u for (n, p, q)."""
    from cosim.fmu.build import FMUBuildError, build_linear_fmu

    if fmi not in (2, 3):
        _fail(f"--fmi must be 2 or 3, got {fmi}")
    try:
        path = build_linear_fmu(n, p, q, fmi, out, force=force, arrays=arrays)  # type: ignore[arg-type]
    except (FMUBuildError, ValueError) as e:
        _fail(str(e))
    typer.echo(str(path))


@fmu_app.command("build-vendor")
def build_vendor_cmd(
    script: Path | None = typer.Option(None, "--script", help="pythonfmu model script "
                                          "(default fmus/vendor/vendor_plant.py)"),
    out: Path | None = typer.Option(None, "--out", "-o", help="output .fmu (default: the cache)"),
    force: bool = typer.Option(False, "--force", help="rebuild even if cached"),
) -> None:
    """Build (cached) a third-party Co-Simulation FMU from a pythonfmu script."""
    from cosim.fmu.build import FMUBuildError, build_vendor_fmu

    try:
        path = build_vendor_fmu(script, out, force=force)
    except FMUBuildError as e:
        _fail(str(e))
    typer.echo(str(path))


@fmu_app.command("info")
def info_cmd(
    file: Path = typer.Argument(..., help="the .fmu file"),
    all_variables: bool = typer.Option(False, "--all", help="also list locals and other variables"),
    as_json: bool = typer.Option(False, "--json", help="print the interface as JSON"),
) -> None:
    """Print an FMU's interface: FMI version, kinds, inputs, outputs, parameters (types, causality,
    variability, start values)."""
    from cosim.fmu.info import FMUReadError, fmu_info, format_info

    try:
        info = fmu_info(file)
    except FMUReadError as e:
        _fail(str(e))
    if as_json:
        typer.echo(json.dumps(info.to_dict(), indent=2))
    else:
        typer.echo(format_info(info, all_variables=all_variables))


@fmu_app.command("linearize")
def linearize_cmd(
    file: Path = typer.Argument(..., help="the .fmu file"),
    at: list[str] | None = typer.Option(None, "--at", help="operating point NAME=VALUE (inputs, states)"),
    state: list[str] | None = typer.Option(None, "--state", help="state variable NAME or NAME:START "
                                              "(Co-Simulation FMUs; ME FMUs use their continuous states)"),
    input_: list[str] | None = typer.Option(None, "--input", help="input variables (default: all)"),
    output: list[str] | None = typer.Option(None, "--output", help="output variables (default: all)"),
    param: list[str] | None = typer.Option(None, "--param", help="parameter NAME=VALUE set before init"),
    structural: list[str] | None = typer.Option(None, "--structural", help="FMI 3 structural parameter "
                                                   "NAME=VALUE, set in Configuration Mode (array sizes follow)"),
    event_limit: int = typer.Option(100, "--event-limit", help="bound of every event iteration (calls)"),
    proceed: bool = typer.Option(False, "--proceed-after-event-limit", help="go on after the bound (FMUs that "
                                 "never clear newDiscreteStatesNeeded) instead of stopping with its error"),
    interface: str = typer.Option("auto", "--interface", help="auto | cs | me"),
    method: str = typer.Option("auto", "--method", help="auto | directional | fd"),
    eps: float = typer.Option(1e-6, "--eps", help="relative finite-difference perturbation"),
    cs_step: float = typer.Option(1e-2, "--cs-step", help="Co-Simulation step of the finite differences [s]"),
    as_json: bool = typer.Option(False, "--json", help="print A, B, C, D and the names as JSON"),
) -> None:
    """A, B, C, D of an FMU at an operating point (directional derivatives where the FMU provides them,
    finite differences otherwise)."""
    import numpy as np

    from cosim.fmu.linearize import linearize_model
    from cosim.plants.base import PlantError

    if interface not in ("auto", "cs", "me"):
        _fail(f"--interface must be auto, cs or me, got {interface!r}")
    if method not in ("auto", "directional", "fd"):
        _fail(f"--method must be auto, directional or fd, got {method!r}")
    if not file.exists():
        _fail(f"FMU file not found: {file}")
    point = _parse_assignments(at, "--at")
    params = _parse_assignments(param, "--param")
    struct = _parse_assignments(structural, "--structural")
    ints = {k: int(v) for k, v in struct.items()
            if isinstance(v, (int, float)) and not isinstance(v, bool) and float(v).is_integer()}
    bad = [k for k in struct if k not in ints]
    if bad:
        _fail(f"--structural takes integers: {', '.join(bad)}")
    try:
        lin = linearize_model(file, point, inputs=input_ or None, outputs=output or None, states=state or None,
                              parameters=params, interface=interface, method=method,  # type: ignore[arg-type]
                              eps=eps, cs_step=cs_step, structural=ints,
                              event_iteration_limit=event_limit, proceed_on_event_limit=proceed)
    except PlantError as e:
        _fail(str(e))
    if as_json:
        typer.echo(json.dumps(lin.to_dict(), indent=2))
        return
    np.set_printoptions(precision=6, suppress=True, linewidth=120)
    typer.echo(f"{file}: {lin.method}")
    typer.echo(f"states  {lin.states}")
    typer.echo(f"inputs  {lin.inputs}")
    typer.echo(f"outputs {lin.outputs}")
    typer.echo("at      " + ", ".join(f"{k}={v:g}" for k, v in lin.at.items()))
    for name in ("A", "B", "C", "D"):
        typer.echo(f"{name} =\n{getattr(lin, name)}")
    if lin.dx0 is not None and lin.y0 is not None:
        typer.echo(f"at the operating point's state with u = 0: x' = {lin.dx0}, y = {lin.y0}")


def register(app: typer.Typer) -> None:
    """Add the ``fmu`` command group to the ``cosim`` app."""
    app.add_typer(fmu_app, name="fmu")
