"""Hand the direct conic data of :mod:`designer.structured_conic` to CVXOPT or SCS.

Thin adapters: they translate the LMIs into each library's cone format, call the library and
report what it said.  They never judge the point; the caller certifies it from P and K.
Why two: CVXOPT's interior point is accurate but forms a dense Schur complement of the
m = O(n^2) variables (cost ~ m^2 k^2 per iteration); SCS factors the sparse map once and each
iteration costs eigendecompositions of the LMI blocks, so it is the one that reaches 128
states, at a looser tolerance whose effect the certificate measures.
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

__all__ = ["BackendResult", "solve_cvxopt", "solve_scs"]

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
    warm: dict[str, Array] | None = None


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
    opts = {"show_progress": False, "abstol": tol, "reltol": 1e-6, "feastol": tol,
            "maxiters": 100}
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
        return BackendResult(None, f"error: {exc}", -1, tol, time.perf_counter() - t0, "CVXOPT")
    wall = time.perf_counter() - t0
    status = {"optimal": "optimal", "unknown": "unknown", "primal infeasible": "infeasible",
              "dual infeasible": "unbounded"}.get(sol["status"], "unknown")
    x = None if sol["x"] is None else np.array(sol["x"]).ravel()
    return BackendResult(x, status, int(sol["iterations"]), tol, wall, "CVXOPT-direct")


def _svec_rows(k: int) -> tuple[NDArray[np.int64], Array]:
    """Rows of vec(M) that SCS's svec reads (lower triangle by column) and their weights."""
    cols, rows = np.triu_indices(k)
    idx = rows + cols * k
    w = np.where(rows == cols, 1.0, np.sqrt(2.0))
    return idx, w


def solve_scs(
    data: ConicData,
    eps: float = 1e-7,
    *,
    max_iters: int = 200_000,
    time_limit_s: float = 0.0,
    warm: dict[str, Array] | None = None,
) -> BackendResult:
    """Solve with SCS (direct sparse LDL of its KKT matrix, factored once).

    Parameters
    ----------
    data : ConicData
    eps : float
        eps_abs = eps_rel.
    max_iters, time_limit_s : int, float
        Stop rules (``time_limit_s`` 0: none).
    warm : dict, optional
        ``x``, ``y``, ``s`` of an earlier solve of data with the same shapes (an alpha sweep).
    """
    import scs

    A_rows = []
    b_parts = []
    for lmi in data.lmis:
        idx, w = _svec_rows(lmi.k)
        S = sp.diags(w) @ lmi.F.tocsr()[idx, :]
        A_rows.append(-S)
        b_parts.append(w * lmi.F0[idx])
    A = sp.vstack(A_rows, format="csc")
    b = np.concatenate(b_parts)
    cone = {"s": [lmi.k for lmi in data.lmis]}
    settings = {"eps_abs": eps, "eps_rel": eps, "max_iters": max_iters, "verbose": False,
                "acceleration_lookback": 10}
    if time_limit_s > 0:
        settings["time_limit_secs"] = time_limit_s
    t0 = time.perf_counter()
    solver = scs.SCS({"A": A, "b": b, "c": data.c}, cone, **settings)
    if warm is not None:
        sol = solver.solve(warm_start=True, x=warm["x"], y=warm["y"], s=warm["s"])
    else:
        sol = solver.solve()
    wall = time.perf_counter() - t0
    info = sol["info"]
    raw = str(info["status"])
    status = "optimal" if raw == "solved" else (
        "optimal_inaccurate" if raw == "solved_inaccurate" else
        "infeasible" if "infeasible" in raw else "unbounded" if "unbounded" in raw else "unknown"
    )
    x = None if sol["x"] is None or not np.all(np.isfinite(sol["x"])) else np.asarray(sol["x"])
    return BackendResult(x, status, int(info["iter"]), eps, wall, "SCS-direct",
                         {"x": sol["x"], "y": sol["y"], "s": sol["s"]})

