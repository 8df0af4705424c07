"""Hand the direct conic data of :mod:`designer.structured_conic` to CVXOPT.

A thin adapter: it translates the LMIs into CVXOPT's cone format, calls ``conelp`` (with the
sparse Schur-complement KKT solver of :mod:`designer.structured_kkt` by default) and reports
what it said.  It never judges the point; the caller certifies it from P and K.

Measured and not kept: SCS on the same direct data needed 16,000-23,000 iterations and
18-29 s at 32 states for eps 1e-5..1e-6 and its points failed the certificate (M not < 0);
SDPA (sdpa-python) took 5.6 s at 32 states, no faster than CVXOPT.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from threadpoolctl import threadpool_limits

from designer.structured_conic import ConicData

__all__ = ["BackendResult", "solve_cvxopt"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class BackendResult:
    """The raw answer of one library call: the point x (None on failure) and its bookkeeping."""

    x: Array | None
    status: str
    iterations: int
    tolerance: float
    wall_s: float
    solver: str


def solve_cvxopt(data: ConicData, tol: float = 1e-7, *, kkt: str = "sparse") -> BackendResult:
    """Solve with ``cvxopt.solvers.conelp`` on the full-vec 's' cone format.

    Parameters
    ----------
    data : ConicData
    tol : float
        abstol and feastol (reltol is 1e-6, as in the cvxpy adapter).
    kkt : {"sparse", "chol"}
        "sparse": the Schur complement from the sparse LMI data
        (:mod:`designer.structured_kkt`); "chol": CVXOPT's own dense KKT solver.
    """
    import cvxopt
    from cvxopt import solvers

    from designer.structured_kkt import sparse_schur_kktsolver

    G = sp.vstack([-lmi.F for lmi in data.lmis], format="coo")
    h = np.concatenate([lmi.F0 for lmi in data.lmis])
    Gc = cvxopt.spmatrix(G.data.tolist(), G.row.tolist(), G.col.tolist(), size=G.shape)
    dims = {"l": 0, "q": [], "s": [lmi.k for lmi in data.lmis]}
    # the sparse KKT solver's Newton steps floor the dual residual near 1e-7 (it forms H as
    # a product, not a Gram), so it stops at feasibility 1e-6: the certificate, not the
    # solver's residual, decides what the point is worth
    feastol = max(tol, 1e-6) if kkt == "sparse" else tol
    opts = {"show_progress": False, "abstol": tol, "reltol": 1e-6, "feastol": feastol,
            "maxiters": 60}
    kktsolver: Any = "chol"
    if kkt == "sparse":
        kktsolver = sparse_schur_kktsolver([(-lmi.F).tocsc() for lmi in data.lmis], dims["s"])
    t0 = time.perf_counter()
    try:
        # one BLAS thread: measured 90-260x faster Cholesky on this shared 2-core machine
        # than OpenBLAS's default threads fighting the neighbours (CVXOPT's BLAS is 1 thread)
        with threadpool_limits(limits=1, user_api="blas"):
            sol = solvers.conelp(cvxopt.matrix(data.c), Gc, cvxopt.matrix(h), dims,
                                 kktsolver=kktsolver, options=opts)
    except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
        return BackendResult(None, f"error: {exc}", -1, feastol, time.perf_counter() - t0,
                             "CVXOPT-direct")
    wall = time.perf_counter() - t0
    status = {"optimal": "optimal", "unknown": "unknown", "primal infeasible": "infeasible",
              "dual infeasible": "unbounded"}.get(sol["status"], "unknown")
    x = None if sol["x"] is None else np.array(sol["x"]).ravel()
    return BackendResult(x, status, int(sol["iterations"]), feastol, wall, "CVXOPT-direct")

