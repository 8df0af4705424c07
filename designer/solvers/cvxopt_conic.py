"""CVXOPT called directly on the conic form of the inner SDP, without a modelling layer.

cvxpy's canonicalisation of this problem costs about as much as the solve itself, and its
CVXOPT path needs the slow "robust" KKT solver.  The LMIs are built once as sparse conic data
with their Kronecker factors (:func:`designer.structured_conic.build_conic`, P's floor folded
into the output LMI) and handed to ``cvxopt.solvers.conelp`` with the Schur-complement KKT
solver of :mod:`designer.structured_kkt`; measured against CVXOPT's own dense ``chol`` KKT
solver on the paper's example (32 states) in ``bench/solvers.py``.
"""

from __future__ import annotations

import importlib.util
import math

import numpy as np
from numpy.typing import NDArray

from designer.solvers.base import LmiProblem, SolverResult

__all__ = ["OPTIONS", "STATUS_MAP", "is_installed", "name", "solve", "solve_with_duals",
           "to_cvxopt_sparse"]

Array = NDArray[np.float64]

TOLERANCE = 1e-7
STATUS_MAP = {"optimal": "optimal", "unknown": "unknown"}
# For the dense problems other modules hand to ``cvxopt.solvers.sdp`` (method B's SCA steps).
OPTIONS = {
    "show_progress": False,
    "abstol": 1e-8,
    "reltol": 1e-7,
    "feastol": 1e-8,
    "maxiters": 100,
}


def name() -> str:
    return "CVXOPT"


def is_installed() -> bool:
    return importlib.util.find_spec("cvxopt") is not None


def to_cvxopt_sparse(Fk: Array):  # type: ignore[no-untyped-def]
    """-vec(F_ki) as the columns of a cvxopt sparse matrix (column-major vec, symmetric)."""
    from cvxopt import spmatrix

    nvar, m, _ = Fk.shape
    flat = Fk.reshape(nvar, m * m)
    col, row = np.nonzero(flat)
    vals = -flat[col, row]
    return spmatrix(vals.tolist(), row.tolist(), col.tolist(), (m * m, nvar))


def solve_with_duals(prob: LmiProblem, kkt: str = "kron"
                     ) -> tuple[SolverResult, Array | None, float, float]:
    """Solve ``prob``; also return the decay LMI's multiplier, the dual bound on nu, dual residual.

    The multiplier is the symmetric dual matrix of the decay LMI (scaled coordinates), or None;
    the bound is -(dual objective), an upper bound on nu by weak duality once the dual point
    is feasible (inf when CVXOPT returned none); the residual is CVXOPT's relative dual
    infeasibility (inf when unknown).  ``kkt`` chooses the Newton-step solver ("kron", or
    CVXOPT's own "chol" as the reference).  Never raises on a solver failure.
    """
    from designer.structured_backends import solve_cvxopt
    from designer.structured_conic import Subsystem, build_conic, split_solution

    sub = Subsystem(prob.A, prob.B, prob.Bd, prob.C, prob.D)
    data = build_conic([sub], prob.alpha, u2_over_rho2=prob.u2_over_rho2,
                       p_min_eig=prob.p_min_eig, with_input=prob.with_input, with_pmin=False,
                       per_actuator=prob.per_actuator, fold_pmin=True)
    res = solve_cvxopt(data, TOLERANCE, kkt=kkt)
    status = res.status if res.status in ("optimal", "unknown", "infeasible", "unbounded") \
        else "error"
    if res.x is None:
        return (SolverResult(None, None, math.nan, status, res.iterations, res.tolerance,
                             res.wall_s, name() if kkt == "kron" else f"{name()}-{kkt.upper()}"),
                None, math.inf, math.inf)
    Ps, Ys, nu = split_solution(data, res.x)
    out = SolverResult(Ps[0], Ys[0], nu, status, res.iterations, res.tolerance, res.wall_s,
                       name() if kkt == "kron" else f"{name()}-{kkt.upper()}")
    Z = None
    if res.z is not None:
        decay = data.lmis[0]
        Zl = np.tril(res.z[:decay.k * decay.k].reshape((decay.k, decay.k), order="F"))
        Z = decay.scale * (Zl + np.tril(Zl, -1).T)
    return out, Z, res.dual_bound, res.dual_infeasibility


def solve(prob: LmiProblem) -> SolverResult:
    """Build the conic form and solve it with CVXOPT; never raise on failure."""
    return solve_with_duals(prob)[0]
