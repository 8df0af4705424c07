"""The ESA network model against the paper's equations (2a)-(2d), term by term.

The paper writes, for two ESAs in series (masses x1..x4, ESA 1 = {x1, x2}, ESA 2 = {x3, x4}),

    m x1'' = -(k1+k2) x1 - (c1+c2) x1' + k1 x2 + c1 x2' + F1 + F1ex                  (2a)
    m x2'' = k1 x1 - (k1+k2) x2 + k2 x3 + c1 x1' - (c1+c2) x2' + c2 x3' + F1 + F1ex   (2b)
    m x3'' = k2 x2 - (k1+k2) x3 + k1 x4 + c2 x2' - (c1+c2) x3' + c2 x4' + F2 + F2ex   (2c)
    m x4'' = k1 x3 - (k1+k2) x4 + k2 x5 + c1 x3' - (c1+c2) x4' + c2 x5' + F2 + F2ex   (2d)

(2c) prints ``+ c2 x4'``, but x3 and x4 are the two masses of ESA 2, joined by (k1, c1): the
stiffness term beside it is ``k1 x4``, the mirror term in (2d) is ``c1 x3'``, and a damper
acts with the same coefficient on both of its masses.  So the symmetric network the paper
describes gives ``c1 x4'`` and that is what is tested (with c1 != c2, so the test tells them
apart).  x5 is the mass beyond (2d): the frame (x5 = 0) when the chain ends there, the first
mass of a third ESA otherwise; both are tested.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from designer.config import ActuatorConfig, NetworkConfig, load_config, parse_config
from designer.exceptions import ConfigError
from designer.model import (
    build_model,
    is_stabilisable,
    mass_matrices,
    mirror_permutation,
)

M_KG, K1, K2, C1, C2 = 2.0e-3, 0.3, 0.7, 0.011, 0.029  # all distinct: every term identifiable


def _net(n_esa: int, fibres: int = 1) -> NetworkConfig:
    return NetworkConfig(
        fibres=fibres,
        esas_per_fibre=n_esa,
        mass_kg=M_KG,
        k1_N_per_m=K1,
        k2_N_per_m=K2,
        c1_Ns_per_m=C1,
        c2_Ns_per_m=C2,
    )


def _paper_rows(with_x5: bool) -> tuple[np.ndarray, np.ndarray]:
    """Right-hand sides of (2a)-(2d): coefficients of x1..x5 and of x1'..x5' (row i = m xi'')."""
    k = np.array(
        [
            [-(K1 + K2), K1, 0, 0, 0],
            [K1, -(K1 + K2), K2, 0, 0],
            [0, K2, -(K1 + K2), K1, 0],
            [0, 0, K1, -(K1 + K2), K2],
        ]
    )
    c = np.array(
        [
            [-(C1 + C2), C1, 0, 0, 0],
            [C1, -(C1 + C2), C2, 0, 0],
            [0, C2, -(C1 + C2), C1, 0],  # the paper prints C2 for the last entry; see above
            [0, 0, C1, -(C1 + C2), C2],
        ]
    )
    if not with_x5:
        return k[:, :4], c[:, :4]
    return k, c


@pytest.mark.parametrize("n_esa", [2, 3])
def test_equations_2a_2d_term_by_term(n_esa: int) -> None:
    cfg = parse_config("")
    cfg = cfg.model_copy(update={"network": _net(n_esa)})
    model = build_model(cfg)
    n_mass = 2 * n_esa
    with_x5 = n_esa > 2
    k_paper, c_paper = _paper_rows(with_x5)
    cols = k_paper.shape[1]
    acc = model.A[n_mass : n_mass + 4]  # the acceleration rows of x1..x4
    # position and velocity coefficients times m are the paper's right-hand sides
    np.testing.assert_allclose(M_KG * acc[:, :cols], k_paper, rtol=1e-12, atol=1e-15)
    np.testing.assert_allclose(
        M_KG * acc[:, n_mass : n_mass + cols], c_paper, rtol=1e-12, atol=1e-15
    )
    # no other mass enters (2a)-(2d)
    assert np.all(acc[:, cols:n_mass] == 0)
    assert np.all(acc[:, n_mass + cols :] == 0)
    # F1 acts on x1 and x2 with coefficient 1/m, F2 on x3 and x4; the disturbance is matched
    Bu_acc = model.Bu[n_mass : n_mass + 4, :2] * M_KG
    np.testing.assert_allclose(Bu_acc, [[1, 0], [1, 0], [0, 1], [0, 1]], atol=1e-15)
    np.testing.assert_array_equal(model.Bd_all, model.Bu)
    # the position rows are x' = v
    np.testing.assert_array_equal(model.A[:n_mass, n_mass:], np.eye(n_mass))
    assert np.all(model.A[:n_mass, :n_mass] == 0)
    assert np.all(model.Bu[:n_mass] == 0)


def test_the_misprint_in_2c_is_not_reproduced() -> None:
    """The network is reciprocal: Kst and Cdmp are symmetric, which (2c) as printed is not."""
    _, Kst, Cdmp = mass_matrices(_net(2))
    np.testing.assert_array_equal(Kst, Kst.T)
    np.testing.assert_array_equal(Cdmp, Cdmp.T)
    assert Cdmp[2, 3] == -C1  # the paper's (2c) would put -c2 here, (2d) puts -c1 at [3, 2]


def test_default_is_the_paper_example() -> None:
    cfg, text = load_config(None)
    assert "esas_per_fibre = 8" in text
    model = build_model(cfg)
    assert (model.n_x, model.n_u, model.n_mass) == (32, 8, 16)
    np.testing.assert_array_equal(model.C, np.hstack([0.1 * np.eye(16), np.zeros((16, 16))]))
    np.testing.assert_array_equal(model.D, np.vstack([0.01 * np.eye(8), np.zeros((8, 8))]))
    net = cfg.network
    assert (net.mass_kg, net.k1_N_per_m, net.c1_Ns_per_m) == (2.94e-3, 0.343, 1.75e-16)
    # one chain: every consecutive pair of the 16 masses is coupled
    _, Kst, _ = mass_matrices(net)
    assert all(Kst[i, i + 1] == -0.343 for i in range(15))
    # the undamped open loop sits on the imaginary axis (c ~ 1e-16)
    assert np.max(np.abs(np.linalg.eigvals(model.A).real)) < 1e-12


def test_two_by_four_topology_is_two_uncoupled_fibres() -> None:
    cfg, _ = load_config("designer/defaults/paper_2x4.toml")
    model = build_model(cfg)
    assert (model.n_x, model.n_u) == (32, 8)
    _, Kst, Cdmp = mass_matrices(cfg.network)
    assert np.all(Kst[:8, 8:] == 0) and np.all(Cdmp[:8, 8:] == 0)
    np.testing.assert_array_equal(Kst[:8, :8], Kst[8:, 8:])
    chain4 = cfg.network.model_copy(update={"fibres": 1})
    np.testing.assert_array_equal(Kst[:8, :8], mass_matrices(chain4)[1])
    # each fibre is fixed at both ends: end masses carry k1 + k2 on the diagonal
    assert Kst[0, 0] == Kst[7, 7] == Kst[8, 8] == Kst[15, 15] == pytest.approx(0.686)


def _state_permutation(esa_perm: np.ndarray) -> np.ndarray:
    """Mirroring an ESA end to end also swaps its two masses."""
    mass = np.empty(2 * len(esa_perm), dtype=int)
    for e, p in enumerate(esa_perm):
        mass[2 * e], mass[2 * e + 1] = 2 * p + 1, 2 * p
    return np.concatenate([mass, mass + len(mass)])


@pytest.mark.parametrize("name", ["paper.toml", "paper_2x4.toml"])
def test_mirror_permutation_is_a_symmetry(name: str) -> None:
    cfg, _ = load_config(f"designer/defaults/{name}")
    model = build_model(cfg)
    perm = model.mirror
    assert perm is not None
    assert sorted(perm.tolist()) == list(range(8))
    np.testing.assert_array_equal(perm[perm], np.arange(8))  # an involution
    sx = _state_permutation(perm)
    np.testing.assert_array_equal(model.A[np.ix_(sx, sx)], model.A)
    np.testing.assert_array_equal(model.Bu[np.ix_(sx, perm)], model.Bu)


def test_the_paper_output_weights_break_the_mirror() -> None:
    """C is mirror symmetric, the paper's D = [0.01 I8; 0] is not.

    D puts ESA i's input on the output row of *mass* i (rows index masses, columns ESAs), so
    under the mirror the input penalty moves to other rows and p changes: a selection and
    its mirror image are not equivalent for the L-infinity problem (e.g. {1} and {8} differ),
    and any symmetry reduction must check C and D as well as A and Bu.
    """
    model = build_model(load_config(None)[0])
    perm = model.mirror
    sx = _state_permutation(perm)
    mass = sx[: model.n_mass]
    np.testing.assert_array_equal(model.C[np.ix_(mass, sx)], model.C)
    assert not np.array_equal(model.D[np.ix_(mass, perm)], model.D)


def test_no_mirror_when_the_network_is_not_symmetric() -> None:
    assert mirror_permutation(_net(3).model_copy(update={"ends": ("fixed", "free")})) is None
    anta = _net(3).model_copy(update={"force_pattern": "antagonistic"})
    assert mirror_permutation(anta) is None
    assert mirror_permutation(_net(3)).tolist() == [2, 1, 0]


def _controllable_by_modes(Kst: np.ndarray, F: np.ndarray) -> bool:
    """Independent oracle: every undamped mode group reached by the forces (rank test)."""
    w2, Phi = np.linalg.eigh(Kst)
    groups: list[list[int]] = []
    for i, v in enumerate(w2):
        if groups and abs(v - w2[groups[-1][0]]) < 1e-9 * max(abs(v), 1.0):
            groups[-1].append(i)
        else:
            groups.append([i])
    return all(np.linalg.matrix_rank(Phi[:, g].T @ F, tol=1e-9) == len(g) for g in groups)


@pytest.mark.parametrize("name", ["paper.toml", "paper_2x4.toml"])
def test_stabilisability_matches_a_modal_oracle(name: str) -> None:
    cfg, _ = load_config(f"designer/defaults/{name}")
    model = build_model(cfg)
    _, Kst, _ = mass_matrices(cfg.network)
    Fmap = model.Bu[16:] * cfg.network.mass_kg
    for k in (1, 2, 8):
        for S in itertools.combinations(range(8), k):
            cols = list(S)
            assert is_stabilisable(model.A, model.Bu[:, cols]) == _controllable_by_modes(
                Kst, Fmap[:, cols]
            ), (name, S)
    assert not is_stabilisable(model.A, model.Bu[:, []])  # no actuator: not asymptotically stable


def test_paper_selections_are_stabilising_in_the_chain_only() -> None:
    chain = build_model(load_config(None)[0])
    grid = build_model(load_config("designer/defaults/paper_2x4.toml")[0])
    for sel in ([4, 8], [5, 7, 8]):  # Table I, 1-based
        cols = [i - 1 for i in sel]
        assert is_stabilisable(chain.A, chain.Bu[:, cols])
        assert not is_stabilisable(grid.A, grid.Bu[:, cols])
    # in the 2 x 4 reading an end ESA of a fibre leaves a mode of its fibre uncontrolled
    assert not is_stabilisable(grid.A, grid.Bu[:, [0, 4]])
    assert is_stabilisable(grid.A, grid.Bu[:, [1, 5]])


def test_force_range_from_the_force_voltage_map() -> None:
    act = ActuatorConfig()
    # F = 0.0146 V - 0.0088 over V in [-12, 12] V: [-0.184, 0.1664] N; the symmetric range
    # every ESA can produce in both directions is the smaller magnitude
    f_hi, f_lo = 0.0146 * 12 - 0.0088, -0.0146 * 12 - 0.0088
    assert act.max_force_N == pytest.approx(min(abs(f_hi), abs(f_lo))) == pytest.approx(0.1664)
    pos = ActuatorConfig(force_offset_N=0.01)
    assert pos.max_force_N == pytest.approx(0.0146 * 12 - 0.01)
    assert ActuatorConfig(supply_voltage_V=24.0).max_force_N == pytest.approx(0.0146 * 24 - 0.0088)
    with pytest.raises(ConfigError, match="force_offset_N"):
        parse_config("[actuator]\nforce_offset_N = -0.2\n")
