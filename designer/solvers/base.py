"""The one problem every solver adapter solves, and the one status vocabulary they report.

The designer's inner problem, for a fixed decay rate and a fixed selection, is the exact SDP
of designer-notes.md ("Formulation that worked"), already in scaled coordinates x = T z:

    maximise nu  s.t.  A P + P A' - B Y - Y' B' + alpha P + (nu / alpha) Bd Bd' <= 0,
                       [P - p_min_eig I, (C P - D Y)'; C P - D Y, I] >= 0,
                       [(u_max^2 / rho^2) P, Y'; Y, nu I] >= 0   (only when ``with_input``).

The floor P >= p_min_eig I is folded into the output LMI (it implies P - p_min_eig I >= G'G
>= 0): one PSD block fewer, and the output bound it gives is only stronger, by a relative
p_min_eig, than the paper's.

Adapters only turn this into their solver's form and back; they never judge the answer.
The caller certifies every returned point from P and Y, whatever the status says, because
solvers were seen to say "unknown" on good points and "optimal" on slightly infeasible ones.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

__all__ = [
    "SOLUTION_PRESENT",
    "STATUSES",
    "LmiProblem",
    "SolverResult",
]

Array = NDArray[np.float64]

# One status vocabulary across adapters (after cvxpy's settings.py).
STATUSES = ("optimal", "optimal_inaccurate", "infeasible", "unbounded", "unknown", "error")
# Statuses under which the adapter returned a point worth certifying.
SOLUTION_PRESENT = ("optimal", "optimal_inaccurate", "unknown")


@dataclass(frozen=True)
class LmiProblem:
    """Data of one SDP, in the solver's (scaled) coordinates.

    Attributes
    ----------
    A, B, Bd, C, D : ndarray
        Plant, the selected input columns, the disturbance columns, the output weights and
        the feed-through of the selected inputs.
    alpha : float
        Decay rate (> 0).
    u2_over_rho2 : float
        ``u_max**2 / rho**2``, the coefficient of P in the input LMI.
    p_min_eig : float
        Lower bound on P's eigenvalues; keeps P away from singular on a mode the LMIs do
        not see.
    with_input : bool
        Whether the input LMI is part of the problem (it is dropped while inactive and the
        point checked afterwards).
    per_actuator : bool
        Bound each input |u_i| <= u_max instead of ||u||_2 <= u_max: one LMI
        [(u_max^2/rho^2) P, Y_i'; Y_i, nu] >= 0 per driven ESA.
    """

    A: Array
    B: Array
    Bd: Array
    C: Array
    D: Array
    alpha: float
    u2_over_rho2: float
    p_min_eig: float
    with_input: bool
    per_actuator: bool = False

    @property
    def n_x(self) -> int:
        return self.A.shape[0]

    @property
    def n_s(self) -> int:
        return self.B.shape[1]


@dataclass(frozen=True)
class SolverResult:
    """What an adapter hands back: the point (possibly None) and how the solver got there."""

    P: Array | None
    Y: Array | None
    nu: float
    status: str
    iterations: int
    tolerance: float
    wall_s: float
    solver: str
