"""``exo sil --pty``: the firmware's UART on a real pseudo-terminal, paced to real time."""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import serial

from hil.build import build_sil
from hil.testing import fixture_path
from hil.wire import FrameDecoder, load_spec

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture(scope="module")
def fixture(tmp_path_factory: pytest.TempPathFactory):
    tmp = tmp_path_factory.mktemp("sil_pty")
    path = fixture_path(tmp / "design.json")
    return path, build_sil(path, tmp)


def _start(args: list[str]) -> tuple[subprocess.Popen[str], str]:
    proc = subprocess.Popen(
        [sys.executable, "-m", "designer.cli", "sil", *args],
        cwd=ROOT, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
        stdin=subprocess.DEVNULL,
    )
    deadline = time.monotonic() + 60
    assert proc.stdout is not None
    while time.monotonic() < deadline:
        line = proc.stdout.readline()
        if "firmware UART on " in line:
            return proc, line.rsplit(" ", 1)[1].strip()
        if not line and proc.poll() is not None:
            break
    proc.kill()
    raise AssertionError(f"exo sil --pty printed no pty path: {proc.communicate(timeout=10)}")


def _read_frames(port: serial.Serial, dec: FrameDecoder, seconds: float):
    frames = []
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        frames += dec.feed(port.read(4096))
    return frames


def test_the_host_side_sees_a_serial_port_and_commands_reach_the_firmware(
    fixture, tmp_path: Path
) -> None:
    path, build = fixture
    out = tmp_path / "run"
    # no disturbance: the stopped network stays at rest, inside the ADC window, until started
    proc, pts = _start([str(path), "--pty", "--library", str(build.library), "--duration", "3",
                        "--out", str(out), "--amplitude", "0"])
    try:
        assert pts.startswith("/dev/pts/")
        spec = load_spec()
        dec = FrameDecoder(spec, 32, 8)
        t0 = time.monotonic()
        with serial.Serial(pts, 1_000_000, timeout=0.05) as port:
            before = [f for f in _read_frames(port, dec, 0.6) if f.name == "telemetry"]
            assert before and all(f.fields["flags"] & 1 == 0 for f in before)  # stopped
            port.write(spec.encode("start", 0))
            after = _read_frames(port, dec, 0.6)
        acks = [f for f in after if f.name == "ack"]
        assert acks and acks[0].fields["result"] == 0 and acks[0].fields["command_type"] == 0x10
        running = [f for f in after if f.name == "telemetry" and f.fields["flags"] & 1]
        assert running, "the start command did not reach the firmware"
        # pacing: telemetry ticks advance at the control rate against the wall clock
        ticks = [f.fields["tick"] for f in before + after if f.name == "telemetry"]
        rate = (ticks[-1] - ticks[0]) / (time.monotonic() - t0)
        assert 250 < rate < 750, rate
        assert proc.wait(timeout=60) == 0, proc.communicate(timeout=10)
    finally:
        if proc.poll() is None:
            proc.send_signal(signal.SIGTERM)
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=10)
    npz = np.load(out / "sil_trace.npz")
    assert npz["enable"].shape == (1500,)
    assert npz["enable"][0] == 0 and npz["enable"][-1] == 1


def test_sigterm_ends_a_pty_run_early_and_still_writes_the_trace(fixture, tmp_path: Path) -> None:
    path, build = fixture
    out = tmp_path / "run"
    proc, _ = _start([str(path), "--pty", "--library", str(build.library), "--duration", "60",
                      "--out", str(out)])
    try:
        time.sleep(0.5)
        proc.send_signal(signal.SIGTERM)
        assert proc.wait(timeout=30) == 0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait(timeout=10)
    npz = np.load(out / "sil_trace.npz")
    assert 0 < npz["t"].shape[0] < 30000
