"""Choosing the decay rate alpha, and method A (every available actuator).

For a fixed selection, mu(alpha) is one exact SDP per alpha, so alpha is chosen by sampling a
log-spaced grid over [alpha_min, alpha_max] and refining on the best bracket with a bounded
scalar (Brent/golden-section) search, which assumes mu is unimodal on that bracket only.
The whole curve is returned because the "best alpha" is only meaningful with its range: for
full actuation on the paper's network mu decreases monotonically with alpha while the u_max
LMI is inactive (alpha = 100 gives mu ~ 0.02 with gains ~ 3e3, designer-notes.md), so the
optimum sits at the cap alpha_max and the cap, not the LMIs, decides it.  When the best grid
point is an end of the range and the curve still falls towards it, no refinement is done
and ``cap_binds`` says so.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from scipy.optimize import minimize_scalar

from designer.config import Config
from designer.exceptions import DesignDimension, InfeasibleDesign
from designer.lmi import MethodResult, SolveRecord, Synthesis, available_actuators, synthesize
from designer.model import Model, selection_vector

__all__ = ["AlphaSearch", "alpha_search", "method_a"]

Progress = Callable[[str], None] | None


@dataclass(frozen=True)
class AlphaSearch:
    """The best certified synthesis over the alpha range and the evidence for it.

    Attributes
    ----------
    best : Synthesis
        The certified synthesis with the smallest mu seen (grid and refinement).
    curve : list of (alpha, mu)
        Every alpha evaluated, sorted by alpha; mu is ``inf`` where nothing was certified.
    records : list of SolveRecord
        One per SDP, in the order solved.
    cap_binds : str
        "" when the optimum is interior, "alpha_max" or "alpha_min" when mu still decreases
        towards that end of the range (the range, not the problem, sets the optimum).
    """

    best: Synthesis
    curve: list[tuple[float, float]]
    records: list[SolveRecord] = field(default_factory=list)
    cap_binds: str = ""


def _score(s: Synthesis) -> float:
    return s.mu if s.certified else float("inf")


def _grid_point(task: tuple[Any, ...]) -> Synthesis:
    """One grid SDP, a module-level function so that worker processes can receive it."""
    model, gamma, alpha, rho, u_max, p_min_eig, solver, per_actuator = task
    return synthesize(model, np.array(gamma), alpha, rho=rho, u_max=u_max, p_min_eig=p_min_eig,
                      solver=solver, per_actuator=per_actuator)


def alpha_search(
    model: Model,
    gamma: object,
    *,
    alpha_min: float,
    alpha_max: float,
    points: int,
    rho: float,
    u_max: float,
    p_min_eig: float = 1e-7,
    solver: str = "auto",
    per_actuator: bool = False,
    refine_iter: int = 8,
    refine_rtol: float = 1e-3,
    progress: Progress = None,
    workers: int | None = 1,
    scheduler: str | None = None,
) -> AlphaSearch:
    """Best certified mu over alpha in [alpha_min, alpha_max] for selection ``gamma``.

    Parameters
    ----------
    model : Model
    gamma : array_like of bool, shape (n_u,)
        The selection (the disturbance channels follow the model's disturbance model).
    alpha_min, alpha_max : float
        The range, 0 < alpha_min < alpha_max.
    points : int
        Grid samples (>= 2), log-spaced because mu varies over decades of alpha.
    rho, u_max, p_min_eig, solver, per_actuator
        As in :func:`designer.lmi.solve_mu`.
    refine_iter : int
        Most SDPs spent refining the best bracket (0 disables refinement).
    refine_rtol : float
        Refinement stops when the bracket is this small relative to alpha.
    progress : callable(str), optional
        Receives one line per SDP.
    workers, scheduler
        Where the grid's SDPs run (:func:`designer.parallel.map_problems`): ``workers``
        local processes (None: one per core, 1: serially here), or the Dask cluster at
        ``scheduler``.  The refinement is sequential (each step needs the previous one).

    Returns
    -------
    AlphaSearch
    """
    if not (0 < alpha_min < alpha_max and np.isfinite(alpha_max)):
        raise DesignDimension(
            f"alpha search: need 0 < alpha_min < alpha_max, got [{alpha_min}, {alpha_max}]; "
            "fix design.alpha_min / design.alpha_max"
        )
    if points < 2:
        raise DesignDimension(f"alpha search: design.alpha_points must be >= 2, got {points}")
    g = selection_vector(gamma, model.n_u)
    seen: dict[float, Synthesis] = {}
    records: list[SolveRecord] = []
    # alpha below which the input LMI was found active: there it is imposed from the start
    # (always correct, and saves the SDP that would only find it violated)
    active_below = [0.0]

    def evaluate(alpha: float, label: str) -> float:
        t0 = time.perf_counter()
        mode = "always" if alpha <= active_below[0] else "auto"
        s = synthesize(model, g, alpha, rho=rho, u_max=u_max, p_min_eig=p_min_eig, solver=solver,
                       input_lmi=mode, per_actuator=per_actuator)
        if s.input_active:
            active_below[0] = max(active_below[0], alpha)
        seen[float(alpha)] = s
        records.append(s.record)
        if progress is not None:
            state = f"mu = {s.mu:.6g}" if s.certified else f"not certified ({s.reason})"
            progress(f"alpha {label}: {alpha:.6g} -> {state} ({time.perf_counter() - t0:.2f} s)")
        return _score(s)

    grid = np.geomspace(alpha_min, alpha_max, points)
    # from the top down: the u_max LMI binds at small alpha (large mu), so it is met late
    scores = [0.0] * points
    if workers == 1 and scheduler is None:
        for k in range(points - 1, -1, -1):
            scores[k] = evaluate(float(grid[k]), f"{points - k}/{points}")
    else:
        from designer.parallel import map_problems

        t0 = time.perf_counter()
        tasks = [(model, tuple(bool(v) for v in g), float(a), rho, u_max, p_min_eig, solver,
                  per_actuator) for a in grid]
        results = map_problems(_grid_point, tasks, scheduler=scheduler, workers=workers)
        wall = time.perf_counter() - t0
        for k, s in enumerate(results):
            seen[float(grid[k])] = s
            records.append(s.record)
            if s.input_active:
                active_below[0] = max(active_below[0], float(grid[k]))
            scores[k] = _score(s)
            if progress is not None:
                state = f"mu = {s.mu:.6g}" if s.certified else f"not certified ({s.reason})"
                progress(f"alpha {points - k}/{points}: {grid[k]:.6g} -> {state} "
                         f"({s.record.wall_s:.2f} s solver; grid of {points} in parallel "
                         f"{wall:.2f} s)")
    i = int(np.argmin(scores))
    cap = ""
    if np.isfinite(scores[i]) and refine_iter > 0:
        if i == points - 1:
            cap = "alpha_max"
        elif i == 0:
            cap = "alpha_min"
        else:
            lo, hi = float(grid[i - 1]), float(grid[i + 1])
            minimize_scalar(
                lambda a: evaluate(float(a), "refine"), bounds=(lo, hi), method="bounded",
                options={"xatol": refine_rtol * float(grid[i]), "maxiter": refine_iter},
            )
    best = min(seen.values(), key=_score)
    curve = sorted((a, s.mu if s.certified else float("inf")) for a, s in seen.items())
    return AlphaSearch(best=best, curve=curve, records=records, cap_binds=cap)


def method_a(model: Model, cfg: Config, progress: Progress = None) -> MethodResult:
    """Method A: drive every available ESA; alpha fixed by ``design.alpha`` or searched.

    Raises
    ------
    InfeasibleDesign
        When no alpha in the range gives a certified design.
    """
    d, perf = cfg.design, cfg.performance
    gamma = available_actuators(cfg, model.n_u)
    common = {"rho": perf.rho, "u_max": perf.u_max_N, "p_min_eig": d.p_min_eig,
              "solver": d.solver, "per_actuator": perf.per_actuator_limit}
    if d.alpha is not None:
        s = synthesize(model, gamma, d.alpha, **common)  # type: ignore[arg-type]
        if progress is not None:
            progress(f"method A: alpha = {d.alpha:.6g} -> mu = {s.mu:.6g}")
        search = AlphaSearch(best=s, curve=[(float(d.alpha), s.mu)], records=[s.record])
    else:
        search = alpha_search(
            model, gamma, alpha_min=d.alpha_min, alpha_max=d.alpha_max, points=d.alpha_points,
            progress=progress, workers=d.workers, scheduler=d.scheduler,
            **common,  # type: ignore[arg-type]
        )
    best = search.best
    if not best.certified:
        where = f"alpha = {d.alpha}" if d.alpha is not None else (
            f"alpha in [{d.alpha_min}, {d.alpha_max}]")
        raise InfeasibleDesign(
            f"method A: no certified design with every available ESA at {where} "
            f"({best.reason or 'not certified'}); widen design.alpha_min/alpha_max, raise "
            "performance.u_max_N, or remove ESAs from periods.damaged"
        )
    details: dict[str, object] = {
        "gamma": gamma.astype(int).tolist(),
        "alpha": best.alpha,
        "alpha_range": [d.alpha_min, d.alpha_max] if d.alpha is None else [d.alpha, d.alpha],
        "cap_binds": search.cap_binds,
    }
    if search.cap_binds == "alpha_max":
        details["note"] = (
            "mu still decreases at alpha_max: the range cap, not the LMIs, fixes alpha; a larger "
            "cap gives a smaller mu with larger gains until the u_max LMI becomes active"
        )
    return MethodResult(
        method="A", synthesis=best, lower=best.mu, upper=best.mu, gap=0.0, curve=search.curve,
        records=search.records, details=details,
    )
