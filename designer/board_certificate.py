"""A certified bound on ||p(t)|| for the loop the board runs, not the continuous one.

The paper's certificate (designer/verify.py) is for u = -K x acting continuously on the
exact state.  The board samples the positions at 500 Hz, estimates the velocities with the
alpha-beta filter, applies the firmware's quantised gains to the estimate, and the force
acts a delay tau after the samples (firmware/timing.py).  This module bounds the
performance output of that loop, linear (no saturation) and without the ADC's rounding,
for every disturbance with ||d(t)||_2 <= rho, at every instant (on a grid of each tick).

The arithmetic, with z_k = [x_k; x̂_{k-1}; v̂_{k-1}(; u_{k-1})] (designer/sampled.py):

1. Over one tick the disturbance adds w_k = int_0^Ts e^{A (Ts - s)} Bd d(t_k + s) ds to x.
   For any unit vector v, v'w_k <= rho int ||Bd' e^{A' s} v|| ds <= rho sqrt(Ts v' G v)
   (Cauchy-Schwarz), G = int_0^Ts e^{A s} Bd Bd' e^{A' s} ds, so w_k lies in the ellipsoid
   E(rho^2 Ts G) = {rho L xi : ||xi|| <= 1}, L L' = Ts G.  The same holds on [0, s] with
   s G(s).
2. z_{k+1} = Phi z_k + N w_k with N = [I; 0].  If z_k is in E(X), z_{k+1} is in
   E(Phi X Phi') + E(rho^2 N L L' N'), which lies in E(X') for X' = Phi X Phi' / (1 - lam)
   + rho^2 N L L' N' / lam, any lam in (0, 1) (the sum of two ellipsoids).  So the solution
   X_lam of the Stein equation X = Phi X Phi' / (1 - lam) + rho^2 N L L' N' / lam, which
   exists when rho(Phi)^2 < 1 - lam, bounds every z_k from z_0 = 0: z_k in E(X_lam).  It is
   the smallest such X for that lam, the discrete analogue of the continuous
   designer.certificate.lyapunov_for_gain.
3. Inside tick k, at t_k + s: x = Psi_s z_k + (the disturbance of [0, s] in E(rho^2 s G(s))),
   and p = C x + D u with u the force acting then (u_{k-1} before tau, u_k after).  So
   ||p|| <= sqrt(lmax(Cp_s X_lam Cp_s')) + rho sqrt(s lmax(C G(s) C')).

mu_board = max over the grid of s of that bound / rho, minimised over lam.  It bounds the
continuous-time output of the board's linear loop at the grid's instants (8 a tick, and
both sides of tau): every step of the argument is an inclusion, so it is a certificate, and
it is usually conservative by the triangle inequality of 3 and the lam of 2.  The Stein
equation is solved with a small extra term (1e-9 relative) on its right-hand side, so that
rounding cannot make X_lam too small.
"""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass
from typing import Any

import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray
from scipy.optimize import minimize_scalar

from designer.estimator import AlphaBeta
from designer.model import Model, selection_vector
from designer.sampled import discretise, loop_matrices, spectral_radius

__all__ = [
    "GRID_PER_TICK",
    "BoardBound",
    "board_bound",
    "disturbance_gramian",
    "peak_bound",
    "reachable_ellipsoid",
]

Array = NDArray[np.float64]
GRID_PER_TICK = 8  # instants s = j Ts / 8 inside each tick (and both sides of the delay)
STEIN_RTOL = 1e-9


@dataclass(frozen=True)
class BoardBound:
    """The certified bound of the board's loop (see the module docstring)."""

    mu_board: float          # sup ||p(t)|| / rho over the grid, certified
    mu_ticks: float          # the same at the sampling instants only (s = 0)
    lam: float               # the minimising lam
    delay_s: float

    def to_json(self) -> dict[str, Any]:
        return asdict(self)


def disturbance_gramian(A: Array, Bd: Array, s: float) -> Array:
    """G(s) = int_0^s e^{A t} Bd Bd' e^{A' t} dt (Van Loan's block exponential)."""
    n = A.shape[0]
    M = np.zeros((2 * n, 2 * n))
    M[:n, :n] = -A
    M[:n, n:] = Bd @ Bd.T
    M[n:, n:] = A.T
    F = sla.expm(M * s)
    G = F[n:, n:].T @ F[:n, n:]
    return 0.5 * (G + G.T)


def _lmax(M: Array) -> float:
    return float(np.linalg.eigvalsh(0.5 * (M + M.T))[-1]) if M.size else 0.0


def reachable_ellipsoid(Phi: Array, W: Array, lam: float) -> Array:
    """X with z_{k+1} = Phi z_k + w_k, w_k in E(W), z_0 = 0 => every z_k in E(X): the Stein
    solution of X = Phi X Phi' / (1 - lam) + W / lam (needs rho(Phi)^2 < 1 - lam)."""
    return sla.solve_discrete_lyapunov(Phi / math.sqrt(1.0 - lam), W / lam)


def peak_bound(Phi: Array, W: Array, C: Array, lam: float) -> float:
    """The bound sup_k ||C z_k|| <= sqrt(lmax(C X C')) of :func:`reachable_ellipsoid`."""
    X = reachable_ellipsoid(Phi, W, lam)
    return math.sqrt(max(_lmax(C @ X @ C.T), 0.0))


def _output_maps(model: Model, Kf: Array, gains: AlphaBeta, delay_s: float, E: Array,
                 n_z: int) -> list[tuple[float, Array]]:
    """(s, Cp_s) with p(t_k + s) = Cp_s z_k + C (disturbance of [0, s]) on the grid."""
    n_x, n_u = model.n_x, model.n_u
    C, D, A, B = model.C, model.D, model.A, model.Bu
    U_now = -Kf @ E                                  # u_k as a function of z_k
    U_prev = np.zeros((n_u, n_z))
    if delay_s > 0:
        U_prev[:, n_x + E.shape[0]:] = np.eye(n_u)   # u_{k-1}, the last block of z_k
    Sx = np.zeros((n_x, n_z))
    Sx[:, :n_x] = np.eye(n_x)
    Ts = gains.Ts
    # (s, whether the previous force still acts): the grid, and both sides of the switch
    # of force at the delay, where p jumps by D (u_k - u_{k-1})
    instants = sorted({(j * Ts / GRID_PER_TICK, j * Ts / GRID_PER_TICK < delay_s)
                       for j in range(GRID_PER_TICK)}
                      | ({(delay_s, True), (delay_s, False)} if 0 < delay_s < Ts else set()))
    def hold(t: float) -> tuple[Array, Array]:
        return discretise(A, B, t) if t > 0 else (np.eye(n_x), np.zeros_like(B))

    # x at the delay, when the new force takes over, as a function of z_k
    A1, B1 = hold(delay_s)
    at_delay = A1 @ Sx + B1 @ U_prev
    maps = []
    for s, before in instants:
        if before:
            As, Bs = hold(s)
            maps.append((s, C @ (As @ Sx + Bs @ U_prev) + D @ U_prev))
        else:
            A2, B2 = hold(s - delay_s)
            maps.append((s, C @ (A2 @ at_delay + B2 @ U_now) + D @ U_now))
    return maps


def board_bound(
    model: Model,
    K: object,
    gamma: object,
    gains: AlphaBeta,
    *,
    rho: float,
    delay_s: float = 0.0,
) -> BoardBound | None:
    """The certified mu of the board's linear loop; None when it is not stable."""
    g = selection_vector(gamma, model.n_u)
    lm = loop_matrices(model, K, g, gains, delay_s)
    r = spectral_radius(lm.Phi)
    if not r < 1.0:
        return None
    n_x = model.n_x
    n_z = lm.Phi.shape[0]
    # scaled coordinates (x = T xi, the estimate in the same units, forces in N): the
    # positions and velocities differ by w ~ 1e2 and the Stein solve stays well conditioned
    T = model.state_scaling()
    Tz = np.concatenate([T, T, np.ones(n_z - 2 * n_x)])
    Phi = lm.Phi * Tz[None, :] / Tz[:, None]
    Bd = model.Bd(g)
    Ts = gains.Ts
    W = np.zeros((n_z, n_z))
    W[:n_x, :n_x] = Ts * disturbance_gramian(model.A, Bd, Ts) * rho**2
    W = W / Tz[:, None] / Tz[None, :]
    W += STEIN_RTOL * max(float(np.linalg.norm(W, 2)), 1e-300) * np.eye(n_z)
    maps = [(s, Cp * Tz[None, :]) for s, Cp in
            _output_maps(model, lm.K, gains, delay_s, lm.E, n_z)]
    # the disturbance's own share inside the tick, independent of lam
    inner = {s: (rho * math.sqrt(s * _lmax(model.C @ disturbance_gramian(model.A, Bd, s)
                                          @ model.C.T)) if s > 0 else 0.0)
             for s, _ in maps}

    def bounds(lam: float) -> list[float]:
        X = reachable_ellipsoid(Phi, W, lam)
        return [math.sqrt(max(_lmax(Cp @ X @ Cp.T), 0.0)) + inner[s] for s, Cp in maps]

    hi = 1.0 - r * r
    # lam in (0, 1 - r^2): X_lam blows up at both ends
    res = minimize_scalar(lambda t: max(bounds(hi * t)), bounds=(1e-6, 1 - 1e-6),
                          method="bounded", options={"xatol": 1e-4})
    lam = hi * float(res.x)
    b = bounds(lam)
    return BoardBound(mu_board=max(b) / rho, mu_ticks=b[0] / rho, lam=lam, delay_s=delay_s)
