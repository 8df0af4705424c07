"""Method C's branch and bound against brute-force enumeration, and its proofs' ingredients.

Two oracles: a synthetic one with the structure of the SDP (non-increasing in the inputs,
non-decreasing in the disturbance channels, an exact additive dual, unstabilisable input sets,
an exact symmetry), cheap enough to check many random networks; and the real SDP on 4-ESA
networks (a chain of 4 and 2 fibres of 2) under both disturbance models.
"""

from __future__ import annotations

import dataclasses
import itertools
import math
from functools import cache

import numpy as np
import pytest

from designer import bnb
from designer.bnb import (
    REL_TOL,
    Evaluation,
    SelectionSearch,
    build_search,
    mask_to_gamma,
    method_c,
    sdp_evaluator,
)
from designer.config import default_config_text, parse_config
from designer.exceptions import InfeasibleDesign
from designer.model import build_model, is_stabilisable
from designer.symmetry import SymmetryGroup, network_symmetry_group, trivial_group

RHO, UMAX, ALPHA = 2.8284, 250.0, 0.1


# ---------------------------------------------------------------- synthetic oracle
class Synthetic:
    """mu(I, W)^2 = sum_{w in W} a_w / (1 + sum_{i in I} c_iw)  (+ a max term if not additive).

    The additive form has an exact dual: z_w proportional to the w-th term.  Input sets
    missing one of ``modes`` are unstabilisable.  With ``mirror`` the data are mirror
    symmetric, so the mirror is an exact symmetry.
    """

    def __init__(self, n: int, seed: int, *, mirror: bool, additive: bool) -> None:
        rng = np.random.default_rng(seed)
        self.n = n
        a = rng.uniform(0.2, 2.0, n)
        q = rng.uniform(0.2, 1.5, n)
        idx = np.arange(n)
        if mirror:
            a = 0.5 * (a + a[::-1])
            q = 0.5 * (q + q[::-1])
            dist = np.abs(idx[:, None] - idx[None, :])
        else:
            dist = np.abs(idx[:, None] - idx[None, :]) + rng.uniform(0, 0.5, (n, n))
        self.a = a
        self.c = np.exp(-0.7 * dist) * q[:, None] * q[None, :] * 3.0
        self.b = rng.uniform(0.0, 0.3, n) if not additive else np.zeros(n)
        if mirror:
            self.b = 0.5 * (self.b + self.b[::-1])
        self.additive = additive
        # two "modes": one needs an ESA in the left part, the other in the right part
        half = n // 2
        self.modes = [(1 << half) - 1 if mirror else (1 << (half + 1)) - 1,
                      ((1 << n) - 1) & ~((1 << (n - half)) - 1)]
        self.calls = 0

    def stabilisable(self, I: int) -> bool:
        return all(I & m for m in self.modes)

    def terms(self, I: int, W: int) -> np.ndarray:
        g, w = mask_to_gamma(I, self.n), mask_to_gamma(W, self.n)
        t = self.a / (1.0 + self.c[g].sum(axis=0))
        return np.where(w, t, 0.0)

    def value(self, I: int, W: int) -> float:
        if not self.stabilisable(I):
            return math.inf
        t = self.terms(I, W)
        extra = 0.0
        if not self.additive and W:
            g = mask_to_gamma(I, self.n)
            extra = float(np.max(np.where(mask_to_gamma(W, self.n), self.b, 0.0))
                          / (1.0 + g.sum()))
        return math.sqrt(float(t.sum()) + extra)

    def evaluate(self, I: int, W: int, bound: bool = False) -> Evaluation:
        self.calls += 1
        mu = self.value(I, W)
        if not math.isfinite(mu):
            return Evaluation(I, W, math.inf, math.inf, False)
        z = None
        if self.additive:
            allt = self.a / (1.0 + self.c[mask_to_gamma(I, self.n)].sum(axis=0))
            z = allt / (mu * mu)
        return Evaluation(I, W, mu, mu * (1 - REL_TOL), True, z, None)

    def group(self, mirror: bool) -> SymmetryGroup:
        if not mirror:
            return trivial_group(self.n)
        return SymmetryGroup(self.n, (tuple(range(self.n)), tuple(range(self.n))[::-1]))


def brute_rows(f, n: int, disturbance: str, allowed: int, required: int = 0):
    """For every k: (best value, set of optimal masks) by enumeration."""
    full = (1 << n) - 1
    rows = {}
    for k in range(1, n + 1):
        best, arg = math.inf, set()
        for c in itertools.combinations(range(n), k):
            S = sum(1 << i for i in c)
            if S & ~allowed or required & ~S:
                continue
            v = f(S, S if disturbance == "actuator" else full)
            if v < best - 1e-12:
                best, arg = v, {S}
            elif abs(v - best) <= 1e-12 and math.isfinite(v):
                arg.add(S)
        rows[k] = (best, arg)
    return rows


CASES = [
    (n, seed, dist, mirror, additive)
    for n, seed in ((5, 1), (6, 2), (7, 3), (8, 4))
    for dist in ("actuator", "external")
    for mirror in (False, True)
    for additive in (True, False)
]


@pytest.mark.parametrize(("n", "seed", "dist", "mirror", "additive"), CASES)
def test_synthetic_front_fewest_weighted_equal_brute_force(n, seed, dist, mirror, additive):
    syn = Synthetic(n, seed, mirror=mirror, additive=additive)
    full = (1 << n) - 1
    damaged = (1 << (seed % n)) if seed % 2 == 0 else 0
    allowed = full & ~damaged
    brute = brute_rows(syn.value, n, dist, allowed)

    def search():
        return SelectionSearch(n, syn.evaluate, syn.stabilisable, dist,
                               group=syn.group(mirror), allowed=allowed)

    s = search()
    for r in s.front():
        bv, bset = brute[r.k]
        assert r.proven
        if math.isfinite(bv):
            assert r.best is not None
            assert r.best.mu == pytest.approx(bv, rel=1e-12)
            orbit = s.group.orbit(r.best.inputs)
            assert orbit & bset, (r.k, bin(r.best.inputs), [bin(b) for b in bset])
            assert r.lower == pytest.approx(bv, rel=1e-12)
        else:
            assert r.best is None
    # fewest ESAs below a target placed between two rows' values
    finite = sorted(v for v, _ in brute.values() if math.isfinite(v))
    for target in (finite[len(finite) // 2] * 1.0000001, finite[0] * 0.999):
        want = next((k for k in sorted(brute) if brute[k][0] <= target), None)
        s = search()
        row, _ = s.fewest(target)
        if want is None:
            assert row is None or row.best is None
        else:
            assert row is not None and row.best is not None
            assert row.k == want
            assert row.best.mu == pytest.approx(brute[want][0], rel=1e-12)
    # weighted objective
    for w in (0.0, 0.05, 0.5):
        s = search()
        row, _, lower = s.weighted(w)
        obj = min(v + w * k for k, (v, _) in brute.items())
        assert row is not None and row.best is not None
        assert row.best.mu + w * row.k == pytest.approx(obj, rel=1e-12)
        assert lower <= obj * (1 + 1e-9)


def test_synthetic_search_saves_evaluations():
    """On an 8-ESA mirror-symmetric problem the front needs far fewer SDPs than 255."""
    syn = Synthetic(8, 11, mirror=True, additive=True)
    s = SelectionSearch(8, syn.evaluate, syn.stabilisable, "actuator", group=syn.group(True))
    rows = s.front()
    assert all(r.proven for r in rows)
    assert s.sdps == syn.calls
    assert s.sdps < 135  # the number of mirror classes: brute force over orbits


def test_deadline_returns_certified_incumbent_with_gap():
    syn = Synthetic(8, 5, mirror=False, additive=False)
    brute = brute_rows(syn.value, 8, "actuator", 255)
    full = SelectionSearch(8, Synthetic(8, 5, mirror=False, additive=False).evaluate,
                           syn.stabilisable, "actuator")
    assert full.row(4).proven and full.sdps > 10
    s = SelectionSearch(8, syn.evaluate, syn.stabilisable, "actuator", deadline=10,
                        clock=lambda: syn.calls)
    r = s.row(4)
    assert not r.proven
    assert s.sdps == 10
    assert r.best is not None and r.best.certified
    assert r.best.inputs.bit_count() == 4
    assert r.best.mu == pytest.approx(syn.value(r.best.inputs, r.best.inputs))
    assert r.lower <= brute[4][0] <= r.best.mu
    assert r.best.mu - r.lower > 0



@pytest.mark.parametrize("seed", [5, 6, 7])
def test_time_limited_front_has_a_selection_and_a_valid_bound_in_every_row(seed):
    """Stopped inside its first row, the front still certifies a selection of every size
    and bounds every row from below (the root SDP's dual), not by 0."""
    n = 8
    syn = Synthetic(n, seed, mirror=False, additive=True)
    brute = brute_rows(syn.value, n, "actuator", (1 << n) - 1)
    s = SelectionSearch(n, syn.evaluate, syn.stabilisable, "actuator", deadline=n + 3,
                        clock=lambda: syn.calls)
    rows = {r.k: r for r in s.front()}
    assert not all(r.proven for r in rows.values())
    for k in range(1, n + 1):
        best_mu = brute[k][0]
        r = rows.get(k)
        lower = r.lower if r is not None else s.node_lower(0, (1 << n) - 1, k)[0]
        best = r.best if r is not None else s.best_known(k)
        if not math.isfinite(best_mu):
            continue
        assert best is not None and best.certified and best.inputs.bit_count() == k
        assert best.mu == pytest.approx(syn.value(best.inputs, best.inputs))
        assert 0 < lower <= best_mu * (1 + 1e-12) <= best.mu * (1 + 1e-12)



def test_leaves_without_a_dual_keep_the_bound_the_memo_gives_them():
    """A leaf whose SDP left no usable dual (the 64-state singletons) is not proven, but its
    value is still bounded by the root SDP's dual transfer: the row's lower bound is that,
    not 0."""
    n = 8
    syn = Synthetic(n, 5, mirror=False, additive=True)
    brute = brute_rows(syn.value, n, "actuator", (1 << n) - 1)

    def no_leaf_duals(I: int, W: int, bound: bool = False) -> Evaluation:
        ev = syn.evaluate(I, W, bound)
        if I.bit_count() <= 2:
            return dataclasses.replace(ev, lower=0.0, z=None)
        # halved charges still bound (c is smaller), too weakly to prune every leaf
        return dataclasses.replace(ev, z=None if ev.z is None else 0.5 * ev.z)

    s = SelectionSearch(n, no_leaf_duals, syn.stabilisable, "actuator", deadline=1e9,
                        clock=lambda: syn.calls)
    row = {r.k: r for r in s.front()}[2]
    assert not row.proven and row.best is not None
    assert any("no bound of their own" in line for line in s.log)
    assert 0 < row.lower <= brute[2][0] <= row.best.mu


@pytest.mark.parametrize("dist", ["actuator", "external"])
@pytest.mark.parametrize(("seed", "stop"), [(5, 5), (5, 12), (6, 6), (7, 9), (8, 14)])
def test_time_limited_weighted_bound_covers_the_rows_not_searched(seed, stop, dist):
    """The weighted search stopped in row k must bound the rows after it as well: under
    ``external`` (seed 5) the optimum lies in row 8, below row 1's bound."""
    n = 8
    syn = Synthetic(n, seed, mirror=False, additive=seed % 2 == 1)
    brute = brute_rows(syn.value, n, dist, (1 << n) - 1)
    for w in (0.0, 0.01, 0.3):
        syn.calls = 0
        s = SelectionSearch(n, syn.evaluate, syn.stabilisable, dist, deadline=stop,
                            clock=lambda: syn.calls)
        row, _, lower = s.weighted(w)
        obj = min(v + w * k for k, (v, _) in brute.items())
        assert lower <= obj * (1 + 1e-9), (w, lower, obj)
        if row is not None and row.best is not None:
            assert obj <= row.best.mu + w * row.k + 1e-12


def test_orbital_branching_uses_the_group():
    syn = Synthetic(6, 7, mirror=True, additive=True)
    g = syn.group(True)
    s1 = SelectionSearch(6, syn.evaluate, syn.stabilisable, "actuator", group=g)
    s1.front()
    syn2 = Synthetic(6, 7, mirror=True, additive=True)
    s2 = SelectionSearch(6, syn2.evaluate, syn2.stabilisable, "actuator")
    s2.front()
    assert s1.sdps < s2.sdps
    for r1, r2 in zip(s1.front(), s2.front(), strict=True):
        assert (r1.best is None) == (r2.best is None)
        if r1.best is not None:
            assert r1.best.mu == pytest.approx(r2.best.mu, rel=1e-12)


# ---------------------------------------------------------------- the real SDP, 4 ESAs
def _cfg(fibres: int, per: int, dist: str, extra: str = ""):
    text = default_config_text()
    text = text.replace("fibres = 1", f"fibres = {fibres}")
    text = text.replace("esas_per_fibre = 8", f"esas_per_fibre = {per}")
    text = text.replace('disturbance_model = "actuator"', f'disturbance_model = "{dist}"')
    return parse_config(text + extra)


@cache
def _real(fibres: int, per: int, dist: str):
    """Model, a memoised SDP evaluator and the brute-force rows for a small network."""
    m = build_model(_cfg(fibres, per, dist))
    ev = sdp_evaluator(m, ALPHA, rho=RHO, u_max=UMAX)
    cache_ev: dict[tuple[int, int], Evaluation] = {}

    def cached(I: int, W: int, bound: bool = False) -> Evaluation:
        # a bound request also gets the dual; a leaf solved first as a leaf keeps none
        if (I, W) not in cache_ev or (bound and cache_ev[(I, W)].z is None):
            cache_ev[(I, W)] = ev(I, W, bound)
        return cache_ev[(I, W)]

    n = m.n_u
    brute = brute_rows(lambda I, W: cached(I, W).mu, n, dist, (1 << n) - 1)
    return m, cached, brute


REAL = [(1, 4, "actuator"), (2, 2, "actuator"), (1, 4, "external"), (2, 2, "external")]


@pytest.mark.parametrize(("fibres", "per", "dist"), REAL)
def test_real_bnb_equals_brute_force(fibres, per, dist):
    m, cached, brute = _real(fibres, per, dist)
    n = m.n_u

    def search():
        return build_search(m, ALPHA, rho=RHO, u_max=UMAX, p_min_eig=1e-7, damaged=(),
                             solver="auto", deadline=None, progress=None, evaluator=cached)

    s = search()
    for r in s.front():
        bv, _ = brute[r.k]
        assert r.proven
        if math.isfinite(bv):
            assert r.best is not None
            # the selection found is optimal up to the SDP tolerance
            assert r.best.mu <= bv * (1 + 1e-6)
            assert math.isclose(r.best.mu, bv, rel_tol=1e-6)
        else:
            assert r.best is None
    finite = {k: v for k, (v, _) in brute.items() if math.isfinite(v)}
    target = sorted(finite.values())[len(finite) // 2]
    want = min(k for k, v in finite.items() if v <= target)
    row, _ = search().fewest(target * (1 + 1e-9))
    assert row is not None and row.best is not None and row.k == want
    assert math.isclose(row.best.mu, min(v for k, v in finite.items() if k == want),
                        rel_tol=1e-6)
    w = 0.02
    row, _, _ = search().weighted(w)
    obj = min(v + w * k for k, v in finite.items())
    assert row is not None and row.best is not None
    assert math.isclose(row.best.mu + w * row.k, obj, rel_tol=1e-6)
    assert row.best.synthesis.certified
    assert n == 4


@pytest.mark.parametrize(("fibres", "per", "dist"), REAL[:2])
def test_node_bound_below_every_completion(fibres, per, dist):
    """The node bound (SDP at (F1 + free, F1)) and the dual transfer bounds never exceed
    the true value of any completion, for every node of the 4-ESA tree."""
    m, cached, _ = _real(fibres, per, dist)
    n = m.n_u
    s = build_search(m, ALPHA, rho=RHO, u_max=UMAX, p_min_eig=1e-7, damaged=(),
                      solver="auto", deadline=None, progress=None, evaluator=cached,
                      group=trivial_group(n))
    full = (1 << n) - 1
    checked = 0
    for U in (full, full & ~0b0100):  # the root and an "off" child
        for L in range(1, full + 1):
            if L & ~U or not s.stabilisable(U):
                continue
            wmin = L if dist == "actuator" else full
            ev = s.evaluate(U, wmin)
            for S in range(1, full + 1):
                if L & ~S or S & ~U:
                    continue
                true = cached(S, S if dist == "actuator" else full).mu
                assert ev.lower <= true * (1 + 1e-9)
                for k in (None, S.bit_count()):
                    b, _ = s.node_lower(L, U, k)
                    assert b <= true * (1 + 1e-9), (bin(L), bin(U), bin(S), k, b, true)
                checked += 1
    assert checked > 20


def _symmetric_D(m):
    """D with the paper's D'D = 1e-4 I, but input i weighted on ESA i's own two mass rows."""
    D = np.zeros_like(m.D)
    for i in range(m.n_u):
        D[2 * i, i] = D[2 * i + 1, i] = 0.01 / np.sqrt(2.0)
    return D


def test_symmetry_group_exact_on_symmetric_weights():
    """With input i weighted on ESA i's own output rows, the chain's mirror and the fibres'
    mirrors and swap are exact: the SDP value of a selection equals that of its image.  With
    the paper's D = [0.01 I; 0] they are rejected, and the values indeed differ."""
    for fibres, per, order in ((1, 4, 2), (2, 2, 8)):
        m = build_model(_cfg(fibres, per, "actuator"))
        m0 = dataclasses.replace(m, D=_symmetric_D(m))
        g = network_symmetry_group(m0)
        assert g.order == order and not g.rejected
        # u_max large enough for the input bound to stay inactive (one SDP per selection)
        ev = sdp_evaluator(m0, ALPHA, rho=RHO, u_max=1e5, duals=False)
        S = 0b0011 if fibres == 1 else 0b0110
        assert is_stabilisable(m0.A, m0.Bu[:, mask_to_gamma(S, 4)])
        base = ev(S, S).mu
        images = g.orbit(S) - {S}
        assert len(images) == (1 if fibres == 1 else 3)
        for T in images:
            assert ev(T, T).mu == pytest.approx(base, rel=1e-5)
        gp = network_symmetry_group(m)
        assert gp.order == 1 and gp.rejected
    m = build_model(_cfg(1, 4, "actuator"))
    ev = sdp_evaluator(m, ALPHA, rho=RHO, u_max=UMAX)
    assert abs(ev(0b0011, 0b0011).mu - ev(0b1100, 0b1100).mu) > 1e-4


def test_method_c_infeasible_target_and_damaged(monkeypatch):
    cfg = _cfg(1, 4, "actuator", "")
    m, cached, brute = _real(1, 4, "actuator")
    monkeypatch.setattr(bnb, "sdp_evaluator", lambda *a, **k: cached)
    best = min(v for v, _ in brute.values())
    bad = cfg.model_copy(update={"design": cfg.design.model_copy(
        update={"target_mu2": (0.9 * best) ** 2, "alpha": ALPHA})})
    with pytest.raises(InfeasibleDesign, match="target_mu2"):
        method_c(m, bad)
    dmg = cfg.model_copy(update={"periods": cfg.periods.model_copy(update={"damaged": [1, 2]})})
    res = method_c(m, dmg)
    assert not res.synthesis.inputs[:2].any()
    assert res.details["proven"] and res.gap == 0.0
    assert res.synthesis.certified and res.synthesis.mu ** 2 <= 0.4


@pytest.mark.parametrize("solver", ["CVXOPT", "CLARABEL"])
def test_the_cvxpy_fallbacks_of_a_node_sdp_give_its_value_and_a_usable_dual(solver):
    """The chain's last resorts (cvxpy with CVXOPT's robust KKT solver, or Clarabel) reach
    the direct solve's nu and return the decay multiplier the dual transfer needs."""
    from designer import bnb_oracle
    from designer.lmi import scaled_problem
    from designer.solvers.cvxopt_conic import solve_with_duals

    m = build_model(_cfg(1, 4, "actuator"))
    g = np.array([True, False, True, False])
    prob = scaled_problem(m, g, g, ALPHA, RHO, UMAX, 1e-7, with_input=False)
    direct, _, _, _ = solve_with_duals(prob)
    res, Z, nu_dual, dinf = bnb_oracle._cvxpy_dual_solve(prob, solver)
    assert res.solver == f"CVXPY-{solver}" and res.status == "optimal"
    assert res.nu == pytest.approx(direct.nu, rel=1e-5)
    assert Z is not None and dinf == 0.0 and nu_dual == res.nu
    assert np.linalg.eigvalsh(0.5 * (Z + Z.T)).min() > -1e-7 * np.abs(Z).max()
