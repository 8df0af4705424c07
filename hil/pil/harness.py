"""Build and start the C harness ``exo-pil`` (hil/pil/exo_pil.c) and read its report.

The harness is one process per simulated board.  It prints the pseudo-terminal of UART0 on
stderr and writes a JSON report when it ends (cycle budget reached, SIGTERM, the firmware
stopped with interrupts off, or the plant asked to stop).
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import signal
import subprocess
import time
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from designer.exceptions import ExoUserError

__all__ = [
    "BOOTLOADER_CANDIDATES",
    "F_CPU",
    "REPO_ROOT",
    "Harness",
    "HarnessError",
    "build_harness",
    "build_selftest",
    "find_bootloader",
    "run_with_plant",
]

REPO_ROOT = Path(__file__).resolve().parents[2]
PIL_DIR = Path(__file__).resolve().parent
F_CPU = 16_000_000

# Debian's arduino-core-avr ships the Mega 2560's boot loader here (source beside it).
BOOTLOADER_CANDIDATES = (
    Path("/usr/share/arduino/hardware/arduino/avr/bootloaders/stk500v2/stk500boot_v2_mega2560.hex"),
)


class HarnessError(ExoUserError):
    """The PIL harness cannot be built or run (missing tool, bad firmware, crash)."""


def build_harness(out_dir: Path | None = None, timeout_s: float = 120.0) -> Path:
    """Compile ``exo-pil`` with the Makefile beside this file; return the executable's path."""
    out = Path(out_dir) if out_dir else REPO_ROOT / "build" / "pil"
    for tool, package in (("make", "make"), ("gcc", "gcc"), ("pkg-config", "pkg-config")):
        if shutil.which(tool) is None:
            raise HarnessError(f"{tool} not found; run scripts/setup.sh (Debian package {package})")
    if not Path("/usr/include/simavr/sim_avr.h").exists():
        raise HarnessError("simavr headers missing; run scripts/setup.sh (libsimavr-dev)")
    proc = subprocess.run(
        ["make", "-s", "-C", str(PIL_DIR), f"OUT={out}"],
        capture_output=True,
        text=True,
        timeout=timeout_s,
        stdin=subprocess.DEVNULL,
    )
    if proc.returncode != 0:
        raise HarnessError(f"building the PIL harness failed:\n{proc.stdout}{proc.stderr}")
    return out / "exo-pil"


def find_bootloader() -> Path:
    """The Arduino Mega 2560 stk500v2 boot loader hex from Debian's arduino-core-avr."""
    for p in BOOTLOADER_CANDIDATES:
        if p.is_file():
            return p
    raise HarnessError(
        "the Arduino Mega 2560 boot loader hex was not found (looked in "
        + ", ".join(str(p) for p in BOOTLOADER_CANDIDATES)
        + "); run scripts/setup.sh (Debian package arduino-core-avr)"
    )


@dataclass
class Harness:
    """One running ``exo-pil`` process.

    Use as a context manager: leaving the block stops the process (SIGTERM, then SIGKILL after
    ``stop_timeout_s``) so no test leaves a simulator behind.
    """

    exe: Path
    args: Sequence[str]
    workdir: Path
    pass_fds: Sequence[int] = ()
    stop_timeout_s: float = 10.0
    proc: subprocess.Popen[bytes] | None = None
    report_path: Path = field(init=False)
    stderr_path: Path = field(init=False)

    def __post_init__(self) -> None:
        self.workdir = Path(self.workdir)
        self.workdir.mkdir(parents=True, exist_ok=True)
        self.report_path = self.workdir / "pil_report.json"
        self.stderr_path = self.workdir / "pil_stderr.txt"

    def start(self) -> Harness:
        if self.report_path.exists():
            self.report_path.unlink()
        cmd = [str(self.exe), *self.args, "--report", str(self.report_path)]
        with open(self.stderr_path, "wb") as err:
            self.proc = subprocess.Popen(
                cmd,
                stdin=subprocess.DEVNULL,
                stdout=subprocess.DEVNULL,
                stderr=err,
                pass_fds=tuple(self.pass_fds),
            )
        return self

    def __enter__(self) -> Harness:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.stop()

    def stop(self) -> None:
        p = self.proc
        if p is None or p.poll() is not None:
            return
        p.send_signal(signal.SIGTERM)
        try:
            p.wait(timeout=self.stop_timeout_s)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(timeout=self.stop_timeout_s)

    def wait(self, timeout_s: float) -> int:
        assert self.proc is not None
        try:
            return self.proc.wait(timeout=timeout_s)
        except subprocess.TimeoutExpired as exc:
            self.stop()
            raise HarnessError(f"exo-pil did not finish within {timeout_s} s") from exc

    def wait_for_path(self, path: Path, timeout_s: float = 10.0) -> None:
        """Wait until ``path`` exists (the pty symlink), failing early if the process died."""
        deadline = time.monotonic() + timeout_s
        while not os.path.lexists(path):
            if self.proc is not None and self.proc.poll() is not None:
                raise HarnessError(f"exo-pil exited early:\n{self.stderr()}")
            if time.monotonic() > deadline:
                raise HarnessError(f"{path} did not appear within {timeout_s} s")
            time.sleep(0.02)

    def stderr(self) -> str:
        return self.stderr_path.read_text(errors="replace") if self.stderr_path.exists() else ""

    def report(self) -> dict[str, Any]:
        if not self.report_path.exists():
            raise HarnessError(f"exo-pil wrote no report:\n{self.stderr()}")
        data: dict[str, Any] = json.loads(self.report_path.read_text())
        return data


def build_selftest(out_dir: Path | None = None, timeout_s: float = 120.0) -> Path:
    """Compile the harness's self-test firmware (hil/pil/selftest) with avr-gcc; return the ELF."""
    if shutil.which("avr-gcc") is None:
        raise HarnessError("avr-gcc not found; run scripts/setup.sh (Debian package gcc-avr)")
    out = Path(out_dir) if out_dir else REPO_ROOT / "build" / "pil"
    out.mkdir(parents=True, exist_ok=True)
    elf = out / "pil_selftest.elf"
    src = PIL_DIR / "selftest" / "pil_selftest.c"
    proc = subprocess.run(
        ["avr-gcc", "-mmcu=atmega2560", "-DF_CPU=16000000UL", "-Os", "-std=c99", "-Wall",
         "-Wextra", "-Werror", "-isystem", "/usr/include/simavr", "-o", str(elf), str(src)],
        capture_output=True, text=True, timeout=timeout_s, stdin=subprocess.DEVNULL,
    )
    if proc.returncode != 0:
        raise HarnessError(f"building the PIL self-test firmware failed:\n{proc.stderr}")
    return elf


def run_with_plant(
    exe: Path,
    args: Sequence[str],
    plant: Any,
    workdir: Path,
    timeout_s: float,
) -> dict[str, Any]:
    """Run ``exo-pil`` with ``plant`` (a :class:`hil.pil.plant_link.PilPlant`) in lockstep.

    The plant is served from this thread; a timer stops the harness after ``timeout_s`` wall
    seconds, which closes the pipes and ends the loop.  Returns the harness's report.
    """
    import threading

    from hil.pil.plant_link import serve

    h2p_r, h2p_w = os.pipe()
    p2h_r, p2h_w = os.pipe()
    h = Harness(exe, [*args, "--plant-fds", f"{p2h_r},{h2p_w}"], workdir, pass_fds=(p2h_r, h2p_w))
    timed_out = threading.Event()

    def expire() -> None:
        timed_out.set()
        h.stop()

    timer = threading.Timer(timeout_s, expire)
    try:
        h.start()
        # The child holds its own copies; ours must go, or EOF never reaches the reader.
        os.close(p2h_r)
        os.close(h2p_w)
        p2h_r = h2p_w = -1
        timer.start()
        serve(plant, h2p_r, p2h_w)
        h.wait(timeout_s)
    finally:
        timer.cancel()
        h.stop()
        for fd in (h2p_r, p2h_w, p2h_r, h2p_w):
            with contextlib.suppress(OSError):
                os.close(fd)
    if timed_out.is_set():
        raise HarnessError(f"exo-pil did not finish within {timeout_s} s wall time")
    assert h.proc is not None
    if h.proc.returncode not in (0,):
        raise HarnessError(f"exo-pil failed (exit {h.proc.returncode}):\n{h.stderr()}")
    return h.report()
