"""Issue 4 item 9, end to end: design -> codegen -> SIL over a pty -> host daemon -> log.

Two programs talk through a real pseudo-terminal exactly as on the bench: ``exo sil --pty``
(the native firmware in lockstep with the plant, paced to real time) and ``exo host run``
(the daemon, which opens the pty with pyserial).  Commands go through ``exo host send``.
Checked: ``exo host info`` reports the hash of the design.json the SIL was built from; every
telemetry frame the daemon logged equals the SIL's own trace at that tick bit
for bit (x_hat, u, flags, fault, period), in both the CSV and the MCAP log; and the commands
changed what the firmware did (bridges enabled after ``start``, off again after ``stop``).
"""

from __future__ import annotations

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from hil.build import build_sil
from hil.testing import shared_default_design
from host.logread import read_csv_log, read_mcap_log

ROOT = Path(__file__).resolve().parent.parent
EXO = [sys.executable, "-m", "designer.cli"]


def _spawn(args: list[str], log: Path) -> subprocess.Popen[bytes]:
    with log.open("wb") as fh:
        return subprocess.Popen(EXO + args, cwd=ROOT, stdout=fh, stderr=subprocess.STDOUT,
                                stdin=subprocess.DEVNULL)


def _wait_for(predicate, timeout: float, what: str) -> None:
    end = time.monotonic() + timeout
    while time.monotonic() < end:
        if predicate():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout} s waiting for {what}")


def _send(sock: Path, *command: str) -> subprocess.CompletedProcess[str]:
    return subprocess.run([*EXO, "host", "send", *command, "--socket", str(sock)], cwd=ROOT,
                          capture_output=True, text=True, timeout=30, stdin=subprocess.DEVNULL)


def _stop(proc: subprocess.Popen[bytes], sig: int = signal.SIGINT) -> int:
    if proc.poll() is None:
        proc.send_signal(sig)
        try:
            return proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait(timeout=10)
    return int(proc.returncode)


def test_design_to_logged_states_bit_for_bit(tmp_path: Path, tmp_path_factory) -> None:
    # `exo design --method A --alpha 0.1` of the built-in example (shared with other tests)
    design = shared_default_design(tmp_path_factory.getbasetemp())
    build = build_sil(design, tmp_path)  # codegen + native build
    sil_out, sock, log = tmp_path / "sil", tmp_path / "host.sock", tmp_path / "log"
    # a long run, ended by SIGTERM once the commands are done (the trace is still written):
    # the start-up of the daemon and of each `exo host send` varies with the machine's load
    sil = _spawn(["sil", str(design), "--pty", "--library", str(build.library), "--duration",
                  "120", "--amplitude", "0", "--out", str(sil_out)], tmp_path / "sil.txt")
    host = None
    try:
        text = lambda: (tmp_path / "sil.txt").read_text()  # noqa: E731
        _wait_for(lambda: "/dev/pts/" in text(), 60, "the SIL's pty")
        pts = text().split("firmware UART on ", 1)[1].split()[0]
        host = _spawn(["host", "run", "--port", pts, "--log", str(log), "--socket", str(sock)],
                      tmp_path / "host.txt")
        _wait_for(sock.exists, 30, "the daemon's control socket")
        time.sleep(0.5)
        info = subprocess.run([*EXO, "host", "info", "--socket", str(sock), "--json"], cwd=ROOT,
                              capture_output=True, text=True, timeout=30,
                              stdin=subprocess.DEVNULL)
        assert info.returncode == 0, info.stdout + info.stderr
        # the host can tell which design runs: the firmware reports design.json's hash
        assert json.loads(info.stdout)["design_hash"] == json.loads(design.read_text())["hash"]
        started = _send(sock, "start")
        assert started.returncode == 0, started.stdout + started.stderr
        time.sleep(1.5)
        stopped = _send(sock, "stop")
        assert stopped.returncode == 0, stopped.stdout + stopped.stderr
        time.sleep(0.5)
        sil.send_signal(signal.SIGTERM)
        assert sil.wait(timeout=60) == 0, text()
        time.sleep(0.3)
    finally:
        sil_rc = _stop(sil, signal.SIGTERM)
        host_rc = _stop(host) if host is not None else None
    assert sil_rc == 0 and host_rc == 0, (tmp_path / "host.txt").read_text()

    trace = np.load(sil_out / "sil_trace.npz")
    # the commands changed what the firmware did
    enabled = np.flatnonzero(trace["enable"] == 1)
    assert enabled.size > 300, "start did not enable the bridges"
    assert trace["enable"][enabled[-1] + 1 :].size > 0 and np.all(
        trace["enable"][enabled[-1] + 1 :] == 0), "stop did not switch the bridges off"
    assert np.all(np.diff(enabled) == 1)  # one run from start to stop
    # every logged telemetry frame equals the SIL's own state at its tick, bit for bit
    for name, frames in (("csv", _csv_frames(log)), ("mcap", _mcap_frames(log))):
        assert len(frames) > 200, f"{name}: only {len(frames)} telemetry frames logged"
        running = 0
        for f in frames:
            k = int(f["tick"]) - 1  # the firmware counts ticks from 1
            np.testing.assert_array_equal(np.asarray(f["x_hat"], dtype=np.int16),
                                          trace["x_hat_raw"][k], err_msg=f"{name} tick {k}")
            np.testing.assert_array_equal(np.asarray(f["u"], dtype=np.int16), trace["u_raw"][k])
            assert (f["flags"], f["fault"], f["period"]) == (
                trace["flags"][k], trace["fault"][k], trace["period"][k])
            running += f["flags"] & 1
        assert running > 50, f"{name}: no logged frame shows the firmware running"


def _csv_frames(log: Path) -> list[dict]:
    rows = read_csv_log(log.with_suffix(".csv")).rows
    return [r["data"] for r in rows if r["record"] == "frame" and r["type"] == "telemetry"]


def _mcap_frames(log: Path) -> list[dict]:
    mc = read_mcap_log(log.with_suffix(".mcap"))
    topics = {t for t, _, _ in mc.messages}
    name = next((t for t in topics if "telemetry" in t), None)
    assert name is not None, f"no telemetry topic in the MCAP log: {sorted(topics)}"
    msgs = mc.topic(name)
    return [m.get("data", m) for m in msgs]

