"""The direct conic form of :mod:`cvxopt_conic` with CVXOPT's own dense ``chol`` KKT solver.

Kept as the reference the Kronecker-factor KKT solver is measured against
(``bench/solvers.py``), and as a choice (``design.solver = "CVXOPT-CHOL"``) should a problem
ever need the Gram-form Newton steps.
"""

from __future__ import annotations

from designer.solvers.base import LmiProblem, SolverResult
from designer.solvers.cvxopt_conic import STATUS_MAP, is_installed, solve_with_duals

__all__ = ["STATUS_MAP", "is_installed", "name", "solve"]


def name() -> str:
    return "CVXOPT-CHOL"


def solve(prob: LmiProblem) -> SolverResult:
    """Solve ``prob`` with CVXOPT's chol KKT solver; never raise on failure."""
    return solve_with_duals(prob, kkt="chol")[0]
