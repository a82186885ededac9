"""The paper's simulation example (Section 6) completed by PAPER_NOTES (the example), for tests and benchmarks.

Agents "1".."6" are followers, "7" and "8" leaders; followers form the undirected ring 1-2-...-6-1
and the leaders feed in as 7 -> 1, 7 -> 2, 8 -> 4 (edges written (from, to)).
"""
from __future__ import annotations

import numpy as np

from .graph import ContainmentGraph
from .signals import LeaderSignal, SignalTerm

__all__ = [
    "A", "B", "C_STATE", "C_OUTPUT", "L_OBSERVER", "FOLLOWERS", "LEADERS", "EDGES", "X0", "LEADER_K",
    "LEADER_SIGNALS", "KAPPA", "PHI", "TAU", "D0", "T_END", "K_PAPER", "GAMMA_PAPER", "graph", "leaders",
]

A = np.array([[0.0, 1.0], [-1.0, 1.0]])          # eigenvalues 0.5 +/- 0.866j (open-loop unstable)
B = np.array([[0.0], [1.0]])
C_STATE = np.eye(2)                               # state feedback: y = x
C_OUTPUT = np.array([[1.0, 0.0]])                 # output feedback (PAPER_NOTES, the example)
L_OBSERVER = np.array([[-6.0], [-11.0]])          # poles of A + L C at -2, -3

FOLLOWERS = ["1", "2", "3", "4", "5", "6"]
LEADERS = ["7", "8"]
_RING = [("1", "2"), ("2", "3"), ("3", "4"), ("4", "5"), ("5", "6"), ("6", "1")]
EDGES = _RING + [(b, a) for a, b in _RING] + [("7", "1"), ("7", "2"), ("8", "4")]

X0 = {
    "1": np.array([-1.247052, -1.914195]), "2": np.array([1.550313, 0.493555]),
    "3": np.array([1.345416, 1.374016]), "4": np.array([1.308383, 1.039074]),
    "5": np.array([-1.966373, 0.699818]), "6": np.array([-1.849346, -1.916409]),
    "7": np.array([-1.955663, 0.182236]), "8": np.array([1.898056, 0.047915]),
}
LEADER_K = {"7": np.array([[0.0, -2.0]]), "8": np.array([[-1.0, -3.0]])}
LEADER_SIGNALS = {
    "7": LeaderSignal([SignalTerm("sin", 4.0, 2.0)], p=1),   # 4 sin(2t)
    "8": LeaderSignal([SignalTerm("cos", 2.0, 1.0)], p=1),   # 2 cos(t)
}
KAPPA = 0.1
PHI = 0.005
TAU = 5.0
D0 = 1.0
T_END = 50.0
K_PAPER = -np.array([[1.6203, 4.7567]])
GAMMA_PAPER = np.array([[2.6255, 7.7075], [7.7075, 22.6266]])


def graph() -> ContainmentGraph:
    """The graph of PAPER_NOTES, the example (validated)."""
    return ContainmentGraph(FOLLOWERS, LEADERS, EDGES)


def leaders(with_x0: bool = True) -> dict[str, tuple]:
    """``{name: (K_j, signal, x0)}`` for :func:`design_containment` (``(K_j, signal)`` for make_laws)."""
    if with_x0:
        return {j: (LEADER_K[j], LEADER_SIGNALS[j], X0[j]) for j in LEADERS}
    return {j: (LEADER_K[j], LEADER_SIGNALS[j]) for j in LEADERS}
