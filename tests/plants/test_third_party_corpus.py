"""A corpus of third-party FMUs, each with its expected outcome through `cosim run`'s checks (the nominal
check, then the plant's build with its x0 read-back, then an in-process run compared with the state-space
run of the same scenario). Nothing third-party is in the repository: the FMUs are exported here by
registry packages (pythonfmu, pythonfmu3, their own command lines or cosim's builder) or taken from where
a registry package installed them (crane-fmu, a test dependency: its PythonFMU 0.6.9 exports, found
through the package's installed files). Every entry is agent 3 of examples/paper_static.toml, whose
nominal model is x' = [[0, 1], [-1, 1]] x + [0, 1]' u, y = x, x0 = [1.345416, 1.374016].

| entry                        | FMU (exporter, FMI, interface), mapping        | expected                           |
|------------------------------|------------------------------------------------|------------------------------------|
| pythonfmu-second-order       | SecondOrderPlant (pythonfmu, 2, CS), x1_0/x2_0 | runs, = state-space run to 1e-11   |
| ...-second-order-no-states   | the same without states                        | refused: y(0) != C x0, names the   |
|                              |                                                | mapping to add                     |
| pythonfmu-negated-basis      | NegatedPlant (pythonfmu, 2, CS): states z = -x,| runs, = state-space run to 1e-11;  |
|                              | y = -z; no states mapped, z1_0/z2_0 = -x0      | the check warns it cannot decide   |
| pythonfmu-other-plant        | OtherPlant (pythonfmu, 2, CS),                 | refused: Markov parameters, poles  |
|                              | A = [[0, 1], [-4, -2]]                         |                                    |
| pythonfmu3-second-order      | SecondOrderPlant3 (pythonfmu3, 3, CS)          | runs, = state-space run to 1e-11   |
| pythonfmu3-input-bias        | the same, x' = A x + B (u + 2)                 | refused: derivative at x0 (2)      |
| pythonfmu3-own-x0-not-set    | the same without x1_0/x2_0, apply_x0 = false   | refused: state after init. != x0   |
| crane-harmonic-oscillator    | HarmonicOscillator6D (crane-fmu: PythonFMU     | runs, = state-space run to 1e-11   |
|                              | 0.6.9, 2, CS), k = 1, c = -1, m = 1, isolate   | (measured 1.8e-13)                 |
| ...-cosim-run                | the same without isolate, by `cosim run` (a    | runs, = state-space run to 1e-11   |
|                              | process of its own: no other pythonfmu loaded) |                                    |
| ...-own-damping              | the same with its own c = 0.1                  | refused: Markov parameters, poles  |
| ...-in-process               | the same in process beside pythonfmu 0.7       | refused: two pythonfmu versions    |

Elsewhere with real FMUs: an ME FMU in a negated or permuted basis passes (tests/plants/test_nominal_check.py);
an FMU that never clears newDiscreteStatesNeeded gets the named error (tests/fmu/test_fmu_events.py).

Not in the corpus: qfmu pins numpy 1.24.4 and scipy 1.10.1, which cannot be installed next to the
project's numpy 2; gemseo-fmu (its OpenModelica Mass_Damper) pins fmpy <= 0.3.19 against the project's
fmpy >= 0.3.20 (pip: ResolutionImpossible)."""

from __future__ import annotations

import re
import subprocess
import sys
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import pytest

from cosim.build import NominalModelError, build_plants, check_nominal_models
from cosim.errors import CosimError
from cosim.fmu.build import build_vendor_fmu
from cosim.inprocess import run_inprocess
from cosim.plants import PlantError

sys.path.insert(0, str(Path(__file__).resolve().parent))
from test_nominal_check import X0_3, max_log_difference, scenario  # noqa: E402

pytest.importorskip("pythonfmu")
HERE = Path(__file__).resolve().parent
OWN_X0 = f"parameters = {{ x1_0 = {X0_3[0]}, x2_0 = {X0_3[1]} }}\n"
SO_MAPPING = 'inputs = ["u"]\noutputs = ["x1", "x2"]\nstates = ["x1", "x2"]\napply_x0 = false\n'
HO_MAPPING = 'inputs = ["f[0]"]\noutputs = ["x[0]", "v[0]"]\nstates = ["x[0]", "v[0]"]\n'


def pythonfmu_export(script: str, bias: float | None = None) -> Callable[[Path], Path]:
    def make(tmp_path: Path) -> Path:
        text = (HERE / "pyfmus" / script).read_text()
        if bias is not None:
            text = text.replace("BIAS = 0.0", f"BIAS = {bias}")
        src = tmp_path / script
        src.write_text(text)
        return build_vendor_fmu(src, tmp_path / (Path(script).stem + ".fmu"))
    return make


def pythonfmu3_export(bias: float = 0.0) -> Callable[[Path], Path]:
    """SecondOrderPlant3 exported by pythonfmu3's own command line, as a user would."""
    def make(tmp_path: Path) -> Path:
        pytest.importorskip("pythonfmu3")
        text = (HERE / "pyfmus3" / "second_order3.py").read_text().replace("BIAS = 0.0", f"BIAS = {bias}")
        script = tmp_path / "second_order3.py"
        script.write_text(text)
        subprocess.run([sys.executable, "-m", "pythonfmu3", "build", "-f", str(script), "-d", str(tmp_path)],
                       check=True, capture_output=True, timeout=300)
        return tmp_path / "SecondOrderPlant3.fmu"
    return make


def crane_fmu(name: str, *, load_pythonfmu: bool = False) -> Callable[[Path], Path]:
    """An FMU the crane-fmu package installed (from its wheel's file list, not copied anywhere)."""
    def make(tmp_path: Path) -> Path:  # noqa: ARG001 - same signature as the exporters
        import importlib.metadata as md

        try:
            dist = md.distribution("crane-fmu")
        except md.PackageNotFoundError:
            pytest.skip("crane-fmu is not installed (pip install -e '.[test]')")
        files = [f for f in dist.files or [] if f.name == f"{name}.fmu"]
        assert files, f"crane-fmu {dist.version} ships no {name}.fmu"
        if load_pythonfmu:  # the installed pythonfmu (>= 0.7, component-model's pin) is in this process
            import pythonfmu  # noqa: F401
        return Path(str(dist.locate_file(files[0])))
    return make


def pythonfmu_version() -> str:
    import pythonfmu

    return re.escape(pythonfmu.__version__)


@dataclass(frozen=True)
class Entry:
    id: str
    fmu: Callable[[Path], Path]
    mapping: str
    tolerance: float | None = None  # runs and matches the state-space run to this
    refused: type[CosimError] | None = None  # or is refused with this error ...
    cause: str | Callable[[], str] = ""  # ... whose message matches this (regex)
    undecided: str = ""  # the check's one warning when it cannot decide (regex); "" : it decides, silently
    cli: bool = False  # run by `python -m cosim run` in a process of its own (else run_inprocess here)


CORPUS = [
    Entry("pythonfmu-second-order", pythonfmu_export("second_order.py"), SO_MAPPING + OWN_X0, tolerance=1e-11),
    Entry("pythonfmu-second-order-no-states", pythonfmu_export("second_order.py"),
          'inputs = ["u"]\noutputs = ["x1", "x2"]\n', refused=PlantError,
          cause=r"no states are mapped and after initialisation the FMU's output \['x1', 'x2'\] = \[0.0, 0.0\] but "
                r"y\(0\) = C x0 = \[1.345416, 1.374016\].*Add the mapping: states = \['x1', 'x2'\]"),
    Entry("pythonfmu-negated-basis", pythonfmu_export("negated_plant.py"),
          f'inputs = ["u"]\noutputs = ["y1", "y2"]\napply_x0 = false\n'
          f"parameters = {{ z1_0 = {-X0_3[0]}, z2_0 = {-X0_3[1]} }}\n", tolerance=1e-11,
          undecided=r"agent '3': plant.nominal_check: a Co-Simulation FMU without states = \[...\] cannot be "
                    r"linearised; the nominal model is not checked"),
    Entry("pythonfmu-other-plant", pythonfmu_export("other_plant.py"),
          'inputs = ["u"]\noutputs = ["x1", "x2"]\nstates = ["x1", "x2"]\n', refused=NominalModelError,
          cause=r"differs from the nominal model the design uses .*all criteria: Markov parameters [1-9][0-9.]*, "
                r"poles [1-9][0-9.]*,.*eig\(A\) = \[-1-1.732j, -1\+1.732j\]"),
    Entry("pythonfmu3-second-order", pythonfmu3_export(), SO_MAPPING + OWN_X0, tolerance=1e-11),
    Entry("pythonfmu3-input-bias", pythonfmu3_export(bias=2.0), SO_MAPPING + OWN_X0, refused=NominalModelError,
          cause=r"\(derivative at x0: relative difference 2 > "),
    Entry("pythonfmu3-own-x0-not-set", pythonfmu3_export(), SO_MAPPING, refused=PlantError,
          cause=r"after initialisation the FMU's state \['x1', 'x2'\] = \[0.0, 0.0\] but x0 = \[1.345416, 1.374016\]"
                r".*x1_0 = 1.345416, x2_0 = 1.374016"),
    Entry("crane-harmonic-oscillator", crane_fmu("HarmonicOscillator6D"),
          HO_MAPPING + 'parameters = { "k[0]" = 1.0, "c[0]" = -1.0, "m[0]" = 1.0 }\nisolate = true\n',
          tolerance=1e-11),
    Entry("crane-harmonic-oscillator-cosim-run", crane_fmu("HarmonicOscillator6D"),
          HO_MAPPING + 'parameters = { "k[0]" = 1.0, "c[0]" = -1.0, "m[0]" = 1.0 }\n', tolerance=1e-11, cli=True),
    Entry("crane-harmonic-oscillator-own-damping", crane_fmu("HarmonicOscillator6D"),
          HO_MAPPING + "isolate = true\n", refused=NominalModelError,
          cause=r"all criteria: Markov parameters [0-9.e-]+, poles [0-9.e-]+.*eig\(A\) = \[-0.05-0.9987j, "
                r"-0.05\+0.9987j\]"),
    Entry("crane-harmonic-oscillator-in-process", crane_fmu("HarmonicOscillator6D", load_pythonfmu=True),
          HO_MAPPING + 'parameters = { "k[0]" = 1.0, "c[0]" = -1.0, "m[0]" = 1.0 }\n', refused=PlantError,
          cause=lambda: (r"agent '3': the FMU HarmonicOscillator6D.fmu was exported by pythonfmu 0.6.9, but pythonfmu "
                         rf"{pythonfmu_version()} is already loaded by .*plant.isolate = true")),
]


@pytest.fixture(scope="module")
def statespace_log(tmp_path_factory) -> Path:
    """The state-space run every entry that runs is compared with (agent 3's plant = the nominal model)."""
    d = tmp_path_factory.mktemp("statespace")
    out = d / "ss.mcap"
    run_inprocess(scenario(d, "3", None, t_end=1.0, name="ss.toml"), out=out, progress=False)
    return out


@pytest.mark.timeout(900)
@pytest.mark.parametrize("entry", CORPUS, ids=[e.id for e in CORPUS])
def test_corpus_entry_has_its_expected_outcome(entry: Entry, tmp_path, request):
    fmu = entry.fmu(tmp_path)
    s = scenario(tmp_path, "3", f'type = "fmu"\npath = "{fmu}"\n' + entry.mapping, t_end=1.0)
    if entry.cli:  # the user's path: the nominal check (on) and the run in the cosim command's own process
        p = subprocess.run([sys.executable, "-m", "cosim", "run", str(tmp_path / "s.toml"), "--out",
                            str(tmp_path / "fmu.mcap"), "--no-progress"], cwd=tmp_path, capture_output=True,
                           text=True, timeout=900, stdin=subprocess.DEVNULL, check=False)
        assert p.returncode == 0 and "nominal" not in p.stderr, p.stderr[-3000:]
        err = max_log_difference(tmp_path / "fmu.mcap", request.getfixturevalue("statespace_log"), s.agent_names)
        assert err <= entry.tolerance, err
        return
    if entry.refused is not None:
        cause = entry.cause() if callable(entry.cause) else entry.cause
        with pytest.raises(entry.refused) as e:
            check_nominal_models(s)
            for p in build_plants(s).values():  # pragma: no cover - reached only when nothing refuses
                p.close()
        assert re.search(cause, str(e.value), re.S), str(e.value)
        return
    said = check_nominal_models(s)
    if entry.undecided:  # says so, and the run goes on
        assert len(said) == 1 and re.search(entry.undecided, said[0]), said
    else:
        assert said == []  # the check decided, and the FMU is the nominal plant
    r = run_inprocess(s, out=tmp_path / "fmu.mcap", progress=False)
    assert r.steps == s.steps and len(r.warnings) == len(said), r.warnings
    err = max_log_difference(tmp_path / "fmu.mcap", request.getfixturevalue("statespace_log"), s.agent_names)
    assert err <= entry.tolerance, err
