"""Autonomous leader FMUs (pythonfmu, exported here): gamma_j over a stated window independent of t_end,
stale outputs refused, unused keys named."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from cosim.build import check_nominal_models, leader_run
from cosim.plants import PlantError
from cosim.scenario import parse_scenario

ROOT = Path(__file__).resolve().parents[2]
EXAMPLE = ROOT / "examples" / "vendor_leader_fmu.toml"
PYFMUS = Path(__file__).resolve().parent / "pyfmus"

pytest.importorskip("pythonfmu")

LEADER_7 = 'states = ["x1", "x2"]\n'


def scenario(t_end: float, plant_extra: str = "", leader_extra: str = ""):
    text = EXAMPLE.read_text().replace("t_end = 50.0", f"t_end = {t_end}")
    assert LEADER_7 in text
    text = text.replace(LEADER_7, LEADER_7 + plant_extra, 1)
    text = text.replace('name = "7"\nrole = "leader"\n', 'name = "7"\nrole = "leader"\n' + leader_extra, 1)
    return parse_scenario(text, EXAMPLE)


@pytest.mark.timeout(600)
def test_gamma_and_the_effective_input_do_not_depend_on_t_end():
    short, long_ = scenario(1.0, "gamma_window = 2.0\n"), scenario(2.0, "gamma_window = 2.0\n")
    a, b = leader_run(short, "7"), leader_run(long_, "7")
    assert a.gamma == b.gamma and a.t_end == b.t_end == 2.0
    ta, ua = a.signal.samples()
    tb, ub = b.signal.samples()
    np.testing.assert_array_equal(ua, ub)  # the same table: the run's first second equals the longer run's
    assert "window [0, 2] s (plant.gamma_window" in a.note("7")


@pytest.mark.timeout(600)
def test_stale_outputs_of_a_leader_fmu_are_refused(tmp_path):
    stale = f'source = "{PYFMUS / "stale_oscillator.py"}"\n'
    s = scenario(0.5, "")
    text = s.source_text.replace('source = "../fmus/vendor/oscillator.py"   # a pythonfmu script, relative to this file\n',
                                 stale).replace('outputs = ["x1", "x2"]\nstates', 'outputs = ["y1", "y2"]\nstates', 1)
    assert stale in text
    s = parse_scenario(text, EXAMPLE)
    with pytest.raises(PlantError, match=r"agent '7': the FMU's outputs \['y1', 'y2'\] did not change across the "
                                         r"doStep \[0, 0.001\] s while its states \['x1', 'x2'\] did: stale outputs"):
        leader_run(s, "7")


def test_unused_keys_of_an_autonomous_leader_are_named():
    s = scenario(0.1, leader_extra="K = [[-1.0, -1.0]]\ninput = [{ kind = \"sin\", amplitude = 1.0, omega = 1.0 }]\n")
    said = [w for w in check_nominal_models(s) if "leader '7'" in w]
    assert len(said) == 1 and "leader '7' is an autonomous FMU (inputs = []): its K and input in the scenario are " \
                              "not used" in said[0], said
