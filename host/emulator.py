"""A device emulator that speaks the protocol as the firmware does, built from the spec.

It is a test and benchmark fixture, not a simulation of the plant: its states and inputs are a
deterministic function of the tick, so a test can check the log value by value. It runs on a
thread and offers the board's end of a pseudo-terminal (the daemon opens the other end exactly
as it opens ``/dev/ttyACM0``, through a stable symlink that survives an unplug/replug) or of a
python-can bus. It answers every command as the firmware must (ack, pong, info), emits
telemetry at ``control_rate_hz / decimation`` on its own clock, and can be unplugged, replugged,
and told to corrupt its output.
"""

from __future__ import annotations

import contextlib
import errno
import os
import select
import sys
import threading
import time
import tty
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from host.codec import CobsDeframer, Frame, FrameDecoder, FrameEncoder, LinkCounters
from host.spec import Dims, ProtocolSpec, default_spec

__all__ = ["DeviceEmulator", "SentFrame", "daemon_argv", "telemetry_values"]

_RUNNING, _AUTO, _SAFE, _HEARTBEAT = 0x01, 0x02, 0x04, 0x08


def daemon_argv(port: str, log: Path | str, socket: Path | str,
                status_interval: float) -> list[str]:
    """``exo host run`` on ``port`` as a subprocess command line, for tests and benchmarks
    that need the daemon in a process of its own (kill -9, its CPU share)."""
    return [sys.executable, "-m", "designer.cli", "host", "run", "--port", port,
            "--log", str(log), "--socket", str(socket), "--status-interval",
            f"{status_interval:g}"]


def telemetry_values(tick: int, nx: int, nu: int, running: bool) -> tuple[list[int], list[int]]:
    """The emulator's x_hat and u at ``tick``: deterministic, signed, with zero bytes in them."""
    x = [((tick * 31 + i * 977) % 4001) - 2000 for i in range(nx)]
    u = [((tick * 7 + j * 131) % 501) - 250 for j in range(nu)] if running else [0] * nu
    return x, u


@dataclass
class SentFrame:
    """One frame the emulator sent: when (monotonic and wall clock), its seq, type and fields."""

    mono: float
    wall: float
    seq: int
    name: str
    fields: dict[str, Any] = field(default_factory=dict)


class DeviceEmulator:
    """A spec-driven stand-in for the firmware.

    Parameters
    ----------
    nx, nu, n_periods, control_rate_hz, decimation
        What the ``info`` frame announces and how often telemetry is sent.
    boot_info
        Send ``info`` once when (re)plugged, as the firmware does at boot.
    heartbeat_required
        Set flag bit 3 (the daemon then sends heartbeats).
    spec
        The protocol.
    """

    def __init__(
        self,
        nx: int = 32,
        nu: int = 8,
        n_periods: int = 4,
        control_rate_hz: int = 500,
        decimation: int = 5,
        boot_info: bool = True,
        heartbeat_required: bool = False,
        spec: ProtocolSpec | None = None,
    ) -> None:
        self.spec = spec or default_spec()
        self.dims = Dims(nx, nu)
        self.n_periods = n_periods
        self.rate = control_rate_hz
        self.decimation = decimation
        self.boot_info = boot_info
        self.heartbeat_required = heartbeat_required
        self.encoder = FrameEncoder("device_to_host", self.spec, self.dims)
        self.counters = LinkCounters()
        self.decoder = FrameDecoder("host_to_device", self.spec, counters=self.counters)
        self.design_hash = bytes(range(0xA0, 0xC0))
        self.fw_version = 0x0102
        self.tick = 0
        self.period = 0
        self.running = False
        self.auto = True
        self.fault = 0
        self.telemetry_enabled = True
        #: when False, commands are received (and recorded) but not answered
        self.answer_commands = True
        #: when False, ``get_info`` goes unanswered (a firmware still booting)
        self.answer_info = True
        self.sent: list[SentFrame] = []
        self.received: list[Frame] = []
        self.dropped_bytes = 0
        #: applied to the wire bytes of every frame sent on the pty (corruption tests)
        self.mangle: Callable[[bytes], bytes] | None = None
        self._lock = threading.Lock()
        self._send_lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._master: int | None = None
        self._slave: int | None = None
        self._deframer = CobsDeframer(self.counters, self.spec.max_frame_bytes)
        self._can: Any = None
        self.link_path: Path | None = None

    # ------------------------------------------------------------------ endpoints
    def start_pty(self, link_path: Path | str) -> str:
        """Create a pty, point the symlink ``link_path`` at its tty, start; returns the path."""
        self.link_path = Path(link_path)
        self._plug()
        self._start_thread()
        return str(self.link_path)

    def start_can(self, interface: str, channel: str) -> None:
        """Join a python-can bus as the device and start."""
        from host.can_link import CanTransport

        self._can = CanTransport(interface, channel, self.spec, self.counters, role="device")
        self._can.open()
        self._boot()
        self._start_thread()

    def _plug(self) -> None:
        master, slave = os.openpty()
        tty.setraw(slave)
        os.set_blocking(master, False)
        assert self.link_path is not None
        tmp = self.link_path.with_name(self.link_path.name + ".new")
        with contextlib.suppress(FileNotFoundError):
            tmp.unlink()
        tmp.symlink_to(os.ttyname(slave))
        tmp.replace(self.link_path)
        with self._lock:
            self._master, self._slave = master, slave
            self._deframer.reset()
        self._boot()

    def _boot(self) -> None:
        if self.boot_info:
            self.send_frame("info", self.info_fields())

    def unplug(self) -> None:
        """As if the USB cable were pulled: the tty disappears, the daemon's reads fail."""
        with self._lock:
            fds = (self._master, self._slave)
            self._master = self._slave = None
        if self.link_path is not None:
            with contextlib.suppress(FileNotFoundError):
                self.link_path.unlink()
        for fd in fds:
            if fd is not None:
                os.close(fd)

    def replug(self) -> None:
        """A new tty under the same symlink; sends ``info`` again if ``boot_info``."""
        self._plug()

    def close(self) -> None:
        """Stop the thread and release the pty or bus."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=5.0)
        self.unplug()
        if self._can is not None:
            self._can.close()

    def __enter__(self) -> DeviceEmulator:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    # ------------------------------------------------------------------ output
    def info_fields(self) -> dict[str, Any]:
        return {
            "design_hash": self.design_hash,
            "fw_version": self.fw_version,
            "table_crc": 0x1234ABCD,
            "nx": self.dims.nx,
            "nu": self.dims.nu,
            "n_periods": self.n_periods,
            "control_rate_hz": self.rate,
            "position_lsb": 1e-6,
            "velocity_lsb": 1e-5,
            "force_lsb": 0.01,
            "reset_cause": 1,
        }

    def send_frame(self, name: str, fields: dict[str, Any]) -> None:
        """Encode and send one frame now (also used by tests to send faults)."""
        with self._send_lock:
            ts = int(self.tick * 1_000_000 // self.rate)
            seq = self.encoder.seq
            raw = self.encoder.encode(name, fields, timestamp_us=ts)
            self.sent.append(SentFrame(time.monotonic(), time.time(), seq, name, fields))
            self._write_raw(raw)

    def write_bytes(self, data: bytes) -> None:
        """Put arbitrary bytes on the serial line (garbage for corruption tests)."""
        with self._lock:
            master = self._master
            if master is None:
                self.dropped_bytes += len(data)
                return
            try:
                n = os.write(master, data)
            except OSError as exc:
                if exc.errno not in (errno.EAGAIN, errno.EIO):
                    raise
                n = 0
            self.dropped_bytes += len(data) - n

    def write_all(self, data: bytes, timeout: float = 60.0) -> None:
        """Put every byte of a bulk stream on the line, waiting for the reader (tests).

        Unlike :meth:`write_bytes` nothing is dropped; silence the emulator first
        (``telemetry_enabled``, ``answer_commands``) so that no frame is cut by its own output.
        """
        view = memoryview(data)
        deadline = time.monotonic() + timeout
        while view:
            with self._lock:
                master = self._master
            if master is None or time.monotonic() > deadline:
                raise TimeoutError(f"{len(view)} bytes not written")
            select.select([], [master], [], 0.2)
            try:
                n = os.write(master, view[:4096])
            except BlockingIOError:
                continue
            view = view[n:]

    def _write_raw(self, raw: bytes) -> None:
        if self._can is not None:
            self._can.send(raw)
            return
        wire = FrameEncoder.cobs(raw)
        if self.mangle is not None:
            wire = self.mangle(wire)
        self.write_bytes(wire)

    def _telemetry(self) -> None:
        x, u = telemetry_values(self.tick, self.dims.nx, self.dims.nu, self.running)
        flags = (_RUNNING if self.running else _SAFE) | (_AUTO if self.auto else 0)
        if self.heartbeat_required:
            flags |= _HEARTBEAT
        self.send_frame(
            "telemetry",
            {
                "tick": self.tick,
                "period": self.period,
                "flags": flags,
                "active_mask": (0xFF >> self.period) if self.running else 0,
                "fault": self.fault,
                "x_hat": x,
                "u": u,
            },
        )

    # ------------------------------------------------------------------ input
    def _handle(self, frame: Frame) -> None:
        self.received.append(frame)
        results = self.spec.results
        name, f = frame.name, frame.fields
        if not self.answer_commands or (name == "get_info" and not self.answer_info):
            return
        if name == "ping":
            self.send_frame("pong", {"token": f["token"]})
            return
        if name == "get_info":
            self.send_frame("info", self.info_fields())
            return
        result = results["ok"]
        if name == "start":
            if self.fault:
                result = results["refused_in_fault"]
            else:
                self.running = True
        elif name == "stop":
            self.running = False
            self.fault = 0
        elif name == "select_period":
            if f["period"] < self.n_periods:
                self.period, self.auto = int(f["period"]), False
            else:
                result = results["bad_argument"]
        elif name == "auto_rotation":
            self.auto = bool(f["enable"])
        elif name == "set_decimation":
            if f["decimation"] >= 1:
                self.decimation = int(f["decimation"])
            else:
                result = results["bad_argument"]
        self.send_frame(
            "ack", {"command_type": frame.type_id, "command_seq": frame.seq, "result": result}
        )

    def _receive(self, timeout: float) -> list[bytes]:
        if self._can is not None:
            return list(self._can.receive(timeout))
        with self._lock:
            master = self._master
        if master is None:
            self._stop.wait(timeout)
            return []
        try:
            ready, _, _ = select.select([master], [], [], timeout)
            data = os.read(master, 65536) if ready else b""
        except OSError:
            # EIO while nobody holds the tty open, or EBADF after an unplug: no input
            self._stop.wait(timeout)
            return []
        return self._deframer.feed(data) if data else []

    # ------------------------------------------------------------------ clock
    def _start_thread(self) -> None:
        self._thread = threading.Thread(target=self._run, name="exo-emulator", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        next_t = time.monotonic()
        while not self._stop.is_set():
            for raw in self._receive(max(0.0, next_t - time.monotonic())):
                frame = self.decoder.decode(raw, time.time())
                if frame is not None:
                    self._handle(frame)
            now = time.monotonic()
            if now - next_t > 1.0:  # we were starved: do not burst a second of telemetry
                next_t = now
            while now >= next_t:
                self.tick += self.decimation
                if self.auto and self.running and self.tick % (self.rate * 2) < self.decimation:
                    self.period = (self.period + 1) % self.n_periods
                if self.telemetry_enabled:
                    self._telemetry()
                next_t += self.decimation / self.rate
