"""Leaders' exogenous inputs ``w_j(t)`` and the bound ``gamma_j`` of Assumption 2.

A leader applies ``u_j = K_j x_j + w_j(t)`` (paper, Section 6: ``u7 = -[0 2] x7 + 4 sin(2t)``,
``u8 = -[1 3] x8 + 2 cos(t)``). ``w_j`` is a finite sum of sinusoids and constants, each term
written internally as ``a_k sin(omega_k t + phi_k)`` (cos: phase + pi/2; const: omega 0, phase
pi/2), so evaluation is one loop over precomputed tuples.
"""
from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from .errors import DesignError

__all__ = ["SignalTerm", "LeaderSignal", "InputBound", "leader_input_analysis", "leader_input_bound"]

_KINDS = ("sin", "cos", "const")


@dataclass(frozen=True)
class SignalTerm:
    """One term of ``w_j(t)``: ``amplitude * sin|cos(omega t + phase)`` or a constant ``amplitude``."""

    kind: str
    amplitude: float | Sequence[float] | np.ndarray
    omega: float = 0.0
    phase: float = 0.0

    def __post_init__(self) -> None:
        if self.kind not in _KINDS:
            raise DesignError(f"signal term kind {self.kind!r} is unknown; use one of {_KINDS}")
        if not (math.isfinite(self.omega) and math.isfinite(self.phase)):
            raise DesignError(f"signal term {self!r}: omega and phase must be finite")

    def amplitude_vector(self, p: int) -> np.ndarray:
        a = np.atleast_1d(np.asarray(self.amplitude, dtype=float)).ravel()
        if a.size == 1:
            a = np.full(p, a[0])  # a scalar amplitude acts on every input channel
        if a.size != p:
            raise DesignError(f"signal term amplitude {a.tolist()} has length {a.size}; the input has p = {p}")
        return a

    def to_dict(self) -> dict[str, Any]:
        a = self.amplitude
        a = np.asarray(a, dtype=float).tolist() if not isinstance(a, (int, float)) else float(a)
        return {"kind": self.kind, "amplitude": a, "omega": float(self.omega), "phase": float(self.phase)}


@dataclass
class LeaderSignal:
    """``w_j(t) = sum_k a_k sin(omega_k t + phi_k)`` in R^p (leader input of Section 6).

    Examples
    --------
    >>> w = LeaderSignal([SignalTerm("sin", 4.0, 2.0)], p=1)
    >>> float(w(math.pi / 4)[0])
    4.0
    """

    terms: Sequence[SignalTerm]
    p: int = 1
    _amps: np.ndarray = field(init=False, repr=False)
    _om: tuple[float, ...] = field(init=False, repr=False)
    _ph: tuple[float, ...] = field(init=False, repr=False)

    def __post_init__(self) -> None:
        self.terms = tuple(t if isinstance(t, SignalTerm) else SignalTerm(**t) for t in self.terms)
        amps, om, ph = [], [], []
        for t in self.terms:
            amps.append(t.amplitude_vector(self.p))
            if t.kind == "sin":
                om.append(float(t.omega))
                ph.append(float(t.phase))
            elif t.kind == "cos":
                om.append(float(t.omega))
                ph.append(float(t.phase) + 0.5 * math.pi)
            else:  # const: a * sin(pi/2)
                om.append(0.0)
                ph.append(0.5 * math.pi)
        self._amps = np.array(amps, dtype=float).reshape(len(amps), self.p)
        self._om = tuple(om)
        self._ph = tuple(ph)
        # hot-path data: one (omega, phase, amplitude-row) tuple per term; p == 1 uses floats
        self._scalar_terms = tuple((o, f, float(a[0])) for o, f, a in zip(om, ph, self._amps, strict=True))
        self._rows = tuple((o, f, tuple(a.tolist())) for o, f, a in zip(om, ph, self._amps, strict=True))

    @classmethod
    def from_spec(cls, spec: Iterable[Mapping[str, Any] | SignalTerm], p: int = 1) -> LeaderSignal:
        """From ``[{kind, amplitude, omega, phase}, ...]`` (the scenario's ``input`` list)."""
        return cls([s if isinstance(s, SignalTerm) else SignalTerm(**dict(s)) for s in spec], p=p)

    def to_spec(self) -> list[dict[str, Any]]:
        return [t.to_dict() for t in self.terms]

    def scalar(self, t: float) -> float:
        """``w(t)`` for ``p == 1`` as a float (hot path of the leader laws)."""
        s = 0.0
        for om, ph, a in self._scalar_terms:
            s += a * math.sin(om * t + ph)
        return s

    def values(self, t: float) -> tuple[float, ...]:
        """``w(t)`` as a tuple of p floats (the laws' float arithmetic)."""
        if self.p == 1:
            return (self.scalar(t),)
        out = [0.0] * self.p
        for om, ph, a in self._rows:
            s = math.sin(om * t + ph)
            out = [o + ai * s for o, ai in zip(out, a, strict=True)]
        return tuple(out)

    def __call__(self, t: float) -> np.ndarray:
        """``w(t)`` as a new array of length p."""
        return np.array(self.values(t))

    def sup_norm_bound(self) -> float:
        """``sum_k ||a_k||`` >= ``sup_t ||w(t)||`` (triangle inequality)."""
        return float(sum(math.sqrt(float(a @ a)) for a in self._amps))

    def max_omega(self) -> float:
        return max(self._om, default=0.0)

    def samples(self) -> tuple[np.ndarray, np.ndarray] | None:
        """``(times, values)`` for a signal known only by samples (e.g. from a vendor's FMU run), else
        ``None``: an analytic sum of sinusoids, whose bound :func:`leader_input_analysis` derives exactly."""
        return None


@dataclass(frozen=True)
class InputBound:
    """``gamma_j >= sup_{t >= 0} ||u_j(t)||`` of one leader (Assumption 2) and how it was found.

    ``steady``: bound of the steady-state part (exact for one sinusoid per channel); ``peak`` and
    ``t_peak``: the largest ``||u_j||`` found on ``[0, t_settle]`` (a value the input reaches);
    ``t_settle``: after it the decaying transient is below ``tail`` (a Lyapunov bound), so
    ``||u_j(t)|| <= steady + tail`` for ``t >= t_settle``; ``gamma``: the certified bound, at most
    ``rtol`` (relative) above ``max(peak, steady + tail)``.
    """

    gamma: float
    steady: float
    peak: float
    t_peak: float
    t_settle: float
    tail: float
    rtol: float

    def to_dict(self) -> dict[str, float]:
        return {k: float(getattr(self, k)) for k in self.__dataclass_fields__}


def _sampled_input_estimate(Acl, Bw, Ku, z0, times: np.ndarray, W: np.ndarray, rtol: float) -> InputBound:
    """``max_k ||u_j(t_k)||`` over a sampled ``w_j`` (input held over each sample interval, the loop
    stepped exactly): an estimate over the samples' span, not a bound over all time (no closed form
    exists for an arbitrary signal); the design says so where such a signal is used."""
    import scipy.linalg as sla  # design-time only: a node process never loads scipy (its ZOH maps come in CONFIG)

    times = np.asarray(times, float)
    W = np.asarray(W, float).reshape(len(times), -1)
    nz = Acl.shape[0]
    u = np.empty(len(times))
    z = np.asarray(z0, float).copy()
    h_prev, Ad, Bd = None, None, None
    for k in range(len(times)):
        uk = Ku @ z + W[k]
        u[k] = math.sqrt(float(uk @ uk))
        if k + 1 < len(times):
            h = float(times[k + 1] - times[k])
            if h != h_prev:  # the ZOH pair of the interval, computed once per distinct step
                M = sla.expm(np.block([[Acl, Bw], [np.zeros((Bw.shape[1], nz + Bw.shape[1]))]]) * h)
                Ad, Bd, h_prev = M[:nz, :nz], M[:nz, nz:], h
            z = Ad @ z + Bd @ W[k]
    k_peak = int(np.argmax(u)) if len(u) else 0
    peak = float(u[k_peak]) if len(u) else 0.0
    span = float(times[-1]) if len(times) else 0.0
    return InputBound(gamma=peak, steady=float("nan"), peak=peak, t_peak=float(times[k_peak]) if len(u) else 0.0,
                      t_settle=span, tail=float("nan"), rtol=rtol)


def _leader_closed_loop(A, B, K_j, x0, C, L, v0):
    """``(Acl, Bw, Ku, z0)``: the leader (and its observer) ``z' = Acl z + Bw w``, ``u = Ku z + w``."""
    A = np.atleast_2d(np.asarray(A, float))
    B = np.asarray(B, float).reshape(A.shape[0], -1)
    n, p = B.shape
    K_j = np.asarray(K_j, float).reshape(p, n)
    x0 = np.asarray(x0, float).ravel()
    if C is not None and L is not None:
        C = np.atleast_2d(np.asarray(C, float))
        L = np.asarray(L, float).reshape(n, C.shape[0])
        v0 = np.zeros(n) if v0 is None else np.asarray(v0, float).ravel()
        # z = [x; v]:  x' = A x + B (K v + w),  v' = (A + L C + B K) v - L C x + B w
        Acl = np.block([[A, B @ K_j], [-L @ C, A + L @ C + B @ K_j]])
        return Acl, np.vstack([B, B]), np.hstack([np.zeros((p, n)), K_j]), np.concatenate([x0, v0])
    return A + B @ K_j, B, K_j, x0


def _observable_part(Acl, Bw, Ku, z0):
    """The part of the loop that ``u`` sees (Kalman decomposition): modes unobservable from ``Ku``
    never reach ``u``, so a leader whose own state diverges along them still has a bounded input."""
    nz = Acl.shape[0]
    Obs = np.vstack([Ku @ np.linalg.matrix_power(Acl, k) for k in range(nz)])
    _, sv, vh = np.linalg.svd(Obs)
    tol = max(Obs.shape) * np.finfo(float).eps * (sv[0] if sv.size else 0.0)
    T = vh[: int((sv > tol).sum())]
    return T @ Acl @ T.T, T @ Bw, Ku @ T.T, T @ z0


def leader_input_analysis(
    A: np.ndarray,
    B: np.ndarray,
    K_j: np.ndarray,
    x0: np.ndarray,
    signal: LeaderSignal,
    *,
    C: np.ndarray | None = None,
    L: np.ndarray | None = None,
    v0: np.ndarray | None = None,
    rtol: float = 1e-6,
    name: str = "",
) -> InputBound:
    """A bound ``gamma_j`` of ``||u_j(t)||`` over all ``t >= 0`` (Assumption 2), independent of any horizon.

    The leader applies ``u_j = K_j x_j + w_j(t)`` (scenario ``law.leader_feedback = "state"``, and every
    leader of the state-feedback laws); with ``C`` and ``L`` given, ``u_j = K_j v_j + w_j`` with its own
    observer, eq. (observer) (``"estimate"``): the design calls this for the feedback chosen. So
    ``z' = Acl z + Bw w``, ``u = Ku z + w`` is linear and its solution is
    known in closed form: ``u(t) = u_ss(t) + Ku e^{Acl t} (z0 - z_ss(0))``, where the steady state of each
    term ``a sin(omega t + phi)`` of ``w`` is ``Im(H(i omega) a e^{i(omega t + phi)})`` with
    ``H(s) = I + Ku (s I - Acl)^{-1} Bw`` (only the part of the loop observable from ``u`` is used; it
    must be Hurwitz, else ``u_j`` grows without bound and no ``gamma_j`` exists).

    * ``t >= t_settle``: ``||u|| <= steady + tail``, ``steady`` the sum of the terms' amplitudes
      ``sigma_max([Re c, Im c])`` (one sinusoid: exactly its amplitude) and ``tail`` the Lyapunov bound
      ``||Ku Q^{-1/2}|| sqrt(zeta^T Q zeta)`` of the transient ``zeta(t_settle)`` (``Acl^T Q + Q Acl = -I``),
      with ``t_settle`` the first time ``tail <= rtol * steady``;
    * ``[0, t_settle]``: the maximum of ``||u||`` on a grid, refined by bisection of every interval whose
      Lipschitz bound (``|d/dt ||u||| <= sum omega |c| + ||Ku Acl Q^{-1/2}|| sqrt(zeta0^T Q zeta0)``) could
      exceed the best value found by more than ``rtol``: the result is certified, not sampled.
    """
    import scipy.linalg as sla  # design-time only: a node process never loads scipy (its ZOH maps come in CONFIG)

    Acl, Bw, Ku, z0 = _leader_closed_loop(A, B, K_j, x0, C, L, v0)
    who = f"leader {name}: " if name else ""
    table = signal.samples()
    if table is not None:
        return _sampled_input_estimate(Acl, Bw, Ku, z0, *table, rtol=rtol)
    Ar, Br, Kr, zr0 = _observable_part(Acl, Bw, Ku, z0)
    r = Ar.shape[0]
    if r and np.linalg.eigvals(Ar).real.max() >= 0:
        eig = np.linalg.eigvals(Ar)
        raise DesignError(
            f"{who}the input u_j = K_j {'v' if C is not None and L is not None else 'x'}_j + w_j(t) grows without "
            "bound: its closed loop has the mode(s) "
            f"{[complex(e) for e in eig[eig.real >= 0]]} seen by u_j, so no bound gamma_j over all time exists "
            "(Assumption 2). Fix: choose K_j with A + B K_j Hurwitz.")
    const, terms, zss0 = _steady_state(signal, Ar, Br, Kr)
    amp = [float(np.linalg.norm(np.column_stack([c.real, c.imag]), 2)) for _, c in terms]
    steady = float(np.linalg.norm(const)) + sum(amp)
    zeta0 = zr0 - zss0
    if r == 0 or not np.any(zeta0):
        return InputBound(steady, steady, steady, 0.0, 0.0, 0.0, rtol)
    Q = sla.solve_continuous_lyapunov(Ar.T, -np.eye(r))
    Q = 0.5 * (Q + Q.T)
    lq, Vq = np.linalg.eigh(Q)
    Qmh = Vq @ np.diag(lq ** -0.5) @ Vq.T  # Q^{-1/2}
    gain_u, gain_du = np.linalg.norm(Kr @ Qmh, 2), np.linalg.norm(Kr @ Ar @ Qmh, 2)
    lip = sum(om * a for (om, _), a in zip(terms, amp, strict=True)) + gain_du * math.sqrt(float(zeta0 @ Q @ zeta0))

    def u_at(ts: np.ndarray, zetas: np.ndarray) -> np.ndarray:
        """||u(t)|| at times ts with the transient states zetas (r x len(ts))."""
        U = (Kr @ zetas).T + const
        for om, c in terms:
            U = U + (np.exp(1j * om * ts)[:, None] * c[None, :]).imag
        return np.sqrt((U * U).sum(axis=1))

    gamma, best, t_best, t_settle, tail = _certified_sup(u_at, Ar, Q, zeta0, terms, steady, float(gain_u), lip, Kr,
                                                         rtol)
    return InputBound(gamma, steady, best, t_best, t_settle, tail, rtol)


def _steady_state(signal: LeaderSignal, Ar: np.ndarray, Br: np.ndarray, Kr: np.ndarray
                  ) -> tuple[np.ndarray, list[tuple[float, np.ndarray]], np.ndarray]:
    """The steady state of ``u`` under ``w``'s terms: ``(const, [(omega, c)], z_ss(0))`` with
    ``u_ss = sum Im(c e^{i omega t}) + const`` (constant terms add up to one vector)."""
    p, r = Kr.shape[0], Ar.shape[0]
    const = np.zeros(p)
    terms = []  # (omega, c) with u_ss = sum Im(c e^{i omega t}) + const
    zss0 = np.zeros(r)
    for om, ph, a in zip(signal._om, signal._ph, signal._amps, strict=True):
        G = np.linalg.solve(1j * om * np.eye(r) - Ar, Br.astype(complex)) if r else np.zeros((0, p))
        c = (Kr @ G + np.eye(p)) @ a * np.exp(1j * ph)
        zss0 = zss0 + (G @ a * np.exp(1j * ph)).imag
        if om == 0.0:
            const = const + c.imag
        else:
            terms.append((om, c))
    return const, terms, zss0


def _certified_sup(u_at, Ar: np.ndarray, Q: np.ndarray, zeta0: np.ndarray, terms, steady: float, gain_u: float,
                   lip: float, Kr: np.ndarray, rtol: float) -> tuple[float, float, float, float, float]:
    """``(gamma, best, t_best, t_settle, tail)`` of :func:`leader_input_analysis`: march the transient until
    its tail bound is negligible, then certify the maximum of ``||u||`` on ``[0, t_settle]``."""
    import scipy.linalg as sla

    fast = max(max((om for om, _ in terms), default=0.0), float(np.abs(np.linalg.eigvals(Ar)).max()), 1e-3)
    dt = 2.0 * math.pi / (64.0 * fast)
    E = sla.expm(Ar * dt)
    # march the transient until its tail bound is negligible (capped: a very slow leader just keeps the cap)
    eps = rtol * max(steady, float(np.linalg.norm(Kr @ zeta0)), 1e-300)
    zs, z = [zeta0], zeta0
    for _ in range(2_000_000):
        if gain_u * math.sqrt(max(float(z @ Q @ z), 0.0)) <= eps:
            break
        z = E @ z
        zs.append(z)
    t_settle = (len(zs) - 1) * dt
    tail = gain_u * math.sqrt(max(float(z @ Q @ z), 0.0))
    Z = np.array(zs).T
    ts = np.arange(Z.shape[1]) * dt
    f = u_at(ts, Z)
    k = int(np.argmax(f))
    best, t_best = float(f[k]), float(ts[k])
    # certify the maximum on [0, t_settle]: bisect intervals whose Lipschitz bound may beat `best`
    lo_t, lo_z, fa, fb = ts[:-1], Z[:, :-1], f[:-1], f[1:]
    width = dt
    while lo_t.size:
        upper = 0.5 * (fa + fb) + 0.5 * lip * width
        keep = upper > best * (1.0 + rtol)
        if not keep.any():
            break
        lo_t, lo_z, fa, fb = lo_t[keep], lo_z[:, keep], fa[keep], fb[keep]
        width *= 0.5
        mid_z = sla.expm(Ar * width) @ lo_z
        fm = u_at(lo_t + width, mid_z)
        k = int(np.argmax(fm))
        if fm[k] > best:
            best, t_best = float(fm[k]), float(lo_t[k] + width)
        lo_t, lo_z = np.concatenate([lo_t, lo_t + width]), np.hstack([lo_z, mid_z])
        fa, fb = np.concatenate([fa, fm]), np.concatenate([fm, fb])
        if width < 1e-12 * max(dt, 1.0):
            break
    gamma = max(best * (1.0 + rtol), steady + tail)
    return gamma, best, t_best, t_settle, tail


def leader_input_bound(
    A: np.ndarray,
    B: np.ndarray,
    K_j: np.ndarray,
    x0: np.ndarray,
    signal: LeaderSignal,
    *,
    C: np.ndarray | None = None,
    L: np.ndarray | None = None,
    v0: np.ndarray | None = None,
    rtol: float = 1e-6,
) -> float:
    """``gamma_j``: a bound of ``||u_j(t)||`` over all ``t >= 0`` (:func:`leader_input_analysis`)."""
    return leader_input_analysis(A, B, K_j, x0, signal, C=C, L=L, v0=v0, rtol=rtol).gamma
