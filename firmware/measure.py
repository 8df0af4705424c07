"""Measure the AVR build in simavr: cycles per control step and the painted stack.

Uses ``firmware/tests/avr_cycles.c`` (libsimavr) on a PIL build.  simavr serves no sensor
values here (ADC channels read 0, outside the window), so the firmware runs its safe-state
path: the estimator predicts instead of correcting and the bridges stay off; the gain
product, the telemetry snapshot and everything else run as in operation.  hil/pil runs the
real scenario against the plant.
"""

from __future__ import annotations

import re
import subprocess
from dataclasses import dataclass
from pathlib import Path

from firmware.build import BuildError

__all__ = ["AvrMeasurement", "measure_avr"]

FW_DIR = Path(__file__).parent


@dataclass(frozen=True)
class AvrMeasurement:
    steps: int
    min_cycles: int
    median_cycles: int
    max_cycles: int
    stack_free: int      # painted bytes never reached between .bss and the stack
    ram_free_total: int  # bytes from the end of .bss to RAMEND
    static_ram: int      # .data + .bss + .noinit

    @property
    def stack_used(self) -> int:
        return self.ram_free_total - self.stack_free


def _symbols(elf: Path) -> dict[str, int]:
    out = subprocess.run(["avr-nm", str(elf)], capture_output=True, text=True, check=True,
                         stdin=subprocess.DEVNULL).stdout
    return {p[2]: int(p[0], 16) for p in (ln.split() for ln in out.splitlines()) if len(p) == 3}


def measure_avr(elf: Path, work: Path, ms: int = 200) -> AvrMeasurement:
    """Run ``elf`` (a PIL build) for ``ms`` simulated milliseconds and measure it."""
    work.mkdir(parents=True, exist_ok=True)
    exe = work / "avr_cycles"
    cc = subprocess.run(["gcc", "-O2", "-Wall", "-Wextra", "-Werror", "-o", str(exe),
                         str(FW_DIR / "tests" / "avr_cycles.c"), "-lsimavr", "-lelf"],
                        capture_output=True, text=True, stdin=subprocess.DEVNULL)
    if cc.returncode != 0:
        raise BuildError(f"cannot build the simavr measuring aid:\n{cc.stderr}")
    sym = _symbols(elf)
    dis = subprocess.run(["avr-objdump", "-d", str(elf)],
                         capture_output=True, text=True, check=True,
                         stdin=subprocess.DEVNULL).stdout
    lines = dis.splitlines()
    ret = None
    in_main = False
    for i, ln in enumerate(lines):
        if ln.endswith(">:"):
            in_main = ln.endswith("<main>:")
        if in_main and "<exo_app_tick>" in ln and "call" in ln:
            ret = int(lines[i + 1].split(":")[0], 16)
            break
    if ret is None:
        raise BuildError(f"{elf}: no call of exo_app_tick in main")
    r = subprocess.run([str(exe), str(elf), str(ms), hex(sym["exo_app_tick"]), hex(ret),
                        hex(sym["hal_avr_stack_free"] - 0x800000)],
                       capture_output=True, text=True, errors="replace", timeout=600,
                       stdin=subprocess.DEVNULL)
    m = re.search(r"steps (\d+) min (\d+) median (\d+) max (\d+) stack_free (\d+)", r.stdout)
    if r.returncode != 0 or not m:
        raise BuildError(f"simavr run of {elf} failed:\n{r.stdout}{r.stderr}")
    end = sym["_end"] - 0x800000
    return AvrMeasurement(int(m.group(1)), int(m.group(2)), int(m.group(3)), int(m.group(4)),
                          int(m.group(5)), 0x21FF + 1 - end, end - 0x200)
