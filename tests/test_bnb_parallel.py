"""Method C and the Pareto front with SDPs solved in batches: on worker processes and on a Dask
cluster they return the serial search's optimum, bounds and selections.

The batched search on the synthetic oracle of tests/test_designer_bnb.py is checked row by row
against the serial one (many cases, cheap); the real SDP on a 3-ESA chain through a local pool
and a LocalCluster of 2 processes (the distribution itself).
"""

from __future__ import annotations

import math
import time

import numpy as np
import pytest
from dask.distributed import LocalCluster
from test_designer_bnb import CASES, Synthetic

from designer import bnb
from designer.bnb import SelectionSearch, method_c
from designer.certificate import certify
from designer.config import default_config_text, parse_config
from designer.model import build_model
from designer.pareto import format_pareto, pareto_front

# The same SDP solved in another process agrees to the solver's tolerance, not bit for bit
# (measured: 2e-8 relative on mu under load); the selections must be identical.
SOLVER_RTOL = 1e-6


def _rows(rows):
    return [(r.k, None if r.best is None else (r.best.inputs, r.best.mu), r.lower, r.proven)
            for r in rows]


@pytest.mark.parametrize(("n", "seed", "dist", "mirror", "additive"), CASES[::3])
def test_batched_synthetic_search_equals_serial(n, seed, dist, mirror, additive):
    syn = Synthetic(n, seed, mirror=mirror, additive=additive)
    sizes: list[int] = []

    def many(requests):
        sizes.append(len(requests))
        return [syn.evaluate(I, W, b) for I, W, b in requests]

    def search(batch):
        return SelectionSearch(n, syn.evaluate, syn.stabilisable, dist, group=syn.group(mirror),
                               batch=batch, solve_many=many if batch > 1 else None)

    serial = search(1)
    want_front = _rows(serial.front())
    target = sorted(r.best.mu for r in serial.front() if r.best is not None)[1] * 1.0000001
    want_fewest = _rows(search(1).fewest(target)[1])
    want_weighted = search(1).weighted(0.05)
    for batch in (2, 4):
        sizes.clear()
        s = search(batch)
        assert _rows(s.front()) == want_front
        assert max(sizes) > 1  # SDPs really were solved together
        assert _rows(search(batch).fewest(target)[1]) == want_fewest
        row, rows, lower = search(batch).weighted(0.05)
        assert (row.k, row.best.inputs, lower) == (want_weighted[0].k,
                                                   want_weighted[0].best.inputs, want_weighted[2])
        assert _rows(rows) == _rows(want_weighted[1])


def _cfg(extra_design: str = ""):
    text = default_config_text().replace("esas_per_fibre = 8", "esas_per_fibre = 3")
    text = text.replace("[design]\n", "[design]\n" + extra_design)
    return parse_config(text, "chain3")


@pytest.fixture(scope="module")
def serial():
    cfg = _cfg()
    m = build_model(cfg)
    c = method_c(m, cfg)
    front = pareto_front(m, 0.1, rho=cfg.performance.rho, u_max=cfg.performance.u_max_N)
    return m, cfg, c, front


def _same_front(a, b):
    assert a.proven and b.proven
    assert [(r.k, r.esas, r.proven) for r in a.rows] == [(r.k, r.esas, r.proven) for r in b.rows]
    for ra, rb in zip(a.rows, b.rows, strict=True):
        for x, y in ((ra.mu, rb.mu), (ra.lower, rb.lower), (ra.upper, rb.upper)):
            assert x == y or math.isclose(x, y, rel_tol=SOLVER_RTOL)
        if ra.synthesis is not None:
            assert rb.synthesis.certified


def _same_c(a, b):
    assert a.synthesis.inputs.tolist() == b.synthesis.inputs.tolist()
    assert b.synthesis.certified
    for x, y in ((a.synthesis.mu, b.synthesis.mu), (a.lower, b.lower), (a.upper, b.upper)):
        assert math.isclose(x, y, rel_tol=SOLVER_RTOL)
    assert a.gap == b.gap == 0.0
    assert a.details["proven"] and b.details["proven"]
    assert [(r[0], r[3]) for r in a.details["rows"]] == [(r[0], r[3]) for r in b.details["rows"]]


def test_local_pool_equals_serial(serial):
    m, cfg, c, front = serial
    cfg2 = cfg.model_copy(update={"design": cfg.design.model_copy(update={"workers": 2})})
    c2 = method_c(m, cfg2)
    assert c2.details["batch"] == 2 and c.details["batch"] == 1
    _same_c(c, c2)
    f2 = pareto_front(m, 0.1, rho=cfg.performance.rho, u_max=cfg.performance.u_max_N, workers=2)
    _same_front(front, f2)
    assert math.isfinite(f2.rows[-1].mu)


def test_dask_cluster_equals_serial(serial):
    m, cfg, c, front = serial
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True,
                      dashboard_address=None) as cluster:
        addr = cluster.scheduler_address
        cfg2 = cfg.model_copy(update={"design": cfg.design.model_copy(update={"scheduler": addr})})
        c2 = method_c(m, cfg2)
        f2 = pareto_front(m, 0.1, rho=cfg.performance.rho, u_max=cfg.performance.u_max_N,
                          scheduler=addr)
    assert c2.details["batch"] == 2
    _same_c(c, c2)
    _same_front(front, f2)


# ---------------------------------------------------------------- time limits
def _slow_real(monkeypatch, delay: float):
    """The real SDP oracle, each call at least ``delay`` s: a time limit then stops the
    search after a few SDPs whatever the machine's speed."""
    real = bnb.sdp_evaluator
    calls: list[tuple[int, int]] = []

    def factory(*a, **k):
        ev = real(*a, **k)

        def slow(I: int, W: int, bound: bool = False):
            t = time.perf_counter()
            out = ev(I, W, bound)
            calls.append((I, W))
            time.sleep(max(0.0, delay - (time.perf_counter() - t)))
            return out

        return slow

    monkeypatch.setattr(bnb, "sdp_evaluator", factory)
    return calls


def _recertified(model, gamma, syn, alpha, cfg):
    """The certificate recomputed from the returned P and K alone."""
    g = np.asarray(gamma, dtype=bool)
    w = g if model.disturbance_model == "actuator" else np.ones_like(g)
    cert = certify(model, g, w, alpha, syn.P, syn.K, rho=cfg.performance.rho,
                   u_max=cfg.performance.u_max_N)
    assert cert.certified, cert.reason
    assert cert.mu == pytest.approx(syn.mu, rel=1e-9)
    return cert.mu


def test_time_limited_method_c_returns_a_certified_selection(monkeypatch):
    """6-ESA chain stopped after ~3 SDPs: the best selection so far, certified, with the
    bounds and the gap reached; the fewest-ESAs answer k = 1 holds (nothing is smaller)."""
    cfg = parse_config(default_config_text().replace("esas_per_fibre = 8", "esas_per_fibre = 6"),
                       "chain6")
    m = build_model(cfg)
    calls = _slow_real(monkeypatch, 0.4)
    res = method_c(m, cfg, time_limit=1.0)
    d = res.details
    assert not d["proven"] and d["sdps"] == len(calls) and 1 <= d["sdps"] <= 6
    assert d["nodes"] >= d["sdps"] and d["wall_s"] >= 1.0
    assert int(res.synthesis.inputs.sum()) == 1
    mu = _recertified(m, res.synthesis.inputs, res.synthesis, 0.1, cfg)
    assert mu ** 2 <= 0.4
    assert d["lower"] <= d["upper"] == pytest.approx(mu, rel=1e-12)
    assert d["gap"] == pytest.approx(d["upper"] - d["lower"]) and d["gap"] > 0
    # the root SDP (every ESA on) solved first: its dual bounds every singleton, so the
    # lower bound is not the trivial 0 even though no node bound was reached
    assert d["lower"] > 0.3 * d["upper"]


def test_time_limited_front_rows_are_certified_and_bounded(monkeypatch):
    cfg = parse_config(default_config_text().replace("esas_per_fibre = 8", "esas_per_fibre = 5"),
                       "chain5")
    m = build_model(cfg)
    calls = _slow_real(monkeypatch, 0.3)
    res = pareto_front(m, 0.1, rho=cfg.performance.rho, u_max=cfg.performance.u_max_N,
                       time_limit=1.5)
    assert not res.proven and res.sdps == len(calls) and 1 <= res.sdps <= 8
    assert [r.k for r in res.rows] == [1, 2, 3, 4, 5]
    found = [r for r in res.rows if r.gamma is not None]
    assert found
    for r in res.rows:
        assert r.lower <= r.upper
        if r.gamma is not None:
            assert int(r.gamma.sum()) == r.k
            assert _recertified(m, r.gamma, r.synthesis, 0.1, cfg) == pytest.approx(r.mu)
    assert "NOT every row proven" in format_pareto(res)


def test_pareto_cli_checks_workers_and_scheduler(capsys):
    from designer.cli import main

    assert main(["pareto", "--workers", "0"]) == 2
    assert "--workers 0" in capsys.readouterr().err
    assert main(["pareto", "--scheduler", "localhost:8786"]) == 2
    assert "tcp://HOST:PORT" in capsys.readouterr().err


def test_unreachable_scheduler_is_a_user_error(monkeypatch):
    from designer import parallel
    from designer.exceptions import ExoUserError

    monkeypatch.setattr(parallel, "CONNECT_TIMEOUT", "1s")
    with pytest.raises(ExoUserError, match=r"--scheduler tcp://127\.0\.0\.1:9: no Dask"):
        parallel.map_problems(abs, [1, -2], scheduler="tcp://127.0.0.1:9")
