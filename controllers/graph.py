"""The leader-follower communication graph of the paper (Section 2.2, eq. (2), Lemma 1).

Conventions (stated once, used everywhere in cosim):

* ``a_ij = 1`` (or the edge weight) means agent *i receives from* agent *j* (paper: edge
  ``(v_j, v_i)`` in E, parent j, child i). An edge is written ``(from, to)``: "from" sends to "to",
  i.e. ``a_{to,from} = w``.
* Agents are ordered followers first (in the given order), then leaders (in the given order), so
  the Laplacian partitions as ``L = [[L1, L2], [0, 0]]`` (eq. (2)) with ``L1`` (M x M) and
  ``L2`` (M x (N-M)).
* The Laplacian uses in-degrees: ``L_ii = sum_j a_ij``, ``L_ij = -a_ij``.
"""
from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence
from functools import cached_property

import numpy as np

from .errors import GraphError

__all__ = ["ContainmentGraph"]

Edge = tuple[str, str] | tuple[str, str, float]


class ContainmentGraph:
    """Directed graph of M followers and N-M leaders (Assumption 1, eq. (2), Lemma 1).

    Parameters
    ----------
    followers, leaders:
        Agent names; the order fixes the indices (followers ``0..M-1``, then leaders).
    edges:
        ``(from, to)`` or ``(from, to, weight)``: "from" sends to "to" (``a_{to,from} = weight``).
    weights:
        Optional ``{(from, to): weight}`` overriding the default weight 1.
    check:
        Validate names and Assumption 1 in the constructor (raises :class:`GraphError`).

    Examples
    --------
    >>> g = ContainmentGraph(["1", "2"], ["3"], [("1", "2"), ("2", "1"), ("3", "1")])
    >>> g.L1.tolist()
    [[2.0, -1.0], [-1.0, 1.0]]
    >>> g.hull_weights.tolist()
    [[1.0], [1.0]]
    """

    def __init__(
        self,
        followers: Sequence[str],
        leaders: Sequence[str],
        edges: Iterable[Edge],
        weights: Mapping[tuple[str, str], float] | None = None,
        *,
        check: bool = True,
    ) -> None:
        self.followers: tuple[str, ...] = tuple(str(f) for f in followers)
        self.leaders: tuple[str, ...] = tuple(str(j) for j in leaders)
        self.names: tuple[str, ...] = self.followers + self.leaders
        self.M = len(self.followers)
        self.N = len(self.names)
        self._index = {name: k for k, name in enumerate(self.names)}
        # structural problems are collected here and reported by check_assumption1()
        self._structural: list[str] = []

        seen: set[str] = set()
        for name in self.names:
            if name in seen:
                self._structural.append(
                    f"agent name {name!r} is given twice (followers and leaders must be unique); "
                    "rename one of them"
                )
            seen.add(name)
        if self.M == 0:
            self._structural.append("no followers given; a containment graph needs at least one")
        if len(self.leaders) == 0:
            self._structural.append("no leaders given; a containment graph needs at least one")

        weights = dict(weights or {})
        self.edges: list[tuple[str, str, float]] = []
        given: set[tuple[str, str]] = set()
        for edge in edges:
            e: tuple = tuple(edge)
            if len(e) not in (2, 3):
                self._structural.append(f"edge {e!r} must be (from, to) or (from, to, weight)")
                continue
            src, dst = str(e[0]), str(e[1])
            w = float(e[2]) if len(e) == 3 else float(weights.get((src, dst), 1.0))
            bad = False
            for name in (src, dst):
                if name not in self._index:
                    self._structural.append(
                        f"edge {src} -> {dst} names unknown agent {name!r}; "
                        f"known agents are {list(self.names)}"
                    )
                    bad = True
            if src == dst:
                self._structural.append(f"edge {src} -> {dst} is a self loop; remove it (a_ii = 0)")
                bad = True
            if not w > 0.0 or not np.isfinite(w):
                self._structural.append(f"edge {src} -> {dst} has weight {w}; weights must be > 0")
                bad = True
            if (src, dst) in given:
                self._structural.append(f"edge {src} -> {dst} is given twice; give each edge once")
                bad = True
            if bad:
                continue
            given.add((src, dst))
            self.edges.append((src, dst, w))

        A = np.zeros((self.N, self.N))
        for src, dst, w in self.edges:
            A[self._index[dst], self._index[src]] = w  # dst receives from src
        self._adjacency = A
        if check:
            self.check_assumption1()

    # ------------------------------------------------------------------ basic lookups
    def index(self, name: str) -> int:
        """Index of ``name`` in the followers-then-leaders ordering."""
        try:
            return self._index[str(name)]
        except KeyError:
            raise GraphError([f"unknown agent {name!r}; known agents are {list(self.names)}"]) from None

    def is_leader(self, name: str) -> bool:
        return self.index(name) >= self.M

    def in_neighbors(self, name: str) -> list[tuple[str, float]]:
        """In-neighbours ``j`` of ``name`` with ``a_ij != 0``, as ``(j, a_ij)`` in agent order."""
        i = self.index(name)
        row = self._adjacency[i]
        return [(self.names[j], float(row[j])) for j in np.flatnonzero(row)]

    # ------------------------------------------------------------------ matrices
    @property
    def adjacency(self) -> np.ndarray:
        """``N x N`` adjacency ``[a_ij]`` (copy); ``a_ij > 0`` iff i receives from j."""
        return self._adjacency.copy()

    @cached_property
    def _laplacian(self) -> np.ndarray:
        A = self._adjacency
        return np.diag(A.sum(axis=1)) - A

    @property
    def laplacian(self) -> np.ndarray:
        """``N x N`` in-degree Laplacian ``L = diag(A 1) - A``, partitioned as eq. (2)."""
        return self._laplacian.copy()

    @property
    def L1(self) -> np.ndarray:
        """Follower block ``L1`` (M x M) of eq. (2); symmetric under Assumption 1."""
        return self._laplacian[: self.M, : self.M].copy()

    @property
    def L2(self) -> np.ndarray:
        """Follower-leader block ``L2`` (M x (N-M)) of eq. (2)."""
        return self._laplacian[: self.M, self.M :].copy()

    @cached_property
    def lambda_min_L1(self) -> float:
        """Smallest eigenvalue of ``L1`` (> 0 under Assumption 1, Lemma 1)."""
        L1 = self._laplacian[: self.M, : self.M]
        return float(np.linalg.eigvalsh(0.5 * (L1 + L1.T))[0])

    @cached_property
    def _hull(self) -> np.ndarray:
        L1 = self._laplacian[: self.M, : self.M]
        L2 = self._laplacian[: self.M, self.M :]
        return -np.linalg.solve(L1, L2)

    @property
    def hull_weights(self) -> np.ndarray:
        """``-L1^{-1} L2`` (M x (N-M)), Lemma 1: entries >= 0, rows sum to 1.

        Row i gives the convex combination of the leaders that follower i converges to when the
        containment error ``xi = x_f + (L1^{-1} L2 (x) I_n) x_l`` (eq. (change)) is zero.
        """
        return self._hull.copy()

    # ------------------------------------------------------------------ Assumption 1
    def problems(self) -> list[str]:
        """All structural and Assumption 1 problems (empty list if the graph is valid)."""
        probs = list(self._structural)
        A = self._adjacency
        M = self.M
        fol = self.followers
        # followers' subgraph undirected (with equal weights so that L1 is symmetric)
        for i in range(M):
            for j in range(M):
                if A[i, j] > 0 and A[j, i] == 0:
                    # a_ij > 0: edge j -> i exists, its reverse i -> j is missing
                    probs.append(
                        f"follower edge {fol[j]} -> {fol[i]} has no reverse edge {fol[i]} -> {fol[j]}; "
                        "Assumption 1 needs the followers' subgraph undirected"
                    )
                elif j > i and A[i, j] > 0 and A[j, i] != A[i, j]:
                    probs.append(
                        f"follower edges {fol[j]} -> {fol[i]} (weight {A[i, j]}) and {fol[i]} -> {fol[j]} "
                        f"(weight {A[j, i]}) differ; Assumption 1 needs L1 symmetric: use equal weights"
                    )
        # leaders have no in-neighbours
        for k in range(M, self.N):
            for j in np.flatnonzero(A[k]).tolist():
                probs.append(
                    f"leader {self.names[k]} has in-neighbour {self.names[j]} (edge {self.names[j]} -> "
                    f"{self.names[k]}); a leader receives from nobody: remove the edge or make "
                    f"{self.names[k]} a follower"
                )
        # every follower reachable from some leader (BFS along the sending direction)
        reached = np.zeros(self.N, dtype=bool)
        frontier = list(range(M, self.N))
        reached[M:] = True
        while frontier:
            j = frontier.pop()
            for i in np.flatnonzero(A[:, j]).tolist():  # i receives from j
                if not reached[i]:
                    reached[i] = True
                    frontier.append(int(i))
        for i in range(M):
            if not reached[i]:
                probs.append(
                    f"follower {fol[i]} is reached by no leader (no directed path from any leader); "
                    "Assumption 1 needs one: add an edge from a leader or a reached follower"
                )
        return probs

    def check_assumption1(self) -> None:
        """Raise :class:`GraphError` listing every violation of Assumption 1 and every malformed item.

        Assumption 1: the followers' subgraph is undirected and every follower is reached by a
        directed path from at least one leader; leaders have no in-neighbours (Section 3).
        """
        probs = self.problems()
        if probs:
            raise GraphError(probs, header="graph violates Assumption 1 or is malformed")

    def __repr__(self) -> str:
        return (
            f"ContainmentGraph(followers={list(self.followers)}, leaders={list(self.leaders)}, "
            f"edges={[(s, d) if w == 1.0 else (s, d, w) for s, d, w in self.edges]})"
        )
