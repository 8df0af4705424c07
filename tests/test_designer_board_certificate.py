"""designer/board_certificate.py: the certified bound of the board's loop, checked link by
link: the disturbance's ellipsoid over a tick against actual integrals, and the bound at the
ticks against the exact worst case of the sampled loop (the support function of its
reachable set, computed independently by the time-reversed matched input)."""

from __future__ import annotations

import numpy as np
import pytest
import scipy.linalg as sla
from test_designer_verify import K_PAIR, PAIR, _gamma  # the same LQR pair

from designer.board_certificate import board_bound, disturbance_gramian, peak_bound
from designer.config import load_config
from designer.estimator import alpha_beta_gains
from designer.model import build_model
from designer.sampled import discretise, loop_matrices

CFG, _ = load_config(None)
MODEL = build_model(CFG)
RHO = CFG.performance.rho
GAINS = alpha_beta_gains(40.0, 500)


def _lqr_pair() -> tuple[np.ndarray, np.ndarray]:
    """The LQR gain on the paper's {4, 8} and its selection (test_designer_verify's)."""
    return K_PAIR, _gamma(PAIR)


def test_a_ticks_disturbance_lies_in_its_ellipsoid() -> None:
    """w = int_0^Ts e^{A (Ts - s)} Bd d(s) ds for ||d(s)|| <= rho lies in E(rho^2 Ts G):
    random bounded disturbances, piecewise constant on 200 sub-steps (exact ZOH)."""
    _, g = _lqr_pair()
    Bd = MODEL.Bd(g)
    Ts = GAINS.Ts
    G = disturbance_gramian(MODEL.A, Bd, Ts)
    # the Gramian is the integral it says it is (a fine Riemann sum of e^{At} Bd Bd' e^{A't})
    ts = np.linspace(0, Ts, 4001)
    terms = [sla.expm(MODEL.A * t) @ Bd for t in ts]
    riemann = np.trapezoid([m @ m.T for m in terms], ts, axis=0)
    np.testing.assert_allclose(G, riemann, rtol=1e-6, atol=1e-12 * np.abs(G).max())
    n_sub = 200
    Ad, Bdd = discretise(MODEL.A, Bd, Ts / n_sub)
    Sinv = np.linalg.pinv(RHO**2 * Ts * G)
    rng = np.random.default_rng(5)
    worst = 0.0
    for trial in range(200):
        w = np.zeros(MODEL.n_x)
        # some disturbances aligned with a fixed direction (the near-worst ones), some random
        base = rng.standard_normal(Bd.shape[1])
        for _ in range(n_sub):
            v = base if trial % 2 else rng.standard_normal(Bd.shape[1])
            w = Ad @ w + Bdd @ (RHO * v / np.linalg.norm(v))
        worst = max(worst, float(w @ Sinv @ w))
    assert worst <= 1.0 + 1e-6, worst


@pytest.mark.parametrize("delay_s", [0.0, 0.9e-3])
def test_the_bound_covers_the_exact_worst_case_at_the_ticks(delay_s: float) -> None:
    """sup over every admissible disturbance of v'p_N is rho sum_j ||L' N' (Phi')^j Cz' v||
    (the disturbance of each tick matched to the output direction, time-reversed): the
    certificate at the ticks must not be below it for any direction v, nor far above the
    largest (the ellipsoid bound is not loose by orders of magnitude)."""
    K, g = _lqr_pair()
    b = board_bound(MODEL, K, g, GAINS, rho=RHO, delay_s=delay_s)
    assert b is not None and b.delay_s == delay_s and 0 < b.lam < 1
    lm = loop_matrices(MODEL, K, g, GAINS, delay_s)
    n_x, n_z = MODEL.n_x, lm.Phi.shape[0]
    # a square root of Ts G (rank-deficient numerically: the disturbance enters 2 ESAs)
    lam, V = np.linalg.eigh(GAINS.Ts * disturbance_gramian(MODEL.A, MODEL.Bd(g), GAINS.Ts))
    L = V * np.sqrt(np.clip(lam, 0.0, None))[None, :]
    Nw = np.zeros((n_z, n_x))
    Nw[:n_x] = L
    # p at the tick: C x_k + D u with the force acting at t_k (u_{k-1} with the delay)
    Sx = np.zeros((n_x, n_z))
    Sx[:, :n_x] = np.eye(n_x)
    if delay_s > 0:
        U = np.zeros((MODEL.n_u, n_z))
        U[:, n_z - MODEL.n_u:] = np.eye(MODEL.n_u)
    else:
        U = -lm.K @ lm.E
    Cz = MODEL.C @ Sx + MODEL.D @ U
    rng = np.random.default_rng(2)
    dirs = [np.eye(Cz.shape[0])[i] for i in range(Cz.shape[0])]
    dirs += [v / np.linalg.norm(v) for v in rng.standard_normal((6, Cz.shape[0]))]
    worst = 0.0
    for v in dirs:
        y = Cz.T @ v
        total = 0.0
        for _ in range(60_000):  # until Phi^j has decayed (its radius is ~0.9993)
            total += float(np.linalg.norm(Nw.T @ y))
            y = lm.Phi.T @ y
        assert np.linalg.norm(y) < 1e-6 * np.linalg.norm(Cz.T @ v)
        worst = max(worst, RHO * total)
    assert worst <= b.mu_ticks * RHO * (1 + 1e-9), (worst, b.mu_ticks * RHO)
    # the certificate is the ellipsoid bound of this loop, assembled here independently (in
    # unscaled coordinates) at the certificate's lam: the disturbance's Ts G and the tick's
    # output map are the ones the module uses
    W = np.zeros((n_z, n_z))
    W[:n_x, :n_x] = RHO**2 * GAINS.Ts * disturbance_gramian(MODEL.A, MODEL.Bd(g), GAINS.Ts)
    again = peak_bound(lm.Phi, W, Cz, b.lam)
    assert again == pytest.approx(b.mu_ticks * RHO, rel=1e-5)
    assert b.mu_ticks * RHO < 3 * worst  # certified, and within a small factor of the truth
    assert b.mu_board >= b.mu_ticks


def test_the_ellipsoid_bound_is_exact_for_a_first_order_system() -> None:
    """x+ = a x + w, |w| <= 1: sup |x_k| = 1 / (1 - |a|), which the bound reaches at
    lam = 1 - |a| (and exceeds at any other lam)."""
    for a in (0.5, -0.9, 0.999):
        Phi, W, C = np.array([[a]]), np.array([[1.0]]), np.array([[1.0]])
        lam = 1 - abs(a)
        assert peak_bound(Phi, W, C, lam) == pytest.approx(1 / (1 - abs(a)), rel=1e-9)
        assert peak_bound(Phi, W, C, 0.5 * lam) > 1 / (1 - abs(a))


def test_an_unstable_loop_has_no_bound_and_the_delay_costs() -> None:
    K, g = _lqr_pair()
    assert board_bound(MODEL, -K, g, GAINS, rho=RHO) is None
    now = board_bound(MODEL, K, g, GAINS, rho=RHO)
    late = board_bound(MODEL, K, g, GAINS, rho=RHO, delay_s=1.5e-3)
    assert now is not None and late is not None and late.mu_board > now.mu_board
    # linear in rho
    half = board_bound(MODEL, K, g, GAINS, rho=RHO / 2)
    assert half is not None and half.mu_board == pytest.approx(now.mu_board, rel=1e-3)


@pytest.mark.parametrize("delay_s", [0.0, 0.9e-3])
def test_the_bound_inside_a_tick_is_the_split_hold_assembled_independently(
        delay_s: float) -> None:
    """mu_board is the largest, over the instants t_k + j Ts / 8 and both sides of the
    delay, of sqrt(lmax(Cp_s X Cp_s')) + rho sqrt(s lmax(C G(s) C')), with Cp_s the
    split hold built here from matrix exponentials: before the delay the previous force
    acts, after it the new one."""
    from designer.board_certificate import reachable_ellipsoid

    K, g = _lqr_pair()
    b = board_bound(MODEL, K, g, GAINS, rho=RHO, delay_s=delay_s)
    assert b is not None
    lm = loop_matrices(MODEL, K, g, GAINS, delay_s)
    n_x, n_u, n_z = MODEL.n_x, MODEL.n_u, lm.Phi.shape[0]
    A, B, C, D = MODEL.A, MODEL.Bu, MODEL.C, MODEL.D
    Bd = MODEL.Bd(g)
    Ts = GAINS.Ts

    def hold(t: float) -> tuple[np.ndarray, np.ndarray]:
        M = np.zeros((n_x + n_u, n_x + n_u))
        M[:n_x, :n_x], M[:n_x, n_x:] = A * t, B * t
        E = sla.expm(M)
        return E[:n_x, :n_x], E[:n_x, n_x:]

    Sx = np.eye(n_x, n_z)
    u_now = -lm.K @ lm.E
    u_prev = np.zeros((n_u, n_z))
    if delay_s > 0:
        u_prev[:, n_z - n_u:] = np.eye(n_u)
    W = np.zeros((n_z, n_z))
    W[:n_x, :n_x] = RHO**2 * Ts * disturbance_gramian(A, Bd, Ts)
    X = reachable_ellipsoid(lm.Phi, W, b.lam)
    instants = [(j * Ts / 8, j * Ts / 8 < delay_s) for j in range(8)]
    if delay_s:  # the force switches at the delay: p on both sides of it
        instants += [(delay_s, True), (delay_s, False)]
    worst = 0.0
    for s, before in instants:
        if before:
            As, Bs = hold(s)
            Cp = C @ (As @ Sx + Bs @ u_prev) + D @ u_prev
        else:
            A1, B1 = hold(delay_s)
            A2, B2 = hold(s - delay_s)
            Cp = C @ (A2 @ (A1 @ Sx + B1 @ u_prev) + B2 @ u_now) + D @ u_now
        inner = RHO * np.sqrt(s * np.linalg.eigvalsh(C @ disturbance_gramian(A, Bd, s) @ C.T)[-1]
                              ) if s > 0 else 0.0
        worst = max(worst, np.sqrt(np.linalg.eigvalsh(Cp @ X @ Cp.T)[-1]) + inner)
    assert worst == pytest.approx(b.mu_board * RHO, rel=1e-5)
