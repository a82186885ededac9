"""cosim.plants.nominal.compare: the criteria do not depend on the state basis, and each one catches what
it is for (the FMU-level tests are tests/plants/test_nominal_check.py)."""

from __future__ import annotations

import numpy as np
import pytest

from cosim.plants.nominal import compare

A = np.array([[0.0, 1.0], [-1.0, 1.0]])
B = np.array([[0.0], [1.0]])
C = np.eye(2)
D = np.zeros((2, 1))
X0 = np.array([1.345416, 1.374016])


def transformed(T, A=A, B=B, C=C, D=D, bias=0.0):
    Ti = np.linalg.inv(T)
    At, Bt, Ct = T @ A @ Ti, T @ B, C @ Ti
    dx0 = At @ (T @ X0) + Bt @ np.array([bias])
    return (At, Bt, Ct, D), dx0, Ct @ (T @ X0)


@pytest.mark.parametrize("T", [np.eye(2), -np.eye(2), np.array([[0.0, 1.0], [1.0, 0.0]]),
                               np.array([[3.0, 0.5], [-0.2, 0.01]])], ids=["same", "negated", "permuted", "general"])
def test_every_criterion_is_basis_free(T):
    fmu, dx0, y0 = transformed(T)
    c = compare(fmu, (A, B, C, D), X0, dx0, y0)
    assert set(c.criteria) == {"Markov parameters", "poles", "DC gain", "output at x0", "derivative at x0"}
    assert c.worst[1] < 1e-9, c.describe()


def test_bias_shows_only_in_the_derivative():
    fmu, dx0, y0 = transformed(-np.eye(2), bias=2.0)
    c = compare(fmu, (A, B, C, D), X0, dx0, y0)
    assert c.worst[0] == "derivative at x0" and c.worst[1] == pytest.approx(2.0, rel=1e-9)
    assert max(v for k, v in c.criteria.items() if k != "derivative at x0") < 1e-9


def test_a_wrong_gain_or_output_offset_is_caught():
    fmu, dx0, y0 = transformed(np.eye(2), B=2 * B)
    c = compare(fmu, (A, B, C, D), X0, dx0, y0)
    assert c.criteria["Markov parameters"] > 0.5 and c.criteria["DC gain"] == pytest.approx(1.0)
    fmu, dx0, y0 = transformed(np.eye(2))
    c = compare(fmu, (A, B, C, D), X0, dx0, y0 + np.array([0.5, 0.0]))
    assert c.worst[0] == "output at x0" and c.worst[1] == pytest.approx(0.5 / np.linalg.norm(X0))


def test_an_extra_hidden_mode_is_not_a_different_plant():
    """An FMU with a third, uncontrollable and unobservable state has the nominal transfer function."""
    Af = np.block([[A, np.zeros((2, 1))], [np.zeros((1, 2)), np.array([[-5.0]])]])
    Bf, Cf = np.vstack([B, [[0.0]]]), np.hstack([C, np.zeros((2, 1))])
    x0f = np.append(X0, 0.3)
    c = compare((Af, Bf, Cf, D), (A, B, C, D), X0, Af @ x0f, Cf @ x0f)
    assert "poles" not in c.criteria and c.worst[1] < 1e-12, c.describe()


def test_other_input_or_output_sizes_are_infinitely_different():
    c = compare((A, np.hstack([B, B]), C, np.zeros((2, 2))), (A, B, C, D), X0)
    assert c.worst == ("input/output sizes", np.inf)
