"""Method B: the SCA relaxation is a restriction of the relaxed problem, and slicing returns
a certified binary selection that never uses a damaged ESA."""

from __future__ import annotations

import json

import numpy as np
import pytest

from designer.config import parse_config
from designer.lmi import synthesize
from designer.model import build_model
from designer.sca import method_b, sca_relaxation

ALPHA = 0.104


def chain_cfg(esas: int = 3, extra_design: str = "", periods: str = ""):
    text = f"""
[network]
esas_per_fibre = {esas}
[design]
alpha = {ALPHA}
sca_max_iter = 3
target_mu2 = 0.4
{extra_design}
[periods]
{periods}
"""
    return parse_config(text, "test")


def test_sca_iterates_are_feasible_for_the_bilinear_relaxation_and_descend():
    cfg = chain_cfg(3)
    model = build_model(cfg)
    allowed = np.ones(3, dtype=bool)
    rho, u_max = cfg.performance.rho, cfg.performance.u_max_N
    start = synthesize(model, allowed, ALPHA, rho=rho, u_max=u_max)
    res = sca_relaxation(model, ALPHA, start, allowed, weight=0.0, max_iter=3, tol=1e-9,
                         rho=rho, u_max=u_max)
    assert len(res.history) == 3
    # each subproblem restricts the relaxation and contains the previous point: L_k descends,
    # and starts no higher than the binary full-actuation value mu^2
    assert res.history[0] <= start.mu2 * (1 + 1e-6)
    assert all(b <= a * (1 + 1e-6) for a, b in zip(res.history, res.history[1:], strict=False))
    # the last iterate satisfies the true bilinear LMIs (not only their convexification)
    t = model.state_scaling()
    Az = model.A * t[None, :] / t[:, None]
    Bz = model.Bu / t[:, None]
    Cz = model.C * t[None, :]
    P, Y, G = res.P, res.Y, np.diag(res.gamma)
    assert P is not None and Y is not None
    M = Az @ P + P @ Az.T + ALPHA * P - Bz @ G @ Y - Y.T @ G @ Bz.T
    Bd = Bz @ G
    decay = np.block([[M, Bd], [Bd.T, -ALPHA * np.eye(3)]])
    assert np.linalg.eigvalsh(0.5 * (decay + decay.T))[-1] <= 1e-6 * np.linalg.norm(decay, 2)
    Gp = Cz @ P - model.D @ G @ Y
    out = np.block([[P, Gp.T], [Gp, res.mu2 * np.eye(Cz.shape[0])]])
    assert np.linalg.eigvalsh(0.5 * (out + out.T))[0] >= -1e-6 * np.linalg.norm(out, 2)
    assert np.all((res.gamma >= -1e-9) & (res.gamma <= 1 + 1e-9))


def test_method_b_returns_a_certified_binary_selection():
    cfg = chain_cfg(3)
    model = build_model(cfg)
    r = method_b(model, cfg)
    s = r.synthesis
    assert s.certified, s.reason
    assert s.inputs.dtype == bool and s.inputs.any()
    assert s.mu2 <= 0.4
    assert r.upper == pytest.approx(s.mu)
    assert r.details["U_star"] == pytest.approx(s.mu2)
    assert r.details["lower_is_certified"] is False
    # the recovered selection is the shortest certified prefix of the ranking
    ranking = r.details["ranking"]
    k = int(s.inputs.sum())
    assert sorted(np.flatnonzero(s.inputs) + 1) == sorted(ranking[:k])
    half = r.details["half_rule"]
    assert half["gamma"] == [int(v >= 0.5) for v in r.details["relaxed_gamma"]]
    # eigenvalue check of the returned gain: u = -K x stabilises
    assert np.linalg.eigvals(model.A - model.Bu @ s.K).real.max() < 0
    # details go into design.json, which is strict JSON
    json.dumps(r.details, allow_nan=False)


def test_method_b_never_selects_a_damaged_esa():
    cfg = chain_cfg(3, periods="damaged = [1]")
    model = build_model(cfg)
    r = method_b(model, cfg)
    assert not r.synthesis.inputs[0]
    assert r.details["relaxed_gamma"][0] == pytest.approx(0.0, abs=1e-7)
    assert 1 not in r.details["ranking"]
    assert r.synthesis.certified


def test_direct_conic_subproblem_matches_the_cvxpy_statement():
    cfg = chain_cfg(2)
    model = build_model(cfg)
    allowed = np.ones(2, dtype=bool)
    rho, u_max = cfg.performance.rho, cfg.performance.u_max_N
    start = synthesize(model, allowed, ALPHA, rho=rho, u_max=u_max)
    common = {"weight": 0.01, "max_iter": 1, "tol": 1e-9, "rho": rho, "u_max": u_max}
    direct = sca_relaxation(model, ALPHA, start, allowed, solver="CVXOPT", **common)
    # the reference is CVXOPT through cvxpy: Clarabel stops short on this subproblem (measured
    # 0.0103 against 0.00574 here, and L rising between SCA steps on a 3-ESA chain)
    ref = sca_relaxation(model, ALPHA, start, allowed, solver="CVXPY-CVXOPT", **common)
    assert direct.records[0].solver == "CVXOPT" and ref.records[0].solver == "CVXPY-CVXOPT"
    assert len(direct.history) == len(ref.history) == 1
    assert direct.history[0] == pytest.approx(ref.history[0], rel=1e-3)
    assert np.allclose(direct.gamma, ref.gamma, atol=1e-3)
