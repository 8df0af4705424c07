"""Certify a state feedback u = -K x from (P, K) alone, whatever any solver said.

For a decay rate alpha > 0, a Lyapunov matrix P > 0 and the closed loop Acl = A - B_S K_S,
the paper's LMIs hold with the smallest constants

    mu0 = lambda_max(Bd' (-M)^-1 Bd) / alpha,    M = Acl P + P Acl' + alpha P  (needs M < 0),
    mu1 = lambda_max((C - D_S K_S) P (C - D_S K_S)'),

and then every disturbance with ||d(t)||_2 <= rho keeps x in the ellipsoid
x' P^-1 x <= mu0 rho^2 (x0 = 0), so ||p(t)||_2 <= mu rho with mu = sqrt(mu0 mu1), and
||u(t)||_2^2 <= mu0 rho^2 lambda_max(K P K') must stay below u_max^2.  ``mu1`` is the
generalised eigenvalue of (C P - D Y)'(C P - D Y) against P written without P^-1 (same
spectrum, better conditioned), and the input bound is lambda_max(P^-1/2 Y'Y P^-1/2) the same way.

Each LMI is then evaluated at the certified constants, in the paper's "<= 0" orientation:
decay [M, Bd; Bd', -alpha mu0 I], output [-mu1 P, (CP - DY)'; CP - DY, -I], input
[-(u_max^2/rho^2) P, mu0 Y'; mu0 Y, -mu0 I].  The first two sit on their boundary by
construction (largest eigenvalue 0 up to rounding), so they are accepted within ``LMI_RTOL``
times the matrix's norm; the input LMI is a genuine check.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.linalg as sla
from numpy.typing import NDArray

from designer.exceptions import DesignDimension
from designer.model import Model, selection_vector

__all__ = ["LMI_RTOL", "Certificate", "certify", "certify_best", "lyapunov_for_gain"]

Array = NDArray[np.float64]

# Relative tolerance on an LMI's largest eigenvalue: a few hundred ulps of the matrix norm,
# far below any solver tolerance, so it forgives rounding only.
LMI_RTOL = 1e-9


@dataclass(frozen=True)
class Certificate:
    """The certified constants of a feedback and the evidence for them.

    Attributes
    ----------
    mu, mu0, mu1 : float
        Certified bounds (``inf`` when P is not positive definite or M is not negative
        definite).
    lmi_max_eig : dict
        ``decay``, ``output``, ``input``: the largest eigenvalue of each LMI at the certified
        constants (<= 0 holds); ``p_min``: P's smallest eigenvalue.
    certified : bool
        P > 0, M < 0, and every LMI holds within ``tol`` relative to its norm.
    tol : float
        The relative tolerance used.
    input_ratio : float
        Worst-case ||u||_2 / u_max implied by the certificate (<= 1 means the input LMI holds).
    max_real_eig : float
        Largest real part of the closed loop's eigenvalues (must be < 0).
    reason : str
        Empty when certified, else what failed.
    """

    mu: float
    mu0: float
    mu1: float
    lmi_max_eig: dict[str, float]
    certified: bool
    tol: float
    input_ratio: float
    max_real_eig: float
    reason: str


def _sym(X: Array) -> Array:
    return 0.5 * (X + X.T)


def _lam_max(X: Array) -> float:
    return float(np.linalg.eigvalsh(_sym(X))[-1])


def _holds(X: Array, tol: float) -> tuple[float, bool]:
    lam = _lam_max(X)
    return lam, lam <= tol * max(np.linalg.norm(X, 2), 1e-300)


def _check_shapes(model: Model, P: Array, K: Array) -> None:
    n, m = model.n_x, model.n_u
    if P.shape != (n, n):
        raise DesignDimension(f"certify: P must be {n} x {n} (n_x x n_x), got {P.shape}")
    if K.shape != (m, n):
        raise DesignDimension(f"certify: K must be {m} x {n} (n_u x n_x), got {K.shape}")


def certify(
    model: Model,
    inputs: object,
    disturbed: object,
    alpha: float,
    P: Array,
    K: Array,
    *,
    rho: float,
    u_max: float,
    tol: float = LMI_RTOL,
    per_actuator: bool = False,
) -> Certificate:
    """Certify u = -K x with Lyapunov matrix P at decay rate ``alpha``, in x coordinates.

    Parameters
    ----------
    model : Model
        The plant.
    inputs, disturbed : array_like of bool, shape (n_u,)
        The ESAs driven (only their rows of K act) and the disturbance channels.
    alpha : float
        Decay rate, > 0.
    P : ndarray, shape (n_x, n_x)
        Lyapunov matrix; symmetrised before use.
    K : ndarray, shape (n_u, n_x)
        Gain, u = -K x; rows of ESAs not driven are ignored (they apply no force).
    rho, u_max : float
        Bound on ||d(t)||_2 and the allowed ||u(t)||_2.
    tol : float
        Relative tolerance on the boundary LMIs, see the module text.
    per_actuator : bool
        Check |u_i| <= u_max for every ESA (worst case mu0 rho^2 (K P K')_ii) instead of
        ||u||_2 <= u_max; the input LMI is then the worst of the per-ESA LMIs.

    Returns
    -------
    Certificate
    """
    P = _sym(np.asarray(P, dtype=float))
    K = np.asarray(K, dtype=float)
    _check_shapes(model, P, K)
    if not alpha > 0:
        raise DesignDimension(f"certify: alpha must be > 0, got {alpha}")
    g = selection_vector(inputs, model.n_u)
    w = selection_vector(disturbed, model.n_u)
    Ks = K[g, :]
    B = model.Bu[:, g]
    Bd = model.Bd_all[:, w]
    Ds = model.D[:, g]
    Acl = model.A - B @ Ks
    max_real = float(np.max(np.linalg.eigvals(Acl).real))
    p_min = float(np.linalg.eigvalsh(P)[0])
    M = _sym(Acl @ P + P @ Acl.T + alpha * P)
    inf = float("inf")
    nan_eigs = {"decay": inf, "output": inf, "input": inf, "p_min": p_min}
    if not p_min > 0:
        return Certificate(inf, inf, inf, nan_eigs, False, tol, inf, max_real, "P is not > 0")
    try:
        L = sla.cholesky(-M, lower=True)
    except sla.LinAlgError:
        return Certificate(
            inf, inf, inf, nan_eigs, False, tol, inf, max_real,
            "M = Acl P + P Acl' + alpha P is not < 0 (the decay LMI cannot hold)",
        )
    Z = sla.solve_triangular(L, Bd, lower=True)
    mu0 = _lam_max(Z.T @ Z) / alpha if Bd.shape[1] else 0.0
    Ccl = model.C - Ds @ Ks
    mu1 = _lam_max(Ccl @ P @ Ccl.T)
    mu = float(np.sqrt(mu0 * mu1))
    Y = Ks @ P
    G = model.C @ P - Ds @ Y
    n_d, n_p, s = Bd.shape[1], model.C.shape[0], int(g.sum())
    decay_lmi = np.block([[M, Bd], [Bd.T, -alpha * mu0 * np.eye(n_d)]])
    output_lmi = np.block([[-mu1 * P, G.T], [G, -np.eye(n_p)]])
    u2r2 = u_max**2 / rho**2
    e_dec, ok_dec = _holds(decay_lmi, tol)
    e_out, ok_out = _holds(output_lmi, tol)
    KPK = Ks @ P @ Ks.T
    if per_actuator:
        rows = [Y[i:i + 1] for i in range(s)]
        e_in = max(
            (_lam_max(np.block([[-u2r2 * P, mu0 * y.T], [mu0 * y, -mu0 * np.eye(1)]]))
             for y in rows),
            default=-float(mu0),
        )
        u_worst2 = mu0 * rho**2 * (float(np.max(np.diag(KPK))) if s else 0.0)
    else:
        input_lmi = np.block([[-u2r2 * P, mu0 * Y.T], [mu0 * Y, -mu0 * np.eye(s)]])
        e_in, _ = _holds(input_lmi, tol)
        u_worst2 = mu0 * rho**2 * (_lam_max(KPK) if s else 0.0)
    input_ratio = float(np.sqrt(max(u_worst2, 0.0)) / u_max)
    ok_in = input_ratio <= 1.0 + tol
    reasons = [
        text
        for ok, text in (
            (ok_dec, "decay LMI violated"),
            (ok_out, "output LMI violated"),
            (ok_in, f"input bound violated (worst ||u|| = {input_ratio:.4g} u_max)"),
            (max_real < 0, "closed loop not Hurwitz"),
        )
        if not ok
    ]
    eigs = {"decay": e_dec, "output": e_out, "input": e_in, "p_min": p_min}
    return Certificate(
        mu, float(mu0), float(mu1), eigs, not reasons, tol, input_ratio, max_real,
        "; ".join(reasons),
    )


def lyapunov_for_gain(model: Model, inputs: object, disturbed: object, alpha: float,
                      K: Array) -> Array | None:
    """The best Lyapunov matrix for the gain K, or None when A - B K + alpha/2 I is not Hurwitz.

    For a fixed K the smallest mu0 mu1 over P is reached at P ~ X, the solution of
    Acl_a X + X Acl_a' + W W' = 0 (Acl_a = A - B K + alpha/2 I): the decay LMI's Schur
    complement is P >= X / (alpha mu0), so mu0 mu1 >= lambda_max(Ccl X Ccl') / alpha, with
    equality on the boundary.  X is computed with W W' + delta I (delta 1e-9 relative) so that
    M < 0 strictly, in scaled coordinates, by one Bartels-Stewart solve (O(n^3)).
    """
    g = selection_vector(inputs, model.n_u)
    w = selection_vector(disturbed, model.n_u)
    t = model.state_scaling()
    Acl = model.A - model.Bu[:, g] @ np.asarray(K, dtype=float)[g, :]
    Az = Acl * t[None, :] / t[:, None] + 0.5 * alpha * np.eye(model.n_x)
    if np.max(np.linalg.eigvals(Az).real) >= 0:
        return None
    Wz = model.Bd_all[:, w] / t[:, None]
    Q = Wz @ Wz.T
    Q += 1e-9 * max(float(np.linalg.norm(Q, 2)), 1e-300) * np.eye(model.n_x)
    Xz = sla.solve_continuous_lyapunov(Az, -Q)
    return t[:, None] * _sym(Xz) * t[None, :]


def certify_best(
    model: Model, inputs: object, disturbed: object, alpha: float, P: Array, K: Array, *,
    rho: float, u_max: float, per_actuator: bool = False,
) -> tuple[Array, Certificate]:
    """The better certificate of the solver's P and of :func:`lyapunov_for_gain` for K.

    Why both: an interior point's P satisfies the LMIs only to the solver's feasibility
    tolerance, and where an LMI is tight (the input bound active, the decay LMI on modes the
    disturbance does not reach) that slack can leave M = Acl P + P Acl' + alpha P singular, so
    a correct gain fails its certificate (measured: {4,8} of the paper's network at alpha 0.1);
    the Lyapunov matrix for the same gain has M < 0 by construction.  Returns the P the
    certificate belongs to: the certified one with the smaller mu, else the solver's.
    """
    first = certify(model, inputs, disturbed, alpha, P, K, rho=rho, u_max=u_max,
                    per_actuator=per_actuator)
    X = lyapunov_for_gain(model, inputs, disturbed, alpha, K)
    if X is None:
        return _sym(np.asarray(P, dtype=float)), first
    second = certify(model, inputs, disturbed, alpha, X, K, rho=rho, u_max=u_max,
                     per_actuator=per_actuator)
    if second.certified and (not first.certified or second.mu < first.mu):
        return X, second
    return _sym(np.asarray(P, dtype=float)), first
