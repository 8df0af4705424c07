"""``exo flash``: program the Arduino Mega 2560 through its stk500v2 bootloader with avrdude.

The command is always ``avrdude -c wiring -p m2560 -P PORT -b 115200 -D -U flash:w:FILE:i``
(``-D``: the bootloader erases page by page; avrdude verifies after writing).  avrdude 7.1
waits on stdin when no board answers, so it runs with stdin closed and a timeout.
"""

from __future__ import annotations

import contextlib
import os
import selectors
import shlex
import shutil
import subprocess
import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from designer.exceptions import ExoUserError

__all__ = [
    "BOARD_IDS",
    "FlashError",
    "FlashResult",
    "avrdude_command",
    "detect_port",
    "flash",
]

# (VID, PID) of Arduino Mega 2560 boards and of the CH340 USB bridge of common clones.
BOARD_IDS: dict[tuple[int, int], str] = {
    (0x2341, 0x0010): "Arduino Mega 2560",
    (0x2341, 0x0042): "Arduino Mega 2560 R3",
    (0x2A03, 0x0042): "Arduino Mega 2560 R3 (arduino.org)",
    (0x1A86, 0x7523): "CH340 clone",
}
DEFAULT_TIMEOUT_S = 90.0


class FlashError(ExoUserError):
    """No board to flash, or avrdude failed."""


@dataclass(frozen=True)
class FlashResult:
    command: list[str]
    output: str


def avrdude_command(port: str, hex_file: Path, avrdude: str = "avrdude") -> list[str]:
    """The exact avrdude command line used to program ``hex_file`` through ``port``."""
    return [avrdude, "-c", "wiring", "-p", "m2560", "-P", port, "-b", "115200", "-D",
            "-U", f"flash:w:{hex_file}:i"]


def detect_port(ports: Sequence[object] | None = None) -> str:
    """The serial port of the one Arduino Mega attached, found by USB VID/PID."""
    if ports is None:
        from serial.tools import list_ports

        ports = list(list_ports.comports())
    found = [(p, BOARD_IDS[(p.vid, p.pid)]) for p in ports  # type: ignore[attr-defined]
             if (getattr(p, "vid", None), getattr(p, "pid", None)) in BOARD_IDS]
    if not found:
        seen = ", ".join(f"{p.device} ({p.vid:04X}:{p.pid:04X})" if getattr(p, "vid", None)  # type: ignore[attr-defined]
                         else str(p.device) for p in ports) or "none"  # type: ignore[attr-defined]
        ids = ", ".join(f"{v:04X}:{q:04X}" for v, q in BOARD_IDS)
        raise FlashError(
            f"no Arduino Mega 2560 found among the serial ports (seen: {seen}); plug the board "
            f"in (USB ids {ids}), or give the port with --port /dev/ttyACM0"
        )
    if len(found) > 1:
        names = ", ".join(f"{p.device} ({kind})" for p, kind in found)  # type: ignore[attr-defined]
        raise FlashError(f"several boards found: {names}; choose one with --port")
    return str(found[0][0].device)  # type: ignore[attr-defined]


def _no_answer_hint(port: str, output: str) -> str:
    low = output.lower()
    if "no such file" in low or "can't open device" in low or "cannot open" in low:
        what = f"the port {port} does not exist or cannot be opened"
    elif "permission denied" in low:
        what = (f"no permission to open {port}; add yourself to the `dialout` group "
                "(sudo usermod -aG dialout $USER, then log in again)")
    elif "not in sync" in low or "timeout" in low or "not responding" in low:
        what = f"nothing on {port} answered the stk500v2 bootloader"
    else:
        what = f"avrdude could not program the board on {port}"
    return (
        f"{what}. Check: the board is plugged in and powered; {port} is its port "
        "(`exo flash --dry-run` without --port shows what auto-detection finds); no other "
        "program (serial monitor, `exo host run`) holds the port; the board has the stock "
        "Mega 2560 bootloader.\navrdude said:\n" + output.strip()
    )


# avrdude 7.1 does not give up on a port it cannot open: it keeps retrying ioctl() on it.
# These lines mean it never will succeed, so it is stopped at once instead of at the timeout.
_FATAL = ("cannot open port", "can't open device", "permission denied", "no such file")


def _run_watched(cmd: list[str], timeout_s: float) -> tuple[int, str, bool]:
    """Run with stdin closed; return (exit code, output, timed out), stopping early on a
    fatal line."""
    proc = subprocess.Popen(cmd, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT)
    assert proc.stdout is not None
    out = bytearray()
    deadline = time.monotonic() + timeout_s
    fatal = False
    with selectors.DefaultSelector() as sel:
        sel.register(proc.stdout, selectors.EVENT_READ)
        while True:
            left = deadline - time.monotonic()
            if left <= 0 or fatal:
                break
            if not sel.select(timeout=min(left, 0.5)):
                if proc.poll() is not None:
                    break
                continue
            chunk = os.read(proc.stdout.fileno(), 65536)
            if not chunk:
                break
            out += chunk
            fatal = any(f in out.decode(errors="replace").lower() for f in _FATAL)
    timed_out = False
    if not fatal:  # stdout can reach EOF a moment before avrdude exits: give it the time left
        with contextlib.suppress(subprocess.TimeoutExpired):
            proc.wait(timeout=max(0.0, deadline - time.monotonic()))
    if proc.poll() is None:
        proc.kill()
        timed_out = not fatal
    code = proc.wait()
    proc.stdout.close()
    return (code if not fatal else max(code, 1)), out.decode(errors="replace"), timed_out


def flash(hex_file: str | Path, port: str | None = None, dry_run: bool = False,
          timeout_s: float = DEFAULT_TIMEOUT_S, avrdude: str = "avrdude") -> FlashResult:
    """Program ``hex_file``; on ``dry_run`` only return the command."""
    hx = Path(hex_file)
    if not hx.is_file():
        raise FlashError(f"{hx}: no such hex file; build it first with `exo build DESIGN.json`")
    if port is None:
        port = detect_port()
    cmd = avrdude_command(port, hx, avrdude)
    if dry_run:
        return FlashResult(cmd, shlex.join(cmd))
    if shutil.which(avrdude) is None:
        raise FlashError(f"`{avrdude}` is not installed; run scripts/setup.sh")
    code, output, timed_out = _run_watched(cmd, timeout_s)
    if timed_out:
        raise FlashError(
            f"avrdude did not finish within {timeout_s:.0f} s: " + _no_answer_hint(port, output)
        )
    if code != 0:
        raise FlashError(_no_answer_hint(port, output))
    if "verified" not in output.lower():
        raise FlashError(f"avrdude wrote {hx} to {port} but did not report a verified flash; "
                         "run it again and check the board.\navrdude said:\n" + output.strip())
    return FlashResult(cmd, output)
