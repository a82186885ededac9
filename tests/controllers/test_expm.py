"""controllers.expm (numpy only, used by the ZOH maps of every runner) against scipy.linalg.expm and
closed forms."""

from __future__ import annotations

import math

import numpy as np
import pytest
import scipy.linalg as sla

from controllers.expm import expm


@pytest.mark.parametrize("scale", [1e-6, 1e-3, 1e-2, 0.1, 0.5, 1.0, 3.0])
def test_matches_scipy_over_every_pade_degree_and_scaling(scale):
    """The norms span the degree-3 .. degree-13 branches and the scaled one; relative to the result's size.
    (Beyond this the two differ by scipy's own error, which is larger: see the symmetric test.)"""
    rng = np.random.default_rng(int(scale * 1e6) % 2**32)
    for _ in range(40):
        n = int(rng.integers(1, 9))
        A = rng.standard_normal((n, n)) * scale
        ref = sla.expm(A)
        assert np.abs(expm(A) - ref).max() <= 1e-12 * max(1.0, np.abs(ref).max())


@pytest.mark.parametrize("scale", [3.0, 10.0, 30.0])
def test_large_norms_against_the_eigendecomposition(scale):
    """Symmetric A = Q diag(l) Q^T: e^A = Q diag(e^l) Q^T, exact up to round-off in Q (independent of
    any Pade approximant); many squarings happen here."""
    rng = np.random.default_rng(int(scale))
    for _ in range(20):
        n = int(rng.integers(2, 9))
        S = rng.standard_normal((n, n)) * scale
        A = 0.5 * (S + S.T)
        lam, Q = np.linalg.eigh(A)
        ref = (Q * np.exp(lam)) @ Q.T
        assert np.abs(expm(A) - ref).max() <= 1e-12 * np.abs(ref).max()


def test_closed_forms():
    assert np.array_equal(expm(np.zeros((3, 3))), np.eye(3))
    d = np.array([-2.0, 0.3, 1.5])
    assert np.allclose(expm(np.diag(d)), np.diag(np.exp(d)), rtol=1e-15, atol=0)
    w = 2.0  # rotation generator: e^{[[0, w], [-w, 0]]} = [[cos, sin], [-sin, cos]]
    R = expm(np.array([[0.0, w], [-w, 0.0]]))
    assert np.allclose(R, [[math.cos(w), math.sin(w)], [-math.sin(w), math.cos(w)]], rtol=0, atol=1e-15)
    N = np.array([[0.0, 1.0], [0.0, 0.0]])  # nilpotent: e^N = I + N
    assert np.array_equal(expm(N), np.eye(2) + N)


def test_the_zoh_block_of_the_paper_model_matches_scipy():
    """The map the plants and observers actually use: expm([[A, B], [0, 0]] h) of the paper's model."""
    A = np.array([[0.0, 1.0], [-1.0, 0.0]])
    B = np.array([[0.0], [1.0]])
    for h in (1e-4, 1e-3, 0.01, 0.1):
        M = np.zeros((3, 3))
        M[:2, :2], M[:2, 2:] = A, B
        assert np.abs(expm(M * h) - sla.expm(M * h)).max() <= 4 * np.finfo(float).eps


def test_bad_input_is_named():
    with pytest.raises(ValueError, match="square"):
        expm(np.zeros((2, 3)))
    with pytest.raises(ValueError, match="non-finite"):
        expm(np.array([[np.nan]]))
