"""Solver choice by measurement: the inner SDP on the paper's example with every adapter.

Run ``python bench/solvers.py`` (from the repository root).  For each adapter it solves the
exact SDP of :func:`designer.lmi.solve_mu` on the paper's default network (32 states,
8 ESAs) for a few (selection, alpha) cases, certifies every point from P and K, and prints
wall time, iterations, status and the certified mu side by side, with each time's ratio to
the fastest certified solver.  The adapter ``auto`` resolves to is printed last; it is set in
``designer/solvers/__init__.py`` from this measurement.  Times depend on the machine's load
(the cores are shared), so the ratios matter more than the absolute numbers.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from designer.config import load_config
from designer.lmi import synthesize
from designer.model import build_model
from designer.solvers import ADAPTERS, AUTO

CASES = (
    ("full, alpha 0.169", [1] * 8, 0.169),
    ("{4,8}, alpha 0.1", [0, 0, 0, 1, 0, 0, 0, 1], 0.1),
)


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--solvers", nargs="*", default=list(ADAPTERS),
                        help="adapters to measure (default: all)")
    parser.add_argument("--repeat", type=int, default=1, help="solves per case (best is kept)")
    args = parser.parse_args(argv)
    cfg, _ = load_config()
    model = build_model(cfg)
    rho, u_max = cfg.performance.rho, cfg.performance.u_max_N
    print(f"paper default: n_x = {model.n_x}, n_u = {model.n_u}; rho = {rho}, u_max = {u_max}")
    load = os.getloadavg()
    print(f"load average at start: {load[0]:.2f} on {os.cpu_count()} cores "
          "(times scale with it; compare ratios)")
    rows = []
    # "<solver>+u_max": the u_max LMI kept from the start, to measure what dropping it saves
    names = [*args.solvers, f"{AUTO}+u_max"]
    for label, gamma, alpha in CASES:
        for name in names:
            solver, _, keep = name.partition("+")
            best = None
            for _ in range(args.repeat):
                t0 = time.perf_counter()
                s = synthesize(model, np.array(gamma), alpha, rho=rho, u_max=u_max, solver=solver,
                               input_lmi="always" if keep else "auto")
                wall = time.perf_counter() - t0
                if best is None or wall < best[0]:
                    best = (wall, s)
            assert best is not None
            rows.append((label, name, *best))
    print(f"\n{'case':<20} {'solver':<14} {'wall s':>8} {'ratio':>6} {'iters':>6} "
          f"{'status':<19} {'certified mu':>13} {'solver mu':>11}")
    for label, _, _ in CASES:
        case_rows = [r for r in rows if r[0] == label]
        good = [r[2] for r in case_rows if r[3].certified]
        fastest = min(good) if good else float("nan")
        for _, name, wall, s in case_rows:
            mu = f"{s.mu:.7f}" if s.certified else "not certified"
            print(f"{label:<20} {name:<14} {wall:8.2f} {wall / fastest:6.2f} "
                  f"{s.record.iterations:6d} {s.record.status:<19} {mu:>13} {s.mu_solver:11.7f}")
    print(f"load average at end: {os.getloadavg()[0]:.2f}")
    print(f"\nchoice: auto = {AUTO} ({ADAPTERS[AUTO].__name__}); every point above was "
          "certified from (P, K) in x coordinates, whatever the solver's status")
    return 0


if __name__ == "__main__":
    sys.exit(main())
