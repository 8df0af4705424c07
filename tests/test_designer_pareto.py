"""`exo pareto`'s engine: the exact front against brute force, the time limit, the plot."""

from __future__ import annotations

import itertools
import math
import time

import numpy as np
import pytest

from designer import bnb
from designer.bnb import REL_TOL, Evaluation, mask_to_gamma, sdp_evaluator
from designer.config import default_config_text, parse_config
from designer.model import build_model, is_stabilisable
from designer.pareto import format_pareto, pareto_front, plot_pareto

RHO, UMAX, ALPHA = 2.8284, 250.0, 0.1


def _model(fibres: int, per: int, dist: str = "actuator"):
    text = default_config_text()
    text = text.replace("fibres = 1", f"fibres = {fibres}")
    text = text.replace("esas_per_fibre = 8", f"esas_per_fibre = {per}")
    text = text.replace('disturbance_model = "actuator"', f'disturbance_model = "{dist}"')
    return build_model(parse_config(text))


def test_front_equals_brute_force_two_fibres(monkeypatch):
    """2 fibres of 2 ESAs: no single ESA is stabilisable, so row 1 is empty; every other row
    is the enumerated optimum, and the damaged ESA is never used."""
    m = _model(2, 2)
    real = sdp_evaluator(m, ALPHA, rho=RHO, u_max=UMAX)
    memo: dict[tuple[int, int], Evaluation] = {}

    def cached(I: int, W: int, bound: bool = False) -> Evaluation:
        if (I, W) not in memo or (bound and memo[(I, W)].z is None):
            memo[(I, W)] = real(I, W, bound)
        return memo[(I, W)]

    monkeypatch.setattr(bnb, "sdp_evaluator", lambda *a, **k: cached)
    for damaged in ((), (4,)):
        allowed = 0b1111 & ~(sum(1 << (e - 1) for e in damaged))
        res = pareto_front(m, ALPHA, rho=RHO, u_max=UMAX, damaged=damaged)
        assert res.proven
        assert [r.k for r in res.rows] == list(range(1, allowed.bit_count() + 1))
        for r in res.rows:
            vals = [cached(S, S).mu for c in itertools.combinations(range(4), r.k)
                    if not (S := sum(1 << i for i in c)) & ~allowed]
            best = min(vals)
            if math.isfinite(best):
                assert r.gamma is not None and r.synthesis.certified
                assert math.isclose(r.mu, best, rel_tol=1e-6)
                assert r.lower == r.upper == r.mu
                for e in damaged:
                    assert not r.gamma[e - 1]
            else:
                assert r.gamma is None and r.mu == math.inf
        assert res.rows[0].gamma is None  # one ESA cannot control its fibre's other mode
        text = format_pareto(res)
        assert "every row proven" in text


class _Slow:
    """An exact synthetic value (monotone, additive dual) that takes a while per call."""

    def __init__(self, n: int) -> None:
        rng = np.random.default_rng(3)
        self.n = n
        self.a = rng.uniform(0.5, 2.0, n)
        self.c = rng.uniform(0.1, 2.0, (n, n))
        self.calls = 0

    def value(self, I: int, W: int) -> float:
        g, w = mask_to_gamma(I, self.n), mask_to_gamma(W, self.n)
        if not g.any():
            return math.inf
        t = self.a / (1.0 + self.c[g].sum(axis=0))
        return math.sqrt(float(t[w].sum()))

    def __call__(self, I: int, W: int, bound: bool = False) -> Evaluation:
        self.calls += 1
        time.sleep(0.02)
        mu = self.value(I, W)
        g = mask_to_gamma(I, self.n)
        z = self.a / (1.0 + self.c[g].sum(axis=0)) / mu**2
        return Evaluation(I, W, mu, mu * (1 - REL_TOL), True, z, None)


def test_time_limit_gives_certified_rows_and_bounds(monkeypatch):
    m = _model(1, 8)
    slow = _Slow(8)
    monkeypatch.setattr(bnb, "sdp_evaluator", lambda *a, **k: slow)
    res = pareto_front(m, ALPHA, rho=RHO, u_max=UMAX, time_limit=0.5)
    assert not res.proven
    assert len(res.rows) == 8
    assert res.sdps == slow.calls and 0 < res.sdps < 60
    for r in res.rows:
        true = min(slow.value(S, S) for c in itertools.combinations(range(8), r.k)
                   if (S := sum(1 << i for i in c)))
        assert r.lower <= true * (1 + 1e-9)
        if r.gamma is not None:
            S = int(sum(1 << i for i in np.flatnonzero(r.gamma)))
            assert r.mu == pytest.approx(slow.value(S, S))
            assert true <= r.mu * (1 + 1e-9)
    assert any(not r.proven for r in res.rows)
    assert any(r.proven for r in res.rows)
    # the row of one selection (every ESA) is settled by the root SDP the search starts with
    assert res.rows[-1].proven and res.rows[-1].lower == res.rows[-1].mu


def test_zero_time_limit_solves_nothing():
    m = _model(1, 4)
    res = pareto_front(m, ALPHA, rho=RHO, u_max=UMAX, time_limit=0.0)
    assert res.sdps == 0 and not res.proven
    assert all(r.gamma is None and r.lower <= r.upper for r in res.rows)


def test_plot_writes_png(tmp_path, monkeypatch):
    m = _model(1, 8)
    slow = _Slow(8)
    monkeypatch.setattr(bnb, "sdp_evaluator", lambda *a, **k: slow)
    res = pareto_front(m, ALPHA, rho=RHO, u_max=UMAX, time_limit=0.3)
    out = tmp_path / "front.png"
    plot_pareto(res, out)
    data = out.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000
    assert is_stabilisable(m.A, m.Bu)


def test_bad_damaged_lists_are_user_errors():
    from designer.exceptions import ExoUserError, InfeasibleDesign

    m = _model(1, 4)
    with pytest.raises(ExoUserError, match=r"ESA 9.*1\.\.4"):
        pareto_front(m, ALPHA, rho=RHO, u_max=UMAX, damaged=(9,))
    with pytest.raises(InfeasibleDesign, match="every ESA"):
        pareto_front(m, ALPHA, rho=RHO, u_max=UMAX, damaged=(1, 2, 3, 4))
