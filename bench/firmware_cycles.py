"""Cycle budget of the real firmware, measured in simavr (PIL), against a derived lower bound.

    .venv/bin/python bench/firmware_cycles.py [DESIGN.json] [--duration 60] [--substeps 4]

Without a design it runs the firmware's fixture design (8 ESAs x 32 states, all driven) twice,
with 16-bit and with 8-bit gains (``[firmware] gain_bits``), and prints the two side by side
with their ratio; with a design, that design in the gain word it was designed for.

Runs the design's AVR build (``make avr PIL=1``) for the whole scenario and prints: cycles
per control step (``exo_app_tick``, entry to return, interrupts inside it included) min /
median / max, the CPU load at the control rate, the tick -> last PWM write latency, the
worst interrupt latency per vector, the stack high-water mark (lowest SP seen, and the
firmware's painted stack read back), the longest step in parts (estimate, gain kernel, the
rest) against the lower bound below, flash and RAM, the hottest functions of the step, and the
simulation's speed in simulated cycles per wall (and CPU) second.

Lower bound of the step
-----------------------
The step (``exo_app_tick``) holds the estimate, u = -K x, the PWM update and the telemetry
enqueue (the frame is marked due; its CRC and COBS framing run in the idle time after the
step, from the state the step left).  Its arithmetic is:

* the alpha-beta estimator (``hal_estimate``), ``n_mass`` sensors of three rounding 16x16
  products each, round(s k / 2^16): the prediction v tsv and the corrections r a, r b;
* the gain product (``hal_gain_rows``), ``n_active x n_x`` multiply-accumulates of a gain
  (16-bit, or an 8-bit mantissa) by a 16-bit state into 32 bits.

On the ATmega2560 a 16x16 product takes four hardware multiplies (MUL, MULSU), 2 cycles
each:

* floor: MACs x 8 cycles with 16-bit gains (4 MUL/MULSU), x 4 with 8-bit ones (2 MUL), plus
  3 n_mass x 8 for the estimator: the multiplies alone (operands already in registers,
  additions free) -- no implementation of this arithmetic can be faster;
* kernel: MACs x 23 cycles + 5 cycles per state and group of 4 (or 2) rows + 3 per state
  once, what the firmware's ``hal_gain_rows`` loop executes: the 8 of the multiplies, 1 MOVW
  + 10 single-cycle ADD/ADC (the non-overlapping kl*xl and kh*xh added as one 32-bit word;
  x and k both offset by 2^15 so that every partial product is unsigned and needs no sign
  correction, the offset's cross term 2^15 sum_j x'_j summed once, in the first group), 4
  for the gain's two bytes from SRAM (LD, 2 cycles each), and per state 4 for x_j (LD) + 1
  for the offset, shared by the group; no loop overhead (unrolled).  About 10 adds is the
  least that folds four 16-bit partial products into a 32-bit sum, so ~22-23 cycles a MAC
  is the practical limit of any exact 16x16->32 fixed-point product on this core.  After
  the loop, each row's shift, clamp and negation take ~29 cycles more when every period has
  the same shift (unrolled), ~40 when the shifts differ but lie in 8..15 (a rotation
  design: the byte shift, EXO_K_SHIFT_8_15), ~66 otherwise;
* kernel, 8-bit gains: per MAC 1 LD of the offset mantissa k' = m + 128, MUL k' x'l and MUL
  k' x'h with their adds into the 32-bit accumulator; the velocity half weighted by 2^e
  (shifting the accumulators once between the halves); constants in
  firmware/timing.KERNEL_CYCLES;
* estimator: per sensor what ``hal_estimate`` executes for a sensor inside the window with
  no clamp: 3 x 20 cycles of products (4 multiplies, 9 adds, the rounding bit's 3), 2 x 12
  cycles of saturating adds on the position limits (add, overflow test, two compares
  against the limit pair in registers), 7 each for the innovation's and the velocity's
  (the velocity's clamp is INT16_MAX: the overflow test and -2^15), 21 of loads and stores
  (count, x, v, and v's high byte into r23 for MULSU), 8 of range check, 6 to subtract the
  zero and the shift by POS_SHIFT (8 cycles for 5), 2 to jump over the out-of-window path:
  135 + the shift; plus ~134 once (the call, saving 18 registers, loading the constants).

The 8000-cycle budget (DESIGN.md) therefore leaves ``8000 / MACs`` cycles per MAC for
everything, the estimator, the PWM update and the bookkeeping included.
"""

from __future__ import annotations

import argparse
import re
import sys
import tempfile
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from firmware.timing import (  # noqa: E402
    ESTIMATOR_CYCLES_ONCE,
    ESTIMATOR_CYCLES_PER_SENSOR,
    ESTIMATOR_PRODUCTS_PER_SENSOR,
    FLOOR_CYCLES_PER_MAC,
    KERNEL16_ROW,
    KERNEL_CYCLES,
    estimator_cycles,
    kernel_cycles,
    shift_cycles,
    step_budget_cycles,
)
from hil.pil.commands import timing_summary  # noqa: E402
from hil.pil.run import PilOptions, PilResult, run_pil  # noqa: E402

STEP_PARTS = {"estimate": ("hal_estimate",), "u = -K x kernel": ("hal_gain_rows",)}
VECTOR_NAMES = {17: "TIMER1_COMPA (tick)", 18: "TIMER1_COMPB", 25: "USART0_RX",
                26: "USART0_UDRE", 27: "USART0_TX", 29: "ADC"}


def _report(design: Path, res: PilResult, sections: dict[str, str]) -> int:
    """Print one run's figures; return its longest step."""
    d, rep = res.design, res.harness
    fmt = res.build.generated.fmt
    bits = fmt.gain_bits
    budget = step_budget_cycles(d.control_rate_hz)
    tm = timing_summary(rep, d.control_rate_hz)
    n_active = max(int(g.sum()) for g in d.gammas)
    macs = n_active * d.n_x
    # the slowest period's kernel, with the 8-bit word's e and that period's q
    kernel = max(kernel_cycles(int(g.sum()), d.n_x, bits, fmt.K_vel_shift, q)
                 for g, q in zip(d.gammas, fmt.K_shift, strict=True))
    est_model = estimator_cycles(d.n_mass, fmt.pos_shift)
    mac_floor = FLOOR_CYCLES_PER_MAC * (1 if bits == 16 else 0.5)
    floor = int(macs * mac_floor
                + ESTIMATOR_PRODUCTS_PER_SENSOR * d.n_mass * FLOOR_CYCLES_PER_MAC)
    period = rep["f_cpu"] / d.control_rate_hz
    s = tm["step_cycles"]
    per_mac, per_group, per_state = KERNEL_CYCLES[bits]
    rows = (f"{KERNEL16_ROW}/row" if bits == 16
            else f"each row's shift and clamp at e = {fmt.K_vel_shift}")
    print(f"design {design} ({d.n_x} states, {d.n_u} ESAs, {n_active} active), "
          f"{d.control_rate_hz} Hz: {period:.0f} cycles per period; {bits}-bit gains "
          f"({fmt.gain_bits_reason})")
    print(f"simulated {tm['simulated_s']:.2f} s in {tm['wall_s']:.2f} s wall: "
          f"{tm['mcycles_per_s']:.1f} Mcycles/s wall, {tm['mcycles_per_cpu_s']:.1f} Mcycles per "
          f"CPU second ({tm['mcycles_per_s'] / 16:.2f}x real time)")
    print(f"control step exo_app_tick over {s['count']} ticks: min {s['min']}  median "
          f"{s['median']}  max {s['max']} cycles  (budget {budget}: "
          f"{'ok' if s['max'] <= budget else 'OVER BUDGET'}, {s['max'] / budget:.3f}x)")
    load = tm["cpu_load_at_rate"]
    print(f"CPU load at {d.control_rate_hz} Hz: mean {100 * load['mean']:.1f} %, median "
          f"{100 * load['median']:.1f} %, worst {100 * load['max']:.1f} % (budget 25 %)")
    print(f"lower bound: {macs} MACs ({n_active} x {d.n_x} gain) + "
          f"{ESTIMATOR_PRODUCTS_PER_SENSOR * d.n_mass} estimator products "
          f"({ESTIMATOR_PRODUCTS_PER_SENSOR} x {d.n_mass} sensors): floor {floor} cycles "
          f"({mac_floor:g} a MAC, {FLOOR_CYCLES_PER_MAC} an estimator product, the multiplies "
          f"alone); the firmware's kernel loop {kernel} cycles ({per_mac}/MAC + "
          f"{per_group}/state/group + {per_state}/state + {rows}) and estimator "
          f"{est_model} cycles "
          f"({ESTIMATOR_CYCLES_PER_SENSOR} + {shift_cycles(fmt.pos_shift)}/sensor + "
          f"{ESTIMATOR_CYCLES_ONCE}): {kernel + est_model} together; the budget allows "
          f"{budget / macs:.1f} cycles per MAC for everything")
    prof = {p["function"]: int(p["cycles"]) for p in rep.get("max_step_profile", [])}
    parts = {name: sum(prof.get(f, 0) for f in fns) for name, fns in STEP_PARTS.items()}
    rest = s["max"] - sum(parts.values())
    print(f"the longest step ({s['max']} cycles) in parts: "
          + ", ".join(f"{name} {c}" for name, c in parts.items())
          + f", the rest (tick bookkeeping, duty conversion, PWM writes, telemetry enqueue) "
          f"{rest}; {s['max'] - budget:+d} against the budget, "
          f"{s['max'] / floor:.1f}x the floor")
    a = tm["actuation_latency_cycles"]
    print(f"tick -> last PWM compare write: min {a['min']}  median {a['median']}  max {a['max']} "
          "cycles")
    print("worst interrupt latency (flag raised with the interrupt enabled -> vector taken, "
          "steady state; add the core's fixed 5-cycle response):")
    for v, lat in sorted(tm["worst_interrupt_latency_cycles"].items(), key=lambda kv: int(kv[0])):
        print(f"  vector {v:>2} {VECTOR_NAMES.get(int(v), ''):<22} {lat} cycles")
    st = tm["stack"]
    static = st["heap_start"] - 0x200
    print(f"stack: {st['max_depth']} bytes (lowest SP seen), {st['painted_depth']} bytes "
          f"(painted stack read back); static RAM {static} bytes; total "
          f"{static + st['painted_depth']} of 4096 allowed")
    sec = {k: int(v) for k, v in sections.items()}
    print(f"flash {sec.get('.text', 0) + sec.get('.data', 0)} bytes (.text + .data), RAM "
          f"{sec.get('.data', 0) + sec.get('.bss', 0)} bytes (.data + .bss) of the PIL build")
    fw = tm["firmware_symbols"]
    if fw:
        print(f"firmware's own counters: {fw}")
    print("hottest functions inside the step (cycles per step, exclusive):")
    for p in tm["step_profile"]:
        print(f"  {p['cycles_per_step']:>9.1f}  {p['function']}")
    print(f"the longest step ({s['max']} cycles) by function:")
    for p in tm["max_step_profile"]:
        print(f"  {p['cycles']:>9}  {p['function']}")
    return int(s["max"])


def _run(design: Path, args: argparse.Namespace, work: Path) -> tuple[PilResult, dict[str, str]]:
    res = run_pil(design, PilOptions(duration_s=args.duration, substeps=args.substeps,
                                     amplitude=args.amplitude), work)
    size = res.build.elf.parent / "size.txt"  # avr-size -A of the PIL build
    return res, dict(re.findall(r"^(\.\w+)\s+(\d+)", size.read_text(), re.M))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("design", nargs="?", type=Path)
    ap.add_argument("--duration", type=float, default=60.0)
    ap.add_argument("--substeps", type=int, default=4)
    ap.add_argument("--amplitude", default="config")
    args = ap.parse_args()
    with tempfile.TemporaryDirectory(prefix="exo-bench-") as tmp:
        if args.design is not None:
            res, sections = _run(args.design, args, Path(tmp) / "work")
            step = _report(args.design, res, sections)
            return 0 if step <= step_budget_cycles(res.design.control_rate_hz) else 1
        from firmware.testing import fixture_design, variant_config, write_fixture

        steps = {}
        for bits in (16, 8):
            design = write_fixture(Path(tmp) / f"design{bits}.json",
                                   fixture_design(*variant_config(gain_bits=bits)))
            res, sections = _run(design, args, Path(tmp) / f"work{bits}")
            steps[bits] = _report(design, res, sections)
            print()
        budget = step_budget_cycles(res.design.control_rate_hz)
        print(f"side by side: longest step {steps[16]} cycles with 16-bit gains, {steps[8]} "
              f"with 8-bit: {steps[8] / steps[16]:.3f}x; budget {budget}: 16-bit "
              f"{steps[16] / budget:.3f}x, 8-bit {steps[8] / budget:.3f}x")
        return 0 if steps[8] <= budget else 1


if __name__ == "__main__":
    sys.exit(main())
