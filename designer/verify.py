"""Verification of a design before it is written: certificate, continuous loop, sampled loop.

Nothing here trusts the solver.  From P and K alone (x coordinates, u = -K x) it recomputes
the smallest mu0 and mu1 for which the paper's LMIs hold, evaluates each LMI's largest
eigenvalue at the values the method claimed, checks the closed loop is Hurwitz, simulates the
paper's disturbance exactly and checks ||p(t)|| <= mu rho and ||u(t)|| <= u_max, and then runs
the loop the firmware runs (sampled, estimated, saturated, with the gains it stores).

The certificate arithmetic (Boyd et al., invariant ellipsoids; the paper's (SASLINFOPT)), with
M = Acl P + P Acl' + alpha P, Acl = A - B_S K_S and V = x' P^-1 x:

* decay LMI [M, Bd; Bd', -alpha mu0 I] <= 0 with M < 0  <=>  mu0 >= lambda_max(Bd' (-M)^-1 Bd)
  / alpha, and then V(t) <= mu0 rho^2 for every ||d|| <= rho and x0 = 0;
* output LMI [-mu1 P, P Cc'; Cc P, -I] <= 0, Cc = C - D_S K_S  <=>  mu1 >= lambda_max(Cc P Cc'),
  so ||p|| <= sqrt(mu0 mu1) rho = mu rho;
* input LMI [-(u_max^2/rho^2) P, mu0 Y'; mu0 Y, -mu0 I] <= 0, Y = K P  <=>  the bound
  rho sqrt(mu0 lambda_max(K P K')) on ||u|| is at most u_max.

All matrices are evaluated in the solver's scaled coordinates x = T z (designer/model.py), where
they are well conditioned; mu0, mu1 and the signs of the eigenvalues do not depend on T.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray
from scipy.optimize import minimize_scalar

from designer.board_certificate import BoardBound
from designer.certificate import lyapunov_for_gain
from designer.config import Config
from designer.estimator import AlphaBeta, alpha_beta_gains
from designer.estimator_choice import BandwidthPoint, estimator_sweep, loop_at
from designer.exceptions import DesignDimension, VerificationFailed
from designer.lmi import disturbed_channels
from designer.model import Model, selection_vector
from designer.noise import NoiseResponse
from designer.sampled import SampledTrace, simulate_sampled
from designer.simulate import Trace, full_gain, simulate_closed_loop

__all__ = [
    "Certificate",
    "ContinuousCheck",
    "PeriodVerification",
    "SampledCheck",
    "best_alpha_certificate",
    "certify_firmware_gain",
    "certify_point",
    "check_continuous",
    "check_sampled",
    "require_passed",
    "verify_period",
]

Array = NDArray[np.float64]

# Relative tolerance on an LMI's largest eigenvalue (against the size of its blocks) and on
# the bounds: interior-point solvers stop at ~1e-8 relative gaps.
LMI_TOL = 1e-6
BOUND_TOL = 1e-6
# A closed loop is Hurwitz when its slowest mode decays faster than rounding could fake.
HURWITZ_RTOL = 1e-9


def _sym(X: Array) -> Array:
    return 0.5 * (X + X.T)


def _lmax(X: Array) -> float:
    return float(np.linalg.eigvalsh(_sym(X))[-1])


@dataclass(frozen=True)
class Certificate:
    """What P and K prove, recomputed from them alone.

    Attributes
    ----------
    mu0, mu1, mu : float
        The smallest values for which the LMIs hold at (P, K); mu = sqrt(mu0 mu1).  ``inf``
        when M is not negative definite (no decay-rate certificate at this alpha).
    u_bound : float
        Proven bound on ||u(t)||_2, N.
    decay_core : float
        lambda_max(M) in scaled coordinates; must be < 0.
    lmi_max_eig : dict
        ``decay``, ``output``, ``input``: largest eigenvalue of each LMI at the claimed mu0,
        mu1 (the certified ones when nothing was claimed); ``p_min``: P's smallest eigenvalue.
    holds : bool
        P > 0, M < 0, every LMI within tolerance at the claims, and u_bound <= u_max.
    reasons : list of str
        Why it does not hold (empty when it does).
    """

    mu0: float
    mu1: float
    mu: float
    u_bound: float
    decay_core: float
    lmi_max_eig: dict[str, float]
    holds: bool
    reasons: list[str] = field(default_factory=list)


def certify_point(
    model: Model,
    gamma: object,
    P: object,
    K: object,
    alpha: float,
    *,
    rho: float,
    u_max: float,
    mu0_claim: float | None = None,
    mu1_claim: float | None = None,
) -> Certificate:
    """Certify a design point (see the module docstring for the arithmetic)."""
    g = selection_vector(gamma, model.n_u)
    n = model.n_x
    Px = np.asarray(P, dtype=float)
    if Px.shape != (n, n):
        raise DesignDimension(f"P must be {n} x {n}, got shape {Px.shape}")
    Kf = full_gain(K, g, model.n_u, n)
    T = model.state_scaling()
    Ti = 1.0 / T
    Pz = _sym(Ti[:, None] * Px * Ti[None, :])
    Kz = Kf[g] * T[None, :]
    Az = Ti[:, None] * model.A * T[None, :]
    Bz = Ti[:, None] * model.Bu[:, g]
    Bdz = Ti[:, None] * model.Bd(g)
    Cz = model.C * T[None, :]
    Dz = model.D[:, g]
    reasons: list[str] = []

    p_min = float(np.linalg.eigvalsh(Pz)[0])
    if p_min <= 0:
        reasons.append(f"P is not positive definite (smallest eigenvalue {p_min:.3g})")
    Acl = Az - Bz @ Kz
    M = _sym(Acl @ Pz + Pz @ Acl.T + alpha * Pz)
    decay_core = _lmax(M)
    if decay_core < 0:
        mu0 = _lmax(Bdz.T @ np.linalg.solve(-M, Bdz)) / alpha
    else:
        mu0 = float("inf")
        reasons.append(
            f"A P + P A' - B Y - Y' B' + alpha P is not negative definite at alpha = {alpha} "
            f"(largest eigenvalue {decay_core:.3g}): no decay-rate certificate"
        )
    Cc = Cz - Dz @ Kz
    mu1 = max(_lmax(Cc @ Pz @ Cc.T), 0.0)
    mu = float(np.sqrt(mu0 * mu1))
    KPK = _lmax(Kz @ Pz @ Kz.T) if Kz.size else 0.0
    u_bound = float(rho * np.sqrt(mu0 * max(KPK, 0.0)))
    if not u_bound <= u_max * (1 + BOUND_TOL):
        reasons.append(f"the proven input bound {u_bound:.4g} N exceeds u_max = {u_max:.4g} N")

    m0 = mu0 if mu0_claim is None else float(mu0_claim)
    m1 = mu1 if mu1_claim is None else float(mu1_claim)
    n_d, n_p, n_s = Bdz.shape[1], Cz.shape[0], Kz.shape[0]
    Y = Kz @ Pz
    eig: dict[str, float] = {"p_min": p_min}
    if np.isfinite(m0):
        decay = np.block([[M, Bdz], [Bdz.T, -alpha * m0 * np.eye(n_d)]])
        eig["decay"] = _lmax(decay)
        u2 = u_max**2 / rho**2
        inp = np.block([[-u2 * Pz, m0 * Y.T], [m0 * Y, -m0 * np.eye(n_s)]])
        eig["input"] = _lmax(inp) if n_s else 0.0
        scales = {
            "decay": max(np.linalg.norm(M, 2), alpha * m0, 1e-300),
            "input": max(u2 * np.linalg.norm(Pz, 2), m0, 1e-300),
        }
    else:
        eig["decay"] = eig["input"] = float("inf")
        scales = {"decay": 1.0, "input": 1.0}
    out = np.block([[-m1 * Pz, Pz @ Cc.T], [Cc @ Pz, -np.eye(n_p)]])
    eig["output"] = _lmax(out)
    scales["output"] = max(m1 * np.linalg.norm(Pz, 2), 1.0)
    for name in ("decay", "output", "input"):
        if not eig[name] <= LMI_TOL * scales[name]:
            reasons.append(
                f"the {name} LMI does not hold at the claimed mu0 = {m0:.6g}, mu1 = {m1:.6g} "
                f"(largest eigenvalue {eig[name]:.3g})"
            )
    return Certificate(
        mu0=float(mu0),
        mu1=float(mu1),
        mu=mu,
        u_bound=u_bound,
        decay_core=decay_core,
        lmi_max_eig=eig,
        holds=not reasons,
        reasons=reasons,
    )


def certify_firmware_gain(
    model: Model,
    gamma: object,
    P: object,
    K_firmware: object,
    alpha: float,
    *,
    rho: float,
    u_max: float,
) -> Certificate:
    """The certificate of the gain the firmware stores (quantised), at the design's alpha.

    The designer's P is at the boundary of its LMIs, so a gain moved by quantisation often
    fails them there (measured: the default design's int16 gain, relative error 4e-4, leaves
    M with eigenvalue +8e-4); the Lyapunov matrix for the quantised gain itself
    (:func:`designer.certificate.lyapunov_for_gain`) is the best P for it, with M < 0 by
    construction.  Both are checked by :func:`certify_point` from (P, K) alone; the holding
    one with the smaller mu is returned (else the designer's P's, with its reasons).
    """
    g = selection_vector(gamma, model.n_u)
    Kf = full_gain(K_firmware, g, model.n_u, model.n_x)
    kw = dict(rho=rho, u_max=u_max)
    first = certify_point(model, g, P, Kf, alpha, **kw)
    X = lyapunov_for_gain(model, g, disturbed_channels(model, g), alpha, Kf)
    if X is None:
        return first
    second = certify_point(model, g, X, Kf, alpha, **kw)
    if second.holds and (not first.holds or second.mu < first.mu):
        return second
    return first


def best_alpha_certificate(
    model: Model,
    gamma: object,
    K: object,
    alpha: float,
    *,
    rho: float,
    u_max: float,
) -> tuple[float, Certificate] | None:
    """The smallest mu that certifies the gain K at any decay rate, with that rate.

    A design fixes alpha (the paper's search, or Scenario C's 0.1) and finds (P, K) there;
    the same K usually has a better certificate at another alpha (measured: the paper's
    method-A gain, designed at alpha = 0.169 with mu = 0.256, certifies mu = 0.148 at
    alpha = 0.51).  For each alpha the gain's own Lyapunov matrix
    (:func:`designer.certificate.lyapunov_for_gain`) is the best P, so this is a search in
    one variable: a log grid over alpha/100..100 alpha, refined around its best point.
    Every candidate is checked by :func:`certify_point` (the input bound included); None
    when no alpha certifies K.
    """
    g = selection_vector(gamma, model.n_u)
    Kf = full_gain(K, g, model.n_u, model.n_x)
    w = disturbed_channels(model, g)
    kw = dict(rho=rho, u_max=u_max)

    def at(log_a: float) -> Certificate | None:
        a = math.exp(log_a)
        X = lyapunov_for_gain(model, g, w, a, Kf)
        if X is None:
            return None
        c = certify_point(model, g, X, Kf, a, **kw)
        return c if c.holds else None

    grid = np.linspace(math.log(alpha / 100), math.log(alpha * 100), 41)
    certs = [at(t) for t in grid]
    mus = [c.mu if c is not None else math.inf for c in certs]
    i = int(np.argmin(mus))
    if not math.isfinite(mus[i]):
        return None
    lo, hi = grid[max(i - 1, 0)], grid[min(i + 1, len(grid) - 1)]
    # an uncertified alpha counts as far worse than the grid's best (a finite value: the
    # bounded search does arithmetic on it)
    worse = 1e6 * mus[i]
    res = minimize_scalar(lambda t: (c.mu if (c := at(t)) is not None else worse),
                          bounds=(lo, hi), method="bounded", options={"xatol": 1e-3})
    best = at(float(res.x))
    if best is None or best.mu > mus[i]:
        return math.exp(grid[i]), certs[i]  # type: ignore[return-value]
    return math.exp(float(res.x)), best


@dataclass(frozen=True)
class ContinuousCheck:
    """The continuous closed loop: eigenvalues and the paper's disturbance scenario."""

    hurwitz: bool
    max_real_eig: float
    t_end: float
    max_p_norm: float
    bound_p: float
    max_u_norm: float
    u_max: float
    max_abs_u: float
    ok: bool
    trace: Trace = field(repr=False, compare=False)

    def to_json(self) -> dict[str, Any]:
        return {
            "t_end": self.t_end,
            "max_p_norm": self.max_p_norm,
            "bound_p": self.bound_p,
            "max_u_norm": self.max_u_norm,
            "u_max": self.u_max,
            "max_abs_u": self.max_abs_u,
            "ok": self.ok,
        }


def check_continuous(
    model: Model, cfg: Config, gamma: object, K: object, mu: float
) -> ContinuousCheck:
    """Hurwitz test and exact simulation of d(t) = a cos(w t) from x0 = 0 over [0, t_end]."""
    g = selection_vector(gamma, model.n_u)
    Kf = full_gain(K, g, model.n_u, model.n_x)
    Acl = model.A - model.Bu @ Kf
    max_re = float(np.max(np.linalg.eigvals(Acl).real))
    # Hurwitz with a margin above rounding: the paper's open loop has real parts ~ -3e-14
    hurwitz = max_re < -HURWITZ_RTOL * max(np.linalg.norm(Acl, 2), 1.0)
    sim = cfg.simulation
    tr = simulate_closed_loop(
        model,
        Kf,
        g,
        t_end=sim.t_end_s,
        samples=sim.samples,
        amplitude=sim.disturbance_amplitude_N,
        omega=sim.disturbance_omega_rad_s,
    )
    rho, u_max = cfg.performance.rho, cfg.performance.u_max_N
    max_p = float(np.max(tr.norm("p")))
    max_u = float(np.max(tr.norm("u")))
    bound = mu * rho
    ok = hurwitz and max_p <= bound * (1 + BOUND_TOL) and max_u <= u_max * (1 + BOUND_TOL)
    return ContinuousCheck(
        hurwitz=bool(hurwitz),
        max_real_eig=max_re,
        t_end=sim.t_end_s,
        max_p_norm=max_p,
        bound_p=bound,
        max_u_norm=max_u,
        u_max=u_max,
        max_abs_u=float(np.max(np.abs(tr.u))),
        ok=bool(ok),
        trace=tr,
    )


@dataclass(frozen=True)
class SampledCheck:
    """The firmware's loop: spectral radius, simulated mu, saturation.

    ``mu_sampled`` is max_k ||p_k|| / rho of the linear sampled loop (estimator, ZOH, the
    gains the firmware stores); ``margin`` = 1 - mu_sampled / mu, the fraction of the
    certified continuous bound left (>= -tolerance passes); ``deviation`` compares with the
    continuous simulation of the same scenario.  The saturated run clips every ESA at the
    force range: its ``mu_saturated`` is reported, and judged only when the design was asked
    to respect the per-actuator limit (``performance.per_actuator_limit``), because the L-inf
    certificate speaks of the linear loop; ``linear_amplitude_N`` is the disturbance
    amplitude up to which no ESA saturates.  ``max_abs_position_m`` (linear run) against
    ``adc_range_m`` (the firmware's valid ADC window around zero) says whether the sensors
    would stay in range; informative, since the firmware treats leaving it as a fault.
    """

    rate_hz: float
    spectral_radius: float
    mu_sampled: float
    mu_continuous_sim: float
    margin: float
    tolerance: float
    deviation: float
    force_limit_N: float
    max_abs_u_demand: float
    linear_amplitude_N: float
    saturates: bool
    mu_saturated: float
    saturation_judged: bool
    max_abs_position_m: float
    adc_range_m: float
    ok: bool
    # the same loop with the board's delay (firmware/timing.py: sample age + the step),
    # NaN where no firmware model applies (float gains, a network larger than one board)
    loop_delay_s: float = float("nan")
    spectral_radius_delayed: float = float("nan")
    # informative: the forces' and the estimate's RMS response to the sensors' noise
    # (designer/noise.py), in the loop with the board's delay where it is modelled
    noise: NoiseResponse | None = None
    # informative: the same loop for other estimator bandwidths (designer/estimator_choice.py)
    estimator_sweep: list[BandwidthPoint] = field(default_factory=list)
    # informative: the certified bound of the board's linear loop (designer/board_certificate)
    board: BoardBound | None = None

    @property
    def delay_failure(self) -> str | None:
        """Why the loop as the board runs it (with its delay) is not stable, or None.

        A failure like the undelayed loop's: the board runs the delayed one.  The designer
        does not design for the delay (the certificate is for the undelayed loop), so the
        remedy is in the configuration.
        """
        if not self.spectral_radius_delayed >= 1.0:
            return None
        return (
            f"with the board's loop delay of {1e3 * self.loop_delay_s:.2f} ms (the sensors' "
            f"mean age at the tick plus the step until the PWM takes the new duty, "
            f"firmware/timing.py) the sampled loop is unstable (spectral radius "
            f"{self.spectral_radius_delayed:.5f}, {self.spectral_radius:.5f} without it): on "
            "the board the muscle would oscillate until a sensor leaves its window. A faster "
            "estimator shortens the loop's lag: raise firmware.estimator_bandwidth_hz (on the "
            "paper's network 25 Hz fails for all 8 ESAs, 40 Hz passes every example design)"
        )

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def check_sampled(
    model: Model,
    cfg: Config,
    gamma: object,
    K: object,
    mu: float,
    mu_continuous_sim: float,
    *,
    K_firmware: object | None = None,
    gains: AlphaBeta | None = None,
    gain_bits: int = 16,
) -> tuple[SampledCheck, dict[str, SampledTrace]]:
    """Run the sampled loop (designer/sampled.py) and judge it.

    Returns the check and the traces ``{"linear": ..., "saturated": ...}`` (empty when the
    loop is unstable, which is not simulated).

    ``K_firmware`` is the gain the firmware stores (e.g. quantised by the codegen); the
    designer's own K when None.  ``gain_bits``: its gain word, which sets the step's length
    and so the board's loop delay.
    """
    g = selection_vector(gamma, model.n_u)
    Kuse = full_gain(K if K_firmware is None else K_firmware, g, model.n_u, model.n_x)
    fw, sim, perf = cfg.firmware, cfg.simulation, cfg.performance
    if gains is None:
        gains = alpha_beta_gains(fw.estimator_bandwidth_hz, fw.control_rate_hz)
    f_max = cfg.actuator.max_force_N
    # the loop with the board's delay (NaN: no model; beyond Ts the step overruns), its
    # certified bound and its noise, then the same at the other estimator bandwidths
    delay = _board_loop_delay(model, cfg, g, gain_bits)
    kw_loop = dict(delay_s=delay, rho=perf.rho, force_range_N=f_max,
                   sensor_rms_m=fw.adc.noise_counts_rms * fw.adc.metres_per_count)
    here = loop_at(model, Kuse, g, gains, **kw_loop)
    radius, radius_delayed = here.spectral_radius, here.spectral_radius_delayed
    sweep = estimator_sweep(model, Kuse, g, rate_hz=gains.rate_hz, known=here, **kw_loop)
    amp = sim.disturbance_amplitude_N
    tol = sim.sampled_mu_tolerance
    kw = dict(t_end=sim.t_end_s, amplitude=amp, omega=sim.disturbance_omega_rad_s)
    inf = float("inf")
    traces: dict[str, SampledTrace] = {}
    if radius < 1:
        with np.errstate(over="ignore", invalid="ignore"):
            lin = simulate_sampled(model, Kuse, g, gains, force_limit=None, **kw)
            sat_trace = simulate_sampled(model, Kuse, g, gains, force_limit=f_max, **kw)
        mu_s = float(np.max(lin.norm("p"))) / perf.rho
        max_dem = float(np.max(np.abs(lin.u_demand)))
        mu_sat = float(np.max(sat_trace.norm("p"))) / perf.rho
        saturates = sat_trace.saturated
        lin_amp = amp * f_max / max_dem if max_dem > 0 else inf
        max_pos = float(np.max(np.abs(lin.x[:, : model.n_mass])))
        traces = {"linear": lin, "saturated": sat_trace}
    else:
        mu_s = max_dem = mu_sat = lin_amp = max_pos = inf
        saturates = True
    margin = 1.0 - mu_s / mu if mu > 0 else -inf
    deviation = mu_s / mu_continuous_sim - 1.0 if mu_continuous_sim > 0 else inf
    judged = perf.per_actuator_limit
    a = fw.adc
    adc_range = min(a.zero_count - a.valid_min_count, a.valid_max_count - a.zero_count)
    adc_range *= a.metres_per_count
    # the delayed loop is judged where the firmware's timing model applies (not NaN)
    ok = radius < 1 and margin >= -tol and not radius_delayed >= 1.0
    if judged:
        ok = ok and mu_sat <= mu * (1 + tol)
    check = SampledCheck(
        rate_hz=float(gains.rate_hz),
        spectral_radius=radius,
        mu_sampled=mu_s,
        mu_continuous_sim=mu_continuous_sim,
        margin=margin,
        tolerance=tol,
        deviation=deviation,
        force_limit_N=f_max,
        max_abs_u_demand=max_dem,
        linear_amplitude_N=lin_amp,
        saturates=bool(saturates),
        mu_saturated=mu_sat,
        saturation_judged=judged,
        max_abs_position_m=max_pos,
        adc_range_m=adc_range,
        ok=bool(ok),
        loop_delay_s=delay,
        spectral_radius_delayed=radius_delayed,
        noise=here.noise,
        estimator_sweep=sweep,
        board=here.board,
    )
    return check, traces


def _board_loop_delay(model: Model, cfg: Config, g: Any, gain_bits: int) -> float:
    """The firmware's sample-to-force delay for this design, NaN where it has no model."""
    from firmware.design_io import fits_one_board
    from firmware.timing import loop_delay_s

    if cfg.firmware.number_format != "fixed" or not fits_one_board(model.n_x, model.n_u):
        return float("nan")
    return loop_delay_s(int(np.count_nonzero(g)), model.n_x, model.n_mass,
                        cfg.firmware.pwm_frequency_hz, gain_bits)


@dataclass(frozen=True)
class PeriodVerification:
    """Everything verified about one period's design; ``passed`` gates writing it."""

    certificate: Certificate
    continuous: ContinuousCheck
    sampled: SampledCheck
    sampled_traces: dict[str, SampledTrace] = field(repr=False, compare=False)
    # the firmware's quantised gain's own certificate (None: the firmware runs K itself)
    firmware_certificate: Certificate | None = None
    gain_bits: int | None = None
    # the best certificate of the gains that run (the firmware's, else the design's) over
    # the decay rate, and that rate (best_alpha_certificate); None when none holds
    best_alpha: tuple[float, Certificate] | None = None
    # design.target_mu2 when the selection was made to meet it (methods B and C): the
    # firmware's gains must meet it too
    target_mu2: float | None = None

    @property
    def reasons(self) -> list[str]:
        out = list(self.certificate.reasons)
        fc = self.firmware_certificate
        # the finer gain word the firmware could store instead
        fix = ("set [firmware] gain_bits = 16" if self.gain_bits == 8
               else "set [firmware] number_format = \"float\"")
        if fc is not None and not fc.holds:
            out.append(f"the firmware's {self.gain_bits}-bit gains lose the certificate ("
                       + "; ".join(fc.reasons) + f"): {fix}")
        elif (fc is not None and self.target_mu2 is not None
              and not self.firmware_mu**2 <= self.target_mu2 * (1 + BOUND_TOL)):
            out.append(f"the firmware's {self.gain_bits}-bit gains certify mu^2 = "
                       f"{self.firmware_mu**2:.6g} at best, above design.target_mu2 = "
                       f"{self.target_mu2} that the selection was made for (the designed "
                       f"gain: {self.certificate.mu**2:.6g}): {fix}, or raise "
                       "design.target_mu2")
        c, s = self.continuous, self.sampled
        if not c.hurwitz:
            out.append(f"the closed loop is not Hurwitz (largest real part {c.max_real_eig:.3g})")
        if not c.max_p_norm <= c.bound_p * (1 + BOUND_TOL):
            out.append(
                f"simulated max ||p(t)|| = {c.max_p_norm:.4g} exceeds mu rho = {c.bound_p:.4g}"
            )
        if not c.max_u_norm <= c.u_max * (1 + BOUND_TOL):
            out.append(f"simulated max ||u(t)|| = {c.max_u_norm:.4g} exceeds u_max = {c.u_max}")
        if s.delay_failure is not None and s.spectral_radius < 1:
            out.append(s.delay_failure)
        if not s.spectral_radius < 1:
            out.append(
                f"the sampled loop at {s.rate_hz:g} Hz with the estimator is unstable "
                f"(spectral radius {s.spectral_radius:.6f}); raise firmware.control_rate_hz "
                "or firmware.estimator_bandwidth_hz"
            )
        elif s.margin < -s.tolerance:
            out.append(
                f"the sampled loop's mu = {s.mu_sampled:.4g} exceeds the continuous mu = "
                f"{self.certificate.mu:.4g} by more than {100 * s.tolerance:g} %"
            )
        if s.saturation_judged and not s.mu_saturated <= self.certificate.mu * (1 + s.tolerance):
            out.append(
                f"with the per-actuator force limit {s.force_limit_N:.4g} N the sampled loop "
                f"reaches mu = {s.mu_saturated:.4g} > {self.certificate.mu:.4g}"
            )
        return out

    @property
    def firmware_mu(self) -> float:
        """The smallest certified mu of the firmware's gains: at the design's alpha or at
        the best one."""
        fc = self.firmware_certificate
        mu = math.inf if fc is None or not fc.holds else fc.mu
        if self.best_alpha is not None and self.firmware_certificate is not None:
            mu = min(mu, self.best_alpha[1].mu)
        return mu

    @property
    def passed(self) -> bool:
        return not self.reasons

    def to_json(self) -> dict[str, Any]:
        c, fc = self.continuous, self.firmware_certificate
        return {
            "hurwitz": c.hurwitz,
            "max_real_eig": c.max_real_eig,
            "sim": c.to_json(),
            "sampled": self.sampled.to_json(),
            "firmware_gains": None if fc is None else {
                "gain_bits": self.gain_bits, "mu": fc.mu, "mu0": fc.mu0, "mu1": fc.mu1,
                "u_bound": fc.u_bound, "certified": fc.holds,
            },
            "best_alpha": None if self.best_alpha is None else {
                "alpha": self.best_alpha[0], "mu": self.best_alpha[1].mu,
                "mu0": self.best_alpha[1].mu0, "mu1": self.best_alpha[1].mu1,
                "u_bound": self.best_alpha[1].u_bound,
                "gains": "firmware" if fc is not None else "design",
            },
            "passed": self.passed,
            "reasons": self.reasons,
        }


def verify_period(
    model: Model,
    cfg: Config,
    gamma: object,
    P: object,
    K: object,
    alpha: float,
    *,
    mu0_claim: float | None = None,
    mu1_claim: float | None = None,
    K_firmware: object | None = None,
    gain_bits: int = 16,
    target_mu2: float | None = None,
) -> PeriodVerification:
    """Certify, simulate and sample one period's design (see the module docstring); with
    ``K_firmware`` (the firmware's quantised gain, of ``gain_bits``-bit words) certify that
    gain as well and run the sampled loop with it, and hold it to ``target_mu2`` when the
    design was made to meet one."""
    perf = cfg.performance
    cert = certify_point(
        model,
        gamma,
        P,
        K,
        alpha,
        rho=perf.rho,
        u_max=perf.u_max_N,
        mu0_claim=mu0_claim,
        mu1_claim=mu1_claim,
    )
    cont = check_continuous(model, cfg, gamma, K, cert.mu)
    samp, straces = check_sampled(
        model, cfg, gamma, K, cert.mu, cont.max_p_norm / perf.rho, K_firmware=K_firmware,
        gain_bits=gain_bits,
    )
    fw_cert = None if K_firmware is None else certify_firmware_gain(
        model, gamma, P, K_firmware, alpha, rho=perf.rho, u_max=perf.u_max_N)
    best = best_alpha_certificate(model, gamma, K if K_firmware is None else K_firmware, alpha,
                                  rho=perf.rho, u_max=perf.u_max_N)
    return PeriodVerification(
        certificate=cert, continuous=cont, sampled=samp, sampled_traces=straces,
        firmware_certificate=fw_cert, gain_bits=None if K_firmware is None else gain_bits,
        target_mu2=target_mu2, best_alpha=best,
    )


def require_passed(results: list[PeriodVerification]) -> None:
    """Raise :class:`VerificationFailed` listing every reason when any period failed."""
    lines = [f"period {j}: {r}" for j, v in enumerate(results) for r in v.reasons]
    if lines:
        raise VerificationFailed("the design failed verification and was not written:\n  "
                                 + "\n  ".join(lines))
