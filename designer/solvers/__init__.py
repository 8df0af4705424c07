"""Solver adapters for the designer's inner SDP, one thin module per solver.

Each adapter exposes ``name()``, ``is_installed()``, ``STATUS_MAP`` and
``solve(LmiProblem) -> SolverResult``.  ``auto`` is the adapter measured fastest on the
paper's example by ``bench/solvers.py``.
"""

from __future__ import annotations

from types import ModuleType

from designer.exceptions import ExoUserError
from designer.solvers import clarabel_cvxpy, cvxopt_chol, cvxopt_conic, cvxopt_cvxpy, scs_cvxpy
from designer.solvers.base import SOLUTION_PRESENT, STATUSES, LmiProblem, SolverResult

__all__ = [
    "ADAPTERS",
    "AUTO",
    "SOLUTION_PRESENT",
    "STATUSES",
    "LmiProblem",
    "SolverResult",
    "adapter",
]

ADAPTERS: dict[str, ModuleType] = {
    "CVXPY-CVXOPT": cvxopt_cvxpy,
    "CLARABEL": clarabel_cvxpy,
    "SCS": scs_cvxpy,
    "CVXOPT": cvxopt_conic,
    "CVXOPT-CHOL": cvxopt_chol,
}
AUTO = "CVXOPT"


def adapter(solver: str) -> ModuleType:
    """The adapter module for ``solver`` ("auto" or a key of ADAPTERS), checked installed."""
    key = AUTO if solver.lower() == "auto" else solver.upper()
    if key not in ADAPTERS:
        raise ExoUserError(
            f"design.solver: unknown solver {solver!r}; use one of auto, "
            + ", ".join(sorted(ADAPTERS))
        )
    mod = ADAPTERS[key]
    if not mod.is_installed():
        raise ExoUserError(
            f"design.solver: {key} is not installed in this environment; run scripts/setup.sh "
            "or choose another solver"
        )
    return mod
