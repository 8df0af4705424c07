"""The recording when the disk refuses it (ENOSPC): held in memory and retried, the operator
told once, nothing lost once there is room again; beyond its memory limit, and at the end if
the disk never recovered, a LogWriteError saying how much of the recording is missing."""

from __future__ import annotations

import errno
import os

import pytest

from host import logger as logger_mod
from host.errors import LogWriteError
from host.logger import FrameLog
from host.logread import read_csv_log, read_mcap_log
from host.spec import default_spec


class FullDisk:
    """os.write that refuses while ``full``, after writing ``partial`` bytes of the call (every
    fd: these tests write nothing but the log)."""

    def __init__(self, monkeypatch: pytest.MonkeyPatch) -> None:
        self.full = False
        self.partial = 0
        self._write = os.write
        monkeypatch.setattr(logger_mod.os, "write", self)

    def __call__(self, fd: int, data) -> int:
        if not self.full:
            return self._write(fd, data)
        if self.partial and len(data) > self.partial:
            n = self._write(fd, bytes(data[:self.partial]))
            self.partial = 0
            return n
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))


def _events(log: FrameLog, n: int, start: int = 0) -> None:
    for i in range(start, start + n):
        log.event("link_up", {"i": i, "pad": "x" * 200}, t=1000.0 + i)


def test_a_full_disk_holds_the_records_and_loses_none_once_it_has_room(tmp_path, monkeypatch):
    disk = FullDisk(monkeypatch)
    told: list[str | None] = []
    log = FrameLog(tmp_path / "run", default_spec(), on_write_error=told.append)
    _events(log, 50)
    log.flush()
    disk.full = True
    disk.partial = 100  # the disk fills in the middle of a record
    _events(log, 200, 50)
    log.flush()
    log.flush()
    assert len(told) == 1 and "No space left on device" in told[0] and "held in memory" in told[0]
    assert log.write_error is not None and log.held > 0
    disk.full = False
    _events(log, 50, 250)
    log.flush()
    assert told[-1] is None and log.write_error is None and log.held == 0
    log.close()
    rows = [r for r in read_csv_log(tmp_path / "run.csv").rows if r["record"] == "event"]
    assert [r["data"]["i"] for r in rows] == list(range(300))
    msgs = read_mcap_log(tmp_path / "run.mcap").topic("/exo/event")
    assert [m["data"]["i"] for m in msgs] == list(range(300))


def test_more_than_the_memory_limit_stops_the_recording_with_a_clear_error(tmp_path,
                                                                          monkeypatch):
    disk = FullDisk(monkeypatch)
    log = FrameLog(tmp_path / "run", default_spec(), held_limit=20_000)
    disk.full = True
    _events(log, 20)
    log.flush()  # under the limit: held, no error
    _events(log, 200, 20)
    with pytest.raises(LogWriteError, match=r"run\.csv/\.mcap.*No space left.*daemon stops"):
        log.flush()
    with pytest.raises(LogWriteError, match=r"last .* MB of the recording .* could not be written"):
        log.close()
    assert log.closed
    # what reached the disk before it filled is still a readable recording
    assert read_csv_log(tmp_path / "run.csv").rows == []
