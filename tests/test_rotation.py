"""Multi-period rotation: thermal model, schedule constraints, switching check, bad input."""

from __future__ import annotations

import itertools
import math

import numpy as np
import pytest
from scipy.integrate import solve_ivp
from test_rotation_search import small_rotation_cfg  # the same 4-ESA rotation config

from designer.config import ThermalConfig
from designer.exceptions import ConfigError, InfeasibleDesign
from designer.model import build_model
from designer.rotation import Candidate, design_rotation, schedule_feasible, schedule_milp
from designer.switching import PeriodGains, check_switching, simulate_schedule
from designer.thermal import periodic_temperatures, step_response

TH = ThermalConfig(coil_resistance_ohm=5.4, thermal_resistance_K_per_W=20.0,
                   thermal_capacitance_J_per_K=3.0, ambient_C=25.0, limit_C=80.0)


# ------------------------------------------------------------------ thermal model
def test_step_response_matches_the_ode():
    t = np.linspace(0, 400, 41)
    sol = solve_ivp(lambda _t, T: [(2.0 - (T[0] - TH.ambient_C) / 20.0) / 3.0], (0, 400),
                    [TH.ambient_C], t_eval=t, rtol=1e-10, atol=1e-10)
    assert np.allclose(step_response(2.0, t, TH), sol.y[0], atol=1e-6)
    assert step_response(2.0, np.array([1e6]), TH)[0] == pytest.approx(25.0 + 20.0 * 2.0)


def test_periodic_orbit_is_the_limit_of_the_ode_from_ambient():
    heats = np.array([[3.0, 0.0], [0.0, 1.0], [2.0, 2.0]])  # 3 periods x 2 ESAs
    L = 20.0
    orbit = periodic_temperatures(heats, L, TH)
    tau = 60.0

    def rhs(t: float, T: np.ndarray) -> np.ndarray:
        j = int(t // L) % 3
        return (heats[j] - (T - TH.ambient_C) / 20.0) / 3.0

    T = np.full(2, TH.ambient_C)
    ends = []
    for cycle in range(40):
        for j in range(3):
            t0 = (cycle * 3 + j) * L
            sol = solve_ivp(rhs, (t0, t0 + L - 1e-9), T, rtol=1e-10, atol=1e-10)
            T = sol.y[:, -1]
            ends.append(T.copy())
            # from ambient the trajectory never exceeds the orbit
            assert np.all(orbit[j] + 1e-6 >= T)
    assert np.allclose(np.array(ends[-3:]), orbit, atol=1e-5 * (1 + 40 * L / tau))


# ------------------------------------------------------------------ schedule MILP
def _cands(rng: np.random.Generator, n: int, m: int) -> list[Candidate]:
    masks = rng.choice(np.arange(1, 2**n), size=m, replace=False)
    out = []
    for mask in masks:
        g = np.array([(int(mask) >> i) & 1 for i in range(n)], dtype=bool)
        cost = float(rng.uniform(0.1, 1.0))
        out.append(Candidate(int(mask), g, cost, cost, rng.uniform(0, 3.0, n) * g, None))
    return out


@pytest.mark.parametrize("constraint", [
    {"max_consecutive_on = 2": "max_consecutive_on = 1"},
    {"min_rest = 1": "min_rest = 2", "count = 3": "count = 4"},
    {"limit_C = 80.0": "limit_C = 60.0"},
    {"[periods]": "[periods]\nforced_off = [[1], [], [2, 3]]"},
    {"[periods]": "[periods]\nforced_on = [[], [4]]"},
])
def test_milp_equals_enumeration_for_each_constraint_kind(constraint):
    cfg = small_rotation_cfg(**constraint)
    rng = np.random.default_rng(abs(hash(tuple(constraint.items()))) % 2**32)
    for _trial in range(3):
        cands = _cands(rng, 4, 9)
        got = schedule_milp(cands, cfg, 4)
        best = math.inf
        for picks in itertools.product(range(len(cands)), repeat=cfg.periods.count):
            if schedule_feasible(cands, list(picks), cfg):
                best = min(best, sum(cands[s].cost for s in picks))
        if math.isinf(best):
            assert got is None
        else:
            assert got is not None
            assert got[0] == pytest.approx(best, rel=1e-9)
            assert schedule_feasible(cands, got[1], cfg)


def test_no_good_cut_excludes_exactly_that_schedule():
    cfg = small_rotation_cfg()
    cands = _cands(np.random.default_rng(3), 4, 8)
    first = schedule_milp(cands, cfg, 4)
    assert first is not None
    second = schedule_milp(cands, cfg, 4, cuts=[first[1]])
    assert second is not None and second[1] != first[1] and second[0] >= first[0] - 1e-12


# ------------------------------------------------------------------ switching
def _period(P: np.ndarray, alpha: float) -> PeriodGains:
    """A period given by its certificate directly (the check needs only P, K, alpha, mu0, mu1)."""
    return PeriodGains(np.array([True]), np.array([True]), np.zeros((1, P.shape[0])), P,
                       alpha, 1.0, 1.0)


def test_switching_check_catches_a_schedule_built_to_fail():
    # Ellipsoids elongated along crossed axes: each switch multiplies V by up to 1e4 and the
    # cycle by 1e8; a dwell with alpha tau < ln(1e8)/2 cannot absorb it.
    periods = [_period(np.diag([1e-2, 1e2]), 0.1), _period(np.diag([1e2, 1e-2]), 0.1)]
    short = check_switching(periods, [10.0, 10.0], rho=1.0)
    assert not short.stable and "dwell-time" in short.reason
    assert short.jump_factor == pytest.approx([1e4, 1e4])
    long = check_switching(periods, [100.0, 100.0], rho=1.0)  # alpha tau = 10 > 9.21
    assert long.stable and math.isfinite(long.mu_switched)
    assert long.mu_switched >= max(long.mu_periods)


def test_switched_bound_holds_on_a_real_schedule():
    cfg = small_rotation_cfg()
    model = build_model(cfg)
    result = design_rotation(model, cfg)
    assert result.proven and result.gap == pytest.approx(0.0, abs=1e-9)
    assert all(s.certified for s in result.syntheses)
    rep = result.switching
    assert rep.stable and rep.sim_ok
    gains = [PeriodGains(s.inputs, s.disturbed, s.K, s.P, s.alpha, s.mu0, s.mu1)
             for s in result.syntheses]
    sim = simulate_schedule(model, gains, result.dwell_s, amplitude=0.0088, omega=0.1)
    n_w = max(int(s.disturbed.sum()) for s in result.syntheses)
    assert sim["p_norm"].max() <= rep.mu_switched * 0.0088 * math.sqrt(n_w)
    # the schedule respects every constraint it was given
    for s in result.syntheses:
        assert 2 <= int(s.inputs.sum()) <= 2
    assert (result.temperatures_C <= cfg.periods.thermal.limit_C).all()


# ------------------------------------------------------------------ bad input
@pytest.mark.parametrize("replace, field", [
    ({"limit_C = 80.0": "limit_C = 20.0"}, "limit_C"),
    ({"max_active = 2": "max_active = 1"}, "max_active"),
    ({"[periods]": "[periods]\nforced_off = [[9]]"}, "forced_off"),
    ({"[periods]": "[periods]\nforced_off = [[1], [1], [1], [1]]"}, "forced_off"),
])
def test_bad_rotation_config_names_the_field(replace, field):
    with pytest.raises(ConfigError, match=field):
        small_rotation_cfg(**replace)


def test_impossible_request_names_the_failing_constraint():
    # 3 periods, two ESAs per period, at most one period on in a row and a rest of two:
    # every ESA is on at most once per cycle, 4 slots for the 6 needed.
    cfg = small_rotation_cfg(**{"max_consecutive_on = 2": "max_consecutive_on = 1",
                        "min_rest = 1": "min_rest = 2"})
    with pytest.raises(InfeasibleDesign, match="no cyclic schedule") as err:
        design_rotation(build_model(cfg), cfg)
    assert "max_consecutive_on" in str(err.value) or "min_rest" in str(err.value)


def test_too_many_damaged_is_a_clear_error():
    cfg = small_rotation_cfg(**{"[periods]": "[periods]\ndamaged = [1, 2, 3]"})
    with pytest.raises(InfeasibleDesign, match="min_active"):
        design_rotation(build_model(cfg), cfg)
