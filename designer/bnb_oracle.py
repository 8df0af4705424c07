"""The SDP oracle of method C: g(inputs, disturbed) certified, with a dual lower bound.

The branch and bound of :mod:`designer.bnb` needs, for every SDP it solves, three things:
a certified controller (the upper bound: :func:`designer.certificate.certify` on P and K,
whatever the solver said), a valid lower bound on the SDP's optimum (to prove a leaf or a node
worse than the incumbent), and the decay LMI's multiplier (the dual transfer bound of
designer.bnb, item 4).  :func:`designer.lmi.solve_mu` gives the first only, so this module
solves the same problem (the scaled conic form of :mod:`designer.solvers.cvxopt_conic`) keeping
CVXOPT's dual, with cvxpy fallbacks, and uses solve_mu as the last resort for the point.

Why a dual bound: CVXOPT stops at status "unknown" on most of these SDPs although its primal
and dual objectives agree to ~1e-9; a primal value at an unconverged point bounds nothing
from below, a nearly feasible dual point does (weak duality).  A dual is trusted only when its
reported residual is <= DUAL_FEAS_TOL, its objective meets the primal one to REL_TOL and (no
input LMI) it carries unit charge on W; every lower bound is then taken REL_TOL below it.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Any

import numpy as np
from numpy.typing import NDArray

from designer.certificate import certify_best
from designer.lmi import SolveRecord, Synthesis, scaled_problem, solve_mu, unscale
from designer.model import Model, is_stabilisable
from designer.solvers import LmiProblem, SolverResult
from designer.solvers.cvxopt_conic import solve_with_duals
from designer.structured_backends import past_deadline, sdp_deadline

__all__ = [
    "CHARGE_TOL",
    "DUAL_FEAS_TOL",
    "REL_TOL",
    "Evaluation",
    "Evaluator",
    "SdpTask",
    "mask_of",
    "mask_to_gamma",
    "run_sdp_task",
    "sdp_evaluator",
]

# Relative margin under a solver's optimum when it is used as a lower bound (CVXOPT's
# relative gap is 1e-6; this keeps every bound below the true SDP optimum).
REL_TOL = 1e-5


def mask_of(gamma: Any) -> int:
    """Bit mask (bit i = ESA i+1) of a 0/1 vector."""
    out = 0
    for i, v in enumerate(np.asarray(gamma).astype(bool).tolist()):
        if v:
            out |= 1 << i
    return out


def mask_to_gamma(mask: int, n: int) -> NDArray[np.bool_]:
    """0/1 vector of length n of a bit mask."""
    return np.array([(mask >> i) & 1 for i in range(n)], dtype=bool)


@dataclass
class Evaluation:
    """One SDP of the search: g(inputs, disturbed).

    ``mu`` is the certified value (inf when nothing could be certified), an upper bound on
    g attained by ``synthesis``; ``lower`` is a valid lower bound on g (0 when unknown);
    ``z`` the normalised dual charges of every ESA's disturbance channel (see
    :mod:`designer.bnb`, item 4), or None; ``solver_calls`` how many solver runs it took
    (a retry with another solver when the first left no usable dual or no certified point).
    """

    inputs: int
    disturbed: int
    mu: float
    lower: float
    certified: bool
    z: NDArray[np.float64] | None = None
    synthesis: Any = None
    solver_calls: int = 1


# evaluate(inputs, disturbed, bound): ``bound`` says the value serves as a node bound (then
# the dual charges are worth their cost); leaves ask for the certified value only.
Evaluator = Callable[[int, int, bool], Evaluation]


# A dual point is used for bounds only when CVXOPT reports it this nearly feasible (its
# relative residual).  CVXOPT stops at "unknown" on most of these SDPs with residuals
# 1e-7..1e-5 and primal-dual gaps ~1e-9.
DUAL_FEAS_TOL = 1e-5
DUAL_GAP_TOL = 1e-3  # the largest relative excess of the dual objective over the primal kept
CHARGE_TOL = 1e-5


def _cvxpy_dual_solve(prob: LmiProblem, solver: str) -> tuple[SolverResult, Any, float, float]:
    """The same SDP through cvxpy (CVXOPT with its robust KKT solver, or Clarabel).

    Used when the direct solve leaves no usable dual.  cvxpy's "optimal" means the solver met
    its tolerances; then its objective is trusted as the bound on nu (the dual feasibility is
    reported as 0), otherwise it is not (inf).
    """
    from designer.solvers.cvxpy_model import solve_problem

    opts: dict[str, Any] = (
        {"abstol": 1e-7, "reltol": 1e-6, "feastol": 1e-7, "kktsolver": "robust"}
        if solver == "CVXOPT" else {}
    )
    res, problem = solve_problem(prob, solver, opts, 1e-7)
    res = replace(res, solver=f"CVXPY-{solver}")
    Z = problem.constraints[0].dual_value
    ok = res.status == "optimal" and res.P is not None and Z is not None
    return res, (np.asarray(Z) if ok else None), (res.nu if ok else math.inf), \
        (0.0 if ok else math.inf)


def _solve_chain(
    model: Model, g: NDArray[np.bool_], w: NDArray[np.bool_], alpha: float, rho: float,
    u_max: float, prob: LmiProblem,
) -> tuple[Synthesis | None, Any, float, int]:
    """Solve ``prob`` by the direct CVXOPT form (Kronecker KKT, then CVXOPT's chol), then
    cvxpy+CVXOPT (robust KKT), then cvxpy+Clarabel, until one attempt gives a certified point
    and one a usable dual.

    Returns the certified synthesis (None if no attempt certified one; without the input LMI
    a point violating the input bound does not count), the decay multiplier of the first
    usable dual (None if none), the lower bound on mu from that dual's objective (0 if none)
    and the number of solver calls.
    """
    attempts: tuple[Callable[[LmiProblem], tuple[SolverResult, Any, float, float]], ...] = (
        solve_with_duals,
        lambda p: solve_with_duals(p, kkt="chol"),
        lambda p: _cvxpy_dual_solve(p, "CVXOPT"),
        lambda p: _cvxpy_dual_solve(p, "CLARABEL"),
    )
    syn: Synthesis | None = None
    Zu: Any = None
    mu_lower = 0.0
    calls = 0
    for attempt in attempts:
        if calls and past_deadline():
            break  # the fallbacks are slower still: keep what the first attempt gave
        res, Z, nu_dual, dinf = attempt(prob)
        calls += 1
        # Weak duality needs a feasible dual point; CVXOPT's is feasible only to its residual,
        # so a dual is trusted only when it is nearly feasible and on the side of the primal
        # value weak duality puts it (nu <= nu_dual, to the tolerance); its bound
        # 1/sqrt(nu_dual) is then valid, if looser than mu by the gap, which DUAL_GAP_TOL
        # caps (further off, the solver stopped far from the optimum).  Requiring the two
        # to agree to REL_TOL, as before, rejected half of the 64-state singletons' duals
        # (CVXOPT stops there at the first indefinite Newton system, gap 1e-5..6e-5).
        # Without the input LMI the multiplier must also carry unit charge on W
        # (<Z, Bd Bd'>/alpha = 1).
        usable = (
            Z is not None and dinf <= DUAL_FEAS_TOL and 0 < nu_dual < math.inf and res.nu > 0
            and res.nu * (1.0 - REL_TOL) <= nu_dual <= res.nu * (1.0 + DUAL_GAP_TOL)
        )
        if usable and not prob.with_input:
            charge = float(np.sum(Z * (prob.Bd @ prob.Bd.T))) / prob.alpha
            usable = abs(charge - 1.0) <= CHARGE_TOL
        if usable and Zu is None:
            Zu, mu_lower = Z, 1.0 / math.sqrt(nu_dual)
        if syn is None and res.P is not None:
            P, Y, K = unscale(model, g, res.P, res.Y)
            P, cert = certify_best(model, g, w, alpha, P, K, rho=rho, u_max=u_max)
            Y = np.where(g[:, None], K @ P, 0.0)
            if cert.certified:
                stage = "bnb_node+input" if prob.with_input else "bnb_node"
                rec = SolveRecord(stage, res.solver, res.status, res.iterations, res.tolerance,
                                  res.wall_s)
                syn = Synthesis(
                    inputs=g, disturbed=w, alpha=float(alpha), P=P, Y=Y, K=K, mu=cert.mu,
                    mu0=cert.mu0, mu1=cert.mu1, lmi_max_eig=cert.lmi_max_eig,
                    certified=cert.certified, record=rec,
                    mu_solver=1.0 / math.sqrt(res.nu) if res.nu > 0 else math.inf,
                    input_active=prob.with_input, input_ratio=cert.input_ratio,
                    reason=cert.reason,
                )
            elif not prob.with_input and cert.input_ratio > 1.0:
                # the relaxation's optimum breaks the input bound: only the problem with the
                # input LMI can give the point; its dual is still this relaxation's
                if Zu is not None:
                    break
                continue
        if syn is not None and Zu is not None:
            break
    return syn, Zu, mu_lower, calls


def _decay_dual_solve(
    model: Model, g: NDArray[np.bool_], w: NDArray[np.bool_], alpha: float, rho: float,
    u_max: float, p_min_eig: float,
) -> tuple[Synthesis, NDArray[np.float64] | None, float, int]:
    """g(I, W) with a certified point, a lower bound from a dual, and the decay multiplier.

    First the SDP of designer.lmi without the input LMI: a relaxation, so its dual objective
    bounds mu from below, and its decay multiplier gives the transfer charges z (the module
    text, item 4; the input LMI would break their scaling argument).  When its optimum
    violates the input bound, the problem with the input LMI is solved as well: its point is
    the certified one and its dual objective the tighter lower bound.  solve_mu is the last
    resort for the point.  Returns (synthesis, z normalised on W or None, lower bound on mu,
    solver calls).
    """
    prob = scaled_problem(model, g, w, alpha, rho, u_max, p_min_eig, with_input=False)
    syn, Z, mu_lower, calls = _solve_chain(model, g, w, alpha, rho, u_max, prob)
    z = None
    if Z is not None:
        t = model.state_scaling()
        Bz = model.Bd_all / t[:, None]
        zz = np.clip(np.einsum("ji,jk,ki->i", Bz, Z, Bz) / alpha, 0.0, None)
        tot = float(zz[w].sum())
        if tot > 0:
            z = zz / tot
    if syn is None:
        prob_in = scaled_problem(model, g, w, alpha, rho, u_max, p_min_eig, with_input=True)
        syn, _, lower_in, c2 = _solve_chain(model, g, w, alpha, rho, u_max, prob_in)
        calls += c2
        mu_lower = max(mu_lower, lower_in)
    if syn is None:
        # past the time limit, no fallback solver: the search reports what it has
        syn = solve_mu(model, g, w, alpha, rho=rho, u_max=u_max, p_min_eig=p_min_eig,
                       solver="CVXOPT" if past_deadline() else "auto")
        calls += 1
    return syn, z, mu_lower, calls


def sdp_evaluator(
    model: Model, alpha: float, *, rho: float, u_max: float, p_min_eig: float = 1e-7,
    solver: str = "auto", duals: bool = True,
) -> Evaluator:
    """The evaluator g(I, W) of the search: one certified SDP per call.

    With ``duals`` (the default) every SDP is solved by CVXOPT on the conic form of
    :mod:`designer.solvers.cvxopt_conic`, keeping the dual: its objective is the lower bound
    that proves a leaf or a node worse than the incumbent whatever the primal status says
    (CVXOPT often stops at "unknown" on good points), and the decay LMI's multiplier feeds the
    dual transfer bound.  :func:`designer.lmi.solve_mu` (which returns no dual) is the
    fallback when the point cannot be certified or the input bound is active, and the only
    path when ``duals`` is false (then ``solver`` chooses).  ``Evaluation.lower`` is the dual
    bound, or the primal value when the solver reports convergence, less ``REL_TOL``; 0 when
    neither is available.
    """
    n = model.n_u
    def evaluate(I: int, W: int, bound: bool = False) -> Evaluation:
        g, w = mask_to_gamma(I, n), mask_to_gamma(W, n)
        if not g.any() or not is_stabilisable(model.A, model.Bu[:, g]):
            return Evaluation(I, W, math.inf, math.inf, False)
        z = None
        if duals:
            syn, z, dual_lower, calls = _decay_dual_solve(model, g, w, alpha, rho, u_max,
                                                          p_min_eig)
        else:
            syn = solve_mu(model, g, w, alpha, rho=rho, u_max=u_max, p_min_eig=p_min_eig,
                           solver=solver)
            dual_lower, calls = 0.0, 1
        if syn.record.status == "unstabilisable":
            return Evaluation(I, W, math.inf, math.inf, False, None, syn)
        mu = syn.mu if syn.certified else math.inf
        # a lower bound on the SDP optimum: the dual objective when usable; the primal value
        # only when the solver reports convergence ("optimal"), never at an "unknown" point
        lower = dual_lower
        if syn.record.status == "optimal" and math.isfinite(syn.mu_solver):
            lower = max(lower, min(syn.mu_solver, mu))
        lower = min(lower, mu) * (1.0 - REL_TOL)
        return Evaluation(I, W, float(mu), float(lower), bool(syn.certified), z, syn, calls)

    return evaluate


@dataclass(frozen=True)
class SdpTask:
    """One SDP of the search for a worker process: :func:`sdp_evaluator`'s arguments and the
    (inputs, disturbed, bound) it is called with."""

    model: Model
    alpha: float
    rho: float
    u_max: float
    p_min_eig: float
    solver: str
    duals: bool
    inputs: int
    disturbed: int
    bound: bool
    deadline: float | None = None  # time.time() at which the solve stops (see sdp_deadline)


def run_sdp_task(task: SdpTask) -> Evaluation:
    """Solve one :class:`SdpTask` (a picklable worker for :mod:`designer.parallel`)."""
    ev = sdp_evaluator(task.model, task.alpha, rho=task.rho, u_max=task.u_max,
                       p_min_eig=task.p_min_eig, solver=task.solver, duals=task.duals)
    with sdp_deadline(task.deadline):
        return ev(task.inputs, task.disturbed, task.bound)
