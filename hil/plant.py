"""The simulated ESA network between two control ticks, advanced by its exact discretisation.

The plant is independent of the firmware back end (the SIL library here, simavr for PIL): it
takes the force each ESA applies over the coming control period and the external
disturbance, and returns the state at the next tick.  Nothing in it reads a wall clock; the
time is ``k * Ts`` for the k-th step.

Discretisation
--------------
Over one period the force F is held (zero-order hold: the PWM output changes only at a tick)
and the disturbance is d(t) = w cos(omega t) with a per-channel weight w.  Writing
cos(omega (t_k + tau)) = cos(omega t_k) cos(omega tau) - sin(omega t_k) sin(omega tau), the
state at t_k + Ts is exactly

    x_{k+1} = Ad x_k + Bud F_k + Gc w cos(omega t_k) + Gs w sin(omega t_k),

with every matrix read off one matrix exponential of the augmented generator

    [[A, Bu, Bd,  0       ],
     [0, 0,  0,   0       ],
     [0, 0,  0,  -omega I ],
     [0, 0,  omega I, 0   ]] * Ts,

whose last two blocks are a harmonic oscillator producing cos/sin exactly.  The cosine is
therefore integrated exactly (``disturbance="exact"``, the default); the only error is the
rounding of ``scipy.linalg.expm`` and of the matrix-vector product.  ``disturbance="zoh"``
holds d at d(t_k) instead, as a sampled-data design model does; its error per step is bounded
by :func:`zoh_disturbance_step_bound`.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal

import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray

from hil.errors import DesignFileError

__all__ = ["Discretisation", "Plant", "discretise", "zoh_disturbance_step_bound"]

Array = NDArray[np.float64]
DisturbanceMode = Literal["exact", "zoh"]


@dataclass(frozen=True)
class Discretisation:
    """x_{k+1} = Ad x + Bud F + Gc w cos(omega t_k) + Gs w sin(omega t_k)."""

    Ad: Array
    Bud: Array
    Gc: Array
    Gs: Array
    Ts: float
    omega: float


def discretise(
    A: Array, Bu: Array, Bd: Array, Ts: float, omega: float, disturbance: DisturbanceMode = "exact"
) -> Discretisation:
    """Exact discretisation of x' = A x + Bu F + Bd d with F held and d a cosine.

    Parameters
    ----------
    A, Bu, Bd : continuous-time plant (n x n, n x m, n x q).
    Ts : step, s.
    omega : disturbance frequency, rad/s.
    disturbance : ``"exact"`` integrates the cosine exactly; ``"zoh"`` holds it per step.

    Returns
    -------
    Discretisation
    """
    A = np.asarray(A, dtype=float)
    Bu = np.asarray(Bu, dtype=float)
    Bd = np.asarray(Bd, dtype=float)
    n = A.shape[0]
    if A.shape != (n, n) or Bu.shape[0] != n or Bd.shape[0] != n:
        raise DesignFileError(
            f"plant matrices do not fit: A {A.shape}, Bu {Bu.shape}, Bd {Bd.shape}; "
            "A must be n x n and Bu, Bd must have n rows"
        )
    if not Ts > 0:
        raise DesignFileError(f"the control period must be positive, got {Ts}")
    m, q = Bu.shape[1], Bd.shape[1]
    w = omega if disturbance == "exact" else 0.0
    size = n + m + 2 * q
    M = np.zeros((size, size))
    M[:n, :n] = A
    M[:n, n : n + m] = Bu
    M[:n, n + m : n + m + q] = Bd
    M[n + m : n + m + q, n + m + q :] = -w * np.eye(q)
    M[n + m + q :, n + m : n + m + q] = w * np.eye(q)
    Phi = sla.expm(M * Ts)
    Gs = Phi[:n, n + m + q :] if disturbance == "exact" else np.zeros((n, q))
    # The oscillator block makes the input c(tau) = cos(w tau) c0 - sin(w tau) s0; with
    # c0 = cos(w t_k), s0 = sin(w t_k) that is cos(w (t_k + tau)), so Gc, Gs are exact.
    return Discretisation(
        Ad=Phi[:n, :n].copy(),
        Bud=Phi[:n, n : n + m].copy(),
        Gc=Phi[:n, n + m : n + m + q].copy(),
        Gs=Gs.copy(),
        Ts=float(Ts),
        omega=float(omega),
    )


def zoh_disturbance_step_bound(
    A: Array, Bd_w: Array, Ts: float, omega: float, amplitude: float = 1.0
) -> float:
    """Largest 2-norm of the one-step state error of holding the cosine instead of integrating it.

    Since |d(t_k + tau) - d(t_k)| <= amplitude * omega * tau per channel, the error is
    || int_0^Ts e^{A (Ts - tau)} Bd w (d(t_k + tau) - d(t_k)) dtau || <=
    amplitude * omega * Ts^2 / 2 * max_tau ||e^{A tau}||_2 * ||Bd w||_2.
    The maximum over tau is sampled on 65 points and the exponential is Lipschitz, which is
    sharp enough for the small ``Ts`` of a control period.
    """
    taus = np.linspace(0.0, Ts, 65)
    grow = max(np.linalg.norm(sla.expm(A * t), 2) for t in taus)
    return float(amplitude * omega * Ts**2 / 2 * grow * np.linalg.norm(Bd_w, 2))


class Plant:
    """The network's state, stepped one control period at a time.

    Parameters
    ----------
    A, Bu, Bd : continuous-time plant; Bd's columns are the disturbance channels.
    Ts : control period, s.
    omega : disturbance frequency, rad/s.
    disturbance : ``"exact"`` (default) or ``"zoh"``, see the module notes.

    Notes
    -----
    :meth:`step` is the hot path of the lockstep loop: it performs one matrix-vector product
    of the stacked [Ad, Bud, Gc w, Gs w, 0] (and the output rows) with a preallocated
    [x, F, cos, sin, 1] and no allocation.  The time is recomputed as ``k * Ts`` so that it
    never drifts.
    """

    def __init__(
        self,
        A: Array,
        Bu: Array,
        Bd: Array,
        Ts: float,
        omega: float,
        disturbance: DisturbanceMode = "exact",
    ) -> None:
        if disturbance not in ("exact", "zoh"):
            raise DesignFileError(f"disturbance must be 'exact' or 'zoh', got {disturbance!r}")
        self.disc = discretise(A, Bu, Bd, Ts, omega, disturbance)
        self.n = self.disc.Ad.shape[0]
        self.m = self.disc.Bud.shape[1]
        self.q = self.disc.Gc.shape[1]
        self.mode: DisturbanceMode = disturbance
        n, m = self.n, self.m
        self._base = np.zeros((n, n + m + 3))  # [Ad, Bud, Gc w, Gs w, 0]
        self._base[:, :n] = self.disc.Ad
        self._base[:, n : n + m] = self.disc.Bud
        self._z = np.zeros(n + m + 3)  # [x, F, cos, sin, 1]
        self._z[-1] = 1.0
        self._Cy = np.zeros((0, n))
        self._c0 = np.zeros(0)
        self.k = 0
        self.weights = np.zeros(self.q)
        self._rebuild()

    def _rebuild(self) -> None:
        n, m = self.n, self.m
        self._base[:, n + m] = self.disc.Gc @ self.weights
        self._base[:, n + m + 1] = self.disc.Gs @ self.weights
        out = self._Cy @ self._base
        out[:, -1] += self._c0
        self._rows = np.vstack([self._base, out])
        self._next = np.zeros(self._rows.shape[0])
        self._next[: self.n] = self._z[: self.n]
        self._next[self.n :] = self._Cy @ self._z[: self.n] + self._c0

    @property
    def Ts(self) -> float:
        return self.disc.Ts

    @property
    def t(self) -> float:
        """Time of the current state, s."""
        return self.k * self.disc.Ts

    @property
    def x(self) -> Array:
        """The current state (a view; copy it to keep it)."""
        return self._z[: self.n]

    @property
    def y(self) -> Array:
        """The output map of the current state, Cy x + c0 (a view; see :meth:`set_output_map`)."""
        return self._next[self.n :]

    def set_output_map(self, Cy: Array, c0: Array) -> None:
        """Have every step also compute y = Cy x + c0 of the new state, in the same product.

        The ADC model uses it for the scaled positions x_p / metres_per_count + offset, which
        saves the per-tick vector operations of computing them separately.
        """
        Cy = np.atleast_2d(np.asarray(Cy, dtype=float))
        c0 = np.asarray(c0, dtype=float).reshape(-1)
        if Cy.shape[1] != self.n or c0.shape != (Cy.shape[0],):
            raise DesignFileError(
                f"output map needs Cy with {self.n} columns and one offset per row, "
                f"got {Cy.shape} and {c0.shape}"
            )
        self._Cy, self._c0 = Cy, c0
        self._rebuild()

    def reset(self, x0: Array | None = None) -> None:
        """Back to t = 0 at state ``x0`` (zero when omitted)."""
        self._z[: self.n] = 0.0
        if x0 is not None:
            x0 = np.asarray(x0, dtype=float)
            if x0.shape != (self.n,):
                raise DesignFileError(f"x0 needs {self.n} entries, got shape {x0.shape}")
            self._z[: self.n] = x0
        self.k = 0
        self._rebuild()

    def set_disturbance(self, weights: Array) -> None:
        """Set the per-channel disturbance weight w (amplitude times the channel mask)."""
        w = np.asarray(weights, dtype=float)
        if w.shape != (self.q,):
            raise DesignFileError(f"disturbance weights need {self.q} entries, got {w.shape}")
        self.weights = w.copy()
        self._rebuild()

    def disturbance_at(self, t: float) -> Array:
        """d(t) per channel, as the plant integrates it."""
        return self.weights * math.cos(self.disc.omega * t)

    def step(self, force: Array) -> Array:
        """Advance one control period with ``force`` (N, per ESA) held; return the new state."""
        n, m = self.n, self.m
        z = self._z
        z[n : n + m] = force
        phase = self.disc.omega * self.k * self.disc.Ts
        z[n + m] = math.cos(phase)
        z[n + m + 1] = math.sin(phase)
        np.dot(self._rows, z, out=self._next)
        z[:n] = self._next[:n]
        self.k += 1
        return z[:n]
