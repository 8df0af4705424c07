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
import re
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from firmware.codegen import codegen
from firmware.quantise import FORCE_LIMIT, gain_output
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


def gain8_sum(m: list[int], x: list[int], n_mass: int, e: int) -> int:
    """sum_pos m x + 2^e sum_vel m x, exactly: the 8-bit gain format's row sum."""
    return (sum(a * b for a, b in zip(m[:n_mass], x[:n_mass], strict=True))
            + (sum(a * b for a, b in zip(m[n_mass:], x[n_mass:], strict=True)) << e))


def rsr_half(q: int) -> int:
    return 1 << (q - 1) if q else 0


def gain8_in_bound(a: int, q: int) -> bool:
    """a 2^max(0, 8 - q) fits int32: where the 8-bit kernel's byte shift is exact (the
    quantiser keeps every row's a inside for states inside the clamps)."""
    return -(2**31) <= a << max(0, 8 - q) < 2**31


def with_vel_shift(header: str, e: int, e_new: int) -> str:
    """The generated header with its EXO_K_VEL_SHIFT e replaced by e_new."""
    text, n = re.subn(rf"^#define EXO_K_VEL_SHIFT {e}\b", f"#define EXO_K_VEL_SHIFT {e_new}",
                      header, flags=re.M)
    assert n == 1, "the header states e once"
    return text


G8_CHAINS = ((4, 0), (2, 0), (4, 4), (4, 2))  # avr_selftest.c's chains
G8_VALUES = (FORCE_LIMIT, FORCE_LIMIT + 1, FORCE_LIMIT - 1, -FORCE_LIMIT, -FORCE_LIMIT - 1,
             -FORCE_LIMIT + 1, 0, -1, 1)


G8Cases = tuple[list[list[int]], list[list[int]],
                list[tuple[int, int, int, int, list[int], list[int]]]]


def gain8_cases(pos_limit: int, n_mass: int, e: int, rng: random.Random) -> G8Cases:
    """The m rows, the states and the cases (chain, q, the state's index, the first row's,
    constant terms, expected forces) of the 8-bit kernel: every chain for every q in 0..15,
    on extreme and random gains (+-127, -128, alternating) and states (at the clamps,
    alternating, random); each row's a = its constant term + its sum placed at the clamp's
    edges, at the ends of the bound (the kernel's sums of offset terms wrap modulo 2^32 on
    the way), at random inside it, or the row's own sum rounded where that is inside."""
    n_x = 2 * n_mass
    m_pool = [[127] * n_x, [-127] * n_x, [-128] * n_x, [0] * n_x,
              [127 if j % 2 else -127 for j in range(n_x)],
              [-128 if j < n_mass else 127 for j in range(n_x)]]
    m_pool += [[rng.randint(-128, 127) for _ in range(n_x)] for _ in range(10)]
    m_pool += [[rng.randint(-12, 12) for _ in range(n_x)] for _ in range(4)]
    vel = (-32768, 32767)
    x_pool = [[pos_limit] * n_mass + [vel[1]] * n_mass,
              [-pos_limit] * n_mass + [vel[0]] * n_mass,
              [pos_limit if j % 2 else -pos_limit for j in range(n_mass)]
              + [vel[j % 2] for j in range(n_mass)],
              [0] * n_x]
    x_pool += [[rng.randint(-pos_limit, pos_limit) for _ in range(n_mass)]
               + [rng.randint(*vel) for _ in range(n_mass)] for _ in range(4)]
    x_pool += [[rng.randint(-300, 300) for _ in range(n_x)] for _ in range(2)]
    cases = []
    kind = 0
    for rep in range(3):
        for ch, (g0, g1) in enumerate(G8_CHAINS):
            for q in range(16):
                top = 2 ** (31 - max(0, 8 - q))  # |a| < top: inside the bound
                xi = (rep * 64 + ch * 16 + q) % len(x_pool)
                x = x_pool[xi]
                mi = rng.randrange(len(m_pool) - (g0 + g1) + 1)
                rows = m_pool[mi:mi + g0 + g1]
                consts, want = [], []
                for m in rows:
                    s = gain8_sum(m, x, n_mass, e)
                    kind += 1
                    if kind % 5 == 0:
                        a = rng.choice(G8_VALUES) * 2**q + rng.randrange(2**q)
                    elif kind % 5 == 1:
                        a = rng.choice([top - 1, -top, top - 2**q, -top + 2**q - 1])
                    elif kind % 5 == 2 and gain8_in_bound(s + rsr_half(q), q):
                        a = s + rsr_half(q)
                    else:
                        a = rng.randrange(-top, top)
                    assert gain8_in_bound(a, q)
                    consts.append((a - s) % 2**32)
                    want.append(-clamp(a >> q, FORCE_LIMIT))
                cases.append((ch, q, xi, mi, consts, want))
    return m_pool, x_pool, cases


def gain8_tables(c: G8Cases) -> str:
    """The 8-bit kernel's cases as the self-test's C arrays (a case names its chain, q, its
    state and its first row)."""
    m_pool, x_pool, cases = c
    return (f"#define N_G8 {len(cases)}\n"
            + c_array("g8_case", "uint8_t", [[ch, q, xi, mi] for ch, q, xi, mi, _, _ in cases])
            + c_array("g8_x", "int16_t", x_pool) + c_array("g8_m", "int8_t", m_pool)
            + c_array("g8_extra", "uint32_t", [k + [0] * (8 - len(k)) for *_, k, _ in cases])
            + c_array("g8_want", "int16_t", [w + [0] * (8 - len(w)) for *_, w in cases]))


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
    # 8-bit gains ([firmware] gain_bits = 8): two periods of q 8 and 7 (no byte shift, the
    # left shift), e 3; an odd selection (padded, its results scattered), q 5
    "gain8_rotation": ([[1] * 8, [0, 0, 0, 1, 0, 0, 0, 1]], 10.0, None),
    "gain8_three_esas": ([[0, 0, 0, 0, 1, 0, 1, 1]], 1.0, None),
}
GAIN8 = {"gain8_rotation", "gain8_three_esas"}
NARROW_ADC = {"zero_count": 960.0, "metres_per_count": 4e-5, "valid_min_count": 930,
              "valid_max_count": 990}


@pytest.mark.parametrize("variant", sorted(DESIGNS))
def test_arithmetic_is_bit_exact_on_the_avr(tmp_path: Path, variant: str) -> None:
    run_selftest(tmp_path, variant)


@pytest.mark.parametrize("vel_shift", range(8))
def test_gain8_kernel_is_bit_exact_for_every_velocity_shift(tmp_path: Path,
                                                           vel_shift: int) -> None:
    """EXO_K_VEL_SHIFT is one per design (the kernel unrolls it): the rotation design's
    header with each e of 0..7 in its place, the tables unchanged (the end-to-end cases
    that the quantiser's bound does not cover for that e are left out)."""
    run_selftest(tmp_path, "gain8_rotation", vel_shift)


def run_selftest(tmp_path: Path, variant: str, vel_shift: int | None = None) -> None:
    """Build avr_selftest.c for the variant's design, run it in simavr, check its verdict;
    vel_shift replaces the header's EXO_K_VEL_SHIFT (8-bit gains)."""
    assert shutil.which("simavr") and shutil.which("avr-gcc"), "installed by scripts/setup.sh"
    gammas, r, unrolled = DESIGNS[variant]
    gain8 = variant in GAIN8
    # the gain word pinned: "auto" (the default) follows the cycle model
    cfg_text = variant_config(gain_bits=8 if gain8 else 16,
                              **({"adc": NARROW_ADC} if variant == "narrow_window" else {}))
    doc = fixture_design(*cfg_text, gammas=gammas, r=r)
    g = codegen(write_fixture(tmp_path / "design.json", doc), tmp_path / "gen")
    header_path = g.files[0].parent / "exo_design.h"
    header = header_path.read_text()
    assert ("#define EXO_GAIN_BITS 8" in header) == gain8
    e = g.fmt.K_vel_shift
    if vel_shift is not None:
        header_path.write_text(with_vel_shift(header, e, vel_shift))
        e = vel_shift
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
    n_mass = int(doc["model"]["n_mass"])
    for i in range(40):
        p = i % n_p
        span = lim if i % 3 == 0 else lim // 50
        x = [rng.randint(-s, s) for s in span]
        Kq = f.K_int[p].astype(np.int64)
        mask = doc["periods"][p]["gamma"]
        if gain8:
            q = f.K_shift[p]
            rows = [[int(v) for v in Kq[r]] for r in range(8)]
            if not all(gain8_in_bound(gain8_sum(m, x, n_mass, e) + rsr_half(q), q)
                       for m in rows):
                assert vel_shift is not None, "the quantiser's bound holds inside the clamps"
                continue
            u = [-clamp(gain8_sum(m, x, n_mass, e) + rsr_half(q) >> q, FORCE_LIMIT)
                 if mask[r] else 0 for r, m in enumerate(rows)]
            if vel_shift is None:  # the quantiser's own reference, the same semantics
                assert [v if mask[r] else 0
                        for r, v in enumerate(gain_output(f, p, x))] == u
        else:
            acc = [int(v) for v in Kq @ np.asarray(x, dtype=np.int64)]
            u = [clamp(-rsr(acc[r], f.K_shift[p]), 16384) if mask[r] else 0
                 for r in range(8)]
        gx.append(x)
        gu.append(u)
    assert len(gx) >= 20, "most end-to-end cases are inside the bound"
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
        + (gain8_tables(gain8_cases(f.pos_limit, n_mass, e, random.Random(8)))
           if gain8 else "")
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
    # + the gain kernel's chains of 4, 2, 4+4 and 4+2 rows: the 16-bit one on every run of
    # consecutive dot cases, the 8-bit one on its own cases
    nd = len(dk)
    chains = (len(gain8_cases(f.pos_limit, n_mass, e, random.Random(8))[2]) if gain8
              else (nd - 3) + (nd - 1) + (nd - 7) + (nd - 5))
    n = nd + chains + len(est) + len(gx) + len(est16)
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


def gain8_block(chain: tuple[int, int], q: int, rows: list[list[int]], consts: list[int],
                n_mass: int, e: int) -> tuple[list[int], list[int]]:
    """The 8-bit kernel's input for a chain of groups (hal_gain_rows' layout, as int16
    words) and where each row's result lies in it."""
    data = bytearray((chain[0] & 0xFFFF).to_bytes(2, "little"))
    res: list[int] = []
    row = 0
    for gi, g in enumerate(chain):
        if not g:
            break
        grp = rows[row:row + g]

        def gains(lo: int, grp: list[list[int]] = grp, g: int = g) -> bytes:
            return bytes((grp[h][lo + j] + 128) & 0xFF for j in range(n_mass) for h in range(g))

        data += gains(n_mass)
        for h in range(g):
            w = sum(grp[h][:n_mass]) + (sum(grp[h][n_mass:]) << e)
            data += ((consts[row + h] - w * 32768) % 2**32).to_bytes(4, "little")
        data += gains(0)
        nxt = chain[1] if gi == 0 else 0
        data += (q | nxt << 8).to_bytes(2, "little")
        res += [len(data) // 2 + h for h in range(g)]
        data += bytes(2 * g)
        row += g
    return [int.from_bytes(data[i:i + 2], "little", signed=True)
            for i in range(0, len(data), 2)], res


def test_the_sil_reference_gain8_kernel_computes_the_same_cases(tmp_path: Path) -> None:
    """hal/sil/hal_flash.h's 8-bit kernel, the reference the SIL build runs, on the cases the
    AVR assembly is held to, for every velocity shift e (the header's, replaced), and the
    SIL core's gain product (its 8-bit block builder and the kernel) against the quantiser's
    reference, bit for bit (natively, through ctypes)."""
    import ctypes

    gammas, r, _ = DESIGNS["gain8_rotation"]
    doc = fixture_design(*variant_config(gain_bits=8), gammas=gammas, r=r)
    g = codegen(write_fixture(tmp_path / "design.json", doc), tmp_path / "gen")
    f = g.fmt
    n_mass = int(doc["model"]["n_mass"])
    header_path = g.files[0].parent / "exo_design.h"
    header = header_path.read_text()
    wrap = tmp_path / "wrap.c"
    wrap.write_text(
        '#include <string.h>\n#include "control.h"\n'
        "void gain_rows(int16_t *blk, const int16_t *x);\n"
        "void gain_rows(int16_t *blk, const int16_t *x) { hal_gain_rows(blk, x); }\n"
        "void gain_product(const int16_t *x, uint8_t p, int16_t *u);\n"
        "void gain_product(const int16_t *x, uint8_t p, int16_t *u) {\n"
        "    static exo_control_t c;\n    memcpy(c.x, x, sizeof c.x);\n"
        "    exo_gain_product(&c, &exo_tables, p);\n    memcpy(u, c.u, sizeof c.u);\n}\n")
    n_x = 2 * n_mass
    for e in [f.K_vel_shift] + [v for v in range(8) if v != f.K_vel_shift]:
        header_path.write_text(with_vel_shift(header, f.K_vel_shift, e))
        lib = tmp_path / f"libgain8_{e}.so"
        cc = subprocess.run(
            ["gcc", "-DHAL_BACKEND_SIL", "-std=c99", "-Wall", "-Wextra", "-Werror", "-O2",
             "-shared", "-fPIC", f"-I{FW / 'core'}", f"-I{FW / 'hal'}",
             f"-I{FW / 'hal' / 'sil'}", f"-I{g.files[0].parent}", str(wrap),
             str(FW / "core" / "control.c"), str(FW / "core" / "tables.c"), "-o", str(lib)],
            capture_output=True, text=True, stdin=subprocess.DEVNULL)
        assert cc.returncode == 0, cc.stderr
        so = ctypes.CDLL(str(lib))
        m_pool, x_pool, cases = gain8_cases(f.pos_limit, n_mass, e, random.Random(8))
        for i, (ch, q, xi, mi, consts, want) in enumerate(cases):
            chain = G8_CHAINS[ch]
            words, res = gain8_block(chain, q, m_pool[mi:mi + sum(chain)], consts, n_mass, e)
            blk = (ctypes.c_int16 * len(words))(*words)
            so.gain_rows(blk, (ctypes.c_int16 * n_x)(*x_pool[xi]))
            assert [blk[k] for k in res] == want, (e, i)
        if e != f.K_vel_shift:
            continue
        rng = random.Random(9)
        lim = f.state_limit.astype(int)
        for i in range(200):
            p = i % len(gammas)
            x = [rng.randint(-s, s) if i % 2 else rng.choice([-s, s]) for s in lim]
            u = (ctypes.c_int16 * 8)()
            so.gain_product((ctypes.c_int16 * n_x)(*x), p, u)
            assert list(u) == [v if gammas[p][k] else 0
                               for k, v in enumerate(gain_output(f, p, x))], (p, x)
