"""The synthesis engine: certificate arithmetic, signs, agreement with a generic formulation,
stabilisability, the input LMI's drop-and-check, the alpha search and method A."""

from __future__ import annotations

import cvxpy as cp
import numpy as np
import pytest

from designer.certificate import certify
from designer.config import parse_config
from designer.exceptions import DesignDimension, ExoUserError
from designer.lmi import solve_mu, synthesize
from designer.model import Model, build_model

RHO = 2.8284
U_MAX = 250.0


def small_model(esas: int = 2, fibres: int = 1, extra: str = "", disturbance: str = "actuator"):
    text = f"""
[network]
fibres = {fibres}
esas_per_fibre = {esas}
{extra}
[performance]
disturbance_model = "{disturbance}"
"""
    return build_model(parse_config(text, "test"))


def diagonal_model(b: np.ndarray, bd: np.ndarray, c: np.ndarray, d: float) -> Model:
    """x' = diag(-1, -2) x + b u + bd w, p = c x + d u; unit scaling (m = k = 1)."""
    return Model(
        A=np.diag([-1.0, -2.0]), Bu=b.reshape(2, 1), Bd_all=bd.reshape(2, 1),
        C=c.reshape(1, 2), D=np.array([[d]]), n_mass=1, disturbance_model="actuator",
        mass_kg=1.0, stiffness_scale=1.0,
    )


def test_certificate_matches_hand_computation():
    # P diagonal, K = [0, k]: Acl = diag(-1, -2 - k), M = diag((alpha - 2) p1, (alpha - 4 - 2k) p2)
    b1, b2, c1, c2, d, k, p1, p2, alpha = 0.5, 1.5, 0.7, 0.3, 0.2, 1.0, 2.0, 0.5, 0.4
    model = diagonal_model(np.array([0.0, 1.0]), np.array([b1, b2]), np.array([c1, c2]), d)
    P = np.diag([p1, p2])
    K = np.array([[0.0, k]])
    cert = certify(model, [1], [1], alpha, P, K, rho=1.0, u_max=10.0)
    mu0 = (b1**2 / ((2 - alpha) * p1) + b2**2 / ((4 + 2 * k - alpha) * p2)) / alpha
    mu1 = c1**2 * p1 + (c2 - d * k) ** 2 * p2
    assert cert.mu0 == pytest.approx(mu0, rel=1e-12)
    assert cert.mu1 == pytest.approx(mu1, rel=1e-12)
    assert cert.mu == pytest.approx(np.sqrt(mu0 * mu1), rel=1e-12)
    assert cert.input_ratio == pytest.approx(np.sqrt(mu0 * k**2 * p2) / 10.0, rel=1e-12)
    assert cert.certified, cert.reason
    assert cert.lmi_max_eig["p_min"] == pytest.approx(p2)
    assert cert.max_real_eig == pytest.approx(-1.0)
    # the constants are the smallest ones: the LMIs sit on their boundary
    assert abs(cert.lmi_max_eig["decay"]) < 1e-12
    assert abs(cert.lmi_max_eig["output"]) < 1e-12
    # a u_max below the worst-case input is caught by the input check
    tight = certify(model, [1], [1], alpha, P, K, rho=1.0, u_max=0.5 * 10.0 * cert.input_ratio)
    assert not tight.certified and tight.input_ratio == pytest.approx(2.0)
    assert "input" in tight.reason


def test_certificate_rejects_alpha_beyond_the_decay_rate():
    model = diagonal_model(np.array([0.0, 1.0]), np.array([1.0, 1.0]), np.array([1.0, 0.0]), 0.0)
    # Acl = diag(-1, -2): no P certifies a decay rate alpha > 2 (M has (alpha - 2) p1 > 0)
    cert = certify(model, [1], [1], 2.5, np.eye(2), np.zeros((1, 2)), rho=1.0, u_max=1.0)
    assert not cert.certified and cert.mu == np.inf
    assert "not < 0" in cert.reason
    indefinite = certify(model, [1], [1], 0.1, np.diag([1.0, -1.0]), np.zeros((1, 2)), rho=1.0,
                         u_max=1.0)
    assert not indefinite.certified and indefinite.reason == "P is not > 0"
    assert indefinite.lmi_max_eig["p_min"] == pytest.approx(-1.0)
    with pytest.raises(DesignDimension, match="P must be 2 x 2"):
        certify(model, [1], [1], 0.1, np.eye(3), np.zeros((1, 2)), rho=1.0, u_max=1.0)


def test_signs_u_minus_Kx_is_stabilising():
    model = small_model(2)
    syn = synthesize(model, [1, 1], 0.1, rho=RHO, u_max=U_MAX)
    assert syn.certified, syn.reason
    eig_cl = np.linalg.eigvals(model.A - model.Bu @ syn.K)
    assert eig_cl.real.max() < -0.05  # decay alpha certified: Re <= -alpha/2
    # the opposite sign convention (u = +K x) must not pass
    flipped = certify(model, [1, 1], [1, 1], 0.1, syn.P, -syn.K, rho=RHO, u_max=U_MAX)
    assert not flipped.certified
    assert np.allclose(syn.Y, syn.K @ syn.P, atol=1e-9 * np.abs(syn.Y).max())
    assert syn.mu == pytest.approx(np.sqrt(syn.mu0 * syn.mu1))


def generic_mu(model: Model, gamma: np.ndarray, alpha: float) -> float:
    """The paper's LMIs written straight from its eq. (SASLINFOPT), unscaled, mu1 = 1, min mu0."""
    g = np.asarray(gamma, dtype=bool)
    n = model.n_x
    B, Bd, C, D = model.Bu[:, g], model.Bd(g.astype(int)), model.C, model.D[:, g]
    P = cp.Variable((n, n), symmetric=True)
    Y = cp.Variable((int(g.sum()), n))
    mu0 = cp.Variable()
    top = model.A @ P + P @ model.A.T + alpha * P - B @ Y - Y.T @ B.T
    lmi1 = cp.bmat([[top, Bd], [Bd.T, -alpha * mu0 * np.eye(Bd.shape[1])]])
    G = C @ P - D @ Y
    lmi2 = cp.bmat([[-P, G.T], [G, -np.eye(C.shape[0])]])
    cons = [0.5 * (lmi1 + lmi1.T) << 0, 0.5 * (lmi2 + lmi2.T) << 0, P >> 1e-7 * np.eye(n)]
    prob = cp.Problem(cp.Minimize(mu0), cons)
    # CVXOPT: Clarabel was seen to stop 0.4 % short on this unscaled form and call it optimal
    prob.solve(solver="CVXOPT", kktsolver="robust")
    assert prob.status == cp.OPTIMAL
    return float(np.sqrt(mu0.value))


def random_network_model(seed: int) -> Model:
    # unit-order masses and stiffnesses: the unscaled generic formulation is only
    # trustworthy when positions and velocities are of one size (designer-notes.md)
    rng = np.random.default_rng(seed)
    extra = (
        f"mass_kg = {rng.uniform(0.5, 2.0):.6g}\n"
        f"k1_N_per_m = {rng.uniform(0.5, 2.0):.6g}\n"
        f"k2_N_per_m = {rng.uniform(0.5, 2.0):.6g}\n"
        f"c1_Ns_per_m = {rng.uniform(0.0, 0.1):.6g}\n"
    )
    return small_model(3, extra=extra)


@pytest.mark.parametrize("solver", ["auto", "CLARABEL", "CVXPY-CVXOPT"])
def test_solve_mu_agrees_with_generic_formulation(solver):
    model = random_network_model(7)
    gamma = np.array([1, 0, 1])
    ref = generic_mu(model, gamma, 0.12)
    syn = synthesize(model, gamma, 0.12, rho=RHO, u_max=U_MAX, solver=solver)
    assert syn.certified, syn.reason
    assert syn.mu == pytest.approx(ref, rel=1e-3)
    assert syn.mu <= ref * (1 + 1e-5)  # certified, so never worse than the reference's claim
    assert syn.mu_solver == pytest.approx(syn.mu, rel=1e-4)


def test_scs_point_is_certified_and_no_better_than_the_optimum():
    model = small_model(2)
    exact = synthesize(model, [1, 1], 0.1, rho=RHO, u_max=U_MAX)
    syn = synthesize(model, [1, 1], 0.1, rho=RHO, u_max=U_MAX, solver="SCS")
    # measured: SCS certifies here (975 iterations); a first-order point certified from
    # (P, K) can only be worse than the interior-point optimum, never better
    assert syn.record.solver == "SCS" and syn.certified, syn.reason
    assert syn.mu >= exact.mu * (1 - 1e-7)
    assert syn.mu == pytest.approx(exact.mu, rel=1e-3)


def test_unstabilisable_selection_is_infinite_without_an_sdp():
    model = small_model(1, fibres=2)  # two uncoupled, undamped fibres of one ESA
    syn = synthesize(model, [1, 0], 0.1, rho=RHO, u_max=U_MAX)
    assert syn.mu == np.inf and not syn.certified
    assert syn.record.stage == "stabilisability" and syn.record.status == "unstabilisable"
    empty = solve_mu(model, [0, 0], [1, 1], 0.1, rho=RHO, u_max=U_MAX)
    assert empty.mu == np.inf


def test_input_lmi_dropped_then_enforced_when_active():
    model = small_model(2)
    free = synthesize(model, [1, 1], 0.15, rho=RHO, u_max=U_MAX)
    assert not free.input_active and free.input_ratio < 1
    u_tight = 0.5 * free.input_ratio * U_MAX
    tight = synthesize(model, [1, 1], 0.15, rho=RHO, u_max=u_tight)
    assert tight.input_active
    assert tight.certified, tight.reason
    assert tight.input_ratio <= 1.0
    assert tight.mu > free.mu
    # the direct conic form and the cvxpy statement of the input LMI agree
    ref = synthesize(model, [1, 1], 0.15, rho=RHO, u_max=u_tight, solver="CLARABEL",
                     input_lmi="always")
    assert ref.mu == pytest.approx(tight.mu, rel=1e-3)


def test_external_disturbance_model_disturbs_every_channel():
    model = small_model(2, disturbance="external")
    syn = synthesize(model, [1, 0], 0.1, rho=RHO, u_max=U_MAX)
    assert syn.disturbed.tolist() == [True, True]
    assert syn.certified, syn.reason


def test_bad_arguments_raise_user_errors():
    model = small_model(2)
    with pytest.raises(DesignDimension, match="alpha"):
        synthesize(model, [1, 1], 0.0, rho=RHO, u_max=U_MAX)
    with pytest.raises(DesignDimension, match="2 entries"):
        synthesize(model, [1, 1, 1], 0.1, rho=RHO, u_max=U_MAX)
    with pytest.raises(DesignDimension, match="disturbance"):
        solve_mu(model, [1, 1], [0, 0], 0.1, rho=RHO, u_max=U_MAX)
    with pytest.raises(ExoUserError, match="unknown solver"):
        synthesize(model, [1, 1], 0.1, rho=RHO, u_max=U_MAX, solver="MOSEK")


def test_alpha_search_refines_a_known_interior_minimum(monkeypatch):
    import dataclasses

    import designer.alpha as alpha_mod

    model = small_model(2)
    real = synthesize(model, [1, 1], 0.1, rho=RHO, u_max=U_MAX)
    a_star = 0.05  # a synthetic mu(alpha) with its minimum between grid points

    def fake(model, gamma, alpha, **kw):
        mu = 1.0 + (np.log(alpha) - np.log(a_star)) ** 2
        return dataclasses.replace(real, alpha=float(alpha), mu=mu)

    monkeypatch.setattr(alpha_mod, "synthesize", fake)
    res = alpha_mod.alpha_search(model, [1, 1], alpha_min=0.01, alpha_max=0.2, points=5,
                                 rho=RHO, u_max=U_MAX, refine_iter=20, refine_rtol=1e-4)
    assert res.cap_binds == ""
    assert res.best.alpha == pytest.approx(a_star, rel=1e-3)
    assert len(res.curve) > 5 and res.curve == sorted(res.curve)


def test_alpha_search_curve_decreases_and_the_cap_binds():
    from designer.alpha import alpha_search

    model = small_model(2)
    res = alpha_search(model, [1, 1], alpha_min=0.01, alpha_max=0.3, points=4, rho=RHO,
                       u_max=U_MAX)
    mus = [mu for _, mu in res.curve]
    assert len(mus) == 4 and mus == sorted(mus, reverse=True)
    assert res.cap_binds == "alpha_max" and res.best.alpha == pytest.approx(0.3)
    assert res.best.certified and len(res.records) == 4


def test_method_a_uses_every_available_esa_and_reports_the_cap():
    from designer.alpha import method_a

    text = """
[network]
esas_per_fibre = 2
[design]
alpha_min = 0.01
alpha_max = 0.169
alpha_points = 3
[periods]
damaged = [2]
"""
    cfg = parse_config(text, "test")
    model = build_model(cfg)
    lines: list[str] = []
    r = method_a(model, cfg, progress=lines.append)
    assert r.method == "A" and r.synthesis.certified
    assert r.synthesis.inputs.tolist() == [True, False]
    assert r.lower == r.upper == r.synthesis.mu and r.gap == 0.0
    assert len(r.curve) == 3 and len(lines) == 3
    mus = [mu for _, mu in r.curve]
    # u_max inactive: mu decreases with alpha, so the cap decides
    assert mus == sorted(mus, reverse=True)
    assert r.details["cap_binds"] == "alpha_max" and r.synthesis.alpha == pytest.approx(0.169)


def test_per_actuator_input_bound():
    model = small_model(2)
    free = synthesize(model, [1, 1], 0.15, rho=RHO, u_max=U_MAX)
    u_each = np.sqrt(free.mu0 * RHO**2 * np.diag(free.K @ free.P @ free.K.T))
    u_tight = 0.6 * float(u_each.max())
    cert = certify(model, [1, 1], [1, 1], 0.15, free.P, free.K, rho=RHO, u_max=u_tight,
                   per_actuator=True)
    assert cert.input_ratio == pytest.approx(1 / 0.6, rel=1e-9) and not cert.certified
    tight = synthesize(model, [1, 1], 0.15, rho=RHO, u_max=u_tight, per_actuator=True)
    assert tight.input_active and tight.certified, tight.reason
    assert tight.input_ratio <= 1.0 and tight.mu > free.mu
    ref = synthesize(model, [1, 1], 0.15, rho=RHO, u_max=u_tight, per_actuator=True,
                     solver="CLARABEL", input_lmi="always")
    assert ref.mu == pytest.approx(tight.mu, rel=1e-3)


def test_auto_falls_back_when_the_first_solver_fails(monkeypatch):
    import types

    import designer.solvers as solvers
    from designer.solvers.base import SolverResult

    broken = types.SimpleNamespace(
        name=lambda: "BROKEN", is_installed=lambda: True, STATUS_MAP={},
        solve=lambda prob: SolverResult(None, None, float("nan"), "error", 3, 1e-8, 0.0,
                                        "BROKEN"),
    )
    monkeypatch.setitem(solvers.ADAPTERS, solvers.AUTO, broken)
    model = small_model(2)
    syn = synthesize(model, [1, 1], 0.1, rho=RHO, u_max=U_MAX)
    assert syn.certified and syn.record.solver == "CLARABEL"
    assert syn.record.stage.endswith("+fallback") and syn.record.iterations > 3
    # an explicitly named solver is taken at its word: no fallback
    monkeypatch.setitem(solvers.ADAPTERS, "CVXOPT", broken)
    named = synthesize(model, [1, 1], 0.1, rho=RHO, u_max=U_MAX, solver="CVXOPT")
    assert not named.certified and named.mu == np.inf and named.record.status == "error"
