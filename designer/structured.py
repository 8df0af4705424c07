"""The exact inner SDP solved through the network's structure, certified like the generic one.

Same problem, same answer as :func:`designer.lmi.solve_mu`, cheaper where the data allow it.
Why it is faster: an interior-point method spends its time forming the Schur complement of
the m = n(n+1)/2 + s n variables, ~ m^2 k^2 per iteration (measured: 70-85 % of CVXOPT's
time), so halving the state dimension divides the work by ~32.  The reductions
(:mod:`designer.structured_symmetry`, each with its proof there):

* groups of states that share nothing (parallel fibres whose outputs do not mix) are solved
  as separate SDPs, and identical groups once (F identical fibres -> one fibre);
* a mirror-symmetric group with a mirror-symmetric selection splits into a symmetric and an
  antisymmetric half-size SDP.

Every reduction is checked on the numbers and refused when a condition fails; the problem
is then solved as one block (``record.stage`` says which path ran).  Exact savings that apply
everywhere, reductions or not:

* the SDP is built directly as sparse conic data (:mod:`designer.structured_conic`), and
  CVXOPT's Newton systems are solved by :mod:`designer.structured_kkt`, which forms the
  Schur complement from that sparse data instead of CVXOPT's dense rank-k^2 update;
* the input LMI and P >= eps I are first dropped and only added back when the point
  violates them (the relaxed optimum is an upper bound on nu, so a point that satisfies
  them is optimal for the full problem);
* the certificate is also tried with the best Lyapunov matrix for the solver's gain
  (:func:`designer.certificate.certify_best`), which removes the slack the solver's
  tolerance leaves in P; the smaller certified mu is kept.

The answer is certified whatever the solver said.  When no reduction applies and
``fallback="generic"``, the problem goes to :func:`designer.lmi.solve_mu` unchanged.
"""

from __future__ import annotations

import time
from dataclasses import replace

import numpy as np
from numpy.typing import NDArray

from designer.certificate import Certificate, certify_best
from designer.exceptions import DesignDimension
from designer.lmi import (
    INPUT_MARGIN,
    SolveRecord,
    Synthesis,
    check_scalars,
    scaled_matrices,
    solve_mu,
    unscale,
)
from designer.model import Model, is_stabilisable, selection_vector
from designer.structured_backends import BackendResult, solve_cvxopt
from designer.structured_conic import Subsystem, build_conic, split_solution
from designer.structured_symmetry import Reduction, reduce_problem

__all__ = ["MU_RTOL", "describe_structure", "solve_mu_structured"]

Array = NDArray[np.float64]

# Relative agreement expected between this solver's certified mu and the generic one's:
# both are interior-point optima at reltol 1e-6 on nu, certified from their own (P, K).
MU_RTOL = 1e-4


def describe_structure(model: Model, inputs: object, disturbed: object) -> Reduction:
    """Which exact reductions apply to this model and selection, with the reasons.

    Parameters
    ----------
    model : Model
    inputs, disturbed : array_like of bool, shape (n_u,)

    Returns
    -------
    Reduction
        ``applies`` is False when the problem has to be solved as one block; ``notes`` say
        which condition failed.
    """
    g = selection_vector(inputs, model.n_u)
    w = selection_vector(disturbed, model.n_u)
    A, B, W, C, D = scaled_matrices(model, g, w)
    return reduce_problem(A, B, W, C, D, model.n_mass)


def _solve_blocks(subs: list[Subsystem], alpha: float, u2: float, eps: float, *,
                  joint: bool) -> tuple[list[tuple[Array, Array]], float, BackendResult] | None:
    """Solve the subsystems jointly (one SDP, shared nu, all LMIs) or one by one (relaxed)."""
    if joint:
        data = build_conic(subs, alpha, u2_over_rho2=u2, p_min_eig=eps, with_input=True,
                           with_pmin=True)
        res = solve_cvxopt(data)
        if res.x is None:
            return None
        Ps, Ys, nu = split_solution(data, res.x)
        return list(zip(Ps, Ys, strict=True)), nu, res
    sols: list[tuple[Array, Array]] = []
    nus: list[float] = []
    iters, wall = 0, 0.0
    status = "optimal"
    for sub in subs:
        data = build_conic([sub], alpha, u2_over_rho2=u2, p_min_eig=eps, with_input=False,
                           with_pmin=False)
        if not np.any(sub.W):
            # no disturbance reaches this block: nu is free here, only feasibility matters
            data = replace(data, c=np.zeros_like(data.c))
        res = solve_cvxopt(data)
        iters += max(res.iterations, 0)
        wall += res.wall_s
        if res.x is None or res.status not in ("optimal", "unknown"):
            return None
        if res.status != "optimal":
            status = res.status
        Ps, Ys, nu = split_solution(data, res.x)
        sols.append((Ps[0], Ys[0]))
        if np.any(sub.W):
            nus.append(nu)
    nu = min(nus) if nus else float("inf")
    return sols, nu, BackendResult(None, status, iters, res.tolerance, wall, res.solver)


def _assemble(red: Reduction, sols: list[tuple[Array, Array]], n: int, s: int
              ) -> tuple[Array, Array]:
    P = np.zeros((n, n))
    Y = np.zeros((s, n))
    for b in red.blocks:
        Pi, Yi = sols[b.subsystem]
        P += b.Q @ Pi @ b.Q.T
        Y += b.R @ Yi @ b.Q.T
    return 0.5 * (P + P.T), Y


def solve_mu_structured(
    model: Model,
    inputs: object,
    disturbed: object,
    alpha: float,
    *,
    rho: float,
    u_max: float,
    p_min_eig: float = 1e-7,
    mirror: bool = True,
    fallback: str = "direct",
) -> Synthesis:
    """The best certified mu for ``inputs`` against ``disturbed``, using exact reductions.

    Parameters
    ----------
    model : Model
        The plant.
    inputs, disturbed : array_like of bool, shape (n_u,)
        Driven ESAs and disturbance channels (at least one).
    alpha : float
        Decay rate, > 0.
    rho, u_max : float
        Bound on ||d(t)||_2 and allowed ||u(t)||_2.
    p_min_eig : float
        P >= p_min_eig I in scaled coordinates.
    mirror : bool
        Look for the mirror symmetry (decoupled and identical groups are always used).
    fallback : {"direct", "generic"}
        When no reduction applies: solve the one block with the direct conic path, or hand
        the problem to :func:`designer.lmi.solve_mu` unchanged.

    Returns
    -------
    Synthesis
        As :func:`designer.lmi.solve_mu`; ``record.stage`` names the structure used, e.g.
        ``"structured[2 groups, 1 identical, 1 mirrored]"`` or ``"structured[none]"``.
    """
    check_scalars("solve_mu_structured", alpha, rho, u_max, p_min_eig)
    g = selection_vector(inputs, model.n_u)
    w = selection_vector(disturbed, model.n_u)
    if not w.any():
        raise DesignDimension(
            "solve_mu_structured: no disturbance channel selected (disturbed is all false); "
            "select at least one channel")
    if fallback not in ("direct", "generic"):
        raise DesignDimension(f"solve_mu_structured: fallback must be 'direct' or 'generic', "
                              f"got {fallback!r}")
    t0 = time.perf_counter()
    A, B, W, C, D = scaled_matrices(model, g, w)
    red = reduce_problem(A, B, W, C, D, model.n_mass, mirror=mirror)
    label = (f"structured[{red.groups} groups, {red.identical} identical, "
             f"{red.mirrored} mirrored]" if red.applies else "structured[none]")
    if not red.applies and fallback == "generic":
        return solve_mu(model, g, w, alpha, rho=rho, u_max=u_max, p_min_eig=p_min_eig)
    if not g.any() or not is_stabilisable(model.A, model.Bu[:, g]):
        rec = SolveRecord("stabilisability", "PBH", "unstabilisable", 0, 0.0,
                          time.perf_counter() - t0)
        return _unsolved(model, g, w, alpha, rec, "selection is not stabilisable (PBH test)")
    u2 = (INPUT_MARGIN * u_max / rho) ** 2
    iters = 0
    cert: Certificate | None = None
    out: tuple[Array, Array, Array] | None = None
    nu = float("nan")
    status = "error"
    tolerance = float("nan")
    joint = False
    for joint in (False, True):
        solved = _solve_blocks(red.subsystems, alpha, u2, p_min_eig, joint=joint)
        if solved is None:
            continue
        sols, nu, res = solved
        iters += max(res.iterations, 0)
        status, tolerance = res.status, res.tolerance
        Pz, Yz = _assemble(red, sols, model.n_x, int(g.sum()))
        if not joint and np.linalg.eigvalsh(Pz)[0] < p_min_eig:
            continue  # the relaxation left P too close to singular: impose P >= eps I
        out = unscale(model, g, Pz, Yz)
        P_best, cert = certify_best(model, g, w, alpha, out[0], out[2], rho=rho, u_max=u_max)
        out = (P_best, out[2] @ P_best, out[2])
        if cert.input_ratio <= 1.0:
            break
    stage = label + ("+input" if joint else "")
    record = SolveRecord(stage, "CVXOPT-kron", status, iters, tolerance,
                         time.perf_counter() - t0)
    if out is None or cert is None:
        return _unsolved(model, g, w, alpha, record, f"solver status {status}")
    P, Y, K = out
    return Synthesis(
        inputs=g, disturbed=w, alpha=float(alpha), P=P, Y=Y, K=K, mu=cert.mu, mu0=cert.mu0,
        mu1=cert.mu1, lmi_max_eig=cert.lmi_max_eig, certified=cert.certified, record=record,
        mu_solver=float(1.0 / np.sqrt(nu)) if nu > 0 else float("inf"),
        input_active=joint, input_ratio=cert.input_ratio, reason=cert.reason,
    )


def _unsolved(model: Model, g: NDArray[np.bool_], w: NDArray[np.bool_], alpha: float,
              record: SolveRecord, reason: str) -> Synthesis:
    n, m = model.n_x, model.n_u
    inf = float("inf")
    return Synthesis(
        inputs=g, disturbed=w, alpha=float(alpha), P=np.full((n, n), np.nan),
        Y=np.zeros((m, n)), K=np.zeros((m, n)), mu=inf, mu0=inf, mu1=inf,
        lmi_max_eig={"decay": inf, "output": inf, "input": inf, "p_min": float("nan")},
        certified=False, record=record, reason=reason,
    )
