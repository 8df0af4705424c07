"""`exo pareto`: the exact front "best certified mu with exactly k ESAs on", k = 1..N.

Every row is a branch and bound of :mod:`designer.bnb` at one fixed alpha; all rows share one
memo of SDP values (by symmetry orbit), so an SDP solved for one k bounds the others.  Each row
reports the proven optimum, the selection attaining it and its certified synthesis; under a
time limit the rows not finished carry the best selection found and a lower bound that holds
for every selection of that size.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from designer.bnb import Progress, build_search, mask_to_gamma
from designer.model import Model
from designer.parallel import ProblemPool

__all__ = [
    "ParetoResult",
    "ParetoRow",
    "format_pareto",
    "format_row",
    "pareto_front",
    "plot_pareto",
]


@dataclass(frozen=True)
class ParetoRow:
    """Row k of the front.

    ``mu`` is the certified value of ``gamma`` (inf and gamma None when no selection of size
    k is stabilisable, or none was found within the time limit); ``lower`` <= the best mu of
    any selection of size k <= ``upper`` = ``mu``; ``sdps`` are the SDPs this row solved.
    """

    k: int
    mu: float
    gamma: NDArray[np.bool_] | None
    lower: float
    upper: float
    proven: bool
    sdps: int
    nodes: int = 0
    synthesis: Any = None

    @property
    def esas(self) -> list[int]:
        """The selection as 1-based ESA numbers."""
        return [] if self.gamma is None else [int(i) + 1 for i in np.flatnonzero(self.gamma)]


@dataclass
class ParetoResult:
    """The front and what it cost."""

    rows: list[ParetoRow]
    alpha: float
    disturbance_model: str
    nodes: int
    sdps: int
    wall_s: float
    proven: bool
    symmetry_order: int
    damaged: tuple[int, ...] = ()
    log: list[str] = field(default_factory=list)


def pareto_front(
    model: Model,
    alpha: float,
    *,
    rho: float,
    u_max: float,
    p_min_eig: float = 1e-7,
    damaged: tuple[int, ...] | list[int] = (),
    progress: Progress | None = None,
    time_limit: float | None = None,
    solver: str = "auto",
    workers: int | None = None,
    scheduler: str | None = None,
) -> ParetoResult:
    """The exact Pareto front of mu against the number of ESAs at decay rate ``alpha``.

    Parameters
    ----------
    model : Model
        The network; its disturbance model decides W(S).
    alpha, rho, u_max, p_min_eig : float
        As for :func:`designer.lmi.solve_mu`.
    damaged : sequence of int
        1-based ESA numbers that are forced off.
    progress : callable (str) -> None, optional
        Told about every SDP and every finished row.
    time_limit : float, optional
        Seconds; the search stops starting SDPs after it, the rows are then partly proven.
    solver : str
        SDP solver for the certified values.
    workers, scheduler
        Where the SDPs run (:class:`designer.parallel.ProblemPool`): ``workers`` local
        processes (default 1: serially) or the Dask cluster at ``scheduler``; each row then
        solves that many SDPs at once.  The front is the serial one.

    Returns
    -------
    ParetoResult
        One row per k = 1..(number of available ESAs).
    """
    t0 = time.perf_counter()
    deadline = None if time_limit is None else t0 + float(time_limit)
    with ProblemPool(scheduler, workers or 1) as pool:
        search = build_search(
            model, alpha, rho=rho, u_max=u_max, p_min_eig=p_min_eig, damaged=tuple(damaged),
            solver=solver, deadline=deadline, progress=progress, pool=pool,
        )
        done = {r.k: r for r in search.front()}
    rows: list[ParetoRow] = []
    for k in range(1, model.n_u + 1):
        r = done.get(k)
        if r is None:
            if k > search.allowed.bit_count():
                continue
            # not reached: the memo still bounds it, and may hold a selection of this size
            r = search.unsearched_row(k)
        best = r.best
        rows.append(ParetoRow(
            k=k, mu=best.mu if best else math.inf,
            gamma=mask_to_gamma(best.inputs, model.n_u) if best else None,
            lower=(best.mu if (r.proven and best) else r.lower),
            upper=best.mu if best else math.inf,
            proven=r.proven, sdps=r.sdps, nodes=r.nodes,
            synthesis=best.synthesis if best else None,
        ))
        if progress is not None:
            progress(f"k = {k}: " + format_row(rows[-1]))
    return ParetoResult(
        rows=rows, alpha=float(alpha), disturbance_model=model.disturbance_model,
        nodes=search.nodes, sdps=search.sdps, wall_s=time.perf_counter() - t0,
        proven=all(r.proven for r in rows), symmetry_order=search.group.order,
        damaged=tuple(int(e) for e in damaged), log=list(search.log),
    )


def format_row(row: ParetoRow) -> str:
    """One line: k, mu, mu^2, bounds and the selection."""
    sel = "{" + ",".join(str(e) for e in row.esas) + "}" if row.gamma is not None else "-"
    state = "proven" if row.proven else f"open, lower {row.lower:.4f}"
    return f"mu = {row.mu:.4f}  mu^2 = {row.mu ** 2:.4f}  {sel}  ({state}, {row.sdps} SDPs)"


def format_pareto(result: ParetoResult) -> str:
    """The front as a plain-text table (the CLI prints it)."""
    head = (f"Pareto front at alpha = {result.alpha:g}, disturbance model "
            f"{result.disturbance_model!r}" + (f", damaged {list(result.damaged)}"
                                               if result.damaged else ""))
    lines = [head, f"{'k':>3} {'mu':>9} {'mu^2':>9} {'lower':>9} {'proven':>6} {'SDPs':>5}  ESAs"]
    for r in result.rows:
        sel = "{" + ",".join(str(e) for e in r.esas) + "}" if r.gamma is not None else "-"
        lines.append(f"{r.k:>3} {r.mu:>9.5f} {r.mu ** 2:>9.5f} {r.lower:>9.5f} "
                     f"{'yes' if r.proven else 'no':>6} {r.sdps:>5}  {sel}")
    gaps = [r.upper - r.lower for r in result.rows if math.isfinite(r.upper)]
    lines.append(f"total: {result.sdps} SDPs, {result.nodes} nodes, {result.wall_s:.1f} s, "
                 f"symmetry group of order {result.symmetry_order}, "
                 + ("every row proven" if result.proven else
                    f"NOT every row proven (largest gap {max(gaps, default=math.inf):.4g})"))
    return "\n".join(lines)


def _ranges(esas: list[int]) -> str:
    """{1,3,4,5,9} as "{1,3-5,9}"."""
    parts: list[str] = []
    for e in esas:
        if parts and parts[-1].split("-")[-1] == str(e - 1):
            parts[-1] = parts[-1].split("-")[0] + f"-{e}"
        else:
            parts.append(str(e))
    return "{" + ",".join(parts) + "}"


def plot_pareto(result: ParetoResult, path: str | Path) -> None:
    """PNG of mu against k with each row's selection labelled (matplotlib, Agg backend).

    Proven rows are filled markers; open rows are hollow, with their lower bound drawn as
    an error bar down to it.
    """
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(7, 4.2))
    ks = [r.k for r in result.rows if math.isfinite(r.mu)]
    mus = [r.mu for r in result.rows if math.isfinite(r.mu)]
    ax.plot(ks, mus, "-", color="0.6", lw=1)
    for r in result.rows:
        if not math.isfinite(r.mu):
            continue
        face = "C0" if r.proven else "white"
        ax.plot([r.k], [r.mu], "o", mfc=face, mec="C0", ms=7)
        if not r.proven and math.isfinite(r.lower):
            ax.errorbar([r.k], [r.mu], yerr=[[max(r.mu - r.lower, 0.0)], [0.0]], color="C0",
                        capsize=3, lw=1)
        # beyond 8 rows horizontal labels overlap (16 ESAs: unreadable): upright, as ranges
        upright = len(result.rows) > 8
        ax.annotate(_ranges(r.esas), (r.k, r.mu), textcoords="offset points",
                    xytext=(0, 8), ha="center", va="bottom", fontsize=7,
                    rotation=90 if upright else 0)
    ax.set_xlabel("number of ESAs on, k")
    ax.set_ylabel("best certified mu")
    ax.set_title(("Exact Pareto front" if result.proven else
                  "Pareto front (hollow: open row, bar down to its lower bound)")
                 + f", alpha = {result.alpha:g}, disturbance {result.disturbance_model}",
                 fontsize=9 if not result.proven else None)
    ax.margins(y=0.25 if len(result.rows) > 8 else 0.1)
    ax.set_xticks(range(1, max([r.k for r in result.rows], default=1) + 1))
    ax.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(Path(path), dpi=120)
    plt.close(fig)
