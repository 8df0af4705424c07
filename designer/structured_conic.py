"""The inner SDP as sparse conic data, built directly (no cvxpy), for one or more subsystems.

The problem (scaled coordinates, mu1 = 1, nu = 1/mu0) is the one of :mod:`designer.lmi`:

    maximise nu  s.t. for every subsystem i
        -(A_i P_i + P_i A_i' - B_i Y_i - Y_i' B_i' + alpha P_i + (nu/alpha) W_i W_i') >= 0,
        [P_i, (C_i P_i - D_i Y_i)'; C_i P_i - D_i Y_i, I] >= 0,
        [(u_max^2/rho^2) P_i, Y_i'; Y_i, nu I] >= 0      (only when ``with_input``),
        P_i - eps I >= 0                                  (only when ``with_pmin``),

with one nu shared by all subsystems.  One subsystem is the generic problem; several arise
when :mod:`designer.structured_symmetry` has proved the problem block diagonal.  Why build it
by hand: the same data then serve every reduced block without cvxpy, and the sparse LMI map
(a handful of entries per variable) is what :mod:`designer.structured_kkt` exploits to form
the interior point's Schur complement cheaply.

Each LMI is a sparse affine map x -> F0 + F x onto the column-major ``vec`` of a symmetric
matrix, with x = [svec-free lower triangle of each P_i, vec(Y_i) column-major, ..., nu].
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
from numpy.typing import NDArray

__all__ = ["ConicData", "KronTerm", "Lmi", "Subsystem", "Variable", "build_conic", "split_solution"]

Array = NDArray[np.float64]
Sparse = sp.csc_matrix


@dataclass(frozen=True)
class Subsystem:
    """Data of one block of the SDP, already scaled and reduced.

    Attributes
    ----------
    A : ndarray, shape (n, n)
    B : ndarray, shape (n, s)
        Inputs acting on this block (s may be 0).
    W : ndarray, shape (n, d)
        Disturbance columns acting on this block (d may be 0).
    C : ndarray, shape (r, n)
    D : ndarray, shape (r, s)
        Any factor of the output Gram [C D]'[C D]; only the Gram matters to the output LMI.
    """

    A: Array
    B: Array
    W: Array
    C: Array
    D: Array

    @property
    def n(self) -> int:
        return self.A.shape[0]

    @property
    def s(self) -> int:
        return self.B.shape[1]


@dataclass(frozen=True)
class Variable:
    """A matrix variable's place in x: ``rows x cols`` entries from ``start``.

    A symmetric one (P) stores its lower triangle column by column; a general one (Y) its
    column-major vec.
    """

    start: int
    rows: int
    cols: int
    symmetric: bool

    @property
    def count(self) -> int:
        return self.rows * (self.rows + 1) // 2 if self.symmetric else self.rows * self.cols


@dataclass(frozen=True)
class KronTerm:
    """The part sym(L X R') = L X R' + R X' L' of an LMI that variable ``var`` contributes.

    ``L`` is (k, rows of X), ``R`` is (k, cols of X); :mod:`designer.structured_kkt` forms the
    Schur complement from these factors instead of from the sparse map.
    """

    var: int
    L: Array
    R: Array


@dataclass(frozen=True)
class Lmi:
    """One LMI F0 + F x >= 0 of size ``k``: ``F`` is (k*k, m) sparse, ``F0`` is (k*k,).

    ``terms`` describe the same map for the matrix variables as Kronecker factors; the
    columns of x no term covers (nu) are read from ``F``.
    """

    name: str
    k: int
    F: Sparse
    F0: Array
    terms: tuple[KronTerm, ...] = ()
    scale: float = 1.0  # the LMI is stored multiplied by this; its multiplier divided by it

    def normalised(self) -> Lmi:
        """The same LMI divided by the square root of its largest coefficient.

        Why: the decay LMI's coefficients reach ~1e4 (W W'/alpha; A ~1e2 after the state
        scaling) while the output LMI's are ones.  As built, CVXOPT stalled at dual residuals
        1e-5..4e-4 on most proper subsets of the paper's network (measured); divided by its
        largest coefficient, the decay LMI's feasibility tolerance became 1e4 times looser,
        and the points converged to the boundary on modes the disturbance does not reach
        ({7,8}: the solver's P failed its certificate, its gain certified 2.6e-5 above the
        optimum).  The square root balances the two: on the same subsets, the 4-ESA
        networks of the tests and {7,8}, every solve converged in 17-28 iterations and
        certified at the SDP optimum.
        """
        c = 1.0 / float(np.sqrt(abs(self.F).max()))
        terms = tuple(KronTerm(t.var, c * t.L, t.R) for t in self.terms)
        return Lmi(self.name, self.k, (c * self.F).tocsc(), c * self.F0, terms, c * self.scale)


@dataclass(frozen=True)
class ConicData:
    """The whole SDP: minimise c'x subject to every LMI; ``offsets`` locate P_i, Y_i, nu."""

    c: Array
    lmis: list[Lmi]
    offsets: list[tuple[int, int, int]]  # (P start, Y start, end) per subsystem
    sizes: list[tuple[int, int]]  # (n, s) per subsystem
    nu_index: int
    variables: tuple[Variable, ...] = ()

    @property
    def m(self) -> int:
        return self.c.shape[0]


def _tril_index(n: int) -> tuple[NDArray[np.int64], NDArray[np.int64]]:
    """Row and column of the free entries of a symmetric n x n matrix (lower, column-major)."""
    cols, rows = np.triu_indices(n)  # triu of the transpose = tril, ordered by column
    return rows, cols


def _duplication(n: int) -> Sparse:
    """D with vec(P) = D p for p the lower-triangle entries of symmetric P (column-major)."""
    rows, cols = _tril_index(n)
    k = np.arange(rows.size)
    r1 = rows + cols * n
    r2 = cols + rows * n
    off = rows != cols
    data = np.ones(rows.size + int(off.sum()))
    ri = np.concatenate([r1, r2[off]])
    ci = np.concatenate([k, k[off]])
    return sp.csc_matrix((data, (ri, ci)), shape=(n * n, rows.size))


def _commutation(p: int, q: int) -> Sparse:
    """T with vec(X') = T vec(X) for X of shape (p, q)."""
    i, j = np.meshgrid(np.arange(p), np.arange(q), indexing="ij")
    src = (i + j * p).ravel()
    dst = (j + i * q).ravel()
    return sp.csc_matrix((np.ones(src.size), (dst, src)), shape=(p * q, p * q))


def _embed(k: int, r0: int, c0: int, p: int, q: int) -> Sparse:
    """E with vec(M) = E vec(X) for M (k x k) zero except the block X (p x q) at (r0, c0)."""
    i, j = np.meshgrid(np.arange(p), np.arange(q), indexing="ij")
    src = (i + j * p).ravel()
    dst = ((r0 + i) + (c0 + j) * k).ravel()
    return sp.csc_matrix((np.ones(src.size), (dst, src)), shape=(k * k, p * q))


def _vec(X: Array) -> Array:
    return np.asarray(X, dtype=float).reshape(-1, order="F")


def _place(F_blocks: list[tuple[Sparse, int]], m: int, rows: int) -> Sparse:
    """Assemble column blocks (matrix, first column) into one (rows, m) sparse map."""
    out = sp.csc_matrix((rows, m))
    for block, start in F_blocks:
        pad_l = sp.csc_matrix((rows, start))
        pad_r = sp.csc_matrix((rows, m - start - block.shape[1]))
        out = out + sp.hstack([pad_l, block, pad_r], format="csc")
    return out


def build_conic(
    subsystems: list[Subsystem],
    alpha: float,
    *,
    u2_over_rho2: float,
    p_min_eig: float,
    with_input: bool,
    with_pmin: bool = True,
    per_actuator: bool = False,
    fold_pmin: bool = False,
) -> ConicData:
    """The conic data of the SDP for ``subsystems`` sharing one nu.

    Parameters
    ----------
    subsystems : list of Subsystem
        Independent blocks; each gets its own P_i, Y_i.
    alpha : float
        Decay rate, > 0.
    u2_over_rho2 : float
        Coefficient of P in the input LMI.
    p_min_eig : float
        eps of P_i >= eps I.
    with_input, with_pmin : bool
        Whether the input LMI and the P >= eps I LMI are imposed.
    per_actuator : bool
        One input LMI [(u^2/rho^2) P, Y_j'; Y_j, nu] >= 0 per input row j (|u_j| <= u_max)
        instead of the joint one (||u||_2 <= u_max).
    fold_pmin : bool
        Impose P >= eps I inside the output LMI, as [P - eps I, G'; G, I] >= 0, instead of
        as a block of its own: one LMI fewer, and stricter only by eps (P >= G'G + eps I).

    Returns
    -------
    ConicData
    """
    offsets: list[tuple[int, int, int]] = []
    variables: list[Variable] = []
    pos = 0
    for sub in subsystems:
        n, s = sub.n, sub.s
        p0 = pos
        y0 = p0 + n * (n + 1) // 2
        pos = y0 + s * n
        offsets.append((p0, y0, pos))
        variables.append(Variable(p0, n, n, True))
        variables.append(Variable(y0, s, n, False))
    nu_index = pos
    m = pos + 1
    lmis: list[Lmi] = []
    for idx, (sub, (p0, y0, _)) in enumerate(zip(subsystems, offsets, strict=True)):
        n, s = sub.n, sub.s
        vP, vY = 2 * idx, 2 * idx + 1
        Dup = _duplication(n)
        In = sp.identity(n, format="csc")
        eye = np.eye(n)
        Aa = sub.A + 0.5 * alpha * eye
        Tn = _commutation(n, n)
        # decay: -(Aa P + P Aa' - B Y - Y'B' + nu/alpha W W')
        lyap = (sp.kron(In, sp.csc_matrix(Aa)) + sp.kron(sp.csc_matrix(Aa), In)) @ Dup
        blocks: list[tuple[Sparse, int]] = [(-lyap, p0)]
        terms = [KronTerm(vP, -Aa, eye)]
        if s:
            BY = sp.kron(In, sp.csc_matrix(sub.B))
            blocks.append(((BY + Tn @ BY).tocsc(), y0))
            terms.append(KronTerm(vY, sub.B, eye))
        WW = sub.W @ sub.W.T
        blocks.append((sp.csc_matrix(-_vec(WW)[:, None] / alpha), nu_index))
        lmis.append(Lmi(f"decay[{idx}]", n, _place(blocks, m, n * n), np.zeros(n * n),
                        tuple(terms)))
        # output: [P, G'; G, I] with G = C P - D Y
        r = sub.C.shape[0]
        k = n + r
        E11 = _embed(k, 0, 0, n, n)
        E21 = _embed(k, n, 0, r, n)
        E12 = _embed(k, 0, n, n, r)
        Tg = _commutation(r, n)
        G_P = sp.kron(In, sp.csc_matrix(sub.C)) @ Dup
        F_P = E11 @ Dup + (E21 + E12 @ Tg) @ G_P
        blocks = [(F_P.tocsc(), p0)]
        J1, J2 = np.eye(k)[:, :n], np.eye(k)[:, n:]
        terms = [KronTerm(vP, 0.5 * J1 + J2 @ sub.C, J1)]
        if s:
            G_Y = -sp.kron(In, sp.csc_matrix(sub.D))
            blocks.append((((E21 + E12 @ Tg) @ G_Y).tocsc(), y0))
            terms.append(KronTerm(vY, -J2 @ sub.D, J1))
        F0 = _embed(k, n, n, r, r) @ _vec(np.eye(r))
        if fold_pmin:
            F0 = F0 - p_min_eig * (E11 @ _vec(eye))
        lmis.append(Lmi(f"output[{idx}]", k, _place(blocks, m, k * k), F0, tuple(terms)))
        if with_input and s:
            lmis.extend(_input_lmis(idx, n, s, p0, y0, vP, vY, nu_index, m, Dup,
                                    u2_over_rho2, per_actuator))
        if with_pmin:
            lmis.append(Lmi(f"pmin[{idx}]", n, _place([(Dup, p0)], m, n * n),
                            -p_min_eig * _vec(eye), (KronTerm(vP, 0.5 * eye, eye),)))
    c = np.zeros(m)
    c[nu_index] = -1.0
    return ConicData(c, [lmi.normalised() for lmi in lmis], offsets,
                     [(s.n, s.s) for s in subsystems], nu_index, tuple(variables))


def _input_lmis(idx: int, n: int, s: int, p0: int, y0: int, vP: int, vY: int, nu_index: int,
                m: int, Dup: Sparse, u2: float, per_actuator: bool) -> list[Lmi]:
    """[(u^2/rho^2) P, Z'; Z, nu I] >= 0 with Z = Y (joint) or Z = Y_j (one per input row)."""
    rows = [np.arange(s)] if not per_actuator else [np.array([j]) for j in range(s)]
    out: list[Lmi] = []
    for sel in rows:
        q = sel.size
        k = n + q
        E11 = _embed(k, 0, 0, n, n)
        E21 = _embed(k, n, 0, q, n)
        E12 = _embed(k, 0, n, n, q)
        Tz = _commutation(q, n)
        Pick = np.eye(s)[sel]  # Z = Pick Y
        pick_vec = sp.kron(sp.identity(n, format="csc"), sp.csc_matrix(Pick))
        blocks = [((u2 * E11 @ Dup).tocsc(), p0), (((E21 + E12 @ Tz) @ pick_vec).tocsc(), y0),
                  (sp.csc_matrix(_embed(k, n, n, q, q) @ _vec(np.eye(q))[:, None]), nu_index)]
        J1, J2 = np.eye(k)[:, :n], np.eye(k)[:, n:]
        terms = (KronTerm(vP, 0.5 * u2 * J1, J1), KronTerm(vY, J2 @ Pick, J1))
        name = f"input[{idx}]" if not per_actuator else f"input[{idx}][{int(sel[0])}]"
        out.append(Lmi(name, k, _place(blocks, m, k * k), np.zeros(k * k), terms))
    return out


def split_solution(data: ConicData, x: Array) -> tuple[list[Array], list[Array], float]:
    """P_i, Y_i of every subsystem and nu from a solution vector ``x``."""
    Ps: list[Array] = []
    Ys: list[Array] = []
    for (p0, y0, end), (n, s) in zip(data.offsets, data.sizes, strict=True):
        P = np.zeros((n, n))
        rows, cols = _tril_index(n)
        P[rows, cols] = x[p0:y0]
        P[cols, rows] = x[p0:y0]
        Ps.append(P)
        Ys.append(np.asarray(x[y0:end]).reshape((s, n), order="F"))
    return Ps, Ys, float(x[data.nu_index])
