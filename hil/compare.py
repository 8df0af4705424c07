"""The SIL trace against the designer's own sampled-loop simulation, and why they may differ.

Reference: ``designer.sampled.simulate_sampled`` with the design's float gains, its
alpha-beta estimator, exact positions (no ADC) and the per-ESA saturation at the force
range; the same plant, disturbance and tick order as the harness.  The SIL loop is that loop
plus four bounded errors, each entering at a known place:

* eta (per sensor, each tick): ADC quantisation, |eta| <= metres_per_count / 2;
* xi (per estimator state, each tick): fixed-point rounding of the estimator update (two
  half-LSB roundings, propagated: at most 2 LSB of each state) and the quantisation of its
  constants; once, at tick 0, the difference of the firmware's priming x_hat = y from the
  reference's x_hat = a y, (1 - a) |eta|;
* eps (per ESA, each tick): gain quantisation |K_q - K| |x_hat|, the rounding of the product
  to a force LSB, and the PWM resolution (duty truncated: up to one count,
  kf * supply / TOP newtons);
* nothing else: the disturbance is integrated exactly by both, the force offset is
  compensated by the firmware.

While no ESA saturates the loops are linear, so the deviation of state j at tick k is
exactly the response of the sampled closed loop z+ = Phi z + Gamma w to these errors and

    |delta_j(k)| <= sum_{i<k} sum_c |(Phi^i Gamma)_{jc}| b_c          (peak-to-peak bound)

with b_c the bound of error c.  This finite-horizon l1 sum is what
:func:`deviation_bound` computes; it is sharp up to the signs of the errors, which the bound
takes all adversarial.  Under saturation it no longer holds (the check reports that).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from designer.estimator import AlphaBeta
from designer.model import Model
from designer.sampled import SampledTrace, augmented_loop, discretise, simulate_sampled
from hil.design_file import SilDesign
from hil.lockstep import SilTrace

__all__ = [
    "Deviation",
    "ErrorBudget",
    "Replay",
    "deviation",
    "deviation_bound",
    "error_budget",
    "linear_amplitude",
    "reference",
    "replay",
]

Array = NDArray[np.float64]


def _model(design: SilDesign) -> Model:
    return Model(
        A=design.A,
        Bu=design.Bu,
        Bd_all=design.Bd,
        C=design.C,
        D=design.D,
        n_mass=design.n_mass,
        disturbance_model=design.disturbance_model,
        mass_kg=1.0,  # used only by Model.state_scaling, which the simulation does not call
        stiffness_scale=1.0,
    )


def _gains(design: SilDesign) -> AlphaBeta:
    a, b = design.est_alpha, design.est_beta
    pole = float(np.sqrt(1.0 - a))
    return AlphaBeta(
        alpha=a,
        beta=b,
        rate_hz=design.est_rate_hz,
        bandwidth_hz=-np.log(pole) * design.est_rate_hz / (2 * np.pi),  # lambda = e^{-2 pi f Ts}
        pole=pole,
    )


def _const_value(c: Any) -> float:
    """An estimator constant of ``FixedFormat`` as a float: a mantissa at ``EST_Q``, or an
    older (mantissa, shift) pair."""
    if isinstance(c, tuple):
        m, q = c
        return m / 2.0**q
    from firmware.quantise import EST_Q

    return int(c) / 2.0**EST_Q


def reference(
    design: SilDesign, n_ticks: int, amplitude: float, period: int = 0, saturate: bool = True
) -> SampledTrace:
    """The designer's simulation of the loop the firmware runs, over ``n_ticks`` ticks."""
    return simulate_sampled(
        _model(design),
        design.Ks[period],
        design.gammas[period].astype(int),
        _gains(design),
        t_end=(n_ticks - 1) * design.Ts,
        amplitude=amplitude,
        omega=design.disturbance_omega,
        force_limit=design.max_force if saturate else None,
    )


def linear_amplitude(design: SilDesign, n_ticks: int, margin: float = 0.5) -> float:
    """The largest disturbance amplitude that keeps the reference loop linear, times ``margin``.

    Linear means no ESA reaches its force range and no position leaves the ADC's valid
    window.  The loop starts at rest, so its response scales with the amplitude: one linear
    run at amplitude 1 gives the largest force and position per newton of disturbance.
    """
    lin = reference(design, n_ticks, 1.0, saturate=False)
    cal = design.adc
    window = min(cal.zero_count - cal.valid_min_count, cal.valid_max_count - cal.zero_count)
    x_per_n = float(np.max(np.abs(lin.x[:, : design.n_mass])))
    u_per_n = float(np.max(np.abs(lin.u)))
    limits = [design.max_force / u_per_n if u_per_n else np.inf]
    limits.append(window * cal.metres_per_count / x_per_n if x_per_n else np.inf)
    return float(margin * min(limits))


@dataclass(frozen=True)
class ErrorBudget:
    """Per-tick bounds of the errors the SIL loop adds to the reference loop."""

    eta_m: float  # ADC, per sensor
    xi_pos_m: float  # estimator position rounding, per update
    xi_vel_m_s: float  # estimator velocity rounding, per update
    eps_n: Array  # per ESA: gain quantisation + product rounding + PWM
    parts: dict[str, Any]
    prime_pos_m: float = 0.0  # once, at tick 0: the firmware primes x_hat = y (see below)


def error_budget(design: SilDesign, fmt: Any, ref: SampledTrace) -> ErrorBudget:
    """Bound every error source from the firmware's fixed-point formats.

    Parameters
    ----------
    design : the design.
    fmt : ``firmware.quantise.FixedFormat`` of the build (LSBs, quantised tables, constants).
    ref : the reference trace, for the magnitudes the quantised constants multiply (taken
        with a factor 2 of headroom, since the SIL signals differ from the reference by the
        deviation being bounded, which is far smaller than the signals).
    """
    n = design.n_mass
    Ts = design.Ts
    eta = design.adc.metres_per_count / 2
    xmax = 2 * np.max(np.abs(ref.xhat), axis=0) + eta
    vmax = 2 * np.max(np.abs(ref.vhat), axis=0) + fmt.vel_lsb
    innov = ref.y - (
        np.vstack([np.zeros(n), ref.xhat[:-1]]) + Ts * np.vstack([np.zeros(n), ref.vhat[:-1]])
    )
    rmax = 2 * float(np.max(np.abs(innov))) + 2 * eta

    def const_err(c: Any, true: float) -> float:
        return abs(_const_value(c) - true)

    tsv_true = Ts * fmt.vel_lsb / fmt.pos_lsb
    b_true = design.est_beta * fmt.pos_lsb / (Ts * fmt.vel_lsb)
    d_tsv = const_err(fmt.est_tsv, tsv_true)  # pos LSB per vel LSB
    d_a = const_err(fmt.est_a, design.est_alpha)
    d_b = const_err(fmt.est_b, b_true)
    # two roundings (prediction, correction), one LSB each, plus the constants' errors
    xi_pos = 2 * fmt.pos_lsb + d_tsv * float(np.max(vmax)) / fmt.vel_lsb * fmt.pos_lsb + d_a * rmax
    xi_vel = 2 * fmt.vel_lsb + d_b * rmax / fmt.pos_lsb * fmt.vel_lsb
    K_eff = fmt.K_from_int(0)
    dK = np.abs(K_eff - design.Ks[0])
    gain_part = dK @ np.concatenate([xmax, vmax])
    pwm_part = design.force_per_volt * design.supply_voltage / fmt.pwm_top
    eps = gain_part + fmt.force_lsb + pwm_part
    # The firmware primes its estimator at the first tick with x_hat = y, v_hat = 0, where the
    # reference updates from zero (x_hat = a y): with y the ADC reading of x = 0, the two
    # differ once by (1 - a) |eta|.
    prime = (1.0 - design.est_alpha) * eta
    return ErrorBudget(
        eta_m=eta,
        prime_pos_m=prime,
        xi_pos_m=float(xi_pos),
        xi_vel_m_s=float(xi_vel),
        eps_n=eps,
        parts={
            "adc_half_count_m": eta,
            "gain_quantisation_N_max": float(np.max(gain_part)),
            "force_lsb_N": float(fmt.force_lsb),
            "pwm_count_N": float(pwm_part),
            "estimator_pos_m": float(xi_pos),
            "estimator_vel_m_s": float(xi_vel),
            "estimator_priming_m": prime,
        },
    )


def deviation_bound(design: SilDesign, budget: ErrorBudget, n_ticks: int) -> Array:
    """Bound of |x_sil(k) - x_ref(k)| per state over the first ``n_ticks`` ticks (linear loop)."""
    model, gains = _model(design), _gains(design)
    Phi = augmented_loop(model, design.Ks[0], design.gammas[0].astype(int), gains)
    n_x, n_m = design.n_x, design.n_mass
    _, Bud = discretise(design.A, design.Bu, design.Ts)
    K = design.Ks[0]
    a, b = gains.alpha, gains.beta
    G = np.vstack([a * np.eye(n_m), (b / design.Ts) * np.eye(n_m)])
    # z = [x; e] with e = [x_hat; v_hat]; an error w at tick k gives z_{k+1} += Gamma w
    Gam_eta = np.vstack([Bud @ (-K @ G), G])
    Gam_xi = np.vstack([Bud @ (-K), np.eye(2 * n_m)])
    Gam_eps = np.vstack([Bud, np.zeros((2 * n_m, design.n_u))])
    Gam = np.hstack([Gam_eta, Gam_xi, Gam_eps])
    w = np.concatenate(
        [
            np.full(n_m, budget.eta_m),
            np.full(n_m, budget.xi_pos_m),
            np.full(n_m, budget.xi_vel_m_s),
            budget.eps_n,
        ]
    )
    S = np.zeros(Phi.shape[0])
    M = Gam * w  # columns scaled by their bound
    P = Gam_xi[:, :n_m] * budget.prime_pos_m  # the one-off priming error at tick 0
    peak = np.zeros(Phi.shape[0])
    for _ in range(max(0, n_ticks - 1)):
        S += np.abs(M).sum(axis=1)
        np.maximum(peak, np.abs(P).sum(axis=1), out=peak)
        M = Phi @ M
        P = Phi @ P
    return (S + peak)[:n_x]


@dataclass(frozen=True)
class Deviation:
    """Largest |SIL - reference| over the run, and where."""

    max_position_m: float
    max_velocity_m_s: float
    max_force_dev_n: float
    worst_state: int
    worst_tick: int
    bound_position_m: float
    bound_velocity_m_s: float
    ratio: float  # largest deviation / its bound over all states
    saturated: bool


def deviation(sil: SilTrace, ref: SampledTrace, bound: Array) -> Deviation:
    """Compare state by state over the common ticks."""
    n = min(sil.x.shape[0], ref.x.shape[0])
    n_m = sil.x.shape[1] // 2
    d = np.abs(sil.x[:n] - ref.x[:n])
    k, j = np.unravel_index(int(np.argmax(d / bound)), d.shape)
    per_state = d.max(axis=0)
    sat = ref.saturated or bool(np.any(np.abs(sil.u_si()[:n]) >= sil.scales["force_lsb"] * 16384))
    return Deviation(
        max_position_m=float(per_state[:n_m].max()),
        max_velocity_m_s=float(per_state[n_m:].max()),
        max_force_dev_n=float(np.max(np.abs(sil.force[:n] - ref.u[:n]))),
        worst_state=int(j),
        worst_tick=int(k),
        bound_position_m=float(bound[:n_m].max()),
        bound_velocity_m_s=float(bound[n_m:].max()),
        ratio=float(np.max(per_state / bound)),
        saturated=sat,
    )


@dataclass(frozen=True)
class Replay:
    """The firmware's arithmetic against float arithmetic on the same measurements.

    The designer's estimator and gain, in float, are run on the positions the firmware really
    measured (the SIL's ADC counts); the firmware's estimate, command and duty must then agree
    to within fixed-point rounding, tick by tick.  Unlike the closed-loop comparison this has
    no feedback to amplify differences, so its bounds are tight.
    """

    max_xhat_pos_m: float
    max_xhat_vel_m_s: float
    max_u_n: float
    max_force_n: float
    bound_xhat_pos_m: float
    bound_xhat_vel_m_s: float
    bound_u_n: float
    bound_force_n: float
    ticks: int

    @property
    def ok(self) -> bool:
        return (
            self.max_xhat_pos_m <= self.bound_xhat_pos_m
            and self.max_xhat_vel_m_s <= self.bound_xhat_vel_m_s
            and self.max_u_n <= self.bound_u_n
            and self.max_force_n <= self.bound_force_n
        )


def replay(design: SilDesign, sil: SilTrace, fmt: Any, n_ticks: int) -> Replay:
    """Check the firmware's estimate, command and PWM on ``n_ticks`` fault-free ticks.

    Bounds: the estimator's per-update rounding (:func:`error_budget`'s two LSB of each state
    and the constants' error) accumulated through the estimator's own error dynamics (an l1
    sum, like :func:`deviation_bound`); the command's |K_q - K| |x_hat| + |K| (estimate
    bound) + half a force LSB; the PWM's one duty count (truncation) of kf * supply / TOP.
    """
    n = min(n_ticks, sil.x.shape[0])
    n_m = design.n_mass
    gains = _gains(design)
    Ts = design.Ts
    cal = design.adc
    counts = sil.adc[:n][:, list(cal.channels)].astype(float)
    y = (counts - cal.zero_count) * cal.metres_per_count
    xh = np.zeros((n, n_m))
    vh = np.zeros((n, n_m))
    x, v = y[0].copy(), np.zeros(n_m)  # the firmware primes with x_hat = y, v_hat = 0
    xh[0], vh[0] = x, v
    for k in range(1, n):
        pred = x + Ts * v
        r = y[k] - pred
        x, v = pred + gains.alpha * r, v + (gains.beta / Ts) * r
        xh[k], vh[k] = x, v
    fw = sil.x_hat_si()[:n]
    K = design.Ks[0]
    u_float = np.clip(-np.hstack([xh, vh]) @ K.T, -design.max_force, design.max_force)
    u_fw = sil.u_si()[:n]
    # estimator rounding, accumulated through the error dynamics of one sensor's filter
    a, b = gains.alpha, gains.beta
    Fe = np.array([[(1 - a), (1 - a) * Ts], [-(b / Ts), (1 - b)]])
    tsv_true = Ts * fmt.vel_lsb / fmt.pos_lsb
    d_tsv = abs(_const_value(fmt.est_tsv) - tsv_true)
    d_a = abs(_const_value(fmt.est_a) - a)
    b_true = design.est_beta * fmt.pos_lsb / (Ts * fmt.vel_lsb)
    d_b = abs(_const_value(fmt.est_b) - b_true)
    vmax = float(np.max(np.abs(fw[:, n_m:]))) + fmt.vel_lsb
    r_fw = np.max(np.abs(y[1:] - (fw[:-1, :n_m] + Ts * fw[:-1, n_m:]))) if n > 1 else 0.0
    xi = np.array(
        [
            2 * fmt.pos_lsb + d_tsv * vmax / fmt.vel_lsb * fmt.pos_lsb + d_a * (r_fw + fmt.pos_lsb),
            2 * fmt.vel_lsb + d_b * (r_fw + fmt.pos_lsb) / fmt.pos_lsb * fmt.vel_lsb,
        ]
    )
    S, M = np.zeros(2), np.eye(2)
    for _ in range(n):
        S += np.abs(M) @ xi
        M = Fe @ M
        if np.abs(M).max() < 1e-18:
            break
    dK = np.abs(fmt.K_from_int(0) - K)
    est_bound = np.concatenate([np.full(n_m, S[0]), np.full(n_m, S[1])])
    u_bound = float(np.max(np.abs(fw) @ dK.T + np.abs(K) @ est_bound) + 0.5 * fmt.force_lsb) * (
        1 + 1e-9
    )
    pwm = design.force_per_volt * design.supply_voltage / fmt.pwm_top
    running = sil.enable[:n] == 1
    f_dev = np.abs(sil.force[:n] - u_fw)[running]
    return Replay(
        max_xhat_pos_m=float(np.max(np.abs(fw[:, :n_m] - xh))),
        max_xhat_vel_m_s=float(np.max(np.abs(fw[:, n_m:] - vh))),
        max_u_n=float(np.max(np.abs(u_fw - u_float)[running])) if running.any() else 0.0,
        max_force_n=float(f_dev.max()) if f_dev.size else 0.0,
        bound_xhat_pos_m=float(S[0]),
        bound_xhat_vel_m_s=float(S[1]),
        bound_u_n=u_bound,
        bound_force_n=pwm * (1 + 1e-6),
        ticks=n,
    )
