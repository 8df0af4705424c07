"""Run many independent SDPs (an alpha sweep, a set of selections, B&B node relaxations) at once.

Locally by default, on the machine's cores through :mod:`concurrent.futures` processes, and on
a Dask cluster when the user names its scheduler (``tcp://HOST:PORT``).  No scheduling of our
own: both back ends are the libraries', and results always come back in the order of the
items, so a distributed run returns exactly what the serial one would.

Why processes and one BLAS thread per worker: each SDP is dominated by dense linear algebra;
several multi-threaded BLAS calls on the same cores only fight, whereas independent problems
on separate cores scale.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from multiprocessing import get_context
from typing import Any, TypeVar

import numpy as np

from designer.exceptions import ExoUserError
from designer.lmi import Synthesis
from designer.model import Model

__all__ = ["SynthesisTask", "check_scheduler", "map_problems", "run_synthesis", "sweep_alpha"]

T = TypeVar("T")
R = TypeVar("R")

_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")


def check_scheduler(address: str) -> None:
    """Refuse, as a user error, anything that is not a Dask scheduler address."""
    if not address.startswith(("tcp://", "tls://", "inproc://", "ucx://")):
        raise ExoUserError(
            f"--scheduler: {address!r} is not a Dask scheduler address; give it as "
            "tcp://HOST:PORT (the address `dask scheduler` prints)"
        )


def _map_dask(fn: Callable[[T], R], items: list[T], address: str) -> list[R]:
    from dask.distributed import Client

    with Client(address, timeout="30s") as client:
        futures = client.map(fn, items, pure=False)
        return list(client.gather(futures))


def _map_local(fn: Callable[[T], R], items: list[T], workers: int) -> list[R]:
    saved = {k: os.environ.get(k) for k in _THREAD_VARS}
    try:
        for k in _THREAD_VARS:
            os.environ[k] = "1"  # inherited by the spawned workers
        with ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn")) as pool:
            return list(pool.map(fn, items))
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


def map_problems(
    fn: Callable[[T], R],
    items: Iterable[T],
    *,
    scheduler: str | None = None,
    workers: int | None = None,
) -> list[R]:
    """``[fn(item) for item in items]``, computed in parallel, in the items' order.

    Parameters
    ----------
    fn : callable
        A picklable (module-level) function of one item.
    items : iterable
        The problems, each picklable.
    scheduler : str, optional
        A Dask scheduler address (``tcp://HOST:PORT``): run on that cluster.  None: run on
        this machine.
    workers : int, optional
        Local worker processes (default: the number of cores); 1 runs serially in this
        process.  Ignored with a scheduler, whose cluster decides.

    Returns
    -------
    list
        One result per item, in order.

    Raises
    ------
    ExoUserError
        A malformed scheduler address or a worker count below 1.
    """
    work = list(items)
    if scheduler is not None:
        check_scheduler(scheduler)
        return _map_dask(fn, work, scheduler)
    n = (os.cpu_count() or 1) if workers is None else workers
    if n < 1:
        raise ExoUserError(f"workers must be at least 1, got {workers}")
    if n == 1 or len(work) <= 1:
        return [fn(item) for item in work]
    return _map_local(fn, work, min(n, len(work)))


@dataclass(frozen=True)
class SynthesisTask:
    """One SDP for :func:`run_synthesis`: a selection at a decay rate on a model."""

    model: Model
    inputs: tuple[bool, ...]
    disturbed: tuple[bool, ...]
    alpha: float
    rho: float
    u_max: float
    p_min_eig: float = 1e-7
    structured: bool = True


def run_synthesis(task: SynthesisTask) -> Synthesis:
    """Solve one task with the structured solver (or the generic one): a picklable worker."""
    kwargs: dict[str, Any] = {"rho": task.rho, "u_max": task.u_max,
                              "p_min_eig": task.p_min_eig}
    g, w = np.array(task.inputs), np.array(task.disturbed)
    if task.structured:
        from designer.structured import solve_mu_structured

        return solve_mu_structured(task.model, g, w, task.alpha, **kwargs)
    from designer.lmi import solve_mu

    return solve_mu(task.model, g, w, task.alpha, **kwargs)


def sweep_alpha(
    model: Model,
    inputs: Sequence[bool],
    disturbed: Sequence[bool],
    alphas: Sequence[float],
    *,
    rho: float,
    u_max: float,
    scheduler: str | None = None,
    workers: int | None = None,
) -> list[Synthesis]:
    """mu(alpha) for one selection: one certified SDP per alpha, spread over the workers."""
    tasks = [SynthesisTask(model, tuple(bool(v) for v in inputs),
                           tuple(bool(v) for v in disturbed), float(a), rho, u_max)
             for a in alphas]
    return map_problems(run_synthesis, tasks, scheduler=scheduler, workers=workers)
