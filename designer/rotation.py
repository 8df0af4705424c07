"""Multi-period actuator rotation: Gamma^1..Gamma^T and K^1..K^T chosen together.

The objective is the paper's sum_j (mu^j + w |Gamma^j|) for a cyclic schedule of T periods
of equal length, under per-period constraints (damaged and forced-off ESAs, forced-on ESAs,
minimum and maximum number active), cross-period ones (at most ``max_consecutive_on``
consecutive periods on, at least ``min_rest`` periods off after a run, both counted on the
infinitely repeated cycle) and the thermal limit of each ESA's coils (:mod:`designer.thermal`).

The cost of a period depends on its selection only, through one certified SDP, and so does the
heat each ESA receives: the Joule loss at the peak force the closed loop drives through ESA i
in the steady state of the operating scenario (d = a cos(omega t) on the disturbed channels),
the voltage the firmware applies for that force (offset compensated, clipped at the supply)
across the coil resistance.  The schedule is therefore a mixed-integer linear program over the
selections once their values are known, and the thermal orbit is linear in the heats.

Exactness: selections are generated in non-decreasing cost by a best-first branch and bound
with SDP node bounds (the same bounds as method C, :mod:`designer.bnb`).  When every selection
of cost below tau has been generated, any schedule that uses another one costs at least the
same MILP with one more, virtual, selection of cost tau that violates no constraint and heats
nothing, used in at least one period (a relaxation of every such schedule).  The MILP over the
generated selections (HiGHS through scipy) is thus the global optimum as soon as its value is
at most that bound; otherwise more selections are generated.  A time limit stops with the
incumbent, the lower bound min(MILP value, that bound) and the gap.
"""

from __future__ import annotations

import heapq
import math
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import Bounds, LinearConstraint, milp

from designer.bnb import (
    REL_TOL,
    Evaluation,
    SelectionSearch,
    _build_search,
    _Deadline,
    mask_to_gamma,
)
from designer.common_lyapunov import common_lyapunov_gains
from designer.config import Config
from designer.estimator import alpha_beta_gains
from designer.exceptions import InfeasibleDesign
from designer.lmi import Synthesis, disturbed_channels, synthesize
from designer.model import Model
from designer.sampled import augmented_loop, spectral_radius
from designer.switching import PeriodGains, SwitchingReport, check_switching, simulate_schedule
from designer.thermal import coil_power_W, periodic_rise_matrix, periodic_temperatures

__all__ = [
    "Candidate",
    "RotationResult",
    "design_rotation",
    "schedule_feasible",
    "schedule_milp",
]

Array = NDArray[np.float64]
Progress = Callable[[str], None]
DEFAULT_ALPHA = 0.1
# A sampled loop this close to the unit circle is refused (as verification would).
FIRMWARE_RADIUS_MAX = 1.0
# Schedules rejected by the switching check before the search gives up.
MAX_REJECTED_SCHEDULES = 12


@dataclass
class Candidate:
    """One selection with its certified cost and the heat it puts into every ESA."""

    mask: int
    gamma: NDArray[np.bool_]
    mu: float
    cost: float
    heat_W: Array
    evaluation: Evaluation


@dataclass
class RotationResult:
    """The optimal cyclic schedule and the evidence for it."""

    order: list[int]
    dwell_s: list[float]
    syntheses: list[Synthesis]
    candidates: list[Candidate]
    cost: float
    lower: float
    gap: float
    proven: bool
    sdps: int
    wall_s: float
    temperatures_C: Array
    heat_W: Array
    switching: SwitchingReport
    log: list[str] = field(default_factory=list)


def _bits(mask: int) -> int:
    return mask.bit_count()


class _IncreasingSelections:
    """Selections L <= S <= U, |S| in ``sizes``, generated in non-decreasing cost.

    Best-first on node lower bounds: the cheap dual-transfer bound of the search first, the
    SDP bound g(U, W_min) when that node reaches the top of the heap (lazy evaluation).
    """

    def __init__(self, search: SelectionSearch, sizes: range, weight: float) -> None:
        self.search = search
        self.weight = weight
        self.heap: list[tuple[float, int, int, int, int, int]] = []
        self.counter = 0
        for k in sizes:
            if _bits(search.allowed) >= k and search.stabilisable(search.allowed):
                self._push(weight * k, 0, search.allowed, k, 0)

    def _push(self, key: float, L: int, U: int, k: int, stage: int) -> None:
        # stage 0: no bound yet, 1: cheap bound, 3: SDP bound, 2: exact leaf value
        self.counter += 1
        heapq.heappush(self.heap, (key, self.counter, L, U, k, stage))

    def next_key(self) -> float:
        """A lower bound on the cost of every selection not yet generated."""
        return self.heap[0][0] if self.heap else math.inf

    def _sdp_bound(self, L: int, U: int) -> float:
        s = self.search
        wmin = L if s.disturbance == "actuator" else s.full
        if wmin == 0:
            return 0.0
        return s.evaluate(U, wmin).lower

    def __iter__(self) -> Iterator[tuple[float, int, Evaluation]]:
        s = self.search
        while self.heap:
            key, _, L, U, k, stage = heapq.heappop(self.heap)
            if stage == 2:
                S = L
                yield key, S, s.evaluate(S, s.W_of(S))
                continue
            if _bits(L) == k or _bits(U) == k:
                S = L if _bits(L) == k else U
                ev = s.evaluate(S, s.W_of(S))
                if ev.certified and math.isfinite(ev.mu):
                    self._push(ev.mu + self.weight * k, S, S, k, 2)
                continue
            if stage == 0:
                cheap, _ = s.node_lower(L, U, k)
                self._push(max(key, cheap + self.weight * k), L, U, k, 1)
                continue
            if stage == 1:
                bound = self._sdp_bound(L, U) + self.weight * k
                if bound > key * (1 + REL_TOL):
                    self._push(bound, L, U, k, 3)
                    continue
            free = U & ~L
            i = (free & -free).bit_length() - 1
            bit = 1 << i
            if _bits(L) + 1 <= k:
                self._push(key, L | bit, U, k, 0)
            Uo = U & ~bit
            if _bits(Uo) >= k and s.stabilisable(Uo):
                self._push(key, L, Uo, k, 0)


def _heat_of(
    model: Model, syn: Synthesis, gamma: NDArray[np.bool_], cfg: Config
) -> Array:
    """Heat per ESA (W) at the peak force it drives in the operating scenario's steady state.

    The scenario d = a cos(omega t) on the disturbed channels gives, through the closed loop,
    u_i(t) = |H_i| cos(omega t + phi_i) with H = -K (j omega I - A + B K)^-1 B_W a 1.  The heat
    is taken at the peak |H_i|: the most the coil dissipates at any phase of the steady state.
    """
    th = cfg.periods.thermal
    if th is None:
        return np.zeros(model.n_u)
    w = disturbed_channels(model, gamma)
    Acl = model.A - model.Bu @ syn.K
    omega = cfg.simulation.disturbance_omega_rad_s
    amp = cfg.simulation.disturbance_amplitude_N
    resp = np.linalg.solve(1j * omega * np.eye(model.n_x) - Acl, model.Bu[:, w] @ np.ones(w.sum()))
    peak = np.abs(syn.K @ resp) * amp
    return coil_power_W(np.where(gamma, peak, 0.0), cfg.actuator, th)


def _firmware_radius(model: Model, cfg: Config, cand: Candidate) -> float:
    """Spectral radius of the loop the firmware would run with this selection's gains.

    A selection whose sampled loop (ZOH at the control rate, the alpha-beta estimator) is not
    stable cannot be scheduled, whatever its continuous certificate says; verification would
    refuse the design later, so it is left out of the search here.
    """
    ev = cand.evaluation
    syn = ev.synthesis
    if syn is None:
        return math.inf
    gains = alpha_beta_gains(cfg.firmware.estimator_bandwidth_hz, cfg.firmware.control_rate_hz)
    canon = mask_to_gamma(ev.inputs, model.n_u)
    return spectral_radius(augmented_loop(model, syn.K, canon, gains))


def _image_perm(search: SelectionSearch, S: int) -> tuple[int, ...]:
    """A group element g with g(canonical orbit pair) = (S, W(S))."""
    key = search.group.canonical_pair(S, search.W_of(S))
    for g in search.group.elements:
        if (search.group.image(g, key[0]), search.group.image(g, key[1])) == (S, search.W_of(S)):
            return g
    raise AssertionError("selection not in the orbit of its own representative")


def _candidate(model: Model, cfg: Config, search: SelectionSearch, cost: float, S: int,
               ev: Evaluation) -> Candidate:
    n = model.n_u
    g = _image_perm(search, S)
    canon = mask_to_gamma(ev.inputs, n)
    heat_canon = _heat_of(model, ev.synthesis, canon, cfg)
    heat = np.zeros(n)
    for i in range(n):
        heat[g[i]] = heat_canon[i]
    return Candidate(S, mask_to_gamma(S, n), ev.mu, cost, heat, ev)


def schedule_milp(
    cands: list[Candidate],
    cfg: Config,
    n_esa: int,
    *,
    drop: frozenset[str] = frozenset(),
    cuts: list[list[int]] | None = None,
    unseen_cost: float | None = None,
) -> tuple[float, list[int]] | None:
    """The best cyclic assignment of candidates to periods, or None if none is feasible.

    ``drop`` names constraint groups to leave out (used to say which one makes a request
    impossible): ``forced``, ``consecutive``, ``rest``, ``thermal``.  ``cuts`` lists
    assignments (a candidate index per period) that are excluded (no-good cuts).
    ``unseen_cost``: the value of the best schedule that uses, in at least one period, a
    selection not in ``cands`` whose cost is at least ``unseen_cost`` -- a lower bound, since
    that selection is relaxed to one that violates no constraint and heats nothing.
    """
    per = cfg.periods
    if unseen_cost is not None:
        n0 = len(cands[0].gamma) if cands else n_esa
        virtual = Candidate(0, np.zeros(n0, dtype=bool), unseen_cost, unseen_cost,
                            np.zeros(n0), None)  # type: ignore[arg-type]
        cands = [*cands, virtual]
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
            if (chosen & off or not on <= chosen) and not (unseen_cost is not None
                                                           and s == M - 1):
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
    if unseen_cost is not None:
        r = np.zeros(nv)
        r[[var(j, M - 1) for j in range(T)]] = 1.0
        rows.append(r)
        lo.append(1.0)
        hi.append(np.inf)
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
    )
    if res.status != 0 or res.x is None:
        return None
    z = np.round(res.x).reshape(T, M)
    return float(res.fun), [int(np.argmax(z[j])) for j in range(T)]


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


def _diagnose(cands: list[Candidate], cfg: Config, n: int) -> str:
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


def _switching(
    model: Model, cfg: Config, syntheses: list[Synthesis], dwell: list[float]
) -> SwitchingReport:
    """Dwell-time certificate, then the simulation across every switch when it holds."""
    rho = cfg.performance.rho
    gains = [PeriodGains(s.inputs, s.disturbed, s.K, s.P, s.alpha, s.mu0, s.mu1)
             for s in syntheses]
    report = check_switching(gains, dwell, rho)
    if not report.stable:
        return report
    amp = cfg.simulation.disturbance_amplitude_N
    sim = simulate_schedule(model, gains, dwell, amplitude=amp,
                            omega=cfg.simulation.disturbance_omega_rad_s)
    n_w = max(int(s.disturbed.sum()) for s in syntheses)
    rho_sim = amp * math.sqrt(n_w)
    ratio = float(sim["p_norm"].max() / rho_sim) if rho_sim > 0 else 0.0
    report.sim_max_p_over_rho = ratio
    report.sim_max_force_jump_N = float(sim["max_force_jump_N"])
    report.sim_ok = ratio <= report.mu_switched * (1 + 1e-6)
    return report


def _unseen_bound(
    gen: _IncreasingSelections, cands: list[Candidate], cfg: Config, n: int
) -> float:
    """Lower bound on every schedule that uses a selection not generated yet."""
    key = gen.next_key()
    if not math.isfinite(key):
        return math.inf
    res = schedule_milp(cands, cfg, n, unseen_cost=key)
    return math.inf if res is None else res[0]


def _switching_ok(report: SwitchingReport, margin: float) -> bool:
    return (report.stable and report.sim_ok
            and report.mu_switched <= margin * max(report.mu_periods))


def _switching_failure(
    report: SwitchingReport, margin: float, dwell: list[float], alpha: float
) -> str:
    if not report.stable:
        lam = float(np.prod(report.jump_factor))
        need = math.log(lam) / (len(dwell) * alpha)
        return (f"{report.reason}; the Lyapunov jumps multiply to {lam:.3g} around the cycle, "
                f"so each period must last more than ln({lam:.3g})/(T alpha) = {need:.3g} s")
    if not report.sim_ok:
        return (f"the simulation across the switches exceeded the bound "
                f"({report.sim_max_p_over_rho:.4g} > {report.mu_switched:.4g})")
    return (f"the switched bound mu_sw = {report.mu_switched:.4g} exceeds "
            f"periods.switching_margin ({margin}) x the largest period mu "
            f"({max(report.mu_periods):.4g}) with dwell {dwell[0]:g} s")


def _verify(
    model: Model, cfg: Config, cands: list[Candidate], picks: list[int], alpha: float,
    log: list[str], progress: Progress | None,
) -> tuple[list[Synthesis], SwitchingReport, str] | str:
    """Gains for a schedule that pass the switching check, or why there are none.

    The periods' own certificates first (dwell-time condition and switched bound within the
    margin); if they fail, gains redesigned with one common Lyapunov matrix.
    """
    per, d = cfg.periods, cfg.design
    rho, u_max = cfg.performance.rho, cfg.performance.u_max_N
    dwell = [per.length_s] * per.count
    syntheses = []
    for s in picks:
        c = cands[s]
        syn = c.evaluation.synthesis
        if syn is None or c.evaluation.inputs != c.mask:
            syn = synthesize(model, c.gamma, alpha, rho=rho, u_max=u_max, p_min_eig=d.p_min_eig,
                             solver=d.solver)
        syntheses.append(syn)
    report = _switching(model, cfg, syntheses, dwell)
    if _switching_ok(report, per.switching_margin):
        report.details["certificate"] = "per-period"
        return syntheses, report, "per-period"
    individual = report
    log.append(f"schedule {[_esa_list(cands[s].mask) for s in picks]}: per-period "
               f"certificates fail across the switches "
               f"({_switching_failure(individual, per.switching_margin, dwell, alpha)}); "
               "trying a common Lyapunov matrix")
    if progress is not None:
        progress(log[-1])
    try:
        common = common_lyapunov_gains(
            model, [s.inputs for s in syntheses], [s.disturbed for s in syntheses], alpha,
            rho=rho, u_max=u_max, p_min_eig=d.p_min_eig,
        )
    except RuntimeError as exc:
        return f"{_switching_failure(individual, per.switching_margin, dwell, alpha)} ({exc})"
    if not all(c.certified for c in common):
        return (f"{_switching_failure(individual, per.switching_margin, dwell, alpha)}, and no "
                "common Lyapunov matrix certifies its gains")
    report = _switching(model, cfg, common, dwell)
    if not _switching_ok(report, per.switching_margin):
        return _switching_failure(report, per.switching_margin, dwell, alpha)
    return common, report, "common"


def _esa_list(mask: int) -> list[int]:
    return [i + 1 for i in range(mask.bit_length()) if (mask >> i) & 1]


def design_rotation(
    model: Model, cfg: Config, progress: Progress | None = None, time_limit: float | None = None
) -> RotationResult:
    """Choose the T selections and gains of a cyclic schedule, proven optimal.

    Raises
    ------
    InfeasibleDesign
        No schedule meets the constraints; the message names the constraint that fails.
    """
    t0 = time.perf_counter()
    per, d = cfg.periods, cfg.design
    alpha = d.alpha if d.alpha is not None else DEFAULT_ALPHA
    rho, u_max = cfg.performance.rho, cfg.performance.u_max_N
    deadline = None if time_limit is None else t0 + float(time_limit)
    search = _build_search(
        model, alpha, rho=rho, u_max=u_max, p_min_eig=d.p_min_eig,
        damaged=tuple(per.damaged), solver=d.solver, deadline=deadline, progress=None,
    )
    n, T = model.n_u, per.count
    kmax = per.max_active if per.max_active is not None else n
    gen = _IncreasingSelections(search, range(per.min_active, kmax + 1), d.actuator_weight)
    it = iter(gen)
    cands: list[Candidate] = []
    log: list[str] = []
    best: tuple[float, list[int]] | None = None
    exhausted = False
    batch = max(2 * T, 8)
    proven = False
    lower = 0.0
    while True:
        want = len(cands) + batch
        while len(cands) < want:
            if deadline is not None and time.perf_counter() >= deadline:
                break
            try:
                cost, S, ev = next(it)
            except StopIteration:
                exhausted = True
                break
            except _Deadline:
                break
            cand = _candidate(model, cfg, search, cost, S, ev)
            radius = _firmware_radius(model, cfg, cand)
            if radius >= FIRMWARE_RADIUS_MAX:
                log.append(f"selection {_esa_list(S)} left out: the firmware's sampled loop "
                           f"(estimator, {cfg.firmware.control_rate_hz} Hz) has spectral "
                           f"radius {radius:.6f}")
                if progress is not None:
                    progress(log[-1])
                continue
            cands.append(cand)
        if not cands and deadline is not None and time.perf_counter() >= deadline:
            raise InfeasibleDesign(
                f"the time limit ({time_limit} s) ran out after {search.sdps} SDPs, before "
                "the first selection was certified; give more time (--time-limit)"
            )
        if not cands:
            raise InfeasibleDesign(
                "no selection is stabilisable and certified within periods.min_active.."
                "max_active with the damaged ESAs removed; allow more ESAs"
            )
        best = schedule_milp(cands, cfg, n)
        unseen = _unseen_bound(gen, cands, cfg, n) if not exhausted else math.inf
        msg = (f"rotation: {len(cands)} selections, {search.sdps} SDPs, schedule "
               f"{'none' if best is None else f'{best[0]:.6g}'}, others >= {unseen:.6g}")
        log.append(msg)
        if progress is not None:
            progress(msg)
        if best is not None and best[0] <= unseen * (1 + REL_TOL):
            proven, lower = True, best[0]
            break
        if exhausted:
            if best is None:
                raise InfeasibleDesign(
                    f"no cyclic schedule of {T} periods exists: {_diagnose(cands, cfg, n)}; "
                    "relax that constraint, lengthen or add periods, or repair ESAs"
                )
            proven, lower = True, best[0]
            break
        if deadline is not None and time.perf_counter() >= deadline:
            lower = min(best[0], unseen) if best is not None else unseen
            if best is None:
                raise InfeasibleDesign(
                    f"the time limit ({time_limit} s) ran out before a feasible schedule was "
                    f"found ({len(cands)} selections tried); give more time"
                )
            break
        batch *= 2
    assert best is not None
    dwell = [per.length_s] * T
    unseen = _unseen_bound(gen, cands, cfg, n) if not exhausted else math.inf
    cuts: list[list[int]] = []
    failures: list[str] = []
    verified = None
    while verified is None:
        cost, picks = best
        verified = _verify(model, cfg, cands, picks, alpha, log, progress)
        if isinstance(verified, str):
            failures.append(verified)
            verified = None
            # with equal dwell times the check sees the cycle, not where it starts: every
            # rotation of a failing schedule fails too
            cuts.extend(picks[r:] + picks[:r] for r in range(T))
            if len(failures) >= MAX_REJECTED_SCHEDULES:
                break
            best = schedule_milp(cands, cfg, n, cuts=cuts)
            if best is None:
                break
    if verified is None:
        raise InfeasibleDesign(
            f"{len(failures)} best schedule(s) fail their switching check and none is written; "
            f"the best one: {failures[0]}; lengthen periods.length_s, raise "
            "periods.switching_margin, or lower design.alpha"
        )
    syntheses, report, certificate = verified
    cost = sum(sy.mu + d.actuator_weight * int(sy.inputs.sum()) for sy in syntheses)
    if cuts:
        # schedules using selections not generated yet were not searched after the cuts
        lower = min(lower, best[0] if best is not None else lower, unseen)
        proven = proven and best is not None and best[0] <= unseen
    heat = np.array([cands[s].heat_W for s in picks])
    temps = (periodic_temperatures(heat, per.length_s, per.thermal) if per.thermal is not None
             else np.full_like(heat, np.nan))
    report.details["certificate"] = certificate
    gap = (cost - lower) / max(abs(cost), 1e-300)
    return RotationResult(
        order=list(range(T)), dwell_s=dwell, syntheses=syntheses, candidates=cands, cost=cost,
        lower=lower, gap=max(gap, 0.0), proven=proven, sdps=search.sdps,
        wall_s=time.perf_counter() - t0, temperatures_C=temps, heat_W=heat, switching=report,
        log=log,
    )
