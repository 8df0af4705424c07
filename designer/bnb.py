"""Method C: exact actuator selection by branch and bound over Gamma with SDP node bounds.

The quantity searched is mu(S) = mu(inputs = S, disturbed = W(S)), the certified optimum of
the exact SDP of :mod:`designer.lmi` at a fixed alpha, with W(S) = S under the ``actuator``
disturbance model (Bd = Bu Gamma) and W(S) = every ESA under ``external`` (Bd = Bu).

Why the node bound is valid
---------------------------
A node fixes F1 (on) and F0 (off); its completions are the S with L = F1 <= S <= U = F1 + free.
Write g(I, W) for the SDP optimum with inputs I and disturbance channels W.

1. g is non-increasing in I.  Take a feasible (P, Y, nu) for (I, W) and I' >= I.  Give the
   extra ESAs zero rows in Y (K = 0 on them): B_I' Y' = B_I Y and D_I' Y' = D_I Y, because D
   only sees applied inputs, so every LMI is unchanged and nu is feasible for (I', W).
2. g is non-decreasing in W.  The disturbance enters the decay LMI only through
   (nu/alpha) B_W B_W', and B_W B_W' <= B_W' B_W'' for W <= W'; a point feasible for W' is
   feasible for W with the same nu.
3. Hence for every completion S: g(S, W(S)) >= g(U, W(S)) >= g(U, W_min), with W_min = L under
   ``actuator`` (every completion is disturbed at least on F1) and W_min = all under
   ``external``.  The node bound g(U, W_min) is one SDP, and so is every memoised value
   dominating it (I' >= U, W' <= W_min): those are bounds for free.
4. Dual transfer.  Let Z1 >= 0 be the decay LMI's multiplier at the optimum of (I_e, W_e),
   normalised by <Z1, B_We B_We'>/alpha = 1, so that the dual objective is nu_e.  For any
   I' <= I_e and any W', Z / c with c = sum_{i in W'} z_i, z_i = b_i' Z1 b_i / alpha, is dual
   feasible for (I', W') (the stationarity in Y only loses equations, the one in nu is
   rescaled, the rest is homogeneous), so g(I', W') >= g(I_e, W_e) sqrt(c).  c is additive
   in W', so a node with k ESAs to pick gets c = z(F1) + the k - |F1| smallest z over free.
   One SDP thus bounds every node below it, and the children of the node that solved it.
5. Not stabilisable (PBH) F1 + free: no completion is stabilisable, the subtree is cut
   without an SDP (stabilisability only grows with the inputs).

The designer notes' "a superset of a feasible selection is feasible" is item 1 with W fixed:
exact under ``external``; under ``actuator`` adding an ESA also adds its disturbance, so it is
not used there (the node bound above is, everywhere).  This bound is both stronger and cheaper
than the paper's Big-M relaxation (eq. bilin-equiv-bigM with Gamma in [0, 1]): the Big-M
relaxation lets a fractional Gamma_i scale the product Gamma Y within M, which the notes found
uninformative (every Gamma_i equal), and it is one larger SDP per node; the bound here is an
SDP of the plain size whose value is attained by an actual controller.  Measured by
bench/table1.py on the default chain at alpha = 0.1: the Big-M root relaxation of Scenario C
(mu0 = 1, mu1 = 0.4, M = 1e3) gives min sum Gamma = 6.6e-11 with every Gamma_i = 0, i.e. no
bound at all, because a fractional Gamma both shrinks the disturbance Bu Gamma and lets Xi act.

Bounds are used with a relative safety margin ``REL_TOL`` below the solver's value, so "gap 0"
means: proven to the SDP solver's tolerance.

Symmetry: the value of (I, W) equals that of its image under the network's symmetry group
(:mod:`designer.symmetry`); the memo is keyed by the orbit's representative and nodes branch on
orbits of the node's stabiliser (orbital branching: "some ESA of orbit O is on" is represented
by one of them, "all of O off" by the other child).

Search: every problem is a sweep over rows "exactly k ESAs on", each a best-first branch and
bound on the node bound, sharing one memo.  Until a row has an incumbent it dives depth first,
"on" children first, starting from the previous row's optimum (then adding the ESA the dual
charges least); afterwards the branching ESA is the free one the best dual charges most.  An
interior node spends an SDP on its own bound only when that could prune it: there is a
threshold, the node has at least two leaves, and no memoised value already shows
g(U, W_min) below the threshold (a value of (I', W') with I' <= U, W' >= W_min is an upper
bound on it).  Under ``external`` mu is monotone, so rows are swept from N down and each
starts from the next row's optimum as its bound; "fewest ESAs" bisects on k there.  A node
with few completions (``LEAFWISE_MAX``) is also bounded completion by completion from the
memo (items 3-4 for each S alone, :meth:`SelectionSearch.leafwise_lower`): it is pruned when
every completion already is, and spends its own SDP only when two or more remain open.

Parallel: a row visits nodes in the serial order until ``batch`` of them wait for SDPs not in
the memo, solves those at once (:class:`designer.parallel.ProblemPool`: local processes or a
Dask cluster), then resumes them in order.  No node is pruned on a bound that is not valid, and
the optimal leaf's bound never reaches a threshold above its value, so the optimum, its
selection (ties by the group's order) and, for proven rows, the bounds are the serial ones; the
nodes and SDPs spent differ (a batch may solve a leaf the other's result would have pruned).
"""

from __future__ import annotations

import dataclasses
import heapq
import itertools
import math
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from designer.bnb_oracle import (
    REL_TOL,
    Evaluation,
    Evaluator,
    SdpTask,
    mask_of,
    mask_to_gamma,
    run_sdp_task,
    sdp_evaluator,
)
from designer.config import Config
from designer.exceptions import ExoUserError, InfeasibleDesign
from designer.lmi import MethodResult
from designer.model import Model, is_stabilisable
from designer.parallel import ProblemPool
from designer.structured_backends import sdp_deadline
from designer.symmetry import SymmetryGroup, element_orbits, network_symmetry_group

__all__ = [
    "REL_TOL",
    "BnBResult",
    "Evaluation",
    "RowOutcome",
    "SearchDeadline",
    "SelectionSearch",
    "build_search",
    "mask_of",
    "mask_to_gamma",
    "method_c",
    "sdp_evaluator",
]

DEFAULT_ALPHA = 0.1  # the paper's Scenario C
# Nodes with at most this many completions get the per-completion bound (leafwise_lower):
# its cost grows with the completions times the memo, negligible next to an SDP up to here.
LEAFWISE_MAX = 128

Progress = Callable[[str], None]


def _esas(mask: int) -> list[int]:
    return [i + 1 for i in range(mask.bit_length()) if (mask >> i) & 1]


@dataclass
class RowOutcome:
    """Result of one row "exactly k ESAs on": best evaluation, proven lower bound, status."""

    k: int
    best: Evaluation | None
    lower: float
    proven: bool
    nodes: int
    sdps: int


@dataclass
class BnBResult:
    """A proven (or time-limited) optimum of method C.

    ``lower``/``upper``/``gap`` bound the optimal value of the problem solved (mu for the
    fewest-actuators problem, mu + weight |S| for the weighted one); ``proven`` is false when
    the time limit stopped the search.
    """

    gamma: NDArray[np.bool_]
    synthesis: Any
    mu: float
    lower: float
    upper: float
    gap: float
    nodes: int
    sdps: int
    wall_s: float
    proven: bool
    log: list[str] = field(default_factory=list)


class SearchDeadline(Exception):
    """The time limit ran out before an SDP the search needed (SelectionSearch.evaluate)."""


# solve_many([(inputs, disturbed, bound), ...]) -> the evaluations, in order
BatchEvaluator = Callable[[list[tuple[int, int, bool]]], list[Evaluation]]


@dataclass
class _Wait:
    """A node of a row waiting for the SDP (I, W): a leaf's value or its own node bound."""

    lb: float
    L: int
    U: int
    bounded: bool
    I: int
    W: int
    node_bound: bool


class SelectionSearch:
    """Branch and bound over selections, generic over an exact evaluator g(I, W).

    Parameters
    ----------
    n : int
        Number of ESAs.
    evaluate : callable (inputs mask, disturbed mask, bound: bool) -> Evaluation
        The SDP (or any function with the monotonicity of the module text); ``bound`` is
        true for node bounds, whose dual charges are worth computing.
    stabilisable : callable (inputs mask) -> bool
        Monotone in the inputs.
    disturbance : {"actuator", "external"}
        W(S) = S or every ESA.
    group : SymmetryGroup, optional
        Exact symmetries of ``evaluate``; restricted here to those fixing allowed/required.
    allowed, required : int
        ESAs that may be on (damaged ones removed) and that must be on.
    deadline : float, optional
        ``clock()`` value from which on no SDP is started.
    interior_min_leaves : int
        An interior node gets its own SDP bound only when it has at least this many leaves.
    progress : callable (str) -> None, optional
        Told about every SDP.
    clock : callable () -> float
        Time source of the deadline (``time.perf_counter``; tests pass a counter).
    batch : int
        SDPs a row collects before solving them at once (the workers available).
    solve_many : callable, optional
        Solves a list of (inputs, disturbed, bound) at once (e.g. on worker processes), with
        ``evaluate``'s results; without it a batch is solved one by one.
    """

    def __init__(
        self,
        n: int,
        evaluate: Evaluator,
        stabilisable: Callable[[int], bool],
        disturbance: str,
        *,
        group: SymmetryGroup | None = None,
        allowed: int | None = None,
        required: int = 0,
        deadline: float | None = None,
        interior_min_leaves: int = 2,
        progress: Progress | None = None,
        clock: Callable[[], float] = time.perf_counter,
        batch: int = 1,
        solve_many: BatchEvaluator | None = None,
    ) -> None:
        if batch < 1:
            raise ValueError(f"batch must be at least 1, got {batch}")
        if disturbance not in ("actuator", "external"):
            raise ValueError(f"disturbance must be 'actuator' or 'external', got {disturbance!r}")
        self.n = n
        self.full = (1 << n) - 1
        self.allowed = self.full if allowed is None else allowed
        self.required = required
        self.disturbance = disturbance
        base = group if group is not None else SymmetryGroup(n, (tuple(range(n)),))
        self.group = base.restricted([self.allowed, self.required])
        self._evaluate = evaluate
        self.batch = batch
        self._solve_many = solve_many
        self._stab = stabilisable
        self._stab_memo: dict[int, bool] = {}
        self.memo: dict[tuple[int, int], Evaluation] = {}
        self.deadline = deadline
        self.clock = clock
        self.interior_min_leaves = interior_min_leaves
        self.progress = progress
        self.nodes = 0
        self.sdps = 0
        self.solver_calls = 0
        self.memo_hits = 0
        self.log: list[str] = []
        # a selection the dive for a first incumbent starts from (the last row's optimum)
        self.hint = 0
        # dominance table: every image of every evaluation
        self._tab_I: list[int] = []
        self._tab_W: list[int] = []
        self._tab_lo: list[float] = []
        self._tab_mu: list[float] = []
        self._tab_z: list[NDArray[np.float64]] = []
        self._arr: tuple[Any, ...] | None = None
        self._barr: tuple[Any, ...] | None = None

    # ------------------------------------------------------------------ evaluations
    def W_of(self, S: int) -> int:
        """Disturbance channels of selection S."""
        return S if self.disturbance == "actuator" else self.full

    def stabilisable(self, I: int) -> bool:
        key = self.group.canonical(I)
        if key not in self._stab_memo:
            self._stab_memo[key] = bool(self._stab(I))
        return self._stab_memo[key]

    def known(self, I: int, W: int) -> Evaluation | None:
        """The memoised evaluation of (I, W)'s orbit, without an SDP."""
        return self.memo.get(self.group.canonical_pair(I, W))

    def evaluate(self, I: int, W: int, bound: bool = False) -> Evaluation:
        """g(I, W), memoised by orbit; an SDP only on a miss (counted in ``sdps``)."""
        key = self.group.canonical_pair(I, W)
        ev = self.memo.get(key)
        if ev is not None:
            self.memo_hits += 1
            return ev
        if self.deadline is not None and self.clock() >= self.deadline:
            raise SearchDeadline
        with sdp_deadline(self._wall_deadline()):
            ev = self._evaluate(key[0], key[1], bound)
        self._record(key, ev)
        return ev

    def _wall_deadline(self) -> float | None:
        """The deadline on the wall clock the SDPs check (only for the real clock)."""
        if self.deadline is None or self.clock is not time.perf_counter:
            return None
        return time.time() + (self.deadline - time.perf_counter())

    def evaluate_many(self, requests: list[tuple[int, int, bool]]) -> list[Evaluation]:
        """g(I, W) for every (I, W, bound) requested; the memo's misses (one per orbit) are
        solved at once through ``solve_many``.  Counted in ``sdps`` like :meth:`evaluate`."""
        keys = [self.group.canonical_pair(I, W) for I, W, _ in requests]
        todo: dict[tuple[int, int], bool] = {}
        for key, (_, _, bound) in zip(keys, requests, strict=True):
            if key in self.memo:
                self.memo_hits += 1
            else:
                todo[key] = todo.get(key, False) or bound
        if todo:
            if self.deadline is not None and self.clock() >= self.deadline:
                raise SearchDeadline
            asked = [(I, W, b) for (I, W), b in todo.items()]
            with sdp_deadline(self._wall_deadline()):
                if self._solve_many is not None and len(asked) > 1:
                    evs = self._solve_many(asked)
                else:
                    evs = [self._evaluate(I, W, b) for I, W, b in asked]
            for key, ev in zip(todo, evs, strict=True):
                self._record(key, ev)
        return [self.memo[key] for key in keys]

    def _record(self, key: tuple[int, int], ev: Evaluation) -> None:
        self.sdps += 1
        self.solver_calls += ev.solver_calls
        self.memo[key] = ev
        self._add_images(ev)
        if self.progress is not None:
            self.progress(
                f"SDP {self.sdps}: inputs {_esas(ev.inputs)}, disturbed {_esas(ev.disturbed)}:"
                f" mu = {ev.mu:.6g}"
            )

    def seed(self, known: Iterable[Evaluation]) -> None:
        """Put evaluations of another search of the same SDPs into the memo, without counting
        SDPs.  Only those that are their orbit's representative under this search's group
        are taken (the memo and the dominance table assume the stored evaluation is the
        representative's); with a trivial group that is every one."""
        for ev in known:
            key = self.group.canonical_pair(ev.inputs, ev.disturbed)
            if key == (ev.inputs, ev.disturbed) and key not in self.memo:
                self.memo[key] = ev
                self._add_images(ev)

    def _add_images(self, ev: Evaluation) -> None:
        seen: set[tuple[int, int]] = set()
        for g in self.group.elements:
            I, W = self.group.image(g, ev.inputs), self.group.image(g, ev.disturbed)
            if (I, W) in seen:
                continue
            seen.add((I, W))
            z = np.full(self.n, np.nan)
            if ev.z is not None:
                z[list(g)] = ev.z
            self._tab_I.append(I)
            self._tab_W.append(W)
            self._tab_lo.append(ev.lower)
            self._tab_mu.append(ev.mu if ev.certified else math.inf)
            self._tab_z.append(z)
        self._arr = None
        self._barr = None

    def _arrays(self) -> tuple[Any, ...]:
        if self._arr is None:
            self._arr = (
                np.array(self._tab_I, dtype=object),
                np.array(self._tab_W, dtype=object),
                np.array(self._tab_lo, dtype=float),
                np.array(self._tab_z, dtype=float).reshape(-1, self.n),
            )
        return self._arr

    def value_upper(self, I: int, W: int) -> float:
        """Upper bound on g(I, W) from the memo: certified values of (I', W') with I' <= I,
        W' >= W (fewer inputs and more disturbance can only be worse); inf if none."""
        best = math.inf
        for i, w, mu in zip(self._tab_I, self._tab_W, self._tab_mu, strict=True):
            if mu < best and (i & ~I) == 0 and (W & ~w) == 0:
                best = mu
        return best

    def node_lower(self, L: int, U: int, k: int | None) -> tuple[float, int]:
        """Cheap lower bound (no SDP) for completions L <= S <= U with |S| = k (any if None).

        Returns the bound and the index of the table entry that gave it (-1: none).
        """
        if not self._tab_I:
            return 0.0, -1
        I, W, lo, Z = self._arrays()
        wmin = L if self.disturbance == "actuator" else self.full
        ok = np.array([(i & U) == U for i in I], dtype=bool)
        if not ok.any():
            return 0.0, -1
        best, arg = 0.0, -1
        primal = ok & np.array([(w & ~wmin) == 0 for w in W], dtype=bool)
        if primal.any():
            j = int(np.flatnonzero(primal)[np.argmax(lo[primal])])
            best, arg = float(lo[j]), j
        has_z = ok & ~np.isnan(Z[:, 0])
        if has_z.any():
            wbits = mask_to_gamma(wmin, self.n)
            c = Z[has_z][:, wbits].sum(axis=1)
            m = (k - L.bit_count()) if (k is not None and self.disturbance == "actuator") else 0
            if m > 0:
                free = mask_to_gamma(U & ~L, self.n)
                zf = np.sort(Z[has_z][:, free], axis=1)[:, :m]
                c = c + zf.sum(axis=1)
            vals = lo[has_z] * np.sqrt(np.clip(c, 0.0, None) * (1.0 - REL_TOL))
            j2 = int(np.argmax(vals))
            if vals[j2] > best:
                best, arg = float(vals[j2]), int(np.flatnonzero(has_z)[j2])
        return best, arg

    def leafwise_lower(self, L: int, U: int, k: int, thr: float) -> tuple[float, int]:
        """Lower bound (no SDP) by bounding each completion L <= S <= U, |S| = k, on its own.

        Each S gets the best memoised bound that holds for it alone: entries with I' >= S
        (not only I' >= U) and W' <= W(S) (primal) or the dual transfer with c = z(W(S))
        exactly.  Returns the smallest over the stabilisable completions (inf if none) and
        how many stay below ``thr``: the leaves the node's own SDP could still save.  Costs
        one pass over the completions, so only for nodes with few of them (``LEAFWISE_MAX``).
        """
        free = _esas(U & ~L)
        m = k - L.bit_count()
        comps = []
        for c in itertools.combinations(free, m):
            S = L | sum(1 << (e - 1) for e in c)
            if self.stabilisable(S):
                comps.append(S)
        if not comps:
            return math.inf, 0
        if not self._tab_I:
            return 0.0, len(comps)
        Ib, Wb, lo, Z = self._bool_arrays()
        Sb = np.array([mask_to_gamma(S, self.n) for S in comps], dtype=np.int64)
        WS = Sb if self.disturbance == "actuator" else np.ones_like(Sb)
        sup = (Sb @ (1 - Ib).T) == 0  # S <= I'
        within = ((1 - WS) @ Wb.T) == 0  # W' <= W(S)
        has_z = ~np.isnan(Z[:, 0])
        c = WS @ np.nan_to_num(Z).T
        dual = np.where(has_z[None, :], lo[None, :] * np.sqrt(np.clip(c, 0.0, None)
                                                              * (1.0 - REL_TOL)), 0.0)
        vals = np.where(sup, np.maximum(np.where(within, lo[None, :], 0.0), dual), 0.0)
        per_leaf = vals.max(axis=1)
        return float(per_leaf.min()), int(np.count_nonzero(per_leaf < thr))

    def _bool_arrays(self) -> tuple[Any, ...]:
        if self._barr is None:
            _, _, lo, Z = self._arrays()
            self._barr = (
                np.array([mask_to_gamma(i, self.n) for i in self._tab_I], dtype=np.int64),
                np.array([mask_to_gamma(w, self.n) for w in self._tab_W], dtype=np.int64),
                lo, Z,
            )
        return self._barr

    # ------------------------------------------------------------------ one row
    def _better(self, ev: Evaluation, inc: Evaluation | None) -> bool:
        if not ev.certified or not math.isfinite(ev.mu):
            return False
        if inc is None:
            return True
        if ev.mu != inc.mu:
            return ev.mu < inc.mu
        return self.group.sort_key(ev.inputs) < self.group.sort_key(inc.inputs)

    def best_known(self, k: int) -> Evaluation | None:
        """Best memoised leaf with |S| = k within the allowed/required ESAs."""
        inc = None
        for ev in self.memo.values():
            S = ev.inputs
            if (
                S.bit_count() == k and ev.disturbed == self.W_of(S)
                and (S & ~self.allowed) == 0 and (self.required & ~S) == 0
                and self._better(ev, inc)
            ):
                inc = ev
        return inc

    def row(self, k: int, cutoff: float = math.inf, root_lower: float = 0.0) -> RowOutcome:
        """Best selection with exactly k ESAs on and mu below ``cutoff``, proven.

        Returns ``best`` None when no selection of this size reaches below ``cutoff`` (then
        ``lower`` >= cutoff is proven).  ``root_lower`` is a bound the caller has proven for
        the whole row (e.g. the next row's optimum under ``external``).  On the deadline,
        ``proven`` is false and ``lower`` is the smallest bound of the nodes left open.

        With ``batch`` > 1 the nodes are visited in the serial order until ``batch`` of them
        wait for an SDP not in the memo; those SDPs are solved at once, then the nodes resume
        in the order they were visited.  Every pruning test stays valid (bounds only ever
        rise), so the optimum is the serial one; only the nodes and SDPs spent differ.
        """
        n0, s0 = self.nodes, self.sdps
        L0, U0 = self.required, self.allowed
        if not L0.bit_count() <= k <= U0.bit_count():
            return RowOutcome(k, None, math.inf, True, 0, 0)
        inc = self.best_known(k)
        if inc is not None and not inc.mu < cutoff:
            inc = None
        counter = 0
        heap: list[tuple[float, int, int, int, int, bool]] = []

        def push(lb: float, L: int, U: int, bounded: bool) -> None:
            nonlocal counter
            counter += 1
            heapq.heappush(heap, (lb, -L.bit_count() - (self.n - U.bit_count()), counter, L, U,
                                  bounded))

        def pop() -> tuple[float, int, int, int, int, bool]:
            # until a first incumbent exists, dive: deepest node first, "on" child first
            if inc is not None:
                return heapq.heappop(heap)
            j = min(range(len(heap)), key=lambda t: (heap[t][1], heap[t][2]))
            item = heap[j]
            heap[j] = heap[-1]
            heap.pop()
            heapq.heapify(heap)
            return item

        def threshold() -> float:
            return min(cutoff, inc.mu if inc is not None else math.inf)

        def visit(lb: float, L: int, U: int, bounded: bool) -> _Wait | None:
            """Prune, branch, or name the SDP the node waits for."""
            thr = threshold()
            if not self.stabilisable(U):
                return None
            cheap, arg = self.node_lower(L, U, k)
            lb = max(lb, cheap)
            if lb >= thr:
                return None
            nL, nU = L.bit_count(), U.bit_count()
            if nL == k or nU == k:
                S = L if nL == k else U
                if not self.stabilisable(S):
                    return None
                return _Wait(lb, L, U, bounded, S, self.W_of(S), False)
            wmin = L if self.disturbance == "actuator" else self.full
            leaves = math.comb(nU - nL, k - nL)
            if leaves <= LEAFWISE_MAX:
                each, leaves = self.leafwise_lower(L, U, k, thr)
                lb = max(lb, each)
                if lb >= thr:
                    return None
            # the node's own SDP only when it can prune: not before a threshold exists,
            # nor when the memo already shows g(U, W_min) < threshold (e.g. a leaf S <= U
            # with W(S) >= W_min)
            if (not bounded and wmin and leaves >= self.interior_min_leaves
                    and math.isfinite(thr) and self.value_upper(U, wmin) >= thr):
                return _Wait(lb, L, U, bounded, U, wmin, True)
            self._branch(L, U, k, arg, lb, push, diving=inc is None)
            return None

        def resume(w: _Wait, ev: Evaluation) -> None:
            nonlocal inc
            if w.node_bound:
                cheap, _ = self.node_lower(w.L, w.U, k)
                push(max(w.lb, cheap), w.L, w.U, True)
                return
            if ev.mu < cutoff and self._better(ev, inc):
                inc = ev
                self.log.append(f"row {k}: incumbent {_esas(w.I)} mu = {ev.mu:.6g}")
            seen_leaves.append(ev)

        push(root_lower, L0, U0, False)
        proven = True
        seen_leaves: list[Evaluation] = []
        waiting: list[_Wait] = []
        while True:
            if heap and heap[0][0] < threshold() and len(waiting) < self.batch:
                lb, _, _, L, U, bounded = pop()
                if lb >= threshold():
                    continue
                self.nodes += 1
                w = visit(lb, L, U, bounded)
                if w is None:
                    continue
                if self.known(w.I, w.W) is None:
                    waiting.append(w)
                else:
                    resume(w, self.evaluate(w.I, w.W, w.node_bound))
                continue
            if not waiting:
                break
            try:
                evs = self.evaluate_many([(w.I, w.W, w.node_bound) for w in waiting])
            except SearchDeadline:
                for w in waiting:
                    push(w.lb, w.L, w.U, w.bounded)
                proven = False
                break
            for w, ev in zip(waiting, evs, strict=True):
                resume(w, ev)
            waiting = []
        # a leaf is settled when it is the incumbent or a lower bound on it (its own, or one
        # the memo gives now) reaches the final threshold (to the tolerance); an SDP that was
        # not solved to optimality is not.  The memo's bound matters for leaves a batch
        # solved beside the one that lowered the threshold.
        thr = threshold()
        # (selection, the best bound on it) for the leaves not settled
        uncertain = [
            (ev.inputs, max(ev.lower, memo_lb)) for ev in seen_leaves
            if ev is not inc and ev.lower < thr * (1.0 - 2.0 * REL_TOL)
            and (memo_lb := self.node_lower(ev.inputs, ev.inputs, k)[0])
            < thr * (1.0 - 2.0 * REL_TOL)
        ]
        if uncertain:
            self.log.append(
                f"row {k}: no bound of their own (no usable dual, no converged solve) for "
                f"{[_esas(S) for S, _ in uncertain]}, only the memo's "
                f"(>= {min(lb for _, lb in uncertain):.6g}); the row is not proven"
            )
        if proven and not uncertain:
            # every node left has a bound >= the incumbent (or the cutoff)
            lower = inc.mu if inc is not None else (
                min(cutoff, heap[0][0]) if heap else cutoff)
        else:
            proven = False
            # an unsettled leaf still has the bound the memo gives it (e.g. the root's dual)
            open_lb = min([h[0] for h in heap] + [lb for _, lb in uncertain] + [math.inf])
            lower = min(open_lb, inc.mu) if inc is not None else open_lb
        return RowOutcome(k, inc, lower, proven, self.nodes - n0, self.sdps - s0)

    def _branch(
        self, L: int, U: int, k: int, arg: int, lb: float,
        push: Callable[[float, int, int, bool], None], *, diving: bool = False,
    ) -> None:
        """Split on one free ESA (or its orbit under the node's stabiliser).

        While diving for a first incumbent the "on" child takes the hinted ESAs first (the
        previous row's optimum), then the free ESA the dual charges least; afterwards the
        branching ESA is the one it charges most (its "on" child gets the largest bound).
        """
        free = U & ~L
        stab = self.group.stabiliser([L, U]) if self.group.order > 1 else [tuple(range(self.n))]
        orbits = element_orbits(stab, free)
        z = self._arrays()[3][arg] if arg >= 0 else None
        has_z = z is not None and not np.isnan(z[0])
        if diving and self.hint & free:
            i = _esas(self.hint & free)[0] - 1
        elif has_z:
            sign = -1.0 if diving else 1.0
            i = max(_esas(free), key=lambda e: (sign * z[e - 1], -e)) - 1  # type: ignore[index]
        else:
            i = _esas(free)[0] - 1
        orbit = next(o for o in orbits if (o >> i) & 1)
        for cL, cU in ((L | (1 << i), U), (L, U & ~orbit)):
            if cL.bit_count() <= k <= cU.bit_count():
                cheap, _ = self.node_lower(cL, cU, k)
                push(max(lb, cheap), cL, cU, False)

    def unsearched_row(self, k: int) -> RowOutcome:
        """Row k as far as the memo knows it, without a search: its best memoised selection
        and the bound node_lower gives the whole row; proven when that bound meets the
        selection (as for the row of every available ESA once its SDP is solved)."""
        lb, _ = self.node_lower(self.required, self.allowed, k)
        best = self.best_known(k)
        if best is not None and k == self.allowed.bit_count():
            lb = max(lb, best.lower)  # the row's only selection: its own bound
        met = best is not None and lb >= best.mu * (1.0 - 2.0 * REL_TOL)
        return RowOutcome(k, best, lb, met, 0, 0)

    # ------------------------------------------------------------------ time-limited starts
    def _anytime_start(self, ks: list[int], incumbents: bool) -> None:
        """Under a time limit, bounds and selections for every row before any row's search.

        A row's search dives for its incumbent before it spends SDPs on bounds, so a search
        stopped early held no bound at all (16 ESAs, 30 s: lower bound 0) and the rows after
        the stopped one had no selection.  One SDP with every available ESA on gives every
        node a bound through its dual charges (item 4 of the module text: I_e contains every
        U); with ``incumbents``, each row k then gets the selection of the k ESAs that dual
        charges least (the required ones first), one SDP each, so that a front stopped in its
        first row still has a certified selection in every row.
        """
        if self.deadline is None:
            return
        try:
            root = self.evaluate(self.allowed, self.W_of(self.allowed), bound=True)
            if not incumbents:
                return
            charge = root.z if root.z is not None else np.zeros(self.n)
            free = sorted(_esas(self.allowed & ~self.required), key=lambda e: (charge[e - 1], e))
            for k in ks:
                m = k - self.required.bit_count()
                if m < 0 or m > len(free) or k < 1:
                    continue
                # the m - 1 cheapest and the cheapest further ESA that makes it stabilisable
                # (an end of a long chain alone is not, numerically)
                base = self.required | sum(1 << (e - 1) for e in free[:max(m - 1, 0)])
                tries = [base] if m == 0 else [base | 1 << (e - 1) for e in free[m - 1:]]
                S = next((T for T in tries if self.stabilisable(T)), None)
                if S is not None:
                    self.evaluate(S, self.W_of(S))
        except SearchDeadline:
            return

    # ------------------------------------------------------------------ problems
    def fewest(self, target_mu: float) -> tuple[RowOutcome | None, list[RowOutcome]]:
        """Fewest ESAs with mu <= target_mu, tie-broken by the smallest mu.

        ``actuator``: rows k = 1, 2, ... until one reaches the target (mu is not monotone in
        the selection).  ``external``: mu is monotone, so "row k feasible" is monotone in k
        and is bisected.
        """
        cutoff = math.nextafter(target_mu, math.inf)
        lo = max(1, self.required.bit_count())
        hi = self.allowed.bit_count()
        rows: dict[int, RowOutcome] = {}
        self._anytime_start([], incumbents=False)

        def probe(k: int) -> RowOutcome:
            if k not in rows:
                rows[k] = self.row(k, cutoff)
                r = rows[k]
                self.log.append(
                    f"row {k}: " + (f"best {_esas(r.best.inputs)} mu = {r.best.mu:.6g}"
                                    if r.best else f"no selection with mu <= {target_mu:.6g}")
                    + ("" if r.proven else " (time limit)")
                )
            return rows[k]

        if self.disturbance == "external":
            if hi < lo:
                return None, []
            top = probe(hi)
            if top.best is None:
                return None, list(rows.values())
            while lo < hi:
                mid = (lo + hi) // 2
                r = probe(mid)
                if not r.proven:
                    break
                if r.best is not None:
                    hi = mid
                else:
                    lo = mid + 1
            return probe(hi), [rows[k] for k in sorted(rows)]
        for k in range(lo, hi + 1):
            r = probe(k)
            if r.best is not None or not r.proven:
                return r, [rows[j] for j in sorted(rows)]
            best_known = self.best_known(k)  # below the target in no case; still a good start
            self.hint = best_known.inputs if best_known is not None else self.hint
        return None, [rows[j] for j in sorted(rows)]

    def weighted(self, weight: float) -> tuple[RowOutcome | None, list[RowOutcome], float]:
        """Minimise mu(S) + weight |S| over non-empty S: every row with a cutoff."""
        best: RowOutcome | None = None
        best_obj = math.inf
        rows: list[RowOutcome] = []
        lower = math.inf
        lo = max(1, self.required.bit_count())
        ks = list(range(lo, self.allowed.bit_count() + 1))
        self._anytime_start(ks, incumbents=False)
        for k in ks:
            r = self.row(k, best_obj - weight * k)
            rows.append(r)
            lower = min(lower, r.lower + weight * k)
            if r.best is not None:
                self.hint = r.best.inputs
            if r.best is not None and r.best.mu + weight * k < best_obj:
                best_obj = r.best.mu + weight * k
                best = r
            if not r.proven:
                # the rows not searched bound the optimum too: by the memo, or by weight k
                for k2 in ks[ks.index(k) + 1:]:
                    lower = min(lower, self.unsearched_row(k2).lower + weight * k2)
                break
        return best, rows, min(lower, best_obj)

    def front(self) -> list[RowOutcome]:
        """Every row k, shared memo; stops at the deadline (rows not reached are left out).

        ``external``: mu is monotone, so the optimum of row k + 1 bounds row k from below
        (every k-set lies in a (k+1)-set); the rows are swept from N down and each starts
        from that bound.  ``actuator``: no such order exists; rows go from 1 up.
        """
        rows: list[RowOutcome] = []
        lo = max(1, self.required.bit_count())
        ks = list(range(lo, self.allowed.bit_count() + 1))
        if self.disturbance == "external":
            ks.reverse()
        self._anytime_start(ks, incumbents=True)
        below = 0.0
        for k in ks:
            r = self.row(k, root_lower=below if self.disturbance == "external" else 0.0)
            rows.append(r)
            if not r.proven:
                break
            if r.best is not None:
                below = max(below, r.best.lower)
                self.hint = r.best.inputs
        return sorted(rows, key=lambda r: r.k)


def build_search(
    model: Model, alpha: float, *, rho: float, u_max: float, p_min_eig: float,
    damaged: tuple[int, ...] | list[int], solver: str, deadline: float | None,
    progress: Progress | None, group: SymmetryGroup | None = None,
    evaluator: Evaluator | None = None, pool: ProblemPool | None = None,
) -> SelectionSearch:
    """The search of method C for a model: its SDP oracle, stabilisability test, symmetry
    group and the ESAs left by ``damaged``.  With a ``pool`` of more than one worker (and no
    ``evaluator`` given) every row solves ``pool.size`` SDPs at once on it."""
    n = model.n_u
    allowed = (1 << n) - 1
    for e in damaged:
        if not 1 <= int(e) <= n:
            raise ExoUserError(
                f"periods.damaged lists ESA {e}, but the network has ESAs 1..{n}; number ESAs "
                "from 1"
            )
        allowed &= ~(1 << (int(e) - 1))
    if allowed == 0:
        raise InfeasibleDesign(
            f"every ESA (1..{n}) is listed in periods.damaged; nothing is left to select; "
            "remove repaired ESAs from periods.damaged"
        )
    # the dual bounds need CVXOPT's duals; another configured solver runs through solve_mu
    duals = solver.lower() in ("auto", "cvxopt")
    ev = evaluator or sdp_evaluator(model, alpha, rho=rho, u_max=u_max, p_min_eig=p_min_eig,
                                    solver=solver, duals=duals)
    solve_many: BatchEvaluator | None = None
    batch = 1
    if pool is not None and evaluator is None and pool.size > 1:
        batch = pool.size

        def solve_many(requests: list[tuple[int, int, bool]]) -> list[Evaluation]:
            # the searcher's deadline, carried into the workers on the shared wall clock
            at = None if deadline is None else time.time() + (deadline - time.perf_counter())
            tasks = [SdpTask(model, float(alpha), rho, u_max, p_min_eig, solver, duals, I, W, b,
                             at) for I, W, b in requests]
            return pool.map(run_sdp_task, tasks)

    return SelectionSearch(
        n, ev, lambda I: is_stabilisable(model.A, model.Bu[:, mask_to_gamma(I, n)]),
        model.disturbance_model, group=group or network_symmetry_group(model), allowed=allowed,
        deadline=deadline, progress=progress, batch=batch, solve_many=solve_many,
    )


def method_c(
    model: Model, cfg: Config, progress: Progress | None = None, time_limit: float | None = None,
) -> MethodResult:
    """Method C: the proven optimal selection at a fixed alpha.

    With ``cfg.design.target_mu2`` set: the fewest ESAs with mu^2 <= target_mu2, tie-broken
    by the smallest mu (the paper's Scenario C: alpha = 0.1, mu^2 <= 0.4).  With it None:
    minimise mu + actuator_weight |S| (the paper's objective with T = 1).  alpha is
    ``cfg.design.alpha`` or 0.1; ``cfg.periods.damaged`` are forced off.  The SDPs run
    ``cfg.design.workers`` at a time on local processes (default 1: serially) or on the Dask
    cluster ``cfg.design.scheduler``; the result is the serial one.

    Raises
    ------
    InfeasibleDesign
        No selection reaches the target (proven), with the best value found and what to change.
    ExoUserError
        The time limit ran out before any selection meeting the target was certified.
    """
    t0 = time.perf_counter()
    d = cfg.design
    with ProblemPool(d.scheduler, d.workers or 1) as pool:
        return _method_c(model, cfg, progress, time_limit, pool, t0)


def _method_c(
    model: Model, cfg: Config, progress: Progress | None, time_limit: float | None,
    pool: ProblemPool, t0: float,
) -> MethodResult:
    d = cfg.design
    alpha = d.alpha if d.alpha is not None else DEFAULT_ALPHA
    rho, u_max = cfg.performance.rho, cfg.performance.u_max_N
    deadline = None if time_limit is None else t0 + float(time_limit)
    search = build_search(
        model, alpha, rho=rho, u_max=u_max, p_min_eig=d.p_min_eig,
        damaged=tuple(cfg.periods.damaged), solver=d.solver, deadline=deadline,
        progress=progress, pool=pool,
    )
    if d.target_mu2 is not None:
        target = math.sqrt(d.target_mu2)
        row, rows = search.fewest(target)
        if row is None or row.best is None:
            if rows and not all(r.proven for r in rows):
                raise ExoUserError(
                    f"method C: the time limit ({time_limit} s) ran out after {search.sdps} SDPs "
                    f"before any selection with mu^2 <= {d.target_mu2} was certified at "
                    f"alpha = {alpha}; give a longer --time-limit"
                )
            allowed = search.allowed
            full = search.evaluate(allowed, search.W_of(allowed))
            lows = [r.lower for r in rows if math.isfinite(r.lower)]
            raise InfeasibleDesign(
                f"method C: no selection of the available ESAs {_esas(allowed)} reaches "
                f"design.target_mu2 = {d.target_mu2} at alpha = {alpha} (proven: every "
                f"selection has mu^2 >= {min(lows, default=math.inf) ** 2:.4g}; with every "
                f"available ESA mu^2 = {full.mu ** 2:.4g}). Raise design.target_mu2, lower "
                "design.alpha, or repair ESAs listed in periods.damaged"
            )
        best = row.best
        lower, upper = row.lower, best.mu
        problem = f"fewest ESAs with mu^2 <= {d.target_mu2}"
    else:
        w = d.actuator_weight
        row, rows, lower = search.weighted(w)
        if row is None or row.best is None:
            raise InfeasibleDesign(
                f"method C: no selection of the ESAs {_esas(search.allowed)} is stabilisable "
                f"with a certified mu at alpha = {alpha}; lower design.alpha"
            )
        best = row.best
        upper = best.mu + w * best.inputs.bit_count()
        problem = f"minimise mu + {w} |S|"
    proven = all(r.proven for r in rows)
    syn = best.synthesis
    gap = max(upper - lower, 0.0) if proven is False else 0.0
    if proven:
        lower = upper
    result = BnBResult(
        gamma=mask_to_gamma(best.inputs, model.n_u), synthesis=syn, mu=best.mu, lower=lower,
        upper=upper, gap=gap, nodes=search.nodes, sdps=search.sdps,
        wall_s=time.perf_counter() - t0, proven=proven, log=list(search.log),
    )
    if progress is not None:
        progress(
            f"method C ({problem}): ESAs {_esas(best.inputs)}, certified mu = {best.mu:.6g}; "
            f"bounds [{lower:.6g}, {upper:.6g}], gap {gap:.3g}, "
            + ("proven" if proven else f"NOT proven (time limit {time_limit} s)")
            + f"; {search.nodes} nodes, {search.sdps} SDPs ({search.batch} at a time), "
            f"{result.wall_s:.1f} s"
        )
    records = [ev.synthesis.record for ev in search.memo.values() if ev.synthesis is not None]
    details: dict[str, object] = {
        "problem": problem, "alpha": alpha, "nodes": result.nodes, "sdps": result.sdps,
        "solver_calls": search.solver_calls, "memo_hits": search.memo_hits,
        "lower": result.lower, "upper": result.upper, "gap": result.gap, "proven": proven,
        "wall_s": result.wall_s, "gamma": result.gamma.astype(int).tolist(),
        "symmetry_order": search.group.order, "symmetry_rejected": list(search.group.rejected),
        "batch": search.batch,
        "rows": [(r.k, r.best.mu if r.best else None, r.lower, r.proven) for r in rows],
        "log": result.log,
        # the search's own record, without the synthesis (MethodResult carries it)
        "bnb": dataclasses.replace(result, synthesis=None),
    }
    curve = [(float(r.k), float(r.best.mu)) for r in rows if r.best is not None]
    return MethodResult("C", syn, result.lower, result.upper, result.gap, curve, records, details)
