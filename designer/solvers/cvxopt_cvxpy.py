"""CVXOPT through cvxpy: the reference against which the direct conic adapter is measured."""

from __future__ import annotations

import importlib.util

from designer.solvers.base import LmiProblem, SolverResult
from designer.solvers.cvxpy_model import STATUS_MAP, solve_with

__all__ = ["STATUS_MAP", "is_installed", "name", "solve"]

TOLERANCE = 1e-7


def name() -> str:
    return "CVXPY-CVXOPT"


def is_installed() -> bool:
    return importlib.util.find_spec("cvxopt") is not None


def solve(prob: LmiProblem) -> SolverResult:
    """Solve with CVXOPT; its default "chol" KKT solver fails here, "robust" (LDL) does not."""
    opts = {"abstol": TOLERANCE, "reltol": 1e-6, "feastol": TOLERANCE, "kktsolver": "robust"}
    return solve_with(prob, "CVXOPT", opts, TOLERANCE)
