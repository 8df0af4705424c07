"""A KKT solver for CVXOPT's ``conelp`` that forms the Schur complement from sparse LMI data.

CVXOPT's interior-point method is kept as it is; only the linear algebra of its Newton step
is replaced, through the ``kktsolver`` hook CVXOPT documents for exploiting structure.
Why: for an SDP with m variables and LMI blocks of size k, CVXOPT's default ``chol`` solver
scales every column of G densely and then forms H = G' W^-1 W^-T G with a dense rank-k^2
update (``syrk``), ~ m^2 k^2 / 2 flops per iteration: measured 57 % of the generic solve at
64 states, plus 18 % of Python-level loops around it.  Here every variable touches only a
handful of entries of each LMI (A is banded, B has two entries per column), so

    H = sum_k G_k' vec(V_k mat(G_k) V_k),     V_k = rti_k rti_k'

is a sparse (m x k^2) times dense (k^2 x m) product, ~ nnz(G_k) m flops; the dense
intermediate vec(V X V) costs m k^3 (the same as CVXOPT's scaling) and is built in column
chunks to bound memory.  The Newton equations are then solved by a dense Cholesky of H.
Only problems with semidefinite cones and no equality constraints are handled (ours).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import numpy as np
import scipy.linalg as sla
import scipy.sparse as sp
from numpy.typing import NDArray

__all__ = ["CHUNK_BYTES", "REFINE_STEPS", "sparse_schur_kktsolver"]

Array = NDArray[np.float64]

# Memory for one chunk of the dense intermediate vec(V X V) (k^2 rows, some columns).
CHUNK_BYTES = 128 * 2**20
# Iterative refinement steps per Newton solve: H is formed as a product, so near the optimum
# its Cholesky is only accurate to cond(H) * eps; one or two cheap steps (O(nnz(G) + k^3))
# against the exact operator restore the accuracy CVXOPT's stopping test needs.
REFINE_STEPS = 2


def _sym_from_lower(v: Array, k: int) -> Array:
    """The symmetric matrix whose lower triangle is stored in the column-major vec ``v``."""
    M = v.reshape((k, k), order="F")
    L = np.tril(M)
    return L + np.tril(M, -1).T


def _stacked_blocks(Gk: sp.csc_matrix, k: int, cols: slice) -> sp.csr_matrix:
    """[X_1; X_2; ...] (k*ncols x k), X_j = mat(G_j) for the columns in ``cols``; fixed data."""
    sub = Gk[:, cols].tocoo()
    nc = sub.shape[1]
    a, b = sub.row % k, sub.row // k
    return sp.csr_matrix((sub.data, (sub.col * k + a, b)), shape=(k * nc, k))


def _vxv_rows(Xstack: sp.csr_matrix, V: Array) -> Array:
    """vec(V X_j V) for the stacked X_j, as the rows of a dense (ncols, k^2) array.

    X_j and V are symmetric, so V X_j V is too and its row-major flattening is its
    column-major vec: the batched product comes out in the layout needed, without copies.
    """
    k = V.shape[0]
    nc = Xstack.shape[0] // k
    XV = np.asarray(Xstack @ V).reshape(nc, k, k)
    return np.matmul(V, XV).reshape(nc, k * k)


def sparse_schur_kktsolver(
    G_blocks: list[sp.csc_matrix], sizes: list[int]
) -> Callable[[dict[str, Any]], Callable[[Any, Any, Any], None]]:
    """The ``kktsolver`` argument of ``cvxopt.solvers.conelp`` for s-cones only.

    Parameters
    ----------
    G_blocks : list of scipy.sparse.csc_matrix
        G split by cone: block k is (sizes[k]**2, m), rows the column-major vec of a
        symmetric matrix (both triangles filled), exactly the rows passed to conelp.
    sizes : list of int
        dims['s'].

    Returns
    -------
    callable
        ``factor(W)`` returning ``solve(x, y, z)`` with CVXOPT's contract: on entry the right
        side (bx, by, bz), on exit (ux, uy, W uz) of
        [0, G'; G, -W'W] [ux; uz] = [bx; bz].
    """
    GT = [Gk.T.tocsr() for Gk in G_blocks]
    m = G_blocks[0].shape[1]
    # the column chunks of each block and their stacked k x k pieces, built once
    chunks: list[list[tuple[slice, sp.csr_matrix]]] = []
    for Gk, k in zip(G_blocks, sizes, strict=True):
        step = max(1, int(CHUNK_BYTES // (8 * k * k)))
        cols = [slice(a, min(m, a + step)) for a in range(0, m, step)]
        chunks.append([(c, _stacked_blocks(Gk, k, c)) for c in cols])

    def factor(W: dict[str, Any]) -> Callable[[Any, Any, Any], None]:
        rti = [np.array(r) for r in W["rti"]]
        Vs = [R @ R.T for R in rti]
        H = np.zeros((m, m))
        for GkT, V, pieces in zip(GT, Vs, chunks, strict=True):
            for cols, Xstack in pieces:
                H[:, cols] += GkT @ _vxv_rows(Xstack, V).T
        H = 0.5 * (H + H.T)
        chol = _robust_cholesky(H)

        def _apply_h(v: Array) -> Array:
            out = np.zeros(m)
            for Gk, GkT, V, k in zip(G_blocks, GT, Vs, sizes, strict=True):
                Mk = (Gk @ v).reshape((k, k), order="F")
                out += GkT @ (V @ Mk @ V).reshape(-1, order="F")
            return out

        def solve(x: Any, y: Any, z: Any) -> None:
            zbuf, xbuf = _view(z), _view(x)
            zv = zbuf.copy()
            bx = xbuf.copy()
            Zs = []
            off = 0
            rhs = bx.copy()
            for GkT, V, k in zip(GT, Vs, sizes, strict=True):
                Zk = _sym_from_lower(zv[off:off + k * k], k)
                Zs.append(Zk)
                rhs += GkT @ (V @ Zk @ V).reshape(-1, order="F")
                off += k * k
            ux = sla.cho_solve(chol, rhs, check_finite=False)
            for _ in range(REFINE_STEPS):
                # iterative refinement against the exact operator H v = sum G'(V (G v) V)
                res = rhs - _apply_h(ux)
                ux = ux + sla.cho_solve(chol, res, check_finite=False)
            out = np.empty_like(zv)
            off = 0
            for Gk, R, Zk, k in zip(G_blocks, rti, Zs, sizes, strict=True):
                Rk = (Gk @ ux).reshape((k, k), order="F") - Zk
                out[off:off + k * k] = (R.T @ Rk @ R).reshape(-1, order="F")
                off += k * k
            xbuf[:] = ux
            zbuf[:] = out

        return solve

    return factor


def _robust_cholesky(H: Array) -> tuple[Array, bool]:
    """Cholesky of H; near the optimum H loses definiteness to rounding, so shift it slightly.

    H = G'(V x V)G is formed as a product, not as a Gram S'S, so rounding can make a nearly
    singular H indefinite.  A diagonal shift of 1e-14..1e-8 of its mean diagonal is an
    inexact Newton step, which the interior point tolerates; the certificate does not depend
    on it.  When even that fails, ArithmeticError tells CVXOPT to stop at the last iterate.
    """
    shift = 0.0
    base = float(np.trace(H)) / H.shape[0]
    for rel in (0.0, 1e-14, 1e-12, 1e-10, 1e-8):
        shift = rel * base
        try:
            return sla.cho_factor(H + shift * np.eye(H.shape[0]) if shift else H, lower=True,
                                  check_finite=False)
        except np.linalg.LinAlgError:
            continue
    raise ArithmeticError("Schur complement is not positive definite")


def _view(v: Any) -> Array:
    """A writable numpy view of a dense CVXOPT column (no copy: this runs every Newton step)."""
    return np.frombuffer(memoryview(v), dtype=float)
