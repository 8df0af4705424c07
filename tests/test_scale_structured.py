"""designer.structured against the generic SDP, and the reductions' proof conditions.

Random networks (masses, stiffnesses, dampings, fibres, selections drawn from a seed), stable
and unstable, with the model's own output weights (no reduction applies: the direct path) and
with mirror-symmetric stacked outputs (the reductions apply).  Both solvers' mu come from the
same certificate; they must agree to MU_RTOL.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from designer.config import default_config_text, parse_config
from designer.lmi import solve_mu
from designer.model import Model, build_model
from designer.structured import MU_RTOL, describe_structure, solve_mu_structured

RHO, U_MAX, ALPHA = 2.8284, 250.0, 0.1


def _network(rng: np.random.Generator, fibres: int, per: int, ends=("fixed", "fixed")) -> Model:
    text = default_config_text()
    vals = {
        "fibres = 1": f"fibres = {fibres}",
        "esas_per_fibre = 8": f"esas_per_fibre = {per}",
        'ends = ["fixed", "fixed"]': f'ends = ["{ends[0]}", "{ends[1]}"]',
        "mass_kg = 2.94e-3": f"mass_kg = {rng.uniform(1e-3, 5e-3):.6g}",
        "k1_N_per_m = 0.343": f"k1_N_per_m = {rng.uniform(0.2, 0.6):.6g}",
        "k2_N_per_m = 0.343": f"k2_N_per_m = {rng.uniform(0.2, 0.6):.6g}",
        "c1_Ns_per_m = 1.75e-16": f"c1_Ns_per_m = {rng.choice([1.75e-16, 1e-3]):.6g}",
        "c2_Ns_per_m = 1.75e-16": f"c2_Ns_per_m = {rng.choice([1.75e-16, 2e-3]):.6g}",
    }
    for old, new in vals.items():
        assert old in text
        text = text.replace(old, new)
    return build_model(parse_config(text))


def _stacked(model: Model) -> Model:
    """p = [C x; D u]: the same weights without the model's x_i u_i cross terms."""
    n_p, n_u = model.C.shape[0], model.n_u
    C = np.vstack([model.C, np.zeros((n_u, model.n_x))])
    D = np.vstack([np.zeros((n_p, n_u)), 0.01 * np.eye(n_u)])
    return dataclasses.replace(model, C=C, D=D)


def _unstable(model: Model, shift: float) -> Model:
    """A + shift I: every mode grows (an active, energy-injecting network); symmetries kept."""
    return dataclasses.replace(model, A=model.A + shift * np.eye(model.n_x))


def _mirror_selection(rng: np.random.Generator, fibres: int, per: int) -> np.ndarray:
    half = rng.random((fibres, (per + 1) // 2)) < 0.6
    half[:, 0] = True
    full = np.concatenate([half, half[:, : per // 2][:, ::-1]], axis=1)
    return full.reshape(-1)


def _compare(model: Model, g: np.ndarray, u_max: float = U_MAX):
    gen = solve_mu(model, g, g, ALPHA, rho=RHO, u_max=u_max)
    st = solve_mu_structured(model, g, g, ALPHA, rho=RHO, u_max=u_max)
    if np.isfinite(gen.mu):
        assert gen.certified, gen.reason
        assert st.certified, st.reason
        assert st.mu == pytest.approx(gen.mu, rel=MU_RTOL)
    else:
        assert not np.isfinite(st.mu)
    return gen, st


CASES = [
    # seed, fibres, esas per fibre, stacked outputs, unstable shift, mirror-symmetric selection
    (0, 1, 2, False, 0.0, False),
    (1, 1, 3, False, 0.2, False),
    (2, 1, 4, True, 0.0, True),
    (3, 1, 3, True, 0.3, True),
    (4, 2, 2, True, 0.0, True),
    (5, 2, 2, True, 0.2, False),
    (6, 1, 4, True, 0.0, False),
    (8, 1, 5, True, 0.0, False),
    (7, 2, 3, False, 0.1, True),
]


@pytest.mark.parametrize(("seed", "fibres", "per", "stacked", "shift", "sym"), CASES)
def test_structured_equals_generic_on_random_networks(seed, fibres, per, stacked, shift, sym):
    rng = np.random.default_rng(seed)
    model = _network(rng, fibres, per)
    if stacked:
        model = _stacked(model)
    if shift:
        model = _unstable(model, shift)
        assert np.max(np.linalg.eigvals(model.A).real) > 0
    if sym:
        g = _mirror_selection(rng, fibres, per)
    else:  # ESA 0 on and its mirror image off: never mirror symmetric
        g = rng.random(model.n_u) < 0.7
        g[0], g[per - 1] = True, False
    gen, st = _compare(model, g)
    red = describe_structure(model, g, g)
    if np.isfinite(gen.mu):
        assert st.record.stage.startswith("structured[")
        assert red.applies == (not st.record.stage.startswith("structured[none]"))
    if stacked and sym:
        assert red.mirrored >= 1, red.notes


def test_active_input_bound_is_added_back_and_agrees():
    model = _stacked(_network(np.random.default_rng(11), 1, 4))
    g = np.ones(model.n_u, dtype=bool)
    _, st = _compare(model, g, u_max=40.0)
    assert st.input_active and st.record.stage.endswith("+input")
    assert st.input_ratio <= 1.0 + 1e-9


def test_identical_fibres_reduce_to_one_fibre_and_mirror():
    model = _stacked(_network(np.random.default_rng(12), 3, 2))
    g = np.ones(model.n_u, dtype=bool)
    red = describe_structure(model, g, g)
    assert (red.groups, red.identical, red.mirrored) == (3, 2, 1)
    assert len(red.subsystems) == 2 and all(s.n == 4 for s in red.subsystems)
    _compare(model, g)


def test_reduction_refuses_when_symmetry_is_broken():
    rng = np.random.default_rng(13)
    sym = _stacked(_network(rng, 1, 4))
    full = np.ones(sym.n_u, dtype=bool)
    assert describe_structure(sym, full, full).mirrored == 1
    # a selection that is not mirror symmetric
    g = np.array([True, True, False, False])
    red = describe_structure(sym, g, g)
    assert not red.applies and "selection" in red.notes[0]
    # disturbance channels not mirror symmetric
    red = describe_structure(sym, full, g)
    assert not red.applies and "disturbed" in red.notes[0]
    # different end conditions: A itself is not mirror symmetric
    lop = _stacked(_network(rng, 1, 4, ends=("fixed", "free")))
    red = describe_structure(lop, full, full)
    assert not red.applies and "A is not" in red.notes[0]
    # the model's own D pairs output i with ESA i: [C D]'[C D] is not mirror symmetric
    own = _network(rng, 1, 4)
    red = describe_structure(own, full, full)
    assert not red.applies and "output weights" in red.notes[0]
    # ... and it couples parallel fibres, so they do not decouple either
    two = _network(rng, 2, 2)
    assert describe_structure(two, np.ones(4, bool), np.ones(4, bool)).groups == 1
    # every refused case still gets the exact answer, through the one-block path
    for model, sel in ((sym, g), (lop, full), (own, full)):
        _, st = _compare(model, sel)
        assert st.record.stage.startswith("structured[none]")


def test_fibres_with_different_selections_are_not_merged():
    model = _stacked(_network(np.random.default_rng(14), 2, 2))
    g = np.array([True, True, True, False])
    red = describe_structure(model, g, g)
    assert red.groups == 2 and red.identical == 0
    _compare(model, g)


def test_generic_fallback_is_the_generic_solver():
    model = _network(np.random.default_rng(15), 1, 2)
    g = np.ones(model.n_u, dtype=bool)
    st = solve_mu_structured(model, g, g, ALPHA, rho=RHO, u_max=U_MAX, fallback="generic")
    gen = solve_mu(model, g, g, ALPHA, rho=RHO, u_max=U_MAX)
    assert st.record == dataclasses.replace(st.record, stage=gen.record.stage)
    assert st.mu == pytest.approx(gen.mu, rel=1e-12)


def test_twelve_identical_fibres_have_the_mu_of_one_fibre():
    # F identical fibres decouple and share nu, so their mu is one fibre's (checked here
    # against the generic solve of the single fibre, with more than ten groups to index)
    one = _stacked(_network(np.random.default_rng(16), 1, 1))
    many = _stacked(_network(np.random.default_rng(16), 12, 1))
    g1, g12 = np.ones(1, dtype=bool), np.ones(12, dtype=bool)
    red = describe_structure(many, g12, g12)
    assert (red.groups, red.identical, red.mirrored, len(red.subsystems)) == (12, 11, 1, 2)
    gen = solve_mu(one, g1, g1, ALPHA, rho=RHO, u_max=U_MAX)
    st = solve_mu_structured(many, g12, g12, ALPHA, rho=RHO, u_max=U_MAX)
    assert gen.certified and st.certified, st.reason
    assert st.mu == pytest.approx(gen.mu, rel=MU_RTOL)
