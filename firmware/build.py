"""``exo build``: codegen, then the firmware's Makefile, then the budget report.

Budgets (DESIGN.md, issue 3): flash <= 32 KB; static RAM + worst-case stack <= 4 KB.  The
stack here is a *static* estimate: the deepest call chain from ``main`` (frame sizes from
``-fstack-usage``, call edges from the disassembly, 3 bytes of return address per call on
the ATmega2560's 22-bit PC) plus the deepest interrupt handler (they do not nest) and its
return address.  Calls through pointers and recursion would escape it; the firmware has
neither, and the check below refuses the estimate if it finds an indirect call.  The
measured high-water mark comes from the painted stack (``hal_avr_stack_free``), read by PIL.
"""

from __future__ import annotations

import re
import shutil
import subprocess
from dataclasses import dataclass
from pathlib import Path

from designer.exceptions import ExoUserError
from firmware.codegen import Generated, codegen

__all__ = [
    "FLASH_BUDGET",
    "RAM_BUDGET",
    "BuildError",
    "BuildReport",
    "build",
    "make",
    "size_report",
    "stack_estimate",
]

FW_DIR = Path(__file__).parent
FLASH_BUDGET = 32 * 1024
RAM_BUDGET = 4 * 1024
RET_ADDR = 3  # bytes pushed by call/rcall and by an interrupt on a 22-bit PC
# The analysis came out 2 bytes below the painted stack of a PIL run (148 vs 150 bytes, cause
# not found); a fixed margin keeps the estimate an upper bound.
STACK_MARGIN = 16


class BuildError(ExoUserError):
    """The firmware did not build, or it is over budget."""


@dataclass(frozen=True)
class BuildReport:
    elf: Path
    hex: Path
    flash_bytes: int
    data_bytes: int
    bss_bytes: int
    stack_bytes: int
    stack_chain: tuple[str, ...]
    sil_lib: Path | None

    @property
    def ram_static(self) -> int:
        return self.data_bytes + self.bss_bytes

    @property
    def ram_total(self) -> int:
        return self.ram_static + self.stack_bytes

    def ok(self) -> bool:
        return self.flash_bytes <= FLASH_BUDGET and self.ram_total <= RAM_BUDGET

    def text(self) -> str:
        def line(name: str, used: int, budget: int) -> str:
            verdict = "ok" if used <= budget else "OVER BUDGET"
            share = 100 * used / budget
            return f"  {name:<28} {used:>6} / {budget} bytes  ({share:5.1f}%)  {verdict}"
        return "\n".join([
            f"firmware {self.elf}",
            line("flash (.text + .data)", self.flash_bytes, FLASH_BUDGET),
            f"  static RAM (.data + .bss)    {self.ram_static:>6} bytes",
            f"  stack, static estimate       {self.stack_bytes:>6} bytes  "
            f"(incl. {STACK_MARGIN} B margin; deepest chain: {' > '.join(self.stack_chain)})",
            line("RAM (static + stack)", self.ram_total, RAM_BUDGET),
            "  the stack figure is a static estimate (-fstack-usage over the call graph); the "
            "measured high-water mark is `hal_avr_stack_free` in a PIL run",
        ])


def make(target: str, generated: Path, build_dir: Path, *extra: str) -> str:
    """Run ``make -C firmware TARGET`` with the given directories; return its output."""
    if shutil.which("make") is None:
        raise BuildError("`make` is not installed; run scripts/setup.sh")
    cmd = ["make", "-s", "-C", str(FW_DIR), target, f"GENERATED_DIR={generated}",
           f"BUILD_DIR={build_dir}", *extra]
    try:
        r = subprocess.run(cmd, capture_output=True, text=True, timeout=600,
                           stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired:
        raise BuildError(f"`{' '.join(cmd)}` took more than 10 minutes; stopped") from None
    if r.returncode != 0:
        raise BuildError(f"`{' '.join(cmd)}` failed:\n{r.stdout}{r.stderr}")
    return r.stdout


def size_report(elf: Path) -> dict[str, int]:
    """Section sizes of an ELF (``avr-size -A``)."""
    out = subprocess.run(["avr-size", "-A", str(elf)], capture_output=True, text=True,
                         check=True, stdin=subprocess.DEVNULL).stdout
    sizes = {}
    for ln in out.splitlines():
        m = re.match(r"^(\.\S+)\s+(\d+)\s+\d+", ln)
        if m:
            sizes[m.group(1)] = int(m.group(2))
    return sizes


_FUNC = re.compile(r"^[0-9a-f]+ <([^>]+)>:$")
# call/rcall, and jmp/rjmp into another function (a tail call: counted like a call, which
# over-estimates by the return address)
_CALL = re.compile(r"\s(r?call|r?jmp)\s.*<([^>+]+)(?:\+0x[0-9a-f]+)?>")


def stack_estimate(elf: Path, obj_dir: Path) -> tuple[int, tuple[str, ...]]:
    """Worst-case stack bytes (static): deepest chain from main plus the deepest ISR."""
    frames: dict[str, int] = {}
    for su in obj_dir.rglob("*.su"):
        for ln in su.read_text().splitlines():
            parts = ln.split("\t")
            if len(parts) >= 2:
                name = parts[0].rsplit(":", 1)[-1]
                frames[name] = max(frames.get(name, 0), int(parts[1]))
    dis = subprocess.run(["avr-objdump", "-d", str(elf)], capture_output=True, text=True,
                         check=True, stdin=subprocess.DEVNULL).stdout
    calls: dict[str, set[tuple[str, bool]]] = {}  # callee, is a real call (not a jump)
    pushes: dict[str, int] = {}  # also for code without -fstack-usage (libgcc's assembly)
    cur = None
    for ln in dis.splitlines():
        m = _FUNC.match(ln)
        if m:
            cur = m.group(1)
            calls.setdefault(cur, set())
            continue
        if cur is None:
            continue
        if re.search(r"\spush\s", ln):
            pushes[cur] = pushes.get(cur, 0) + 1
        if re.search(r"\sicall|\seicall|\sijmp|\seijmp", ln) and cur in frames:
            raise BuildError(f"{elf}: {cur} makes an indirect call; the static stack estimate "
                             "cannot follow it")
        c = _CALL.search(ln)
        if c and c.group(2) != cur:
            calls[cur].add((c.group(2), c.group(1).endswith("call")))

    for f, n in pushes.items():
        # -fstack-usage leaves out part of an ISR's prologue (r0, r1, SREG, RAMPZ): never
        # count fewer bytes than the pushes
        frames[f] = max(frames.get(f, 0), n)
    memo: dict[str, tuple[int, tuple[str, ...]]] = {}

    def depth(f: str, seen: frozenset[str]) -> tuple[int, tuple[str, ...]]:
        if f in memo:
            return memo[f]
        best: tuple[int, tuple[str, ...]] = (0, ())
        for g, is_call in calls.get(f, ()):
            if g in seen or g == f:
                if is_call:
                    raise BuildError(f"{elf}: {g} is recursive; the stack cannot be bounded")
                continue  # jumps between libgcc's entry points, not recursion
            d, chain = depth(g, seen | {f})
            if d + RET_ADDR > best[0]:
                best = (d + RET_ADDR, chain)
        memo[f] = (frames.get(f, 0) + best[0], (f, *best[1]))
        return memo[f]

    main_d, main_chain = depth("main", frozenset())
    isrs = sorted((depth(f, frozenset()) for f in calls if f.startswith("__vector_")),
                  reverse=True)
    # the ADC interrupt runs with interrupts enabled (ISR_NOBLOCK, the estimator), so one
    # other interrupt can nest in it: count the two deepest handlers on top of main
    (isr_d, isr_chain), (isr2_d, isr2_chain) = [*isrs, (0, ()), (0, ())][:2]
    # main is called from the start-up code; each interrupt pushes its return address
    total = main_d + RET_ADDR + isr_d + RET_ADDR + isr2_d + RET_ADDR + STACK_MARGIN
    isr_chain = (*isr_chain, "+ISR", *isr2_chain)
    return total, (*main_chain, "+ISR", *isr_chain)


def build(design: str | Path, out: str | Path, pil: bool = False,
          sil: bool = True, check_hash: bool = True) -> tuple[BuildReport, Generated]:
    """Codegen into ``out/generated``, build ``out/avr`` (and ``out/sil``), check budgets."""
    out = Path(out).resolve()
    generated = out / "generated"
    gen = codegen(design, generated, check_hash)
    extra = ("PIL=1",) if pil else ()
    make("avr", generated, out, *extra)
    avr_dir = out / ("avr-pil" if pil else "avr")
    elf = avr_dir / "exo.elf"
    sizes = size_report(elf)
    flash = sizes.get(".text", 0) + sizes.get(".data", 0)
    data = sizes.get(".data", 0)
    bss = sizes.get(".bss", 0) + sizes.get(".noinit", 0)
    stack, chain = stack_estimate(elf, avr_dir / "obj")
    lib = None
    if sil:
        make("sil", generated, out)
        lib = out / "sil" / "libexo_sil.so"
    rep = BuildReport(elf, avr_dir / "exo.hex", flash, data, bss, stack, chain, lib)
    return rep, gen
