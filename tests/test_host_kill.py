"""The daemon as a subprocess: kill -9 loses at most the last second and leaves readable logs."""

from __future__ import annotations

import os
import shutil
import signal
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import pytest
from mcap.reader import make_reader

from host.control import request
from host.emulator import DeviceEmulator, daemon_argv
from host.logread import read_csv_log, read_mcap_log

ROOT = Path(__file__).resolve().parent.parent


@pytest.fixture
def short_tmp() -> Iterator[Path]:
    path = Path(tempfile.mkdtemp(prefix="exok-"))
    yield path
    shutil.rmtree(path, ignore_errors=True)


def _spawn(port: str, log: Path, sock: Path) -> subprocess.Popen[str]:
    return subprocess.Popen(
        daemon_argv(port, log, sock, 0.5),
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )


def _wait_socket(sock: Path, proc: subprocess.Popen[str], timeout: float = 15.0) -> None:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise AssertionError(f"daemon exited: {proc.communicate()}")
        try:
            if request(sock, {"op": "status"}, timeout=1.0)["status"]["info"]:
                return
        except (OSError, ValueError):
            pass
        time.sleep(0.05)
    raise AssertionError("daemon did not come up")


def test_kill_9_loses_at_most_the_last_second(short_tmp):
    log, sock = short_tmp / "run", short_tmp / "h.sock"
    with DeviceEmulator() as emu:
        port = emu.start_pty(short_tmp / "tty")
        proc = _spawn(port, log, sock)
        try:
            _wait_socket(sock, proc)
            assert request(sock, {"op": "send", "command": "start"})["ok"]
            time.sleep(2.3)
            t_kill = time.time()
            os.kill(proc.pid, signal.SIGKILL)
            proc.wait(timeout=10)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=10)
            proc.stdout.close()  # type: ignore[union-attr]
            proc.stderr.close()  # type: ignore[union-attr]
        sent = [f for f in emu.sent if f.name == "telemetry"]
    assert proc.returncode == -signal.SIGKILL
    csv_log = read_csv_log(log.with_suffix(".csv"))
    mcap_log = read_mcap_log(log.with_suffix(".mcap"))
    assert not mcap_log.complete  # no summary: read by sequential recovery
    csv_tel = [r for r in csv_log.rows if r["type"] == "telemetry"]
    mcap_tel = mcap_log.topic("/exo/telemetry")
    assert csv_tel and mcap_tel
    by_seq = {f.seq: f for f in sent}
    for rows, seqs in (
        (csv_tel, [r["seq"] for r in csv_tel]),
        (mcap_tel, [m["seq"] for m in mcap_tel]),
    ):
        # every logged record is whole and is exactly what was sent
        order = [f.seq for f in sent]
        start = order.index(seqs[0])
        assert seqs == order[start : start + len(seqs)]
        for r in rows:
            x = r["data"]["x_hat"] if "data" in r else r["x_hat"]
            assert x == by_seq[r["seq"]].fields["x_hat"]
        # nothing sent more than 1 s before the kill is missing
        missing = [f for f in sent if f.seq > seqs[-1] and f.wall < t_kill]
        oldest = min((t_kill - f.wall for f in missing), default=0.0)
        newest_missing_age = max((t_kill - f.wall for f in missing), default=0.0)
        assert newest_missing_age <= 1.0, (len(missing), oldest, newest_missing_age)
        print(
            f"kill -9: {len(seqs)} telemetry records kept, {len(missing)} lost, "
            f"oldest lost sent {newest_missing_age * 1e3:.0f} ms before the kill"
        )
    print(f"csv torn tail: {csv_log.torn_tail}; mcap stopped at: {mcap_log.error}")


def test_sigterm_closes_cleanly_with_indexed_mcap_and_status_lines(short_tmp):
    log, sock = short_tmp / "run", short_tmp / "h.sock"
    with DeviceEmulator() as emu:
        port = emu.start_pty(short_tmp / "tty")
        proc = _spawn(port, log, sock)
        try:
            _wait_socket(sock, proc)
            time.sleep(1.2)
            proc.send_signal(signal.SIGTERM)
            out, err = proc.communicate(timeout=10)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate(timeout=10)
    assert proc.returncode == 0, err
    assert "Traceback" not in err
    lines = [x for x in out.splitlines() if x.startswith("exo host: t=")]
    assert len(lines) >= 2 and "link=UP" in lines[-1] and "lost=0" in lines[-1]
    with open(log.with_suffix(".mcap"), "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        topics = {ch.topic for ch in summary.channels.values()}
        assert "/exo/telemetry" in topics
        n = sum(1 for _ in reader.iter_messages(topics=["/exo/telemetry"]))
    assert n == sum(
        1 for r in read_csv_log(log.with_suffix(".csv")).rows if r["type"] == "telemetry"
    )
    assert not sock.exists()


def test_readers_recover_any_truncation(short_tmp):
    """Cut a finished log at every kind of offset: the readers return a prefix, never raise."""
    log, sock = short_tmp / "run", short_tmp / "h.sock"
    with DeviceEmulator() as emu:
        port = emu.start_pty(short_tmp / "tty")
        from host.codec import LinkCounters
        from host.daemon import Daemon
        from host.serial_link import SerialTransport
        from host.spec import default_spec

        d = Daemon(SerialTransport(port, 1_000_000, default_spec(), LinkCounters()), sock, log)
        d.start()
        time.sleep(0.8)
        d.stop()
    full = read_mcap_log(log.with_suffix(".mcap"))
    data = log.with_suffix(".mcap").read_bytes()
    text = log.with_suffix(".csv").read_bytes()
    cut = short_tmp / "cut.mcap"
    cut_csv = short_tmp / "cut.csv"
    for frac in (0.1, 0.33, 0.5, 0.77, 0.9, 0.999):
        cut.write_bytes(data[: int(len(data) * frac)])
        part = read_mcap_log(cut)
        assert part.messages == full.messages[: len(part.messages)] and not part.complete
        cut_csv.write_bytes(text[: int(len(text) * frac)])
        rows = read_csv_log(cut_csv)
        assert rows.torn_tail == (not text[: int(len(text) * frac)].endswith(b"\n"))


def test_live_view_on_a_terminal(short_tmp):
    """stdout a terminal: the daemon redraws a live screen (states, inputs, rates, counters)."""
    import pty as pty_mod
    import select

    sock = short_tmp / "h.sock"
    with DeviceEmulator() as emu:
        port = emu.start_pty(short_tmp / "tty")
        master, slave = pty_mod.openpty()
        proc = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "designer.cli",
                "host",
                "run",
                "--port",
                port,
                "--socket",
                str(sock),
            ],
            cwd=ROOT,
            stdout=slave,
            stderr=subprocess.PIPE,
            stdin=subprocess.DEVNULL,
        )
        os.close(slave)
        screen = b""
        try:
            _wait_socket(sock, proc)
            assert request(sock, {"op": "send", "command": "start"})["ok"]
            deadline = time.monotonic() + 10
            while time.monotonic() < deadline and screen.count(b"\x1b[H\x1b[J") < 6:
                ready, _, _ = select.select([master], [], [], 0.2)
                if ready:
                    screen += os.read(master, 65536)
            proc.send_signal(signal.SIGTERM)
            proc.wait(timeout=10)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.wait(timeout=10)
            proc.stderr.close()  # type: ignore[union-attr]
            os.close(master)
    last = screen.split(b"\x1b[H\x1b[J")[-2].decode()
    for text in (
        "link      UP",
        "design    a0a1a2a3",
        "flags running,auto",
        "positions (mm)",
        "forces (N)",
        "rejected  crc 0",
        "frames/s",
    ):
        assert text in last, (text, last)
    assert proc.returncode == 0
