"""designer/noise.py: the sampled loop's steady-state response to white sensor noise, against
an independent tick-by-tick simulation of the firmware's loop (with and without the board's
delay), and how it scales."""

from __future__ import annotations

import numpy as np
import pytest
from test_designer_verify import K_PAIR, PAIR, _gamma  # the same LQR pair

from designer.config import load_config
from designer.estimator import alpha_beta_gains, estimator_step
from designer.model import build_model
from designer.noise import sensor_noise_response
from designer.sampled import discretise

CFG, _ = load_config(None)
MODEL = build_model(CFG)
SIGMA = CFG.firmware.adc.noise_counts_rms * CFG.firmware.adc.metres_per_count
F_RANGE = CFG.actuator.max_force_N
RHO = CFG.performance.rho


def _lqr_pair() -> tuple[np.ndarray, np.ndarray]:
    """The LQR gain on the paper's {4, 8} and its selection (test_designer_verify's)."""
    return K_PAIR, _gamma(PAIR)


def _monte_carlo(K: np.ndarray, gains, delay_s: float, ticks: int) -> tuple[np.ndarray, float]:
    """RMS force per ESA and of the first velocity estimate, simulating the loop directly:
    measure with noise, alpha-beta update, u = -K x̂, the split hold of the delay."""
    n = MODEL.n_mass
    Ts = gains.Ts
    if delay_s > 0:
        A1, B1 = discretise(MODEL.A, MODEL.Bu, delay_s)
        A2, B2 = discretise(MODEL.A, MODEL.Bu, Ts - delay_s)
    else:
        A1, B1 = np.eye(MODEL.n_x), np.zeros_like(MODEL.Bu)
        A2, B2 = discretise(MODEL.A, MODEL.Bu, Ts)
    rng = np.random.default_rng(11)
    x = np.zeros(MODEL.n_x)
    xh, vh = np.zeros(n), np.zeros(n)
    u_prev = np.zeros(MODEL.n_u)
    us, vs = [], []
    for k in range(ticks):
        xh, vh = estimator_step(xh, vh, x[:n] + SIGMA * rng.standard_normal(n), gains)
        u = -K @ np.r_[xh, vh]
        x = A2 @ (A1 @ x + B1 @ u_prev) + B2 @ u
        u_prev = u
        if k > 2000:
            us.append(u)
            vs.append(vh[0])
    return np.sqrt(np.mean(np.square(us), axis=0)), float(np.sqrt(np.mean(np.square(vs))))


@pytest.mark.parametrize("delay_s", [0.0, 0.9e-3])
def test_noise_response_is_what_the_loop_does(delay_s: float) -> None:
    K, g = _lqr_pair()
    gains = alpha_beta_gains(40.0, 500)
    r = sensor_noise_response(MODEL, K, g, gains, sensor_rms_m=SIGMA, force_range_N=F_RANGE,
                              delay_s=delay_s)
    assert r is not None and r.delay_s == delay_s
    force, vel0 = _monte_carlo(K, gains, delay_s, 30_000)
    # 28 000 correlated samples: the RMS estimates are good to a few per cent
    np.testing.assert_allclose(r.force_rms_N, force, rtol=0.06, atol=1e-12)
    assert r.force_rms_N[0] == 0.0 and r.force_rms_N[3] > 0  # undriven ESAs stay quiet
    assert r.max_velocity_estimate_rms_m_s >= vel0 * 0.94
    assert r.max_force_rms_fraction == pytest.approx(max(r.force_rms_N) / F_RANGE)


def test_noise_response_scales_with_the_noise_and_the_estimator_bandwidth() -> None:
    K, g = _lqr_pair()
    kw = dict(force_range_N=F_RANGE)
    base = sensor_noise_response(MODEL, K, g, alpha_beta_gains(40.0, 500), sensor_rms_m=SIGMA,
                                 **kw)
    double = sensor_noise_response(MODEL, K, g, alpha_beta_gains(40.0, 500),
                                   sensor_rms_m=2 * SIGMA, **kw)
    assert base is not None and double is not None
    assert double.max_force_rms_N == pytest.approx(2 * base.max_force_rms_N, rel=1e-9)
    # a faster estimator differentiates more of the noise into the velocity estimate
    by_bw = [sensor_noise_response(MODEL, K, g, alpha_beta_gains(bw, 500), sensor_rms_m=SIGMA,
                                   **kw) for bw in (25.0, 40.0, 80.0)]
    forces = [r.max_force_rms_N for r in by_bw if r is not None]
    assert len(forces) == 3 and forces[0] < forces[1] < forces[2]


def test_an_unstable_loop_has_no_noise_response() -> None:
    K, g = _lqr_pair()
    assert sensor_noise_response(MODEL, -K, g, alpha_beta_gains(40.0, 500), sensor_rms_m=SIGMA,
                                 force_range_N=F_RANGE) is None


def test_estimator_sweep_is_the_loop_at_each_bandwidth() -> None:
    """Each point is the sampled loop at that bandwidth (spectral radius with and without the
    delay, the noise where it is stable); bandwidths at or beyond Nyquist are left out."""
    from designer.board_certificate import board_bound
    from designer.estimator_choice import estimator_sweep
    from designer.sampled import augmented_loop, spectral_radius

    K, g = _lqr_pair()
    delay = 0.9e-3
    pts = estimator_sweep(MODEL, K, g, rate_hz=500.0, delay_s=delay, rho=RHO, sensor_rms_m=SIGMA,
                          force_range_N=F_RANGE, bandwidths_hz=(10.0, 40.0, 249.0, 250.0))
    assert [p.bandwidth_hz for p in pts] == [10.0, 40.0, 249.0]
    for p in pts:
        gains = alpha_beta_gains(p.bandwidth_hz, 500.0)
        assert p.spectral_radius == spectral_radius(augmented_loop(MODEL, K, g, gains))
        assert p.spectral_radius_delayed == spectral_radius(
            augmented_loop(MODEL, K, g, gains, delay_s=delay))
        if p.spectral_radius < 1 and p.spectral_radius_delayed < 1:
            r = sensor_noise_response(MODEL, K, g, gains, sensor_rms_m=SIGMA,
                                      force_range_N=F_RANGE, delay_s=delay)
            assert r is not None and p.max_force_rms_N == r.max_force_rms_N
            b = board_bound(MODEL, K, g, gains, rho=RHO, delay_s=delay)
            assert b is not None and p.mu_board == b.mu_board
        else:
            assert p.max_force_rms_N == np.inf and p.mu_board == np.inf
    # no delay model (NaN): the undelayed loop only
    (nd,) = estimator_sweep(MODEL, K, g, rate_hz=500.0, delay_s=float("nan"), rho=RHO,
                            sensor_rms_m=SIGMA, force_range_N=F_RANGE, bandwidths_hz=(40.0,))
    assert np.isnan(nd.spectral_radius_delayed) and np.isfinite(nd.max_force_rms_N)
