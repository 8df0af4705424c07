"""designer.parallel: a Dask cluster and the local pool return exactly what the serial map does."""

from __future__ import annotations

import numpy as np
import pytest
from dask.distributed import LocalCluster

from designer.config import default_config_text, parse_config
from designer.exceptions import ExoUserError
from designer.model import build_model
from designer.parallel import SynthesisTask, map_problems, run_synthesis, sweep_alpha

ALPHAS = [0.05, 0.1, 0.2]


def _small_model():
    text = default_config_text().replace("esas_per_fibre = 8", "esas_per_fibre = 2")
    return build_model(parse_config(text))


@pytest.fixture(scope="module")
def cluster():
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as c:
        yield c


def _summary(results):
    return [(r.alpha, r.mu, r.certified) for r in results], [r.K for r in results]


def test_alpha_sweep_on_dask_equals_serial(cluster):
    model = _small_model()
    g = np.ones(model.n_u, dtype=bool)
    serial = sweep_alpha(model, g, g, ALPHAS, rho=2.8284, u_max=250.0, workers=1)
    dist = sweep_alpha(model, g, g, ALPHAS, rho=2.8284, u_max=250.0,
                       scheduler=cluster.scheduler_address)
    (s_rows, s_K), (d_rows, d_K) = _summary(serial), _summary(dist)
    assert [r[0] for r in d_rows] == ALPHAS  # order kept
    assert all(r[2] for r in s_rows) and all(r[2] for r in d_rows)
    np.testing.assert_allclose([r[1] for r in d_rows], [r[1] for r in s_rows], rtol=1e-9)
    for a, b in zip(s_K, d_K, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-7, atol=1e-9 * np.abs(a).max())
    # mu(alpha) is not constant: the sweep really solved different problems
    assert len({round(r[1], 6) for r in s_rows}) == len(ALPHAS)


def test_selection_set_on_dask_and_local_pool_equal_serial(cluster):
    model = _small_model()
    sels = [(True, True), (True, False), (False, True)]
    tasks = [SynthesisTask(model, s, s, 0.1, 2.8284, 250.0) for s in sels]
    serial = map_problems(run_synthesis, tasks, workers=1)
    dist = map_problems(run_synthesis, tasks, scheduler=cluster.scheduler_address)
    local = map_problems(run_synthesis, tasks, workers=2)
    for other in (dist, local):
        assert [tuple(r.inputs) for r in other] == sels
        np.testing.assert_allclose([r.mu for r in other], [r.mu for r in serial], rtol=1e-9)
        assert [r.certified for r in other] == [r.certified for r in serial]


def test_bad_scheduler_address_is_a_user_error():
    with pytest.raises(ExoUserError, match="tcp://HOST:PORT"):
        map_problems(abs, [1, -2], scheduler="localhost:8786")
    with pytest.raises(ExoUserError, match="at least 1"):
        map_problems(abs, [1, -2], workers=0)
