"""Exact reductions of the inner SDP: decoupled blocks, identical blocks, mirror symmetry.

All three are checked on the numbers, never assumed from the config, and each rests on a
short proof (the conditions below are exactly what :func:`reduce_problem` verifies).

**Decoupling.**  Let the states, inputs and disturbance channels split into groups such that
A, B, W and the output Gram H = [C D]'[C D] are block diagonal with respect to them (no
nonzero entry joins two groups).  If (P, Y, nu) is feasible, so is its pinching (only the
diagonal blocks of P and Y kept): every LMI's diagonal block i depends only on (P_ii, Y_ii)
through the data of group i, a principal submatrix of a semidefinite matrix is semidefinite,
and for the output LMI the block i of P - [P; -Y]' H [P; -Y] is P_ii minus a sum of
semidefinite terms that contains the pinched one.  So a block-diagonal optimum exists and the
SDP splits into one SDP per group sharing nu.  Without the input LMI each group's feasible set
is closed downwards in nu (W W' >= 0 enters the decay LMI with a positive sign), so
nu* = min_i nu_i* and each group can be solved alone.

**Identical groups.**  Groups with equal data (in their own order) impose equal constraints,
so one is solved and its (P_i, Y_i) reused.  F identical parallel fibres, each driven and
disturbed the same way, therefore reduce exactly to one fibre.

**Mirror.**  Let Pi be the permutation that reverses a group's masses (positions and
velocities alike) and Sigma_u, Sigma_w signed permutations of its inputs and disturbance
channels with Pi A Pi' = A, Pi B = B Sigma_u, Pi W = W Sigma_w and
diag(Pi, Sigma_u)' H diag(Pi, Sigma_u) = H.  Then (Pi P Pi', Sigma_u' Y Pi', nu) is feasible
whenever (P, Y, nu) is (each LMI is congruent to its image), the feasible set is convex, so the
average of the two points is a feasible, mirror-invariant point with the same nu: an
invariant optimum exists.  Invariant P and Y are block diagonal in the +/- eigenbases of
(Pi, Sigma_u), where every LMI splits into a symmetric and an antisymmetric half-size LMI.
A selection that is not mirror symmetric has no Sigma_u and is refused.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import connected_components

from designer.structured_conic import Subsystem

__all__ = ["Block", "Reduction", "reduce_problem"]

Array = NDArray[np.float64]
Index = NDArray[np.int64]

# Relative tolerance of the exactness checks: rounding only (the data are built from a few
# parameters, so a true symmetry holds to a few ulps and a broken one by far more).
SYM_RTOL = 1e-12


@dataclass(frozen=True)
class Block:
    """Where one reduced subsystem sits in the full problem.

    ``Q`` (n x n_i) and ``R`` (s x s_i) have orthonormal columns: the full P and Y are
    sum Q P_i Q' and sum R Y_i Q' over the blocks.  ``subsystem`` indexes the distinct
    subsystem whose solution this block reuses.
    """

    subsystem: int
    Q: Array
    R: Array
    label: str


@dataclass(frozen=True)
class Reduction:
    """The distinct subsystems to solve, how they embed, and what was proved."""

    subsystems: list[Subsystem]
    blocks: list[Block]
    groups: int
    identical: int
    mirrored: int
    notes: list[str]

    @property
    def applies(self) -> bool:
        """Whether any reduction was found (else the problem is solved as one block)."""
        return len(self.blocks) > 1 or self.mirrored > 0


def _close(X: Array, Y: Array, scale: float) -> bool:
    return X.shape == Y.shape and bool(np.all(np.abs(X - Y) <= SYM_RTOL * max(scale, 1e-300)))


def _gram(C: Array, D: Array) -> Array:
    CD = np.hstack([C, D])
    return CD.T @ CD


def _factor(H: Array) -> Array:
    """A factor F with F'F = H (H symmetric PSD), rows = numerical rank."""
    lam, V = np.linalg.eigh(0.5 * (H + H.T))
    keep = lam > 1e-14 * max(float(lam[-1]) if lam.size else 0.0, 1e-300)
    return np.sqrt(lam[keep])[:, None] * V[:, keep].T


def _groups(A: Array, B: Array, W: Array, H: Array) -> list[tuple[Index, Index, Index]]:
    n, s, d = A.shape[0], B.shape[1], W.shape[1]
    adj = np.zeros((n + s + d, n + s + d), dtype=bool)
    adj[:n, :n] = A != 0
    adj[:n, n:n + s] = B != 0
    adj[:n, n + s:] = W != 0
    adj[:n + s, :n + s] |= H != 0
    adj = adj | adj.T
    k, lab = connected_components(csr_matrix(adj), directed=False)
    out = []
    for c in range(k):
        idx = np.flatnonzero(lab == c)
        xs = idx[idx < n]
        us = idx[(idx >= n) & (idx < n + s)] - n
        ws = idx[idx >= n + s] - n - s
        if xs.size:
            out.append((xs, us, ws))
    return out


def _signed_perm(M: Array, PM: Array) -> Array | None:
    """Signed permutation S with PM = M S (columns of PM are +- columns of M), or None."""
    k = M.shape[1]
    S = np.zeros((k, k))
    scale = float(np.max(np.abs(M))) if M.size else 1.0
    for j in range(k):
        hit = None
        for i in range(k):
            for sign in (1.0, -1.0):
                if _close(PM[:, j], sign * M[:, i], scale):
                    hit = (i, sign)
                    break
            if hit:
                break
        if hit is None:
            return None
        S[hit[0], j] = hit[1]
    if not _close(S @ S, np.eye(k), 1.0):
        return None
    return S


def _eigbasis(S: Array) -> tuple[Array, Array]:
    """Orthonormal bases of the +1 and -1 eigenspaces of a signed-permutation involution."""
    k = S.shape[0]
    plus, minus = [], []
    done = np.zeros(k, dtype=bool)
    for i in range(k):
        if done[i]:
            continue
        j = int(np.flatnonzero(S[:, i])[0])  # S e_i = sigma e_j
        sigma = S[j, i]
        e = np.zeros(k)
        if j == i:
            (plus if sigma > 0 else minus).append(np.eye(k)[:, i])
        else:
            e = np.zeros(k)
            e[i], e[j] = 1 / np.sqrt(2), sigma / np.sqrt(2)
            plus.append(e.copy())
            e[j] = -sigma / np.sqrt(2)
            minus.append(e)
        done[i] = done[j] = True
    Qp = np.array(plus).T if plus else np.zeros((k, 0))
    Qm = np.array(minus).T if minus else np.zeros((k, 0))
    return Qp, Qm


def _mirror(A: Array, B: Array, W: Array, H: Array, n_mass: int, xs: Index
            ) -> tuple[list[tuple[Array, Array, Array]], str] | tuple[None, str]:
    """The mirror split of one group: [(Qx, Ru, Vw) for the + and - halves], or a refusal."""
    n = xs.size
    pos = np.flatnonzero(xs < n_mass)
    vel = np.flatnonzero(xs >= n_mass)
    if pos.size != vel.size:
        return None, "positions and velocities do not pair"
    perm = np.empty(n, dtype=np.int64)
    perm[pos] = pos[::-1]
    perm[vel] = vel[::-1]
    Pi = np.eye(n)[:, perm]
    scale = float(np.max(np.abs(A)))
    if not _close(Pi.T @ A @ Pi, A, scale):
        return None, "A is not mirror symmetric (end conditions or parameters differ)"
    Su = _signed_perm(B, Pi.T @ B)
    if Su is None:
        return None, "the selection is not mirror symmetric (no signed input permutation)"
    Sw = _signed_perm(W, Pi.T @ W)
    if Sw is None:
        return None, "the disturbed channels are not mirror symmetric"
    T = sla.block_diag(Pi, Su)
    if not _close(T.T @ H @ T, H, float(np.max(np.abs(H)))):
        return None, "the output weights [C D]'[C D] are not mirror symmetric"
    Qp, Qm = _eigbasis(Pi)
    Rp, Rm = _eigbasis(Su)
    Vp, Vm = _eigbasis(Sw)
    return [(Qp, Rp, Vp), (Qm, Rm, Vm)], "mirror symmetric"


def reduce_problem(A: Array, B: Array, W: Array, C: Array, D: Array, n_mass: int,
                   *, mirror: bool = True) -> Reduction:
    """Split the scaled SDP data into the distinct subsystems the proofs above allow.

    Parameters
    ----------
    A, B, W, C, D : ndarray
        Scaled plant, selected inputs, disturbance columns, output weights, selected
        feed-through.
    n_mass : int
        Number of masses: states below it are positions, the rest velocities (model.py's
        ordering), which is what the mirror reverses.
    mirror : bool
        Whether to look for the mirror symmetry.

    Returns
    -------
    Reduction
        One subsystem and one identity block when nothing applies.
    """
    H = _gram(C, D)
    n, s = A.shape[0], B.shape[1]
    groups = _groups(A, B, W, H)
    subsystems: list[Subsystem] = []
    blocks: list[Block] = []
    keys: list[tuple[Array, Array, Array, Array]] = []
    notes: list[str] = []
    identical = mirrored = 0
    group_of_key: list[int] = []
    blocks_of_key: list[list[int]] = []
    for gi, (xs, us, ws) in enumerate(groups):
        Ag = A[np.ix_(xs, xs)]
        Bg = B[np.ix_(xs, us)]
        Wg = W[np.ix_(xs, ws)]
        sel = np.concatenate([xs, n + us])
        Hg = H[np.ix_(sel, sel)]
        Qg = np.eye(n)[:, xs]
        Rg = np.eye(s)[:, us]
        match = None
        for k, (Ak, Bk, Wk, Hk) in enumerate(keys):
            if (_close(Ag, Ak, np.max(np.abs(Ak))) and _close(Bg, Bk, np.max(np.abs(Bk), initial=1))
                    and _close(Wg, Wk, np.max(np.abs(Wk), initial=1))
                    and _close(Hg, Hk, np.max(np.abs(Hk), initial=1))):
                match = k
                break
        if match is not None:
            identical += 1
            first = [blocks[i] for i in blocks_of_key[match]]
            xs0, us0, _ = groups[group_of_key[match]]
            for b in first:
                # same data in the same order: reuse the halves with this group's embedding
                blocks.append(Block(b.subsystem, Qg @ b.Q[xs0, :], Rg @ b.R[us0, :],
                                    f"group {gi} = " + b.label))
            continue
        keys.append((Ag, Bg, Wg, Hg))
        group_of_key.append(gi)
        blocks_of_key.append([])
        Cg, Dg = _group_output(C, D, xs, us, Hg)
        halves, why = (_mirror(Ag, Bg, Wg, Hg, n_mass, xs) if mirror
                       else (None, "mirror not requested"))
        if halves is None:
            notes.append(f"group {gi} ({xs.size} states): no mirror split: {why}")
            subsystems.append(Subsystem(Ag, Bg, Wg, Cg, Dg))
            blocks_of_key[-1].append(len(blocks))
            blocks.append(Block(len(subsystems) - 1, Qg, Rg, f"group {gi}"))
            continue
        mirrored += 1
        for sign, (Qx, Ru, Vw) in zip("+-", halves, strict=True):
            Ch, Dh = _compress(Cg @ Qx, Dg @ Ru)
            sub = Subsystem(Qx.T @ Ag @ Qx, Qx.T @ Bg @ Ru, Qx.T @ Wg @ Vw, Ch, Dh)
            subsystems.append(sub)
            blocks_of_key[-1].append(len(blocks))
            blocks.append(Block(len(subsystems) - 1, Qg @ Qx, Rg @ Ru,
                                f"group {gi} mirror {sign}"))
        notes.append(f"group {gi} ({xs.size} states): mirror split into "
                     f"{halves[0][0].shape[1]} + {halves[1][0].shape[1]} states")
    return Reduction(subsystems, blocks, len(groups), identical, mirrored, notes)


def _compress(C: Array, D: Array) -> tuple[Array, Array]:
    """An output pair with the same Gram and as few rows as its rank (a smaller output LMI).

    The mirror halves inherit every output row, though only rank [C D] of them are
    independent; the output LMI's size n + rows drives the solver's cost.
    """
    n = C.shape[1]
    F = _factor(_gram(C, D))
    if F.shape[0] == 0:
        F = np.zeros((1, n + D.shape[1]))
    if F.shape[0] >= C.shape[0]:
        return C, D
    return F[:, :n], F[:, n:]


def _group_output(C: Array, D: Array, xs: Index, us: Index, Hg: Array) -> tuple[Array, Array]:
    """Output rows of one group: the rows of [C D] that touch it, or a factor of its Gram.

    The rows keep C's sparsity; they reproduce the group's Gram unless some row also touches
    another group with a cancelling partner, in which case a factor of the Gram is used.
    """
    rows = np.any(C[:, xs] != 0, axis=1) | np.any(D[:, us] != 0, axis=1)
    Cg, Dg = C[np.ix_(rows, xs)], D[np.ix_(rows, us)]
    if rows.any() and _close(_gram(Cg, Dg), Hg, float(np.max(np.abs(Hg)))):
        return _compress(Cg, Dg)
    F = _factor(Hg)
    if F.shape[0] == 0:
        F = np.zeros((1, Hg.shape[0]))
    return F[:, : xs.size], F[:, xs.size:]
