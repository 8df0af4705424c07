"""The daemon in-process against the spec-driven device emulator on a real pseudo-terminal."""

from __future__ import annotations

import io
import json
import os
import shutil
import tempfile
import time
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest
import serial

from designer.cli import main
from host.codec import LinkCounters
from host.daemon import Daemon, DaemonOptions
from host.emulator import DeviceEmulator, telemetry_values
from host.logread import read_csv_log, read_mcap_log
from host.serial_link import SerialTransport
from host.spec import default_spec
from host.view import LineView, TtyView, make_view, render_screen

SPEC = default_spec()


def wait_for(cond: Callable[[], bool], timeout: float = 5.0) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if cond():
            return True
        time.sleep(0.02)
    return cond()


class Rig:
    """An emulator on a pty and a daemon on it, both torn down by the fixture."""

    def __init__(self, tmp: Path, emu: DeviceEmulator, **opts: object) -> None:
        self.tmp = tmp
        self.emu = emu
        self.port = emu.start_pty(tmp / "ttyEXO")
        self.sock = tmp / "h.sock"
        self.log = tmp / "run"
        self.view_out = io.StringIO()
        self.daemon = Daemon(
            SerialTransport(self.port, 1_000_000, SPEC, LinkCounters()),
            self.sock,
            self.log,
            LineView(self.view_out),
            DaemonOptions(**opts),  # type: ignore[arg-type]
        )
        self.daemon.start()

    def cli(self, *args: str) -> int:
        return main(["host", *args, "--socket", str(self.sock)])

    def close(self) -> None:
        self.daemon.stop()
        self.emu.close()


@pytest.fixture
def short_tmp() -> Iterator[Path]:
    """A short directory (Unix socket paths are limited to 107 bytes)."""
    path = Path(tempfile.mkdtemp(prefix="exoh-"))
    yield path
    shutil.rmtree(path, ignore_errors=True)


@pytest.fixture
def rig_factory(short_tmp: Path) -> Iterator[Callable[..., Rig]]:
    rigs: list[Rig] = []

    def make(emu: DeviceEmulator | None = None, **opts: object) -> Rig:
        rig = Rig(short_tmp, emu or DeviceEmulator(), **opts)
        rigs.append(rig)
        return rig

    yield make
    for rig in rigs:
        rig.close()


def test_commands_reach_the_firmware_and_report_its_answer(rig_factory, capsys):
    rig = rig_factory()
    emu = rig.emu
    assert wait_for(lambda: rig.daemon.info is not None)
    assert rig.cli("send", "start") == 0 and emu.running
    assert "start: ok" in capsys.readouterr().out
    assert rig.cli("send", "period", "2") == 0 and (emu.period, emu.auto) == (2, False)
    assert rig.cli("send", "auto") == 0 and emu.auto
    assert rig.cli("send", "hold") == 0 and not emu.auto
    assert rig.cli("send", "decimation", "10") == 0 and emu.decimation == 10
    assert rig.cli("send", "ping") == 0 and "pong token" in capsys.readouterr().out
    assert wait_for(lambda: rig.daemon.telemetry.fields["period"] == 2)
    assert rig.cli("send", "stop") == 0 and not emu.running
    # the daemon's user errors: exit 2 and a message, no traceback
    assert rig.cli("send", "period", "9") == 2
    err = capsys.readouterr().err
    assert err.startswith("exo host: error: period 9 does not exist")
    assert "periods 0..3" in err and "Traceback" not in err
    assert rig.cli("send", "period") == 2 and "needs a number" in capsys.readouterr().err
    assert rig.cli("send", "start", "3") == 2
    # the firmware refuses: exit 1 and its reason
    emu.fault = 0x0001
    assert rig.cli("send", "start") == 1 and "refused_in_fault" in capsys.readouterr().err
    # the firmware is silent: exit 1 after the reply timeout
    emu.answer_commands = False
    t0 = time.monotonic()
    assert rig.cli("send", "ping") == 1
    assert 0.9 < time.monotonic() - t0 < 3.0 and "no answer" in capsys.readouterr().err
    sent = [f.name for f in emu.received]
    for name in ("start", "select_period", "auto_rotation", "set_decimation", "ping", "stop"):
        assert name in sent


def test_info_through_the_daemon_and_directly(rig_factory, short_tmp, capsys):
    rig = rig_factory()
    assert rig.cli("info") == 0
    out = capsys.readouterr().out
    assert rig.emu.design_hash.hex() in out and "firmware         1.2" in out
    assert rig.cli("status", "--json") == 0
    status = json.loads(capsys.readouterr().out)
    assert status["link_up"] and status["info"]["nx"] == 32
    assert wait_for(lambda: rig.daemon.rates.get("telemetry", 0) > 50)
    assert rig.cli("status") == 0
    line = capsys.readouterr().out
    assert line.startswith("exo host: t=") and "link=UP" in line
    assert 60 < float(line.split("telemetry=")[1].split("/s")[0]) < 140
    # no daemon: a clear error, exit 2
    assert main(["host", "info", "--socket", str(short_tmp / "none.sock")]) == 2
    assert "no exo host daemon answers" in capsys.readouterr().err
    # directly on a port, with no daemon
    with DeviceEmulator(nx=6, nu=2) as emu:
        port = emu.start_pty(short_tmp / "ttyB")
        assert main(["host", "info", "--port", port, "--json"]) == 0
        fields = json.loads(capsys.readouterr().out)
        assert (fields["nx"], fields["nu"], fields["design_hash"]) == (6, 2, emu.design_hash.hex())


def test_log_holds_every_frame_as_sent(rig_factory):
    rig = rig_factory()
    rig.cli("send", "start")
    assert wait_for(lambda: rig.daemon.type_counts.get("telemetry", 0) >= 60)
    rig.close()
    sent = {f.seq: f for f in rig.emu.sent}
    csv_log = read_csv_log(rig.log.with_suffix(".csv"))
    mcap_log = read_mcap_log(rig.log.with_suffix(".mcap"))
    assert not csv_log.torn_tail and mcap_log.complete and mcap_log.error is None
    frames = [r for r in csv_log.rows if r["record"] == "frame"]
    tel = [r for r in frames if r["type"] == "telemetry"]
    assert len(tel) >= 60
    for row in frames:
        src = sent[row["seq"]]
        assert row["type"] == src.name
        if src.name == "telemetry":
            x, u = telemetry_values(src.fields["tick"], 32, 8, bool(src.fields["flags"] & 1))
            assert row["data"]["x_hat"] == x == src.fields["x_hat"]
            assert row["data"]["u"] == u
    # the same frames, in the same order, in the MCAP file, with the host receive time
    mcap_tel = mcap_log.topic("/exo/telemetry")
    assert [m["seq"] for m in mcap_tel] == [r["seq"] for r in tel]
    assert [m["x_hat"] for m in mcap_tel] == [r["data"]["x_hat"] for r in tel]
    assert [m["host_time_s"] for m in mcap_tel] == pytest.approx([r["host_time_s"] for r in tel])
    # receive times are real and increasing; seqs have no gaps
    times = [r["host_time_s"] for r in frames]
    assert times == sorted(times) and abs(times[-1] - time.time()) < 30
    seqs = [r["seq"] for r in frames]
    assert seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    topics = {t for t, _, _ in mcap_log.messages}
    assert {"/exo/telemetry", "/exo/info", "/exo/ack", "/exo/event", "/exo/stats"} <= topics


def test_unplug_replug_keeps_running_and_records_the_gap(rig_factory, capsys):
    rig = rig_factory(view_interval=0.1, retry_min=0.05, retry_max=0.2)
    d = rig.daemon
    assert wait_for(lambda: d.type_counts.get("telemetry", 0) >= 10)
    rig.emu.unplug()
    assert wait_for(lambda: not d.up)
    time.sleep(0.6)
    assert rig.cli("send", "start") == 1 and "link is down" in capsys.readouterr().err
    assert "link=DOWN" in rig.view_out.getvalue()
    rig.emu.replug()
    assert wait_for(lambda: d.up and d.info is not None)
    before = d.type_counts["telemetry"]
    assert wait_for(lambda: d.type_counts["telemetry"] >= before + 10)
    assert rig.cli("send", "start") == 0 and rig.emu.running
    rig.close()
    rows = read_csv_log(rig.log.with_suffix(".csv")).rows
    events = [r for r in rows if r["record"] == "event" and r["type"] != "stats"]
    names = [e["type"] for e in events]
    assert names[:2] == ["daemon_start", "link_up"]
    down, up = names.index("link_down"), names.index("link_up", 2)
    assert down < up
    gap = events[up]["data"]["gap_s"]
    assert 0.5 < gap < 3.0
    tel_times = [r["host_time_s"] for r in rows if r["type"] == "telemetry"]
    assert any(t > events[up]["host_time_s"] for t in tel_times)  # logging resumed, same file
    assert d.counters.lost == 0 and d.reconnects == 1
    assert read_mcap_log(rig.log.with_suffix(".mcap")).complete


def test_telemetry_before_info_is_held_and_logged_once_info_arrives(rig_factory):
    emu = DeviceEmulator(boot_info=False)
    emu.answer_info = False
    rig = rig_factory(emu, pending_limit=20, info_retry=0.1)
    d = rig.daemon
    assert wait_for(lambda: len(d._held) == 20 and d.type_counts == {})
    assert wait_for(lambda: sum(1 for f in emu.received if f.name == "get_info") >= 3)
    time.sleep(0.2)  # more telemetry: the oldest held frames overflow to undecoded records
    emu.answer_info = True
    assert wait_for(lambda: d.info is not None and d.type_counts.get("telemetry", 0) >= 20)
    rig.close()
    rows = read_csv_log(rig.log.with_suffix(".csv")).rows
    undecoded = [r for r in rows if r["type"] == "telemetry_undecoded"]
    decoded = [r for r in rows if r["type"] == "telemetry"]
    assert undecoded, "the held queue should have overflowed"
    logged = [r["data"]["seq"] for r in undecoded] + [r["seq"] for r in decoded]
    sent = [f.seq for f in emu.sent if f.name == "telemetry"]
    start = sent.index(logged[0])  # (what the board sent before the port was opened is gone)
    assert logged == sent[start : start + len(logged)]  # nothing lost since, in order
    first = sent.index(undecoded[0]["data"]["seq"])
    raw = bytes.fromhex(undecoded[0]["data"]["payload_hex"])
    assert (
        len(raw) == 10 + 2 * 40
        and undecoded[0]["data"]["fields"]["tick"]
        == emu.sent[[f.seq for f in emu.sent].index(sent[first])].fields["tick"]
    )


def test_corrupted_stream_is_counted_and_never_logged(rig_factory):
    emu = DeviceEmulator()
    count = {"n": 0, "mangled": set()}

    def mangle(wire: bytes) -> bytes:
        count["n"] += 1
        if count["n"] % 3:
            return wire
        count["mangled"].add(emu.encoder.seq - 1)
        bad = bytearray(wire)
        i = count["n"] % (len(bad) - 1)
        bad[i] ^= 0x02 if bad[i] == 0x01 else 0x01  # never creates a 0x00: one piece each
        return bytes(bad)

    emu.mangle = mangle
    rig = rig_factory(emu)
    d = rig.daemon
    assert wait_for(lambda: d.counters.rejected >= 30, timeout=10)
    emu.write_bytes(b"\x00" + os.urandom(50).replace(b"\x00", b"\x07") + b"\x00")
    emu.mangle = None
    assert wait_for(lambda: d.counters.rejected >= 31 and d.type_counts.get("telemetry", 0) > 60)
    rig.close()
    c = d.counters
    logged = {
        r["seq"] for r in read_csv_log(rig.log.with_suffix(".csv")).rows if r["record"] == "frame"
    }
    assert not logged & count["mangled"]
    # frames sent before the daemon opened the port never reached it
    seen = {s for s in count["mangled"] if s > min(logged)}
    assert c.rejected == len(seen) + 1  # + the garbage piece
    assert c.lost == len(seen) and c.seq_restart == 0
    assert d.internal_errors == 0


def test_heartbeat_sent_when_the_design_requires_it(rig_factory):
    rig = rig_factory(DeviceEmulator(heartbeat_required=True), heartbeat_interval=0.05)
    assert wait_for(lambda: sum(f.name == "heartbeat" for f in rig.emu.received) >= 5)


def test_wrong_busy_and_non_serial_ports_exit_2(short_tmp, capsys):
    sock = str(short_tmp / "s.sock")
    assert main(["host", "run", "--port", "/dev/exo-no-such-tty", "--socket", sock]) == 2
    err = capsys.readouterr().err
    assert "does not exist" in err and "Traceback" not in err
    (short_tmp / "file").write_text("x")
    assert main(["host", "run", "--port", str(short_tmp / "file"), "--socket", sock]) == 2
    assert "not a serial port" in capsys.readouterr().err
    with DeviceEmulator() as emu:
        port = emu.start_pty(short_tmp / "ttyC")
        holder = serial.Serial(port, exclusive=True)
        try:
            assert main(["host", "run", "--port", port, "--socket", sock]) == 2
            assert "is busy" in capsys.readouterr().err
        finally:
            holder.close()
    assert not Path(sock).exists()


def test_second_daemon_and_existing_log_exit_2(rig_factory, short_tmp, capsys):
    rig = rig_factory()
    other = DeviceEmulator()
    try:
        port = other.start_pty(short_tmp / "ttyD")
        assert main(["host", "run", "--port", port, "--socket", str(rig.sock)]) == 2
        assert "already runs" in capsys.readouterr().err
        assert main(["host", "run", "--port", rig.port, "--socket", str(short_tmp / "x.sock")]) == 2
        assert "is busy" in capsys.readouterr().err
        assert (
            main(
                [
                    "host",
                    "run",
                    "--port",
                    port,
                    "--socket",
                    str(short_tmp / "y.sock"),
                    "--log",
                    str(rig.log),
                ]
            )
            == 2
        )
        assert "already exists" in capsys.readouterr().err
    finally:
        other.close()
    assert rig.cli("send", "ping") == 0  # the first daemon is unharmed


def test_views_show_states_inputs_rates_and_counters(rig_factory):
    rig = rig_factory(view_interval=0.1)
    rig.cli("send", "start")
    assert wait_for(lambda: rig.daemon.type_counts.get("telemetry", 0) >= 30)
    snap1 = rig.daemon.snapshot()
    time.sleep(0.3)
    snap2 = rig.daemon.snapshot()
    tty = io.StringIO()
    view = TtyView(tty)
    view.update(snap1)
    view.update(snap2)
    screen = tty.getvalue().split("\x1b[H\x1b[J")[-1]
    assert screen == render_screen(snap2, view_rates(snap1, snap2))
    for text in (
        "positions (mm)",
        "velocities (mm/s)",
        "forces (N)",
        "rejected  crc 0",
        "link      UP",
        "flags running,auto",
        "telemetry every 10.00 ms",
    ):
        assert text in screen, text
    rate = float(screen.split(" frames/s")[0].split()[-1])
    assert 60 < rate < 140  # 500 Hz / 5
    lines = rig.view_out.getvalue().splitlines()
    assert lines and all(line.startswith("exo host: t=") for line in lines)
    with open(os.devnull, "w") as plain:
        assert isinstance(make_view(plain), LineView)
    master, slave = os.openpty()
    with os.fdopen(slave, "w") as term:
        assert isinstance(make_view(term), TtyView)
    os.close(master)


def view_rates(a: dict, b: dict) -> dict:
    from host.view import rates

    return rates(a, b)


def test_a_failure_inside_the_loop_is_recorded_and_the_daemon_carries_on(rig_factory, monkeypatch):
    rig = rig_factory()
    d = rig.daemon
    assert wait_for(lambda: d.type_counts.get("telemetry", 0) >= 5)
    original = d._record
    calls = {"n": 0}

    def flaky(frame):
        calls["n"] += 1
        if calls["n"] == 3:
            raise RuntimeError("injected")
        original(frame)

    monkeypatch.setattr(d, "_record", flaky)
    assert wait_for(lambda: calls["n"] > 20)
    assert d.internal_errors == 1 and rig.cli("send", "ping") == 0
    rig.close()
    errors = [r for r in read_csv_log(rig.log.with_suffix(".csv")).rows if r["type"] == "error"]
    assert len(errors) == 1 and "injected" in errors[0]["data"]["error"]


def test_bulk_corrupted_stream_through_the_daemon(rig_factory):
    """16,000 frames, half of them damaged, through the pty into the running daemon and its log."""
    import random

    from test_host_codec import corrupted_stream, sample_fields

    from host.codec import FrameEncoder
    from host.spec import Dims

    emu = DeviceEmulator(boot_info=False)
    emu.telemetry_enabled = False
    emu.answer_commands = False
    rig = rig_factory(emu)
    d = rig.daemon
    info = FrameEncoder("device_to_host", SPEC, Dims(32, 8)).encode(
        "info", sample_fields("info"), seq=0
    )
    stream = corrupted_stream(16_000, random.Random(5), first_seq=1)
    wire = FrameEncoder.cobs(info) + stream.wire
    emu.write_all(wire)
    assert wait_for(lambda: d.counters.rx_bytes >= len(wire), timeout=60)
    assert wait_for(lambda: d.counters.accepted == 1 + len(stream.clean))
    rig.close()
    c = d.counters
    assert c.rejected == stream.bad_pieces and c.lost == stream.n_corrupt
    assert (c.version, c.unknown_type) == (
        stream.expected["version"],
        stream.expected["unknown_type"],
    )
    assert d.internal_errors == 0
    layout = SPEC.by_name("telemetry").layout(Dims(32, 8))
    logged = [
        (r["seq"], layout.pack(r["data"]))
        for r in read_csv_log(rig.log.with_suffix(".csv")).rows
        if r["type"] == "telemetry"
    ]
    assert logged == stream.clean


def test_a_full_disk_mid_run_is_reported_and_loses_no_frame(rig_factory, monkeypatch, capsys):
    """ENOSPC while recording: the daemon says so at once (stderr, the status), keeps the
    frames in memory, and once the disk has room every frame sent is in both files."""
    import errno
    import os

    from host import logger as logger_mod

    real_write = os.write
    full = {"on": False}
    log_fds: set[int] = set()

    def write(fd: int, data) -> int:  # the log's files only: the pty and socket still work
        if full["on"] and fd in log_fds:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real_write(fd, data)

    monkeypatch.setattr(logger_mod.os, "write", write)
    rig = rig_factory()
    log_fds.update({rig.daemon.log._csv_file._fd, rig.daemon.log._mcap_file._fd})
    rig.cli("send", "start")
    assert wait_for(lambda: rig.daemon.type_counts.get("telemetry", 0) >= 20)
    full["on"] = True
    assert wait_for(lambda: rig.daemon.snapshot()["log_write_error"] is not None)
    n = rig.daemon.type_counts.get("telemetry", 0)
    assert wait_for(lambda: rig.daemon.type_counts.get("telemetry", 0) >= n + 30)
    full["on"] = False
    assert wait_for(lambda: rig.daemon.snapshot()["log_write_error"] is None)
    rig.close()
    err = capsys.readouterr().err
    assert "No space left on device" in err and "held in memory" in err
    assert "written again; nothing was lost" in err
    csv_log = read_csv_log(rig.log.with_suffix(".csv"))
    mcap_log = read_mcap_log(rig.log.with_suffix(".mcap"))
    assert not csv_log.torn_tail and mcap_log.complete
    tel_seqs = [r["seq"] for r in csv_log.rows if r["type"] == "telemetry"]
    sent_tel = [f.seq for f in rig.emu.sent if f.name == "telemetry"]
    # every telemetry frame the daemon accepted, in order, none lost across the full disk
    i0 = sent_tel.index(tel_seqs[0])
    assert tel_seqs == sent_tel[i0:i0 + len(tel_seqs)] and len(tel_seqs) >= n + 30
    assert len(tel_seqs) == rig.daemon.type_counts["telemetry"]
    assert [m["seq"] for m in mcap_log.topic("/exo/telemetry")] == tel_seqs
    events = [r["type"] for r in csv_log.rows if r["record"] == "event"]
    assert "log_write_failing" in events and "log_write_ok" in events


def test_closing_the_port_leaves_dtr_up_so_the_next_open_does_not_reset_the_board(short_tmp):
    """HUPCL cleared on the board's tty: the Mega's auto-reset fires on DTR's assertion, and
    with Linux's default HUPCL every close dropped DTR, so every later open (a daemon
    restart, `exo host info`) reset the running controller."""
    import termios

    from host.serial_link import open_serial

    emu = DeviceEmulator()
    port = emu.start_pty(short_tmp / "ttyEXO")
    try:
        fd = os.open(port, os.O_RDWR | os.O_NOCTTY)
        try:
            attrs = termios.tcgetattr(fd)
            attrs[2] |= termios.HUPCL
            termios.tcsetattr(fd, termios.TCSANOW, attrs)
            ser = open_serial(port, 1_000_000)
            ser.close()
            assert not termios.tcgetattr(fd)[2] & termios.HUPCL
        finally:
            os.close(fd)
    finally:
        emu.close()
