"""The interface every link (serial, CAN) offers the daemon, and the parser of link options.

A transport moves *raw* frames (header, payload, CRC): it owns the link layer (COBS on serial,
segmentation on CAN) and counts that layer's rejections in the shared
:class:`~host.codec.LinkCounters`. Failures of an open link raise
:class:`~host.errors.LinkLost` (the daemon reconnects); failures to open raise
:class:`~host.errors.LinkError` (a user error at start-up, retried after a loss).
"""

from __future__ import annotations

from typing import Protocol

from host.codec import LinkCounters
from host.errors import LinkError
from host.spec import ProtocolSpec

__all__ = ["Transport", "make_transport", "parse_can_spec"]


class Transport(Protocol):
    """A link to one board."""

    counters: LinkCounters

    def open(self) -> None:
        """Open the link; raise :class:`~host.errors.LinkError` naming what is wrong."""

    def close(self) -> None:
        """Release the link; safe to call twice."""

    def receive(self, timeout: float) -> list[bytes]:
        """Wait up to ``timeout`` s; return the raw frames that arrived (maybe none)."""

    def send(self, raw: bytes) -> None:
        """Send one raw frame."""

    def describe(self) -> str:
        """A short name for logs and the live view, e.g. ``serial /dev/ttyACM0 @ 1000000``."""

    def reset(self) -> None:
        """Drop partial link-layer state after a reconnect."""


def parse_can_spec(text: str) -> tuple[str, str]:
    """Split ``INTERFACE:CHANNEL`` (``socketcan:can0``, ``virtual:bench``) or raise a user error."""
    interface, sep, channel = text.partition(":")
    if not sep or not interface or not channel:
        raise LinkError(
            f"--can {text!r}: expected INTERFACE:CHANNEL, e.g. socketcan:can0 or virtual:test"
        )
    return interface, channel


def make_transport(
    spec: ProtocolSpec,
    counters: LinkCounters,
    *,
    port: str | None = None,
    baud: int = 1_000_000,
    can: str | None = None,
    role: str = "host",
) -> Transport:
    """Build (not open) the transport the CLI options name: exactly one of ``port`` and ``can``."""
    if (port is None) == (can is None):
        raise LinkError("give exactly one of --port PORT and --can INTERFACE:CHANNEL")
    if port is not None:
        from host.serial_link import SerialTransport

        return SerialTransport(port, baud, spec, counters)
    from host.can_link import CanTransport

    interface, channel = parse_can_spec(str(can))
    return CanTransport(interface, channel, spec, counters, role=role)
