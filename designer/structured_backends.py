"""Hand the direct conic data of :mod:`designer.structured_conic` to CVXOPT.

A thin adapter: it translates the LMIs into CVXOPT's cone format, calls ``conelp`` (with the
Kronecker-factor Schur-complement KKT solver of :mod:`designer.structured_kkt` by default)
and reports what it said.  It never judges the point; the caller certifies it from P and K.

Measured and not kept: SCS on the same direct data needed 16,000-23,000 iterations and
18-29 s at 32 states for eps 1e-5..1e-6 and its points failed the certificate (M not < 0);
SDPA (sdpa-python) took 5.6 s at 32 states, no faster than CVXOPT.
"""

from __future__ import annotations

import math
import os
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from contextvars import ContextVar
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray
from threadpoolctl import threadpool_limits

from designer.structured_conic import ConicData

__all__ = ["MULTITHREAD_FROM", "BackendResult", "blas_threads", "past_deadline", "sdp_deadline",
           "solve_cvxopt"]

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
    z: Array | None = None  # the stacked dual of the cones, full column-major vec
    dual_bound: float = math.inf  # -(dual objective): bounds nu above when the dual is feasible
    dual_infeasibility: float = math.inf


# Wall-clock time (time.time(), comparable across worker processes) at which SDPs stop.
_DEADLINE: ContextVar[float | None] = ContextVar("exo_sdp_deadline", default=None)


@contextmanager
def sdp_deadline(at: float | None) -> Iterator[None]:
    """SDPs solved inside stop at wall-clock time ``at`` (``time.time()``; None: never).

    Why inside the solve: a searcher's time limit that is only checked between SDPs is
    overrun by a whole SDP, minutes at 64 states.  The interior point is stopped at its next
    Newton step and returns its last iterate, which the caller certifies or discards.
    """
    token = _DEADLINE.set(at)
    try:
        yield
    finally:
        _DEADLINE.reset(token)


def past_deadline() -> bool:
    at = _DEADLINE.get()
    return at is not None and time.time() >= at


def _with_deadline(factor: Callable[[Any], Any]) -> Callable[[Any], Any]:
    """A kktsolver that raises ArithmeticError once past the deadline: CVXOPT then returns
    its current iterate (status "unknown"), or fails on the first step."""
    def checked(W: Any) -> Any:
        if past_deadline():
            raise ArithmeticError("the time limit ran out")
        return factor(W)
    return checked


# Schur complements at least this large get every core for their Cholesky factorisation.
MULTITHREAD_FROM = 2500


def blas_threads(m: int) -> int:
    """BLAS threads for an SDP with m variables.

    A thread count the user set (OPENBLAS_NUM_THREADS, OMP_NUM_THREADS; the parallel engine
    sets 1 in its workers) is obeyed.  Otherwise one thread for small problems: measured
    90-260x faster Cholesky of the 785-variable Schur complement on a shared 2-core machine
    than OpenBLAS's default threads fighting the neighbours; and every core from
    MULTITHREAD_FROM variables (64 states and up), where the m^3/3 factorisation dominates
    each Newton step and splits well.
    """
    for var in ("OPENBLAS_NUM_THREADS", "OMP_NUM_THREADS"):
        value = os.environ.get(var, "")
        if value.isdigit() and int(value) > 0:
            return int(value)
    return (os.cpu_count() or 1) if m >= MULTITHREAD_FROM else 1


def solve_cvxopt(data: ConicData, tol: float = 1e-7, *, reltol: float = 1e-6,
                 feastol: float = 1e-6, kkt: str = "kron") -> BackendResult:
    """Solve with ``cvxopt.solvers.conelp`` on the full-vec 's' cone format.

    Parameters
    ----------
    data : ConicData
    tol, reltol : float
        CVXOPT's absolute and relative gap tolerances.
    feastol : float
        Its feasibility tolerance.  Measured at 32 and 64 states: the residuals reach 1e-6
        in 23-24 iterations, after which rounding in the Newton steps stalls them near 1e-7
        for as many iterations again without changing mu; the certificate, not the solver's
        residual, decides what the point is worth.
    kkt : {"kron", "chol"}
        "kron": the Schur complement from the LMIs' Kronecker factors
        (:mod:`designer.structured_kkt`); "chol": CVXOPT's own dense KKT solver.
    """
    import cvxopt
    from cvxopt import misc, solvers

    from designer.structured_kkt import kron_schur_kktsolver

    if kkt not in ("kron", "chol"):
        raise ValueError(f"solve_cvxopt: kkt must be 'kron' or 'chol', got {kkt!r}")
    G = sp.vstack([-lmi.F for lmi in data.lmis], format="coo")
    h = np.concatenate([lmi.F0 for lmi in data.lmis])
    # from arrays, not lists: at 128 states the lists of G's entries took ~1 GB
    Gc = cvxopt.spmatrix(cvxopt.matrix(G.data), cvxopt.matrix(G.row.astype(np.int64)),
                         cvxopt.matrix(G.col.astype(np.int64)), size=G.shape)
    dims = {"l": 0, "q": [], "s": [lmi.k for lmi in data.lmis]}
    # CVXOPT's default refinement (one step for 's' cones) is the only one: see
    # designer/structured_kkt.py for what a second one cost
    opts = {"show_progress": False, "abstol": tol, "reltol": reltol, "feastol": feastol,
            "maxiters": 60}
    if kkt == "kron":
        kktsolver = kron_schur_kktsolver(data.lmis, data.variables, data.m)
    else:
        kktsolver = misc.kkt_chol(Gc, dims, cvxopt.spmatrix([], [], [], (0, data.m)))
    kktsolver = _with_deadline(kktsolver)
    t0 = time.perf_counter()
    if past_deadline():
        return BackendResult(None, "error: the time limit ran out", -1, feastol, 0.0,
                             "CVXOPT-kron")
    try:
        with threadpool_limits(limits=blas_threads(data.m), user_api="blas"):
            sol = solvers.conelp(cvxopt.matrix(data.c), Gc, cvxopt.matrix(h), dims,
                                 kktsolver=kktsolver, options=opts)
    except (ValueError, ArithmeticError, np.linalg.LinAlgError) as exc:
        return BackendResult(None, f"error: {exc}", -1, feastol, time.perf_counter() - t0,
                             "CVXOPT-kron")
    wall = time.perf_counter() - t0
    status = {"optimal": "optimal", "unknown": "unknown", "primal infeasible": "infeasible",
              "dual infeasible": "unbounded"}.get(sol["status"], "unknown")
    x = None if sol["x"] is None else np.array(sol["x"]).ravel()
    z = None if sol["z"] is None else np.array(sol["z"]).ravel()
    dual_obj, dinf = sol.get("dual objective"), sol.get("dual infeasibility")
    return BackendResult(x, status, int(sol["iterations"]), feastol, wall, "CVXOPT-kron", z,
                         -float(dual_obj) if dual_obj is not None else math.inf,
                         float(dinf) if dinf is not None else math.inf)
