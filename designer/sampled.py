"""The loop as the firmware runs it: sampled, estimated, saturated, with the gains it stores.

Per control tick k (t_k = k Ts), in this order, exactly as the firmware core does it:

1. measure the positions y_k = x_p(t_k) (optionally through the 10-bit ADC: counts =
   floor(zero_count + x / metres_per_count + 1/2) clipped to 0..1023, read back as
   (counts - zero_count) metres_per_count, as hil/adc.py and the firmware do);
2. update the alpha-beta estimator (designer/estimator.py) with y_k, giving x̂_k, v̂_k;
3. u_k = -K [x̂_k; v̂_k] (only active ESAs have non-zero rows), then clip every ESA to
   [-f_max, f_max] (the force range of the force-voltage map);
4. hold u_k constant over [t_k, t_k + Ts) (zero-order hold on the PWM).

The plant between ticks is propagated exactly: ZOH for u and, for the disturbance
d(t) = a cos(w t), an oscillator appended to the state, so d varies continuously between
ticks as it does in reality.  The estimator starts at x̂ = v̂ = 0, the plant at x = 0.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray

from designer.config import AdcConfig
from designer.estimator import AlphaBeta, estimator_matrices, estimator_step
from designer.model import Model, selection_vector
from designer.simulate import full_gain, oscillator_system

__all__ = [
    "LoopMatrices",
    "SampledTrace",
    "augmented_loop",
    "discretise",
    "loop_matrices",
    "simulate_sampled",
    "spectral_radius",
]

Array = NDArray[np.float64]
ADC_MAX_COUNT = 1023  # 10-bit converter


@dataclass(frozen=True)
class SampledTrace:
    """Every tick of a sampled-loop run (row k is tick k at time t[k]).

    Attributes
    ----------
    t : (n_k,) tick times, s
    x : (n_k, n_x) plant state at the tick, before the input of that tick acts
    y : (n_k, n_mass) measured positions (after ADC rounding when a quantum is given)
    xhat, vhat : (n_k, n_mass) estimates after the update of that tick
    u_demand : (n_k, n_u) -K [x̂; v̂] before saturation, N
    u : (n_k, n_u) applied (saturated) force held over the tick, N
    d : (n_k, n_d) disturbance at the tick, N
    p : (n_k, n_p) performance output C x + D u at the tick
    saturated : bool, whether any ESA hit its force limit
    """

    t: Array
    x: Array
    y: Array
    xhat: Array
    vhat: Array
    u_demand: Array
    u: Array
    d: Array
    p: Array
    saturated: bool

    def norm(self, name: str) -> Array:
        """Euclidean norm over channels at every tick."""
        return np.linalg.norm(getattr(self, name), axis=1)


def discretise(A: Array, B: Array, Ts: float) -> tuple[Array, Array]:
    """Zero-order-hold discretisation (Ad, Bd) of x' = A x + B u at period Ts (exact)."""
    n, m = B.shape
    blk = np.zeros((n + m, n + m))
    blk[:n, :n] = A
    blk[:n, n:] = B
    E = sla.expm(blk * Ts)
    return E[:n, :n], E[:n, n:]


@dataclass(frozen=True)
class LoopMatrices:
    """The linear sampled loop z_{k+1} = Phi z_k + N n_k, n_k the sensors' measurement noise
    at tick k (metres), and the estimate e_k = [x̂_k; v̂_k] = E z_k + G n_k it acts on."""

    Phi: Array
    N: Array
    E: Array
    G: Array
    K: Array  # the full n_u x n_x gain, u_k = -K e_k


def loop_matrices(
    model: Model, K: object, gamma: object, gains: AlphaBeta, delay_s: float = 0.0
) -> LoopMatrices:
    """The linear sampled loop (no saturation) on z_k = [x_k; x̂_{k-1}; v̂_{k-1}].

    With ``delay_s`` = tau in (0, Ts] the force computed from the samples of tick k acts from
    tau after them (the board's sample age plus its computation, firmware/timing.py), the
    previous force until then, and z_k also holds u_{k-1}: the exact discretisation of the
    split hold, x_{k+1} = e^{A (Ts - tau)} (e^{A tau} x_k + B_tau u_{k-1}) + B_{Ts - tau} u_k.
    """
    g = selection_vector(gamma, model.n_u)
    Kf = full_gain(K, g, model.n_u, model.n_x)
    n_m, n_x, n_u = model.n_mass, model.n_x, model.n_u
    if not 0.0 <= delay_s <= gains.Ts:
        raise ValueError(f"augmented_loop: delay_s = {delay_s} must lie in [0, Ts = {gains.Ts}]")
    F, G = estimator_matrices(n_m, gains)
    Cy = np.hstack([np.eye(n_m), np.zeros((n_m, n_x - n_m))])
    # estimate after the update: e_k = F e_{k-1} + G (Cy x_k + n_k) ; u_k = -K e_k
    if delay_s == 0.0:
        Ad, Bud = discretise(model.A, model.Bu, gains.Ts)
        n_z = n_x + 2 * n_m
        E = np.hstack([G @ Cy, F])  # e_k as a function of z_k
        U = -Kf @ E  # u_k as a function of z_k
        Phi = np.zeros((n_z, n_z))
        Phi[:n_x] = np.hstack([Ad, np.zeros((n_x, 2 * n_m))]) + Bud @ U
        Phi[n_x:] = E
        N = np.vstack([-Bud @ Kf @ G, G])
        return LoopMatrices(Phi, N, E, G, Kf)
    A1, B1 = discretise(model.A, model.Bu, delay_s)
    A2, B2 = discretise(model.A, model.Bu, gains.Ts - delay_s)
    n_z = n_x + 2 * n_m + n_u
    E = np.hstack([G @ Cy, F, np.zeros((2 * n_m, n_u))])
    U = -Kf @ E
    Phi = np.zeros((n_z, n_z))
    Phi[:n_x] = np.hstack([A2 @ A1, np.zeros((n_x, 2 * n_m)), A2 @ B1]) + B2 @ U
    Phi[n_x:n_x + 2 * n_m] = E
    Phi[n_x + 2 * n_m:] = U
    N = np.vstack([-B2 @ Kf @ G, G, -Kf @ G])
    return LoopMatrices(Phi, N, E, G, Kf)


def augmented_loop(
    model: Model, K: object, gamma: object, gains: AlphaBeta, delay_s: float = 0.0
) -> Array:
    """The loop matrix of :func:`loop_matrices`, whose spectral radius decides the stability
    of the loop the firmware runs."""
    return loop_matrices(model, K, gamma, gains, delay_s).Phi


def spectral_radius(M: Array) -> float:
    """Largest eigenvalue magnitude."""
    return float(np.max(np.abs(np.linalg.eigvals(M))))


def simulate_sampled(
    model: Model,
    K: object,
    gamma: object,
    gains: AlphaBeta,
    *,
    t_end: float,
    amplitude: float,
    omega: float,
    force_limit: float | None,
    adc: AdcConfig | None = None,
) -> SampledTrace:
    """Simulate the firmware's loop tick by tick (see the module docstring for the order).

    Parameters
    ----------
    model : Model
        The network; its ``Bd(gamma)`` says where the disturbance enters.
    K : array
        n_u x n_x (zero rows for inactive ESAs) or n_s x n_x; pass the quantised gains the
        firmware stores to see their effect.
    gamma : sequence of 0/1
        The active ESAs.
    gains : AlphaBeta
        Estimator gains and the control rate (Ts = gains.Ts).
    t_end : float
        Duration, s; ticks at 0, Ts, ..., <= t_end.
    amplitude, omega : float
        d(t) = amplitude cos(omega t) on every disturbance channel.
    force_limit : float or None
        Per-ESA saturation |u_i| <= force_limit, N; None for the linear loop.
    adc : AdcConfig or None
        The position sensors' calibration (``cfg.firmware.adc``) to quantise the
        measurements as the 10-bit ADC does; None for exact positions.

    Returns
    -------
    SampledTrace
        States, measurements, estimates, demanded and applied inputs at every tick.
    """
    g = selection_vector(gamma, model.n_u)
    Kf = full_gain(K, g, model.n_u, model.n_x)
    Bd = model.Bd(g)
    n_x, n_u, n_m = model.n_x, model.n_u, model.n_mass
    Ts = gains.Ts
    # exact propagator of [x; cos; sin] under a held u (Van Loan block exponential)
    H = oscillator_system(model.A, Bd, amplitude, omega)
    n_h = n_x + 2
    blk = np.zeros((n_h + n_u, n_h + n_u))
    blk[:n_h, :n_h] = H
    blk[:n_x, n_h:] = model.Bu
    E = sla.expm(blk * Ts)
    Phi, Gam = E[:n_h, :n_h], E[:n_h, n_h:]
    n_k = int(np.floor(t_end / Ts + 1e-9)) + 1
    t = np.arange(n_k) * Ts
    xs = np.empty((n_k, n_x))
    ys = np.empty((n_k, n_m))
    xh = np.empty((n_k, n_m))
    vh = np.empty((n_k, n_m))
    ud = np.empty((n_k, n_u))
    ua = np.empty((n_k, n_u))
    xi = np.zeros(n_h)
    xhat = np.zeros(n_m)
    vhat = np.zeros(n_m)
    saturated = False
    for k in range(n_k):
        xi[n_x], xi[n_x + 1] = np.cos(omega * t[k]), np.sin(omega * t[k])
        x = xi[:n_x]
        y = x[:n_m]
        if adc is not None:
            q, z = adc.metres_per_count, adc.zero_count
            counts = np.clip(np.floor(z + y / q + 0.5), 0, ADC_MAX_COUNT)
            y = (counts - z) * q
        xhat, vhat = estimator_step(xhat, vhat, y, gains)
        demand = -Kf @ np.concatenate([xhat, vhat])
        applied = demand
        if force_limit is not None:
            applied = np.clip(demand, -force_limit, force_limit)
            saturated = saturated or bool(np.any(applied != demand))
        xs[k], ys[k], xh[k], vh[k], ud[k], ua[k] = x, y, xhat, vhat, demand, applied
        xi = Phi @ xi + Gam @ applied
    d = amplitude * np.cos(omega * t)[:, None] * np.ones(Bd.shape[1])
    p = xs @ model.C.T + ua @ model.D.T
    return SampledTrace(
        t=t, x=xs, y=ys, xhat=xh, vhat=vh, u_demand=ud, u=ua, d=d, p=p, saturated=saturated
    )
