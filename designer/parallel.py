"""Run many independent SDPs (an alpha sweep, a set of selections, B&B node relaxations) at once.

Locally by default, on the machine's cores through :mod:`concurrent.futures` processes, and on
a Dask cluster when the user names its scheduler (``tcp://HOST:PORT``).  No scheduling of our
own: both back ends are the libraries', and results always come back in the order of the
items, so a distributed run returns exactly what the serial one would.

Why processes and one BLAS thread per worker: each SDP is dominated by dense linear algebra;
several multi-threaded BLAS calls on the same cores only fight, whereas independent problems
on separate cores scale.

Why a pool that stays open (:class:`ProblemPool`): a branch and bound maps many small batches
(one SDP per worker each); spawning processes, importing the solver stack or connecting to the
scheduler per batch would cost about as much as the SDPs themselves.
"""

from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import dataclass
from multiprocessing import get_context
from types import TracebackType
from typing import Any, TypeVar

import numpy as np

from designer.exceptions import ExoUserError
from designer.lmi import Synthesis
from designer.model import Model

__all__ = [
    "ProblemPool",
    "SynthesisTask",
    "check_scheduler",
    "map_problems",
    "run_synthesis",
    "sweep_alpha",
]

T = TypeVar("T")
R = TypeVar("R")

_THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
# How long to try reaching a scheduler before calling its address a mistake.
CONNECT_TIMEOUT = "20s"


def check_scheduler(address: str) -> None:
    """Refuse, as a user error, anything that is not a Dask scheduler address."""
    if not address.startswith(("tcp://", "tls://", "inproc://", "ucx://")):
        raise ExoUserError(
            f"--scheduler: {address!r} is not a Dask scheduler address; give it as "
            "tcp://HOST:PORT (the address `dask scheduler` prints)"
        )


def _spawn_pool(workers: int) -> ProcessPoolExecutor:
    saved = {k: os.environ.get(k) for k in _THREAD_VARS}
    try:
        for k in _THREAD_VARS:
            os.environ[k] = "1"  # inherited by the spawned workers
        pool = ProcessPoolExecutor(max_workers=workers, mp_context=get_context("spawn"))
        # spawn the workers now, while the variables are set (the executor starts them lazily)
        list(pool.map(abs, range(workers)))
        return pool
    finally:
        for k, v in saved.items():
            if v is None:
                os.environ.pop(k, None)
            else:
                os.environ[k] = v


class ProblemPool:
    """Workers that stay open across many :meth:`map` calls (a context manager).

    Parameters
    ----------
    scheduler : str, optional
        A Dask scheduler address (``tcp://HOST:PORT``): run on that cluster.  None: run on
        this machine.
    workers : int, optional
        Local worker processes (default: the number of cores); 1 runs serially in this
        process.  Ignored with a scheduler, whose cluster decides.

    ``size`` is how many problems run at once: ``workers`` locally, the cluster's worker
    threads with a scheduler.  Workers start on the first map of more than one item.

    Raises
    ------
    ExoUserError
        A malformed scheduler address or a worker count below 1.
    """

    def __init__(self, scheduler: str | None = None, workers: int | None = None) -> None:
        if scheduler is not None:
            check_scheduler(scheduler)
        n = (os.cpu_count() or 1) if workers is None else workers
        if scheduler is None and n < 1:
            raise ExoUserError(f"workers must be at least 1, got {workers}")
        self.scheduler = scheduler
        self.workers = n
        self._pool: ProcessPoolExecutor | None = None
        self._client: Any = None

    @property
    def size(self) -> int:
        """Problems run at once."""
        if self.scheduler is None:
            return self.workers
        return max(1, sum(self._dask().nthreads().values()))

    def _dask(self) -> Any:
        if self._client is None:
            from dask.distributed import Client

            try:
                self._client = Client(self.scheduler, timeout=CONNECT_TIMEOUT)
            except OSError as exc:
                raise ExoUserError(
                    f"--scheduler {self.scheduler}: no Dask scheduler answers there ({exc}); "
                    "start one (`dask scheduler`, then `dask worker ADDRESS` on each machine) "
                    "or give its address"
                ) from None
        return self._client

    def map(self, fn: Callable[[T], R], items: Iterable[T]) -> list[R]:
        """``[fn(item) for item in items]``, in parallel, in the items' order.

        ``fn`` must be a picklable (module-level) function and every item picklable.
        """
        work = list(items)
        if self.scheduler is not None:
            client = self._dask()
            return list(client.gather(client.map(fn, work, pure=False)))
        if self.workers == 1 or len(work) <= 1:
            return [fn(item) for item in work]
        if self._pool is None:
            self._pool = _spawn_pool(self.workers)
        return list(self._pool.map(fn, work))

    def close(self) -> None:
        """Stop the local workers and disconnect from the cluster."""
        if self._pool is not None:
            self._pool.shutdown()
            self._pool = None
        if self._client is not None:
            self._client.close()
            self._client = None

    def __enter__(self) -> ProblemPool:
        return self

    def __exit__(self, exc_type: type[BaseException] | None, exc: BaseException | None,
                 tb: TracebackType | None) -> None:
        self.close()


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
        Local worker processes (default: the number of cores, at most one per item); 1 runs
        serially in this process.  Ignored with a scheduler, whose cluster decides.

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
    if workers is not None and workers < 1:
        raise ExoUserError(f"workers must be at least 1, got {workers}")
    n = (os.cpu_count() or 1) if workers is None else workers
    with ProblemPool(scheduler, max(1, min(n, len(work)))) as pool:
        return pool.map(fn, work)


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
