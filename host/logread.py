"""Reading the daemon's recordings back, including ones cut short by a crash or ``kill -9``.

A daemon that is killed writes no MCAP summary and may, in the rarest case, leave a partial last
record; these readers return every whole record before that point and say whether the file was
complete, which is what the MCAP tooling calls recovery.
"""

from __future__ import annotations

import csv
import io
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from mcap.records import Channel, Footer, Message
from mcap.stream_reader import StreamReader

__all__ = ["CsvLog", "McapLog", "read_csv_log", "read_mcap_log"]


@dataclass
class CsvLog:
    """Rows of a CSV log, ``data`` parsed; ``torn_tail``: a partial last line was dropped."""

    rows: list[dict[str, Any]]
    torn_tail: bool


@dataclass
class McapLog:
    """Messages of an MCAP log as ``(topic, log_time_ns, decoded JSON)``.

    ``complete`` is True when the footer was read (a clean shutdown); ``error`` names what
    stopped the sequential read of an incomplete file.
    """

    messages: list[tuple[str, int, dict[str, Any]]] = field(default_factory=list)
    complete: bool = False
    error: str | None = None

    def topic(self, name: str) -> list[dict[str, Any]]:
        return [m for t, _, m in self.messages if t == name]


def read_csv_log(path: Path | str) -> CsvLog:
    """Parse a CSV log; a last line without its newline (a torn write) is dropped, not parsed."""
    text = Path(path).read_text(encoding="utf-8")
    torn = bool(text) and not text.endswith("\n")
    if torn:
        text = text[: text.rfind("\n") + 1]
    reader = csv.DictReader(io.StringIO(text))
    rows = []
    for row in reader:
        row["data"] = json.loads(row["data"])
        row["host_time_s"] = float(row["host_time_s"])
        if row["record"] == "frame":
            row["seq"] = int(row["seq"])
            row["timestamp_us"] = int(row["timestamp_us"])
        rows.append(row)
    return CsvLog(rows, torn)


def read_mcap_log(path: Path | str) -> McapLog:
    """Read an MCAP log sequentially with the ``mcap`` package's stream reader.

    Works on files without a summary or footer: reading stops at the first record that cannot be
    read whole, and everything before it is returned.
    """
    out = McapLog()
    channels: dict[int, str] = {}
    with open(path, "rb") as f:
        reader = StreamReader(f, validate_crcs=True)
        try:
            for record in reader.records:
                if isinstance(record, Channel):
                    channels[record.id] = record.topic
                elif isinstance(record, Message):
                    out.messages.append(
                        (channels[record.channel_id], record.log_time, json.loads(record.data))
                    )
                elif isinstance(record, Footer):
                    out.complete = True
        except Exception as exc:  # any unreadable tail ends recovery, by design
            out.error = f"{type(exc).__name__}: {exc}"
    return out
