import numpy as np
import pytest

from controllers import paper as pp
from controllers.design import design_containment


@pytest.fixture(scope="session")
def graph():
    return pp.graph()


@pytest.fixture(scope="session")
def designs(graph):
    """One design per law kind for the paper example (auto K, short horizon for gamma_j)."""
    out = {}
    for kind in ("discontinuous", "static", "adaptive", "observer", "observer_adaptive"):
        obs = kind.startswith("observer")
        out[kind] = design_containment(
            pp.A, pp.B, pp.C_OUTPUT if obs else None, graph, kind,
            kappa=pp.KAPPA, phi=pp.PHI, tau=pp.TAU, leaders=pp.leaders(),
            L=pp.L_OBSERVER if obs else None,
        )
    return out
