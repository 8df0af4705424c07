"""CVXOPT called directly on the conic form of the inner SDP, without a modelling layer.

cvxpy's canonicalisation of this problem costs about as much as the solve itself, and its
CVXOPT path needs the slow "robust" KKT solver; building the matrices of

    minimise -nu  s.t.  h_k - G_k x  in S_+   (one block per LMI)

once from the basis of (P, Y, nu) and calling ``cvxopt.solvers.sdp`` was measured faster
(``bench/solvers.py``).  The variable is x = [vech(P), vec_rows(Y), nu]; each LMI is written
F_k(x) = F_k0 + sum_i x_i F_ki >= 0, so G_k's columns are -vec(F_ki) and h_k = F_k0.
"""

from __future__ import annotations

import importlib.util
import time

import numpy as np
from numpy.typing import NDArray

from designer.solvers.base import LmiProblem, SolverResult

__all__ = ["STATUS_MAP", "conic_blocks", "is_installed", "name", "solve", "to_cvxopt_sparse"]

Array = NDArray[np.float64]

TOLERANCE = 1e-8
STATUS_MAP = {"optimal": "optimal", "unknown": "unknown"}
OPTIONS = {
    "show_progress": False,
    "abstol": TOLERANCE,
    "reltol": 1e-7,
    "feastol": TOLERANCE,
    "maxiters": 100,
}


def name() -> str:
    return "CVXOPT"


def is_installed() -> bool:
    return importlib.util.find_spec("cvxopt") is not None


def _p_basis(n: int) -> tuple[Array, NDArray[np.int64], NDArray[np.int64]]:
    """Symmetric basis matrices E_ab (a >= b) as an (n(n+1)/2, n, n) array, with a and b."""
    a, b = np.tril_indices(n)
    E = np.zeros((a.size, n, n))
    k = np.arange(a.size)
    E[k, a, b] = 1.0
    E[k, b, a] = 1.0
    return E, a, b


def conic_blocks(prob: LmiProblem) -> tuple[list[Array], list[Array], int, int]:
    """The LMIs as coefficient stacks: per block F (nvar, m, m) and F0 (m, m).

    Returns (F list, F0 list, number of P entries, number of Y entries).
    """
    n, s = prob.n_x, prob.n_s
    A, B, Bd, C, D, al = prob.A, prob.B, prob.Bd, prob.C, prob.D, prob.alpha
    n_p = C.shape[0]
    E, _, _ = _p_basis(n)
    nP, nY = E.shape[0], s * n
    nvar = nP + nY + 1
    # Y basis e_i e_j' in row-major order of Y (index i * n + j)
    ii, jj = np.divmod(np.arange(nY), n)
    kY = np.arange(nY)

    # decay: -(A P + P A' + al P - B Y - Y' B' + (nu/al) Bd Bd') >= 0
    dec = np.zeros((nvar, n, n))
    AE = np.einsum("ij,kjl->kil", A, E)
    dec[:nP] = -(AE + AE.transpose(0, 2, 1) + al * E)
    BY = np.zeros((nY, n, n))
    BY[kY, :, jj] = B[:, ii].T  # B e_i e_j': column j holds B[:, i]
    dec[nP:nP + nY] = BY + BY.transpose(0, 2, 1)
    dec[-1] = -(Bd @ Bd.T) / al

    # output with P's floor folded in: [P - p_min I, (C P - D Y)'; C P - D Y, I] >= 0
    mo = n + n_p
    out = np.zeros((nvar, mo, mo))
    CE = np.einsum("ij,kjl->kil", C, E)
    out[:nP, :n, :n] = E
    out[:nP, n:, :n] = CE
    out[:nP, :n, n:] = CE.transpose(0, 2, 1)
    DY = np.zeros((nY, n_p, n))
    DY[kY, :, jj] = -D[:, ii].T
    out[nP:nP + nY, n:, :n] = DY
    out[nP:nP + nY, :n, n:] = DY.transpose(0, 2, 1)
    out0 = np.zeros((mo, mo))
    out0[:n, :n] = -prob.p_min_eig * np.eye(n)
    out0[n:, n:] = np.eye(n_p)
    F = [dec, out]
    F0 = [np.zeros((n, n)), out0]

    if prob.with_input and prob.per_actuator:
        # one [(u^2/rho^2) P, Y_i'; Y_i, nu] >= 0 per driven ESA
        for i in range(s):
            inp = np.zeros((nvar, n + 1, n + 1))
            inp[:nP, :n, :n] = prob.u2_over_rho2 * E
            cols = np.arange(n)
            inp[nP + i * n + cols, n, cols] = 1.0
            inp[nP + i * n + cols, cols, n] = 1.0
            inp[-1, n, n] = 1.0
            F.append(inp)
            F0.append(np.zeros((n + 1, n + 1)))
    elif prob.with_input:
        # [(u^2/rho^2) P, Y'; Y, nu I] >= 0
        mi = n + s
        inp = np.zeros((nvar, mi, mi))
        inp[:nP, :n, :n] = prob.u2_over_rho2 * E
        inp[nP + kY, n + ii, jj] = 1.0
        inp[nP + kY, jj, n + ii] = 1.0
        inp[-1, n:, n:] = np.eye(s)
        F.append(inp)
        F0.append(np.zeros((mi, mi)))
    return F, F0, nP, nY


def to_cvxopt_sparse(Fk: Array):  # type: ignore[no-untyped-def]
    """-vec(F_ki) as the columns of a cvxopt sparse matrix (column-major vec, symmetric)."""
    from cvxopt import spmatrix

    nvar, m, _ = Fk.shape
    flat = Fk.reshape(nvar, m * m)
    col, row = np.nonzero(flat)
    vals = -flat[col, row]
    return spmatrix(vals.tolist(), row.tolist(), col.tolist(), (m * m, nvar))


def _unpack(x: Array, n: int, s: int, nP: int) -> tuple[Array, Array, float]:
    a, b = np.tril_indices(n)
    P = np.zeros((n, n))
    P[a, b] = x[:nP]
    P[b, a] = x[:nP]
    Y = x[nP:nP + s * n].reshape(s, n)
    return P, Y, float(x[-1])


def solve(prob: LmiProblem) -> SolverResult:
    """Build the conic form and solve it with ``cvxopt.solvers.sdp``; never raise on failure."""
    from cvxopt import matrix, solvers

    t0 = time.perf_counter()
    F, F0, nP, nY = conic_blocks(prob)
    nvar = nP + nY + 1
    Gs = [to_cvxopt_sparse(Fk) for Fk in F]
    hs = [matrix(np.ascontiguousarray(F0k)) for F0k in F0]
    c = np.zeros(nvar)
    c[-1] = -1.0
    try:
        sol = solvers.sdp(matrix(c), Gs=Gs, hs=hs, kktsolver="chol", options=OPTIONS)
    except (ValueError, ArithmeticError):
        wall = time.perf_counter() - t0
        return SolverResult(None, None, float("nan"), "error", -1, TOLERANCE, wall, name())
    wall = time.perf_counter() - t0
    status = STATUS_MAP.get(sol["status"], "unknown")
    if sol["x"] is None:
        return SolverResult(None, None, float("nan"), status, int(sol["iterations"]), TOLERANCE,
                            wall, name())
    x = np.array(sol["x"]).ravel()
    P, Y, nu = _unpack(x, prob.n_x, prob.n_s, nP)
    return SolverResult(P, Y, nu, status, int(sol["iterations"]), TOLERANCE, wall, name())
