"""designer.structured_kkt: the Kronecker-factor Schur complement and the KKT solver on it."""

from __future__ import annotations

import cvxopt
import numpy as np
import pytest
import scipy.sparse as sp
from cvxopt import misc

from designer.config import default_config_text, parse_config
from designer.model import build_model
from designer.native import UNAVAILABLE, kron_library
from designer.structured_conic import Subsystem, build_conic
from designer.structured_kkt import kron_schur_kktsolver, schur_complement


def _data(per_actuator=False):
    text = default_config_text().replace("esas_per_fibre = 8", "esas_per_fibre = 2")
    m = build_model(parse_config(text))
    t = m.state_scaling()
    sub = Subsystem(m.A * t[None, :] / t[:, None], m.Bu / t[:, None], m.Bd_all / t[:, None],
                    m.C * t[None, :], m.D)
    return build_conic([sub], 0.1, u2_over_rho2=2.0, p_min_eig=1e-7, with_input=True,
                       per_actuator=per_actuator)


def _random_data(rng, n, s, r, d, subsystems=2):
    subs = [Subsystem(rng.normal(size=(n, n)), rng.normal(size=(n, s)), rng.normal(size=(n, d)),
                      rng.normal(size=(r, n)), rng.normal(size=(r, s))) for _ in range(subsystems)]
    return build_conic(subs, 0.3, u2_over_rho2=2.0, p_min_eig=1e-3, with_input=True)


def test_the_c_kernel_is_built_here():
    # CI has gcc (scripts/setup.sh); without the kernel the solver silently runs ~5x slower
    assert kron_library() is not None, UNAVAILABLE


@pytest.mark.parametrize("native", [True, False])
@pytest.mark.parametrize("case", ["paper", "paper-per-actuator", "random"])
def test_schur_complement_equals_the_dense_product(native, case):
    rng = np.random.default_rng(3)
    data = {"paper": lambda: _data(), "paper-per-actuator": lambda: _data(True),
            "random": lambda: _random_data(rng, 5, 3, 4, 2)}[case]()
    rtis = [rng.normal(size=(lmi.k, lmi.k)) + np.eye(lmi.k) for lmi in data.lmis]
    Vs = [R @ R.T for R in rtis]
    ref = np.zeros((data.m, data.m))
    for lmi, V in zip(data.lmis, Vs, strict=True):
        F, k = lmi.F.toarray(), lmi.k
        VF = np.stack([(V @ F[:, j].reshape(k, k, order="F") @ V).reshape(-1, order="F")
                       for j in range(data.m)], axis=1)
        ref += F.T @ VF
    H = schur_complement(data.lmis, data.variables, data.m, rtis, native=native)
    np.testing.assert_allclose(np.tril(H), np.tril(ref), rtol=0, atol=1e-12 * np.abs(ref).max())


def _scaling(sizes, rng):
    W = {"d": cvxopt.matrix(0.0, (0, 1)), "di": cvxopt.matrix(0.0, (0, 1)), "beta": [], "v": [],
         "r": [], "rti": []}
    for k in sizes:
        r = np.eye(k) + 0.3 * rng.standard_normal((k, k))
        W["r"].append(cvxopt.matrix(r))
        W["rti"].append(cvxopt.matrix(np.linalg.inv(r).T))
    return W


@pytest.mark.parametrize("seed", [0, 1])
def test_kron_kkt_solves_the_same_system_as_cvxopt_chol(seed):
    data = _data()
    rng = np.random.default_rng(seed)
    sizes = [lmi.k for lmi in data.lmis]
    dims = {"l": 0, "q": [], "s": sizes}
    G = sp.vstack([-lmi.F for lmi in data.lmis]).tocoo()
    Gc = cvxopt.spmatrix(G.data.tolist(), G.row.tolist(), G.col.tolist(), size=G.shape)
    W = _scaling(sizes, rng)
    ours = kron_schur_kktsolver(data.lmis, data.variables, data.m)(W)
    ref = misc.kkt_chol(Gc, dims, cvxopt.spmatrix([], [], [], (0, data.m)))(W)
    bx = rng.standard_normal(data.m)
    bz = np.concatenate([(S + S.T).reshape(-1, order="F")
                         for S in (rng.standard_normal((k, k)) for k in sizes)])
    out = []
    for solve in (ours, ref):
        x, y, z = cvxopt.matrix(bx), cvxopt.matrix(0.0, (0, 1)), cvxopt.matrix(bz)
        solve(x, y, z)
        out.append((np.array(x).ravel(), np.array(z).ravel()))
    (x1, z1), (x2, z2) = out
    np.testing.assert_allclose(x1, x2, rtol=0, atol=1e-6 * np.abs(x2).max())
    off = 0
    for k in sizes:  # CVXOPT reads only the lower triangle of each 's' block
        a = np.tril(z1[off:off + k * k].reshape(k, k, order="F"))
        b = np.tril(z2[off:off + k * k].reshape(k, k, order="F"))
        np.testing.assert_allclose(a, b, rtol=0, atol=1e-6 * np.abs(b).max())
        off += k * k
    # and the residual of the original system: G' uz = bx with uz = W^-1 (W uz)
    uz = []
    off = 0
    for k, rti in zip(sizes, W["rti"], strict=True):
        R = np.array(rti)
        Vz = z1[off:off + k * k].reshape(k, k, order="F")
        uz.append((R @ Vz @ R.T).reshape(-1, order="F"))
        off += k * k
    np.testing.assert_allclose(G.T @ np.concatenate(uz), bx, rtol=0,
                               atol=1e-6 * np.abs(bx).max())


def test_a_deadline_stops_a_running_sdp():
    import time

    from designer.structured_backends import sdp_deadline, solve_cvxopt

    text = default_config_text()
    m = build_model(parse_config(text))
    t = m.state_scaling()
    sub = Subsystem(m.A * t[None, :] / t[:, None], m.Bu / t[:, None], m.Bd_all / t[:, None],
                    m.C * t[None, :], m.D)
    data = build_conic([sub], 0.1, u2_over_rho2=2.0, p_min_eig=1e-7, with_input=False,
                       with_pmin=False, fold_pmin=True)
    full = solve_cvxopt(data)
    assert full.status == "optimal"
    with sdp_deadline(time.time() - 1.0):
        late = solve_cvxopt(data)
    assert late.x is None and "time limit" in late.status
    with sdp_deadline(time.time() + full.wall_s / 3):
        cut = solve_cvxopt(data)
    assert cut.iterations < full.iterations
