"""exo flash: the exact avrdude command, port detection by USB ids, and the error path of a
port that does not exist, with the real avrdude."""

from __future__ import annotations

import shutil
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

from designer.cli import main
from firmware.flash import FlashError, avrdude_command, detect_port, flash


@dataclass
class FakePort:
    device: str
    vid: int | None
    pid: int | None


@pytest.fixture()
def hexfile(tmp_path: Path) -> Path:
    p = tmp_path / "exo.hex"
    p.write_text(":00000001FF\n")
    return p


def test_dry_run_prints_the_exact_command(hexfile: Path, capsys) -> None:
    assert main(["flash", "--dry-run", "--port", "/dev/ttyACM7", "--hex", str(hexfile)]) == 0
    out = capsys.readouterr().out.strip()
    assert out == (f"avrdude -c wiring -p m2560 -P /dev/ttyACM7 -b 115200 -D "
                   f"-U flash:w:{hexfile}:i")
    assert avrdude_command("/dev/x", hexfile)[:4] == ["avrdude", "-c", "wiring", "-p"]


def test_detect_port_by_usb_ids() -> None:
    ports = [FakePort("/dev/ttyS0", None, None), FakePort("/dev/ttyUSB0", 0x0403, 0x6001),
             FakePort("/dev/ttyACM0", 0x2341, 0x0042)]
    assert detect_port(ports) == "/dev/ttyACM0"
    assert detect_port([FakePort("/dev/ttyUSB3", 0x1A86, 0x7523)]) == "/dev/ttyUSB3"
    with pytest.raises(FlashError, match=r"no Arduino Mega 2560 found.*ttyUSB0 \(0403:6001\)"):
        detect_port(ports[:2])
    with pytest.raises(FlashError, match="several boards"):
        detect_port([FakePort("/dev/a", 0x2341, 0x0010), FakePort("/dev/b", 0x2A03, 0x0042)])


def test_missing_hex(tmp_path: Path) -> None:
    with pytest.raises(FlashError, match="no such hex file"):
        flash(tmp_path / "none.hex", "/dev/null", dry_run=True)


def test_missing_port_with_the_real_avrdude(hexfile: Path, tmp_path: Path, capsys) -> None:
    assert shutil.which("avrdude"), "avrdude is installed by scripts/setup.sh"
    port = str(tmp_path / "ttyNOPE0")
    t0 = time.monotonic()
    with pytest.raises(FlashError) as ei:
        flash(hexfile, port, timeout_s=20)
    elapsed = time.monotonic() - t0
    msg = str(ei.value)
    assert port in msg and "does not exist or cannot be opened" in msg
    assert "Check: the board is plugged in" in msg
    assert "cannot open port" in msg  # avrdude's own words are quoted
    assert elapsed < 15, f"avrdude was not stopped early ({elapsed:.1f} s)"
    # the CLI turns it into exit status 2 with the message
    assert main(["flash", "--port", port, "--hex", str(hexfile), "--timeout", "20"]) == 2
    assert "does not exist" in capsys.readouterr().err
