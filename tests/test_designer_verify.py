"""Verification: exact simulation, the firmware's sampled loop, the certificate, the verdict.

The gains here are LQR gains computed in the test (scipy's CARE) with a Lyapunov matrix
solved for them; they are fixtures to exercise the verification, independent of the
designer's own synthesis, whose designs the CLI tests verify end to end.
"""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla
from scipy.integrate import solve_ivp

from designer.certificate import certify, lyapunov_for_gain
from designer.config import load_config
from designer.estimator import alpha_beta_gains, estimator_matrices, estimator_step
from designer.exceptions import DesignDimension, VerificationFailed
from designer.model import Model, build_model
from designer.sampled import augmented_loop, discretise, simulate_sampled, spectral_radius
from designer.simulate import full_gain, simulate_closed_loop, simulate_lti_cosine
from designer.verify import certify_firmware_gain, certify_point, require_passed, verify_period

CFG, _ = load_config(None)
MODEL = build_model(CFG)
ALPHA = 0.1


def _lqr(model: Model, esas: list[int], r: float = 1.0, qv: float = 0.01) -> np.ndarray:
    """Full-size LQR gain (u = -K x) driving the ESAs ``esas`` (0-based)."""
    B = model.Bu[:, esas]
    Q = np.diag(np.r_[np.ones(model.n_mass), qv * np.ones(model.n_mass)])
    X = sla.solve_continuous_are(model.A, B, Q, r * np.eye(len(esas)))
    K = np.zeros((model.n_u, model.n_x))
    K[esas] = np.linalg.solve(r * np.eye(len(esas)), B.T @ X)
    return K


def _lyapunov_P(model: Model, K: np.ndarray, alpha: float) -> np.ndarray:
    """The Gramian-like P of (Acl + alpha/2) P + P (Acl + alpha/2)' = -(Bd Bd' + 0.01 I).

    Solved in scaled coordinates; weighting by Bd Bd' makes the ellipsoid follow the
    directions the disturbance excites, which gives a useful (not the best) certificate.
    """
    T = model.state_scaling()
    g = np.any(K != 0, axis=1).astype(int)
    Acl = (model.A - model.Bu @ K) * T[None, :] / T[:, None]
    Aa = Acl + 0.5 * alpha * np.eye(model.n_x)
    Bdz = model.Bd(g) / T[:, None]
    Pz = sla.solve_continuous_lyapunov(Aa, -(Bdz @ Bdz.T + 0.01 * np.eye(model.n_x)))
    return T[:, None] * (0.5 * (Pz + Pz.T)) * T[None, :]


def _gamma(esas: list[int]) -> np.ndarray:
    g = np.zeros(8, dtype=int)
    g[esas] = 1
    return g


FULL = list(range(8))
PAIR = [3, 7]  # the paper's Scenario C selection {4, 8}
K_FULL = _lqr(MODEL, FULL)
K_PAIR = _lqr(MODEL, PAIR)


def _analytic(A: np.ndarray, b: np.ndarray, omega: float, t: np.ndarray) -> np.ndarray:
    """x' = A x + b cos(w t), x(0) = 0: steady state Re[(iwI - A)^-1 b e^{iwt}] plus transient."""
    n = A.shape[0]
    z = np.linalg.solve(1j * omega * np.eye(n) - A, b)
    out = []
    for tk in t:
        ss = (z * np.exp(1j * omega * tk)).real
        out.append(ss - sla.expm(A * tk) @ z.real)
    return np.array(out)


@pytest.mark.parametrize("closed", [True, False])
def test_simulation_is_exact(closed: bool) -> None:
    """Against the analytic solution, for the closed loop and for the open loop (c ~ 1e-16)."""
    K = K_FULL if closed else np.zeros((8, 32))
    A = MODEL.A - MODEL.Bu @ K
    Bd = MODEL.Bd(_gamma(FULL))
    t, x = simulate_lti_cosine(A, Bd, t_end=60.0, samples=3001, amplitude=1.0, omega=0.1)
    idx = [1, 700, 1500, 3000]
    ref = _analytic(A, Bd.sum(axis=1), 0.1, t[idx])
    scale = np.max(np.abs(ref))
    np.testing.assert_allclose(x[idx], ref, atol=1e-9 * scale)


def test_closed_loop_trace_channels_follow_the_disturbance_model() -> None:
    tr = simulate_closed_loop(
        MODEL, K_PAIR, _gamma(PAIR), t_end=10.0, samples=101, amplitude=1.0, omega=0.1
    )
    assert tr.d.shape == (101, 2)  # `actuator`: only the two active ESAs are disturbed
    np.testing.assert_allclose(tr.p, tr.x @ MODEL.C.T + tr.u @ MODEL.D.T)
    assert np.all(tr.u[:, [0, 1, 2, 4, 5, 6]] == 0)
    ext_cfg = CFG.model_copy(
        update={"performance": CFG.performance.model_copy(update={"disturbance_model": "external"})}
    )
    ext = build_model(ext_cfg)
    tr2 = simulate_closed_loop(
        ext, K_PAIR, _gamma(PAIR), t_end=10.0, samples=101, amplitude=1.0, omega=0.1
    )
    assert tr2.d.shape == (101, 8)


def test_full_gain_accepts_both_shapes_and_rejects_others() -> None:
    g = _gamma(PAIR)
    np.testing.assert_array_equal(full_gain(K_PAIR[PAIR], g, 8, 32), K_PAIR)
    np.testing.assert_array_equal(full_gain(K_PAIR, g, 8, 32), K_PAIR)
    with pytest.raises(DesignDimension, match="switches off"):
        full_gain(K_FULL, g, 8, 32)
    with pytest.raises(DesignDimension, match="rows"):
        full_gain(np.zeros((3, 32)), g, 8, 32)


def test_alpha_beta_is_critically_damped_at_the_bandwidth() -> None:
    gains = alpha_beta_gains(25.0, 500.0)
    lam = np.exp(-2 * np.pi * 25.0 / 500.0)
    assert gains.pole == pytest.approx(lam)
    assert gains.alpha == pytest.approx(1 - lam**2) == pytest.approx(0.46651, abs=1e-5)
    assert gains.beta == pytest.approx((1 - lam) ** 2) == pytest.approx(0.07268, abs=1e-5)
    a, b, Ts = gains.alpha, gains.beta, gains.Ts
    err = np.array([[1 - a, (1 - a) * Ts], [-b / Ts, 1 - b]])
    np.testing.assert_allclose(np.linalg.eigvals(err), [lam, lam], atol=1e-6)
    # tracks a ramp with no steady-state error in position or velocity
    xh, vh = np.zeros(1), np.zeros(1)
    for k in range(400):
        xh, vh = estimator_step(xh, vh, np.array([0.3 * k * Ts]), gains)
    assert xh[0] == pytest.approx(0.3 * 399 * Ts, abs=1e-9)
    assert vh[0] == pytest.approx(0.3, abs=1e-7)
    # the matrix form is the same filter
    F, G = estimator_matrices(3, gains)
    rng = np.random.default_rng(1)
    e, y = rng.normal(size=6), rng.normal(size=3)
    x2, v2 = estimator_step(e[:3], e[3:], y, gains)
    np.testing.assert_allclose(F @ e + G @ y, np.r_[x2, v2])


def test_estimator_bandwidth_must_be_below_nyquist() -> None:
    from designer.exceptions import ConfigError

    with pytest.raises(ConfigError, match="estimator_bandwidth_hz"):
        alpha_beta_gains(300.0, 500.0)


def test_sampled_ticks_follow_the_firmware_order() -> None:
    gains = alpha_beta_gains(25.0, 500.0)
    g = _gamma(PAIR)
    tr = simulate_sampled(
        MODEL, K_PAIR, g, gains, t_end=0.2, amplitude=1.0, omega=0.1, force_limit=None
    )
    assert tr.t.shape == (101,)
    xh, vh = np.zeros(16), np.zeros(16)
    for k in range(5):
        np.testing.assert_array_equal(tr.y[k], tr.x[k, :16])
        xh, vh = estimator_step(xh, vh, tr.y[k], gains)
        np.testing.assert_allclose(tr.xhat[k], xh, atol=1e-15)
        np.testing.assert_allclose(tr.u[k], -K_PAIR @ np.r_[xh, vh], atol=1e-12)
    # between ticks the plant is integrated exactly under the held force and d = cos(0.1 t)
    k = 3
    Bd = MODEL.Bd(g)

    def rhs(t: float, x: np.ndarray) -> np.ndarray:
        return MODEL.A @ x + MODEL.Bu @ tr.u[k] + Bd.sum(axis=1) * np.cos(0.1 * t)

    sol = solve_ivp(rhs, (tr.t[k], tr.t[k + 1]), tr.x[k], rtol=1e-12, atol=1e-16, method="DOP853")
    np.testing.assert_allclose(tr.x[k + 1], sol.y[:, -1], atol=1e-12)


def test_sampled_loop_settles_where_the_continuous_loop_does() -> None:
    """With a constant disturbance (w = 0) both loops reach x = (A - B K)^-1 (-Bd a)."""
    gains = alpha_beta_gains(25.0, 500.0)
    g = _gamma(FULL)
    rad = spectral_radius(augmented_loop(MODEL, K_FULL, g, gains))
    assert rad < 1
    tr = simulate_sampled(MODEL, K_FULL, g, gains, t_end=40.0, amplitude=1.0, omega=0.0,
                          force_limit=None)
    x_eq = np.linalg.solve(MODEL.A - MODEL.Bu @ K_FULL, -MODEL.Bd(g).sum(axis=1))
    np.testing.assert_allclose(tr.x[-1], x_eq, atol=1e-6 * np.max(np.abs(x_eq)))
    np.testing.assert_allclose(tr.vhat[-1], 0, atol=1e-6)


def test_adc_quantisation_is_the_converters() -> None:
    """counts = floor(zero + x / q + 1/2) clipped to 0..1023, read back as (counts - zero) q."""
    gains = alpha_beta_gains(25.0, 500.0)
    adc = CFG.firmware.adc
    tr = simulate_sampled(MODEL, K_PAIR, _gamma(PAIR), gains, t_end=2.0, amplitude=1.0,
                          omega=0.1, force_limit=None, adc=adc)
    q, z = adc.metres_per_count, adc.zero_count
    counts = (tr.y - tr.x[:, :16]) / q
    read = tr.y / q + z  # the counts the firmware saw: integers, zero sits at a half count
    np.testing.assert_allclose(read, np.round(read), atol=1e-6)
    inside = np.abs(tr.x[:, :16]) < (1023 - z) * q
    assert np.all(np.abs(counts[inside]) <= 0.5 + 1e-9)
    assert np.any(tr.y != tr.x[:, :16])


def test_discretise_is_zoh() -> None:
    Ad, Bd = discretise(MODEL.A, MODEL.Bu, 0.002)
    np.testing.assert_allclose(Ad, sla.expm(MODEL.A * 0.002), atol=1e-14)
    # ZOH input matrix = integral_0^Ts e^{A s} ds B, here by the series (Ts small)
    S = sum(
        np.linalg.matrix_power(MODEL.A * 0.002, k) * 0.002 / np.prod(range(1, k + 2))
        for k in range(12)
    )
    np.testing.assert_allclose(Bd, S @ MODEL.Bu, atol=1e-14)


def test_saturation_clips_at_the_force_range() -> None:
    gains = alpha_beta_gains(25.0, 500.0)
    f = CFG.actuator.max_force_N
    tr = simulate_sampled(MODEL, K_FULL, _gamma(FULL), gains, t_end=5.0, amplitude=1.0,
                          omega=0.1, force_limit=f)
    assert tr.saturated
    assert np.max(np.abs(tr.u)) <= f
    assert np.max(np.abs(tr.u_demand)) > f
    np.testing.assert_allclose(tr.u, np.clip(tr.u_demand, -f, f))


def test_low_estimator_bandwidth_destabilises_the_sampled_loop() -> None:
    g = _gamma(FULL)
    assert spectral_radius(augmented_loop(MODEL, K_FULL, g, alpha_beta_gains(5.0, 500))) > 1
    assert spectral_radius(augmented_loop(MODEL, K_FULL, g, alpha_beta_gains(25.0, 500))) < 1


@pytest.mark.parametrize("esas", [FULL, PAIR])
def test_certificate_agrees_with_the_independent_one(esas: list[int]) -> None:
    K = K_FULL if esas == FULL else K_PAIR
    g = _gamma(esas)
    P = _lyapunov_P(MODEL, K, ALPHA)
    perf = CFG.performance
    mine = certify_point(MODEL, g, P, K, ALPHA, rho=perf.rho, u_max=perf.u_max_N)
    other = certify(MODEL, g, g, ALPHA, P, K, rho=perf.rho, u_max=perf.u_max_N)
    assert mine.holds and other.certified
    for name in ("mu0", "mu1", "mu"):
        assert getattr(mine, name) == pytest.approx(getattr(other, name), rel=1e-8)
    # mu1 by its definition: the largest ||Cc x||^2 over the ellipsoid x' P^-1 x <= 1
    Cc = MODEL.C - MODEL.D @ K
    L = np.linalg.cholesky(P)
    assert mine.mu1 == pytest.approx(np.linalg.norm(Cc @ L, 2) ** 2, rel=1e-9)
    # an optimistic claim is caught by the LMI eigenvalues
    bad = certify_point(MODEL, g, P, K, ALPHA, rho=perf.rho, u_max=perf.u_max_N,
                        mu0_claim=mine.mu0, mu1_claim=0.9 * mine.mu1)
    assert not bad.holds and bad.lmi_max_eig["output"] > 0
    assert "output LMI" in " ".join(bad.reasons)


def test_certificate_rejects_a_decay_rate_the_loop_cannot_meet() -> None:
    P = _lyapunov_P(MODEL, K_PAIR, ALPHA)
    slowest = -np.max(np.linalg.eigvals(MODEL.A - MODEL.Bu @ K_PAIR).real)
    cert = certify_point(MODEL, _gamma(PAIR), P, K_PAIR, 2.5 * slowest, rho=2.8284, u_max=250)
    assert not cert.holds and cert.mu == np.inf
    assert "not negative definite" in cert.reasons[0]


def test_a_good_design_passes_every_check() -> None:
    g = _gamma(PAIR)
    P = _lyapunov_P(MODEL, K_PAIR, ALPHA)
    v = verify_period(MODEL, CFG, g, P, K_PAIR, ALPHA)
    assert v.passed, v.reasons
    c, s = v.continuous, v.sampled
    assert c.hurwitz and c.max_real_eig < 0
    assert c.max_p_norm <= v.certificate.mu * CFG.performance.rho
    assert c.max_u_norm <= CFG.performance.u_max_N
    assert 0 < s.spectral_radius < 1
    assert s.mu_sampled <= v.certificate.mu * (1 + s.tolerance)
    assert abs(s.deviation) < 0.5  # the sampled loop behaves like the continuous one
    # the firmware's force range is far below what this disturbance asks for: reported
    assert s.saturates and s.linear_amplitude_N < CFG.simulation.disturbance_amplitude_N
    doc = v.to_json()
    assert doc["passed"] and doc["sim"]["ok"] and doc["sampled"]["ok"]
    require_passed([v])


def test_quantised_gains_are_what_the_sampled_loop_runs() -> None:
    g = _gamma(PAIR)
    P = _lyapunov_P(MODEL, K_PAIR, ALPHA)
    Kq = np.round(K_PAIR * 2**6) / 2**6  # a coarse Q format
    short = CFG.model_copy(
        update={"simulation": CFG.simulation.model_copy(update={"t_end_s": 10.0})}
    )
    v = verify_period(MODEL, short, g, P, K_PAIR, ALPHA, K_firmware=Kq)
    v0 = verify_period(MODEL, short, g, P, K_PAIR, ALPHA)
    assert v.sampled.mu_sampled != v0.sampled.mu_sampled
    assert v.certificate.mu == v0.certificate.mu  # the certificate is of the designed K
    # ... and the quantised gain has its own, recomputed from (P, Kq) alone
    fc = v.firmware_certificate
    assert v0.firmware_certificate is None and fc is not None and fc.holds
    assert fc.mu != v.certificate.mu
    again = certify_point(MODEL, g, _lyapunov_P(MODEL, Kq, ALPHA), Kq, ALPHA,
                          rho=CFG.performance.rho, u_max=CFG.performance.u_max_N)
    assert fc.mu <= again.mu * (1 + 1e-9)  # no worse than a P fitted another way
    assert v.to_json()["firmware_gains"]["mu"] == fc.mu


def test_the_firmware_gain_is_certified_with_its_own_lyapunov_matrix() -> None:
    """The designer's P sits on its LMIs' boundary: a gain moved by quantisation can fail
    the certificate at that P although it is a good gain; certify_firmware_gain also tries
    the Lyapunov matrix of the quantised gain, and certifies it there."""
    g = _gamma(PAIR)
    # the boundary P of the gain itself, then a gain moved by 1e-3 relative
    X = lyapunov_for_gain(MODEL, g, g, ALPHA, K_PAIR)
    rng = np.random.default_rng(0)
    Kq = K_PAIR * (1 + 1e-3 * rng.choice([-1.0, 1.0], size=K_PAIR.shape))
    kw = dict(rho=CFG.performance.rho, u_max=CFG.performance.u_max_N)
    at_design_P = certify_point(MODEL, g, X, Kq, ALPHA, **kw)
    own = certify_firmware_gain(MODEL, g, X, Kq, ALPHA, **kw)
    assert not at_design_P.holds, "the boundary P should not survive the perturbation"
    assert own.holds and own.mu == pytest.approx(certify_point(MODEL, g, X, K_PAIR, ALPHA,
                                                               **kw).mu, rel=1e-2)


def test_a_firmware_gain_above_the_target_fails_verification() -> None:
    """Method B/C chose the selection to meet design.target_mu2: the gains the board runs
    must meet it too, not only the designed ones."""
    g = _gamma(PAIR)
    P = _lyapunov_P(MODEL, K_PAIR, ALPHA)
    rng = np.random.default_rng(1)
    Kq = K_PAIR * (1 + 2e-2 * rng.choice([-1.0, 1.0], size=K_PAIR.shape))
    free = verify_period(MODEL, CFG, g, P, K_PAIR, ALPHA, K_firmware=Kq, gain_bits=8)
    # held to its best certificate: at the design's alpha or at the one that suits it
    assert free.best_alpha is not None
    assert free.firmware_mu == min(free.firmware_certificate.mu, free.best_alpha[1].mu)
    mu2 = free.firmware_mu ** 2
    assert free.passed, free.reasons
    ok = verify_period(MODEL, CFG, g, P, K_PAIR, ALPHA, K_firmware=Kq, gain_bits=8,
                       target_mu2=1.01 * mu2)
    assert ok.passed, ok.reasons
    tight = verify_period(MODEL, CFG, g, P, K_PAIR, ALPHA, K_firmware=Kq, gain_bits=8,
                          target_mu2=0.99 * mu2)
    assert not tight.passed
    assert any("above design.target_mu2" in r and "gain_bits = 16" in r for r in tight.reasons)


def test_a_firmware_gain_that_loses_the_certificate_fails_verification() -> None:
    g = _gamma(PAIR)
    P = _lyapunov_P(MODEL, K_PAIR, ALPHA)
    v = verify_period(MODEL, CFG, g, P, K_PAIR, ALPHA, K_firmware=0.02 * K_PAIR, gain_bits=8)
    assert v.certificate.holds and not v.firmware_certificate.holds and not v.passed
    with pytest.raises(VerificationFailed, match=r"the firmware's 8-bit gains lose the "
                       r"certificate .*set \[firmware\] gain_bits = 16"):
        require_passed([v])


def test_failing_designs_are_refused_with_the_reason() -> None:
    g = _gamma(FULL)
    # the paper's open loop (c ~ 1e-16) is not Hurwitz in any useful sense
    open_loop = verify_period(MODEL, CFG, g, np.eye(32), np.zeros((8, 32)), ALPHA)
    assert not open_loop.passed
    text = " ".join(open_loop.reasons)
    assert "not Hurwitz" in text and "not negative definite" in text
    # a stiff LQR gain is fine in continuous time but the 500 Hz loop cannot run it
    # (its forces need a larger u_max than the paper's, so that only the sampling fails)
    stiff = _lqr(MODEL, FULL, r=1e-2, qv=1.0)
    big_u = CFG.model_copy(
        update={"performance": CFG.performance.model_copy(update={"u_max_N": 1e4})}
    )
    v = verify_period(MODEL, big_u, g, _lyapunov_P(MODEL, stiff, ALPHA), stiff, ALPHA)
    assert v.certificate.holds and v.continuous.hurwitz
    assert v.sampled.spectral_radius > 1 and not v.passed
    with pytest.raises(VerificationFailed, match="sampled loop at 500 Hz"):
        require_passed([v])


def test_the_delayed_loop_matrix_is_the_split_hold_simulated_step_by_step():
    """augmented_loop with a delay tau against an independent stepping of the same loop: the
    plant integrated by matrix exponentials over [t_k, t_k + tau) with u_{k-1} and over
    [t_k + tau, t_{k+1}) with u_k, the estimator and the gain applied as the firmware does."""
    from designer.config import default_config_text, parse_config
    from designer.lmi import synthesize

    cfg = parse_config(default_config_text().replace("esas_per_fibre = 8", "esas_per_fibre = 2"))
    m = build_model(cfg)
    g = np.ones(m.n_u, dtype=bool)
    syn = synthesize(m, g, 0.1, rho=cfg.performance.rho, u_max=cfg.performance.u_max_N)
    gains = alpha_beta_gains(cfg.firmware.estimator_bandwidth_hz, cfg.firmware.control_rate_hz)
    Ts, tau = gains.Ts, 0.37 * gains.Ts
    Phi = augmented_loop(m, syn.K, g, gains, delay_s=tau)
    n, nm = m.n_x, m.n_mass

    def flow(x, u, t):
        blk = np.zeros((n + m.n_u, n + m.n_u))
        blk[:n, :n], blk[:n, n:] = m.A, m.Bu
        E = sla.expm(blk * t)
        return E[:n, :n] @ x + E[:n, n:] @ u

    rng = np.random.default_rng(3)
    x = rng.normal(size=n) * 1e-3
    est = (rng.normal(size=nm) * 1e-3, rng.normal(size=nm) * 1e-3)
    u_prev = rng.normal(size=m.n_u) * 1e-2
    z = np.concatenate([x, est[0], est[1], u_prev])
    for _ in range(25):
        xh, vh = estimator_step(est[0], est[1], x[:nm], gains)
        u = -syn.K @ np.concatenate([xh, vh])
        x = flow(flow(x, u_prev, tau), u, Ts - tau)
        est, u_prev = (xh, vh), u
        z = Phi @ z
    assert np.allclose(z[:n], x, rtol=1e-9, atol=1e-14)
    assert np.allclose(z[-m.n_u:], u_prev, rtol=1e-9, atol=1e-14)
    # no delay: the loop of the firmware's order as before, and continuous in tau
    r0 = np.max(np.abs(np.linalg.eigvals(augmented_loop(m, syn.K, g, gains))))
    r_eps = np.max(np.abs(np.linalg.eigvals(augmented_loop(m, syn.K, g, gains, delay_s=1e-12))))
    assert r_eps == pytest.approx(r0, abs=1e-8)


def test_the_best_alpha_certificate_is_valid_and_no_worse_than_the_designs() -> None:
    """best_alpha_certificate: the same gain certified at the decay rate that suits it.  It
    holds (rechecked from (P, K) at that alpha), is no worse than the certificate at the
    design's alpha, and is not below the exact worst case: sup over ||d(t)|| <= rho of
    v'p(T) is rho int_0^T ||Bd' e^{Acl' s} Cc' v|| ds (the matched input), for every output
    direction v."""
    from designer.verify import best_alpha_certificate

    g = _gamma(PAIR)
    kw = dict(rho=CFG.performance.rho, u_max=CFG.performance.u_max_N)
    a, best = best_alpha_certificate(MODEL, g, K_PAIR, ALPHA, **kw)
    again = certify_point(MODEL, g, lyapunov_for_gain(MODEL, g, g, a, K_PAIR), K_PAIR, a, **kw)
    assert best.holds and again.holds and again.mu == pytest.approx(best.mu, rel=1e-12)
    at_design = certify_point(MODEL, g, lyapunov_for_gain(MODEL, g, g, ALPHA, K_PAIR), K_PAIR,
                              ALPHA, **kw)
    assert at_design.holds and best.mu <= at_design.mu
    Acl = MODEL.A - MODEL.Bu @ K_PAIR
    Cc = MODEL.C - MODEL.D @ K_PAIR
    Bd = MODEL.Bd(g)
    dt = 5e-3
    step = sla.expm(Acl.T * dt)
    rng = np.random.default_rng(4)
    worst = 0.0
    for v in [*np.eye(Cc.shape[0]), *rng.standard_normal((2, Cc.shape[0]))]:
        y = Cc.T @ (v / np.linalg.norm(v))
        total = 0.0
        for _ in range(80_000):  # 400 s: the slowest mode has decayed
            total += dt * float(np.linalg.norm(Bd.T @ y))
            y = step @ y
        worst = max(worst, CFG.performance.rho * total)
    print(f"exact worst case {worst:.5g}, certified {best.mu * CFG.performance.rho:.5g} "
          f"(alpha {a:.3g}; {at_design.mu * CFG.performance.rho:.5g} at alpha {ALPHA})")
    assert worst <= best.mu * CFG.performance.rho, (worst, best.mu * CFG.performance.rho)
    # a destabilising gain has no certificate at any alpha
    assert best_alpha_certificate(MODEL, g, -K_PAIR, ALPHA, **kw) is None
