"""Gain design of the containment laws: LMI (7), K, Gamma, alpha, observer gain L, residual sets.

Everything here is offline (called once per scenario). The entry point is
:func:`design_containment`, which returns a JSON-serialisable :class:`Design`.

LMI objective (the paper's LMI (7) ``A P + P A^T - 2 B B^T < 0`` has a large solution family,
so a plain feasibility solve depends on the solver). :func:`solve_lmi` picks a well-defined,
well-conditioned point in two convex stages:

1. **max-margin stage** -- maximise ``t`` subject to ``A P + P A^T - 2 B B^T <= -t I``,
   ``t I <= P <= I``. The cap ``P <= I`` only fixes the scale and loses no generality: if P
   solves (7) so does ``s P`` for ``0 < s < 1`` (``s (A P + P A^T - 2BB^T) - 2 (1 - s) B B^T < 0``).
   ``t I <= P`` keeps P away from singular, i.e. bounds the gain ``K = -B^T P^{-1}``.
   The optimal value ``t*`` is unique (though the maximiser need not be).
2. **analytic-centre stage** -- the unique maximiser of
   ``log det(-(A P + P A^T - 2BB^T) - t1 I) + log det(P - t1 I) + log det(I - P)`` with
   ``t1 = max(margin, t*/2)``: the analytic centre of a bounded convex set, strictly concave, hence
   unique; Clarabel and SCS agree on it to about 1e-5.

For the paper example this gives ``K = -[0.8123 2.1913]`` and ``alpha = 0.4646`` (see
:mod:`controllers.paper` and the tests); the paper's printed ``K = -[1.6203 4.7567]`` is another
point of the same family and is accepted by hand (:func:`P_from_K`). With K given by hand, the P reported
is by default the member of that family minimising the law's residual-set bound
(:func:`P_minimising_bound`; for the paper's K: alpha = 0.455 instead of the analytic centre's 0.068,
D1 2.3x and D2 2.8x smaller); K, and so every run, is the same either way.

The leaders' input bounds gamma_j (Assumption 2) hold over all t >= 0
(:func:`controllers.signals.leader_input_analysis`), so nothing here depends on a run's horizon;
``c2 = "auto"`` is ``gamma_margin`` (default 1.05, a stated safety factor) times ``max_j gamma_j``, and a
hand-given c2 is checked against ``max_j gamma_j`` itself.
"""
from __future__ import annotations

import math
import warnings
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Any

import numpy as np

if TYPE_CHECKING:  # cvxpy is imported where an LMI is solved: node processes never need it
    import cvxpy as cp

from .errors import (
    DesignError,
    DesignWarning,
    InfeasibleLMIError,
    UndetectableError,
    UnstabilizableError,
)
from .graph import ContainmentGraph
from .registry import kinds_where
from .registry import law_kind as law_kind_record
from .signals import LeaderSignal, leader_input_analysis

__all__ = [
    "LAW_KINDS",
    "STATE_FEEDBACK_KINDS",
    "OBSERVER_KINDS",
    "LEADER_FEEDBACK",
    "Design",
    "design_containment",
    "solve_lmi",
    "P_from_K",
    "P_minimising_bound",
    "bound_metric",
    "lmi_margin",
    "alpha_of",
    "gains_from_P",
    "design_observer",
    "check_stabilizable",
    "check_detectable",
    "theorem2_bound",
    "theorem3_bound",
]

#: the registered law kinds (controllers.registry; live views: a plug-in kind registered later is in them)
LAW_KINDS = kinds_where(lambda k: True)
STATE_FEEDBACK_KINDS = kinds_where(lambda k: not k.observer)
OBSERVER_KINDS = kinds_where(lambda k: k.observer)
#: what a leader feeds back under the observer laws: its state (u_j = K_j x_j + w_j, the paper's Section 6
#: example) or its own observer estimate (u_j = K_j v_j + w_j); state-feedback laws always use the state
LEADER_FEEDBACK = ("state", "estimate")
FIXED_GAIN_KINDS = kinds_where(lambda k: k.fixed_gains)
ADAPTIVE_KINDS = kinds_where(lambda k: k.adaptive)
P_FOR_K = ("min_bound", "centre")
GAMMA_MARGIN = 1.05  # default safety factor of c2 = "auto" over max_j gamma_j (a design option)
GAMMA_RTOL = 1e-6    # relative accuracy of the certified gamma_j (leader_input_analysis)

_SOLVERS = ("CLARABEL", "SCS")


# ---------------------------------------------------------------------------- helpers
def _mat(X: Any, name: str, shape: tuple[int | None, int | None] | None = None) -> np.ndarray:
    try:
        M = np.atleast_2d(np.asarray(X, dtype=float))
    except (TypeError, ValueError) as exc:
        raise DesignError(f"{name} is not a numeric matrix: {exc}") from None
    if M.ndim != 2:
        raise DesignError(f"{name} must be a 2-D matrix, got shape {M.shape}")
    if shape is not None:
        for got, want in zip(M.shape, shape, strict=True):
            if want is not None and got != want:
                want_s = tuple('*' if s is None else s for s in shape)
                raise DesignError(f"{name} has shape {M.shape}; expected {want_s}")
    if not np.all(np.isfinite(M)):
        raise DesignError(f"{name} contains non-finite entries")
    return M


def _sym(P: np.ndarray) -> np.ndarray:
    return 0.5 * (P + P.T)


def lmi_margin(A: np.ndarray, B: np.ndarray, P: np.ndarray) -> float:
    """``-lambda_max(A P + P A^T - 2 B B^T)``: > 0 iff P satisfies LMI (7)."""
    M = A @ P + P @ A.T - 2.0 * B @ B.T
    return float(-np.linalg.eigvalsh(_sym(M))[-1])


def alpha_of(A: np.ndarray, B: np.ndarray, P: np.ndarray) -> float:
    """Decay rate ``alpha = -lambda_max(A P + P A^T - 2 B B^T) / lambda_max(P)``, eq. (alf), Theorem 2."""
    return lmi_margin(A, B, P) / float(np.linalg.eigvalsh(_sym(P))[-1])


def gains_from_P(B: np.ndarray, P: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """``K = -B^T P^{-1}`` (Theorem 1) and ``Gamma = P^{-1} B B^T P^{-1}`` (Theorem 3) = ``K^T K``."""
    Pinv_B = np.linalg.solve(P, B)  # P^{-1} B
    K = -Pinv_B.T
    Gamma = _sym(Pinv_B @ Pinv_B.T)
    return K, Gamma


def _pbh_modes(A: np.ndarray, M_other: np.ndarray, side: str,
               tol: float = 1e-9) -> list[tuple[complex, np.ndarray, int]]:
    """Eigenvalues with Re >= 0 failing the PBH rank test (side "B": [A - s I, B]; "C": [A - s I; C])."""
    n = A.shape[0]
    bad: list[tuple[complex, np.ndarray, int]] = []
    for s in np.linalg.eigvals(A):
        if s.real < -tol:
            continue
        if side == "B":
            T = np.hstack([A - s * np.eye(n), M_other])
        else:
            T = np.vstack([A - s * np.eye(n), M_other])
        sv = np.linalg.svd(T, compute_uv=False)
        scale = max(1.0, float(np.abs(A).max()), float(np.abs(M_other).max()) if M_other.size else 1.0)
        rank = int((sv > tol * scale * max(T.shape)).sum())
        if rank < n:
            # a left (B) / right (C) null vector names the mode
            if side == "B":
                _, _, vh = np.linalg.svd(T.conj().T)
                vec = vh[-1].conj()
            else:
                _, _, vh = np.linalg.svd(T)
                vec = vh[-1].conj()
            if not any(abs(s - b[0]) < 1e-7 for b in bad):
                bad.append((complex(s), vec, rank))
    return bad


def _fmt_eig(s: complex) -> str:
    return f"{s.real:.6g}" if abs(s.imag) < 1e-12 else f"{s.real:.6g}{s.imag:+.6g}j"


def _fmt_vec(v: np.ndarray) -> str:
    v = v / v[np.argmax(np.abs(v))]
    if np.allclose(v.imag, 0):
        return "[" + ", ".join(f"{x:.4g}" for x in v.real) + "]"
    return "[" + ", ".join(f"{x:.4g}" for x in v) + "]"


def check_stabilizable(A: np.ndarray, B: np.ndarray) -> None:
    """PBH test: raise :class:`UnstabilizableError` naming each mode with Re >= 0 that B cannot reach.

    Remark 1: LMI (7) is feasible iff (A, B) is stabilizable.
    """
    A = _mat(A, "A")
    B = _mat(B, "B", (A.shape[0], None))
    bad = _pbh_modes(A, B, "B")
    if bad:
        parts = [
            f"eigenvalue {_fmt_eig(s)} of A (left eigenvector {_fmt_vec(v)}, PBH rank {r} < n = {A.shape[0]})"
            for s, v, r in bad
        ]
        raise UnstabilizableError(
            "(A, B) is not stabilizable: the input matrix B cannot reach the unstable/marginal mode(s) "
            + "; ".join(parts)
            + ". LMI (7) A P + P A^T - 2 B B^T < 0 then has no solution (Remark 1). Fix: actuate that "
            "mode (change B) or stabilise it in the plant model A."
        )


def check_detectable(C: np.ndarray, A: np.ndarray) -> None:
    """PBH test: raise :class:`UndetectableError` naming each mode with Re >= 0 that C cannot see (Thm 4)."""
    A = _mat(A, "A")
    C = _mat(C, "C", (None, A.shape[0]))
    bad = _pbh_modes(A, C, "C")
    if bad:
        parts = [
            f"eigenvalue {_fmt_eig(s)} of A (eigenvector {_fmt_vec(v)}, PBH rank {r} < n = {A.shape[0]})"
            for s, v, r in bad
        ]
        raise UndetectableError(
            "(C, A) is not detectable: the output matrix C does not see the unstable/marginal mode(s) "
            + "; ".join(parts)
            + ". No observer gain L makes A + L C Hurwitz (Theorem 4). Fix: measure that mode (change C)."
        )


def _solve(prob: cp.Problem, what: str) -> str:
    """Solve with Clarabel, falling back to SCS; return the status (never raises on solver failure)."""
    import cvxpy as cp

    last = "not solved"
    for s in _SOLVERS:
        if s not in cp.installed_solvers():
            continue
        try:
            kw = {"eps": 1e-9, "max_iters": 100000} if s == "SCS" else {}
            prob.solve(solver=s, **kw)
            last = f"{s}: {prob.status}"
            if prob.status in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE):
                return last
        except cp.error.SolverError as exc:  # try the next solver
            last = f"{s}: solver error {exc}"
    return last


def solve_lmi(A: np.ndarray, B: np.ndarray, margin: float = 1e-6) -> np.ndarray:
    """Solve LMI (7) ``A P + P A^T - 2 B B^T < 0`` (Theorem 1) for a well-defined ``P > 0``.

    Two convex stages (module docstring): max-margin with ``t I <= P <= I``, then the analytic centre of
    ``{P : A P + P A^T - 2BB^T <= -t1 I, t1 I <= P <= I}``, ``t1 = max(margin, t*/2)``.
    The returned P satisfies ``lambda_max(A P + P A^T - 2 B B^T) <= -margin`` (checked).

    Raises
    ------
    UnstabilizableError
        (A, B) fails the PBH test (checked first; names the mode).
    InfeasibleLMIError
        The solver finds no P with the margin (message carries the solver status).
    """
    import cvxpy as cp

    A = _mat(A, "A")
    n = A.shape[0]
    if A.shape != (n, n):
        raise DesignError(f"A has shape {A.shape}; it must be square")
    B = _mat(B, "B", (n, None))
    if margin <= 0:
        raise DesignError(f"solve_lmi: margin = {margin} must be > 0 (LMI (7) is strict)")
    check_stabilizable(A, B)
    In = np.eye(n)
    BB = B @ B.T
    P = cp.Variable((n, n), symmetric=True)
    t = cp.Variable()
    lmi = A @ P + P @ A.T - 2.0 * BB
    prob = _problem = cp.Problem(cp.Maximize(t), [lmi << -t * In, P >> t * In, P << In])
    status = _solve(prob, "max-margin")
    if t.value is None or prob.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or float(t.value) < margin:
        raise InfeasibleLMIError(
            f"LMI (7) A P + P A^T - 2 B B^T <= -{margin:g} I has no solution with t I <= P <= I "
            f"(stage 1, solver status {status}, best t = {None if t.value is None else float(t.value):.3g}). "
            "Fix: lower `margin`, or rescale the model (very fast open-loop modes need tiny P).",
            status=status,
        )
    t1 = max(margin, 0.5 * float(t.value))
    P2 = cp.Variable((n, n), symmetric=True)
    lmi2 = A @ P2 + P2 @ A.T - 2.0 * BB
    obj = cp.log_det(-lmi2 - t1 * In) + cp.log_det(P2 - t1 * In) + cp.log_det(In - P2)
    prob2 = cp.Problem(cp.Maximize(obj))
    status2 = _solve(prob2, "analytic centre")
    Pv = None if P2.value is None else _sym(np.asarray(P2.value))
    if Pv is None or lmi_margin(A, B, Pv) < margin or np.linalg.eigvalsh(Pv)[0] <= 0:
        # the centre stage should never fail once stage 1 succeeded; fall back to the stage-1 point
        Pv = _sym(np.asarray(P.value))
        if lmi_margin(A, B, Pv) < margin:
            raise InfeasibleLMIError(
                f"LMI (7): analytic-centre stage failed ({status2}) and the stage-1 point has margin "
                f"{lmi_margin(A, B, Pv):.3g} < {margin:g}. Fix: lower `margin`.",
                status=status2,
            )
    return Pv


def P_from_K(A: np.ndarray, B: np.ndarray, K: np.ndarray, margin: float = 1e-9) -> np.ndarray:
    """A P > 0 solving LMI (7) with ``K = -B^T P^{-1}`` exactly, for a hand-given K (Theorem 1).

    With ``X = P^{-1}`` the conditions read ``B^T X = -K`` (linear) and
    ``X A + A^T X - 2 K^T K < 0`` (congruence of (7) by X, using ``X B B^T X = K^T K``), an LMI in X.
    We take the analytic centre of ``{X : X A + A^T X - 2K^TK <= -t1 I, t1 I <= X <= mu I, B^T X = -K}``
    after a max-margin stage (``t1`` = half the best margin, ``mu = 1e3 (1 + ||K||)`` only bounds
    the set when it is unbounded). Raises :class:`InfeasibleLMIError` if no such X exists, i.e. the
    given K is not a Theorem 1 gain.
    """
    import cvxpy as cp

    A = _mat(A, "A")
    n = A.shape[0]
    B = _mat(B, "B", (n, None))
    p = B.shape[1]
    K = _mat(K, "K", (p, n))
    In = np.eye(n)
    KK = K.T @ K
    mu = 1e3 * (1.0 + float(np.linalg.norm(K, 2)))
    X = cp.Variable((n, n), symmetric=True)
    t = cp.Variable()
    lmi = X @ A + A.T @ X - 2.0 * KK
    cons_eq = [B.T @ X == -K]
    prob = cp.Problem(cp.Maximize(t), [lmi << -t * In, X >> t * In, X << mu * In] + cons_eq)
    status = _solve(prob, "K-LMI")
    if t.value is None or prob.status not in (cp.OPTIMAL, cp.OPTIMAL_INACCURATE) or float(t.value) <= margin:
        raise InfeasibleLMIError(
            f"the given K = {K.tolist()} is not -B^T P^-1 for any P > 0 solving LMI (7) "
            f"(solver status {status}, best margin {None if t.value is None else float(t.value):.3g}). "
            "Fix: use K = 'auto' or a K from a solution of (7).",
            status=status,
        )
    t1 = 0.5 * float(t.value)
    X2 = cp.Variable((n, n), symmetric=True)
    lmi2 = X2 @ A + A.T @ X2 - 2.0 * KK
    obj = cp.log_det(-lmi2 - t1 * In) + cp.log_det(X2 - t1 * In) + cp.log_det(mu * In - X2)
    prob2 = cp.Problem(cp.Maximize(obj), [B.T @ X2 == -K])
    status2 = _solve(prob2, "K-LMI centre")
    Xv = X2.value if X2.value is not None else X.value
    Xv = _sym(np.asarray(Xv))
    # enforce B^T X = -K exactly against solver tolerance: symmetric projection onto the affine set
    Bp = np.linalg.pinv(B.T)
    R = -K - B.T @ Xv
    Xv = _sym(Xv + Bp @ R + (Bp @ R).T - Bp @ B.T @ Bp @ R)
    P = _sym(np.linalg.inv(Xv))
    if lmi_margin(A, B, P) <= 0:
        raise InfeasibleLMIError(f"the given K = {K.tolist()}: recovered P violates LMI (7) "
                                 f"(margin {lmi_margin(A, B, P):.3g})",
                                 status=status2)
    return P


def _sym_nullspace_basis(B: np.ndarray) -> list[np.ndarray]:
    """A basis of ``{N = N^T : B^T N = 0}``: the directions along which ``B^T X = -K`` leaves X free."""
    n, p = B.shape
    idx = [(a, b) for a in range(n) for b in range(a, n)]
    cols = []
    for a, b in idx:
        E = np.zeros((n, n))
        E[a, b] = E[b, a] = 1.0
        cols.append((B.T @ E).ravel())
    Mmap = np.array(cols).T  # (p n) x (number of symmetric entries)
    _, sv, vh = np.linalg.svd(Mmap)
    rank = int((sv > 1e-12 * max(1.0, sv[0] if sv.size else 1.0)).sum())
    basis = []
    for v in vh[rank:]:
        N = np.zeros((n, n))
        for c, (a, b) in zip(v, idx, strict=True):
            N[a, b] = N[b, a] = c
        basis.append(N)
    return basis


def bound_metric(A: np.ndarray, B: np.ndarray, P: np.ndarray, which: str, rho: float | None = None) -> float:
    """What a residual-set bound depends on through P (``inf`` if P violates (7)):

    * ``"D1"``: ``lambda_max(P) / alpha`` (Theorem 2, eq. (d));
    * ``"D2"``: ``lambda_max(P) / (alpha - rho)`` (Theorem 3, eq. (d2k) corrected; ``inf`` if ``alpha <= rho``);
    * ``"D2_rigorous"``: ``lambda_max(P) / min(alpha, rho)`` (:func:`theorem3_bound`'s rigorous form).
    """
    P = _sym(P)
    ev = np.linalg.eigvalsh(P)
    m = lmi_margin(A, B, P)
    if ev[0] <= 0 or m <= 0:
        return math.inf
    alpha = m / ev[-1]
    if which == "D1":
        return float(ev[-1] / alpha)
    if which in ("D2", "D2_rigorous"):
        if rho is None:
            raise DesignError(f"bound_metric: {which} needs rho = min_i phi_i tau_i")
        if which == "D2":
            return float(ev[-1] / (alpha - rho)) if alpha > rho else math.inf
        return float(ev[-1] / min(alpha, rho))
    raise DesignError(f"bound_metric: which = {which!r}; use 'D1', 'D2' or 'D2_rigorous'")


def P_minimising_bound(A: np.ndarray, B: np.ndarray, K: np.ndarray, which: str = "D1",
                       rho: float | None = None, P_start: np.ndarray | None = None) -> np.ndarray:
    """Among all P solving LMI (7) with ``K = -B^T P^{-1}`` (a hand-given K), the one minimising the
    reported residual-set bound (:func:`bound_metric`: D1 of Theorem 2 or D2 of Theorem 3).

    With ``X = P^{-1}``, the admissible family is ``X = X_c + sum_i theta_i N_i`` (``X_c`` from
    :func:`P_from_K`, ``N_i`` a basis of the symmetric N with ``B^T N = 0``) intersected with
    ``X > 0``, ``X A + A^T X - 2 K^T K < 0``. One free direction (n = 2, p = 1, as in the paper): a
    global search on the feasible interval (a grid, then a bounded 1-D minimisation around the best
    point). More: Nelder-Mead from ``X_c``. The bounds depend on P only through ``lambda_max(P)`` and
    ``alpha``, so the law (which uses K only) is unchanged.
    """
    from scipy.optimize import minimize, minimize_scalar

    A = _mat(A, "A")
    n = A.shape[0]
    B = _mat(B, "B", (n, None))
    K = _mat(K, "K", (B.shape[1], n))
    Pc = P_from_K(A, B, K) if P_start is None else _sym(np.asarray(P_start, float))
    Xc = _sym(np.linalg.inv(Pc))
    basis = _sym_nullspace_basis(B)
    if not basis:
        return Pc

    def X_of(theta) -> np.ndarray:
        return Xc + sum(t * N for t, N in zip(np.atleast_1d(theta), basis, strict=True))

    def f(theta) -> float:
        X = X_of(theta)
        if np.linalg.eigvalsh(X)[0] <= 0:
            return math.inf
        return bound_metric(A, B, np.linalg.inv(X), which, rho)

    scale = float(np.linalg.norm(Xc, 2))
    if len(basis) == 1:
        edges = []
        for sign in (-1.0, 1.0):  # feasible interval along the one direction, by doubling then bisection
            lo, hi = 0.0, 1e-6 * scale
            while math.isfinite(f(sign * hi)) and hi < 1e12 * scale:
                lo, hi = hi, 2.0 * hi
            for _ in range(60):
                mid = 0.5 * (lo + hi)
                lo, hi = (mid, hi) if math.isfinite(f(sign * mid)) else (lo, mid)
            edges.append(sign * lo)
        grid = np.linspace(edges[0], edges[1], 401)
        vals = np.array([f(t) for t in grid])
        k = int(np.argmin(vals))
        a, b = grid[max(k - 1, 0)], grid[min(k + 1, grid.size - 1)]
        res = minimize_scalar(f, bounds=(a, b), method="bounded", options={"xatol": 1e-10 * max(1.0, abs(b - a))})
        theta = res.x if res.fun <= vals[k] else grid[k]
    else:
        res = minimize(f, np.zeros(len(basis)), method="Nelder-Mead",
                       options={"xatol": 1e-9 * scale, "fatol": 1e-12, "maxiter": 4000,
                                "initial_simplex": None})
        theta = res.x if res.fun <= f(np.zeros(len(basis))) else np.zeros(len(basis))
    P = _sym(np.linalg.inv(X_of(theta)))
    if not f(theta) <= f(np.zeros(len(basis))) or lmi_margin(A, B, P) <= 0:
        return Pc
    return P


def design_observer(A: np.ndarray, C: np.ndarray, poles: Sequence[complex] | None = None) -> np.ndarray:
    """Observer gain L (n x q) with ``A + L C`` Hurwitz (Theorem 4; eq. (observer)), via ``control.place``.

    Default poles: ``-omega0 * (2, 3, ..., n + 1)`` with ``omega0 = max(1, max |eig(A)|)`` -- real,
    distinct (``place`` needs multiplicity <= rank C) and 2x-(n+1)x faster than the plant's fastest
    mode, fast enough for the estimate to settle before the leaders' transients, slow enough not to
    dominate the macro-step limit. For the paper example (``|eig A| = 1``) this is ``{-2, -3}`` and
    gives ``L = [[-6], [-11]]`` (PAPER_NOTES, the example).
    """
    import control  # local import keeps module import light

    A = _mat(A, "A")
    n = A.shape[0]
    C = _mat(C, "C", (None, n))
    check_detectable(C, A)
    if poles is None:
        w0 = max(1.0, float(np.max(np.abs(np.linalg.eigvals(A)))))
        poles = [-w0 * (k + 2) for k in range(n)]
    pa = np.asarray(poles, dtype=complex)
    if pa.size != n:
        raise DesignError(f"observer_poles has {pa.size} entries; A + L C has n = {n} poles")
    if np.any(pa.real >= 0):
        raise DesignError(f"observer_poles {pa.tolist()} must all have negative real part")
    pp = pa.real if np.allclose(pa.imag, 0) else pa
    try:
        Kd = np.asarray(control.place(A.T, C.T, pp))  # eig(A^T - C^T Kd) = poles
    except (ValueError, TypeError, ArithmeticError, np.linalg.LinAlgError) as exc:  # impossible placements
        raise DesignError(f"observer pole placement at {pa.tolist()} failed: {exc}. "
                          "Fix: give distinct poles") from None
    L = -Kd.T
    _check_observer(A, C, L)
    return L


def _check_observer(A: np.ndarray, C: np.ndarray, L: np.ndarray) -> None:
    eig = np.linalg.eigvals(A + L @ C)
    if np.max(eig.real) >= 0:
        raise DesignError(
            f"A + L C is not Hurwitz (eigenvalues {[_fmt_eig(e) for e in eig]}); Theorem 4 needs it. "
            "Fix: give another L or observer_poles."
        )


# ---------------------------------------------------------------------------- residual sets
def theorem2_bound(P: np.ndarray, alpha: float, M: int, kappa: float, gamma_max: float,
                   lambda_min_L1: float) -> dict[str, Any]:
    """Theorem 2's residual set D1 (eq. (d)): ``||xi||^2 <= 2 lambda_max(P) M kappa gamma / (alpha lambda_min(L1))``.

    From ``V1' <= -alpha V1 + M kappa gamma`` (eq. (lyasc13)) and
    ``V1 >= lambda_min(L1) ||xi||^2 / (2 lambda_max(P))``.
    """
    lmax = float(np.linalg.eigvalsh(P)[-1])
    r2 = 2.0 * lmax * M * kappa * gamma_max / (alpha * lambda_min_L1)
    return {
        "radius_sq": r2,
        "xi_norm": math.sqrt(r2),
        "rate": alpha,
        "formula": "||xi||^2 <= 2 lambda_max(P) M kappa max_j gamma_j / (alpha lambda_min(L1))  (eq. (d))",
    }


def theorem3_bound(
    P: np.ndarray,
    alpha: float,
    kappa: float,
    phi: Sequence[float],
    tau: Sequence[float],
    beta: float,
    lambda_min_L1: float,
) -> dict[str, Any]:
    """Theorem 3's residual set D2 (eq. (d2k)) with PAPER_NOTES correction 5, and a rigorous variant.

    * ``paper``: ``||xi||^2 <= lambda_max(P) [sum_i beta^2 phi_i + M kappa / 2] / (lambda_min(L1)(alpha - rho))``,
      ``rho = min_i phi_i tau_i`` (needs ``rho < alpha``): the ball outside which ``V2' <= -rho V2``.
    * ``rigorous``: comparison lemma on ``V2' <= -rho' V2 + c``, ``c = sum beta^2 phi_i / 2 + M kappa / 4``,
      ``rho' = min(alpha, min_i phi_i tau_i)``: ``limsup V2 <= c / rho'`` and
      ``V2 >= lambda_min(L1) ||xi||^2 / (2 lambda_max(P))`` give
      ``||xi||^2 <= lambda_max(P) [sum beta^2 phi_i + M kappa / 2] / (lambda_min(L1) rho')``.
    """
    lmax = float(np.linalg.eigvalsh(P)[-1])
    phi_a = np.asarray(phi, float)
    tau_a = np.asarray(tau, float)
    M = phi_a.size
    core = float((beta**2 * phi_a).sum() + 0.5 * M * kappa)
    rho = float((phi_a * tau_a).min())
    out: dict[str, Any] = {"beta": beta, "rho": rho}
    if rho < alpha:
        r2 = lmax * core / (lambda_min_L1 * (alpha - rho))
        out["paper"] = {
            "radius_sq": r2,
            "xi_norm": math.sqrt(r2),
            "rate": rho,
            "formula": "||xi||^2 <= lambda_max(P)/(lambda_min(L1)(alpha-rho)) [sum_i beta^2 phi_i + M kappa/2], "
            "rho = min_i phi_i tau_i  (eq. (d2k), corrected)",
        }
    else:
        out["paper"] = None
        out["paper_reason"] = (f"rho = min phi_i tau_i = {rho:.4g} >= alpha = {alpha:.4g}: "
                               "Theorem 3's rate condition fails")
    rho_r = min(alpha, rho)
    r2r = lmax * core / (lambda_min_L1 * rho_r)
    out["rigorous"] = {
        "radius_sq": r2r,
        "xi_norm": math.sqrt(r2r),
        "rate": rho_r,
        "formula": "||xi||^2 <= lambda_max(P) [sum_i beta^2 phi_i + M kappa/2] "
        "/ (lambda_min(L1) min(alpha, min_i phi_i tau_i))",
    }
    return out


# ---------------------------------------------------------------------------- the Design
def _to_list(x: Any) -> Any:
    if isinstance(x, np.ndarray):
        return x.tolist()
    if isinstance(x, (np.floating, np.integer)):
        return x.item()
    if isinstance(x, dict):
        return {str(k): _to_list(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_to_list(v) for v in x]
    return x


@dataclass
class Design:
    """Everything the laws and the analysis need, from :func:`design_containment`.

    Matrices are numpy arrays; :meth:`to_dict` turns them into nested lists (JSON).
    ``bounds`` holds the residual sets of Theorems 2-4 as numbers (bounds on ``||xi||``; the distance
    of follower i to the leaders' convex hull is ``<= ||xi_i|| <= ||xi||``). ``gammas`` are the leaders'
    input bounds over all time (no margin; ``bounds["leader_inputs"]`` says how each was found),
    ``gamma_margin`` the factor of ``c2 = "auto"`` over their maximum.
    """

    law_kind: str
    A: np.ndarray
    B: np.ndarray
    C: np.ndarray | None
    P: np.ndarray
    K: np.ndarray
    Gamma: np.ndarray
    alpha: float
    lmi_margin: float
    L: np.ndarray | None
    c1: float | None
    c2: float | None
    gammas: dict[str, float]
    lambda_min_L1: float
    hull_weights: np.ndarray
    followers: list[str]
    leaders: list[str]
    kappa: float
    phi: dict[str, float]
    tau: dict[str, float]
    bounds: dict[str, Any] = field(default_factory=dict)
    notes: list[str] = field(default_factory=list)
    gammas_state: dict[str, float] = field(default_factory=dict)
    gamma_margin: float = GAMMA_MARGIN
    leader_feedback: str = "state"  # LEADER_FEEDBACK: what the leaders' u_j feed back (gammas are for it)

    @property
    def n(self) -> int:
        return int(self.A.shape[0])

    @property
    def p(self) -> int:
        return int(self.B.shape[1])

    def to_dict(self) -> dict[str, Any]:
        d = {k: _to_list(getattr(self, k)) for k in self.__dataclass_fields__}
        d["version"] = 1
        return d

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> Design:
        arr = lambda v: None if v is None else np.asarray(v, dtype=float)  # noqa: E731
        mat = lambda v: np.asarray(v, dtype=float)  # noqa: E731  # a matrix every design has
        return cls(
            law_kind=str(d["law_kind"]),
            A=mat(d["A"]), B=mat(d["B"]), C=arr(d.get("C")),
            P=mat(d["P"]), K=mat(d["K"]), Gamma=mat(d["Gamma"]),
            alpha=float(d["alpha"]), lmi_margin=float(d["lmi_margin"]),
            L=arr(d.get("L")),
            c1=None if d.get("c1") is None else float(d["c1"]),
            c2=None if d.get("c2") is None else float(d["c2"]),
            gammas={str(k): float(v) for k, v in d.get("gammas", {}).items()},
            lambda_min_L1=float(d["lambda_min_L1"]),
            hull_weights=mat(d["hull_weights"]),
            followers=[str(x) for x in d["followers"]], leaders=[str(x) for x in d["leaders"]],
            kappa=float(d["kappa"]),
            phi={str(k): float(v) for k, v in d["phi"].items()},
            tau={str(k): float(v) for k, v in d["tau"].items()},
            bounds=dict(d.get("bounds", {})),
            notes=list(d.get("notes", [])),
            gammas_state={str(k): float(v) for k, v in d.get("gammas_state", {}).items()},
            gamma_margin=float(d.get("gamma_margin", GAMMA_MARGIN)),
            # designs stored before the choice existed: the observer laws' leaders fed back their estimate
            leader_feedback=str(d.get("leader_feedback",
                                      "estimate" if str(d["law_kind"]) in OBSERVER_KINDS else "state")),
        )


def _per_follower(value: float | Mapping[str, float], followers: Sequence[str], name: str) -> dict[str, float]:
    if isinstance(value, Mapping):
        missing = [f for f in followers if f not in value]
        extra = [k for k in value if k not in followers]
        if missing or extra:
            raise DesignError(f"{name} per follower: missing {missing}, not followers {extra}; "
                              "give every follower once")
        out = {f: float(value[f]) for f in followers}
    else:
        out = {f: float(value) for f in followers}
    bad = [f for f, v in out.items() if not v > 0]
    if bad:
        raise DesignError(f"{name} must be > 0; followers {bad} have {[out[f] for f in bad]}")
    return out


def _check_model(A, B, C, law_kind: str) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """A, B, C of eq. (1) validated for ``law_kind`` (state feedback needs ``y = x``)."""
    if law_kind not in LAW_KINDS:
        raise DesignError(f"law kind {law_kind!r} is unknown; use one of {LAW_KINDS}")
    A = _mat(A, "A")
    n = A.shape[0]
    if A.shape != (n, n):
        raise DesignError(f"A has shape {A.shape}; it must be square")
    B = _mat(B, "B", (n, None))
    if C is not None:
        C = _mat(C, "C", (None, n))
    if law_kind_record(law_kind).observer:
        if C is None:
            raise DesignError(f"law {law_kind!r} needs the output matrix C (q x n); got None")
    elif C is not None and not (C.shape == (n, n) and np.allclose(C, np.eye(n))):
        raise DesignError(
            f"law {law_kind!r} is state feedback and needs y = x (C = I_{n}); got C = {C.tolist()}. "
            "Fix: use an observer law ('observer' or 'observer_adaptive') for output feedback."
        )
    return A, B, C


def _bound_for(law_kind: str) -> str:
    """The residual-set bound a law reports (and a hand-given K's P minimises): D1 or D2 (paper form)."""
    return law_kind_record(law_kind).bound


def _design_gains(A, B, P, K, Gamma, law_kind: str, rho: float, P_for_K: str, lmi_margin_min: float,
                  notes: list[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """P, K and Gamma of Theorems 1 and 3: designed (LMI (7)), or checked when given by hand."""
    n, p = B.shape
    if P is not None:
        P = _sym(_mat(P, "P", (n, n)))
        if np.linalg.eigvalsh(P)[0] <= 0:
            raise DesignError(f"given P is not positive definite (eigenvalues {np.linalg.eigvalsh(P).tolist()})")
        m = lmi_margin(A, B, P)
        if m <= 0:
            raise InfeasibleLMIError(
                f"given P violates LMI (7): lambda_max(A P + P A^T - 2 B B^T) = {-m:.4g} >= 0. "
                "Fix: give P = 'auto' (None) or a solution of (7)."
            )
        K_P, _ = gains_from_P(B, P)
        if K is None:
            K = K_P
            notes.append("P given by hand; K = -B^T P^-1")
        else:
            K = _mat(K, "K", (p, n))
            if not np.allclose(K, K_P, rtol=1e-3, atol=1e-6):
                warnings.warn(
                    f"given K = {K.tolist()} differs from -B^T P^-1 = {K_P.tolist()} of the given P; "
                    "using the given K, the bounds use the given P", DesignWarning, stacklevel=3)
            notes.append("P and K given by hand")
    elif K is not None:
        K = _mat(K, "K", (p, n))
        check_stabilizable(A, B)
        if P_for_K not in P_FOR_K:
            raise DesignError(f"P_for_K = {P_for_K!r}; use one of {P_FOR_K}")
        Pc = P_from_K(A, B, K)
        if P_for_K == "centre":
            P = Pc
            notes.append("K given by hand; P = analytic centre of {X = P^-1: B^T X = -K, X A + A^T X - 2K^TK < 0}")
        else:
            which = _bound_for(law_kind)
            P = P_minimising_bound(A, B, K, which, rho=rho, P_start=Pc)
            notes.append(f"K given by hand; P = the solution of (7) with K = -B^T P^-1 minimising the {which} bound "
                         f"(alpha = {alpha_of(A, B, P):.4g}; the analytic centre has alpha = {alpha_of(A, B, Pc):.4g})")
    else:
        P = solve_lmi(A, B, margin=lmi_margin_min)
        K, _ = gains_from_P(B, P)
        notes.append("P from solve_lmi: max-margin then analytic centre of "
                     "{A P + P A^T - 2BB^T <= -t1 I, t1 I <= P <= I}")
    KK = K.T @ K
    if Gamma is None:
        Gamma = _sym(KK)  # = P^-1 B B^T P^-1 when K = -B^T P^-1 (Theorem 3)
    else:
        Gamma = _mat(Gamma, "Gamma", (n, n))
        if not np.allclose(Gamma, Gamma.T, atol=1e-9 * max(1.0, np.abs(Gamma).max())):
            raise DesignError(f"Gamma = {Gamma.tolist()} must be symmetric (Theorem 3: Gamma = P^-1 B B^T P^-1)")
        Gamma = _sym(Gamma)
        if np.linalg.eigvalsh(Gamma)[0] < -1e-9 * max(1.0, np.abs(Gamma).max()):
            raise DesignError(f"Gamma = {Gamma.tolist()} must be positive semidefinite")
        rel = float(np.abs(Gamma - KK).max() / max(np.abs(KK).max(), 1e-300))
        if rel > 1e-3:
            warnings.warn(
                f"given Gamma differs from K^T K = P^-1 B B^T P^-1 by {rel:.2e} (relative); Theorem 3 assumes "
                "equality", DesignWarning, stacklevel=3)
        notes.append(f"Gamma given by hand (relative difference to K^T K: {rel:.2e})")
    return P, K, Gamma


def _observer_gain(A, C, L, observer: bool, observer_poles, notes: list[str]) -> np.ndarray | None:
    """L of eq. (observer) for the observer kinds: given (checked) or by pole placement."""
    if observer:
        if L is not None:
            L = _mat(L, "L", (A.shape[0], C.shape[0]))
            _check_observer(A, C, L)
            notes.append("L given by hand")
            return L
        L = design_observer(A, C, observer_poles)
        notes.append(f"L from design_observer, poles {np.linalg.eigvals(A + L @ C).tolist()}")
        return L
    if L is not None:
        notes.append("L given but unused by a state-feedback law")
    return None


def _input_analysis(name: str, A, B, Kj, x0, sig, **kw):
    """:func:`leader_input_analysis`, with a numerical failure (a K_j so large that the Lyapunov solve or an SVD
    breaks down) named as the leader's design problem rather than numpy's."""
    try:
        return leader_input_analysis(A, B, Kj, x0, sig, name=name, **kw)
    except DesignError:
        raise
    except (np.linalg.LinAlgError, ValueError, ZeroDivisionError, OverflowError) as exc:
        raise DesignError(f"leader {name}: the bound gamma_j of its input u_j = K_j x_j + w_j(t) cannot be computed "
                          f"({type(exc).__name__}: {exc}); its K_j = {np.asarray(Kj).tolist()} is too large or "
                          "ill-conditioned for [model]. Fix: a K_j of moderate size with A + B K_j Hurwitz") from exc


def _leader_bounds(A, B, C, L, leaders: Mapping[str, tuple], leader_names: list[str], estimate: bool
                   ) -> tuple[dict[str, float], dict[str, float], dict[str, Any]]:
    """gamma_j of Assumption 2 over all time (:func:`controllers.signals.leader_input_analysis`) for the
    leaders' feedback: ``u_j = K_j x_j + w_j``, or with ``estimate`` ``u_j = K_j v_j + w_j`` (the leader's
    own observer, eq. (observer)). Returns ``(gammas, gammas_state, details)``; ``gammas_state`` are the
    state-feedback bounds (no observer transient), which the macro-step advisor uses."""
    n, p = B.shape
    unknown = [k for k in leaders if k not in leader_names]
    if unknown:
        raise DesignError(f"leaders {unknown} are not leaders of the graph {leader_names}")
    gammas: dict[str, float] = {}
    gammas_state: dict[str, float] = {}
    details: dict[str, Any] = {}
    for name in leader_names:
        if name not in leaders:
            continue
        spec = tuple(leaders[name])
        Kj, sig, x0 = spec[0], spec[1], spec[2]
        v0 = spec[3] if len(spec) > 3 else None
        if not isinstance(sig, LeaderSignal):
            sig = LeaderSignal.from_spec(sig, p=p)
        Kj = _mat(Kj, f"K_{name}", (p, n))
        state = _input_analysis(name, A, B, Kj, x0, sig)
        gammas_state[name] = state.gamma
        details[name] = {"state_feedback": state.to_dict()}
        if estimate:
            est = _input_analysis(name, A, B, Kj, x0, sig, C=C, L=L, v0=v0)
            gammas[name] = est.gamma
            details[name]["observer"] = est.to_dict()
        else:
            gammas[name] = state.gamma
    return gammas, gammas_state, details


def _coupling_gains(law_kind: str, lam: float, gamma_max: float | None, c1, c2, c1_factor: float,
                    gamma_margin: float, leader_names: list[str], leaders: Mapping[str, tuple]
                    ) -> tuple[float | None, float | None]:
    """c1, c2 of Theorem 1: ``c1 >= 1/lambda_min(L1)``, ``c2 >= max_j gamma_j`` (auto: ``gamma_margin`` times it)."""
    if not law_kind_record(law_kind).fixed_gains:
        return None, None
    if c1_factor < 1.0:
        raise DesignError(f"c1_factor = {c1_factor} must be >= 1 (Theorem 1: c1 >= 1/lambda_min(L1))")
    if c1 == "auto":
        c1_v = c1_factor / lam
    else:
        c1_v = float(c1)
        if c1_v * lam < 1.0 - 1e-12:
            warnings.warn(f"c1 = {c1_v:.4g} < 1/lambda_min(L1) = {1 / lam:.4g}: Theorem 1's condition fails",
                          DesignWarning, stacklevel=3)
    if c2 == "auto":
        if gamma_max is None:
            raise DesignError(
                "c2 = 'auto' needs every leader's (K_j, signal, x0) to bound its input (Assumption 2); "
                f"got leaders {sorted(leaders)} of {leader_names}. Fix: pass `leaders` or a number for c2."
            )
        c2_v = gamma_margin * gamma_max
    else:
        c2_v = float(c2)
        # against the certified bound itself (no margin), with its stated relative accuracy
        if gamma_max is not None and c2_v < gamma_max * (1.0 - GAMMA_RTOL):
            warnings.warn(f"c2 = {c2_v:.6g} < max_j gamma_j = {gamma_max:.6g}: Theorem 1's condition fails",
                          DesignWarning, stacklevel=3)
    return c1_v, c2_v


def _residual_bounds(law_kind: str, P, alpha: float, M: int, kappa: float, gamma_max: float | None,
                     lam: float, phi: list[float], tau: list[float], observer: bool,
                     leader_feedback: str = "estimate") -> dict[str, Any]:
    """The residual sets of Theorems 1-4 as numbers (bounds on ``||xi||``)."""
    bounds: dict[str, Any] = {
        "note": "bounds on ||xi|| (xi = x_f + (L1^-1 L2 (x) I) x_l, eq. (change)); the distance of follower i "
        "to the leaders' convex hull is <= ||xi_i|| <= ||xi||",
        "lambda_max_P": float(np.linalg.eigvalsh(P)[-1]),
    }
    if gamma_max is not None:
        beta = max(gamma_max, 1.0 / lam)
        bounds["gamma_max"] = gamma_max
        bounds["theorem1"] = {"xi_norm": 0.0, "formula": "xi -> 0 asymptotically (Theorem 1, discontinuous law)"}
        bounds["theorem2_D1"] = theorem2_bound(P, alpha, M, kappa, gamma_max, lam)
        bounds["theorem3_D2"] = theorem3_bound(P, alpha, kappa, phi, tau, beta, lam)
        obs = "eq. (sdc) and the leaders' observers" if observer else "the observer laws"
        bounds["theorem4"] = {
            "xi_norm": None,
            "reason": "Theorem 4 proves uniform ultimate boundedness only. Derived here: the estimation "
            "error e = v - x obeys e' = (A + L C) e -> 0, so the estimates follow the Theorem 2 (resp. 3) "
            "network plus an exponentially vanishing input (I (x) L C) e; with V1 (resp. V2) this gives "
            "limsup ||xi|| <= the D1 (resp. D2 rigorous) bound, with gamma_j computed for the leader inputs "
            + ("u_j = K_j v_j + w_j (law.leader_feedback = 'estimate')" if leader_feedback == "estimate"
               else "u_j = K_j x_j + w_j (law.leader_feedback = 'state')") + f" ({obs}).",
            "asymptotic_xi_norm_static": bounds["theorem2_D1"]["xi_norm"],
            "asymptotic_xi_norm_adaptive": bounds["theorem3_D2"]["rigorous"]["xi_norm"],
        }
    else:
        bounds["reason"] = "leaders' (K_j, signal, x0) not given: gamma_j unknown, no residual-set numbers"
    bounds["applies"] = law_kind_record(law_kind).theorem
    return bounds


def _check_options(law_kind: str, kappa: float, gamma_margin: float, leader_feedback: str, observer: bool) -> None:
    """The scalar options of :func:`design_containment` (kappa, gamma_margin, leader_feedback) for ``law_kind``."""
    if not kappa > 0:
        raise DesignError(f"kappa = {kappa} must be > 0 (boundary-layer width of eq. (satu))")
    if not gamma_margin >= 1.0:
        raise DesignError(f"gamma_margin = {gamma_margin} must be >= 1 (c2 = gamma_margin max_j gamma_j, Theorem 1)")
    if leader_feedback not in LEADER_FEEDBACK:
        raise DesignError(f"leader_feedback = {leader_feedback!r}; use one of {LEADER_FEEDBACK}")
    if leader_feedback == "estimate" and not observer:
        raise DesignError(f"leader_feedback = 'estimate' needs an observer law; law {law_kind!r} is state feedback "
                          "(its leaders feed back x_j). Fix: leader_feedback = 'state'")


def _add_bound_details(bounds: dict[str, Any], gamma_details: dict[str, Any], law_kind: str,
                       d0: float | Mapping[str, float], followers: list[str]) -> None:
    """How each gamma_j was found and (adaptive kinds) the initial gains d0, into ``bounds``."""
    if gamma_details:
        bounds["leader_inputs"] = {
            "method": "sup over all t >= 0 of ||u_j(t)||: closed-form steady state plus the decaying transient, "
            f"certified to a relative {GAMMA_RTOL:g} (controllers.signals.leader_input_analysis); no horizon",
            **gamma_details,
        }
    d0_d = _per_follower(d0, followers, "d0") if law_kind_record(law_kind).adaptive else {}
    if d0_d:
        bounds["d0"] = d0_d


def design_containment(
    A: np.ndarray, B: np.ndarray, C: np.ndarray | None, graph: ContainmentGraph, law_kind: str, *,
    kappa: float = 0.1, phi: float | Mapping[str, float] = 0.005, tau: float | Mapping[str, float] = 5.0,
    leaders: Mapping[str, tuple] | None = None, K: np.ndarray | None = None, Gamma: np.ndarray | None = None,
    P: np.ndarray | None = None, L: np.ndarray | None = None, c1: float | str = "auto", c2: float | str = "auto",
    c1_factor: float = 1.0, gamma_margin: float = GAMMA_MARGIN, P_for_K: str = "min_bound",
    observer_poles: Sequence[complex] | None = None, lmi_margin_min: float = 1e-6,
    d0: float | Mapping[str, float] = 1.0, leader_feedback: str = "state",
) -> Design:
    """Design a containment law of the paper (Theorems 1-4) and its residual-set bounds.

    Parameters
    ----------
    A, B, C:
        Agent model eq. (1). ``C`` is used by the observer kinds (``None`` or ``I`` for state feedback).
    graph, law_kind:
        Validated :class:`ContainmentGraph` (Assumption 1); one of :data:`LAW_KINDS` (controllers.registry).
    kappa, phi, tau:
        Boundary layer width; sigma-modification ``phi_i`` and adaptation rate ``tau_i`` (scalar or
        per follower) of eq. (acons).
    leaders:
        ``{name: (K_j, signal, x0)}`` or ``(K_j, signal, x0, v0)``: leader ``u_j = K_j x_j + w_j(t)``
        (or ``K_j v_j + w_j`` for the observer kinds with ``leader_feedback = "estimate"``). Used for ``gamma_j``
        (Assumption 2, bounded over
        all ``t >= 0``: no horizon), ``c2 = "auto"`` and the bounds. May be omitted for the adaptive
        kinds with ``c2`` unused.
    K, Gamma, P, L:
        Hand-given matrices (validated): ``P`` must satisfy (7); ``K`` alone is accepted if it equals
        ``-B^T P^{-1}`` for some P solving (7); ``Gamma`` is compared with ``K^T K`` (warning if
        different); ``L`` must make ``A + L C`` Hurwitz.
    P_for_K:
        With K alone by hand, which P of that family: ``"min_bound"`` (default, :func:`P_minimising_bound`
        for the law's reported bound) or ``"centre"`` (the analytic centre of :func:`P_from_K`).
    c1, c2, gamma_margin:
        ``"auto"``: ``c1 = c1_factor / lambda_min(L1)`` (``c1_factor >= 1``), ``c2 = gamma_margin *
        max_j gamma_j`` (Theorem 1 needs ``c2 >= max_j gamma_j``; the margin, default 1.05, is a safety
        factor for model error, not needed by the certified bound); a number is checked against
        ``max_j gamma_j`` itself (warning if smaller).
    observer_poles:
        Poles of ``A + L C`` for :func:`design_observer` (default there).
    d0:
        Initial adaptive gains (only used by the advisor's a-priori estimate; stored in the bounds).
    leader_feedback:
        Observer kinds only: ``"state"`` (default; the paper's Section 6 example): a leader, which is not
        part of the containment protocol and knows its own state, applies ``u_j = K_j x_j + w_j`` (it still
        runs its observer and exchanges ``v_j``); ``"estimate"``: ``u_j = K_j v_j + w_j`` with its own
        observer estimate. ``gamma_j`` (hence ``c2 = "auto"`` and the bounds) is computed for the choice.
        State-feedback kinds always feed back the state.
    """
    A, B, C = _check_model(A, B, C, law_kind)
    observer = law_kind_record(law_kind).observer
    _check_options(law_kind, kappa, gamma_margin, leader_feedback, observer)
    notes: list[str] = []
    followers, leader_names = list(graph.followers), list(graph.leaders)
    phi_d, tau_d = _per_follower(phi, followers, "phi"), _per_follower(tau, followers, "tau")
    rho = min(phi_d[f] * tau_d[f] for f in followers)
    P, K, Gamma = _design_gains(A, B, P, K, Gamma, law_kind, rho, P_for_K, lmi_margin_min, notes)
    margin, alpha = lmi_margin(A, B, P), alpha_of(A, B, P)
    L = _observer_gain(A, C, L, observer, observer_poles, notes)
    leaders, estimate = dict(leaders or {}), leader_feedback == "estimate"
    gammas, gammas_state, gamma_details = _leader_bounds(A, B, C, L, leaders, leader_names, estimate)
    if observer:
        notes.append("leaders feed back " + ("their observer estimate: u_j = K_j v_j + w_j" if estimate else
                                             "their state: u_j = K_j x_j + w_j") + "; gamma_j for that input")
    gamma_max = max(gammas.values()) if len(gammas) == len(leader_names) and leader_names else None
    lam = graph.lambda_min_L1
    c1_v, c2_v = _coupling_gains(law_kind, lam, gamma_max, c1, c2, c1_factor, gamma_margin, leader_names, leaders)
    if c2 == "auto" and c2_v is not None:
        notes.append(f"c2 = gamma_margin * max_j gamma_j = {gamma_margin:g} * {gamma_max:.6g}")
    bounds = _residual_bounds(law_kind, P, alpha, graph.M, kappa, gamma_max, lam,
                              [phi_d[f] for f in followers], [tau_d[f] for f in followers], observer,
                              leader_feedback)
    _add_bound_details(bounds, gamma_details, law_kind, d0, followers)
    return Design(
        law_kind=law_kind, A=A, B=B, C=C, P=P, K=K, Gamma=Gamma, alpha=alpha, lmi_margin=margin, L=L,
        c1=c1_v, c2=c2_v, gammas=gammas, lambda_min_L1=lam, hull_weights=graph.hull_weights,
        followers=followers, leaders=leader_names, kappa=float(kappa), phi=phi_d, tau=tau_d,
        bounds=bounds, notes=notes, gammas_state=gammas_state, gamma_margin=float(gamma_margin),
        leader_feedback=leader_feedback if observer else "state",
    )
