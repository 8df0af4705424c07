"""The rotation's search: exactness against enumeration, its stopping threshold, reuse of
SDPs across searches, and the redesign around damaged ESAs (issue 5, items 2 and 5)."""

from __future__ import annotations

import itertools
import json
import math
import subprocess
import sys

import numpy as np
import pytest

from designer.config import builtin_config_text, parse_config
from designer.design import run_design
from designer.exceptions import InfeasibleDesign
from designer.lmi import synthesize
from designer.model import build_model, is_stabilisable
from designer.rotation import Candidate, _heat_of, design_rotation
from designer.schedule import schedule_feasible, schedule_milp, unseen_threshold


def small_rotation_text(**replace: str) -> str:
    """A chain of 4 ESAs, 3 periods of 60 s, 2 ESAs a period (small SDPs: 8 states)."""
    txt = (builtin_config_text("rotation").replace("esas_per_fibre = 8", "esas_per_fibre = 4")
           .replace("count = 4", "count = 3").replace("max_active = 3", "max_active = 2")
           .replace("min_rest = 2", "min_rest = 1").replace("length_s = 40.0", "length_s = 60.0"))
    for old, new in replace.items():
        assert old in txt, old
        txt = txt.replace(old, new)
    return txt


def small_rotation_cfg(**replace: str):
    return parse_config(small_rotation_text(**replace), "small-rotation")


def _enumerated_optimum(cfg) -> tuple[float, list[list[int]]]:
    """Every selection's own SDP, then every assignment of them to the periods."""
    model = build_model(cfg)
    n, d, per = model.n_u, cfg.design, cfg.periods
    cands = []
    for k in range(per.min_active, (per.max_active or n) + 1):
        for esas in itertools.combinations([i for i in range(n) if i + 1 not in per.damaged],
                                           k):
            g = np.zeros(n, dtype=bool)
            g[list(esas)] = True
            if not is_stabilisable(model.A, model.Bu[:, g]):
                continue
            syn = synthesize(model, g, d.alpha, rho=cfg.performance.rho,
                             u_max=cfg.performance.u_max_N, p_min_eig=d.p_min_eig)
            if syn.certified:
                cost = syn.mu + d.actuator_weight * k
                cands.append(Candidate(0, g, syn.mu, cost, _heat_of(model, syn, g, cfg), None))
    best, arg = math.inf, None
    for picks in itertools.product(range(len(cands)), repeat=per.count):
        c = sum(cands[s].cost for s in picks)
        if c < best and schedule_feasible(cands, list(picks), cfg):
            best, arg = c, picks
    assert arg is not None
    return best, [[int(i) + 1 for i in np.flatnonzero(cands[s].gamma)] for s in arg]


# ------------------------------------------------------------------ stopping threshold
def _random_cands(rng: np.random.Generator, n: int, m: int) -> list[Candidate]:
    out = []
    for mask in rng.choice(np.arange(1, 2**n), size=m, replace=False):
        g = np.array([(int(mask) >> i) & 1 for i in range(n)], dtype=bool)
        cost = float(rng.uniform(0.1, 1.0))
        out.append(Candidate(int(mask), g, cost, cost, rng.uniform(0, 3.0, n) * g, None))
    return out


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_threshold_is_the_least_cost_an_unseen_selection_cannot_beat(seed):
    cfg = small_rotation_cfg()
    cands = _random_cands(np.random.default_rng(seed), 4, 8)
    best = schedule_milp(cands, cfg, 4)
    assert best is not None
    tau = unseen_threshold(cands, cfg, 4, best[0])
    # at tau, a schedule using an unseen selection is no better than the incumbent ...
    at = schedule_milp(cands, cfg, 4, unseen_cost=tau, bound=True)
    assert at is None or at[0] >= best[0] - 1e-9
    # ... and just below it one is, so generation could not stop any earlier
    below = schedule_milp(cands, cfg, 4, unseen_cost=tau - 1e-3)
    assert below is not None and below[0] < best[0]


# ------------------------------------------------------------------ the search
@pytest.mark.parametrize("replace", [{}, {"[periods]": "[periods]\ndamaged = [4]"}])
def test_search_finds_the_enumerated_optimum(replace):
    cfg = small_rotation_cfg(**replace)
    res = design_rotation(build_model(cfg), cfg)
    best, sel = _enumerated_optimum(cfg)
    assert res.proven
    assert res.lower == pytest.approx(best, rel=1e-6)
    got = [[int(i) + 1 for i in np.flatnonzero(s.inputs)] for s in res.syntheses]
    # the same selections; the order may differ between cycles of equal cost (a cycle run
    # backwards meets the same cross-period constraints)
    assert sorted(got) == sorted(sel)


def test_known_evaluations_are_not_solved_again():
    cfg = small_rotation_cfg()
    model = build_model(cfg)
    first = design_rotation(model, cfg)
    assert first.sdps > 0
    again = design_rotation(model, cfg, known=first.evaluations)
    assert again.sdps == 0
    # the same SDP values, summed in another order when they come from the memo
    assert again.cost == pytest.approx(first.cost, rel=1e-12)
    assert again.lower == pytest.approx(first.lower, rel=1e-12)


def test_selections_no_period_admits_get_no_sdp():
    cfg = small_rotation_cfg(**{"[periods]": "[periods]\nforced_off = [[1], [1], [1]]"})
    res = design_rotation(build_model(cfg), cfg)
    leaves = [ev.inputs for ev in res.evaluations if ev.inputs == ev.disturbed]
    assert leaves and not any(S & 1 for S in leaves)
    assert all(not s.inputs[0] for s in res.syntheses)


# ------------------------------------------------------------------ damage
def test_damaged_rotation_reports_the_loss_against_the_intact_rotation():
    cfg = small_rotation_cfg(**{"[periods]": "[periods]\ndamaged = [4]"})
    run = run_design(cfg, small_rotation_text(**{"[periods]": "[periods]\ndamaged = [4]"}))
    dmg = run.details["damage"]
    intact_cfg = small_rotation_cfg()
    intact = design_rotation(build_model(intact_cfg), intact_cfg)
    assert dmg["damaged"] == [4]
    assert dmg["cost_undamaged"] == pytest.approx(intact.cost, rel=1e-6)
    assert dmg["cost"] == pytest.approx(run.details["rotation"]["cost"])
    # the intact network can run every schedule the damaged one can
    assert dmg["cost"] >= dmg["cost_undamaged"] * (1 - 1e-6)
    assert dmg["loss_percent"] == pytest.approx(
        100 * (dmg["cost"] - dmg["cost_undamaged"]) / dmg["cost_undamaged"])
    assert len(dmg["mu"]) == len(dmg["mu_undamaged"]) == 3
    assert all(4 not in esas for esas in dmg["schedule"])
    assert dmg["sdps_undamaged"] < intact.sdps  # the damaged search's SDPs were reused
    assert run.doc["method_details"]["damage"]["loss_percent"] == pytest.approx(
        dmg["loss_percent"])


def test_damage_that_breaks_a_cross_period_constraint_names_it_without_an_sdp():
    # ESAs 1 and 2 left, two a period: both on in every period, more than two in a row
    cfg = small_rotation_cfg(**{"[periods]": "[periods]\ndamaged = [3, 4]"})
    with pytest.raises(InfeasibleDesign, match="max_consecutive_on") as err:
        design_rotation(build_model(cfg), cfg)
    assert "[3, 4]" in str(err.value)


def test_cli_damaged_rotation(tmp_path):
    cfg_path = tmp_path / "muscle.toml"
    cfg_path.write_text(small_rotation_text())
    proc = subprocess.run(
        [sys.executable, "-m", "designer.cli", "design", str(cfg_path), "--damaged", "4",
         "--out", str(tmp_path / "out"), "--json"],
        capture_output=True, text=True, timeout=600,
    )
    assert proc.returncode == 0, proc.stderr
    s = json.loads(proc.stdout.strip().splitlines()[-1])
    assert s["damage"]["damaged"] == [4] and s["damage"]["loss_percent"] >= -1e-4
    assert s["rotation"]["proven"] and s["rotation"]["gap"] == pytest.approx(0.0, abs=1e-9)
    assert s["rotation"]["dwell_s"] == [60.0, 60.0, 60.0]
    assert "damaged: rotation cost" in proc.stderr
    bad = subprocess.run(
        [sys.executable, "-m", "designer.cli", "design", str(cfg_path), "--damaged", "3,4",
         "--out", str(tmp_path / "bad")],
        capture_output=True, text=True, timeout=600,
    )
    assert bad.returncode == 2
    assert "max_consecutive_on" in bad.stderr and "Traceback" not in bad.stderr
