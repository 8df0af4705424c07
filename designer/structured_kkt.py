"""A KKT solver for CVXOPT's ``conelp`` that forms the Schur complement from Kronecker factors.

CVXOPT's interior-point method is kept as it is; only the linear algebra of its Newton step
is replaced, through the ``kktsolver`` hook CVXOPT documents for exploiting structure.
Why: for an SDP with m variables and LMI blocks of size k, CVXOPT's ``chol`` solver scales
every column of G densely and forms H = G' W^-1 W^-T G with a rank-k^2 update, ~ m^2 k^2 / 2
flops per iteration (measured 57 % of the generic solve at 64 states), and a sparse-G variant
still builds vec(V X V) for every column, m k^3.  Every LMI here is a sum of symmetrised
Kronecker terms, sym(L X R') with X = P or Y (:class:`designer.structured_conic.KronTerm`),
and for such terms the Schur complement has a closed form.  With V = rti rti' the scaling of
an LMI, E = e_i e_j', F = e_r e_s':

    <sym(L_t E R_t'), V sym(L_u F R_u') V> = 2 (W1[j,s] W2[i,r] + W3[j,r] W4[i,s]),
    W1 = R_t' V R_u,  W2 = L_t' V L_u,  W3 = R_t' V L_u,  W4 = L_t' V R_u.

(Expand the trace of the product of the two symmetrised sums; the two mixed terms equal the
two pure ones by transposition.)  So H costs O(k^2 n) for the W's plus O(m^2) for the
entries, a C loop (:mod:`designer.native`), instead of O(m k^3): 8-15x less per Newton step
at 32-64 states.  The few variables no term describes (nu) take their columns of H from the
sparse map.  The Newton equations are then solved by a dense Cholesky of H (CVXOPT refines
each solve against the full KKT system).  Only semidefinite cones and no equality
constraints are handled (ours).
"""

from __future__ import annotations

import ctypes
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray

from designer.native import ExoVar, kron_library
from designer.structured_conic import Lmi, Variable

__all__ = ["kron_schur_kktsolver", "schur_complement"]

Array = NDArray[np.float64]
IntArray = NDArray[np.int32]

# No refinement here: CVXOPT refines every Newton solve once against the full KKT system
# (its default for 's' cones), which also corrects the scaled z part that a refinement of H
# alone cannot.  Measured on the singleton {11} of a 16-ESA chain (64 states): refining H
# instead, the residuals stalled and diverged after iteration 30 (60 iterations, "unknown",
# dual residual 2.3e-5, so the branch and bound fell back to a 43 s solve); CVXOPT's
# refinement alone: "optimal" in 28 iterations, 4.1 s; both: 29 iterations, 5.3 s (twice the
# triangular solves, memory-bound at 128 states).


@dataclass(frozen=True)
class _Entries:
    """Where each entry of a variable sits in its matrix, in both orientations if symmetric."""

    var: Variable
    i1: IntArray
    j1: IntArray
    i2: IntArray
    j2: IntArray
    w2: Array | None  # 1.0 where the second orientation exists (off-diagonal of P)

    @classmethod
    def of(cls, var: Variable) -> _Entries:
        if var.symmetric:
            cols, rows = np.triu_indices(var.rows)  # lower triangle, column by column
            i1, j1 = rows.astype(np.int32), cols.astype(np.int32)
            return cls(var, i1, j1, j1.copy(), i1.copy(), (rows != cols).astype(float))
        e = np.arange(var.count)
        i1, j1 = (e % var.rows).astype(np.int32), (e // var.rows).astype(np.int32)
        return cls(var, i1, j1, i1, j1, None)

    def struct(self) -> ExoVar:
        def ip(a: IntArray) -> Any:
            return a.ctypes.data_as(ctypes.POINTER(ctypes.c_int))

        w2 = None if self.w2 is None else self.w2.ctypes.data_as(ctypes.POINTER(ctypes.c_double))
        return ExoVar(self.var.count, ip(self.i1), ip(self.j1), ip(self.i2), ip(self.j2), w2)


def _pair_numpy(t: _Entries, u: _Entries, W: tuple[Array, Array, Array, Array],
                lower_only: bool) -> Array:
    """The block exo_kron_pair accumulates, in numpy (used without a C compiler)."""
    W1, W2, W3, W4 = W

    def f(i: IntArray, j: IntArray, r: IntArray, s: IntArray) -> Array:
        return W1[j][:, s] * W2[i][:, r] + W3[j][:, r] * W4[i][:, s]

    out = f(t.i1, t.j1, u.i1, u.j1)
    if u.w2 is not None:
        out += f(t.i1, t.j1, u.i2, u.j2) * u.w2[None, :]
    if t.w2 is not None:
        second = f(t.i2, t.j2, u.i1, u.j1)
        if u.w2 is not None:
            second += f(t.i2, t.j2, u.i2, u.j2) * u.w2[None, :]
        out += t.w2[:, None] * second
    out *= 2.0
    return np.tril(out) if lower_only else out


def _pointer(a: Array) -> Any:
    return a.ctypes.data_as(ctypes.POINTER(ctypes.c_double))


class _SchurBuilder:
    """Forms the lower triangle of H = sum_k G_k' (V_k kron V_k) G_k for one problem."""

    def __init__(self, lmis: Sequence[Lmi], variables: Sequence[Variable], m: int,
                 native: bool = True) -> None:
        self.lmis = list(lmis)
        self.m = m
        self.entries = [_Entries.of(v) for v in variables]
        self.structs = [e.struct() for e in self.entries]
        covered = np.zeros(m, dtype=bool)
        for v in variables:
            covered[v.start:v.start + v.count] = True
        self.loose = np.flatnonzero(~covered)  # columns read from the sparse map (nu)
        self.loose_cols = [lmi.F[:, self.loose].toarray() for lmi in self.lmis]
        self.lib = kron_library() if native else None

    def _accumulate(self, H: Array, t: int, u: int, W: tuple[Array, Array, Array, Array]) -> None:
        et, eu = self.entries[t], self.entries[u]
        r0, c0 = et.var.start, eu.var.start
        lower_only = t == u
        if self.lib is None:
            H[r0:r0 + et.var.count, c0:c0 + eu.var.count] += _pair_numpy(et, eu, W, lower_only)
            return
        W = tuple(np.ascontiguousarray(w) for w in W)  # type: ignore[assignment]
        block = H[r0:, c0:]  # a view: the kernel writes through its first element's address
        self.lib.exo_kron_pair(
            ctypes.byref(self.structs[t]), ctypes.byref(self.structs[u]),
            _pointer(W[0]), W[0].shape[1], _pointer(W[1]), W[1].shape[1],
            _pointer(W[2]), W[2].shape[1], _pointer(W[3]), W[3].shape[1],
            int(lower_only), _pointer(block), self.m)

    def _loose_part(self, H: Array, rtis: Sequence[Array]) -> None:
        """Rows and columns of the loose variables, each a fixed matrix N_c of every LMI.

        <sym(L E R'), V N V> = 2 (L' V N V R)[i, j], evaluated as (rti'L)'(rti' N rti)(rti'R)
        for the same reason as the W's; loose-loose entries are <rti'N rti, rti'N' rti>.
        """
        for col_idx, c in enumerate(self.loose):
            h = np.zeros(self.m)
            for lmi, cols, R in zip(self.lmis, self.loose_cols, rtis, strict=True):
                Nc = cols[:, col_idx].reshape((lmi.k, lmi.k), order="F")
                if not Nc.any():
                    continue
                Sc = R.T @ Nc @ R
                for term in lmi.terms:
                    e = self.entries[term.var]
                    M = 2.0 * (R.T @ term.L).T @ Sc @ (R.T @ term.R)
                    vals = M[e.i1, e.j1]
                    if e.w2 is not None:
                        vals = vals + e.w2 * M[e.i2, e.j2]
                    h[e.var.start:e.var.start + e.var.count] += vals
                for col_jdx, d in enumerate(self.loose):
                    Nd = cols[:, col_jdx].reshape((lmi.k, lmi.k), order="F")
                    h[d] += float(np.sum(Sc * (R.T @ Nd @ R)))
            H[c, :] = h
            H[:, c] = h

    def build(self, rtis: Sequence[Array], out: Array | None = None) -> Array:
        """H for the scalings V_k = rti_k rti_k', into ``out`` (m x m, overwritten) if given.

        The W's are formed as products of the scaled factors rti' L and rti' R, not through
        V: near the optimum V's eigenvalues spread over 20 decades, and going through V
        rounds away the small directions that the Newton step needs (measured: the solver
        then stalls at dual residual 1e-4 on small networks that CVXOPT's Gram form solves).
        """
        if out is None:
            H = np.zeros((self.m, self.m))
        else:
            H = out
            H.fill(0.0)
        for lmi, R in zip(self.lmis, rtis, strict=True):
            SL = [R.T @ term.L for term in lmi.terms]
            SR = [R.T @ term.R for term in lmi.terms]
            for a, ta in enumerate(lmi.terms):
                for b, tb in enumerate(lmi.terms):
                    if self.entries[ta.var].var.start < self.entries[tb.var].var.start:
                        continue  # the lower triangle only: t's rows at or below u's
                    W = (SR[a].T @ SR[b], SL[a].T @ SL[b], SR[a].T @ SL[b], SL[a].T @ SR[b])
                    self._accumulate(H, ta.var, tb.var, W)
        self._loose_part(H, rtis)
        return H


def schur_complement(lmis: Sequence[Lmi], variables: Sequence[Variable], m: int,
                     rtis: Sequence[Array], native: bool = True) -> Array:
    """H = sum_k F_k' (V_k kron V_k) F_k with V_k = rti_k rti_k', lower triangle filled.

    For tests and benchmarks; ``native=False`` uses the numpy formulation of the kernel.
    """
    return _SchurBuilder(lmis, variables, m, native).build(rtis)


def kron_schur_kktsolver(
    lmis: Sequence[Lmi], variables: Sequence[Variable], m: int
) -> Callable[[dict[str, Any]], Callable[[Any, Any, Any], None]]:
    """The ``kktsolver`` argument of ``cvxopt.solvers.conelp`` for s-cones only.

    Parameters
    ----------
    lmis : sequence of Lmi
        The cones, in the order of dims['s'] (G = -F stacked, h = F0 stacked).
    variables : sequence of Variable
        The matrix variables the LMIs' Kronecker terms refer to.
    m : int
        Number of scalar variables.

    Returns
    -------
    callable
        ``factor(W)`` returning ``solve(x, y, z)`` with CVXOPT's contract: on entry the right
        side (bx, by, bz), on exit (ux, uy, W uz) of
        [0, G'; G, -W'W] [ux; uz] = [bx; bz].
    """
    builder = _SchurBuilder(lmis, variables, m)
    G_blocks = [(-lmi.F).tocsc() for lmi in lmis]
    GT = [Gk.T.tocsr() for Gk in G_blocks]
    sizes = [lmi.k for lmi in lmis]
    # One H for the whole solve, factorised in place each Newton step.  conelp calls a
    # ``solve`` only until it asks for the next factorisation, so the old factor is dead when
    # the buffer is rebuilt; a fresh H per step kept two alive (the old one referenced by the
    # solve conelp still held): 2.4 of the 4.96 GB peak at 128 states.
    buffer = np.empty((m, m))

    def factor(W: dict[str, Any]) -> Callable[[Any, Any, Any], None]:
        rti = [np.array(r) for r in W["rti"]]
        Vs = [R @ R.T for R in rti]
        solve_h = _factorise(builder.build(rti, out=buffer))

        def solve(x: Any, y: Any, z: Any) -> None:
            zbuf, xbuf = _view(z), _view(x)
            zv = zbuf.copy()
            rhs = xbuf.copy()
            Zs = []
            off = 0
            for GkT, V, k in zip(GT, Vs, sizes, strict=True):
                Zk = _sym_from_lower(zv[off:off + k * k], k)
                Zs.append(Zk)
                rhs += GkT @ (V @ Zk @ V).reshape(-1, order="F")
                off += k * k
            ux = solve_h(rhs)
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


def _sym_from_lower(v: Array, k: int) -> Array:
    """The symmetric matrix whose lower triangle is stored in the column-major vec ``v``."""
    M = v.reshape((k, k), order="F")
    L = np.tril(M)
    return L + np.tril(M, -1).T


def _factorise(H: Array) -> Callable[[Array], Array]:
    """A solver for H u = r by the Cholesky of H (lower triangle read), in place.

    In place because at 128 states H alone is 1.2 GB and a copy of it was a fifth of the
    measured 6 GB peak: H is C-ordered with its lower triangle filled, so H.T is the same
    memory in LAPACK's order with the triangle as its upper one.  When rounding leaves H
    (cond ~1e12 near the optimum) numerically indefinite, ArithmeticError tells CVXOPT to stop
    at the current iterate, the best it will reach.  Measured on the singletons of a 16-ESA
    chain (64 states): shifting H by 1e-14..1e-8 of its mean diagonal to go on (an inexact
    step) made the dual diverge from that iteration (residual 4e-6 -> 1e+6 by iteration 60,
    12-14 s, then a 43 s fallback solve); a Bunch-Kaufman LDL' of the indefinite H instead
    still stalled for 60 iterations (18 s); stopping: 27-35 iterations, 3.3-4.6 s, and the
    same point the others passed through.  On the 8-ESA chain H never became indefinite.
    """
    try:
        chol = sla.cho_factor(H.T, lower=False, overwrite_a=True, check_finite=False)
    except np.linalg.LinAlgError as exc:
        raise ArithmeticError("Schur complement is not numerically positive definite") from exc
    return lambda r: sla.cho_solve(chol, r, check_finite=False)


def _view(v: Any) -> Array:
    """A writable numpy view of a dense CVXOPT column (no copy: this runs every Newton step)."""
    return np.frombuffer(memoryview(v), dtype=float)

