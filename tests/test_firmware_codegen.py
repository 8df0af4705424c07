"""exo codegen: quantisation that reproduces K and keeps the sampled loop stable, headers that
compile under gcc and avr-gcc, and refusal of bad designs and bad pin maps."""

from __future__ import annotations

import copy
import json
import math
import re
import subprocess
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import scipy.linalg as sla

from designer.cli import main
from designer.exceptions import ExoUserError
from firmware.codegen import codegen, design_context, render, tables_image
from firmware.design_io import parse_design
from firmware.pins import PWM_CHANNELS, pin_port_bit, validate_pin_map
from firmware.quantise import EST_Q, FORCE_LIMIT, gain_bits_for, gain_output
from firmware.testing import fixture_design, rehash, variant_config, write_fixture

ROOT = Path(__file__).resolve().parent.parent
PINS_ARDUINO = Path("/usr/share/arduino/hardware/arduino/avr/variants/mega/pins_arduino.h")


@pytest.fixture(scope="module")
def doc() -> dict[str, Any]:
    # r = 10: with r = 1 the {4, 8} selection is unstable once sampled with the estimator
    return fixture_design(gammas=[[1] * 8, [0, 0, 0, 1, 0, 0, 0, 1]], r=10.0)


@pytest.fixture(scope="module", params=[16, 8])
def gen(request: pytest.FixtureRequest, tmp_path_factory: pytest.TempPathFactory):
    """The design in each gain word: with "auto" the fixture's 8 ESAs take 8 bits, since
    their 16-bit step exceeds the budget (test_auto_gain_word_follows_the_step_budget)."""
    d = tmp_path_factory.mktemp("cg")
    doc = fixture_design(*variant_config(gain_bits=request.param),
                         gammas=[[1] * 8, [0, 0, 0, 1, 0, 0, 0, 1]], r=10.0)
    g = codegen(write_fixture(d / "design.json", doc), d / "generated")
    assert g.fmt.gain_bits == request.param
    return g


def _sampled_loop(Ad, Bud, K, n_mass, Ts_eff, a, b_over_Ts):
    """z = [x; x_hat; v_hat]: plant ZOH, per-sensor alpha-beta (as the firmware runs it, with
    the constants it stores), u = -K [x_hat; v_hat] from the updated estimate."""
    n_x = Ad.shape[0]
    I, Z = np.eye(n_mass), np.zeros((n_mass, n_mass))
    Cy = np.hstack([I, np.zeros((n_mass, n_x - n_mass))])
    # e_{k} = F e_{k-1} + G y_k with e = [x_hat; v_hat]
    P = np.block([[I, Ts_eff * I], [Z, I]])           # prediction
    L = np.vstack([a * I, b_over_Ts * I])              # correction gain
    H = np.hstack([I, Z])
    F = (np.eye(2 * n_mass) - L @ H) @ P
    G = L
    n_z = n_x + 2 * n_mass
    Phi = np.zeros((n_z, n_z))
    # x_{k+1} = Ad x_k + Bud u_k, u_k = -K (F e_{k-1} + G Cy x_k)
    E = np.hstack([G @ Cy, F])                         # e_k in terms of [x_k; e_{k-1}]
    Phi[:n_x] = np.hstack([Ad, np.zeros((n_x, 2 * n_mass))]) - Bud @ K @ E
    Phi[n_x:] = E
    return Phi


def test_quantised_gains_reproduce_K_and_loop_stays_stable(gen) -> None:
    d, f = gen.design, gen.fmt
    w = f.column_weights
    m_max = 32767 if f.gain_bits == 16 else 127
    assert f.gain_bits == 8 or f.K_vel_shift == 0
    for j in range(d.n_periods):
        K = d.K[j]
        Kq = f.K_from_int(j)
        rel = np.max(np.abs(Kq - K)) / np.max(np.abs(K))
        # the stated error, and the bound the format promises: half an LSB of each column
        assert rel == pytest.approx(f.K_rel_error[j])
        half_lsb = 0.5 * w / 2.0 ** f.K_shift[j] * f.force_lsb / f.state_lsb
        assert np.all(np.abs(Kq - K) <= half_lsb[None, :] * (1 + 1e-12))
        assert rel < (1e-3 if f.gain_bits == 16 else 1e-2), f"period {j}: relative error {rel:.2e}"
        assert np.max(np.abs(f.K_int[j].astype(np.int64))) <= m_max
        # the accumulator cannot overflow at the clamp limits (the 8-bit kernel also shifts
        # it left to a byte boundary when q < 8)
        q = f.K_shift[j]
        acc = np.max(np.abs(f.K_int[j].astype(np.int64)) @ (w * f.state_limit))
        assert acc == f.acc_bound[j]
        lift = 2 ** max(0, 8 - q) if f.gain_bits == 8 else 1
        assert lift * (f.acc_bound[j] + 2 ** (q - 1)) < 2**31
        # one more bit would break one of the bounds: the format is the tightest
        G2 = np.round(K * f.state_lsb / f.force_lsb * 2.0 ** (q + 1) / w)
        lift2 = 2 ** max(0, 7 - q) if f.gain_bits == 8 else 1
        assert (np.max(np.abs(G2)) > m_max or q == (15 if f.gain_bits == 8 else 30)
                or lift2 * (np.max(np.abs(G2) @ (w * f.state_limit)) + 2**q) >= 2**31)
    Ts = d.Ts
    Ts_eff = f.est_tsv / 2.0**EST_Q * f.pos_lsb / f.vel_lsb
    a = f.est_a / 2.0**EST_Q
    b_over_Ts = f.est_b / 2.0**EST_Q * f.vel_lsb / f.pos_lsb
    assert Ts_eff == pytest.approx(Ts, rel=1e-3)
    assert a == pytest.approx(d.est_alpha, abs=2**-16)
    assert b_over_Ts == pytest.approx(d.est_beta / Ts, rel=1e-3)
    for j in range(d.n_periods):
        rho_q = max(abs(np.linalg.eigvals(_sampled_loop(d.Ad, d.Bud, f.K_from_int(j), d.n_mass,
                                                          Ts_eff, a, b_over_Ts))))
        rho = max(abs(np.linalg.eigvals(_sampled_loop(d.Ad, d.Bud, d.K[j], d.n_mass, Ts,
                                                        d.est_alpha, d.est_beta / Ts))))
        print(f"period {j}: spectral radius {rho:.9f} (design), {rho_q:.9f} (quantised)")
        assert rho_q < 1.0
        assert abs(rho_q - rho) < (1e-4 if f.gain_bits == 16 else 1e-3)


def test_gain_output_is_the_firmware_arithmetic(gen) -> None:
    """quantise.gain_output (the reference the AVR and SIL kernels are tested against) is
    -round(K x) in force LSB, up to the table's rounding, and saturates at the force limit."""
    f = gen.fmt
    rng = np.random.default_rng(3)
    lim = f.state_limit.astype(np.int64)
    for j in range(gen.design.n_periods):
        G = f.K_int[j].astype(np.float64) * f.column_weights / 2.0 ** f.K_shift[j]
        for _ in range(50):
            x = rng.integers(-lim // 40, lim // 40 + 1)
            u = np.asarray(gain_output(f, j, x))
            ref = -(G @ x)
            inside = np.abs(ref) < FORCE_LIMIT - 1
            assert np.all(np.abs(u[inside] - ref[inside]) <= 0.5 + 1e-9)
            assert np.all(np.abs(u) <= FORCE_LIMIT)
        big = gain_output(f, j, np.where(G[np.argmax(np.abs(G).sum(1))] > 0, 1, -1) * lim)
        assert FORCE_LIMIT in np.abs(big)


def test_auto_gain_word_follows_the_step_budget(tmp_path: Path) -> None:
    """"auto": 16-bit gains while the cycle model puts the step within 25 % of the period,
    8 when it does not (8 ESAs at 500 Hz), 16 again at a slower rate that leaves the time."""
    cases = [({}, [[1] * 8], 8), ({}, [[1, 1, 0, 0, 0, 0, 0, 0]], 16),
             ({"control_rate_hz": 250}, [[1] * 8], 16)]
    for extra, gammas, bits in cases:
        cfg, text = variant_config(gain_bits="auto", **extra)
        doc = fixture_design(cfg, text, gammas=gammas)
        d = parse_design(doc)
        setting, why = gain_bits_for(d, 7)
        assert setting == bits, why
        g = codegen(write_fixture(tmp_path / "d.json", doc), tmp_path / "gen")
        assert g.fmt.gain_bits == bits
        h = g.files[0].read_text()
        assert f"#define EXO_GAIN_BITS {bits}" in h
        assert ("#define EXO_K_VEL_SHIFT" in h) == (bits == 8)
        assert "Gain word: auto" in h


def test_discrete_matrices_are_the_zoh_of_the_model(gen) -> None:
    d = gen.design
    Bu = np.asarray(fixture_design()["model"]["Bu"])
    M = np.zeros((d.n_x + d.n_u, d.n_x + d.n_u))
    M[: d.n_x, : d.n_x], M[: d.n_x, d.n_x :] = d.A * d.Ts, Bu * d.Ts
    E = sla.expm(M)
    assert np.allclose(E[: d.n_x, : d.n_x], d.Ad) and np.allclose(E[: d.n_x, d.n_x :], d.Bud)


def test_header_contents(gen) -> None:
    h = gen.files[0].read_text()
    assert gen.design.hash_hex in h
    assert "#define EXO_NX 32u" in h and "#define EXO_NU 8u" in h and "#define EXO_NP 2u" in h
    assert f"#define EXO_TABLES_CRC 0x{gen.tables_crc:08X}ul" in h
    assert "#define EXO_PWM_PINS { 5, 2, 3, 6, 7, 8, 46, 45 }" in h
    assert "const exo_tables_t HAL_FLASH exo_tables" in h
    word = r"Q\d+\.\d+" if gen.fmt.gain_bits == 16 else r"int8 / 2\^\d+, velocities x 2\^\d"
    assert re.search(r"Period 0: gains " + word, h)
    # the hash bytes in the table are the design's
    hb = ", ".join(str(b) for b in bytes.fromhex(gen.design.hash_hex))
    assert "{ " + hb + " }" in h
    image = tables_image(gen.context)
    assert len(image) == gen.tables_bytes


@pytest.mark.parametrize("cc", [["gcc"], ["avr-gcc", "-mmcu=atmega2560"]])
@pytest.mark.parametrize("number_format", ["fixed16", "fixed8", "float"])
def test_headers_compile_strict(tmp_path: Path, cc: list[str], number_format: str) -> None:
    cfg, text = variant_config(number_format=number_format[:5],
                               gain_bits=int(number_format[5:] or 16))
    g = codegen(write_fixture(tmp_path / "d.json", fixture_design(cfg, text)), tmp_path / "gen")
    src = tmp_path / "t.c"
    src.write_text(
        "#define EXO_DESIGN_DEFINE_TABLES\n#include \"exo_design.h\"\n#include \"exo_protocol.h\"\n"
        "#include <stddef.h>\n"
        # C99 static assertions: the byte image codegen's CRC covers is the struct, no padding
        "typedef char size_ok[sizeof(exo_tables_t) >= EXO_TABLES_BYTES ? 1 : -1];\n"
        "typedef char no_pad[offsetof(exo_tables_t, design_hash) + 32 == EXO_TABLES_BYTES"
        " ? 1 : -1];\n"
        "int f(void);\nint f(void) { return (int)EXO_NX + (int)EXO_TELEMETRY_LEN; }\n"
    )
    r = subprocess.run([*cc, "-std=c99", "-Wall", "-Wextra", "-Werror", "-pedantic", "-c",
                        f"-I{g.files[0].parent}", str(src), "-o", str(tmp_path / "t.o")],
                       capture_output=True, text=True, stdin=subprocess.DEVNULL)
    assert r.returncode == 0, r.stderr


def test_pin_table_matches_the_arduino_core() -> None:
    assert PINS_ARDUINO.is_file(), "arduino-core-avr is installed by scripts/setup.sh"
    text = PINS_ARDUINO.read_text()
    block = text[text.index("digital_pin_to_port_PGM"):text.index("digital_pin_to_bit_mask_PGM")]
    rows = re.findall(r"P([A-L])\s*,\s*//\s*P[A-L]\s*(\d)\s*\*\*\s*(\d+)\s*\*\*", block)
    assert len(rows) == 70
    for port, bit, pin in rows:
        assert pin_port_bit(int(pin)) == (port, int(bit)), pin
    timers = text[text.index("digital_pin_to_timer_PGM"):]
    for pin, (timer, ch) in PWM_CHANNELS.items():
        m = re.search(rf"TIMER(\d)([ABC])\s*,\s*//\s*P[A-L]\s*\d\s*\*\*\s*{pin}\s*\*\*", timers)
        assert m and (int(m.group(1)), m.group(2)) == (timer, ch), pin


# ------------------------------------------------------------------ refusals
def _write(tmp: Path, doc: dict[str, Any]) -> Path:
    p = tmp / "design.json"
    p.write_text(json.dumps(doc, sort_keys=True, indent=2))
    return p


def _refused(tmp: Path, doc: dict[str, Any], *fragments: str) -> None:
    p = _write(tmp, doc)
    out = tmp / "generated"
    with pytest.raises(ExoUserError) as ei:
        codegen(p, out)
    msg = str(ei.value)
    for frag in fragments:
        assert frag in msg, msg
    assert not (out / "exo_design.h").exists() and not (out / "exo_protocol.h").exists()
    # through the CLI: exit status 2, no partial output
    assert main(["codegen", str(p), "--out", str(out)]) == 2
    assert not (out / "exo_design.h").exists()


def _edit(doc: dict[str, Any], path: list[Any], value: Any, delete: bool = False) -> dict:
    d = copy.deepcopy(doc)
    node = d
    for k in path[:-1]:
        node = node[k]
    if delete:
        del node[path[-1]]
    else:
        node[path[-1]] = value
    return rehash(d)


def test_refuses_missing_keys(tmp_path: Path, doc) -> None:
    _refused(tmp_path, _edit(doc, ["estimator"], None, delete=True), "`estimator` is missing")
    _refused(tmp_path, _edit(doc, ["periods", 1, "K"], None, delete=True),
             "`periods[1].K` is missing")
    _refused(tmp_path, _edit(doc, ["firmware", "adc", "metres_per_count"], None, delete=True),
             "firmware.adc.metres_per_count")


def test_refuses_wrong_shapes(tmp_path: Path, doc) -> None:
    K = doc["periods"][0]["K"]
    _refused(tmp_path, _edit(doc, ["periods", 0, "K"], [row[:31] for row in K]),
             "periods[0].K", "(8, 32)")
    _refused(tmp_path, _edit(doc, ["periods", 0, "gamma"], [1] * 7), "periods[0].gamma")
    _refused(tmp_path, _edit(doc, ["model", "n_x"], 30), "model")


def test_refuses_nan_and_inf(tmp_path: Path, doc) -> None:
    d = copy.deepcopy(doc)
    d["periods"][0]["K"][2][5] = math.nan
    _refused(tmp_path, rehash(d), "periods[0].K[2][5]", "not finite")
    d = copy.deepcopy(doc)
    d["estimator"]["alpha"] = math.inf
    _refused(tmp_path, rehash(d), "estimator.alpha", "not finite")


def test_refuses_wrong_schema_version_and_hash(tmp_path: Path, doc) -> None:
    _refused(tmp_path, _edit(doc, ["schema_version"], 2), "schema_version", "version 1")
    d = copy.deepcopy(doc)
    d["periods"][0]["K"][0][0] += 1e-6  # edited after hashing
    _refused(tmp_path, d, "hash", "edited")
    _refused(tmp_path, {**copy.deepcopy(doc), "hash": "xyz"}, "64 lower-case hex")


def test_refuses_an_unverified_design(tmp_path: Path, doc) -> None:
    _refused(tmp_path, _edit(doc, ["verification", "passed"], False), "verification.passed")


def test_refuses_a_missing_or_broken_file(tmp_path: Path) -> None:
    assert main(["codegen", str(tmp_path / "nope.json"), "--out", str(tmp_path / "g")]) == 2
    bad = tmp_path / "bad.json"
    bad.write_text("{ not json")
    with pytest.raises(ExoUserError, match="not valid JSON"):
        codegen(bad, tmp_path / "g")


def test_tolerates_extra_keys(tmp_path: Path, doc) -> None:
    d = _edit(doc, ["future_field"], {"anything": [1, 2, 3]})
    d["periods"][0]["new_metric"] = 1.5
    codegen(_write(tmp_path, rehash(d)), tmp_path / "g")
    assert (tmp_path / "g" / "exo_design.h").is_file()


@pytest.mark.parametrize(
    ("field", "value", "fragments"),
    [
        ("pwm_pins", [5, 2, 3, 6, 7, 8, 46, 11],
         ["pin 11", "Timer1", "2, 3, 5, 6, 7, 8, 44, 45, 46"]),
        ("pwm_pins", [5, 2, 3, 6, 7, 8, 46, 9], ["pin 9", "8-bit Timer2", "44, 45, 46"]),
        ("pwm_pins", [5, 2, 3, 6, 7, 8, 46, 5], ["pin 5 is used twice", "PWM of ESA 1"]),
        ("pwm_pins", [5, 2, 3], ["3 pins for 8 ESAs"]),
        ("dir_pins", [22, 23, 24, 25, 26, 27, 28, 46], ["pin 46 is used twice"]),
        ("dir_pins", [22, 23, 24, 25, 26, 27, 28, 1], ["pin 1 is USART0 TX"]),
        ("enable_pin", 54, ["pin 54 is used twice", "ADC input A0"]),
        ("enable_pin", 99, ["pin 99 does not exist"]),
        ("adc_channels", [*range(15), 16], ["16 is not an ADC channel"]),
    ],
)
def test_refuses_bad_pin_maps(tmp_path: Path, doc, field: str, value: Any,
                              fragments: list[str]) -> None:
    _refused(tmp_path, _edit(doc, ["firmware", field], value), *fragments)


def test_pin_map_resolves_ports() -> None:
    pm = validate_pin_map([5, 2, 3, 6, 7, 8, 46, 45], list(range(22, 30)), 30, list(range(16)),
                          8, 16)
    assert pm.pwm[0] == (5, 3, "A", "E", 3) and pm.pwm[7] == (45, 5, "B", "L", 4)
    assert pm.dir[0] == (22, "A", 0) and pm.enable == (30, "C", 7)


def test_render_is_pure(doc) -> None:
    ctx, _ = design_context(parse_design(copy.deepcopy(doc)))
    a, b = render(ctx), render(ctx)
    assert a == b and set(a) == {"exo_design.h", "exo_protocol.h"}
