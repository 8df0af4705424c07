"""State-space model of a network of ESAs: (A, Bu, Bd, C, D) from the configuration.

Masses are numbered fibre by fibre, along each fibre from its first end: ESA ``e`` of fibre
``f`` owns masses ``2 (f * N_f + e)`` and ``2 (f * N_f + e) + 1``.  The state is
x = [positions; velocities] (the paper's x = [x_p; x_v]); the input is one force per ESA,
u = -K x.  Inside an ESA the two masses are joined by (k1, c1); consecutive ESAs of a fibre,
and a fibre's end mass to the frame when that end is fixed, by (k2, c2).  Fibres in parallel
share only the frame, so their blocks are uncoupled.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
from numpy.typing import NDArray

from designer.config import Config, NetworkConfig, PerformanceConfig
from designer.exceptions import DesignDimension

__all__ = [
    "Model",
    "build_model",
    "is_stabilisable",
    "mass_matrices",
    "mirror_permutation",
    "selection_vector",
]

Array = NDArray[np.float64]


def mass_matrices(net: NetworkConfig) -> tuple[Array, Array, Array]:
    """Mass, stiffness and damping matrices (M, Kst, Cdmp) of M xdd + Cdmp xd + Kst x = F."""
    n_mass = 2 * net.n_esa
    Kst = np.zeros((n_mass, n_mass))
    Cdmp = np.zeros((n_mass, n_mass))

    def link(i: int, j: int | None, k: float, c: float) -> None:
        # j None: a spring-damper from mass i to the fixed frame
        Kst[i, i] += k
        Cdmp[i, i] += c
        if j is not None:
            Kst[j, j] += k
            Cdmp[j, j] += c
            Kst[i, j] -= k
            Kst[j, i] -= k
            Cdmp[i, j] -= c
            Cdmp[j, i] -= c

    per = net.esas_per_fibre
    for f in range(net.fibres):
        first = 2 * f * per
        last = first + 2 * per - 1
        for e in range(per):
            a = first + 2 * e
            link(a, a + 1, net.k1_N_per_m, net.c1_Ns_per_m)
            if e + 1 < per:
                link(a + 1, a + 2, net.k2_N_per_m, net.c2_Ns_per_m)
        if net.ends[0] == "fixed":
            link(first, None, net.k2_N_per_m, net.c2_Ns_per_m)
        if net.ends[1] == "fixed":
            link(last, None, net.k2_N_per_m, net.c2_Ns_per_m)
    M = net.mass_kg * np.eye(n_mass)
    return M, Kst, Cdmp


def _force_map(net: NetworkConfig) -> Array:
    """Mass-by-ESA map of actuator forces: column i is where ESA i's force acts."""
    F = np.zeros((2 * net.n_esa, net.n_esa))
    for i in range(net.n_esa):
        F[2 * i, i] = 1.0
        F[2 * i + 1, i] = 1.0 if net.force_pattern == "paper" else -1.0
    return F


def selection_vector(gamma: object, n_u: int) -> NDArray[np.bool_]:
    """A selection as a boolean vector of length ``n_u``, checked."""
    g = np.asarray(gamma)
    if g.shape != (n_u,):
        raise DesignDimension(f"a selection needs {n_u} entries, got shape {g.shape}")
    if not np.all((g == 0) | (g == 1)):
        raise DesignDimension(f"a selection holds only 0 and 1, got {g.tolist()}")
    return g.astype(bool)


@dataclass(frozen=True)
class Model:
    """The network's continuous-time model and what the designer needs around it.

    ``Bd_all`` is the disturbance map when every ESA is disturbed; :meth:`Bd` applies the
    configured disturbance model to a selection.
    """

    A: Array
    Bu: Array
    Bd_all: Array
    C: Array
    D: Array
    n_mass: int
    disturbance_model: str
    mass_kg: float
    stiffness_scale: float
    mirror: NDArray[np.int64] | None = field(default=None)

    @property
    def n_x(self) -> int:
        return self.A.shape[0]

    @property
    def n_u(self) -> int:
        return self.Bu.shape[1]

    def Bd(self, gamma: object) -> Array:
        """Disturbance input matrix for selection ``gamma``.

        ``actuator``: only the active ESAs' force error enters (Bd = Bu Gamma), dropping the
        zero columns; ``external``: every ESA is disturbed (Bd = Bu).
        """
        g = selection_vector(gamma, self.n_u)
        if self.disturbance_model == "actuator":
            return self.Bd_all[:, g]
        return self.Bd_all

    def D_sel(self, gamma: object) -> Array:
        """Feed-through of the applied inputs only."""
        return self.D[:, selection_vector(gamma, self.n_u)]

    def Bu_sel(self, gamma: object) -> Array:
        return self.Bu[:, selection_vector(gamma, self.n_u)]

    def state_scaling(self) -> Array:
        """Diagonal T with x = T z that balances positions and velocities (w = sqrt(k/m))."""
        w = np.sqrt(self.stiffness_scale / self.mass_kg)
        return np.concatenate([np.ones(self.n_mass), w * np.ones(self.n_mass)])

    def disturbance_signal(self, t: Array, amplitude: float, omega: float, gamma: object) -> Array:
        """The paper's d(t) = amplitude * cos(omega t) on every disturbance channel."""
        n_d = self.Bd(gamma).shape[1]
        return amplitude * np.cos(omega * np.asarray(t))[:, None] * np.ones(n_d)


def mirror_permutation(net: NetworkConfig) -> NDArray[np.int64] | None:
    """The ESA permutation that mirrors every fibre end to end, if the network is symmetric.

    Symmetric means equal end conditions (ESAs are identical by construction) and the
    ``paper`` force pattern (the antagonistic one flips sign under the mirror).
    """
    if net.ends[0] != net.ends[1] or net.force_pattern != "paper":
        return None
    per = net.esas_per_fibre
    perm = [f * per + (per - 1 - e) for f in range(net.fibres) for e in range(per)]
    return np.asarray(perm, dtype=np.int64)


def build_model(cfg: Config) -> Model:
    """Build (A, Bu, Bd, C, D) from a validated config."""
    net: NetworkConfig = cfg.network
    perf: PerformanceConfig = cfg.performance
    M, Kst, Cdmp = mass_matrices(net)
    n_mass = M.shape[0]
    Minv = np.linalg.inv(M)
    A = np.block([[np.zeros((n_mass, n_mass)), np.eye(n_mass)], [-Minv @ Kst, -Minv @ Cdmp]])
    Fmap = _force_map(net)
    Bu = np.vstack([np.zeros((n_mass, net.n_esa)), Minv @ Fmap])
    n_u = net.n_esa
    C = np.hstack([perf.position_weight * np.eye(n_mass), perf.velocity_weight * np.eye(n_mass)])
    if perf.output_form == "paper":
        # the paper's D = [w I_nu; 0] adds ESA i's force to the output row of mass i (not of
        # the ESA's own masses 2i, 2i+1), which breaks the network's mirror symmetry
        D = np.zeros((n_mass, n_u))
        D[:n_u, :n_u] = perf.input_weight * np.eye(n_u)
    else:
        # p = [C x; w u]: the same weights on separate rows, symmetric with the network
        C = np.vstack([C, np.zeros((n_u, 2 * n_mass))])
        D = np.vstack([np.zeros((n_mass, n_u)), perf.input_weight * np.eye(n_u)])
    return Model(
        A=A,
        Bu=Bu,
        Bd_all=Bu.copy(),
        C=C,
        D=D,
        n_mass=n_mass,
        disturbance_model=perf.disturbance_model,
        mass_kg=net.mass_kg,
        stiffness_scale=max(net.k1_N_per_m, net.k2_N_per_m),
        mirror=mirror_permutation(net),
    )


def is_stabilisable(A: Array, B: Array, tol: float = 1e-9) -> bool:
    """PBH test: rank [A - lambda I, B] = n for every eigenvalue with Re(lambda) >= 0.

    The tolerance is relative to the norm of [A, B]; the paper's network has eigenvalues on
    the imaginary axis (c ~ 1e-16), so every one of them is tested.
    """
    n = A.shape[0]
    if B.shape[1] == 0:
        return bool(np.all(np.linalg.eigvals(A).real < -tol))
    scale = max(np.linalg.norm(A, 2), np.linalg.norm(B, 2), 1.0)
    for lam in np.linalg.eigvals(A):
        if lam.real < -1e-6 * scale:
            continue
        Mpbh = np.hstack([A - lam * np.eye(n), B])
        s = np.linalg.svd(Mpbh, compute_uv=False)
        if s[-1] < tol * scale * 1e3:
            return False
    return True
