"""Gains for every period of a schedule with one common Lyapunov matrix.

When the periods' own certificates P^j differ too much for the dwell-time condition of
:mod:`designer.switching`, the schedule's gains are designed together: one P for all periods,
a gain Y^j per period, and one nu (mu = 1/sqrt(nu)) for all of them,

    maximise nu  s.t.  for every j:  A P + P A' - B_j Y_j - Y_j' B_j' + alpha P
                                       + (nu/alpha) B_Wj B_Wj' <= 0,
                                     [P, (C P - D_j Y_j)'; C P - D_j Y_j, I] >= 0,
                                     [(u_max^2/rho^2) P, Y_j'; Y_j, nu I] >= 0,   P >= eps I.

V(x) = x' P^-1 x is then a certificate of every period at once, so the L-infinity bound holds
across any switching sequence (no dwell time needed), and the commanded force jumps at a switch
by at most ||(K_k - K_j) P^1/2|| sqrt(mu0 rho^2).  Solved in the scaled coordinates of
:meth:`designer.model.Model.state_scaling`; each period is certified afterwards from (P, K^j).
"""

from __future__ import annotations

import time

import cvxpy as cp
import numpy as np
from numpy.typing import NDArray

from designer.certificate import certify
from designer.lmi import INPUT_MARGIN, SolveRecord, Synthesis
from designer.model import Model

__all__ = ["common_lyapunov_gains"]

Array = NDArray[np.float64]


def common_lyapunov_gains(
    model: Model,
    selections: list[NDArray[np.bool_]],
    disturbed: list[NDArray[np.bool_]],
    alpha: float,
    *,
    rho: float,
    u_max: float,
    p_min_eig: float = 1e-7,
) -> list[Synthesis]:
    """One certified Synthesis per period, all sharing the Lyapunov matrix P."""
    t = model.state_scaling()
    n = model.n_x
    Az = model.A * t[None, :] / t[:, None]
    Cz = model.C * t[None, :]
    P = cp.Variable((n, n), symmetric=True)
    nu = cp.Variable(nonneg=True)
    Ys = []
    cons = [P >> p_min_eig * np.eye(n)]
    u2 = (INPUT_MARGIN * u_max / rho) ** 2
    for g, w in zip(selections, disturbed, strict=True):
        Bz = model.Bu[:, g] / t[:, None]
        Wz = model.Bd_all[:, w] / t[:, None]
        Dg = model.D[:, g]
        Y = cp.Variable((int(g.sum()), n))
        Ys.append(Y)
        M = Az @ P + P @ Az.T - Bz @ Y - Y.T @ Bz.T + alpha * P + (nu / alpha) * (Wz @ Wz.T)
        cons.append((M + M.T) / 2 << 0)
        out = cp.bmat([[P, (Cz @ P - Dg @ Y).T], [Cz @ P - Dg @ Y, np.eye(Cz.shape[0])]])
        cons.append((out + out.T) / 2 >> 0)
        inp = cp.bmat([[u2 * P, Y.T], [Y, nu * np.eye(int(g.sum()))]])
        cons.append((inp + inp.T) / 2 >> 0)
    prob = cp.Problem(cp.Maximize(nu), cons)
    t0 = time.perf_counter()
    used, status = "", "not solved"
    # CVXOPT is the accurate one on these scaled LMIs (designer-notes.md); Clarabel is the
    # fallback when CVXOPT stops on a numerical error.
    for name in (cp.CVXOPT, cp.CLARABEL, cp.SCS):
        try:
            prob.solve(solver=name)
        except cp.error.SolverError:
            status = f"{name} failed"
            continue
        used, status = name, prob.status or "unknown"
        if P.value is not None:
            break
    wall = time.perf_counter() - t0
    iters = int(getattr(prob.solver_stats, "num_iters", 0) or 0) if used else 0
    record = SolveRecord("common_lyapunov", used or "none", status, iters, 1e-7, wall)
    if P.value is None:
        raise RuntimeError(f"the common-Lyapunov SDP returned no point (status {status})")
    Px = t[:, None] * P.value * t[None, :]
    Px = 0.5 * (Px + Px.T)
    out: list[Synthesis] = []
    for g, w, Y in zip(selections, disturbed, Ys, strict=True):
        Yx = np.zeros((model.n_u, n))
        Yx[g, :] = Y.value * t[None, :]
        K = np.linalg.solve(Px, Yx.T).T
        cert = certify(model, g, w, alpha, Px, K, rho=rho, u_max=u_max)
        out.append(Synthesis(
            inputs=g, disturbed=w, alpha=float(alpha), P=Px, Y=Yx, K=K, mu=cert.mu,
            mu0=cert.mu0, mu1=cert.mu1, lmi_max_eig=cert.lmi_max_eig,
            certified=cert.certified, record=record,
            mu_solver=float(1 / np.sqrt(nu.value)) if nu.value and nu.value > 0 else np.inf,
            input_active=False, input_ratio=cert.input_ratio, reason=cert.reason,
        ))
    return out
