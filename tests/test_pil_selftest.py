"""The PIL harness against its self-test firmware (hil/pil/selftest/pil_selftest.c).

The firmware is a loopback on the real peripherals: ESA i's duty is ADC channel i scaled to
the PWM TOP, its direction pin is ADC channel 8 + i >= 512.  A plant that serves known codes
therefore checks, exactly, that all 16 channels reach the firmware (simavr 1.6 itself only
keeps 0-7), that the harness decodes the timers' duty and the pins as the hardware drives
them, and that UART bytes travel through the lockstep pipe.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest

from firmware.pins import validate_pin_map
from hil.pil.harness import F_CPU, build_harness, build_selftest, run_with_plant
from hil.pil.plant_link import Reply, Snapshot, TimerRegs, check_layout, drive_from_snapshot

STAGE_CYCLES = F_CPU // 20  # the served codes change every 50 ms
PWM_TOP = 799
PINS = validate_pin_map([5, 2, 3, 6, 7, 8, 46, 45], list(range(22, 30)), 30, list(range(16)),
                        8, 16)


def codes_for(stage: int) -> np.ndarray:
    ch = np.arange(16)
    return (stage * 97 + ch * 61 + 13) % 1024


class Loopback:
    def __init__(self) -> None:
        self.checked = 0
        self.mismatches: list[str] = []
        self.uart = b""

    def respond(self, snap: Snapshot) -> Reply:
        self.uart += snap.uart
        stage, phase = divmod(snap.cycle, STAGE_CYCLES)
        # Half a stage after a change the firmware has converted, stepped and written twice.
        if stage > 0 and phase >= STAGE_CYCLES // 2:
            c = codes_for(stage)
            ocr = c[:8] * 25 // 32
            want = np.where(ocr >= PWM_TOP, 1.0, (ocr + 1) / (PWM_TOP + 1))
            d = drive_from_snapshot(snap, PINS)
            if not np.array_equal(d.duty, want):
                self.mismatches.append(f"{snap.cycle}: duty {d.duty} != {want}")
            if not np.array_equal(d.direction, (c[8:] >= 512).astype(np.uint8)):
                self.mismatches.append(f"{snap.cycle}: direction {d.direction}")
            if d.enable != 1 or d.undriven:
                self.mismatches.append(f"{snap.cycle}: enable {d.enable} undriven {d.undriven}")
            self.checked += 1
        return Reply(adc=codes_for(stage))


@pytest.fixture(scope="module")
def selftest_run(tmp_path_factory: pytest.TempPathFactory) -> tuple[dict, Loopback]:
    exe = build_harness()
    elf = build_selftest()
    plant = Loopback()
    args = ["--elf", str(elf), "--seconds", "0.5", "--uart-pipe", "--step-symbol",
            "control_step", "--paint-byte", "0xC5"]
    rep = run_with_plant(exe, args, plant, tmp_path_factory.mktemp("pil"), timeout_s=60)
    return rep, plant


def test_all_16_adc_channels_and_the_pwm_outputs_loop_back_exactly(selftest_run) -> None:
    rep, plant = selftest_run
    assert rep["exit"] == "cycles"
    assert plant.checked > 400  # 9 stages x ~50 snapshots each at 0.5 ms
    assert not plant.mismatches, plant.mismatches[:5]
    assert rep["adc"]["channels_8_15"] * 2 == pytest.approx(rep["adc"]["conversions"], abs=16)


def test_uart_bytes_travel_through_the_lockstep_pipe(selftest_run) -> None:
    rep, plant = selftest_run
    lines = plant.uart.decode().splitlines()
    assert rep["uart"]["to_host"] == len(plant.uart)
    assert len(lines) >= 240  # one line per 2 ms tick
    ticks = [int(line[1:5], 16) for line in lines if line.startswith("T")]
    assert ticks == list(range(ticks[0], ticks[0] + len(ticks)))  # none lost, none reordered
    # The line carries ADC channel 15 as the firmware read it: one of the served codes.
    served = {int(codes_for(s)[15]) for s in range(12)}
    assert {int(line[6:10], 16) for line in lines[5:]} <= served


def test_timing_stack_and_interrupt_measurements_are_consistent(selftest_run) -> None:
    rep, _ = selftest_run
    step = rep["step"]
    # 0.5 s at 500 Hz, less the start-up (painting 7.7 KB of stack takes ~3 ms).
    assert 240 <= step["count"] <= 250
    assert 0 < step["min"] <= step["median"] <= step["max"] < F_CPU // 500
    # 8 x 32 multiply-accumulates at >= 4 cycles each (2-cycle MULs, ADD/ADC) cannot be faster.
    assert step["min"] >= 8 * 32 * 4
    irq = rep["interrupts"]
    assert irq["17"]["count"] == step["count"]  # TIMER1_COMPA: the control tick
    assert irq["29"]["count"] >= 15 * step["count"]  # ADC: 16 conversions per tick
    # A vector is taken at the earliest 4 cycles (the instruction in flight) after its flag.
    assert all(v["worst_latency"] >= 0 for v in irq.values())
    stack = rep["stack"]
    assert 0 < stack["max_depth"] <= stack["painted_depth"] <= stack["max_depth"] + 8
    assert stack["heap_start"] > 0x200


def test_harness_refuses_a_missing_step_symbol(tmp_path: Path) -> None:
    exe = build_harness()
    elf = build_selftest()
    res = subprocess.run([str(exe), "--elf", str(elf), "--step-symbol", "no_such_function",
                          "--seconds", "0.01"], capture_output=True, text=True, timeout=30,
                         stdin=subprocess.DEVNULL)
    assert res.returncode == 2
    assert "no_such_function not found" in res.stderr


def test_message_layout_matches_the_c_harness() -> None:
    check_layout()


def test_timer_duty_decoding_follows_the_datasheet() -> None:
    # Mode 14 (fast, TOP = ICR), non-inverting on A.
    fast = TimerRegs(tccra=0b1000_0010, tccrb=0b0001_1001, ocr=(399, 0, 0), icr=799)
    assert fast.wgm == 14 and fast.top() == 799
    assert fast.duty("A") == pytest.approx(400 / 800)
    assert fast.duty("B") is None  # COM3B = 0: not connected
    # Mode 10 (phase correct, TOP = ICR), inverting on B.
    phase = TimerRegs(tccra=0b0011_0010, tccrb=0b0001_0001, ocr=(0, 200, 0), icr=800)
    assert phase.wgm == 10
    assert phase.duty("B") == pytest.approx(1 - 200 / 800)
    # OCR at TOP in fast PWM: the pin never falls.
    full = TimerRegs(tccra=0b1000_0010, tccrb=0b0001_1001, ocr=(799, 0, 0), icr=799)
    assert full.duty("A") == 1.0


def test_exo_pil_names_a_missing_design_and_exits_2(tmp_path: Path,
                                                     capsys: pytest.CaptureFixture[str]) -> None:
    from designer.cli import main

    assert main(["pil", str(tmp_path / "nope.json"), "--duration", "0.1"]) == 2
    assert "nope.json: no such design file" in capsys.readouterr().err
    assert main(["pil", "--duration", "-1"]) == 2
    assert "--duration must be positive" in capsys.readouterr().err
