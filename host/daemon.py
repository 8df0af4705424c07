"""The host daemon: one board, one link, one recording, a control socket and a live view.

One thread (the loop in :meth:`Daemon.serve`) owns the link, the decoder and the log; the
control socket's threads only hand requests to it through a queue and wait for the answer, so
nothing in the data path is shared between threads.

What the loop guarantees a lab:

* every accepted frame is logged with its host receive time, in receive order;
* telemetry that arrives before the design's NX/NU are known (no ``info`` yet) is held, up to
  ``pending_limit`` frames, and logged decoded once ``info`` arrives (``get_info`` is sent on
  connect and every ``info_retry`` s until then); beyond the limit, the oldest held frame is
  logged undecoded (``telemetry_undecoded`` event, payload in hex), so nothing is dropped;
* a link that fails after it was open (board unplugged) is closed, recorded (``link_down``),
  and reopened with exponential backoff (``retry_min`` doubling to ``retry_max``); on success
  ``link_up`` records the gap in seconds, sequence tracking restarts (the frames missed during
  the gap are a time gap, not counted as ``lost``) and NX/NU are learnt again from the board;
* a frame that breaks the loop's own handling is recorded as an ``error`` event and counted,
  and the loop carries on.
"""

from __future__ import annotations

import queue
import random
import sys
import threading
import time
import traceback
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from host.codec import Frame, FrameDecoder, FrameEncoder
from host.control import ControlServer
from host.errors import LinkError, LinkLost
from host.logger import FrameLog, to_jsonable
from host.spec import ProtocolSpec, default_spec
from host.transport import Transport

__all__ = ["COMMANDS", "Daemon", "DaemonOptions"]

#: ``exo host send`` commands: name -> (frame, argument field or None, fixed fields)
COMMANDS: dict[str, tuple[str, str | None, dict[str, int]]] = {
    "start": ("start", None, {}),
    "stop": ("stop", None, {}),
    "period": ("select_period", "period", {}),
    "auto": ("auto_rotation", None, {"enable": 1}),
    "hold": ("auto_rotation", None, {"enable": 0}),
    "ping": ("ping", None, {}),
    "decimation": ("set_decimation", "decimation", {}),
}

_FLAG_HEARTBEAT = 0x08


@dataclass
class DaemonOptions:
    """Timing of the loop; the defaults are what ``exo host run`` uses."""

    reply_timeout: float = 1.0
    poll: float = 0.02
    retry_min: float = 0.1
    retry_max: float = 2.0
    info_retry: float = 0.5
    heartbeat_interval: float = 0.1
    stats_interval: float = 1.0
    view_interval: float = 2.0
    pending_limit: int = 2048


@dataclass
class _Request:
    body: dict[str, Any]
    done: threading.Event = field(default_factory=threading.Event)
    reply: dict[str, Any] | None = None


@dataclass
class _Pending:
    request: _Request
    match: Callable[[Frame], bool]
    deadline: float
    sent: float
    command: str


class Daemon:
    """Runs the link, the log, the control socket and the view.

    Parameters
    ----------
    transport
        The (not yet opened) link; see :func:`host.transport.make_transport`.
    socket_path
        The control socket; ``None`` serves none (a daemon used only to record).
    log
        The ``--log`` base path, or ``None`` not to record.
    view
        Receives a status snapshot every ``options.view_interval`` s (``update(snapshot)``).
    options
        Loop timing.
    spec
        The protocol.

    Examples
    --------
    In-process, as the tests run it::

        d = Daemon(make_transport(spec, counters, port="/dev/ttyACM0"), sock, "run1", None)
        d.start()          # opens everything, then serves on a thread
        ...
        d.stop()           # clean shutdown: the MCAP summary is written
    """

    def __init__(
        self,
        transport: Transport,
        socket_path: Path | str | None,
        log: Path | str | None,
        view: Any | None = None,
        options: DaemonOptions | None = None,
        spec: ProtocolSpec | None = None,
    ) -> None:
        self.spec = spec or default_spec()
        self.transport = transport
        self.counters = transport.counters
        self.decoder = FrameDecoder("device_to_host", self.spec, counters=self.counters)
        self.encoder = FrameEncoder("host_to_device", self.spec)
        self.options = options or DaemonOptions()
        self.socket_path = Path(socket_path) if socket_path is not None else None
        self.log_base = log
        self.view = view
        self.log: FrameLog | None = None
        self.server: ControlServer | None = None
        self._requests: queue.Queue[_Request] = queue.Queue()
        self._pending: list[_Pending] = []
        self._held: deque[Frame] = deque()
        self.up = False
        self.info: dict[str, Any] | None = None
        self.telemetry: Frame | None = None
        self.type_counts: dict[str, int] = {}
        self.reconnects = 0
        self.retry_attempts = 0
        self.down_since: float | None = None
        self.down_reason = ""
        self.internal_errors = 0
        self.last_fault: dict[str, Any] | None = None
        self.telemetry_dt_us: float | None = None
        self.started = time.time()
        self._next_retry = 0.0
        self._backoff = self.options.retry_min
        self._last_info_req = -1e9
        self._last_heartbeat = -1e9
        self._last_stats = time.monotonic()
        #: frames/s per type (and ``rx_bytes``/s) over the last stats interval
        self.rates: dict[str, float] = {}
        self._rate_base: dict[str, int] = {}
        self._last_view = -1e9
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self._opened = False

    # ------------------------------------------------------------------ life cycle
    def open(self) -> None:
        """Claim the control socket, open the link, create the log; undo all on failure.

        Raises
        ------
        ExoUserError
            A running daemon on the socket, a wrong/busy port, a missing CAN interface, an
            existing log: the message says which and how to fix it.
        """
        try:
            if self.socket_path is not None:
                self.server = ControlServer(self.socket_path, self.submit)
            self.transport.open()
            self.up = True
            if self.log_base is not None:
                self.log = FrameLog(self.log_base, self.spec,
                                    on_write_error=self._log_write_problem)
        except BaseException:
            self.transport.close()
            if self.server is not None:
                self.server.close()
                self.server = None
            raise
        self._event(
            "daemon_start",
            {"transport": self.transport.describe(), "protocol_version": self.spec.version},
        )
        self._event("link_up", {"transport": self.transport.describe(), "gap_s": None})
        self._send_get_info()
        if self.server is not None:
            self.server.start()
        self._opened = True

    def close(self) -> None:
        """Log what is held, answer waiting clients, write the MCAP summary, release all."""
        if self.server is not None:
            self.server.close()
            self.server = None
        for held in self._held:
            self._log_undecoded(held)
        self._held.clear()
        for p in self._pending:
            self._answer(
                p.request, {"ok": False, "error": "the daemon stopped", "user_error": False}
            )
        self._pending.clear()
        self._drain_requests("the daemon stopped")
        self._event("stats", self._stats())
        self._event("daemon_stop", {})
        try:
            if self.log is not None:
                self.log.close()  # LogWriteError: part of the recording never reached the disk
        finally:
            self.transport.close()
            self.up = False

    def start(self) -> None:
        """Open (errors raise here, in the caller) and serve on a background thread."""
        self.open()
        self._thread = threading.Thread(
            target=self._serve_loop, name="exo-host-daemon", daemon=True
        )
        self._thread.start()

    def stop(self, timeout: float = 5.0) -> None:
        """Ask the loop to finish and wait for the clean shutdown."""
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
            self._thread = None

    def serve(self, stop: threading.Event | None = None) -> int:
        """Open, run the loop in this thread until ``stop`` is set, close; returns 0."""
        self.open()
        return self.run_opened(stop)

    def run_opened(self, stop: threading.Event | None = None) -> int:
        """Run the loop of an already opened daemon until ``stop`` is set, then close."""
        if stop is not None:
            self._stop = stop
        self._serve_loop()
        return 0

    def _serve_loop(self) -> None:
        try:
            while not self._stop.is_set():
                self.step()
        finally:
            self.close()

    # ------------------------------------------------------------------ the loop
    def step(self) -> None:
        """One iteration: receive (or reconnect), commands, timers, log flush, view."""
        now = time.monotonic()
        if self.up:
            try:
                raws = self.transport.receive(self.options.poll)
            except LinkLost as exc:
                self._link_down(str(exc))
                raws = []
            t = time.time()
            for raw in raws:
                frame = self.decoder.decode(raw, t)
                if frame is not None:
                    self._handle_guarded(frame)
        else:
            wait = min(max(self._next_retry - now, 0.0), 0.05)
            if wait > 0:
                self._stop.wait(wait)
            if time.monotonic() >= self._next_retry:
                self._reconnect()
        now = time.monotonic()
        self._serve_requests()
        self._expire(now)
        if self.up:
            try:
                self._timers(now)
            except LinkLost as exc:
                self._link_down(str(exc))
        if now - self._last_stats >= self.options.stats_interval:
            self._update_rates(now)
            self._event("stats", self._stats())
        if self.log is not None:
            self.log.maybe_flush(now)
        if self.view is not None and now - self._last_view >= self.options.view_interval:
            self._last_view = now
            self.view.update(self.snapshot())

    def _timers(self, now: float) -> None:
        if self.decoder.dims is None and now - self._last_info_req >= self.options.info_retry:
            self._send_get_info()
        tel = self.telemetry
        if (
            tel is not None
            and int(tel.fields.get("flags", 0)) & _FLAG_HEARTBEAT
            and now - self._last_heartbeat >= self.options.heartbeat_interval
        ):
            self._last_heartbeat = now
            self._send("heartbeat", {})

    def _handle_guarded(self, frame: Frame) -> None:
        try:
            self._handle(frame)
        except Exception as exc:  # the daemon must not fall over; the error is recorded
            self.internal_errors += 1
            self._event(
                "error",
                {
                    "frame": frame.name,
                    "seq": frame.seq,
                    "error": repr(exc),
                    "traceback": traceback.format_exc(),
                },
            )

    def _handle(self, frame: Frame) -> None:
        if not frame.complete:
            self._held.append(frame)
            while len(self._held) > self.options.pending_limit:
                self._log_undecoded(self._held.popleft())
            return
        if frame.name == "info":
            self.info = dict(frame.fields)
            self._release_held()
        self._record(frame)
        for p in list(self._pending):
            if p.match(frame):
                self._pending.remove(p)
                self._answer(
                    p.request,
                    {
                        "ok": True,
                        "command": p.command,
                        "reply": self._frame_dict(frame),
                        "result": self.spec.result_name(int(frame.fields["result"]))
                        if frame.name == "ack"
                        else "ok",
                        "rtt_ms": round((time.monotonic() - p.sent) * 1e3, 3),
                    },
                )

    def _record(self, frame: Frame) -> None:
        self.type_counts[frame.name] = self.type_counts.get(frame.name, 0) + 1
        if frame.name == "telemetry":
            prev = self.telemetry
            if prev is not None and frame.seq == (prev.seq + 1) & 0xFFFF:
                dt = (frame.timestamp_us - prev.timestamp_us) & 0xFFFFFFFF
                ema = self.telemetry_dt_us
                self.telemetry_dt_us = dt if ema is None else 0.9 * ema + 0.1 * dt
            self.telemetry = frame
        elif frame.name == "fault_event":
            self.last_fault = dict(frame.fields)
        if self.log is not None:
            self.log.frame(frame)

    def _release_held(self) -> None:
        while self._held:
            held = self.decoder.complete(self._held.popleft())
            if held is not None:
                self._record(held)

    def _log_undecoded(self, frame: Frame) -> None:
        self._event(
            "telemetry_undecoded",
            {
                "seq": frame.seq,
                "timestamp_us": frame.timestamp_us,
                "payload_hex": frame.payload.hex(),
                "fields": frame.fields,
            },
            frame.rx_time,
        )

    # ------------------------------------------------------------------ link state
    def _log_write_problem(self, problem: str | None) -> None:
        """The recording stopped reaching the disk (or reaches it again): the board keeps
        running and the records wait in memory, so the operator is told at once."""
        if problem is None:
            print("exo host: the recording is written again; nothing was lost", file=sys.stderr)
            self._event("log_write_ok", {})
        else:
            print(f"exo host: {problem}", file=sys.stderr)
            self._event("log_write_failing", {"problem": problem})

    def _link_down(self, reason: str) -> None:
        self.transport.close()
        self.up = False
        self.down_since = time.time()
        self.down_reason = reason
        self.retry_attempts = 0
        self._backoff = self.options.retry_min
        self._next_retry = time.monotonic() + self._backoff
        self._event("link_down", {"transport": self.transport.describe(), "reason": reason})
        for p in self._pending:
            self._answer(
                p.request,
                {
                    "ok": False,
                    "error": f"link lost before the answer: {reason}",
                    "user_error": False,
                },
            )
        self._pending.clear()

    def _reconnect(self) -> None:
        self.retry_attempts += 1
        try:
            self.transport.open()
        except LinkError:
            self._backoff = min(self._backoff * 2, self.options.retry_max)
            self._next_retry = time.monotonic() + self._backoff
            return
        gap = time.time() - (self.down_since or time.time())
        self.up = True
        self.reconnects += 1
        self.transport.reset()
        self.decoder.reset_sequence()
        self.decoder.dims = None
        self._event(
            "link_up",
            {
                "transport": self.transport.describe(),
                "gap_s": round(gap, 6),
                "attempts": self.retry_attempts,
            },
        )
        self.down_since = None
        self._send_get_info()

    # ------------------------------------------------------------------ commands
    def submit(self, body: dict[str, Any]) -> dict[str, Any]:
        """Called by the control socket threads: queue ``body`` and wait for its reply."""
        req = _Request(body)
        self._requests.put(req)
        if not req.done.wait(self.options.reply_timeout + 5.0):
            return {"ok": False, "error": "the daemon loop did not answer", "user_error": False}
        assert req.reply is not None
        return req.reply

    def _answer(self, req: _Request, reply: dict[str, Any]) -> None:
        req.reply = reply
        req.done.set()

    def _drain_requests(self, why: str) -> None:
        while True:
            try:
                req = self._requests.get_nowait()
            except queue.Empty:
                return
            self._answer(req, {"ok": False, "error": why, "user_error": False})

    def _serve_requests(self) -> None:
        while True:
            try:
                req = self._requests.get_nowait()
            except queue.Empty:
                return
            try:
                self._serve_one(req)
            except LinkLost as exc:
                self._link_down(str(exc))
                self._answer(req, {"ok": False, "error": f"link lost: {exc}", "user_error": False})

    def _serve_one(self, req: _Request) -> None:
        op = req.body.get("op")
        if op == "status":
            self._answer(req, {"ok": True, "status": self.snapshot()})
            return
        if not self.up:
            self._answer(
                req,
                {
                    "ok": False,
                    "user_error": False,
                    "error": f"the link is down ({self.down_reason}); the daemon is "
                    "retrying, try again when the board is back",
                },
            )
            return
        now = time.monotonic()
        if op == "info":
            self._send_get_info()
            self._pending.append(
                _Pending(
                    req, lambda f: f.name == "info", now + self.options.reply_timeout, now, "info"
                )
            )
            return
        if op != "send":
            self._answer(req, {"ok": False, "error": f"unknown op {op!r}", "user_error": True})
            return
        command = str(req.body.get("command"))
        error = self._check_command(command, req.body.get("value"))
        if error:
            self._answer(req, {"ok": False, "error": error, "user_error": True})
            return
        frame_name, arg, fixed = COMMANDS[command]
        fields = dict(fixed)
        if arg is not None:
            fields[arg] = int(req.body["value"])
        if frame_name == "ping":
            token = random.getrandbits(32)
            fields["token"] = token

            def match(f: Frame) -> bool:
                return f.name == "pong" and f.fields["token"] == token

        else:
            seq = self.encoder.seq
            type_id = self.spec.by_name(frame_name).id

            def match(f: Frame) -> bool:
                return (
                    f.name == "ack"
                    and f.fields["command_seq"] == seq
                    and f.fields["command_type"] == type_id
                )

        self._send(frame_name, fields)
        self._pending.append(_Pending(req, match, now + self.options.reply_timeout, now, command))

    def _check_command(self, command: str, value: Any) -> str | None:
        if command not in COMMANDS:
            return f"unknown command {command!r}; use one of {', '.join(COMMANDS)}"
        arg = COMMANDS[command][1]
        if arg is None:
            return None
        if not isinstance(value, int) or isinstance(value, bool):
            return f"`{command}` needs an integer argument"
        if command == "period":
            n = int(self.info["n_periods"]) if self.info else 256
            if not 0 <= value < n:
                return f"period {value} does not exist: the running design has periods 0..{n - 1}"
        if command == "decimation" and not 1 <= value <= 255:
            return f"decimation {value} is out of range: use 1..255"
        return None

    def _expire(self, now: float) -> None:
        for p in list(self._pending):
            if now >= p.deadline:
                self._pending.remove(p)
                self._answer(
                    p.request,
                    {
                        "ok": False,
                        "user_error": False,
                        "error": f"no answer from the firmware to `{p.command}` within "
                        f"{self.options.reply_timeout:g} s",
                    },
                )

    def _send(self, name: str, fields: dict[str, Any]) -> None:
        raw = self.encoder.encode(name, fields, timestamp_us=int(time.monotonic() * 1e6))
        self.transport.send(raw)

    def _send_get_info(self) -> None:
        self._last_info_req = time.monotonic()
        try:
            self._send("get_info", {})
        except LinkLost as exc:
            self._link_down(str(exc))

    # ------------------------------------------------------------------ reporting
    def _event(self, name: str, data: dict[str, Any], t: float | None = None) -> None:
        if self.log is not None:
            self.log.event(name, data, t)

    def _stats(self) -> dict[str, Any]:
        return {
            **self.counters.as_dict(),
            "frames": dict(self.type_counts),
            "reconnects": self.reconnects,
            "internal_errors": self.internal_errors,
            "held_telemetry": len(self._held),
            "link_up": self.up,
        }

    def _update_rates(self, now: float) -> None:
        dt = now - self._last_stats
        self._last_stats = now
        counts = {**self.type_counts, "rx_bytes": self.counters.rx_bytes}
        self.rates = {k: (v - self._rate_base.get(k, 0)) / dt for k, v in counts.items()}
        self._rate_base = counts

    def _frame_dict(self, frame: Frame) -> dict[str, Any]:
        return {
            "type": frame.name,
            "seq": frame.seq,
            "timestamp_us": frame.timestamp_us,
            "host_time_s": frame.rx_time,
            "fields": to_jsonable(frame.fields),
        }

    def snapshot(self) -> dict[str, Any]:
        """Everything the live view and ``exo host send``/``info`` report, JSON-ready."""
        now = time.time()
        retry_in = max(self._next_retry - time.monotonic(), 0.0) if not self.up else None
        return {
            "time": now,
            "uptime_s": now - self.started,
            "transport": self.transport.describe(),
            "link_up": self.up,
            "down_since": self.down_since,
            "down_reason": self.down_reason,
            "retry_attempts": self.retry_attempts,
            "retry_in_s": retry_in,
            "reconnects": self.reconnects,
            "counters": self.counters.as_dict(),
            "frames": dict(self.type_counts),
            "rates": dict(self.rates),
            "info": to_jsonable(self.info) if self.info else None,
            "telemetry": self._frame_dict(self.telemetry) if self.telemetry else None,
            "telemetry_dt_us": self.telemetry_dt_us,
            "last_fault": self.last_fault,
            "held_telemetry": len(self._held),
            "internal_errors": self.internal_errors,
            "log": [str(self.log.csv_path), str(self.log.mcap_path)] if self.log else None,
            "log_records": self.log.records if self.log else 0,
            "log_write_error": self.log.write_error if self.log else None,
            "fault_names": self.spec.faults,
        }
