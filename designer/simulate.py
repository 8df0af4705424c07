"""Exact simulation of the continuous closed loop under the paper's sinusoidal disturbance.

The loop x' = (A - B K) x + Bd d(t), d(t) = a cos(w t) on every channel, is LTI with a
sinusoidal input, so it is simulated *exactly* on a grid: the oscillator that generates d is
appended to the state (c' = -w s, s' = w c, d = a c), and the augmented autonomous system is
advanced by one matrix exponential per step.  No integrator error, no resonance trouble, and
it stays accurate on the paper's open loop, whose damping is ~1e-16 (an ODE solver would
report its own error there, not the plant's).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray

from designer.exceptions import DesignDimension
from designer.model import Model, selection_vector

__all__ = [
    "Trace",
    "full_gain",
    "oscillator_system",
    "simulate_closed_loop",
    "simulate_lti_cosine",
]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Trace:
    """A simulated run on a time grid.

    Attributes
    ----------
    t : (n_t,) array, s
    x : (n_t, n_x) array, state [positions m; velocities m/s]
    u : (n_t, n_u) array, N, one column per ESA (zero for inactive ESAs)
    d : (n_t, n_d) array, N, the disturbance channels
    p : (n_t, n_p) array, performance output p = C x + D u
    """

    t: Array
    x: Array
    u: Array
    d: Array
    p: Array

    def norm(self, name: str) -> Array:
        """Euclidean norm over channels of ``x``, ``u``, ``d`` or ``p`` at every time."""
        return np.linalg.norm(getattr(self, name), axis=1)


def full_gain(K: object, gamma: object, n_u: int, n_x: int) -> Array:
    """The gain as n_u x n_x with zero rows for inactive ESAs.

    Accepts either that form (rows of inactive ESAs must then be zero) or the n_s x n_x gain
    of the active ESAs only, so callers need not care which one a method returns.
    """
    g = selection_vector(gamma, n_u)
    Km = np.asarray(K, dtype=float)
    if Km.ndim != 2 or Km.shape[1] != n_x:
        raise DesignDimension(f"K must have {n_x} columns, got shape {Km.shape}")
    if Km.shape[0] == n_u:
        if np.any(Km[~g] != 0):
            raise DesignDimension("K has non-zero rows for ESAs the selection switches off")
        return Km.copy()
    if Km.shape[0] == int(g.sum()):
        out = np.zeros((n_u, n_x))
        out[g] = Km
        return out
    raise DesignDimension(f"K must have {n_u} or {int(g.sum())} rows, got {Km.shape[0]}")


def oscillator_system(A: Array, Bd: Array, amplitude: float, omega: float) -> Array:
    """Generator of [x; c; s] with c = cos(w t), s = sin(w t) and x' = A x + Bd (a c) 1."""
    n = A.shape[0]
    H = np.zeros((n + 2, n + 2))
    H[:n, :n] = A
    H[:n, n] = amplitude * Bd.sum(axis=1)
    H[n, n + 1] = -omega
    H[n + 1, n] = omega
    return H


def simulate_lti_cosine(
    A: Array,
    Bd: Array,
    *,
    t_end: float,
    samples: int,
    amplitude: float,
    omega: float,
    x0: Array | None = None,
) -> tuple[Array, Array]:
    """Exact samples of x' = A x + Bd a cos(w t) 1 on ``samples`` equally spaced times.

    Returns
    -------
    t : (samples,) array
    x : (samples, n) array
    """
    n = A.shape[0]
    t = np.linspace(0.0, t_end, samples)
    Phi = sla.expm(oscillator_system(A, Bd, amplitude, omega) * (t[1] - t[0]))
    xi = np.zeros(n + 2)
    if x0 is not None:
        xi[:n] = x0
    xi[n] = 1.0
    out = np.empty((samples, n))
    out[0] = xi[:n]
    for k in range(1, samples):
        xi = Phi @ xi
        # re-anchor the oscillator each step so round-off cannot drift its amplitude
        xi[n], xi[n + 1] = np.cos(omega * t[k]), np.sin(omega * t[k])
        out[k] = xi[:n]
    return t, out


def simulate_closed_loop(
    model: Model,
    K: object,
    gamma: object,
    *,
    t_end: float,
    samples: int,
    amplitude: float,
    omega: float,
) -> Trace:
    """The paper's scenario: x0 = 0, d(t) = a cos(w t) on every disturbance channel, u = -K x.

    Under the ``actuator`` disturbance model the disturbance enters the active ESAs only
    (``model.Bd(gamma)``); under ``external`` every ESA.
    """
    g = selection_vector(gamma, model.n_u)
    Kf = full_gain(K, g, model.n_u, model.n_x)
    Bd = model.Bd(g)
    Acl = model.A - model.Bu @ Kf
    t, x = simulate_lti_cosine(
        Acl, Bd, t_end=t_end, samples=samples, amplitude=amplitude, omega=omega
    )
    u = -x @ Kf.T
    d = amplitude * np.cos(omega * t)[:, None] * np.ones(Bd.shape[1])
    p = x @ model.C.T + u @ model.D.T
    return Trace(t=t, x=x, u=u, d=d, p=p)
