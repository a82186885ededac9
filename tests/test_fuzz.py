"""Property-based fuzz of scenario loading (issue 9): a mutated scenario file is either accepted or
refused with named problems (``file: key: reason``) and exit status 2 -- never a traceback.

Mutations are those that found bugs by hand: a non-UTF-8 byte anywhere, ragged matrices, NaN and
infinite numbers, booleans where numbers belong, huge values, deleted or truncated lines. The loader
and the CLI (typer's runner, in this process) are called directly: hundreds of examples in seconds.
"""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, seed, settings
from hypothesis import strategies as st
from typer.testing import CliRunner

from cosim.cli import app
from cosim.scenario import ScenarioError, load_scenario

EXAMPLE = Path(__file__).resolve().parents[1] / "examples" / "paper_observer.toml"
SOURCE = EXAMPLE.read_bytes()
NL = b"\n"
LINES = SOURCE.split(b"\n")
NUMBER = re.compile(rb"-?\d+(\.\d+)?(e-?\d+)?")
REPLACEMENTS = [b"nan", b"inf", b"-inf", b"+nan", b"1e308", b"-1e308", b"true", b"false", b"0", b"-1",
                b'"x"', b"[]", b"[[]]", b"[1.0, 2.0]", b"[[1.0], [1.0, 2.0]]", b"[[1.0, 2.0], [3.0]]",
                b"[[nan, 1.0], [1.0, 1.0]]", b"[true, 1.0]", b"{}", b"\xff", b"\xc3\x28"]

line_index = st.integers(0, len(LINES) - 1)


@st.composite
def mutated(draw) -> bytes:
    lines = list(LINES)
    for _ in range(draw(st.integers(1, 3))):
        i = draw(line_index)
        op = draw(st.sampled_from(["number", "value", "bytes", "delete", "truncate"]))
        line = lines[i]
        if op == "number":
            spans = [m.span() for m in NUMBER.finditer(line)]
            if spans:
                a, b = draw(st.sampled_from(spans))
                line = line[:a] + draw(st.sampled_from(REPLACEMENTS)) + line[b:]
        elif op == "value" and b"=" in line:
            line = line.split(b"=", 1)[0] + b"= " + draw(st.sampled_from(REPLACEMENTS))
        elif op == "bytes":
            pos = draw(st.integers(0, len(line)))
            line = line[:pos] + draw(st.binary(min_size=1, max_size=3)) + line[pos:]
        elif op == "delete":
            line = b""
        else:
            line = line[: draw(st.integers(0, max(0, len(line) - 1)))]
        lines[i] = line
    return b"\n".join(lines)


PROBLEM = re.compile(r"^\S.*: \S.*: .+")  # "<file>: <key or line>: <reason>" (or "<file>: <reason>" for TOML)


def _named(problem: str, path: Path) -> bool:
    return problem.startswith(f"{path}: ") and len(problem) > len(str(path)) + 4


@seed(20260917)
@settings(max_examples=300, deadline=None, derandomize=False,
          suppress_health_check=[HealthCheck.function_scoped_fixture, HealthCheck.too_slow])
@given(text=mutated())
def test_mutated_scenario_loads_or_names_its_problems(tmp_path, text):
    path = tmp_path / "fuzz.toml"
    path.write_bytes(text)
    try:
        load_scenario(path)
    except ScenarioError as exc:
        assert exc.problems, "a ScenarioError without problems"
        for p in exc.problems:
            assert _named(p, path), f"problem does not name the file: {p!r}"
            assert "Traceback" not in p


def test_known_findings_are_named_errors(tmp_path):
    """The five findings of the issue, each an error naming the file and the key."""
    src = SOURCE.decode()
    cases = {
        "utf8": (SOURCE.replace(b"kappa = 0.1", b"kappa = 0.1 # \xff"),
                 f"line {SOURCE[:SOURCE.index(b'kappa = 0.1')].count(NL) + 1}: not UTF-8"),
        "ragged L": (src.replace("L = [[-6.0], [-11.0]]", "L = [[-6.0], [-11.0, 1.0]]").encode(),
                     "design.L: Value error, ragged matrix"),
        "nan x0": (src.replace("x0 = [-1.247052, -1.914195]", "x0 = [nan, -1.914195]").encode(),
                   "agents[0 (name '1')].x0[0]: Input should be a finite number"),
        "huge x0": (src.replace("x0 = [-1.247052, -1.914195]", "x0 = [1e308, -1.914195]").encode(),
                    "agents[0 (name '1')].x0: Value error, entries must be below"),
        "nan c1": (src.replace('c1 = "auto"', "c1 = nan").encode(), "law.c1"),
        "bool every": (re.sub(r"every = 10 ", "every = true", src).encode(),
                       "log.every: Value error, true is a boolean"),
    }
    for name, (text, expect) in cases.items():
        path = tmp_path / f"{name.replace(' ', '_')}.toml"
        path.write_bytes(text)
        with pytest.raises(ScenarioError) as err:
            load_scenario(path)
        assert any(p.startswith(f"{path}: ") and expect in p for p in err.value.problems), (name, err.value.problems)


@seed(7)
@settings(max_examples=25, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
@given(text=mutated())
def test_cli_design_exit_status_on_mutated_scenarios(tmp_path, text):
    """Through the CLI (in this process; accepted files run the LMI design, so fewer examples): exit 0,
    or ``cosim: error:`` and exit 1 or 2."""
    path = tmp_path / "fuzz.toml"
    path.write_bytes(text)
    res = CliRunner().invoke(app, ["design", str(path)])
    assert res.exception is None or isinstance(res.exception, SystemExit), repr(res.exception)
    assert "Traceback" not in res.output
    if res.exit_code != 0:
        assert res.exit_code in (1, 2), (res.exit_code, res.output)
        assert "cosim: error:" in res.output
        assert f"{path}: " in res.output, f"the error does not name the file: {res.output!r}"


NESTED = "[" * 600 + "1.0" + "]" * 600


@pytest.mark.parametrize("name, old, new, expect", [
    ("nested L", "L = [[-6.0], [-11.0]]", f"L = {NESTED}", "line 26: L: arrays nested more than 16 deep"),
    ("nested x0", "x0 = [-1.247052, -1.914195]", f"x0 = {NESTED}", "x0: arrays nested more than 16 deep"),
    ("leader K 1e300", "K = [[0.0, -2.0]]", "K = [[1e300, -2.0]]",
     "agents[6 (name '7')].K: Value error, entries must be below 1e+150"),
    ("leader K 1e20", "K = [[0.0, -2.0]]", "K = [[1e20, -2.0]]",
     "leader 7: the bound gamma_j of its input u_j = K_j x_j + w_j(t) cannot be computed"),
    ("step 1e300", "step = 1e-3", "step = 1e300", "run.step: 1e+300 s is too long"),
    ("t_end 1e300", "t_end = 50.0", "t_end = 1e300", "run.t_end: 1e+300 s is too long"),
    ("P 1e308", "[design]\n", "[design]\nP = [[1e308, 0.0], [0.0, 1.0]]\n",
     "design.P: Value error, entries must be below 1e+150"),
    ("omega 1e308", "omega = 2.0", "omega = 1e308",
     "agents[6 (name '7')].input[0].omega: 1e+308 rad/s is above the macro step's Nyquist frequency"),
])
def test_extreme_inputs_are_named_errors_not_tracebacks(tmp_path, name, old, new, expect):
    """Issue 24's findings: each ended in a traceback (RecursionError, SVD did not converge, OverflowError,
    ZeroDivisionError) or, for omega = 1e308, 12 s of CPU in the input-bound analysis. Now: exit 1 or 2 within
    a bounded time, one error naming the file and the key."""
    import time

    src = SOURCE.decode()
    assert old in src
    path = tmp_path / f"{name.replace(' ', '_')}.toml"
    path.write_text(src.replace(old, new, 1))
    for cmd in (["design", str(path)], ["run", str(path), "--mode", "inprocess", "--t-end", "0.01", "--no-progress",
                                        "--out", str(tmp_path / "x.mcap")]):
        cpu = time.process_time()
        res = CliRunner().invoke(app, cmd)
        assert res.exception is None or isinstance(res.exception, SystemExit), (cmd[0], repr(res.exception))
        assert res.exit_code in (1, 2) and "Traceback" not in res.output, (cmd[0], res.output)
        assert f"{path}: " in res.output and expect in res.output, (cmd[0], res.output)
        assert time.process_time() - cpu < 60.0, "a hang guard: the analysis must not march for minutes"
