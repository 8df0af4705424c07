"""Method B: the paper's Approach 1 - relax Gamma to [0, 1], successive convex approximation.

At a fixed decay rate alpha (``design.alpha``, else the paper's Scenario B value 0.104) and
with mu0 = 1 (exact by the scale invariance (P, Y, mu0, mu1) -> (sP, sY, mu0/s, s mu1) of the
LMIs, for every fixed Gamma; mu^2 = mu1 then), the relaxed problem is

    L* = min  mu1 + w sum(g)   over P, Y, Gamma = diag(g), 0 <= g <= 1, mu1
         s.t. [A P + P A' + alpha P - B Gamma Y - Y' Gamma B',  Bd(Gamma); . , -alpha I] <= 0,
              [P - eps I, (C P - D Gamma Y)'; C P - D Gamma Y, mu1 I] >= 0,
              [(u_max^2/rho^2) P, Y'; Y, I] >= 0,

with Bd(Gamma) = B Gamma under the ``actuator`` disturbance model (the force error of a
partly-on ESA is partly present) and the full Bd under ``external``.  The input LMI is the
paper's, on Y itself: without it the relaxation is empty of information, because g_i -> 0
with Y_i -> inf leaves every product Gamma Y unchanged (measured: L -> 1e-8 with all g_i -> 0
on a 3-ESA chain under the actuator model).  Both bilinear terms are of the form
s (U V' + V U'), which the paper splits as

    s (U V' + V U') = 1/2 (U + s V)(U + s V)' - 1/2 (U - s V)(U - s V)'

(for the decay term U = B Gamma, V = Y', s = -1: the paper's P(Gamma, Y) - H(Gamma, Y); for
the output term U = [0; D Gamma], V = [Y'; 0], s = +1).  The convex square enters through a
Schur complement; the concave one is replaced by its linearisation at the previous iterate,
a global over-estimator, so every SCA subproblem is a restriction of the relaxed problem: its
optimum L_u,k is feasible for the relaxation, L_u,k >= L*, and L_u,k does not increase (the
previous point stays feasible).  The SCA therefore gives an UPPER bound L_u* on the relaxed
L*; it proves no lower bound on L* or on the binary optimum.  Iterations stop, as in the
paper's Algorithm 1, when |L_k - L_{k-1}| < sca_tol (absolute) or at sca_max_iter.  On the
paper's data L ~ 5e-3, so the default sca_tol = 1e-2 stops after the second subproblem;
measured, further iterations only shrink every g_i by ~1.5 % each (L: 6.64e-3, 4.59e-3,
4.52e-3, 4.45e-3, 4.39e-3, 4.32e-3) and keep the ranking (1, 2, 3, 4, 6, 7, 5, 8): the
relaxation drifts along a direction where Gamma shrinks and Y grows until the input LMI on Y
binds.  The relaxation keeps the 2-norm input LMI even when ``per_actuator_limit`` is set
(it only ranks); the recovered selection is certified with the configured bound.

Binary recovery (the paper's slicing): rank g decreasing and add ESAs until the certified
mu^2 <= target_mu2 (every candidate certified by :func:`designer.lmi.synthesize`); the
">= 0.5" rule's selection is certified and reported too.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import cvxpy as cp
import numpy as np
from numpy.typing import NDArray

from designer.config import Config
from designer.exceptions import InfeasibleDesign
from designer.lmi import (
    MethodResult,
    SolveRecord,
    Synthesis,
    available_actuators,
    synthesize,
)
from designer.model import Model
from designer.solvers.affine_sdp import solve_affine_sdp
from designer.solvers.cvxpy_model import STATUS_MAP

__all__ = ["PAPER_ALPHA_B", "SCAResult", "method_b", "sca_relaxation"]

Array = NDArray[np.float64]
Progress = Callable[[str], None] | None

# The paper's Scenario B decay rate (Table I).
PAPER_ALPHA_B = 0.104
SQRT_HALF = float(np.sqrt(0.5))


class SCAResult:
    """The relaxation's outcome: relaxed Gamma, the SCA history and its records."""

    def __init__(
        self, gamma: Array, mu2: float, objective: float, history: list[float],
        records: list[SolveRecord], converged: bool, P: Array | None, Y: Array | None,
    ) -> None:
        self.P = P  # the last iterate, scaled coordinates, mu0 = 1
        self.Y = Y
        self.gamma = gamma
        self.mu2 = mu2
        self.objective = objective
        self.history = history
        self.records = records
        self.converged = converged


def _sca_problem(
    Az: Array, Bz: Array, Bdz: Array | None, Cz: Array, D: Array, alpha: float, eps: float,
    weight: float, allowed: NDArray[np.bool_], u2_over_rho2: float, g0: Array, Y0: Array,
) -> tuple[cp.Problem, dict[str, cp.Variable]]:
    """The convexified subproblem linearised at (g0, Y0).

    Built afresh per iteration with the point as constants: cvxpy 1.9's parametrised (DPP)
    canonicalisation of this problem raised inside its COO backend at n_x = 32.
    """
    n, m = Bz.shape
    n_p = Cz.shape[0]
    P = cp.Variable((n, n), symmetric=True)
    Y = cp.Variable((m, n))
    g = cp.Variable(m)
    mu1 = cp.Variable(nonneg=True)
    G = cp.diag(g)
    # linearisation points of the concave parts and their outer products
    Wd0, Wo0 = _points(Bz, D, n_p, g0, Y0)
    Kd0 = Wd0 @ Wd0.T
    Ko0 = Wo0 @ Wo0.T

    # decay: s = -1, U = B Gamma, V = Y': convex W_c = B Gamma - Y', concave W_v = B Gamma + Y'
    Wc = Bz @ G - Y.T
    Wv = Bz @ G + Y.T
    lin_d = Wd0 @ Wv.T + Wv @ Wd0.T - Kd0
    top = -(Az @ P + P @ Az.T + alpha * P) + 0.5 * lin_d
    Bd = Bz @ G if Bdz is None else Bdz
    n_d = Bd.shape[1]
    decay = cp.bmat([
        [top, -Bd, SQRT_HALF * Wc],
        [-Bd.T, alpha * np.eye(n_d), np.zeros((n_d, m))],
        [SQRT_HALF * Wc.T, np.zeros((m, n_d)), np.eye(m)],
    ])
    # output: s = +1, U = [0; D Gamma], V = [Y'; 0]
    U = cp.vstack([np.zeros((n, m)), D @ G])
    V = cp.vstack([Y.T, np.zeros((n_p, m))])
    Woc = U + V
    Wov = U - V
    lin_o = Wo0 @ Wov.T + Wov @ Wo0.T - Ko0
    S = cp.bmat([[P - eps * np.eye(n), P @ Cz.T], [Cz @ P, mu1 * np.eye(n_p)]])
    output = cp.bmat([[S + 0.5 * lin_o, SQRT_HALF * Woc], [SQRT_HALF * Woc.T, np.eye(m)]])
    # the paper's input LMI bounds Y itself (not Gamma Y); it is what keeps g_i < 1 from being
    # free: without it g_i -> 0 with Y_i -> inf leaves every product Gamma Y unchanged
    inp = cp.bmat([[u2_over_rho2 * P, Y.T], [Y, np.eye(m)]])
    cons = [
        0.5 * (decay + decay.T) >> 0,
        0.5 * (output + output.T) >> 0,
        0.5 * (inp + inp.T) >> 0,
        g >= 0,
        g <= allowed.astype(float),
    ]
    prob = cp.Problem(cp.Minimize(mu1 + weight * cp.sum(g)), cons)
    return prob, {"P": P, "Y": Y, "g": g, "mu1": mu1}


def _sca_direct(
    Az: Array, Bz: Array, Bdz: Array | None, Cz: Array, D: Array, alpha: float, eps: float,
    weight: float, allowed: NDArray[np.bool_], u2_over_rho2: float, g0: Array, Y0: Array,
) -> tuple[dict[str, Array | float] | None, str, int, float]:
    """The same subproblem as :func:`_sca_problem`, as conic data for CVXOPT directly.

    x = [vech(P), vec_rows(Y), g, mu1]; the three LMIs are the numpy transcription of the
    cvxpy statement above (tested against it), minimised with ``solve_affine_sdp``.
    """
    n, m = Bz.shape
    n_p = Cz.shape[0]
    a, b = np.tril_indices(n)
    nP = a.size
    Wd0, Wo0 = _points(Bz, D, n_p, g0, Y0)
    Kd0 = Wd0 @ Wd0.T
    Ko0 = Wo0 @ Wo0.T
    r = SQRT_HALF

    def unpack(x: Array) -> tuple[Array, Array, Array, float]:
        P = np.zeros((n, n))
        P[a, b] = x[:nP]
        P[b, a] = x[:nP]
        Y = x[nP:nP + m * n].reshape(m, n)
        return P, Y, x[nP + m * n:nP + m * n + m], float(x[-1])

    def blocks(x: Array) -> list[Array]:
        # affine in x: the constant parts (Kd0, Ko0, eye) enter F0 = blocks(0) only once
        P, Y, g, mu1 = unpack(x)
        BG = Bz * g[None, :]
        Wc, Wv = BG - Y.T, BG + Y.T
        top = -(Az @ P + P @ Az.T + alpha * P) + 0.5 * (Wd0 @ Wv.T + Wv @ Wd0.T - Kd0)
        Bd = BG if Bdz is None else Bdz
        n_d = Bd.shape[1]
        decay = np.block([
            [top, -Bd, r * Wc],
            [-Bd.T, alpha * np.eye(n_d), np.zeros((n_d, m))],
            [r * Wc.T, np.zeros((m, n_d)), np.eye(m)],
        ])
        U = np.vstack([np.zeros((n, m)), D * g[None, :]])
        V = np.vstack([Y.T, np.zeros((n_p, m))])
        Woc, Wov = U + V, U - V
        S = np.block([[P - eps * np.eye(n), P @ Cz.T], [Cz @ P, mu1 * np.eye(n_p)]])
        S = S + 0.5 * (Wo0 @ Wov.T + Wov @ Wo0.T - Ko0)
        output = np.block([[S, r * Woc], [r * Woc.T, np.eye(m)]])
        inp = np.block([[u2_over_rho2 * P, Y.T], [Y, np.eye(m)]])
        return [decay, output, inp]

    nvar = nP + m * n + m + 1
    c = np.zeros(nvar)
    c[nP + m * n:nP + m * n + m] = weight
    c[-1] = 1.0
    # 0 <= g <= allowed as Gl x <= hl
    Gl = np.zeros((2 * m, nvar))
    Gl[np.arange(m), nP + m * n + np.arange(m)] = -1.0
    Gl[m + np.arange(m), nP + m * n + np.arange(m)] = 1.0
    hl = np.concatenate([np.zeros(m), allowed.astype(float)])
    x, status, iters, wall = solve_affine_sdp(c, blocks, Gl=Gl, hl=hl)
    if x is None:
        return None, status, iters, wall
    P, Y, g, mu1 = unpack(x)
    return {"P": P, "Y": Y, "g": g, "mu1": mu1, "L": float(c @ x)}, status, iters, wall


def _points(Bz: Array, D: Array, n_p: int, g0: Array, Y0: Array) -> tuple[Array, Array]:
    """The concave parts' factors W_v at (g0, Y0): decay B G0 + Y0', output [0; D G0] - [Y0'; 0]."""
    n, m = Bz.shape
    Wd0 = Bz * g0[None, :] + Y0.T
    U0 = np.vstack([np.zeros((n, m)), D * g0[None, :]])
    V0 = np.vstack([Y0.T, np.zeros((n_p, m))])
    return Wd0, U0 - V0


def sca_relaxation(
    model: Model,
    alpha: float,
    start: Synthesis,
    allowed: NDArray[np.bool_],
    *,
    weight: float,
    max_iter: int,
    tol: float,
    rho: float,
    u_max: float,
    p_min_eig: float = 1e-7,
    solver: str = "CVXOPT",
    progress: Progress = None,
) -> SCAResult:
    """Algorithm 1 of the paper on the relaxed problem, started at a feasible synthesis.

    Parameters
    ----------
    model : Model
    alpha : float
        Fixed decay rate.
    start : Synthesis
        A synthesis driving exactly ``allowed`` (its P, Y, mu0 are a feasible point of the
        first subproblem: the linearisation is exact at its own point).
    allowed : ndarray of bool
        ESAs that may take g_i > 0 (damaged ones are held at 0).
    weight : float
        The actuator weight w of the objective mu0 + w sum(g).
    max_iter, tol : int, float
        Stopping rule: |L_k - L_{k-1}| < tol, or max_iter subproblems.
    solver : str
        "CVXOPT" (default): the subproblem built directly as conic data
        (:mod:`designer.solvers.affine_sdp`); any other name is a cvxpy conic solver
        ("CVXPY-CVXOPT" for CVXOPT through cvxpy).  With Clarabel the SCA values were seen to
        rise between iterations (0.0126 -> 0.0171 on a 3-ESA chain), which the theory
        excludes; a rise now stops the iteration at the last good iterate, whatever solver.

    Returns
    -------
    SCAResult
    """
    t = model.state_scaling()
    Az = model.A * t[None, :] / t[:, None]
    Bz = model.Bu / t[:, None]
    Cz = model.C * t[None, :]
    D = model.D
    Bdz = None if model.disturbance_model == "actuator" else model.Bd_all / t[:, None]
    g0 = allowed.astype(float)
    # the start rescaled to mu0 = 1 ((P, Y, mu0, mu1) -> (sP, sY, mu0/s, s mu1), s = mu0);
    # Y_x = Y_z T
    Y0 = start.mu0 * start.Y * (1.0 / t)[None, :]
    history: list[float] = []
    records: list[SolveRecord] = []
    converged = False
    mu1 = start.mu**2
    P_last: Array | None = None
    u2r2 = (u_max / rho) ** 2
    for k in range(max_iter):
        point, status, iters, wall = _subproblem(
            solver, Az, Bz, Bdz, Cz, D, alpha, p_min_eig, weight, allowed, u2r2, g0, Y0)
        records.append(SolveRecord(f"sca[{k}]", solver, status, iters, 1e-8, wall))
        # every subproblem contains the previous iterate, so a rise in L means the solver's
        # point is not the subproblem's optimum: keep the last good iterate instead
        prev = history[-1] if history else start.mu**2 + weight * float(allowed.sum())
        bad = point is None or status not in ("optimal", "optimal_inaccurate", "unknown")
        if bad or float(point["L"]) > prev * (1 + 1e-6) + 1e-12:  # type: ignore[index]
            if progress is not None:
                progress(f"SCA {k + 1}: solver status {status}, no descent; stopping at the "
                         "last iterate")
            break
        assert point is not None
        L = float(point["L"])
        g0 = np.clip(np.asarray(point["g"], dtype=float), 0.0, 1.0)
        Y0 = np.asarray(point["Y"], dtype=float)
        P_last = np.asarray(point["P"], dtype=float)
        mu1 = float(point["mu1"])
        history.append(L)
        if progress is not None:
            progress(f"SCA {k + 1}: L = {L:.6g}, Gamma = {np.round(g0, 3).tolist()} "
                     f"({wall:.2f} s)")
        if len(history) >= 2 and abs(history[-1] - history[-2]) < tol:
            converged = True
            break
    objective = history[-1] if history else float("nan")
    return SCAResult(g0, mu1, objective, history, records, converged, P_last,
                     Y0 if P_last is not None else None)


def _subproblem(
    solver: str, Az: Array, Bz: Array, Bdz: Array | None, Cz: Array, D: Array, alpha: float,
    eps: float, weight: float, allowed: NDArray[np.bool_], u2r2: float, g0: Array, Y0: Array,
) -> tuple[dict[str, Array | float] | None, str, int, float]:
    """One SCA subproblem: CVXOPT on the direct conic form, any other solver through cvxpy.

    "CVXPY-CVXOPT" names CVXOPT reached through cvxpy (the reference for the direct form).
    """
    if solver == "CVXOPT":
        return _sca_direct(Az, Bz, Bdz, Cz, D, alpha, eps, weight, allowed, u2r2, g0, Y0)
    t0 = time.perf_counter()
    prob, var = _sca_problem(Az, Bz, Bdz, Cz, D, alpha, eps, weight, allowed, u2r2, g0, Y0)
    try:
        prob.solve(solver=solver.removeprefix("CVXPY-"))
        status = STATUS_MAP.get(prob.status, "unknown")
    except cp.error.SolverError:
        status = "error"
    wall = time.perf_counter() - t0
    stats = prob.solver_stats
    iters = int(stats.num_iters) if stats is not None and stats.num_iters is not None else -1
    if var["g"].value is None or prob.value is None:
        return None, status, iters, wall
    point: dict[str, Array | float] = {k: np.asarray(v.value, dtype=float) for k, v in var.items()}
    point["L"] = float(prob.value)
    point["mu1"] = float(var["mu1"].value)
    return point, status, iters, wall


def _finite(x: float) -> float | None:
    """JSON-safe: design.json is strict JSON, which has no inf; None stands for 'none'."""
    return float(x) if np.isfinite(x) else None


def _scalar_cost(s: Synthesis, weight: float) -> float:
    return s.mu**2 + weight * int(s.inputs.sum()) if s.certified else float("inf")


def method_b(model: Model, cfg: Config, progress: Progress = None) -> MethodResult:
    """Method B: SCA on the relaxed selection, then slicing to a certified binary selection.

    Raises
    ------
    InfeasibleDesign
        When full actuation is not certifiable at the chosen alpha, or no slice of the
        ranking meets ``design.target_mu2``.
    """
    d, perf = cfg.design, cfg.performance
    alpha = float(d.alpha) if d.alpha is not None else PAPER_ALPHA_B
    common = {"rho": perf.rho, "u_max": perf.u_max_N, "p_min_eig": d.p_min_eig,
              "solver": d.solver, "per_actuator": perf.per_actuator_limit}
    allowed = available_actuators(cfg, model.n_u)
    records: list[SolveRecord] = []
    start = synthesize(model, allowed, alpha, **common)  # type: ignore[arg-type]
    records.append(start.record)
    if not start.certified:
        raise InfeasibleDesign(
            f"method B: even every available ESA gives no certified design at alpha = {alpha} "
            f"({start.reason}); choose another design.alpha or raise performance.u_max_N"
        )
    if progress is not None:
        progress(f"method B: alpha = {alpha:.6g}, full actuation mu^2 = {start.mu2:.6g}")
    t0 = time.perf_counter()
    sca_solver = "CVXOPT" if d.solver in ("auto", "CVXOPT") else d.solver
    sca = sca_relaxation(
        model, alpha, start, allowed, weight=d.actuator_weight, max_iter=d.sca_max_iter,
        tol=d.sca_tol, rho=perf.rho, u_max=perf.u_max_N, p_min_eig=d.p_min_eig,
        solver=sca_solver, progress=progress,
    )
    sca_wall = time.perf_counter() - t0
    records.extend(sca.records)
    gamma = sca.gamma
    # rank: larger relaxed value first; ties (equal to 1e-6) keep the ESA order
    order = [int(i) for i in np.argsort(-np.round(gamma, 6), kind="stable") if allowed[i]]
    def certified_at(sel: NDArray[np.bool_]) -> Synthesis:
        if np.array_equal(sel, allowed):
            return start
        s = synthesize(model, sel, alpha, **common)  # type: ignore[arg-type]
        records.append(s.record)
        return s

    target = d.target_mu2
    slices: list[dict[str, object]] = []
    chosen: Synthesis | None = None
    for k in range(1, len(order) + 1):
        sel = np.zeros(model.n_u, dtype=bool)
        sel[order[:k]] = True
        s = certified_at(sel)
        slices.append({"gamma": sel.astype(int).tolist(), "mu2": _finite(s.mu2),
                       "certified": s.certified})
        if progress is not None:
            progress(f"slice {k}: ESAs {[i + 1 for i in order[:k]]} -> mu^2 = {s.mu2:.6g}")
        if s.certified and (target is None or s.mu2 <= target):
            if target is not None:
                chosen = s
                break
            if chosen is None or _scalar_cost(s, d.actuator_weight) < _scalar_cost(
                    chosen, d.actuator_weight):
                chosen = s
    if chosen is None:
        raise InfeasibleDesign(
            f"method B: no slice of the SCA ranking reaches mu^2 <= {target} at alpha = {alpha} "
            f"(best: full actuation, mu^2 = {start.mu2:.4g}); raise design.target_mu2 or choose "
            "another design.alpha"
        )
    half = (gamma >= 0.5) & allowed
    if half.any():
        s_half = certified_at(half)
        half_report = {"gamma": half.astype(int).tolist(), "mu2": _finite(s_half.mu2),
                       "certified": s_half.certified,
                       "meets_target": bool(s_half.certified and (target is None
                                                                 or s_half.mu2 <= target))}
    else:
        half_report = {"gamma": half.astype(int).tolist(), "mu2": None,
                       "certified": False, "meets_target": False}
    spread = float(gamma[allowed].max() - gamma[allowed].min()) if allowed.any() else 0.0
    # relative to the largest value: the relaxation shrinks every g_i together towards the
    # level where the input LMI on Y binds, so only the relative differences rank anything
    top_g = float(gamma[allowed].max()) if allowed.any() else 0.0
    spread_rel = spread / top_g if top_g > 0 else 0.0
    U_star = _scalar_cost(chosen, d.actuator_weight)
    details: dict[str, object] = {
        "alpha": alpha,
        "actuator_weight": d.actuator_weight,
        "relaxed_gamma": gamma.tolist(),
        "ranking": [i + 1 for i in order],
        "L_u_star": _finite(sca.objective),
        "L_star_estimate": _finite(sca.objective),
        "lower_is_certified": False,
        "U_star": U_star,
        "sca_history": sca.history,
        "sca_iterations": len(sca.history),
        "sca_converged": sca.converged,
        "sca_wall_s": sca_wall,
        "relaxed_mu2": sca.mu2,
        "slices": slices,
        "half_rule": half_report,
        "gamma_spread": spread,
        "gamma_spread_rel": spread_rel,
        "informative": spread_rel > 0.1,
        "note": (
            "L_u* is the SCA value: an upper bound on the relaxed optimum L* (each subproblem "
            "restricts the relaxation), not a lower bound on it nor on the binary optimum; "
            "L_star_estimate repeats it as the best available estimate of L*. U* is certified."
        ),
    }
    lower = float(np.sqrt(max(sca.mu2, 0.0)))
    return MethodResult(
        method="B", synthesis=chosen, lower=lower, upper=chosen.mu,
        gap=max(chosen.mu - lower, 0.0), curve=[(alpha, chosen.mu)], records=records,
        details=details,
    )
