"""Flashing end to end without a board: the Mega's own stk500v2 boot loader in simavr, avrdude
with the testbed's exact command against its pseudo-terminal, then the application boots.

The application is a small avr-gcc program built here (the firmware's exo.hex, once
``exo build`` makes it, goes through the same path in ``exo pil --flash``).
"""

from __future__ import annotations

import shutil
import subprocess
import time
from pathlib import Path

import pytest
import serial

from hil.pil.harness import Harness, build_harness, find_bootloader

APP_SOURCE = r"""
#include <avr/io.h>
#include <util/delay.h>
static void tx(char c) { while (!(UCSR0A & _BV(UDRE0))) {} UDR0 = c; }
int main(void)
{
    UCSR0A = _BV(U2X0);
    UBRR0 = 16; /* 115200 Bd with U2X at 16 MHz, as the boot loader uses */
    UCSR0B = _BV(TXEN0);
    for (;;) {
        for (const char *s = MARKER "\n"; *s; s++) tx(*s);
        _delay_ms(5);
    }
}
"""


def _require(tool: str) -> str:
    path = shutil.which(tool)
    if path is None:
        pytest.fail(f"{tool} is not installed; run scripts/setup.sh")
    return path


def _build_app(tmp: Path, marker: str) -> Path:
    _require("avr-gcc")
    src = tmp / f"{marker}.c"
    src.write_text(APP_SOURCE)
    elf, hexfile = tmp / f"{marker}.elf", tmp / f"{marker}.hex"
    subprocess.run(
        ["avr-gcc", "-mmcu=atmega2560", "-DF_CPU=16000000UL", f'-DMARKER="{marker}"', "-Os",
         "-std=c99", "-Wall",
         "-Wextra", "-Werror", "-o", str(elf), str(src)],
        check=True, timeout=60, stdin=subprocess.DEVNULL,
    )
    subprocess.run(["avr-objcopy", "-O", "ihex", "-R", ".eeprom", str(elf), str(hexfile)],
                   check=True, timeout=30, stdin=subprocess.DEVNULL)
    return hexfile


def _read_until(port: str, marker: bytes, timeout_s: float) -> bytes:
    seen = b""
    deadline = time.monotonic() + timeout_s
    with serial.Serial(port, 115200, timeout=0.1) as s:
        while marker not in seen and time.monotonic() < deadline:
            seen += s.read(256)
    return seen


def test_avrdude_programs_the_app_through_the_stk500v2_bootloader_in_simavr(tmp_path: Path) -> None:
    _require("avrdude")
    exe = build_harness()
    boot = find_bootloader()
    old, app = _build_app(tmp_path, "old-app"), _build_app(tmp_path, "new-app")
    tty = tmp_path / "ttyMega"
    # The board already runs an application (the boot loader leaves after ~0.83 s): avrdude
    # only reaches the boot loader if opening the port resets the CPU, as DTR does on a Mega.
    args = ["--bootloader", str(boot), "--hex", str(old), "--reset-on-open", "--realtime",
            "--pty-link", str(tty), "--seconds", "40"]
    with Harness(exe, args, tmp_path) as h:
        h.wait_for_path(tty)
        time.sleep(1.5)
        # The testbed's command, verbatim (issue 3 item 5): stdin closed and a time-out.
        cmd = ["avrdude", "-c", "wiring", "-p", "m2560", "-P", str(tty), "-b", "115200", "-D",
               "-U", f"flash:w:{app}:i"]
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=60,
                             stdin=subprocess.DEVNULL)
        assert res.returncode == 0, res.stderr
        assert "device signature = 0x1e9801" in res.stderr
        assert "bytes of flash verified" in res.stderr
        # Opening the port resets the board (DTR on a Mega); the boot loader waits for
        # avrdude, times out and jumps to the application we just wrote.
        seen = _read_until(str(tty), b"new-app", timeout_s=8.0)
        assert b"new-app" in seen, seen[-200:]
        assert b"old-app" not in seen
    rep = h.report()
    assert rep["exit"] == "signal"
    assert rep["resets"] == 2  # avrdude's open, then ours
    # Entered at power-on and after our reset (avrdude closes before the boot loader leaves).
    assert rep["boot"]["app_entries"] >= 2
    # The boot loader's own time-out, measured: about 0.83 s at 16 MHz.
    assert 0.5 * 16e6 < rep["boot"]["app_entry_after_reset_cycles"] < 1.5 * 16e6


def test_exo_flash_then_exo_host_info_reads_the_design_hash_from_the_simulated_mega(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    """Issue 6 item 4 end to end: the design's own firmware (the flashed build, without the
    PIL section) goes through `exo flash --port PTY` and the boot loader, boots, and answers
    `exo host info` with the design's hash."""
    _require("avrdude")
    import json

    from designer.cli import main
    from firmware.codegen import codegen
    from firmware.testing import write_fixture

    design = write_fixture(tmp_path / "design.json")
    gen, build = tmp_path / "generated", tmp_path / "build"
    codegen(design, gen)
    subprocess.run(["make", "-s", "-C", str(Path(__file__).parents[1] / "firmware"), "avr",
                    f"GENERATED_DIR={gen}", f"BUILD_DIR={build}"], check=True, timeout=300,
                   stdin=subprocess.DEVNULL, capture_output=True)
    hexfile = build / "avr" / "exo.hex"
    want = json.loads(design.read_text())["hash"]

    tty = tmp_path / "ttyMega"
    args = ["--bootloader", str(find_bootloader()), "--reset-on-open", "--realtime",
            "--pty-link", str(tty), "--seconds", "60"]
    with Harness(build_harness(), args, tmp_path / "sim") as h:
        h.wait_for_path(tty)
        assert main(["flash", "--port", str(tty), "--hex", str(hexfile), "--timeout", "60"]) == 0
        capsys.readouterr()
        # Opening the port resets the board: 0.83 s of boot loader, then the firmware boots
        # and sends its info frame.
        assert main(["host", "info", "--port", str(tty), "--baud", "1000000", "--timeout", "8",
                     "--json"]) == 0
        fields = json.loads(capsys.readouterr().out)
    rep = h.report()
    assert rep["resets"] >= 2
    got = fields["design_hash"]
    got_hex = got if isinstance(got, str) else bytes(got).hex()
    assert got_hex.lower() == want.lower()
