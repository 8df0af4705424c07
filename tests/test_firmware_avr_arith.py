"""The core's integer arithmetic is bit-exact on the real AVR core, not only natively.

The native tests exercise the C fallbacks of hal/sil; the AVR build uses assembly kernels
(the dot products, the gain rows, the 16-sensor estimator hal_estimate) and avr-gcc's
16x16->32 helpers.  This test computes expected values in Python with the firmware's integer
semantics (floor shifts, clamps), compiles firmware/tests/avr_selftest.c with the AVR back
end's hal_flash.h and hal_estimate.c and the core's control.c for the ATmega2560, runs it in
simavr, and reads its verdict from USART0.  The same estimator cases also run through the
SIL back end's reference (hal/sil/hal_estimate.c), natively."""

from __future__ import annotations

import random
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from firmware.codegen import codegen
from firmware.testing import fixture_design, variant_config, write_fixture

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


def sat(s: int, lim: int) -> int:
    # the exact sum clamped (an int16 sum that overflows lies beyond lim on its operands' side)
    return clamp(s, lim)


def mul_q16(s: int, k: int) -> int:
    return (s * k + 0x8000) >> 16


EST16_CONSTS = ("tsv", "a", "b", "pos_limit", "adc_lo", "adc_hi", "adc_zero")
EST16_SEED = 16


def est16_ref(k: dict[str, int], x: list[int], counts: list[int],
              shift: int) -> tuple[list[int], int, int]:
    """hal_estimate (hal.h) on one tick: the new x_hat, n_bad, first_bad."""
    n = len(counts)
    x = list(x)
    n_bad, first_bad = 0, 0xFFFF
    for i, c in enumerate(counts):
        p = sat(x[i] + mul_q16(x[n + i], k["tsv"]), k["pos_limit"])
        if not k["adc_lo"] <= c <= k["adc_hi"]:
            if n_bad == 0:
                first_bad = i
            n_bad += 1
            x[i] = p
            continue
        y = ((c << shift) - k["adc_zero"]) & 0xFFFF
        y = y - 0x10000 if y >= 0x8000 else y
        r = sat(y - p, 32767)
        x[i] = sat(p + mul_q16(r, k["a"]), k["pos_limit"])
        x[n + i] = sat(x[n + i] + mul_q16(r, k["b"]), 32767)  # the velocity clamp (hal.h)
    return x, n_bad, first_bad


def est16_cases(f, adc: dict, n_mass: int,
                rng: random.Random) -> list[tuple[dict[str, int], list[int], list[int]]]:
    """(constants, x_hat, counts) of the design, then edge and random constants: every
    clamp, both int16 overflows of each sum, r = -2^15, out-of-window counts (first, last,
    several), counts whose shift wraps modulo 2^16, the extremes of the mantissas."""
    s = f.pos_shift
    design = {"tsv": f.est_tsv, "a": f.est_a, "b": f.est_b, "pos_limit": f.pos_limit,
              "adc_lo": int(adc["valid_min_count"]),
              "adc_hi": int(adc["valid_max_count"]), "adc_zero": f.adc_zero}
    cases = []

    def rand_x(k: dict[str, int], wide: bool) -> list[int]:
        pl = 32767 if wide else k["pos_limit"]
        return ([rng.randint(-pl, pl) for _ in range(n_mass)]
                + [rng.randint(-32767, 32767) for _ in range(n_mass)])

    for i in range(12):  # the design's constants, counts in and around the window
        x = rand_x(design, i % 4 == 3)
        counts = [rng.randint(0, 1023) if i % 3 == 0
                  else rng.randint(design["adc_lo"], design["adc_hi"]) for _ in range(n_mass)]
        cases.append((design, x, counts))
    full = {**design, "pos_limit": 32767, "adc_lo": 0, "adc_hi": 0xFFFF}
    # extremes: every state at +-limit with the largest mantissas, the sums overflow int16
    big = {**full, "tsv": 0xFFFF, "a": 0xFFFF, "b": 0xFFFF}
    for sign in (1, -1):
        x = [sign * 32767] * n_mass + [sign * 32767] * n_mass
        cases.append((big, x, [rng.randint(0, 0xFFFF) for _ in range(n_mass)]))
        cases.append((big, [-v for v in x[:n_mass]] + x[n_mass:],
                      [rng.randint(0, 1023) for _ in range(n_mass)]))
    # r = y - p exactly -2^15 (clamped to -32767), and y - p overflowing both ways: p = x
    # (tsv = 0), y chosen through the zero
    edge = {**full, "tsv": 0, "a": 40000, "b": 50000, "adc_zero": 0}
    x = [1000] * n_mass + [0] * n_mass
    cnt = rng.randint(0, 1023)
    y_of = (cnt << s) & 0xFFFF
    zero_r_min = (y_of - (1000 - 32768)) & 0xFFFF  # y = 1000 - 32768
    cases.append(({**edge, "adc_zero": zero_r_min - 0x10000 if zero_r_min >= 0x8000
                   else zero_r_min}, x, [cnt] * n_mass))
    for p0, y0 in ((-10000, 30000), (10000, -30000), (-32767, 32767)):
        z = (y_of - y0) & 0xFFFF
        cases.append(({**edge, "adc_zero": z - 0x10000 if z >= 0x8000 else z},
                      [p0] * n_mass + [0] * n_mass, [cnt] * n_mass))
    # v + round(r b) exactly -2^15 (b = 0): clamped to -32767
    cases.append(({**full, "b": 0},
                  [rng.randint(-2000, 2000) for _ in range(n_mass)] + [-32768] * n_mass,
                  [rng.randint(0, 1023) for _ in range(n_mass)]))
    # narrow position limits: the clamps bite on the predict and the correction
    for _ in range(6):
        k = {"tsv": rng.randint(0, 0xFFFF), "a": rng.randint(0, 0xFFFF),
             "b": rng.randint(0, 0xFFFF), "pos_limit": rng.randint(1, 3000),
             "adc_lo": rng.randint(0, 500),
             "adc_hi": rng.randint(500, 1023), "adc_zero": rng.randint(-32768, 32767)}
        cases.append((k, rand_x(k, True), [rng.randint(0, 1023) for _ in range(n_mass)]))
    # random everything; one out-of-window sensor first, last, and none
    for i in range(24):
        lo = rng.randint(0, 1023)
        k = {"tsv": rng.choice([0, 1, 0xFFFF, rng.randint(0, 0xFFFF)]),
             "a": rng.randint(0, 0xFFFF), "b": rng.randint(0, 0xFFFF),
             "pos_limit": rng.choice([32767, rng.randint(1, 32767)]),
             "adc_lo": lo, "adc_hi": rng.randint(lo, 0xFFFF if i % 5 == 0 else 1023),
             "adc_zero": rng.randint(-32768, 32767)}
        counts = [rng.randint(k["adc_lo"], k["adc_hi"]) for _ in range(n_mass)]
        if i % 3 == 0 and k["adc_lo"] > 0:
            counts[0 if i % 2 else n_mass - 1] = k["adc_lo"] - 1
        elif i % 3 == 1 and k["adc_hi"] < 0xFFFF:
            counts[rng.randrange(n_mass)] = k["adc_hi"] + 1
        cases.append((k, rand_x(k, i % 2 == 0), counts))
    return cases


def est16_tables(cases, n_mass: int, shift: int) -> str:
    """The cases as the self-test's C arrays (firmware/tests/avr_selftest.c)."""
    want = [est16_ref(k, x, c, shift) for k, x, c in cases]
    return (f"#define N_EST16 {len(cases)}\n"
            + c_array("est16_k", "uint16_t",
                      [[k[n] & 0xFFFF for n in EST16_CONSTS] for k, _, _ in cases])
            + c_array("est16_x", "int16_t", [x for _, x, _ in cases])
            + c_array("est16_c", "uint16_t", [c for _, _, c in cases])
            + c_array("est16_want", "int16_t", [w[0] for w in want])
            + c_array("est16_bad", "uint16_t", [[w[1], w[2]] for w in want]))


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
    # a narrow ADC window high in the range: POS_SHIFT 9, the estimator's shift as a byte
    # move (hal_estimate), and zero * 2^POS_SHIFT = 491 520, stored modulo 2^16
    "narrow_window": ([[1] * 8], 1.0, None),
}
NARROW_ADC = {"zero_count": 960.0, "metres_per_count": 4e-5, "valid_min_count": 930,
              "valid_max_count": 990}


@pytest.mark.parametrize("variant", sorted(DESIGNS))
def test_arithmetic_is_bit_exact_on_the_avr(tmp_path: Path, variant: str) -> None:
    assert shutil.which("simavr") and shutil.which("avr-gcc"), "installed by scripts/setup.sh"
    gammas, r, unrolled = DESIGNS[variant]
    cfg_text = variant_config(adc=NARROW_ADC) if variant == "narrow_window" else (None, "")
    doc = fixture_design(*cfg_text, gammas=gammas, r=r)
    g = codegen(write_fixture(tmp_path / "design.json", doc), tmp_path / "gen")
    header = (g.files[0].parent / "exo_design.h").read_text()
    assert (g.fmt.pos_shift >= 8) == (variant == "narrow_window"), g.fmt.pos_shift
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
    n_mass = int(doc["model"]["n_mass"])
    est16 = est16_cases(f, doc["firmware"]["adc"], n_mass, random.Random(EST16_SEED))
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
        + est16_tables(est16, n_mass, f.pos_shift)
    )
    elf = tmp_path / "selftest.elf"
    cmd = ["avr-gcc", "-mmcu=atmega2560", "-DF_CPU=16000000UL", "-DHAL_BACKEND_AVR", "-O2",
           "-std=gnu99", "-Wall", "-Wextra", "-Werror", "-ffunction-sections", "-Wl,--gc-sections",
           f"-I{FW / 'core'}", f"-I{FW / 'hal'}",
           f"-I{FW / 'hal' / 'avr'}", f"-I{g.files[0].parent}", f"-I{tmp_path}",
           "-idirafter", "/usr/include/simavr",
           "-Wl,--undefined=_mmcu,--section-start=.mmcu=0x910000",
           str(FW / "tests" / "avr_selftest.c"), str(FW / "core" / "control.c"),
           str(FW / "core" / "tables.c"), str(FW / "hal" / "avr" / "hal_estimate.c"),
           "-o", str(elf)]
    r = subprocess.run(cmd, capture_output=True, text=True, stdin=subprocess.DEVNULL)
    assert r.returncode == 0, r.stderr
    run = subprocess.run(["simavr", str(elf)], capture_output=True, text=True, errors="replace",
                         timeout=120, stdin=subprocess.DEVNULL)
    out = run.stdout + run.stderr
    # + the gain kernel's chains of 4, 2, 4+4 and 4+2 rows on every run of consecutive dot
    # cases
    nd = len(dk)
    n = nd + (nd - 3) + (nd - 1) + (nd - 7) + (nd - 5) + len(est) + len(gx) + len(est16)
    assert f"selftest ok {n}" in out, out[-2000:]


@pytest.mark.parametrize("v,q", [(-5, 1), (-4, 1), (5, 1), (-(2**31) + 2**20, 20), (12345, 0)])
def test_reference_shift_is_floor(v: int, q: int) -> None:
    # the Python reference must be what gcc's arithmetic shift of int32 does
    want = (v + (1 << (q - 1))) // (1 << q) if q else v
    assert rsr(v, q) == want


def test_the_sil_reference_estimator_computes_the_same_cases(tmp_path: Path) -> None:
    """hal/sil/hal_estimate.c, the reference the SIL build runs, on the cases the AVR
    assembly is held to (natively, through ctypes)."""
    import ctypes

    gammas, r, _ = DESIGNS["unrolled_shift"]
    doc = fixture_design(gammas=gammas, r=r)
    g = codegen(write_fixture(tmp_path / "design.json", doc), tmp_path / "gen")
    lib = tmp_path / "libest.so"
    r = subprocess.run(
        ["gcc", "-DHAL_BACKEND_SIL", "-std=c99", "-Wall", "-Wextra", "-Werror", "-O2",
         "-shared", "-fPIC", f"-I{FW / 'core'}", f"-I{FW / 'hal'}", f"-I{FW / 'hal' / 'sil'}",
         f"-I{g.files[0].parent}", str(FW / "hal" / "sil" / "hal_estimate.c"), "-o", str(lib)],
        capture_output=True, text=True, stdin=subprocess.DEVNULL)
    assert r.returncode == 0, r.stderr

    class Est(ctypes.Structure):  # hal_est_t (hal.h)
        _fields_ = [(n, t) for n, t in (
            ("tsv", ctypes.c_uint16), ("a", ctypes.c_uint16), ("b", ctypes.c_uint16),
            ("pos_limit", ctypes.c_int16),
            ("neg_pos_limit", ctypes.c_int16),
            ("adc_lo", ctypes.c_uint16), ("adc_hi", ctypes.c_uint16),
            ("adc_zero", ctypes.c_int16), ("n_bad", ctypes.c_uint8),
            ("first_bad", ctypes.c_uint16))]

    est = ctypes.CDLL(str(lib)).hal_estimate
    n_mass = int(doc["model"]["n_mass"])
    # the cases of the AVR run of the same design (variant "unrolled_shift")
    cases = est16_cases(g.fmt, doc["firmware"]["adc"], n_mass, random.Random(EST16_SEED))
    for i, (k, x, counts) in enumerate(cases):
        e = Est(**{n: ctypes.c_int16(v).value if n in ("pos_limit", "adc_zero")
                   else v for n, v in k.items()},
                neg_pos_limit=-k["pos_limit"], n_bad=7,
                first_bad=3)
        xa = (ctypes.c_int16 * (2 * n_mass))(*x)
        ca = (ctypes.c_uint16 * n_mass)(*counts)
        est(ctypes.byref(e), xa, ca)
        want, n_bad, first_bad = est16_ref(k, x, counts, g.fmt.pos_shift)
        assert (list(xa), e.n_bad, e.first_bad) == (want, n_bad, first_bad), (i, k)
