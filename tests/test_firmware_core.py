"""The portable core, compiled natively with gcc (ASan + UBSan) and unit-tested in C.

firmware/tests/test_core.c holds the checks (COBS round trip, CRC-32 known vectors, the
fixed-point gain product against a double reference, saturation and force->duty, the
estimator's step response, rotation, commands, and every fault to the safe state within one
tick); this file builds it against generated fixture designs and runs it.
"""

from __future__ import annotations

import re
import subprocess
from pathlib import Path

import pytest

from firmware.codegen import codegen
from firmware.testing import fixture_design, variant_config, write_fixture

ROOT = Path(__file__).resolve().parent.parent
FW = ROOT / "firmware"


def _design(tmp: Path, number_format: str, gain_bits: int) -> Path:
    # two periods (all ESAs; ESAs 4 and 8) rotating every 10 ticks, heartbeat 20 ms
    cfg, text = variant_config(heartbeat_timeout_ms=20, periods_length_s=0.02,
                               periods_count=2, number_format=number_format,
                               gain_bits=gain_bits)
    doc = fixture_design(cfg, text, gammas=[[1] * 8, [0, 0, 0, 1, 0, 0, 0, 1]], r=10.0)
    return write_fixture(tmp / "design.json", doc)


# fixed point with either gain word (the block builders and the SIL kernels of both), float
@pytest.mark.parametrize("number_format,gain_bits", [("fixed", 16), ("fixed", 8),
                                                     ("float", 16)])
def test_core_unit_tests_in_c(tmp_path: Path, number_format: str, gain_bits: int) -> None:
    design = _design(tmp_path, number_format, gain_bits)
    gen = tmp_path / "generated"
    g = codegen(design, gen)
    assert number_format == "float" or g.fmt.gain_bits == gain_bits
    r = subprocess.run(
        ["make", "-s", "-C", str(FW), "test", f"GENERATED_DIR={gen}", f"BUILD_DIR={tmp_path}"],
        capture_output=True, text=True, timeout=300, stdin=subprocess.DEVNULL,
    )
    print(r.stdout[-3000:], r.stderr[-3000:])
    assert r.returncode == 0, r.stdout + r.stderr
    m = re.search(r"(\d+) checks, (\d+) failures", r.stdout)
    assert m and int(m.group(1)) > 1000 and int(m.group(2)) == 0
    for name in ("crc32", "cobs", "gain_product", "saturation_and_duty", "estimator",
                 "rotation", "boot_and_commands", "faults (heartbeat after 10 ticks)",
                 "bad_frames"):
        assert f"ok {name}" in r.stdout, name


def test_core_has_no_avr_header() -> None:
    offenders = []
    for f in sorted((FW / "core").glob("*.[ch]")):
        for n, line in enumerate(f.read_text().splitlines(), 1):
            if re.match(r"\s*#\s*include\s*[<\"](avr/|util/)", line) or "__AVR" in line:
                offenders.append(f"{f.name}:{n}: {line.strip()}")
    assert (FW / "core" / "control.c").is_file()
    assert offenders == []


def test_isrs_only_in_the_avr_back_end() -> None:
    for f in FW.rglob("*.c"):
        if "ISR(" in f.read_text():
            assert f.parent == FW / "hal" / "avr", f


def test_hal_config_refuses_unknown_back_end(tmp_path: Path) -> None:
    src = tmp_path / "t.c"
    src.write_text('#include "hal_config.h"\nint main(void) { return 0; }\n')
    r = subprocess.run(["gcc", "-c", f"-I{FW / 'hal'}", str(src), "-o", str(tmp_path / "t.o")],
                       capture_output=True, text=True, stdin=subprocess.DEVNULL)
    assert r.returncode != 0 and "Unknown HAL back end" in r.stderr
    ok = subprocess.run(["gcc", "-DHAL_BACKEND_SIL", "-c", f"-I{FW / 'hal'}", str(src), "-o",
                         str(tmp_path / "t.o")], capture_output=True, text=True,
                        stdin=subprocess.DEVNULL)
    assert ok.returncode == 0, ok.stderr
