"""SCS through cvxpy: a first-order splitting solver, cheap per iteration, loose at the end.

Its points are certified like any other's; at tight tolerance it was seen not to converge,
so it is kept for measurement and as a fallback, not as the default.
"""

from __future__ import annotations

import importlib.util

from designer.solvers.base import LmiProblem, SolverResult
from designer.solvers.cvxpy_model import STATUS_MAP, solve_with

__all__ = ["STATUS_MAP", "is_installed", "name", "solve"]

TOLERANCE = 1e-6


def name() -> str:
    return "SCS"


def is_installed() -> bool:
    return importlib.util.find_spec("scs") is not None


def solve(prob: LmiProblem) -> SolverResult:
    """Solve with SCS at ``TOLERANCE`` (absolute and relative) and a bounded iteration count."""
    opts = {"eps_abs": TOLERANCE, "eps_rel": TOLERANCE, "max_iters": 50_000}
    return solve_with(prob, "SCS", opts, TOLERANCE)
