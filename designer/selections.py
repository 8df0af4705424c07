"""Selections of a rotation generated best first by the node bounds of method C.

The rotation (:mod:`designer.rotation`) needs every selection that could enter a better
schedule than its incumbent, and a bound on all the others; this is the branch and bound of
:mod:`designer.bnb` (same node bounds, memo and symmetry) turned into a stream of certified
selections that stops at a threshold the caller moves.
"""

from __future__ import annotations

import heapq
import math
from collections.abc import Callable

from designer.bnb import REL_TOL, Evaluation, SearchDeadline, SelectionSearch

__all__ = ["NODE_SDP_REACH", "BestFirstSelections"]

# A node whose set of ESAs that must be on (L) already had an SDP bound up its branch gets
# another only when its bound is within this fraction of the threshold: removing one ESA from
# U raised such bounds by a few per cent on the paper's network (0.157 -> 0.176 for L = {1}
# against a threshold of 0.306), so a node far below cannot prune and is split instead.
NODE_SDP_REACH = 0.9


def _bits(mask: int) -> int:
    return mask.bit_count()


# stages of a heap entry: no SDP bound yet for its L on its branch, one for an ancestor with
# the same L, its own
_FRESH, _KNOWN, _BOUNDED = 0, 1, 2


class BestFirstSelections:
    """Selections L <= S <= U, |S| in ``sizes``, generated best first by their bounds.

    Best-first on node lower bounds, each refined lazily when its node reaches the top of the
    heap: the cheap bound of the memo first (the dual transfer of :mod:`designer.bnb`, no
    SDP), recomputed every time the node comes back to the top because the memo has grown
    since; then a leaf gets its SDP value (if some period admits it) and an interior node
    its own SDP bound g(U, W_min) when it can prune: the first node of a branch with this L
    (stage ``_FRESH``), or a later one within ``NODE_SDP_REACH`` of ``threshold``
    (``_KNOWN``), and never when the memo already shows that bound below ``threshold``;
    otherwise the node is split.  Nothing at or
    above ``threshold`` is expanded: the caller sets it to the cost from which on no selection
    can enter a better schedule.  Up to ``search.batch`` SDPs from the top of the heap are
    solved at once (on the search's workers).
    """

    def __init__(self, search: SelectionSearch, sizes: range, weight: float) -> None:
        self.search = search
        self.weight = weight
        self.threshold = math.inf
        # placeable(S): some period's forced_on/forced_off admit S (else no SDP for it)
        self.placeable: Callable[[int], bool] = lambda S: True
        self.heap: list[tuple[float, int, int, int, int, int]] = []
        self.counter = 0
        for k in sizes:
            if _bits(search.allowed) >= k and search.stabilisable(search.allowed):
                self._push(weight * k, 0, search.allowed, k, _FRESH)

    def _push(self, key: float, L: int, U: int, k: int, stage: int) -> None:
        self.counter += 1
        heapq.heappush(self.heap, (key, self.counter, L, U, k, stage))

    def next_key(self) -> float:
        """A lower bound on the cost of every selection not yet generated."""
        return self.heap[0][0] if self.heap else math.inf

    def _wmin(self, L: int) -> int:
        return L if self.search.disturbance == "actuator" else self.search.full

    def step(self) -> list[tuple[float, int, Evaluation]] | None:
        """The certified selections found in one round (one batch of SDPs) as (cost, mask,
        evaluation); None when every node left is at or above ``threshold``."""
        s, w = self.search, self.weight
        done: list[tuple[float, int, Evaluation]] = []
        asks: list[tuple[float, int, int, int, bool]] = []
        while self.heap and len(asks) < s.batch:
            key, _, L, U, k, stage = self.heap[0]
            if key >= self.threshold:
                break
            heapq.heappop(self.heap)
            cheap = s.node_lower(L, U, k)[0] + w * k
            if cheap > key * (1 + REL_TOL):
                self._push(cheap, L, U, k, stage)
                continue
            if _bits(L) == k or _bits(U) == k:
                S = L if _bits(L) == k else U
                if not s.stabilisable(S):
                    continue
                if self.placeable(S):
                    asks.append((key, S, S, k, True))
                continue
            wmin = self._wmin(L)
            if (wmin and (stage == _FRESH or (stage == _KNOWN
                          and key >= NODE_SDP_REACH * self.threshold))
                    and s.value_upper(U, wmin) + w * k >= self.threshold):
                asks.append((key, L, U, k, False))
                continue
            free = U & ~L
            bit = free & -free
            if _bits(L) + 1 <= k:
                self._push(key, L | bit, U, k, _FRESH)
            Uo = U & ~bit
            if _bits(Uo) >= k and s.stabilisable(Uo):
                self._push(key, L, Uo, k, _KNOWN if wmin else _FRESH)
        if not asks:
            return None
        reqs = [(L, s.W_of(L), False) if leaf else (U, self._wmin(L), True)
                for _, L, U, _, leaf in asks]
        try:
            evs = s.evaluate_many(reqs)
        except SearchDeadline:
            for key, L, U, k, leaf in asks:
                self._push(key, L, U, k, _BOUNDED if leaf else _FRESH)
            raise
        for (key, L, U, k, leaf), ev in zip(asks, evs, strict=True):
            if leaf:
                if ev.certified and math.isfinite(ev.mu):
                    done.append((ev.mu + w * k, L, ev))
                continue
            bound = max(ev.lower, s.node_lower(L, U, k)[0]) + w * k
            self._push(max(key, bound), L, U, k, _BOUNDED)
        return done
