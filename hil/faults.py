"""Faults the harness injects, at a given control tick, the way they happen on the bench.

* ``stuck``: an ADC channel keeps reading its last value (a frozen sensor).  Inside the
  valid window this is indistinguishable, at one tick, from a mass at rest: the firmware's
  range check cannot see it, and no firmware can within one control period;
* ``stuck_high``: an ADC channel stuck at the rail, 1023 (sensor output shorted to AREF);
* ``out_of_range``: an ADC channel reads ``count`` (default 0, below the valid window:
  an open sensor),
* ``heartbeat_loss``: the harness stops sending host heartbeats (the host died),
* ``table_corruption``: one bit of the gain tables flips (``sil_corrupt_table``), and the
  board resets so that the boot CRC check sees it,
* ``watchdog``: the board comes back from a watchdog reset (``sil_reset(8)``).

Every fault acts *before* the tick it is scheduled at, so the firmware's response is visible
in that tick's outputs: the safe-state requirement is "enable low and every duty zero at the
first tick after the fault".
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from hil.errors import DesignFileError

__all__ = ["FAULT_BITS", "FAULT_KINDS", "Fault", "parse_fault"]

FaultKind = Literal[
    "stuck", "stuck_high", "out_of_range", "heartbeat_loss", "table_corruption", "watchdog"
]
FAULT_KINDS: tuple[str, ...] = (
    "stuck",
    "stuck_high",
    "out_of_range",
    "heartbeat_loss",
    "table_corruption",
    "watchdog",
)
# the protocol's fault bit (firmware/protocol/protocol.toml [faults]) each kind must latch
# (``stuck`` inside the window latches none: see above)
FAULT_BITS: dict[str, str] = {
    "stuck_high": "sensor_range",
    "out_of_range": "sensor_range",
    "heartbeat_loss": "heartbeat_lost",
    "table_corruption": "table_crc",
    "watchdog": "watchdog_reset",
}


@dataclass(frozen=True)
class Fault:
    """One injected fault.

    Parameters
    ----------
    kind : one of :data:`FAULT_KINDS`.
    tick : control tick before which it acts.
    channel : ADC channel (sensor faults).
    count : the count an out-of-range channel reads (default 0).
    byte_index : table byte whose bit flips (table corruption).
    """

    kind: FaultKind
    tick: int
    channel: int = 0
    count: int = 0
    byte_index: int = 0


def parse_fault(text: str, rate_hz: int) -> Fault:
    """Parse a command-line fault ``KIND@SECONDS[:ARG]``, e.g. ``out_of_range@1.5:3``.

    ARG is the ADC channel for sensor faults and the table byte for ``table_corruption``.
    """
    head, _, arg = text.partition(":")
    kind, at, when = head.partition("@")
    if kind not in FAULT_KINDS or not at:
        raise DesignFileError(
            f"--fault {text!r}: expected KIND@SECONDS[:ARG] with KIND one of "
            f"{', '.join(FAULT_KINDS)}, e.g. out_of_range@1.5:3"
        )
    try:
        seconds = float(when)
        value = int(arg) if arg else 0
    except ValueError:
        raise DesignFileError(
            f"--fault {text!r}: SECONDS must be a number and ARG an integer"
        ) from None
    if seconds < 0:
        raise DesignFileError(f"--fault {text!r}: the time must be >= 0 s")
    tick = round(seconds * rate_hz)
    if kind in ("stuck", "stuck_high", "out_of_range"):
        if not 0 <= value < 16:
            raise DesignFileError(f"--fault {text!r}: the ADC channel must be 0..15")
        count = 1023 if kind == "stuck_high" else 0
        return Fault(kind=kind, tick=tick, channel=value, count=count)  # type: ignore[arg-type]
    return Fault(kind=kind, tick=tick, byte_index=value)  # type: ignore[arg-type]
