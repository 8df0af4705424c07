"""The CAN transport: python-can (any interface it supports) carrying segmented frames."""

from __future__ import annotations

import contextlib

import can

from host.can_segments import CanReassembler, CanSegmenter
from host.codec import LinkCounters
from host.errors import LinkError, LinkLost
from host.spec import ProtocolSpec

__all__ = ["CanTransport"]


class CanTransport:
    """A board on a CAN bus, reached through ``can.Bus(interface=..., channel=...)``.

    Parameters
    ----------
    interface, channel
        python-can interface name and channel (``socketcan``/``can0``, ``virtual``/``test``).
    spec, counters
        Protocol and shared counters (``segment`` rejections are counted here).
    role
        ``"host"`` sends host->device ids and receives device->host ones; ``"device"`` (the
        emulator) the other way round.
    """

    def __init__(
        self,
        interface: str,
        channel: str,
        spec: ProtocolSpec,
        counters: LinkCounters,
        role: str = "host",
    ) -> None:
        self.interface = interface
        self.channel = channel
        self.counters = counters
        tx, rx = (
            ("host_to_device", "device_to_host")
            if role == "host"
            else ("device_to_host", "host_to_device")
        )
        self._segmenter = CanSegmenter(spec, tx)
        self._reassembler = CanReassembler(spec, rx, counters)
        self._bus: can.BusABC | None = None

    def describe(self) -> str:
        return f"can {self.interface}:{self.channel}"

    def open(self) -> None:
        try:
            self._bus = can.Bus(interface=self.interface, channel=self.channel)
        except can.CanInterfaceNotImplementedError as exc:
            raise LinkError(
                f"--can {self.interface}:{self.channel}: python-can has no usable interface "
                f"{self.interface!r} ({exc}); use one of {', '.join(sorted(can.VALID_INTERFACES))}"
            ) from exc
        except (can.CanError, OSError, ValueError) as exc:
            raise LinkError(
                f"--can {self.interface}:{self.channel}: cannot open CAN channel "
                f"{self.channel!r} ({exc}); check it exists and is up "
                f"(`ip link show {self.channel}` for socketcan)"
            ) from exc
        self._reassembler.reset()

    def close(self) -> None:
        if self._bus is not None:
            with contextlib.suppress(can.CanError, OSError):
                self._bus.shutdown()
            self._bus = None

    def reset(self) -> None:
        self._reassembler.reset()

    def receive(self, timeout: float) -> list[bytes]:
        if self._bus is None:
            raise LinkLost("bus closed")
        out: list[bytes] = []
        wait: float = timeout
        try:
            while True:
                msg = self._bus.recv(wait)
                if msg is None:
                    return out
                wait = 0.0
                if msg.is_error_frame or msg.is_remote_frame or msg.is_extended_id:
                    continue
                if not self._reassembler.owns(msg.arbitration_id):
                    continue
                raw = self._reassembler.feed(msg.arbitration_id, bytes(msg.data))
                if raw is not None:
                    out.append(raw)
                if len(out) >= 256:
                    return out
        except (can.CanError, OSError) as exc:
            raise LinkLost(f"{self.describe()}: {exc}") from exc

    def send(self, raw: bytes) -> None:
        if self._bus is None:
            raise LinkLost("bus closed")
        try:
            for can_id, data in self._segmenter.split(raw):
                self._bus.send(can.Message(arbitration_id=can_id, data=data, is_extended_id=False))
        except (can.CanError, OSError) as exc:
            raise LinkLost(f"{self.describe()}: send failed: {exc}") from exc
