"""The AVR build: `make avr` through `exo build`, the hex, the budget report, the PIL variant,
and the step measured cycle-accurately in simavr."""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from designer.cli import main
from firmware.build import FLASH_BUDGET, RAM_BUDGET, BuildReport, build
from firmware.measure import measure_avr
from firmware.testing import write_fixture

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> tuple[Path, BuildReport]:
    d = tmp_path_factory.mktemp("build")
    design = write_fixture(d / "design.json")
    rep, _ = build(design, d / "out")
    return d, rep


def test_hex_and_budgets(built) -> None:
    _, rep = built
    assert rep.hex.is_file() and rep.elf.is_file()
    lines = rep.hex.read_text().splitlines()
    assert lines[0].startswith(":") and lines[-1] == ":00000001FF"
    assert (rep.elf.parent / "size.txt").is_file()
    assert 4000 < rep.flash_bytes <= FLASH_BUDGET
    assert rep.ram_static > 500 and rep.stack_bytes > 50
    assert rep.ram_total <= RAM_BUDGET and rep.ok()
    # the deepest chain from main: through the boot's gain load or the tick, then the ISRs
    assert rep.stack_chain[0] == "main"
    assert {"exo_app_boot", "exo_app_tick"} & set(rep.stack_chain) and "+ISR" in rep.stack_chain
    print(rep.text())
    assert rep.sil_lib is not None and rep.sil_lib.is_file()


def test_exo_build_cli_prints_the_budget(built, capsys: pytest.CaptureFixture[str]) -> None:
    d, _ = built
    assert main(["build", str(d / "design.json"), "--out", str(d / "cli"), "--no-sil"]) == 0
    out = capsys.readouterr().out
    assert "flash (.text + .data)" in out and "RAM (static + stack)" in out and "ok" in out
    assert "static estimate" in out
    assert (d / "cli" / "avr" / "exo.hex").is_file()


def test_exo_build_refuses_a_bad_design(tmp_path: Path) -> None:
    bad = tmp_path / "design.json"
    bad.write_text('{"schema_version": 1}')
    assert main(["build", str(bad), "--out", str(tmp_path / "o")]) == 2
    assert not (tmp_path / "o" / "avr").exists()


def test_pil_variant_and_step_cycles(built) -> None:
    d, _ = built
    rep, _ = build(d / "design.json", d / "pil", pil=True, sil=False)
    assert rep.elf.parent.name == "avr-pil"
    sections = subprocess.run(["avr-objdump", "-h", str(rep.elf)], capture_output=True,
                              text=True, check=True).stdout
    assert ".mmcu" in sections
    plain = subprocess.run(["avr-objdump", "-h", str(d / "out" / "avr" / "exo.elf")],
                           capture_output=True, text=True, check=True).stdout
    assert ".mmcu" not in plain  # never in a flashed build
    m = measure_avr(rep.elf, d / "measure", ms=120)
    print(f"control step: {m.steps} steps, cycles min {m.min_cycles} median "
          f"{m.median_cycles} max {m.max_cycles}; stack used {m.stack_used} bytes "
          f"(static RAM {m.static_ram})")
    # ~50 ticks in 120 ms after the boot; no overrun: every step within the 32000-cycle period
    assert m.steps >= 45
    assert m.max_cycles < 32000
    assert m.static_ram + m.stack_used <= RAM_BUDGET
    # the static estimate must not be below what was measured
    assert rep.stack_bytes >= m.stack_used - 8


def test_can_build_for_the_avr(tmp_path: Path) -> None:
    from firmware.testing import fixture_design, variant_config

    cfg, text = variant_config(can=True)
    design = write_fixture(tmp_path / "design.json", fixture_design(cfg, text))
    rep, _ = build(design, tmp_path / "out", sil=False)
    assert rep.ok(), rep.text()
    syms = subprocess.run(["avr-nm", str(rep.elf)], capture_output=True, text=True,
                          check=True).stdout
    assert " hal_can_poll" in syms and " hal_avr_can_init" in syms


def test_no_can_code_without_can(built) -> None:
    _, rep = built
    syms = subprocess.run(["avr-nm", str(rep.elf)], capture_output=True, text=True,
                          check=True).stdout
    assert "hal_can_poll" not in syms
