"""The cyclic schedule of a rotation as a mixed-integer linear program over known selections.

Once each selection's cost and the heat it puts into every ESA are known (one certified SDP
each, :mod:`designer.rotation`), choosing which selection runs in each of the T periods is a
MILP: binaries z[j, s] (selection s in period j), one per period, with the cross-period
constraints of :class:`~designer.config.PeriodsConfig` written on the infinitely repeated
cycle and the periodic thermal orbit (:mod:`designer.thermal`) linear in the heats.
:func:`schedule_feasible` checks an assignment directly, the reference the MILP is tested
against.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import Bounds, LinearConstraint, milp

from designer.bnb_oracle import Evaluation
from designer.config import Config
from designer.thermal import periodic_rise_matrix, periodic_temperatures

__all__ = [
    "Candidate",
    "diagnose",
    "schedule_feasible",
    "schedule_milp",
    "unseen_threshold",
]

Array = NDArray[np.float64]
# relative optimality gap asked of HiGHS (its default, 1e-4, is too coarse for a proof)
MIP_REL_GAP = 1e-9


@dataclass
class Candidate:
    """One selection with its certified cost and the heat it puts into every ESA."""

    mask: int
    gamma: NDArray[np.bool_]
    mu: float
    cost: float
    heat_W: Array
    evaluation: Evaluation


def schedule_milp(
    cands: list[Candidate],
    cfg: Config,
    n_esa: int,
    *,
    drop: frozenset[str] = frozenset(),
    cuts: list[list[int]] | None = None,
    unseen_cost: float | None = None,
    unseen_uses: int | None = None,
    bound: bool = False,
) -> tuple[float, list[int]] | None:
    """The best cyclic assignment of candidates to periods, or None if none is feasible.

    ``drop`` names constraint groups to leave out (used to say which one makes a request
    impossible): ``forced``, ``consecutive``, ``rest``, ``thermal``.  ``cuts`` lists
    assignments (a candidate index per period) that are excluded (no-good cuts).
    ``unseen_cost``: the value of the best schedule that uses, in at least one period, a
    selection not in ``cands`` whose cost is at least ``unseen_cost`` -- a lower bound, since
    that selection is relaxed to one that violates no constraint and heats nothing;
    ``unseen_uses`` fixes how many periods use it (default: at least one).  ``bound``: the
    value returned is HiGHS's proven lower bound on the optimum (its dual bound) rather than
    the schedule's cost, for the uses that need a bound.
    """
    per = cfg.periods
    n0 = len(cands[0].gamma) if cands else n_esa
    must: list[tuple[int, float, float]] = []  # (column, fewest uses, most uses)
    free_of_forced = -1
    if unseen_cost is not None:
        virtual = Candidate(0, np.zeros(n0, dtype=bool), unseen_cost, unseen_cost,
                            np.zeros(n0), None)  # type: ignore[arg-type]
        cands = [*cands, virtual]
        free_of_forced = len(cands) - 1
        uses = 1.0 if unseen_uses is None else float(unseen_uses)
        must.append((free_of_forced, uses, np.inf if unseen_uses is None else uses))
    T, M = per.count, len(cands)
    if M == 0:
        return None
    nv = T * M

    def var(j: int, s: int) -> int:
        return j * M + s

    S = np.array([c.gamma for c in cands], dtype=float)  # M x n
    upper = np.ones(nv)
    for j in range(T):
        off = set(per.forced_off[j]) if j < len(per.forced_off) and "forced" not in drop else set()
        on = set(per.forced_on[j]) if j < len(per.forced_on) and "forced" not in drop else set()
        for s, c in enumerate(cands):
            chosen = {i + 1 for i in np.flatnonzero(c.gamma)}
            if (chosen & off or not on <= chosen) and s != free_of_forced:
                upper[var(j, s)] = 0.0
    rows: list[Array] = []
    lo: list[float] = []
    hi: list[float] = []

    def gamma_row(coeffs: dict[int, float], i: int) -> Array:
        r = np.zeros(nv)
        for q, a in coeffs.items():
            r[q * M:(q + 1) * M] += a * S[:, i]
        return r

    for j in range(T):
        r = np.zeros(nv)
        r[j * M:(j + 1) * M] = 1.0
        rows.append(r)
        lo.append(1.0)
        hi.append(1.0)
    m = per.max_consecutive_on
    if m is not None and "consecutive" not in drop:
        for i in range(n_esa):
            for j in range(T):
                coeffs: dict[int, float] = {}
                for t in range(m + 1):
                    q = (j + t) % T
                    coeffs[q] = coeffs.get(q, 0.0) + 1.0
                rows.append(gamma_row(coeffs, i))
                lo.append(-np.inf)
                hi.append(float(m))
    if per.min_rest > 0 and "rest" not in drop:
        for i in range(n_esa):
            for j in range(T):
                for t in range(2, per.min_rest + 1):
                    coeffs = {}
                    for q, a in ((j % T, 1.0), ((j + 1) % T, -1.0), ((j + t) % T, 1.0)):
                        coeffs[q] = coeffs.get(q, 0.0) + a
                    rows.append(gamma_row(coeffs, i))
                    lo.append(-np.inf)
                    hi.append(1.0)
    th = per.thermal
    if th is not None and "thermal" not in drop:
        G = periodic_rise_matrix(T, per.length_s, th)
        H = np.array([c.heat_W for c in cands])  # M x n
        for i in range(n_esa):
            for j in range(T):
                r = np.zeros(nv)
                for q in range(T):
                    r[q * M:(q + 1) * M] = G[j, q] * H[:, i]
                rows.append(r)
                lo.append(-np.inf)
                hi.append(th.limit_C - th.ambient_C)
    for col, fewest, most in must:
        r = np.zeros(nv)
        r[[var(j, col) for j in range(T)]] = 1.0
        rows.append(r)
        lo.append(fewest)
        hi.append(most)
    for cut in cuts or []:
        r = np.zeros(nv)
        for j, sel in enumerate(cut):
            r[var(j, sel)] = 1.0
        rows.append(r)
        lo.append(-np.inf)
        hi.append(T - 1.0)
    cost = np.tile([c.cost for c in cands], T)
    res = milp(
        cost,
        constraints=LinearConstraint(np.array(rows), np.array(lo), np.array(hi)),
        integrality=np.ones(nv),
        bounds=Bounds(np.zeros(nv), upper),
        # HiGHS stops by default at a relative gap of 1e-4, wider than the margins between
        # schedules here (6e-5 on the paper's network); a proof needs the optimum itself
        options={"mip_rel_gap": MIP_REL_GAP},
    )
    if res.status != 0 or res.x is None:
        return None
    z = np.round(res.x).reshape(T, M)
    value = float(res.fun)
    if bound:
        dual = getattr(res, "mip_dual_bound", None)
        value = min(value, float(dual)) if dual is not None and math.isfinite(dual) else value
    return value, [int(np.argmax(z[j])) for j in range(T)]


def unseen_threshold(
    cands: list[Candidate], cfg: Config, n_esa: int, upper: float,
    cuts: list[list[int]] | None = None,
) -> float:
    """The cost tau from which on no selection outside ``cands`` can improve on ``upper``.

    A schedule using such a selection of cost tau in m periods costs at least m tau + R_m,
    R_m the best of the other periods (the selection relaxed as in :func:`schedule_milp`);
    so every one is at least ``upper`` when tau >= (upper - R_m) / m for every m.  R_m is
    taken at HiGHS's dual bound, which can only raise the threshold (more selections
    generated, never fewer than needed).
    """
    taus = []
    for m in range(1, cfg.periods.count + 1):
        res = schedule_milp(cands, cfg, n_esa, cuts=cuts, unseen_cost=0.0, unseen_uses=m,
                            bound=True)
        if res is not None:
            taus.append((upper - res[0]) / m)
    return max(taus, default=-math.inf)


def schedule_feasible(cands: list[Candidate], picks: list[int], cfg: Config) -> bool:
    """Whether an assignment meets every schedule constraint, checked directly.

    The reference the MILP is tested and benchmarked against: it walks the infinitely
    repeated cycle instead of building inequalities.
    """
    per = cfg.periods
    T, n = per.count, len(cands[0].gamma)
    G = np.array([cands[s].gamma for s in picks], dtype=int)  # T x n
    for j in range(T):
        on = {i + 1 for i in np.flatnonzero(G[j])}
        if j < len(per.forced_off) and on & set(per.forced_off[j]):
            return False
        if j < len(per.forced_on) and not set(per.forced_on[j]) <= on:
            return False
    seq = np.vstack([G] * (2 * T + per.min_rest + (per.max_consecutive_on or 0) + 2))
    for i in range(n):
        col = seq[:, i]
        if per.max_consecutive_on is not None:
            m = per.max_consecutive_on
            for j in range(T):
                if col[j:j + m + 1].sum() > m:
                    return False
        for j in range(T):
            if col[j] == 1 and col[j + 1] == 0 and col[j + 1:j + per.min_rest + 1].any():
                return False
    if per.thermal is not None:
        heat = np.array([cands[s].heat_W for s in picks])
        temps = periodic_temperatures(heat, per.length_s, per.thermal)
        if (temps > per.thermal.limit_C + 1e-9).any():
            return False
    return True


def diagnose(cands: list[Candidate], cfg: Config, n: int) -> str:
    """Which constraint group makes every schedule of ``cands`` infeasible, in words."""
    groups = {
        "thermal": "the temperature limit (periods.thermal.limit_C)",
        "consecutive": "periods.max_consecutive_on",
        "rest": "periods.min_rest",
        "forced": "periods.forced_on / periods.forced_off",
    }
    for g, label in groups.items():
        if schedule_milp(cands, cfg, n, drop=frozenset({g})) is not None:
            return f"{label} cannot be met together with the other constraints"
    if schedule_milp(cands, cfg, n, drop=frozenset(groups)) is not None:
        return ("no single constraint is to blame: thermal, consecutive-on, rest and forced "
                "constraints together cannot be met")
    return (
        "no selection satisfies the per-period constraints (damaged ESAs, min_active, "
        "max_active)"
    )
