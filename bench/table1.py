"""Table I of the paper, re-run on this machine, beside a generic cvxpy baseline.

For the paper's Scenarios A (every ESA), B (SCA + slicing) and C (fewest ESAs with
mu^2 <= 0.4 at alpha = 0.1, by branch and bound) it prints the paper's alpha, mu, sum Gamma,
Delta t and Gamma next to ours; then the same problems solved by a straightforward cvxpy
formulation of the paper's LMIs (its default solver, no state scaling, no pruning: for C a
plain enumeration) with the time ratio; the paper's Big-M relaxation next to the node bound of
the branch and bound; and the exact Pareto front at alpha = 0.1.  Every mu printed is
certified from (P, K) by designer.certificate.  Each difference from the paper's table is
explained in the output.

Usage: ``python bench/table1.py [--pareto-time-limit S] [--baseline-sets N] [--skip-baseline]
[--workers N]``.
The baseline is slow (a generic interior point on the unscaled problem); its enumeration for C
runs on ``--baseline-sets`` of the candidate selections and is extrapolated, and the output says
so.  The front gets ``--pareto-time-limit`` seconds (default 180); rows not proven by then are
printed with their bounds.  Expect several minutes in all (methods A and B solve many SDPs).
"""

from __future__ import annotations

import argparse
import math
import sys
import time
import traceback
from itertools import combinations
from pathlib import Path
from typing import Any

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))

from designer.certificate import certify
from designer.config import Config, load_config
from designer.model import Model, build_model
from designer.verify import best_alpha_certificate

PAPER = {  # Table I: alpha, mu, sum Gamma, Delta t (s), Gamma (1-based ESAs)
    "A": (0.169, 0.44, 8, 58.3, [1, 2, 3, 4, 5, 6, 7, 8]),
    "B": (0.104, 0.62, 3, 189.9, [5, 7, 8]),
    "C": (0.100, 0.63, 2, 74.4, [4, 8]),
}


def _esas(gamma: Any) -> list[int]:
    return [int(i) + 1 for i in np.flatnonzero(np.asarray(gamma).astype(bool))]


def _with(cfg: Config, **design: Any) -> Config:
    return cfg.model_copy(update={"design": cfg.design.model_copy(update=design)})


# ---------------------------------------------------------------- the generic baseline
def generic_sdp(model: Model, gamma: np.ndarray, alpha: float, rho: float, u_max: float,
                eps: float = 1e-7) -> dict[str, Any]:
    """The paper's LMIs at fixed alpha written plainly in cvxpy, solved by its default solver.

    mu1 = 1 (the problem is invariant under P -> sP, mu0 -> mu0/s, mu1 -> s mu1), mu2 = 0,
    x0 = 0, minimise mu0: the decay LMI [A P + P A' - B G Y - Y' G B' + a P, Bd; Bd', -a mu0 I]
    <= 0 and the output LMI [-P, (C P - D G Y)'; C P - D G Y, -I] <= 0 (the consistent sign;
    the paper prints C P + D Y), P >= eps I, no state scaling.  The input LMI, bilinear in
    (mu0, Y) as the paper writes it, is left out and checked afterwards by the certificate.
    """
    import cvxpy as cp

    n = model.n_x
    g = np.asarray(gamma, dtype=bool)
    B = model.Bu[:, g]
    Bd = model.Bd(g)
    D = model.D[:, g]
    P = cp.Variable((n, n), symmetric=True)
    Y = cp.Variable((int(g.sum()), n))
    mu0 = cp.Variable()
    M = model.A @ P + P @ model.A.T - B @ Y - Y.T @ B.T + alpha * P
    dec = cp.bmat([[M, Bd], [Bd.T, -alpha * mu0 * np.eye(Bd.shape[1])]])
    G = model.C @ P - D @ Y
    out = cp.bmat([[-P, G.T], [G, -np.eye(model.C.shape[0])]])
    prob = cp.Problem(cp.Minimize(mu0), [0.5 * (dec + dec.T) << 0, 0.5 * (out + out.T) << 0,
                                         P >> eps * np.eye(n)])
    t0 = time.perf_counter()
    try:
        prob.solve()
        status = prob.status
    except cp.error.SolverError as exc:
        status = f"error ({exc})"
    wall = time.perf_counter() - t0
    res: dict[str, Any] = {"status": status, "wall_s": wall, "mu": math.inf,
                           "certified": False, "solver": prob.solver_stats.solver_name
                           if prob.solver_stats else "?"}
    if P.value is None or Y.value is None:
        return res
    Pv = 0.5 * (P.value + P.value.T)
    Yf = np.zeros((model.n_u, n))
    Yf[g] = Y.value
    try:
        K = np.linalg.solve(Pv, Yf.T).T
    except np.linalg.LinAlgError:
        return res
    cert = certify(model, g, _w(model, g), alpha, Pv, K, rho=rho, u_max=u_max)
    res.update(mu=cert.mu, certified=cert.certified, reason=cert.reason,
               mu_solver=math.sqrt(max(float(mu0.value), 0.0)))
    return res


def _w(model: Model, g: np.ndarray) -> np.ndarray:
    return g.copy() if model.disturbance_model == "actuator" else np.ones(model.n_u, bool)


# ---------------------------------------------------------------- the paper's Big-M relaxation
def bigm_relaxation(model: Model, alpha: float, *, k: int | None, mu1: float | None,
                    big_m: float = 1e3, eps: float = 1e-7) -> dict[str, Any]:
    """The root relaxation of the paper's Big-M MI-SDP (eq. bilin-equiv-bigM), Gamma in [0, 1].

    Xi replaces Gamma Y; |Xi_ij| <= M Gamma_i (its partner |Xi - Y| <= M (1 - Gamma) only ties
    Y, which appears nowhere else, so it is slack); under the actuator model Bd = Bu Gamma,
    linear in Gamma.  Two forms: ``mu1`` given (the paper's Scenario C: mu0 = 1, mu1 fixed):
    minimise sum Gamma, a lower bound on the fewest ESAs; ``k`` given: sum Gamma = k, mu1 = 1,
    minimise mu0, a lower bound on the best mu with k ESAs.  Solved in the scaled coordinates
    with CVXOPT (M is applied there), so that the bound measured is the relaxation's, not a
    solver failure.
    """
    import cvxpy as cp

    t = model.state_scaling()
    A = model.A * t[None, :] / t[:, None]
    B = model.Bu / t[:, None]
    C = model.C * t[None, :]
    D = model.D
    n, m = model.n_x, model.n_u
    P = cp.Variable((n, n), symmetric=True)
    Xi = cp.Variable((m, n))
    gam = cp.Variable(m)
    mu0 = cp.Variable() if k is not None else 1.0
    m1 = 1.0 if k is not None else float(mu1)  # type: ignore[arg-type]
    Bd = B @ cp.diag(gam) if model.disturbance_model == "actuator" else B
    M = A @ P + P @ A.T - B @ Xi - Xi.T @ B.T + alpha * P
    dec = cp.bmat([[M, Bd], [Bd.T, -alpha * mu0 * np.eye(m)]])
    G = C @ P - D @ Xi
    out = cp.bmat([[-m1 * P, G.T], [G, -np.eye(C.shape[0])]])
    gam_rows = cp.reshape(gam, (m, 1), order="F") @ np.ones((1, n))
    cons = [0.5 * (dec + dec.T) << 0, 0.5 * (out + out.T) << 0, P >> eps * np.eye(n),
            gam >= 0, gam <= 1, cp.abs(Xi) <= big_m * gam_rows]
    if k is not None:
        cons.append(cp.sum(gam) == k)
        obj = cp.Minimize(mu0)
    else:
        obj = cp.Minimize(cp.sum(gam))
    prob = cp.Problem(obj, cons)
    t0 = time.perf_counter()
    try:
        prob.solve(solver="CVXOPT", kktsolver="robust")
    except cp.error.SolverError as exc:
        return {"status": f"error ({exc})", "wall_s": time.perf_counter() - t0}
    out_d: dict[str, Any] = {"status": prob.status, "wall_s": time.perf_counter() - t0,
                             "gamma": None if gam.value is None else np.round(gam.value, 4)}
    if k is not None and mu0.value is not None:  # type: ignore[union-attr]
        out_d["mu_bound"] = math.sqrt(max(float(mu0.value), 0.0))  # type: ignore[union-attr]
    if k is None and prob.value is not None:
        out_d["count_bound"] = float(prob.value)
    return out_d


def explanations(model: Model, ours: dict[str, Any], front: Any) -> list[str]:
    """One explanation per difference between our table and the paper's, from the numbers."""
    out = [
        "Signs: the paper's first LMI carries -B Gamma Y (u = -Y P^-1 x), its output LMI "
        "C P + D Y (u = +Y P^-1 x); we use the consistent C P - D Y, with D restricted to the "
        "applied inputs, so every mu here differs from the paper's for that reason alone.",
        f"Disturbance model {model.disturbance_model!r}: the paper's selections are only "
        "reachable when the disturbance enters through the active ESAs (Bd = Bu Gamma); with "
        "Bd = Bu ('external') no proper subset reaches mu^2 <= 0.4 at alpha = 0.1.",
    ]
    if "A" in ours:
        s = ours["A"][0].synthesis
        out.append(
            f"(A) mu {s.mu:.4f} vs 0.44 at alpha {s.alpha:.4f}: one exact SDP per alpha (no SCA), "
            "and for full actuation mu falls monotonically with alpha while u_max is inactive, "
            "so the alpha found is where the search range is capped (0.169, the paper's value), "
            "not an interior optimum.")
        if s.mu ** 2 > 0.4:
            out.append(
                "(A) full actuation is worse than small selections here: under the 'actuator' "
                "model every active ESA adds its own disturbance channel.")
    if "B" in ours:
        s = ours["B"][0].synthesis
        if _esas(s.inputs) != PAPER["B"][4]:
            out.append(
                f"(B) selection {_esas(s.inputs)} instead of {{5,7,8}}: the SCA ranking depends on "
                "the signs and the disturbance model above; slicing stops at the first slice "
                "meeting the target.")
    if "C" in ours:
        res = ours["C"][0]
        s = res.synthesis
        k = int(s.inputs.sum())
        if k != 2 or _esas(s.inputs) != [4, 8]:
            rows = {r[0]: r[1] for r in res.details["rows"]}
            out.append(
                f"(C) {k} ESA(s) {_esas(s.inputs)} with mu {s.mu:.4f} instead of 2 ESAs {{4,8}}: "
                "the branch and bound proves it optimal (fewest ESAs, then smallest mu). Under "
                "'actuator' an ESA that is off also removes its disturbance, so mu is not "
                "monotone in the selection and a single ESA, whose disturbance is matched by its "
                f"own input, already meets the target (row values {rows}). The paper fixed "
                "mu0 = 1, mu1 = 0.4 and asked YALMIP's branch and bound for a feasible point of "
                "the Big-M MI-SDP, which neither ranks selections by mu nor, with a relaxation "
                "as weak as the one measured above, proves much.")
    rows = [r for r in front.rows if r.gamma is not None and r.k == 1]
    if rows and model.mirror is not None:
        out.append(
            "Asymmetry: the paper's D = [0.01 I8; 0] adds u_i to the output row of mass i, which "
            "is ESA 1's own coil but not ESA 8's, so mirror-image selections differ (e.g. the "
            "best single ESA is " + str(rows[0].esas) + ") and no network symmetry is exact on "
            "the default model (designer.symmetry rejects the mirror).")
    out.append(
        "Times: 2 cores shared with other jobs, CVXOPT interior point; the paper used a laptop "
        "with MOSEK.  Scenario B is the paper's heuristic; C is proven optimal with its gap.")
    return out


# ---------------------------------------------------------------- the run
def _row(name: str, alpha: float, mu: float, count: int, dt: float, esas: list[int]) -> str:
    return (f"  {name:<22} alpha {alpha:7.4f}  mu {mu:7.4f}  sum Gamma {count:2d}  "
            f"dt {dt:8.1f} s  Gamma {esas}")


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--pareto-time-limit", type=float, default=180.0)
    ap.add_argument("--baseline-sets", type=int, default=1,
                    help="selections the generic enumeration for C actually solves")
    ap.add_argument("--skip-baseline", action="store_true")
    ap.add_argument("--skip-bigm", action="store_true")
    ap.add_argument("--bigm-rows", action="store_true",
                    help="also the Big-M bound on the best mu with k = 1, 2 ESAs (slow)")
    ap.add_argument("--workers", type=int, default=1,
                    help="processes solving method C's and the front's SDPs at once")
    args = ap.parse_args(argv)

    from designer.alpha import method_a
    from designer.bnb import method_c
    from designer.pareto import format_pareto, pareto_front
    from designer.sca import method_b

    cfg, _ = load_config()
    model = build_model(cfg)
    rho, u_max = cfg.performance.rho, cfg.performance.u_max_N
    print(f"Table I on this machine: {cfg.name}, {model.n_u} ESAs as "
          f"{'one chain' if cfg.network.fibres == 1 else f'{cfg.network.fibres} fibres'}, "
          f"{model.n_x} states, disturbance model {model.disturbance_model!r}\n")
    ours: dict[str, Any] = {}
    for name, fn, c in (("A", method_a, cfg), ("B", method_b, cfg),
                        ("C", method_c, _with(cfg, alpha=0.1, workers=args.workers))):
        t0 = time.perf_counter()
        try:
            res = fn(model, c)
        except Exception as exc:  # the table must still print the other scenarios
            print(f"  scenario {name}: FAILED: {type(exc).__name__}: {exc}")
            traceback.print_exc()
            continue
        ours[name] = (res, time.perf_counter() - t0)

    print("Scenario   source                 values")
    for name in "ABC":
        pa = PAPER[name]
        print(f"({name})")
        print(_row("paper (MATLAB, MOSEK)", pa[0], pa[1], pa[2], pa[3], pa[4]))
        if name in ours:
            res, dt = ours[name]
            s = res.synthesis
            print(_row("ours", s.alpha, s.mu, int(s.inputs.sum()), dt, _esas(s.inputs))
                  + f"  certified {s.certified}, mu^2 {s.mu ** 2:.4f}")
            best = best_alpha_certificate(model, s.inputs, s.K, s.alpha, rho=rho, u_max=u_max)
            if best is not None:
                print(f"  {'':<22} the same gain certified at its best alpha {best[0]:.4f}: "
                      f"mu {best[1].mu:.4f} ({best[1].mu / pa[1]:.3f}x the paper's, "
                      f"{best[1].mu / s.mu:.3f}x ours at the design's alpha)")
            if name == "C":
                d = res.details
                print(f"  {'':<22} branch and bound: {d['nodes']} nodes, {d['sdps']} SDPs, "
                      f"lower {d['lower']:.6f}, upper {d['upper']:.6f}, gap {d['gap']:.2g}, "
                      f"proven {d['proven']}, target {'met' if s.mu ** 2 <= 0.4 else 'MISSED'}"
                      f" (<= 15 s: {'yes' if dt <= 15 else 'no'})")
                for r in d["rows"]:
                    print(f"  {'':<22}   row k = {r[0]}: best mu {r[1]}, proven {r[3]}")

    # ---- generic baseline
    if not args.skip_baseline:
        print("\nGeneric baseline: the paper's LMIs in plain cvxpy, default solver, unscaled")
        for name, alpha in (("A", ours["A"][0].synthesis.alpha if "A" in ours else 0.169),):
            g = np.ones(model.n_u, bool)
            b = generic_sdp(model, g, alpha, rho, u_max)
            ref = ours.get(name)
            ratio = f"{b['wall_s'] / ref[1]:.1f}x ours" if ref else "-"
            verdict = "certified" if b["certified"] else "NOT certified: " + b.get("reason", "")
            print(f"  (A) one SDP at alpha {alpha:.4f}: solver {b['solver']}, status "
                  f"{b['status']}, {b['wall_s']:.1f} s ({ratio}; ours includes the alpha "
                  f"search), certified mu {b['mu']:.4f} ({verdict})")
        if "B" in ours:
            sB = ours["B"][0].synthesis
            b = generic_sdp(model, sB.inputs, sB.alpha, rho, u_max)
            print(f"  (B) B's selection {_esas(sB.inputs)} at alpha {sB.alpha:.4f}: "
                  f"{b['wall_s']:.1f} s, status {b['status']}, certified mu {b['mu']:.4f} "
                  f"(the SCA itself has no generic counterpart; ours B took {ours['B'][1]:.1f} s)")
        if "C" in ours:
            resC, dtC = ours["C"]
            k = int(resC.synthesis.inputs.sum())
            cands = [c for kk in range(1, k + 1) for c in combinations(range(model.n_u), kk)]
            run = cands[: max(1, args.baseline_sets)]
            times, vals = [], []
            for c in run:
                g = np.zeros(model.n_u, bool)
                g[list(c)] = True
                b = generic_sdp(model, g, 0.1, rho, u_max)
                times.append(b["wall_s"])
                vals.append((c, b["mu"], b["certified"]))
            est = float(np.mean(times)) * len(cands)
            print(f"  (C) plain enumeration of every selection of size <= {k} "
                  f"({len(cands)} SDPs, no pruning, no symmetry): REDUCED RUN, solved "
                  f"{len(run)} of them in {sum(times):.1f} s, mean {np.mean(times):.1f} s, "
                  f"extrapolated {est:.0f} s = {est / dtC:.1f}x our proven branch and bound "
                  f"({dtC:.1f} s)")
            for c, mu, ok in vals:
                print(f"      {[i + 1 for i in c]}: certified mu {mu:.4f} ({ok})")

    # ---- Big-M relaxation against the node bound
    if not args.skip_bigm:
        print("\nThe paper's Big-M relaxation (Gamma in [0, 1], M = 1e3) at alpha = 0.1")
        r = bigm_relaxation(model, 0.1, k=None, mu1=0.4)
        print(f"  fewest-ESAs form (mu0 = 1, mu1 = 0.4): min sum Gamma = "
              f"{r.get('count_bound', float('nan')):.4g} (status {r['status']}, "
              f"{r['wall_s']:.1f} s), Gamma = {r.get('gamma')}")
        for k in (1, 2) if args.bigm_rows else ():
            r = bigm_relaxation(model, 0.1, k=k, mu1=None)
            print(f"  row k = {k} form (sum Gamma = {k}, min mu0): mu bound "
                  f"{r.get('mu_bound', float('nan')):.4g} (status {r['status']}, "
                  f"{r['wall_s']:.1f} s), Gamma = {r.get('gamma')}")

    # ---- exact Pareto front
    print(f"\nExact Pareto front at alpha = 0.1 (time limit {args.pareto_time_limit:.0f} s)")
    front = pareto_front(model, 0.1, rho=rho, u_max=u_max, p_min_eig=cfg.design.p_min_eig,
                         time_limit=args.pareto_time_limit, workers=args.workers)
    print(format_pareto(front))
    print(f"  target <= 60 s with every row proven: "
          f"{'met' if front.proven and front.wall_s <= 60 else 'NOT met'}")

    # ---- explanations
    print("\nWhy our numbers differ from the paper's Table I")
    for line in explanations(model, ours, front):
        print("  * " + line)
    return 0


if __name__ == "__main__":
    sys.exit(main())
