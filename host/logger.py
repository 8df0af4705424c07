"""The recording: every frame and every link event, to CSV and to MCAP, crash-safe.

``--log BASE`` writes ``BASE.csv`` and ``BASE.mcap`` (a ``.csv``/``.mcap`` suffix on BASE is
dropped). Neither is ever overwritten: an existing file is a user error.

CSV, one record per line, columns ``host_time_s,record,type,seq,timestamp_us,data``:
``record`` is ``frame`` (``type`` = frame name, ``seq``/``timestamp_us`` from its header) or
``event`` (``type`` = ``daemon_start``, ``link_up``, ``link_down``, ``stats``,
``telemetry_undecoded``, ``daemon_stop``, ``error``); ``data`` is a JSON object (the frame's
fields, byte arrays as hex). ``host_time_s`` is the host's receive time (Unix seconds).

MCAP: one channel per frame type, ``/exo/<frame>``, JSON encoding with a JSON Schema generated
from the spec (so Foxglove and PlotJuggler show the fields by name), plus ``/exo/event`` and
``/exo/stats``. Log and publish time are the host receive time in ns.

Crash safety: records are collected in memory and written every ``flush_interval`` (0.25 s by
default) with one ``write()`` of whole records per file, so a ``kill -9`` loses at most the
records of the last interval and leaves no half record behind except in the one case the kernel
allows, a SIGKILL arriving in the middle of that ``write()``; :mod:`host.logread` drops such a
tail. The MCAP file is chunked, one chunk per flush; without its summary (a killed daemon
writes none) it is read sequentially by :func:`host.logread.read_mcap_log`. The files are
``fsync``-ed every ``fsync_interval`` s against power loss.
"""

from __future__ import annotations

import contextlib
import csv
import io
import json
import math
import os
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

from mcap.writer import CompressionType, Writer

from host.codec import Frame
from host.errors import LogExists, LogPathError, LogWriteError
from host.spec import FieldSpec, ProtocolSpec

__all__ = ["CSV_COLUMNS", "FrameLog", "frame_schema", "log_paths", "to_jsonable"]

CSV_COLUMNS = ("host_time_s", "record", "type", "seq", "timestamp_us", "data")


def log_paths(base: Path | str) -> tuple[Path, Path]:
    """The CSV and MCAP paths for ``--log BASE``."""
    base = Path(base)
    if base.suffix in (".csv", ".mcap"):
        base = base.with_suffix("")
    return base.with_name(base.name + ".csv"), base.with_name(base.name + ".mcap")


def to_jsonable(value: Any) -> Any:
    """Bytes as hex, non-finite floats as ``None`` (JSON has no NaN), containers recursively."""
    kind = type(value)
    if kind is int or kind is str:
        return value
    if kind is list and all(type(v) is int for v in value):  # the telemetry arrays: as they are
        return value
    if isinstance(value, bytes | bytearray):
        return value.hex()
    if isinstance(value, float) and not math.isfinite(value):
        return None
    if isinstance(value, dict):
        return {k: to_jsonable(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [to_jsonable(v) for v in value]
    return value


def _field_schema(f: FieldSpec) -> dict[str, Any]:
    scalar: dict[str, Any] = {"type": "number" if f.scalar == "f32" else "integer"}
    if f.doc:
        scalar["description"] = f.doc
    if f.is_bytes:
        return {"type": "string", "description": (f.doc + " (hex)").strip()}
    if f.is_array:
        return {"type": "array", "items": {"type": scalar["type"]}, "description": f.doc}
    return scalar


def frame_schema(spec: ProtocolSpec, name: str) -> dict[str, Any]:
    """JSON Schema of the MCAP messages of frame ``name`` (header fields plus payload)."""
    frame = spec.by_name(name)
    props: dict[str, Any] = {
        "host_time_s": {"type": "number", "description": "host receive time, Unix seconds"},
        "seq": {"type": "integer"},
        "timestamp_us": {"type": "integer", "description": "firmware clock, microseconds"},
    }
    for f in frame.fields:
        props[f.name] = _field_schema(f)
    return {"title": f"exo.{name}", "description": frame.doc, "type": "object", "properties": props}


_EVENT_SCHEMA = {
    "title": "exo.event",
    "type": "object",
    "properties": {
        "host_time_s": {"type": "number"},
        "event": {"type": "string"},
        "data": {"type": "object"},
    },
}


_STATS_SCHEMA = {
    "title": "exo.stats",
    "description": "link counters (see docs/protocol.md), once a second",
    "type": "object",
}


class _BatchFile:
    """An append-only file written in whole batches: ``write`` buffers, ``flush`` writes once.

    Also the stream given to the MCAP writer, which only hands over whole records.
    """

    def __init__(self, path: Path) -> None:
        try:
            self._fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_EXCL | os.O_APPEND, 0o644)
        except FileExistsError as exc:
            raise LogExists(
                f"log file {path} already exists; the daemon never overwrites a recording: "
                "pass another --log name or move the old one away"
            ) from exc
        self._buf = bytearray()
        self._offset = 0

    def write(self, data: bytes) -> int:
        self._buf += data
        return len(data)

    def tell(self) -> int:
        return self._offset + len(self._buf)

    @property
    def held(self) -> int:
        """Bytes written to this file but not yet to disk."""
        return len(self._buf)

    def flush(self) -> None:
        """Write the buffer; on an OSError (ENOSPC) the unwritten rest stays buffered."""
        done = 0
        try:
            while done < len(self._buf):
                # the buffer itself, no memoryview: a view still referenced (by an OSError's
                # traceback) would forbid the resize below
                done += os.write(self._fd, self._buf if done == 0 else self._buf[done:])
        finally:
            self._offset += done
            del self._buf[:done]

    def fsync(self) -> None:
        os.fsync(self._fd)

    def close(self) -> None:
        try:
            self.flush()
        finally:
            os.close(self._fd)


class FrameLog:
    """Writes frames and events to ``BASE.csv`` and ``BASE.mcap``.

    Parameters
    ----------
    base
        The ``--log`` argument.
    spec
        The protocol (for the MCAP schemas).
    flush_interval
        Seconds between writes to disk; bounds what a ``kill -9`` loses.
    fsync_interval
        Seconds between ``fsync`` calls; bounds what a power cut loses.
    held_limit
        Bytes of records held in memory while the disk refuses them (ENOSPC), retried every
        flush; beyond it :class:`~host.errors.LogWriteError` stops the daemon rather than
        record what it cannot keep.
    on_write_error
        Told the problem when writing starts failing, and None when it works again.
    """

    def __init__(
        self,
        base: Path | str,
        spec: ProtocolSpec,
        flush_interval: float = 0.25,
        fsync_interval: float = 5.0,
        held_limit: int = 256 << 20,
        on_write_error: Callable[[str | None], None] | None = None,
    ) -> None:
        self.spec = spec
        self.held_limit = held_limit
        self.on_write_error = on_write_error
        self.write_error: str | None = None
        self.csv_path, self.mcap_path = log_paths(base)
        for path in (self.csv_path, self.mcap_path):
            if path.exists():
                raise LogExists(
                    f"log file {path} already exists; the daemon never overwrites a recording: "
                    "pass another --log name or move the old one away"
                )
            if not path.parent.is_dir():
                raise LogPathError(
                    f"--log {base}: directory {path.parent} does not exist; create it first"
                )
        self.flush_interval = flush_interval
        self.fsync_interval = fsync_interval
        self._csv_file = _BatchFile(self.csv_path)
        try:
            self._mcap_file = _BatchFile(self.mcap_path)
        except LogExists:
            self._csv_file.close()
            raise
        self._text = io.StringIO()
        self._csv = csv.writer(self._text, lineterminator="\n")
        self._csv.writerow(CSV_COLUMNS)
        self._mcap = Writer(self._mcap_file, chunk_size=1 << 20, compression=CompressionType.ZSTD)
        self._mcap.start(profile="", library="exomuscle-host")
        self._channels: dict[str, int] = {}
        self._last_flush = time.monotonic()
        self._last_fsync = self._last_flush
        self.records = 0
        self.closed = False
        self.flush()

    def _channel(self, topic: str, schema_name: str, schema: Callable[[], dict[str, Any]]) -> int:
        cid = self._channels.get(topic)
        if cid is None:
            sid = self._mcap.register_schema(
                name=schema_name, encoding="jsonschema", data=json.dumps(schema()).encode()
            )
            cid = self._mcap.register_channel(topic=topic, message_encoding="json", schema_id=sid)
            self._channels[topic] = cid
        return cid

    def frame(self, frame: Frame) -> None:
        """Record one accepted frame (the fields are serialised once, for both files)."""
        data = json.dumps(to_jsonable(frame.fields), separators=(",", ":"))
        self._csv.writerow(
            (f"{frame.rx_time:.6f}", "frame", frame.name, frame.seq, frame.timestamp_us, data)
        )
        head = (
            f'{{"host_time_s":{frame.rx_time!r},"seq":{frame.seq},'
            f'"timestamp_us":{frame.timestamp_us}'
        )
        msg = head + ("}" if data == "{}" else "," + data[1:])
        cid = self._channel(
            f"/exo/{frame.name}", f"exo.{frame.name}", lambda: frame_schema(self.spec, frame.name)
        )
        t_ns = int(frame.rx_time * 1e9)
        self._mcap.add_message(
            channel_id=cid,
            log_time=t_ns,
            publish_time=t_ns,
            sequence=frame.seq,
            data=msg.encode(),
        )
        self.records += 1

    def event(self, name: str, data: dict[str, Any], t: float | None = None) -> None:
        """Record a link or daemon event (``stats`` events go to ``/exo/stats``)."""
        t = time.time() if t is None else t
        data = to_jsonable(data)
        self._csv.writerow(
            (f"{t:.6f}", "event", name, "", "", json.dumps(data, separators=(",", ":")))
        )
        t_ns = int(t * 1e9)
        if name == "stats":
            cid = self._channel("/exo/stats", "exo.stats", lambda: _STATS_SCHEMA)
            msg: dict[str, Any] = {"host_time_s": t, **data}
        else:
            cid = self._channel("/exo/event", "exo.event", lambda: _EVENT_SCHEMA)
            msg = {"host_time_s": t, "event": name, "data": data}
        self._mcap.add_message(
            channel_id=cid,
            log_time=t_ns,
            publish_time=t_ns,
            data=json.dumps(msg, separators=(",", ":")).encode(),
        )
        self.records += 1

    def maybe_flush(self, now: float | None = None) -> None:
        """Flush if ``flush_interval`` has passed (call often; it is cheap otherwise)."""
        now = time.monotonic() if now is None else now
        if now - self._last_flush >= self.flush_interval:
            self.flush()
            if now - self._last_fsync >= self.fsync_interval:
                self._csv_file.fsync()
                self._mcap_file.fsync()
                self._last_fsync = now

    @property
    def held(self) -> int:
        """Bytes of records not yet on disk (both files)."""
        return self._csv_file.held + self._mcap_file.held

    def flush(self) -> None:
        """Write every buffered record to both files, whole records only.

        When the disk refuses them the records stay in memory and the next flush retries;
        the problem is reported once (``on_write_error``), and LogWriteError is raised when
        more than ``held_limit`` bytes wait.
        """
        self._last_flush = time.monotonic()
        text = self._text.getvalue()
        if text:
            self._csv_file.write(text.encode())
            self._text.seek(0)
            self._text.truncate()
        try:
            self._csv_file.flush()
            self._mcap.flush()  # finishes the chunk into _mcap_file, then flushes it
        except OSError as exc:
            first = self.write_error is None
            self.write_error = (
                f"cannot write the recording {self.csv_path.with_suffix('')}.csv/.mcap: "
                f"{exc.strerror or exc}; {self.held / 1e6:.1f} MB of it held in memory and "
                f"retried every {self.flush_interval:g} s: free space on "
                f"{self.csv_path.parent}"
            )
            if first and self.on_write_error is not None:
                self.on_write_error(self.write_error)
            if self.held > self.held_limit:
                raise LogWriteError(
                    f"{self.write_error}; more than {self.held_limit / 1e6:.0f} MB waited, so "
                    "the daemon stops recording; the files end at the last record written"
                ) from exc
            return
        if self.write_error is not None:
            self.write_error = None
            if self.on_write_error is not None:
                self.on_write_error(None)

    def close(self) -> None:
        """Flush, write the MCAP summary (index) and close both files.

        Raises LogWriteError when part of the recording could not be written by then.
        """
        if self.closed:
            return
        self.closed = True
        with contextlib.suppress(LogWriteError):  # what is still held is reported below
            self.flush()
        self._mcap.finish()
        held = self.held
        errors = []
        for f in (self._mcap_file, self._csv_file):
            try:
                f.close()
            except OSError as exc:
                errors.append(exc)
        if errors:
            raise LogWriteError(
                f"the last {held / 1e6:.2f} MB of the recording {self.csv_path.with_suffix('')}"
                f".csv/.mcap could not be written ({errors[0].strerror or errors[0]}); the files "
                "end at the last record written (host.logread reads them)"
            ) from errors[0]
