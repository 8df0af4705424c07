"""The AVR build in simavr (PIL) across period switches: same results as SIL with either gain
word, and no step over the cycle budget.

Design: the firmware's two-period fixture (all 8 ESAs, then 5 of them, the design of
tests/test_sil_switch_slew.py without its slew limit) with dwells of 0.05 s, so that 0.3 s
holds five switches, both ways.  Disturbance 0.002 N: in PIL the fixture's LQR gains grow
an oscillation that SIL does not (the drive acts ~0.5 ms late there; period 1 drives a
sensor out of the ADC window by tick ~165 at any disturbance from 0.005 N, a fault and the
safe state), and a fault would end the comparison early.

Until the firmware kept a second gain buffer, the idle time after a switch copied the new
table whole (~22 000 cycles): the next step started ~4 800 cycles late, ran the estimator
(then compiled C in the idle time) itself (10 842 cycles) and still held the estimate when
the next sampling sequence was due; the firmware latched the overrun fault, went safe, and
PIL and SIL parted (on 0.5 s dwells: 50 of 69 frames equal, the first mismatch 4 ticks after
the switch).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import numpy as np
import pytest

from firmware.design_io import canonical_hash
from firmware.testing import fixture_design, variant_config, write_fixture
from hil.build import build_sil
from hil.pil.agreement import find_alignment
from hil.pil.commands import timing_summary
from hil.pil.run import PilOptions, build_pil_firmware, run_pil
from hil.sil_lib import SilFirmware

GAMMAS = [[1] * 8, [1, 0, 1, 0, 1, 0, 1, 1]]
DWELL_S = 0.05
DURATION_S = 0.3
AMPLITUDE_N = "0.002"


def rotation_design(path: Path, gain_bits: int | str = "auto") -> Path:
    doc = fixture_design(*variant_config(gain_bits=gain_bits), gammas=GAMMAS)
    doc["schedule"]["dwell_s"] = [DWELL_S, DWELL_S]
    doc["hash"] = canonical_hash(doc)
    return write_fixture(path, doc)


def _run_rotation(tmp: Path, gain_bits: int | str) -> dict[str, Any]:
    design_path = rotation_design(tmp / "design.json", gain_bits)
    build = build_pil_firmware(design_path, tmp / "pil")
    res = run_pil(design_path, PilOptions(duration_s=DURATION_S, amplitude=AMPLITUDE_N),
                  tmp / "pil", build)
    sb = build_sil(design_path, tmp / "sil")
    return {"res": res, "design": res.design, "sil_lib": sb.library}


@pytest.fixture(scope="module")
def pil_rotation(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """The rotation in the gain word "auto" picks: 8 bits (8 ESAs do not fit 16 bits'
    budget)."""
    return _run_rotation(tmp_path_factory.mktemp("pilrot"), "auto")


@pytest.fixture(scope="module")
def pil_rotation16(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    """The same rotation with 16-bit gains: the other kernel (its per-period byte shift,
    EXO_K_SHIFT_8_15) on the real binary, for the agreement with SIL."""
    return _run_rotation(tmp_path_factory.mktemp("pilrot16"), 16)


def _switches(ticks: np.ndarray, period: np.ndarray) -> np.ndarray:
    return ticks[1:][np.diff(period.astype(int)) != 0]


def test_the_rotation_switches_on_schedule_and_the_firmware_keeps_running(pil_rotation) -> None:
    res = pil_rotation["res"]
    d = res.design
    ticks, period = res.trace.telemetry("period")
    dwell = round(DWELL_S * d.control_rate_hz)
    sw = _switches(ticks, period)
    assert len(sw) >= 4, sw
    # every dwell, to within the frames' spacing
    assert np.all(np.abs(np.diff(sw) - dwell) <= d.telemetry_decimation), sw
    _, flags = res.trace.telemetry("flags")
    _, fault = res.trace.telemetry("fault")
    assert np.all(flags & 0x01), "the firmware stopped running"
    assert not np.any(fault), f"faults latched: {sorted({hex(int(f)) for f in fault if f})}"
    assert not any(f.name == "fault_event" for _, f in res.trace.frames)


@pytest.mark.parametrize(("which", "gain_bits"), [("pil_rotation", 8), ("pil_rotation16", 16)])
def test_pil_and_sil_agree_bit_for_bit_across_the_switches(
        request: pytest.FixtureRequest, which: str, gain_bits: int) -> None:
    """As tests/test_pil_firmware.py's 8-ESA test: fed the ADC codes each AVR step read, the
    SIL library reproduces every telemetry frame's x_hat and u exactly, those after each
    switch included, with either gain word."""
    run = request.getfixturevalue(which)
    res, d, lib = run["res"], run["design"], run["sil_lib"]
    assert res.build.generated.fmt.gain_bits == gain_bits
    assert res.trace.provenance is not None
    al = find_alignment(d, lambda: SilFirmware(lib, d.n_x, d.n_u), res.trace)
    assert al.offset is None  # the per-step provenance explained it
    assert al.frames >= 0.9 * res.trace.t.shape[0] / d.telemetry_decimation
    assert al.matched == al.frames, f"first mismatch at tick {al.first_mismatch_tick}: {al}"
    # the frames do cover both periods' gains: period 1 drives ESAs 0, 2, 4, 6, 7 only (a
    # frame right after a change may still carry the old period's u: the switch happens at
    # the end of its tick)
    _, period = res.trace.telemetry("period")
    _, u = res.trace.telemetry("u")
    steady = np.concatenate([[False], period[1:] == period[:-1]])
    p1, p0 = steady & (period == 1), steady & (period == 0)
    assert p1.sum() >= 8 and p0.sum() >= 8
    assert np.all(u[p1][:, [1, 3, 5]] == 0) and np.any(u[p1][:, [0, 2, 4, 6, 7]] != 0)
    assert np.any(u[p0][:, [1, 3, 5]] != 0)


def test_no_step_of_a_rotation_design_exceeds_the_cycle_budget(pil_rotation) -> None:
    """DESIGN.md / issue 6: every control step <= 8000 cycles, the switches' steps included."""
    res = pil_rotation["res"]
    tm = timing_summary(res.harness, res.design.control_rate_hz)
    s = tm["step_cycles"]
    assert s["count"] >= DURATION_S * res.design.control_rate_hz
    assert s["max"] <= tm["step_budget_cycles"] == 8000, (
        f"exo_app_tick takes {s['min']}/{s['median']}/{s['max']} cycles (min/median/max), "
        f"budget {tm['step_budget_cycles']}; the longest step: {tm['max_step_profile'][:6]}"
    )


def test_a_switch_costs_the_step_no_gain_copy_and_the_step_holds_the_estimate(
        pil_rotation) -> None:
    """The next period's gains are copied into the second buffer a row per idle time during
    the dwell, so the switch costs the step nothing; the estimator runs in every step
    (hal_estimate), the switches' included, and no step runs past its period."""
    res = pil_rotation["res"]
    names = {p["function"] for p in res.harness["max_step_profile"]}
    assert "hal_estimate" in names and "hal_gain_rows" in names, names
    assert not any(n.startswith(("exo_gains_", "exo_control_load")) for n in names), names
    period = res.harness["f_cpu"] / res.design.control_rate_hz
    assert res.harness["step"]["max"] < period
