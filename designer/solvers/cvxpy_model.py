"""The inner SDP written in cvxpy, shared by the adapters that go through cvxpy.

cvxpy is the modelling layer for every solver except the one where building the conic
problem directly was measured to pay off (see ``bench/solvers.py``).  This module is also
the readable statement of the problem: the direct adapter must agree with it.
"""

from __future__ import annotations

import time
from typing import Any

import cvxpy as cp
import numpy as np

from designer.solvers.base import LmiProblem, SolverResult

__all__ = ["build", "solve_problem", "solve_with"]

# cvxpy's status strings mapped onto the adapters' vocabulary (designer.solvers.base).
STATUS_MAP = {
    cp.OPTIMAL: "optimal",
    cp.OPTIMAL_INACCURATE: "optimal_inaccurate",
    cp.INFEASIBLE: "infeasible",
    cp.INFEASIBLE_INACCURATE: "infeasible",
    cp.UNBOUNDED: "unbounded",
    cp.UNBOUNDED_INACCURATE: "unbounded",
}


def build(prob: LmiProblem) -> tuple[cp.Problem, cp.Variable, cp.Variable, cp.Variable]:
    """The cvxpy problem and its variables (P, Y, nu) for ``prob``."""
    n, s = prob.n_x, prob.n_s
    P = cp.Variable((n, n), symmetric=True)
    Y = cp.Variable((s, n))
    nu = cp.Variable()
    A, B, Bd, C, D = prob.A, prob.B, prob.Bd, prob.C, prob.D
    decay = A @ P + P @ A.T - B @ Y - Y.T @ B.T + prob.alpha * P + (nu / prob.alpha) * (Bd @ Bd.T)
    G = C @ P - D @ Y
    n_p = C.shape[0]
    output = cp.bmat([[P - prob.p_min_eig * np.eye(n), G.T], [G, np.eye(n_p)]])
    # cvxpy needs visibly symmetric expressions for >>; the sums are symmetric by construction
    cons = [
        0.5 * (decay + decay.T) << 0,
        0.5 * (output + output.T) >> 0,
    ]
    if prob.with_input and prob.per_actuator:
        for i in range(s):
            yi = cp.reshape(Y[i, :], (1, n), order="C")
            inp = cp.bmat([[prob.u2_over_rho2 * P, yi.T], [yi, cp.reshape(nu, (1, 1), order="C")]])
            cons.append(0.5 * (inp + inp.T) >> 0)
    elif prob.with_input:
        inp = cp.bmat([[prob.u2_over_rho2 * P, Y.T], [Y, nu * np.eye(s)]])
        cons.append(0.5 * (inp + inp.T) >> 0)
    return cp.Problem(cp.Maximize(nu), cons), P, Y, nu


def solve_with(
    prob: LmiProblem, solver: str, options: dict[str, Any], tolerance: float
) -> SolverResult:
    """Solve ``prob`` through cvxpy with ``solver``; never raise on a solver failure."""
    return solve_problem(prob, solver, options, tolerance)[0]


def solve_problem(
    prob: LmiProblem, solver: str, options: dict[str, Any], tolerance: float
) -> tuple[SolverResult, cp.Problem]:
    """:func:`solve_with`, and the solved cvxpy problem (its constraints carry the duals)."""
    problem, P, Y, nu = build(prob)
    t0 = time.perf_counter()
    try:
        problem.solve(solver=solver, **options)
        status = STATUS_MAP.get(problem.status, "unknown")
    except cp.error.SolverError:
        status = "error"
    wall = time.perf_counter() - t0
    stats = problem.solver_stats
    iters = int(stats.num_iters) if stats is not None and stats.num_iters is not None else -1
    if P.value is None or Y.value is None or nu.value is None:
        return SolverResult(None, None, float("nan"), status, iters, tolerance, wall,
                            solver), problem
    Pv = np.asarray(P.value, dtype=float)
    return SolverResult(
        0.5 * (Pv + Pv.T), np.asarray(Y.value, dtype=float), float(nu.value), status, iters,
        tolerance, wall, solver,
    ), problem
