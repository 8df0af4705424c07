"""The exomuscle firmware's AVR build in simavr (PIL): cycle budget, stack, and agreement
with SIL on the same scenario.

Design: the firmware's fixture (an LQR gain on the built-in 8-ESA, 32-state example), with a
disturbance of 0.04 N, which keeps the loop linear and every position inside the ADC window
(half of what ``--amplitude linear`` computes for this design), so the comparison's bound
applies.  0.5 s of simulated time keeps the test short; ``bench/firmware_cycles.py`` runs the
full scenario.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest

from hil.build import build_sil
from hil.lockstep import Scenario
from hil.pil.agreement import timing_bound
from hil.pil.commands import timing_summary
from hil.pil.run import PilOptions, build_pil_firmware, run_pil
from hil.run import simulate
from hil.sil_lib import SilFirmware

DURATION_S = 0.5
AMPLITUDE_N = "0.04"


@pytest.fixture(scope="module")
def pil_and_sil(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Any]:
    from firmware.testing import write_fixture

    tmp = tmp_path_factory.mktemp("pilfw")
    design_path = write_fixture(tmp / "design.json")
    build = build_pil_firmware(design_path, tmp / "pil")
    res = run_pil(design_path, PilOptions(duration_s=DURATION_S, amplitude=AMPLITUDE_N),
                  tmp / "pil", build)
    d = res.design
    sb = build_sil(design_path, tmp / "sil")
    fw = SilFirmware(sb.library, d.n_x, d.n_u)
    try:
        sil, _ = simulate(d, fw, Scenario(duration_s=DURATION_S))
    finally:
        fw.close()
    return {"res": res, "sil": sil, "design": d, "sil_lib": sb.library}


def test_the_pil_run_completes_the_scenario_and_the_firmware_talks(pil_and_sil) -> None:
    res = pil_and_sil["res"]
    t = res.trace
    assert t.t.shape[0] == round(DURATION_S * res.design.control_rate_hz)
    assert t.uart_errors and not any(t.uart_errors.values())
    ticks, flags = t.telemetry("flags")
    assert len(ticks) >= 0.9 * t.t.shape[0] / res.design.telemetry_decimation
    assert np.all(flags & 0x01)  # running throughout
    assert res.harness["adc"]["channels_8_15"] > 0  # served by the harness, not simavr's model
    assert not t.undriven_pins  # every bridge input is an output while running
    assert t.enable[1:].all()


def test_control_step_fits_the_cycle_budget_with_all_eight_esas(pil_and_sil) -> None:
    """DESIGN.md / issue 6: one control step <= 8000 cycles (0.5 ms, 25 % of a 500 Hz
    period), measured on the AVR image in simavr, with every ESA active (the 8 x 32 gain,
    the most work any design asks of the step), the start command's tick included.  The
    step is the whole of it: test_the_step_holds_the_estimate_and_the_gain_product.  With
    16-bit gains this step is 10 259 cycles; "auto" takes the 8-bit gains for it."""
    res = pil_and_sil["res"]
    tm = timing_summary(res.harness, res.design.control_rate_hz)
    s = tm["step_cycles"]
    assert max(int(g.sum()) for g in res.design.gammas) == res.design.n_u == 8
    assert res.build.generated.fmt.gain_bits == 8
    assert tm["step_budget_cycles"] == 8000
    assert s["count"] >= DURATION_S * res.design.control_rate_hz
    assert s["max"] <= tm["step_budget_cycles"], (
        f"exo_app_tick takes {s['min']}/{s['median']}/{s['max']} cycles (min/median/max), "
        f"budget {tm['step_budget_cycles']}; the longest step: {tm['max_step_profile'][:6]}"
    )
    assert tm["step_within_budget"]


def test_the_cycle_model_is_the_measured_kernel(pil_and_sil) -> None:
    """firmware/timing.py decides the gain word ("auto") and the designer's loop delay from
    its cycle model: it must be what the real binary does, and on the safe side."""
    from firmware.timing import kernel_cycles

    res = pil_and_sil["res"]
    fmt = res.build.generated.fmt
    d = res.design
    prof = {p["function"]: p["cycles"] for p in res.harness["max_step_profile"]}
    model = kernel_cycles(d.n_u, d.n_x, 8, fmt.K_vel_shift, fmt.K_shift[0])
    assert prof["hal_gain_rows"] <= model <= 1.02 * prof["hal_gain_rows"], (prof, model)


def test_the_step_holds_the_estimate_and_the_gain_product(pil_and_sil) -> None:
    """What the budget measures is the step the issue names: the estimator runs inside
    exo_app_tick (hal_estimate), not in the idle time before it, as does u = -K x
    (hal_gain_rows); the PWM writes are inline in exo_app_tick."""
    res = pil_and_sil["res"]
    prof = {p["function"]: p["cycles"] for p in res.harness["max_step_profile"]}
    assert prof.get("hal_estimate", 0) > 0 and prof.get("hal_gain_rows", 0) > 0, prof
    # every running step: the 16 sensors' estimate and the 8 x 32 product, at least their
    # multiplies (2 cycles each: 4 a 16x16 product, 2 an 8-bit gain's)
    d = res.design
    per_mac = 4 * 2 if res.build.generated.fmt.gain_bits == 16 else 2 * 2
    floor = d.n_u * d.n_x * per_mac + 3 * d.n_mass * 8
    assert res.harness["step"]["max"] >= floor


def test_no_control_tick_is_missed(pil_and_sil) -> None:
    res = pil_and_sil["res"]
    _, fault = res.trace.telemetry("fault")
    assert not np.any(fault & 0x0010), "the firmware latched the overrun fault"
    # A step longer than the period lets the next tick pass unserved.
    period = res.harness["f_cpu"] / res.design.control_rate_hz
    assert res.harness["step"]["max"] < period


def test_stack_high_water_mark_is_measured_twice_and_fits_the_ram_budget(pil_and_sil) -> None:
    res = pil_and_sil["res"]
    st = res.harness["stack"]
    # The harness's lowest SP and the firmware's own paint agree (the paint also covers boot).
    assert 0 < st["max_depth"] <= st["painted_depth"] <= st["max_depth"] + 16
    static = st["heap_start"] - 0x200  # .data + .bss (+ .noinit)
    assert static + st["painted_depth"] <= 4096  # DESIGN.md: at most half of the 8 KB


def test_pil_and_sil_agree_within_what_timing_explains(pil_and_sil) -> None:
    res, sil, d = pil_and_sil["res"], pil_and_sil["sil"], pil_and_sil["design"]
    assert res.trace.sub_duty is not None
    tb = timing_bound(d, res.trace, sil, res.harness, res.trace.sub_duty.shape[1])
    assert tb.ok, (
        f"PIL-SIL deviation / bound = {tb.ratio:.3f} (> 1): more than timing explains "
        f"(actuation delay {tb.actuation_delay_s * 1e3:.2f} ms, inputs up to "
        f"{tb.input_age_s * 1e3:.1f} ms old)"
    )
    # The bound is not vacuous: the loop actually moved.
    assert np.abs(sil.x[:, : d.n_mass]).max() > 10 * d.adc.metres_per_count


def test_the_host_tools_talk_to_the_pil_firmware_over_its_pseudo_terminal(
    tmp_path, capsys: pytest.CaptureFixture[str]
) -> None:
    """`exo pil --pty`: the UART on a pty in real time; `exo host info --port` reads the
    running design's hash from the AVR build, as it would from /dev/ttyACM0."""
    import json
    import threading
    import time

    from designer.cli import main
    from firmware.testing import write_fixture

    design_path = write_fixture(tmp_path / "design.json")
    build = build_pil_firmware(design_path, tmp_path / "pil")
    link = tmp_path / "ttyPIL"
    done: dict[str, Any] = {}

    def run() -> None:
        try:
            done["res"] = run_pil(design_path, PilOptions(duration_s=2.0, amplitude=AMPLITUDE_N,
                                                          pty_link=link), tmp_path / "pil", build)
        except Exception as exc:  # reported by the assertion below
            done["error"] = exc

    th = threading.Thread(target=run)
    th.start()
    try:
        deadline = time.monotonic() + 30
        while not link.exists() and time.monotonic() < deadline and th.is_alive():
            time.sleep(0.05)
        assert link.exists(), done.get("error")
        capsys.readouterr()
        rc = main(["host", "info", "--port", str(link), "--baud", "1000000", "--timeout", "5",
                   "--json"])
        out = capsys.readouterr().out
    finally:
        th.join(timeout=120)
    assert not th.is_alive()
    assert "error" not in done, done.get("error")
    assert rc == 0
    assert json.loads(out)["design_hash"] == json.loads(design_path.read_text())["hash"]
    assert done["res"].harness["uart"]["from_host"] > 0


def test_the_avr_build_computes_bit_for_bit_what_the_sil_build_computes(pil_and_sil) -> None:
    """Same portable core, two compilers, two int widths: fed the ADC codes each AVR step
    actually read (the harness records which lockstep exchange every conversion came from),
    the SIL library must reproduce every telemetry frame's x_hat and u exactly."""
    from hil.pil.agreement import find_alignment

    res, d, lib = pil_and_sil["res"], pil_and_sil["design"], pil_and_sil["sil_lib"]
    assert res.trace.provenance is not None
    al = find_alignment(d, lambda: SilFirmware(lib, d.n_x, d.n_u), res.trace)
    assert al.offset is None  # the per-step provenance explained it, not a fixed offset
    assert al.frames >= 0.9 * res.trace.t.shape[0] / d.telemetry_decimation
    assert al.matched == al.frames, f"first mismatch at tick {al.first_mismatch_tick}: {al}"


def test_the_60_s_scenario_runs_through_with_every_step_in_budget(tmp_path, capsys) -> None:
    """Issue 6 item 5: `exo pil` runs the design's whole scenario (simulation.t_end_s = 60 s,
    30 000 ticks) in CI, here at `--amplitude linear` (the largest disturbance with no
    saturation: the config's 1 N, 6x the force range, takes a sensor out of its window within
    0.02 s, after which the firmware is in the safe state), with no fault, every step within
    the budget, and reports its speed (~27 Mcycles per wall second, ~55 per CPU second, on
    this machine's 2 cores)."""
    import json

    from designer.cli import main
    from firmware.testing import write_fixture

    design = write_fixture(tmp_path / "design.json")
    out = tmp_path / "pil"
    rc = main(["pil", str(design), "--amplitude", "linear", "--out", str(out)])
    text = capsys.readouterr().out
    assert rc == 0, text
    rep = json.loads((out / "pil_report.json").read_text())
    assert rep["ticks"] == 30_000 and rep["fault_word_max"] == 0
    t = rep["timing"]
    assert t["step_within_budget"] and t["step_cycles"]["count"] >= 30_000
    assert t["simulated_s"] >= 60.0
    assert t["mcycles_per_s"] > 5, t  # a stuck harness would crawl
    assert "Mcycles/s wall" in text
