"""The core's integer arithmetic is bit-exact on the real AVR core, not only natively.

The native tests exercise the C fallbacks of hal/sil; the AVR build uses an assembly dot
product and avr-gcc's 16x16->32 helpers.  This test computes expected values in Python with
the firmware's integer semantics (floor shifts, clamps), compiles firmware/tests/
avr_selftest.c with the AVR back end's hal_flash.h and the core's control.c for the
ATmega2560, runs it in simavr, and reads its verdict from USART0."""

from __future__ import annotations

import random
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from firmware.codegen import codegen
from firmware.testing import fixture_design, write_fixture

ROOT = Path(__file__).resolve().parent.parent
FW = ROOT / "firmware"


def rsr(v: int, q: int) -> int:
    return v if q == 0 else (v + (1 << (q - 1))) >> q


def clamp(v: int, lim: int) -> int:
    return lim if v > lim else (-lim if v < -lim else v)


def est_ref(x: int, v: int, y: int, valid: int, tsv: int, a: int, b: int, plim: int,
            vlim: int) -> tuple[int, int]:
    p = clamp(x + rsr(v * tsv, 16), plim)
    if not valid:
        return p, v
    r = clamp(y - p, 32767)
    return clamp(p + rsr(r * a, 16), plim), clamp(v + rsr(r * b, 16), vlim)


def c_array(name: str, ctype: str, rows: list[list[int]] | list[int]) -> str:
    def fmt(r: list[int] | int) -> str:
        return "{" + ", ".join(map(str, r)) + "}" if isinstance(r, list) else str(r)

    dims = f"[{len(rows)}]" + (f"[{len(rows[0])}]" if isinstance(rows[0], list) else "")
    body = ",\n".join(fmt(r) for r in rows)
    return f"static const {ctype} {name}{dims} PROGMEM = {{\n{body}\n}};\n"


# Two periods with different gain shifts (13, 11): the kernel's general shift; one period
# (shift 12): codegen fixes EXO_K_SHIFT_ALL and the kernel unrolls it; a selection of 3 ESAs
# (no period drives all 8: the scattered results, an odd row count padded).
DESIGNS = {
    # shifts 13 and 11: the kernel's byte shift (EXO_K_SHIFT_8_15)
    "general_shift": ([[1] * 8, [0, 0, 0, 1, 0, 0, 0, 1]], 10.0, False),
    # shifts 7 and 5: the fully general shift
    "wide_shift": ([[1] * 8, [0, 0, 0, 1, 0, 0, 0, 1]], 1e-3, False),
    "unrolled_shift": ([[1] * 8], 1.0, True),
    "three_esas": ([[0, 0, 0, 0, 1, 0, 1, 1]], 10.0, None),
}


@pytest.mark.parametrize("variant", sorted(DESIGNS))
def test_arithmetic_is_bit_exact_on_the_avr(tmp_path: Path, variant: str) -> None:
    assert shutil.which("simavr") and shutil.which("avr-gcc"), "installed by scripts/setup.sh"
    gammas, r, unrolled = DESIGNS[variant]
    doc = fixture_design(gammas=gammas, r=r)
    g = codegen(write_fixture(tmp_path / "design.json", doc), tmp_path / "gen")
    header = (g.files[0].parent / "exo_design.h").read_text()
    assert unrolled is None or ("#define EXO_K_SHIFT_ALL" in header) == unrolled
    if variant in ("general_shift", "wide_shift"):
        assert ("#define EXO_K_SHIFT_8_15" in header) == (variant == "general_shift")
    f = g.fmt
    n_p = len(gammas)
    rng = random.Random(7)
    # dot products, with the extremes of int16 (the accumulator may wrap only if the caller's
    # bound is broken; the cases stay within int32 like the firmware's)
    L = 32
    ext = [-32768, -32767, -1, 0, 1, 32767]
    dk, dx, dw = [], [], []
    for i in range(60):
        if i < 6:
            k = [ext[i]] * L
            x = [ext[(i + 3) % 6] if j % 2 else ext[i] for j in range(L)]
            x = x[:2] + [0] * (L - 2)  # keep the sum inside int32
        else:
            k = [rng.randint(-32768, 32767) for _ in range(L)]
            x = [rng.randint(-2000, 2000) for _ in range(L)]
        dk.append(k)
        dx.append(x)
        dw.append(sum(a * b for a, b in zip(k, x, strict=True)))
    assert all(-(2**31) <= w < 2**31 for w in dw)
    tsv, a, b = f.est_tsv, f.est_a, f.est_b
    plim, vlim = f.pos_limit, f.vel_limit
    est = []
    for i in range(300):
        x = rng.randint(-plim, plim)
        v = rng.randint(-vlim, vlim)
        y = rng.randint(-16384, 16383)
        valid = 0 if i % 7 == 0 else 1
        est.append([x, v, y, valid, *est_ref(x, v, y, valid, tsv, a, b, plim, vlim)])
    gx, gu = [], []
    lim = f.state_limit.astype(int)
    for i in range(40):
        p = i % n_p
        span = lim if i % 3 == 0 else lim // 50
        x = [rng.randint(-s, s) for s in span]
        Kq = f.K_int[p].astype(np.int64)
        acc = [int(v) for v in Kq @ np.asarray(x, dtype=np.int64)]
        mask = doc["periods"][p]["gamma"]
        u = [clamp(-rsr(acc[r], f.K_shift[p]), 16384) if mask[r] else 0 for r in range(8)]
        gx.append(x)
        gu.append(u)
    cases = tmp_path / "avr_selftest_cases.h"
    cases.write_text(
        "#include <avr/pgmspace.h>\n#include <stdint.h>\n"
        f"#define N_DOT {len(dk)}\n#define DOT_LEN {L}\n#define N_EST {len(est)}\n"
        f"#define N_GAIN {len(gx)}\n"
        + c_array("dot_k", "int16_t", dk) + "static int16_t dot_x[N_DOT][DOT_LEN] = {\n"
        + ",\n".join("{" + ", ".join(map(str, r)) + "}" for r in dx) + "\n};\n"
        + c_array("dot_want", "int32_t", [int(w) for w in dw])
        + c_array("est_case", "int16_t", est) + c_array("gain_x", "int16_t", gx)
        + c_array("gain_u", "int16_t", gu)
    )
    elf = tmp_path / "selftest.elf"
    cmd = ["avr-gcc", "-mmcu=atmega2560", "-DF_CPU=16000000UL", "-DHAL_BACKEND_AVR", "-O2",
           "-std=gnu99", "-Wall", "-Wextra", "-Werror", "-ffunction-sections", "-Wl,--gc-sections",
           f"-I{FW / 'core'}", f"-I{FW / 'hal'}",
           f"-I{FW / 'hal' / 'avr'}", f"-I{g.files[0].parent}", f"-I{tmp_path}",
           "-idirafter", "/usr/include/simavr",
           "-Wl,--undefined=_mmcu,--section-start=.mmcu=0x910000",
           str(FW / "tests" / "avr_selftest.c"), str(FW / "core" / "control.c"),
           str(FW / "core" / "tables.c"), "-o", str(elf)]
    r = subprocess.run(cmd, capture_output=True, text=True, stdin=subprocess.DEVNULL)
    assert r.returncode == 0, r.stderr
    run = subprocess.run(["simavr", str(elf)], capture_output=True, text=True, errors="replace",
                         timeout=120, stdin=subprocess.DEVNULL)
    out = run.stdout + run.stderr
    # + the gain kernel's chains of 4, 2, 4+4 and 4+2 rows on every run of consecutive dot
    # cases
    nd = len(dk)
    n = nd + (nd - 3) + (nd - 1) + (nd - 7) + (nd - 5) + len(est) + len(gx)
    assert f"selftest ok {n}" in out, out[-2000:]


@pytest.mark.parametrize("v,q", [(-5, 1), (-4, 1), (5, 1), (-(2**31) + 2**20, 20), (12345, 0)])
def test_reference_shift_is_floor(v: int, q: int) -> None:
    # the Python reference must be what gcc's arithmetic shift of int32 does
    want = (v + (1 << (q - 1))) // (1 << q) if q else v
    assert rsr(v, q) == want
