"""The alpha search's grid on worker processes and on a Dask cluster equals the serial one."""

from __future__ import annotations

import numpy as np
import pytest
from dask.distributed import LocalCluster

from designer.alpha import alpha_search
from designer.config import default_config_text, parse_config
from designer.exceptions import ExoUserError
from designer.model import build_model


@pytest.fixture(scope="module")
def small():
    cfg = parse_config(default_config_text().replace("esas_per_fibre = 8", "esas_per_fibre = 3"),
                       "small")
    return build_model(cfg), cfg


def _search(model, cfg, **kw):
    return alpha_search(model, np.ones(model.n_u, dtype=bool), alpha_min=0.01, alpha_max=0.3,
                        points=5, rho=cfg.performance.rho, u_max=cfg.performance.u_max_N,
                        refine_iter=0, **kw)


def test_grid_on_local_workers_and_dask_equals_serial(small):
    model, cfg = small
    serial = _search(model, cfg, workers=1)
    pool = _search(model, cfg, workers=2)
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster:
        dask = _search(model, cfg, scheduler=cluster.scheduler_address)
    # The same SDPs in other processes agree to ~1e-8 (BLAS results depend on the alignment of
    # the data), and where the input bound is barely active that decides whether the input
    # LMI is added: then K differs by percent while mu stays equal to the solver's tolerance.
    # So the answer (every mu, the alpha chosen, a certified gain) is compared, not K.
    for other in (pool, dask):
        assert [a for a, _ in other.curve] == [a for a, _ in serial.curve]
        assert np.allclose([m for _, m in other.curve], [m for _, m in serial.curve], rtol=1e-5)
        assert other.best.alpha == serial.best.alpha
        assert other.best.certified
        assert other.best.mu == pytest.approx(serial.best.mu, rel=1e-5)


def test_a_malformed_scheduler_is_a_user_error(small):
    model, cfg = small
    with pytest.raises(ExoUserError, match="tcp://HOST:PORT"):
        _search(model, cfg, scheduler="localhost:8786")
