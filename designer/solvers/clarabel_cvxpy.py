"""Clarabel through cvxpy: an interior-point solver with dense PSD blocks in its KKT system."""

from __future__ import annotations

import importlib.util

from designer.solvers.base import LmiProblem, SolverResult
from designer.solvers.cvxpy_model import STATUS_MAP, solve_with

__all__ = ["STATUS_MAP", "is_installed", "name", "solve"]

TOLERANCE = 1e-8


def name() -> str:
    return "CLARABEL"


def is_installed() -> bool:
    return importlib.util.find_spec("clarabel") is not None


def solve(prob: LmiProblem) -> SolverResult:
    """Solve with Clarabel's own gap and feasibility tolerances set to ``TOLERANCE``."""
    opts = {"tol_gap_abs": TOLERANCE, "tol_gap_rel": TOLERANCE, "tol_feas": TOLERANCE}
    return solve_with(prob, "CLARABEL", opts, TOLERANCE)
