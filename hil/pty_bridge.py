"""The firmware's UART as a real pseudo-terminal, with the lockstep paced to real time.

``os.openpty`` gives a master/slave pair; the slave's path (``/dev/pts/N``) is what a host
program opens, exactly as it would open ``/dev/ttyACM0`` (pyserial sets it raw).  Each tick,
the bytes the host wrote are read from the master and fed to the firmware's RX before the
tick, and the bytes the firmware sent are written to the master after it.

Pacing: tick k is not started before ``t0 + k Ts / speed`` on the monotonic clock, so at
``speed = 1`` the firmware runs at its real rate and the host sees real-time telemetry.  The
wall clock only decides *when* a tick runs, never what it computes: the plant, ADC, PWM and
firmware stay exactly as in batch mode; only the arrival tick of host bytes depends on
timing.  If the harness falls behind it does not skip ticks, it runs them back to back and
counts them as late.

The harness keeps its own descriptor of the slave open for the whole run, so the pty stays
valid while the host closes and reopens it (a board unplugged and plugged back).  Bytes the
pty cannot take (no reader, kernel buffer full) are dropped and counted, as a UART with
nobody listening would lose them.
"""

from __future__ import annotations

import errno
import os
import signal
import time
import tty
from collections.abc import Callable
from dataclasses import dataclass
from types import FrameType

from hil.lockstep import Lockstep, SilTrace

__all__ = ["PtyStats", "run_pty"]


@dataclass
class PtyStats:
    """What the bridge counted over a run."""

    slave_path: str = ""
    bytes_to_host: int = 0
    bytes_dropped: int = 0
    bytes_from_host: int = 0
    late_ticks: int = 0
    stopped_by_signal: bool = False


def run_pty(
    runner: Lockstep,
    speed: float = 1.0,
    on_ready: Callable[[str], None] = print,
) -> tuple[SilTrace, PtyStats]:
    """Run ``runner``'s scenario with its UART on a new pty; return the trace and counters.

    ``on_ready`` is called with the slave path once the pty exists and the firmware booted.
    SIGINT and SIGTERM end the run early (the trace of the ticks run so far is returned).
    """
    if not speed > 0:
        raise ValueError(f"speed must be positive, got {speed}")
    master, slave = os.openpty()
    stats = PtyStats(slave_path=os.ttyname(slave))
    stop = False

    def _stop(signum: int, frame: FrameType | None) -> None:
        nonlocal stop
        stop = True

    old = {s: signal.signal(s, _stop) for s in (signal.SIGINT, signal.SIGTERM)}
    try:
        tty.setraw(slave)
        os.set_blocking(master, False)
        _send(master, runner.boot(), stats)
        on_ready(stats.slave_path)
        step_s = runner.design.Ts / speed
        t0 = time.monotonic()
        for k in range(runner.n_ticks):
            if stop:
                stats.stopped_by_signal = True
                break
            wait = t0 + k * step_s - time.monotonic()
            if wait > 0:
                time.sleep(wait)
            elif wait < -step_s:
                stats.late_ticks += 1
            rx = _receive(master)
            stats.bytes_from_host += len(rx)
            _send(master, runner.step(rx), stats)
        return runner.trace(), stats
    finally:
        for s, h in old.items():
            signal.signal(s, h)
        os.close(master)
        os.close(slave)


def _receive(fd: int) -> bytes:
    chunks = []
    while True:
        try:
            data = os.read(fd, 4096)
        except BlockingIOError:
            break
        except OSError as exc:
            if exc.errno == errno.EIO:  # no slave open right now
                break
            raise
        if not data:
            break
        chunks.append(data)
    return b"".join(chunks)


def _send(fd: int, data: bytes, stats: PtyStats) -> None:
    view = memoryview(data)
    while view:
        try:
            n = os.write(fd, view)
        except (BlockingIOError, InterruptedError):
            n = 0
        except OSError as exc:
            if exc.errno != errno.EIO:
                raise
            n = 0
        if n == 0:
            stats.bytes_dropped += len(view)
            return
        stats.bytes_to_host += n
        view = view[n:]
