"""Switching between the gains of a cyclic schedule: a dwell-time certificate and a simulation.

Each period's design certifies, with V_j(x) = x' P_j^-1 x, dV_j/dt <= -alpha_j (V_j - c_j)
for c_j = mu0_j rho^2 and ||p||^2 <= mu1_j V_j.  At a switch j -> k,
V_k(x) <= lambda_jk V_j(x) with lambda_jk = lambda_max(P_j^1/2 P_k^-1 P_j^1/2).  So if V_j is at
most e_j at the end of period j, then during period k (length tau_k)

    V_k(t) <= c_k + max(0, lambda_jk e_j - c_k) exp(-alpha_k t),

whose value at t = tau_k is e_k.  Around the cycle this is a monotone piecewise-affine map of
the end levels; it has a fixed point exactly when the product of lambda_jk exp(-alpha_k tau_k)
over the steps where the jump matters is below one (the dwell-time condition), and iterating it
from the levels c converges to that fixed point from below.  A trajectory from x0 = 0 stays
below the fixed-point levels (V starts at 0), so the switched loop satisfies, for all t,

    ||p(t)|| <= rho * mu_sw,   mu_sw = max_k sqrt(mu1_k max(c_k, lambda_jk e_j)) / rho.

The same levels bound the jump of the commanded force at a switch:
||(K_k - K_j) x|| <= sqrt(e_j lambda_max(P_j^1/2 (K_k - K_j)'(K_k - K_j) P_j^1/2)).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray

from designer.model import Model

__all__ = ["SwitchingReport", "check_switching", "simulate_schedule"]

Array = NDArray[np.float64]
MAX_ITER = 100_000


@dataclass(frozen=True)
class PeriodGains:
    """What the switching analysis needs of one period."""

    gamma: NDArray[np.bool_]
    disturbed: NDArray[np.bool_]
    K: Array
    P: Array
    alpha: float
    mu0: float
    mu1: float


@dataclass
class SwitchingReport:
    """Outcome of the dwell-time certificate and the simulation across every switch."""

    stable: bool
    mu_switched: float
    mu_periods: list[float]
    jump_factor: list[float]
    end_levels: list[float]
    force_jump_bound_N: list[float]
    sim_max_p_over_rho: float = float("nan")
    sim_max_force_jump_N: float = float("nan")
    sim_ok: bool = False
    reason: str = ""
    details: dict[str, object] = field(default_factory=dict)

    def as_dict(self) -> dict[str, object]:
        return {
            "stable": self.stable,
            "mu_switched": self.mu_switched,
            "mu_periods": self.mu_periods,
            "jump_factor": self.jump_factor,
            "end_levels": self.end_levels,
            "force_jump_bound_N": self.force_jump_bound_N,
            "sim_max_p_over_rho": self.sim_max_p_over_rho,
            "sim_max_force_jump_N": self.sim_max_force_jump_N,
            "sim_ok": self.sim_ok,
            "reason": self.reason,
        }


def _psd_sqrt(P: Array) -> Array:
    w, V = np.linalg.eigh((P + P.T) / 2)
    return (V * np.sqrt(np.clip(w, 0, None))) @ V.T


def check_switching(
    periods: list[PeriodGains], dwell_s: list[float], rho: float
) -> SwitchingReport:
    """Dwell-time certificate of a cyclic schedule (periods in the order they run)."""
    T = len(periods)
    c = [p.mu0 * rho**2 for p in periods]
    mu_alone = [float(np.sqrt(p.mu0 * p.mu1)) for p in periods]
    if T == 1:
        return SwitchingReport(True, mu_alone[0], mu_alone, [1.0], c, [0.0])
    lam = []
    jump = []
    for k in range(T):
        j = (k - 1) % T
        Sj = _psd_sqrt(periods[j].P)
        Pk_inv = np.linalg.inv(periods[k].P)
        lam.append(float(np.linalg.eigvalsh(Sj @ Pk_inv @ Sj).max()))
        dK = periods[k].K - periods[j].K
        jump.append(float(np.linalg.eigvalsh(Sj @ dK.T @ dK @ Sj).max()))
    e = list(c)
    for _ in range(MAX_ITER):
        new = list(e)
        for k in range(T):
            j = (k - 1) % T
            start = lam[k] * new[j]
            new[k] = c[k] + max(0.0, start - c[k]) * np.exp(-periods[k].alpha * dwell_s[k])
        if max(abs(a - b) / max(abs(b), 1e-300) for a, b in zip(new, e, strict=True)) < 1e-12:
            e = new
            break
        if max(new) > 1e12 * max(c):
            return SwitchingReport(
                False, float("inf"), mu_alone, lam, new, [float("inf")] * T,
                reason="the dwell-time condition fails: the Lyapunov levels grow around the "
                "cycle (lengthen the periods or use gains with a common certificate)",
            )
        e = new
    else:
        return SwitchingReport(False, float("inf"), mu_alone, lam, e, [float("inf")] * T,
                               reason="the level iteration did not converge")
    peak = []
    force_jump = []
    for k in range(T):
        j = (k - 1) % T
        level = max(c[k], lam[k] * e[j])
        peak.append(float(np.sqrt(periods[k].mu1 * level)) / rho)
        force_jump.append(float(np.sqrt(e[j] * jump[k])))
    return SwitchingReport(True, max(peak), mu_alone, lam, e, force_jump)


def simulate_schedule(
    model: Model,
    periods: list[PeriodGains],
    dwell_s: list[float],
    *,
    amplitude: float,
    omega: float,
    cycles: int = 3,
    dt: float = 5e-3,
) -> dict[str, Array]:
    """The switched closed loop under d = amplitude cos(omega t), across every switch.

    Exact discretisation of each period's closed loop with the disturbance held constant over
    ``dt`` (zero-order hold: relative error O(omega dt), 5e-4 at the defaults).  Returns the time,
    ||p(t)||, ||d(t)||, the largest force jump at a switch, and the active period index.
    """
    n = model.n_x
    steps_per = [max(1, round(d / dt)) for d in dwell_s]
    disc = []
    for p in periods:
        Acl = model.A - model.Bu @ p.K
        Bw = model.Bu[:, p.disturbed]
        M = np.zeros((n + Bw.shape[1], n + Bw.shape[1]))
        M[:n, :n] = Acl
        M[:n, n:] = Bw
        E = sla.expm(M * dt)
        Cp = model.C - model.D @ p.K
        disc.append((E[:n, :n], E[:n, n:], Cp))
    total = sum(steps_per) * cycles
    ts = np.arange(total) * dt
    idx = np.tile(np.repeat(np.arange(len(periods)), steps_per), cycles)
    cos = amplitude * np.cos(omega * ts)
    pn = np.zeros(total)
    dn = np.zeros(total)
    x = np.zeros(n)
    max_jump = 0.0
    prev_K = None
    start = 0
    for _ in range(cycles):
        for k, p in enumerate(periods):
            Ad, Bd, Cp = disc[k]
            if prev_K is not None:
                max_jump = max(max_jump, float(np.abs((p.K - prev_K) @ x).max()))
            prev_K = p.K
            m, nd = steps_per[k], int(p.disturbed.sum())
            # every disturbance channel carries the same cos, so Bd d = (Bd 1) a cos(omega t)
            b = Bd @ np.ones(nd)
            X = np.empty((m, n))
            for i in range(m):
                X[i] = x
                x = Ad @ x + b * cos[start + i]
            pn[start:start + m] = np.linalg.norm(X @ Cp.T, axis=1)
            dn[start:start + m] = np.abs(cos[start:start + m]) * np.sqrt(nd)
            start += m
    return {
        "t": ts,
        "p_norm": pn,
        "d_norm": dn,
        "period": idx,
        "max_force_jump_N": np.asarray(max_jump),
    }
