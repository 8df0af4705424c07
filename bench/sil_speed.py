"""Benchmark: simulated seconds per wall second of the SIL lockstep on the default design.

Usage: ``.venv/bin/python bench/sil_speed.py [DESIGN.json] [--duration S] [--repeat N]``

Without a design it designs the built-in example (``exo design --method A --alpha 0.1``) and
builds its SIL library first (not timed).  Timed: the whole lockstep loop — ADC model, the
firmware's tick through ctypes, PWM/force model, exact plant step, trace recording and the
decoding of every UART frame — for ``--duration`` simulated seconds, best of ``--repeat``
runs (the machine is shared; the best run is the least disturbed).  Target: >= 100x.
"""

from __future__ import annotations

import argparse
import os
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parent.parent))

from hil.build import build_sil
from hil.default_design import design_default
from hil.design_file import load_design
from hil.lockstep import Lockstep, Scenario
from hil.sil_lib import SilFirmware

TARGET = 100.0


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("design", nargs="?", type=Path)
    ap.add_argument("--duration", type=float, default=10.0, help="simulated seconds per run")
    ap.add_argument("--repeat", type=int, default=3)
    args = ap.parse_args(argv)
    with tempfile.TemporaryDirectory(prefix="exo-sil-bench-") as tmp:
        path = args.design or design_default(Path(tmp))
        design = load_design(path)
        build = build_sil(path, Path(tmp))
        fw = SilFirmware(build.library, design.n_x, design.n_u)
        speeds, cpu_speeds = [], []
        for _ in range(args.repeat):
            runner = Lockstep(design, fw, Scenario(duration_s=args.duration))
            t0, c0 = time.perf_counter(), time.process_time()
            runner.run()
            wall, cpu = time.perf_counter() - t0, time.process_time() - c0
            speeds.append(args.duration / wall)
            cpu_speeds.append(args.duration / cpu)
        fw.close()
    best = max(speeds)
    load = os.getloadavg()[0]
    per_tick_us = 1e6 / (best * design.control_rate_hz)
    print(f"design {path} ({design.n_x} states, {design.control_rate_hz} Hz)")
    print(f"runs: {', '.join(f'{s:.0f}x' for s in speeds)} real time "
          f"({args.duration:g} simulated s each)")
    print(f"best: {best:.0f}x real time = {per_tick_us:.1f} us per control tick; "
          f"target >= {TARGET:.0f}x: {'met' if best >= TARGET else 'NOT met'}")
    print(f"CPU time of this process: best {max(cpu_speeds):.0f}x simulated s per CPU s "
          "(what an unshared core would give)")
    print(f"load average while measuring: {load:.2f} on {os.cpu_count()} cores")
    return 0 if best >= TARGET else 1


if __name__ == "__main__":
    sys.exit(main())
