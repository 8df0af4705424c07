"""Robust L-infinity state feedback for a fixed selection and decay rate: one exact SDP.

With mu1 = 1 and nu = 1/mu0 (x0 = 0) the paper's problem for fixed alpha and fixed
selection S is the SDP (designer-notes.md, "Formulation that worked")

    maximise nu  s.t.  A P + P A' - B_S Y - Y' B_S' + alpha P + (nu/alpha) B_W B_W' <= 0,
                       [P, (C P - D_S Y)'; C P - D_S Y, I] >= 0,
                       [(u_max^2/rho^2) P, Y'; Y, nu I] >= 0,  P >= eps I,

and mu = 1/sqrt(nu).  It is exact because the problem is invariant under
(P, Y, mu0, mu1) -> (sP, sY, mu0/s, s mu1), so fixing mu1 = 1 loses nothing, and mu2 is 0 at
the optimum.  The SDP is solved in scaled coordinates x = T z (``Model.state_scaling``):
without it the velocity block is ~w^2 = k/m ~ 117 times the position block and solvers fail.
The answer is then certified in x coordinates from P and K alone (:mod:`designer.certificate`).

The input LMI is dropped while it is inactive: the optimum without it is an upper bound on nu,
so if that point satisfies the input bound it is the optimum with it; otherwise the SDP is
solved again with it.  Conventions: u = -K x, K = Y P^-1.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace
from types import ModuleType

import numpy as np
from numpy.typing import NDArray

from designer.certificate import Certificate, certify_best
from designer.config import Config
from designer.exceptions import DesignDimension
from designer.model import Model, is_stabilisable, selection_vector
from designer.solvers import SOLUTION_PRESENT, LmiProblem, adapter

__all__ = [
    "MethodResult",
    "SolveRecord",
    "Synthesis",
    "available_actuators",
    "check_scalars",
    "disturbed_channels",
    "scaled_matrices",
    "scaled_problem",
    "solve_mu",
    "synthesize",
    "unscale",
]

Array = NDArray[np.float64]

# The solver "auto" retries with when its first choice returns no certifiable point.
FALLBACK = "CLARABEL"

# The input LMI is imposed with u_max shrunk by this factor, so that a point the solver
# returns at its tolerance still passes the exact check on the true u_max.
INPUT_MARGIN = 1.0 - 1e-5


@dataclass(frozen=True)
class SolveRecord:
    """How one stage was solved: which solver, its status, iterations, tolerance, wall time."""

    stage: str
    solver: str
    status: str
    iterations: int
    tolerance: float
    wall_s: float


@dataclass(frozen=True)
class Synthesis:
    """A certified feedback for one selection at one decay rate.

    ``mu``, ``mu0``, ``mu1`` come from the certificate (never from the solver's objective);
    they are ``inf`` when the selection is not stabilisable or no point could be certified.
    Trust ``mu`` only when ``certified`` is true.  ``mu_solver`` is the solver's own claim
    1/sqrt(nu), kept to show how far the two differ.
    """

    inputs: NDArray[np.bool_]
    disturbed: NDArray[np.bool_]
    alpha: float
    P: Array
    Y: Array
    K: Array
    mu: float
    mu0: float
    mu1: float
    lmi_max_eig: dict[str, float]
    certified: bool
    record: SolveRecord
    mu_solver: float = float("nan")
    input_active: bool = False
    input_ratio: float = float("nan")
    reason: str = ""

    @property
    def mu2(self) -> float:
        """mu^2, the quantity the paper's Scenario C target (mu^2 <= 0.4) is stated in."""
        return self.mu**2


@dataclass
class MethodResult:
    """What a selection method (A, B or C) hands to verification and export.

    ``lower``/``upper``/``gap`` are the bounds on mu the method proves (method A: both equal
    the certified mu).  ``details`` carries method-specific evidence (for B: L*, L_u*, U*,
    the relaxed Gamma, the SCA history).
    """

    method: str
    synthesis: Synthesis
    lower: float
    upper: float
    gap: float
    curve: list[tuple[float, float]]
    records: list[SolveRecord]
    details: dict[str, object] = field(default_factory=dict)


def disturbed_channels(model: Model, gamma: object) -> NDArray[np.bool_]:
    """Disturbance channels W for selection ``gamma`` under the model's disturbance model."""
    g = selection_vector(gamma, model.n_u)
    if model.disturbance_model == "actuator":
        return g.copy()
    return np.ones(model.n_u, dtype=bool)


def available_actuators(cfg: Config, n_u: int) -> NDArray[np.bool_]:
    """ESAs a method may select: all but ``cfg.periods.damaged`` (1-based numbers)."""
    mask = np.ones(n_u, dtype=bool)
    for i in cfg.periods.damaged:
        mask[i - 1] = False
    return mask


def check_scalars(caller: str, alpha: float, rho: float, u_max: float, p_min_eig: float
                  ) -> None:
    """Refuse a non-finite or non-positive alpha, rho, u_max or p_min_eig, naming ``caller``."""
    named = (("alpha", alpha), ("rho", rho), ("u_max", u_max), ("p_min_eig", p_min_eig))
    for label, value in named:
        if not (np.isfinite(value) and value > 0):
            raise DesignDimension(f"{caller}: {label} must be a finite number > 0, got {value}")


def _infeasible(
    model: Model, g: NDArray[np.bool_], w: NDArray[np.bool_], alpha: float, record: SolveRecord,
    reason: str,
) -> Synthesis:
    n, m = model.n_x, model.n_u
    inf = float("inf")
    return Synthesis(
        inputs=g, disturbed=w, alpha=float(alpha), P=np.full((n, n), np.nan),
        Y=np.zeros((m, n)), K=np.zeros((m, n)), mu=inf, mu0=inf, mu1=inf,
        lmi_max_eig={"decay": inf, "output": inf, "input": inf, "p_min": float("nan")},
        certified=False, record=record, reason=reason,
    )


def scaled_matrices(model: Model, g: NDArray[np.bool_], w: NDArray[np.bool_]
                    ) -> tuple[Array, Array, Array, Array, Array]:
    """(A, B_g, Bd_w, C, D_g) in the solver's coordinates x = T z (``Model.state_scaling``):
    A_z = T^-1 A T, B_z = T^-1 B, C_z = C T."""
    t = model.state_scaling()
    return (model.A * t[None, :] / t[:, None], model.Bu[:, g] / t[:, None],
            model.Bd_all[:, w] / t[:, None], model.C * t[None, :], model.D[:, g])


def scaled_problem(
    model: Model, g: NDArray[np.bool_], w: NDArray[np.bool_], alpha: float, rho: float,
    u_max: float, p_min_eig: float, with_input: bool, per_actuator: bool = False,
) -> LmiProblem:
    """The SDP of (g, w, alpha) in the solver's coordinates, u_max shrunk by INPUT_MARGIN."""
    A, B, Bd, C, D = scaled_matrices(model, g, w)
    return LmiProblem(
        A=A, B=B, Bd=Bd, C=C, D=D,
        alpha=float(alpha),
        u2_over_rho2=(INPUT_MARGIN * u_max / rho) ** 2,
        p_min_eig=float(p_min_eig),
        with_input=with_input,
        per_actuator=per_actuator,
    )


def unscale(model: Model, g: NDArray[np.bool_], Pz: Array, Yz: Array
            ) -> tuple[Array, Array, Array]:
    """P, Y (full n_u rows) and K in x coordinates from a solver's scaled P and Y_g."""
    t = model.state_scaling()
    P = t[:, None] * Pz * t[None, :]
    P = 0.5 * (P + P.T)
    Y = np.zeros((model.n_u, model.n_x))
    Y[g, :] = Yz * t[None, :]
    K = np.linalg.solve(P, Y.T).T
    return P, Y, K


def solve_mu(
    model: Model,
    inputs: object,
    disturbed: object,
    alpha: float,
    *,
    rho: float,
    u_max: float,
    p_min_eig: float = 1e-7,
    solver: str = "auto",
    input_lmi: str = "auto",
    per_actuator: bool = False,
) -> Synthesis:
    """The best certified mu for driving ``inputs`` against disturbances on ``disturbed``.

    Parameters
    ----------
    model : Model
        The plant.
    inputs : array_like of bool, shape (n_u,)
        The ESAs driven (the selection Gamma).
    disturbed : array_like of bool, shape (n_u,)
        The disturbance channels W (at least one).
    alpha : float
        Decay rate of the invariant ellipsoid, > 0.
    rho, u_max : float
        Bound on ||d(t)||_2 and allowed ||u(t)||_2.
    p_min_eig : float
        P >= p_min_eig I in scaled coordinates.
    solver : str
        "auto" or a key of :data:`designer.solvers.ADAPTERS`.
    input_lmi : {"auto", "always"}
        "auto" drops the input LMI and adds it back only if the point violates the bound;
        "always" imposes it from the start (saves the first SDP when the caller knows the
        bound is active, e.g. at neighbouring alphas).
    per_actuator : bool
        Bound every |u_i| <= u_max (``performance.per_actuator_limit``) instead of the
        2-norm ||u|| <= u_max.

    Returns
    -------
    Synthesis
        Certified from P and K in x coordinates; ``mu = inf`` without an SDP when the
        selection is not stabilisable (PBH), or when no point could be certified.
    """
    check_scalars("solve_mu", alpha, rho, u_max, p_min_eig)
    g = selection_vector(inputs, model.n_u)
    w = selection_vector(disturbed, model.n_u)
    if not w.any():
        raise DesignDimension(
            "solve_mu: no disturbance channel selected (disturbed is all false); mu would be 0 "
            "for any stabilising gain; select at least one channel"
        )
    if input_lmi not in ("auto", "always"):
        raise DesignDimension(f"solve_mu: input_lmi must be 'auto' or 'always', got {input_lmi!r}")
    mod = adapter(solver)
    t0 = time.perf_counter()
    if not g.any() or not is_stabilisable(model.A, model.Bu[:, g]):
        rec = SolveRecord("stabilisability", "PBH", "unstabilisable", 0, 0.0,
                          time.perf_counter() - t0)
        return _infeasible(model, g, w, alpha, rec, "selection is not stabilisable (PBH test)")
    args = (model, g, w, alpha, rho, u_max, p_min_eig, input_lmi, per_actuator)
    first = _solve_with(mod, *args)
    if first.certified or solver.lower() != "auto":
        return first
    # "auto" promises an answer a user can rely on: one retry with the other interior-point
    # solver before a stabilisable selection is declared uncertifiable
    second = _solve_with(adapter(FALLBACK), *args)
    rec = second.record
    wall = first.record.wall_s + rec.wall_s
    merged = SolveRecord(rec.stage + "+fallback", rec.solver, rec.status,
                         first.record.iterations + rec.iterations, rec.tolerance, wall)
    return replace(second, record=merged)


def _solve_with(
    mod: ModuleType, model: Model, g: NDArray[np.bool_], w: NDArray[np.bool_], alpha: float,
    rho: float, u_max: float, p_min_eig: float, input_lmi: str, per_actuator: bool,
) -> Synthesis:
    """One adapter's attempt: drop-and-check on the input LMI, certified in x coordinates."""
    iterations = 0
    wall = 0.0
    cert: Certificate | None = None
    input_active = False
    for with_input in (False, True) if input_lmi == "auto" else (True,):
        prob = scaled_problem(model, g, w, alpha, rho, u_max, p_min_eig, with_input,
                               per_actuator)
        res = mod.solve(prob)
        iterations += max(res.iterations, 0)
        wall += res.wall_s
        stage = "solve_mu+input" if with_input else "solve_mu"
        record = SolveRecord(stage, res.solver, res.status, iterations, res.tolerance, wall)
        if res.P is None or res.status not in SOLUTION_PRESENT:
            return _infeasible(model, g, w, alpha, record, f"solver status {res.status}")
        try:
            P, Y, K = unscale(model, g, res.P, res.Y)
        except np.linalg.LinAlgError:
            return _infeasible(model, g, w, alpha, record, "solver returned a singular P")
        P, cert = certify_best(model, g, w, alpha, P, K, rho=rho, u_max=u_max,
                               per_actuator=per_actuator)
        Y = np.where(g[:, None], K @ P, 0.0)
        input_active = with_input
        if cert.input_ratio <= 1.0:
            break
    assert cert is not None
    return Synthesis(
        inputs=g, disturbed=w, alpha=float(alpha), P=P, Y=Y, K=K, mu=cert.mu, mu0=cert.mu0,
        mu1=cert.mu1, lmi_max_eig=cert.lmi_max_eig, certified=cert.certified, record=record,
        mu_solver=float(1.0 / np.sqrt(res.nu)) if res.nu > 0 else float("inf"),
        input_active=input_active, input_ratio=cert.input_ratio, reason=cert.reason,
    )


def synthesize(
    model: Model,
    gamma: object,
    alpha: float,
    *,
    rho: float,
    u_max: float,
    p_min_eig: float = 1e-7,
    solver: str = "auto",
    input_lmi: str = "auto",
    per_actuator: bool = False,
) -> Synthesis:
    """:func:`solve_mu` with the disturbance channels the model's disturbance model implies.

    ``actuator``: the disturbance enters through the driven ESAs (W = Gamma); ``external``:
    through every ESA.
    """
    g = selection_vector(gamma, model.n_u)
    return solve_mu(
        model, g, disturbed_channels(model, g), alpha, rho=rho, u_max=u_max,
        p_min_eig=p_min_eig, solver=solver, input_lmi=input_lmi, per_actuator=per_actuator,
    )
