"""``FMUPlant`` on the project's linear FMU: the same trajectories as ``StateSpacePlant`` (exact ZOH)."""

from __future__ import annotations

import numpy as np
import pytest

from cosim.plants import Plant, PlantError, StateSpacePlant
from cosim.plants.fmu import FMUPlant
from fmu_fixtures import A_PAPER, B_PAPER, K_PAPER, X0_1, io_names, linear_params

H_NS = 1_000_000  # 1 ms


def _pair(lin_fmu, fmi, A, B, C, D, x0, **kw):
    n, p = B.shape
    q = C.shape[0]
    names = io_names(n, p, q, fmi)
    fp = FMUPlant("1", lin_fmu(n, p, q, fmi), names["inputs"], names["outputs"], names["states"],
                  parameters=linear_params(A, B, C, D, x0, fmi), **kw)
    return fp, StateSpacePlant("1", A, B, C, D, x0)


def _closed_loop(plant, K, noise, steps, h_ns=H_NS, hs=None):
    """u = K y + w_k (each plant in its own loop); returns Y (steps, q) and X."""
    Y, X = [], []
    t = 0
    for k in range(steps):
        y = plant.get_outputs()
        Y.append(y)
        X.append(plant.get_state())
        plant.set_inputs(K @ y + noise[k])
        h = h_ns if hs is None else hs[k]
        plant.step(t, h)
        t += h
    return np.array(Y), np.array(X)


@pytest.mark.parametrize("fmi", [2, 3])
def test_paper_loop_matches_statespace_10000_steps(lin_fmu, fmi):
    """The paper's agent with the stabilising K plus random inputs: FMU == state space to 1e-9 relative."""
    C = np.eye(2)
    fp, ss = _pair(lin_fmu, fmi, A_PAPER, B_PAPER, C, None, X0_1)
    assert isinstance(fp, Plant)
    assert (fp.n_inputs, fp.n_outputs, fp.n_states) == (1, 2, 2)
    noise = np.random.default_rng(0).standard_normal((10_000, 1)) * 0.5
    Yf, Xf = _closed_loop(fp, K_PAPER, noise, 10_000)
    Ys, Xs = _closed_loop(ss, K_PAPER, noise, 10_000)
    scale = np.abs(Ys).max()
    assert np.abs(Yf - Ys).max() <= 1e-9 * scale
    assert np.abs(Xf - Xs).max() <= 1e-9 * scale
    fp.close()


@pytest.mark.parametrize("fmi", [2, 3])
def test_random_mimo_with_feedthrough_and_variable_steps(lin_fmu, fmi):
    """n = 3, p = 2, q = 2 with D != 0; communication steps of any size (exact for each h)."""
    rng = np.random.default_rng(1)
    A = rng.standard_normal((3, 3))
    B = rng.standard_normal((3, 2))
    C = rng.standard_normal((2, 3))
    D = rng.standard_normal((2, 2))
    x0 = rng.standard_normal(3)
    # a stabilising state feedback through y: u = -G x with G from LQR-ish pole placement via scipy
    from scipy.signal import place_poles

    G = place_poles(A, B, [-1.0, -2.0, -3.0]).gain_matrix
    # y = C x + D u; feed back on the true state instead (outputs still compared, D matters)
    fp, ss = _pair(lin_fmu, fmi, A, B, C, D, x0)
    hs = rng.choice([1_000_000, 250_000, 3_700_000, 10_000_000, 1], size=3000)
    noise = rng.standard_normal((3000, 2)) * 0.1
    t = 0
    errs, scale = [], 0.0
    for k in range(3000):
        u = -G @ ss.get_state() + noise[k]
        uf = -G @ fp.get_state() + noise[k]
        fp.set_inputs(uf)
        ss.set_inputs(u)
        yf, ys = fp.get_outputs(), ss.get_outputs()  # after set_inputs: D u included
        errs.append(np.abs(yf - ys).max())
        scale = max(scale, np.abs(ys).max())
        fp.step(t, int(hs[k]))
        ss.step(t, int(hs[k]))
        t += int(hs[k])
    assert max(errs) <= 1e-9 * scale
    fp.close()


@pytest.mark.parametrize("fmi", [2, 3])
def test_reset_restarts_identically(lin_fmu, fmi):
    fp, _ = _pair(lin_fmu, fmi, A_PAPER, B_PAPER, np.eye(2), None, X0_1)
    noise = np.random.default_rng(2).standard_normal((500, 1))
    y1, _ = _closed_loop(fp, K_PAPER, noise, 500)
    fp.reset()
    np.testing.assert_array_equal(fp.get_outputs(), X0_1)
    y2, _ = _closed_loop(fp, K_PAPER, noise, 500)
    np.testing.assert_array_equal(y1, y2)
    fp.close()
    fp.close()  # idempotent


@pytest.mark.parametrize("fmi", [2, 3])
@pytest.mark.parametrize("solver", ["cvode", "euler"])
def test_model_exchange_interface(lin_fmu, fmi, solver):
    """The same FMU through its Model Exchange interface, integrated by FMPy's solvers."""
    kw = dict(interface="me", solver=solver)
    if solver == "cvode":
        kw["tolerance"] = 1e-10
    else:
        kw["me_step"] = 1e-5
    fp, ss = _pair(lin_fmu, fmi, A_PAPER, B_PAPER, np.eye(2), None, X0_1, **kw)
    assert fp.kind == "ME" and fp.n_states == 2
    noise = np.random.default_rng(4).standard_normal((1000, 1)) * 0.1
    Yf, Xf = _closed_loop(fp, K_PAPER, noise, 1000)
    Ys, _ = _closed_loop(ss, K_PAPER, noise, 1000)
    tol = 1e-6 if solver == "cvode" else 1e-3
    assert np.abs(Yf - Ys).max() <= tol * np.abs(Ys).max()
    fp.reset()
    np.testing.assert_allclose(fp.get_outputs(), X0_1)
    fp.close()


def test_me_without_state_mapping_reports_continuous_states(lin_fmu):
    names = io_names(2, 1, 2, 2)
    fp = FMUPlant("me", lin_fmu(2, 1, 2, 2), names["inputs"], names["outputs"], interface="me",
                  parameters=linear_params(A_PAPER, B_PAPER, np.eye(2), None, X0_1, 2))
    np.testing.assert_allclose(fp.get_state(), X0_1)
    fp.close()


def test_two_agents_same_file_do_not_share_state(lin_fmu):
    """Each agent loads its own extracted copy of the library."""
    path = lin_fmu(2, 1, 2, 2)
    names = io_names(2, 1, 2, 2)
    a = FMUPlant("a", path, names["inputs"], names["outputs"], names["states"],
                 parameters=linear_params(A_PAPER, B_PAPER, np.eye(2), None, [1.0, 0.0], 2))
    b = FMUPlant("b", path, names["inputs"], names["outputs"], names["states"],
                 parameters=linear_params(A_PAPER, B_PAPER, np.eye(2), None, [0.0, -1.0], 2))
    assert a._inst._lib.dll._handle != b._inst._lib.dll._handle
    assert a._inst._dir != b._inst._dir
    sa = StateSpacePlant("a", A_PAPER, B_PAPER, np.eye(2), None, [1.0, 0.0])
    sb = StateSpacePlant("b", A_PAPER, B_PAPER, np.eye(2), None, [0.0, -1.0])
    for k in range(200):
        for p, s, u in ((a, sa, 0.3), (b, sb, -0.7)):
            p.set_inputs(np.array([u]))
            s.set_inputs(np.array([u]))
            p.step(k * H_NS, H_NS)
            s.step(k * H_NS, H_NS)
    np.testing.assert_allclose(a.get_outputs(), sa.get_outputs(), rtol=1e-12)
    np.testing.assert_allclose(b.get_outputs(), sb.get_outputs(), rtol=1e-12)
    d = a._inst._dir
    a.close()
    assert not d.exists()  # the private copy is removed
    b.step(200 * H_NS, H_NS)  # b unaffected by a's close
    b.close()


def test_step_contract(lin_fmu):
    fp, _ = _pair(lin_fmu, 2, A_PAPER, B_PAPER, np.eye(2), None, X0_1)
    with pytest.raises(PlantError, match="contiguous"):
        fp.step(5 * H_NS, H_NS)
    with pytest.raises(PlantError, match="set_inputs got"):
        fp.set_inputs(np.zeros(3))
    with pytest.raises(PlantError, match="must be > 0"):
        fp.step(0, 0)
    fp.close()
