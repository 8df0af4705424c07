"""Issue 5, item 4: no jump of the commanded force at a period switch beyond what the design
allows.  The firmware limits each ESA's force change per tick after a switch to
EXO_SWITCH_SLEW (codegen: the designer's certified jump, verification.switching.
force_jump_bound_N, spread over periods.switch_transition_s) until the force has caught up.

Design: the firmware's two-period fixture (all 8 ESAs, then 5 of them, 0.5 s each), with a
switching report added as the designer writes it.  Its LQR gains carry no certified bound
on ||p||, so the test holds ||p|| to the unlimited run's envelope instead (documented in
docs/firmware.md)."""

from __future__ import annotations

import dataclasses
import math
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest

from firmware.codegen import codegen
from firmware.design_io import canonical_hash
from firmware.quantise import FORCE_LIMIT
from firmware.testing import fixture_design, variant_config, write_fixture
from hil.build import build_sil
from hil.design_file import load_design
from hil.lockstep import Lockstep, Scenario
from hil.sil_lib import SilFirmware

GAMMAS = [[1] * 8, [1, 0, 1, 0, 1, 0, 1, 1]]
SWITCH_TICKS = [250, 500]  # the ticks that first apply the next period's gains


def _doc(jump_n: float | None) -> dict[str, Any]:
    # the LQR fixture with the 25 Hz estimator and the 16-bit gains its slew calibration was
    # measured with: at the default 40 Hz its faster velocity estimate keeps u moving by more
    # than the slew for 41 ticks after a switch (the limit's time is 40), and with the 8-bit
    # gains "auto" picks for 8 ESAs u keeps moving by more than the slew after the second
    # switch until the run ends -- properties of this uncertified gain, not of the limit the
    # test is about
    doc = fixture_design(*variant_config(estimator_bandwidth_hz=25.0, gain_bits=16),
                         gammas=GAMMAS)
    doc["schedule"]["dwell_s"] = [0.5, 0.5]
    if jump_n is not None:
        doc["verification"]["switching"] = {
            "stable": True, "force_jump_bound_N": [jump_n, jump_n], "sim_ok": True}
    doc["hash"] = canonical_hash(doc)
    return doc


def _run(tmp: Path, doc: dict[str, Any]) -> tuple[Any, Any]:
    path = write_fixture(tmp / "design.json", doc)
    build = build_sil(path, tmp)
    design = dataclasses.replace(load_design(path), disturbance_amplitude=0.02)
    fw = SilFirmware(build.library, design.n_x, design.n_u)
    try:
        runner = Lockstep(design, fw, Scenario(duration_s=1.2))
        runner.boot()
        for _ in range(runner.n_ticks):
            runner.step()
        return runner.trace(), design
    finally:
        fw.close()


@pytest.fixture(scope="module")
def runs(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    free, _ = _run(tmp_path_factory.mktemp("free"), _doc(None))
    # the certificate the designer would write: a bound on the jump at a switch, here the
    # fixture's own largest one (a certificate can be no tighter)
    doc = _doc(None)
    lsb = doc["actuator"]["max_force_N"] / FORCE_LIMIT
    du = np.abs(np.diff(free.u.astype(int), axis=0))
    jump_n = float(max(du[k - 1].max() for k in SWITCH_TICKS)) * lsb
    tmp = tmp_path_factory.mktemp("slew")
    limited, design = _run(tmp, _doc(jump_n))
    g = codegen(tmp / "design.json", tmp / "gen_check")
    text = (g.files[0].parent / "exo_design.h").read_text()
    slew = int(text.split("#define EXO_SWITCH_SLEW ")[1].split()[0])
    max_ticks = int(text.split("#define EXO_SWITCH_MAX_TICKS ")[1].split("u")[0])
    return {"free": free, "limited": limited, "design": design, "slew": slew,
            "max_ticks": max_ticks, "doc": _doc(jump_n), "jump_n": jump_n}


def test_the_header_carries_the_certified_jump_spread_over_the_transition(runs) -> None:
    doc = runs["doc"]
    force_lsb = doc["actuator"]["max_force_N"] / FORCE_LIMIT
    ticks = round(0.01 * doc["firmware"]["control_rate_hz"])  # the default transition
    assert runs["slew"] == math.ceil(runs["jump_n"] / force_lsb / ticks)
    assert runs["max_ticks"] == 8 * ticks
    assert codegen_slew_of(_doc(None)) == 0  # no switching report: no limit


def codegen_slew_of(doc: dict[str, Any]) -> int:
    import tempfile

    with tempfile.TemporaryDirectory() as d:
        g = codegen(write_fixture(Path(d) / "design.json", doc), Path(d) / "gen")
        text = (g.files[0].parent / "exo_design.h").read_text()
    return int(text.split("#define EXO_SWITCH_SLEW ")[1].split()[0])


def test_the_force_never_steps_by_more_than_the_slew_across_a_switch(runs) -> None:
    free, limited, slew = runs["free"], runs["limited"], runs["slew"]
    for trace in (free, limited):  # the switches happen where the schedule puts them
        used = np.concatenate([[0], trace.period[:-1]])
        assert list(np.flatnonzero(np.diff(used.astype(int))) + 1) == SWITCH_TICKS
    du_free = np.abs(np.diff(free.u.astype(int), axis=0))
    du = np.abs(np.diff(limited.u.astype(int), axis=0))
    quiet = np.ones(du.shape[0], dtype=bool)
    for k in SWITCH_TICKS:
        # without the limit the switch is a jump the limit has to act on ...
        assert du_free[k - 1].max() > 2 * slew, (k, du_free[k - 1].max(), slew)
        # ... with it, from the switch tick on some ESA moves by exactly the slew each tick
        # (the limit acting) and none by more, until a tick in which every ESA moves by
        # less: the force has caught up with u = -K x, before the limit's time ran out
        e = k - 1 + int(np.argmax(du[k - 1:].max(axis=1) < slew))
        assert e - (k - 1) >= 2, "the limit acted for at least two ticks"
        assert e - (k - 1) <= runs["max_ticks"], "caught up before the limit's time ran out"
        assert du[k - 1:e].max() == slew, (k, du[k - 1:e].max(axis=1), slew)
        quiet[k - 1:e + 1] = False
    # away from the switches the limit is off: the force moves as fast as the loop asks
    assert du[quiet].max() > slew


def test_the_limited_loop_keeps_the_performance_output_in_the_free_loops_envelope(runs) -> None:
    free, limited, design = runs["free"], runs["limited"], runs["design"]
    doc = runs["doc"]
    C = np.asarray(doc["model"]["C"], dtype=float)
    D = np.asarray(doc["model"]["D"], dtype=float)
    lsb = doc["actuator"]["max_force_N"] / FORCE_LIMIT

    def p_norm(trace: Any) -> np.ndarray:
        u = trace.u.astype(float) * lsb
        return np.linalg.norm(trace.x @ C.T + u @ D.T, axis=1)

    pf, pl = p_norm(free), p_norm(limited)
    assert pl.max() <= 1.1 * pf.max(), (pl.max(), pf.max())
    # and the loop did move: the bound is not met by doing nothing
    assert pl.max() > 0.1 * pf.max() > 0
    assert design.n_u == 8


@pytest.mark.parametrize("bound", [[], "0.01", [0.01, "x"], [-0.01]])
def test_a_malformed_jump_bound_is_refused_naming_the_field(tmp_path: Path, bound: Any) -> None:
    from firmware.design_io import DesignError

    doc = _doc(0.01)
    doc["verification"]["switching"]["force_jump_bound_N"] = bound
    doc["hash"] = canonical_hash(doc)
    with pytest.raises(DesignError, match=re.escape("verification.switching.force_jump_bound_N")):
        codegen(write_fixture(tmp_path / "design.json", doc), tmp_path / "gen")
