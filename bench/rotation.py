"""Benchmark of the multi-period rotation designer (issue 5).

1. A network small enough to enumerate (a chain of 4 ESAs, T = 4, 1..3 ESAs a period): every
   selection's certified value by its own SDP, then every one of the |S|^T schedules checked
   directly (designer.rotation.schedule_feasible); the optimum against ours, side by side.
2. The paper's network with the built-in `rotation` config (8 ESAs, T = 4): time, SDPs,
   bounds and gap, against the 60 s target, and where the time went (the SDPs' own solve
   time against everything else: MILPs, bounds, the sampled-loop filter, the switching
   check).
3. The same network with ESAs 3 and 6 damaged: the redesign, and the intact rotation it is
   compared with (reusing the damaged search's SDPs), as `exo design rotation --damaged 3,6`
   does.

Run: .venv/bin/python bench/rotation.py [--workers N]   (N processes for the SDPs; default 1)
"""

from __future__ import annotations

import argparse
import itertools
import math
import os
import time

import numpy as np

from designer.config import Config, builtin_config_text, parse_config
from designer.lmi import synthesize
from designer.model import build_model, is_stabilisable
from designer.rotation import Candidate, _heat_of, design_rotation, schedule_feasible

TARGET_S = 60.0


def small_config():
    txt = (builtin_config_text("rotation").replace("esas_per_fibre = 8", "esas_per_fibre = 4")
           .replace("min_active = 2", "min_active = 1").replace("length_s = 40.0",
                                                                 "length_s = 60.0"))
    return parse_config(txt, "bench-small")


def exhaustive(cfg) -> tuple[float, list[list[int]], float, int]:
    model = build_model(cfg)
    t0 = time.perf_counter()
    n, d = model.n_u, cfg.design
    cands = []
    sizes = range(cfg.periods.min_active, (cfg.periods.max_active or n) + 1)
    for mask in range(1, 2**n):
        g = np.array([(mask >> i) & 1 for i in range(n)], dtype=bool)
        if int(g.sum()) not in sizes or not is_stabilisable(model.A, model.Bu[:, g]):
            continue
        syn = synthesize(model, g, d.alpha, rho=cfg.performance.rho,
                         u_max=cfg.performance.u_max_N, p_min_eig=d.p_min_eig)
        if not syn.certified:
            continue
        cost = syn.mu + d.actuator_weight * int(g.sum())
        cands.append(Candidate(mask, g, syn.mu, cost, _heat_of(model, syn, g, cfg), None))
    best, arg = math.inf, None
    count = 0
    for picks in itertools.product(range(len(cands)), repeat=cfg.periods.count):
        count += 1
        c = sum(cands[s].cost for s in picks)
        if c < best and schedule_feasible(cands, list(picks), cfg):
            best, arg = c, picks
    sel = [[int(i) + 1 for i in np.flatnonzero(cands[s].gamma)] for s in arg] if arg else []
    return best, sel, time.perf_counter() - t0, count


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--workers", type=int, default=1, help="processes for the SDPs")
    workers = ap.parse_args().workers
    print("== 1. exhaustive enumeration on a chain of 4 ESAs, T = 4 ==")
    cfg = small_config()
    ex_cost, ex_sel, ex_t, count = exhaustive(cfg)
    t0 = time.perf_counter()
    ours = design_rotation(build_model(cfg), cfg)
    our_t = time.perf_counter() - t0
    our_sel = [[int(i) + 1 for i in np.flatnonzero(s.inputs)] for s in ours.syntheses]
    print(f"{'':24}{'exhaustive':>14}{'ours':>14}")
    print(f"{'schedules examined':24}{count:>14}{len(ours.candidates):>14}  (ours: selections)")
    print(f"{'cost (sum mu + w|S|)':24}{ex_cost:>14.6f}{ours.lower:>14.6f}  (ours: proven optimum "
          "before the switching check)")
    print(f"{'written schedule cost':24}{'':>14}{ours.cost:>14.6f}  certificate: "
          f"{ours.switching.details.get('certificate')}")
    print(f"{'time (s)':24}{ex_t:>14.2f}{our_t:>14.2f}  ratio {ex_t / our_t:.1f}x")
    gap = (ours.lower - ex_cost) / ex_cost
    print(f"optimality gap of ours against the enumeration: {gap:+.2e} "
          f"(ex {ex_sel}, ours {our_sel})")

    print("\n== 2. the paper's network (8 ESAs, 32 states), built-in `rotation`, T = 4 ==")
    cfg = paper_config(workers)
    t0 = time.perf_counter()
    res = design_rotation(build_model(cfg), cfg, progress=lambda m: print("  " + m))
    wall = time.perf_counter() - t0
    sel = [[int(i) + 1 for i in np.flatnonzero(s.inputs)] for s in res.syntheses]
    print(f"schedule {sel}, mu per period {[round(s.mu, 4) for s in res.syntheses]}")
    print(f"cost {res.cost:.6f}, lower bound {res.lower:.6f}, gap {res.gap:.2e}, "
          f"proven {res.proven}, {res.sdps} SDPs, {len(res.candidates)} selections certified")
    print(f"switching: certificate {res.switching.details.get('certificate')}, "
          f"mu_sw {res.switching.mu_switched:.4g}, simulated max ||p||/rho "
          f"{res.switching.sim_max_p_over_rho:.4g}; hottest coil "
          f"{np.nanmax(res.temperatures_C):.1f} C (limit {cfg.periods.thermal.limit_C} C)")
    sdp_s = sum(ev.synthesis.record.wall_s for ev in res.evaluations
                if ev.synthesis is not None and ev.synthesis.record is not None)
    print(f"time {wall:.1f} s against the {TARGET_S:.0f} s target: {wall / TARGET_S:.2f} of it; "
          f"SDP solves {sdp_s:.1f} s (summed over {workers} worker(s)), the rest "
          f"{max(wall - sdp_s / workers, 0.0):.1f} s; load {os.getloadavg()[0]:.2f}")

    print("\n== 3. ESAs 3 and 6 damaged: redesign, and the intact rotation for the loss ==")
    raw = cfg.model_dump()
    raw["periods"]["damaged"] = [3, 6]
    dcfg = Config.model_validate(raw)
    t0 = time.perf_counter()
    dmg = design_rotation(build_model(dcfg), dcfg)
    t_dmg = time.perf_counter() - t0
    t0 = time.perf_counter()
    intact = design_rotation(build_model(cfg), cfg, known=dmg.evaluations)
    t_int = time.perf_counter() - t0
    dsel = [[int(i) + 1 for i in np.flatnonzero(s.inputs)] for s in dmg.syntheses]
    loss = 100.0 * (dmg.cost - intact.cost) / intact.cost
    print(f"redesign {dsel}: cost {dmg.cost:.6f} (proven {dmg.proven}), {dmg.sdps} SDPs, "
          f"{t_dmg:.1f} s; intact {intact.cost:.6f} with {intact.sdps} more SDPs, "
          f"{t_int:.1f} s; loss {loss:+.2f} %; load {os.getloadavg()[0]:.2f}")


def paper_config(workers: int) -> Config:
    txt = builtin_config_text("rotation")
    cfg = parse_config(txt, "rotation")
    raw = cfg.model_dump()
    raw["design"]["workers"] = workers
    return Config.model_validate(raw)


if __name__ == "__main__":
    main()
