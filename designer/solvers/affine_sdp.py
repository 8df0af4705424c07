"""CVXOPT on any SDP whose LMIs are given as a numpy function of the variable vector.

For problems that are rebuilt often with new constants (the SCA subproblems of method B),
cvxpy's canonicalisation adds a PSD slack variable and equality constraints per LMI, which
made its CVXOPT path need the slow "robust" KKT solver; writing the LMIs as an affine numpy
function F(x) = F0 + sum_i x_i F_i and probing it once per variable gives the conic data
directly (exact, because F is affine), in the same form as :mod:`cvxopt_conic`.
"""

from __future__ import annotations

import time
from collections.abc import Callable

import numpy as np
from numpy.typing import NDArray

from designer.solvers.cvxopt_conic import STATUS_MAP, to_cvxopt_sparse

__all__ = ["coefficient_stacks", "solve_affine_sdp"]

Array = NDArray[np.float64]
Blocks = Callable[[Array], list[Array]]


def coefficient_stacks(fn: Blocks, nvar: int) -> tuple[list[Array], list[Array]]:
    """(F stacks of shape (nvar, m, m), F0 list) of the affine block function ``fn``."""
    F0 = [np.asarray(b, dtype=float) for b in fn(np.zeros(nvar))]
    stacks = [np.empty((nvar, b.shape[0], b.shape[0])) for b in F0]
    e = np.zeros(nvar)
    for i in range(nvar):
        e[i] = 1.0
        for S, Fi, F0b in zip(stacks, fn(e), F0, strict=True):
            S[i] = Fi - F0b
        e[i] = 0.0
    return stacks, F0


def solve_affine_sdp(
    c: Array, fn: Blocks, *, Gl: Array | None = None, hl: Array | None = None,
    options: dict[str, object] | None = None,
) -> tuple[Array | None, str, int, float]:
    """Minimise c'x s.t. fn(x)[k] >= 0 for every block and Gl x <= hl.

    Returns
    -------
    x, status, iterations, wall_s
        ``x`` is None when CVXOPT returned no point; status in the adapters' vocabulary.
    """
    from cvxopt import matrix, solvers

    from designer.solvers.cvxopt_conic import OPTIONS

    t0 = time.perf_counter()
    nvar = c.size
    F, F0 = coefficient_stacks(fn, nvar)
    Gs = [to_cvxopt_sparse(Fk) for Fk in F]
    hs = [matrix(np.ascontiguousarray(0.5 * (b + b.T))) for b in F0]
    kw: dict[str, object] = {}
    if Gl is not None and hl is not None:
        kw = {"Gl": matrix(np.ascontiguousarray(Gl, dtype=float)),
              "hl": matrix(np.ascontiguousarray(hl, dtype=float))}
    try:
        sol = solvers.sdp(matrix(np.ascontiguousarray(c, dtype=float)), Gs=Gs, hs=hs,
                          kktsolver="chol", options=options or OPTIONS, **kw)
    except (ValueError, ArithmeticError):
        return None, "error", -1, time.perf_counter() - t0
    status = STATUS_MAP.get(sol["status"], "unknown")
    x = None if sol["x"] is None else np.array(sol["x"]).ravel()
    return x, status, int(sol["iterations"]), time.perf_counter() - t0
