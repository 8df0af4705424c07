"""Scaling benchmark: one certified method-A solve at N = 4, 8, 16, 32 ESAs, three ways.

For each size the same SDP (full actuation, alpha fixed) is solved in the same run by
``generic``, the paper's LMIs written in cvxpy and solved by CVXOPT (the formulation
designer-notes.md timed at 93 s for 64 states), ``direct``, the project's default
(:func:`designer.lmi.solve_mu`: conic data built once, Newton steps from the LMIs' Kronecker
factors) and ``structured`` (:func:`designer.structured.solve_mu_structured`, which also uses
identical fibres and mirror symmetry).  Each solve runs in a fresh process, so its wall time,
CPU time and peak resident memory are its own; mu and the certificate come from the same
certify().  A growth exponent t ~ N^p is fitted to each method's measured CPU times (wall
time is printed too, but on a shared machine it measures the neighbours as well).  A solve
whose CPU time, predicted from the previous size with that exponent (4.6 before two points
exist), would exceed ``--cap`` seconds is skipped, and the output says so.

Two output models are measured, because they decide whether the reductions apply:

* ``paper``: the model as built (p = C x + D u with D = [0.01 I; 0], which pairs output i
  with ESA i: the pairing breaks the mirror symmetry, so the structured solver falls back to
  its one-block direct path);
* ``stacked``: p = [C x; D u], the same weights without that pairing (mirror-symmetric).

Usage: ``python bench/scaling.py [--sizes 4 8 16 32] [--cap 120] [--family paper stacked]``;
``--profile N`` instead prints the cost of building and compiling the generic cvxpy problem
and where the default (direct) solve spends its time at N ESAs.
"""

from __future__ import annotations

import argparse
import cProfile
import dataclasses
import io
import math
import multiprocessing as mp
import pstats
import resource
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from designer.config import default_config_text, parse_config
from designer.model import Model, build_model

ALPHA = 0.1
DEFAULT_EXPONENT = 4.6  # designer-notes.md, generic dense interior point
# generic: the paper's LMIs written in cvxpy, solved by CVXOPT (the formulation the notes timed);
# direct: the project's default (conic data built once, Kronecker-factor KKT solver)
SOLVERS = {"generic": "CVXPY-CVXOPT", "direct": "auto"}
METHODS = ("generic", "direct", "structured")
# A solve is stopped after this many times the cap in wall time: the cap is on CPU time, and
# on a shared machine wall time runs several times ahead of it.
TIMEOUT_FACTOR = 6


def network(n_esa: int, family: str) -> tuple[Model, float, float]:
    """The paper's chain with ``n_esa`` ESAs; rho and u_max of the paper's example."""
    text = default_config_text().replace("esas_per_fibre = 8", f"esas_per_fibre = {n_esa}")
    cfg = parse_config(text)
    model = build_model(cfg)
    if family == "stacked":
        n_p, n_u = model.C.shape[0], model.n_u
        w = cfg.performance.input_weight
        C = np.vstack([model.C, np.zeros((n_u, model.n_x))])
        D = np.vstack([np.zeros((n_p, n_u)), w * np.eye(n_u)])
        model = dataclasses.replace(model, C=C, D=D)
    return model, cfg.performance.rho, cfg.performance.u_max_N


def _child(conn: Any, n_esa: int, family: str, method: str) -> None:
    model, rho, u_max = network(n_esa, family)
    g = np.ones(model.n_u, dtype=bool)
    from designer.lmi import solve_mu
    from designer.structured import solve_mu_structured

    base = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    t0, c0 = time.perf_counter(), time.process_time()
    if method == "structured":
        syn = solve_mu_structured(model, g, g, ALPHA, rho=rho, u_max=u_max)
    else:
        syn = solve_mu(model, g, g, ALPHA, rho=rho, u_max=u_max, solver=SOLVERS[method])
    wall, cpu = time.perf_counter() - t0, time.process_time() - c0
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    conn.send({"wall": wall, "cpu": cpu, "rss_mb": peak / 1024, "base_mb": base / 1024,
               "mu": syn.mu, "certified": syn.certified, "stage": syn.record.stage,
               "iters": syn.record.iterations, "reason": syn.reason})
    conn.close()


def run_one(n_esa: int, family: str, method: str, timeout: float) -> dict[str, Any]:
    """One solve in a fresh spawned process, killed after ``timeout`` seconds."""
    ctx = mp.get_context("spawn")
    parent, child = ctx.Pipe(duplex=False)
    proc = ctx.Process(target=_child, args=(child, n_esa, family, method))
    proc.start()
    child.close()
    out: dict[str, Any] | None = None
    if parent.poll(timeout):
        out = parent.recv()
    proc.join(5.0)
    if proc.is_alive():
        proc.terminate()
        proc.join()
    return out if out is not None else {"killed": f"no answer within {timeout:.0f} s"}


def fit_exponent(sizes: list[int], times: list[float]) -> float:
    """Least-squares p in t = c N^p."""
    if len(sizes) < 2:
        return float("nan")
    return float(np.polyfit(np.log(sizes), np.log(times), 1)[0])


def bench(sizes: list[int], families: list[str], cap: float, methods: list[str]) -> int:
    """Run the benchmark table; return the number of uncertified results."""
    bad = 0
    for family in families:
        print(f"\n== outputs: {family}  (alpha = {ALPHA}, full actuation, 1 fibre) ==")
        print(f"{'N':>3} {'n_x':>4} {'method':<10} {'wall s':>8} {'cpu s':>8} {'peak MB':>8} "
              f"{'mu':>10} {'cert':>5}  path")
        mus: dict[tuple[int, str], float] = {}
        cpu: dict[tuple[int, str], float] = {}
        for method in methods:
            done_n: list[int] = []
            done_t: list[float] = []
            stopped = False
            for n in sizes:
                if stopped:
                    print(f"{n:>3} {4 * n:>4} {method:<10} skipped: a smaller size was stopped")
                    continue
                if done_n:
                    p = fit_exponent(done_n, done_t) if len(done_n) > 1 else DEFAULT_EXPONENT
                    predicted = done_t[-1] * (n / done_n[-1]) ** (p if math.isfinite(p) else
                                                                  DEFAULT_EXPONENT)
                    if predicted > cap:
                        print(f"{n:>3} {4 * n:>4} {method:<10} skipped: predicted {predicted:.0f} "
                              f"CPU s > cap {cap:.0f} s (N^{p:.2f} from the sizes above)")
                        continue
                r = run_one(n, family, method, timeout=TIMEOUT_FACTOR * cap)
                if "killed" in r:
                    print(f"{n:>3} {4 * n:>4} {method:<10} stopped: {r['killed']}")
                    stopped = True
                    continue
                done_n.append(n)
                done_t.append(r["cpu"])
                mus[(n, method)] = r["mu"]
                cpu[(n, method)] = r["cpu"]
                bad += not r["certified"]
                print(f"{n:>3} {4 * n:>4} {method:<10} {r['wall']:>8.2f} {r['cpu']:>8.2f} "
                      f"{r['rss_mb']:>8.0f} {r['mu']:>10.6f} {r['certified']!s:>5}  "
                      f"{r['stage']} ({r['iters']} it) {r['reason']}", flush=True)
            print(f"    {method}: fitted growth of CPU time ~ N^{fit_exponent(done_n, done_t):.2f}"
                  f" over N = {done_n}")
        for n in sizes:
            for other in ("direct", "structured"):
                if (n, "generic") in mus and (n, other) in mus:
                    a, b = mus[(n, "generic")], mus[(n, other)]
                    print(f"    N = {n}: |mu_{other} - mu_generic| / mu_generic = "
                          f"{abs(b - a) / a:.1e}, CPU time ratio generic / {other} = "
                          f"{cpu[(n, 'generic')] / cpu[(n, other)]:.1f}")
    return bad


def profile(n_esa: int) -> None:
    """The generic problem's build and cvxpy compile time; a CPU profile of the default solve."""
    import cvxpy as cp

    from designer.lmi import scaled_problem
    from designer.solvers import adapter, cvxpy_model

    model, rho, u_max = network(n_esa, "paper")
    g = np.ones(model.n_u, dtype=bool)
    prob = scaled_problem(model, g, g, ALPHA, rho, u_max, 1e-7, False)
    t0 = time.perf_counter()
    problem, *_ = cvxpy_model.build(prob)
    t1 = time.perf_counter()
    problem.get_problem_data(cp.CVXOPT)
    t2 = time.perf_counter()
    prof = cProfile.Profile(time.process_time)
    prof.enable()
    res = adapter("auto").solve(prob)
    prof.disable()
    print(f"N = {n_esa} ({model.n_x} states): build {t1 - t0:.3f} s, cvxpy compile "
          f"{t2 - t1:.3f} s, adapter solve {res.wall_s:.2f} s wall ({res.solver}, "
          f"{res.status}, {res.iterations} it); CPU profile of the adapter call:")
    s = io.StringIO()
    pstats.Stats(prof, stream=s).sort_stats("tottime").print_stats(10)
    print(s.getvalue())


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sizes", type=int, nargs="+", default=[4, 8, 16, 32])
    ap.add_argument("--family", nargs="+", default=["paper", "stacked"],
                    choices=["paper", "stacked"])
    ap.add_argument("--cap", type=float, default=120.0,
                    help="skip a solve predicted to take longer (s); default 120")
    ap.add_argument("--methods", nargs="+", default=list(METHODS), choices=METHODS)
    ap.add_argument("--profile", type=int, metavar="N",
                    help="profile the default solve and the generic build")
    args = ap.parse_args(argv)
    if args.profile:
        profile(args.profile)
        return 0
    bad = bench(args.sizes, args.family, args.cap, args.methods)
    return 1 if bad else 0


if __name__ == "__main__":
    raise SystemExit(main())
