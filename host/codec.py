"""Encoding and checked decoding of protocol frames, with every rejection counted by kind.

A frame on the wire is ``header | payload | crc32`` (then COBS on serial, or CAN segments). The
decoder runs these checks in this order, and a frame that fails one is dropped and counted once
under that kind:

1. ``cobs``: the COBS encoding is invalid (serial only; see :class:`CobsDeframer`);
2. ``length``: shorter than header + CRC or longer than ``max_frame_bytes``;
3. ``crc``: CRC-32 mismatch;
4. ``version``: a CRC-valid frame of another protocol version;
5. ``unknown_type``: a CRC-valid frame whose type id the spec does not define for this direction;
6. ``length``: a CRC-valid frame whose payload size does not match its type (and the design's
   NX/NU for telemetry).

The CRC comes before the version and type checks on purpose: a random corruption then always
lands in ``cobs``, ``length`` or ``crc``, and ``version``/``unknown_type``/late ``length`` only
count frames the peer really sent that way (a firmware of another protocol or design), which is
what a user needs to tell a bad cable from a wrong firmware.

Loss is counted from sequence gaps between accepted frames (``lost``; it includes the frames
rejected above, which never reach the sequence check). A backward jump of half the sequence
space or more is counted as ``seq_restart`` (a reboot), not as loss.

Telemetry needs the design's NX/NU. Before an ``info`` frame is seen, a CRC-valid telemetry frame
is returned with ``complete=False``: its fixed leading fields decoded, its raw payload kept, so
that the daemon can hold it and decode it (:meth:`FrameDecoder.complete`) once info arrives.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from typing import Any

from host.cobs import cobs_decode, cobs_encode, max_encoded_size
from host.crc import crc32
from host.spec import CRC_BYTES, Dims, FrameSpec, ProtocolSpec, default_spec

__all__ = [
    "REJECT_KINDS",
    "CobsDeframer",
    "Frame",
    "FrameDecoder",
    "FrameEncoder",
    "LinkCounters",
]

REJECT_KINDS = ("cobs", "crc", "version", "unknown_type", "length", "segment")
_CRC = struct.Struct("<I")


@dataclass(slots=True)
class LinkCounters:
    """Counters of one receive direction; ``rejected`` sums the kinds."""

    accepted: int = 0
    cobs: int = 0
    crc: int = 0
    version: int = 0
    unknown_type: int = 0
    length: int = 0
    segment: int = 0
    lost: int = 0
    seq_restart: int = 0
    resync: int = 0
    rx_bytes: int = 0

    @property
    def rejected(self) -> int:
        return self.cobs + self.crc + self.version + self.unknown_type + self.length + self.segment

    def as_dict(self) -> dict[str, int]:
        out = {name: getattr(self, name) for name in self.__slots__}  # type: ignore[attr-defined]
        out["rejected"] = self.rejected
        return out


@dataclass(slots=True)
class Frame:
    """One accepted frame.

    ``fields`` holds the payload by field name (arrays as lists, literal ``u8`` arrays as
    ``bytes``). ``complete`` is False for telemetry decoded before the design's NX/NU were known:
    then ``fields`` holds only the leading fixed fields and ``payload`` the raw bytes.
    """

    name: str
    type_id: int
    seq: int
    timestamp_us: int
    fields: dict[str, Any]
    rx_time: float = 0.0
    payload: bytes = b""
    complete: bool = True
    version: int = 0


class FrameEncoder:
    """Builds frames of one direction, numbering them with its own sequence counter.

    Parameters
    ----------
    direction
        ``"host_to_device"`` (the daemon) or ``"device_to_host"`` (an emulator).
    spec
        The protocol; the project's by default.
    dims
        NX/NU, needed only to encode telemetry.
    """

    def __init__(
        self, direction: str, spec: ProtocolSpec | None = None, dims: Dims | None = None
    ) -> None:
        self.spec = spec or default_spec()
        self.direction = direction
        self.dims = dims
        self.seq = 0

    def encode(
        self,
        name: str,
        fields: dict[str, Any] | None = None,
        *,
        timestamp_us: int = 0,
        seq: int | None = None,
        version: int | None = None,
    ) -> bytes:
        """One raw frame (header, payload, CRC), before COBS. Advances the sequence counter.

        ``seq`` and ``version`` override the defaults, for tests that build bad frames.
        """
        frame = self.spec.by_name(name)
        if frame.direction != self.direction:
            raise ValueError(f"frame {name!r} goes {frame.direction}, not {self.direction}")
        payload = frame.layout(self.dims).pack(fields or {})
        if seq is None:
            seq = self.seq
            self.seq = (self.seq + 1) & 0xFFFF
        body = self.spec.header.pack(
            self.spec.version if version is None else version,
            frame.id,
            seq,
            timestamp_us & 0xFFFFFFFF,
        )
        body += payload
        return body + _CRC.pack(crc32(body))

    @staticmethod
    def cobs(raw: bytes) -> bytes:
        """COBS-encode a raw frame and append the 0x00 delimiter (the serial wire bytes)."""
        return cobs_encode(raw) + b"\x00"


class FrameDecoder:
    """Checks and decodes raw frames of one direction, counting rejections and loss.

    Parameters
    ----------
    direction
        The direction of frames this side receives (``"device_to_host"`` on the host).
    spec
        The protocol; the project's by default.
    dims
        NX/NU if already known; otherwise learnt from the first ``info`` frame.
    counters
        Shared with the link layer (COBS or CAN), so that one object counts everything.
    """

    def __init__(
        self,
        direction: str = "device_to_host",
        spec: ProtocolSpec | None = None,
        dims: Dims | None = None,
        counters: LinkCounters | None = None,
    ) -> None:
        self.spec = spec or default_spec()
        self.direction = direction
        self.dims = dims
        self.counters = counters if counters is not None else LinkCounters()
        self._expect: int | None = None
        self._types: dict[int, FrameSpec] = {
            fid: f for fid, f in self.spec.frames.items() if f.direction == direction
        }
        self._header = self.spec.header
        self._hsize = self.spec.header.size
        self._min = self.spec.min_frame_bytes
        self._max = self.spec.max_frame_bytes
        self._version = self.spec.version

    def reset_sequence(self) -> None:
        """Forget the last seq: after a reconnect the gap is a time gap, not a frame count."""
        self._expect = None

    def decode(self, raw: bytes, rx_time: float = 0.0) -> Frame | None:
        """Check one raw frame; return it decoded, or ``None`` after counting why not."""
        c = self.counters
        n = len(raw)
        if n < self._min or n > self._max:
            c.length += 1
            return None
        body = raw[:-CRC_BYTES]
        if _CRC.unpack_from(raw, n - CRC_BYTES)[0] != crc32(body):
            c.crc += 1
            return None
        version, type_id, seq, ts = self._header.unpack_from(body)
        if version != self._version:
            c.version += 1
            return None
        spec = self._types.get(type_id)
        if spec is None:
            c.unknown_type += 1
            return None
        payload = body[self._hsize :]
        complete = True
        if spec.needs_dims and self.dims is None:
            prefix = spec.prefix_layout()
            extra = len(payload) - prefix.size
            if extra < 0 or extra % 2:
                c.length += 1
                return None
            fields = prefix.unpack(payload[: prefix.size])
            complete = False
        else:
            layout = spec.layout(self.dims)
            if len(payload) != layout.size:
                c.length += 1
                return None
            fields = layout.unpack(payload)
        c.accepted += 1
        if self._expect is not None:
            gap = (seq - self._expect) & 0xFFFF
            if gap >= 0x8000:
                c.seq_restart += 1
            else:
                c.lost += gap
        self._expect = (seq + 1) & 0xFFFF
        frame = Frame(spec.name, type_id, seq, ts, fields, rx_time, payload, complete, version)
        if spec.name == "info":
            self.dims = Dims(int(fields["nx"]), int(fields["nu"]))
        return frame

    def complete(self, frame: Frame) -> Frame | None:
        """Decode a held (``complete=False``) frame now that the dims are known.

        Returns ``None`` (counting a ``length`` rejection) if its size does not match them.
        """
        if frame.complete:
            return frame
        spec = self.spec.frames[frame.type_id]
        layout = spec.layout(self.dims)
        if len(frame.payload) != layout.size:
            self.counters.length += 1
            self.counters.accepted -= 1
            return None
        frame.fields = layout.unpack(frame.payload)
        frame.complete = True
        return frame


class CobsDeframer:
    """Splits a serial byte stream at 0x00 delimiters and COBS-decodes each piece.

    Empty pieces (two delimiters in a row, which a sender may use to resynchronise) are ignored.
    A piece longer than the largest valid encoding is dropped as one ``length`` rejection
    without being buffered further, so that garbage without zeros cannot grow memory.

    After :meth:`reset` (the port was just opened) the first piece may be the tail of a frame
    sent before anyone listened. It is passed on only if it is a whole valid frame (COBS and
    CRC); otherwise it is dropped and counted as ``resync``, not as a rejection, because it
    says nothing about the link's quality.
    """

    def __init__(self, counters: LinkCounters, max_frame_bytes: int) -> None:
        self.counters = counters
        self._limit = max_encoded_size(max_frame_bytes)
        self._min = 8 + CRC_BYTES
        self._buf = b""
        self._skipping = False
        self._first = False

    def reset(self) -> None:
        """Start over on a freshly opened port: drop a partial piece, resync on the first."""
        self._buf = b""
        self._skipping = False
        self._first = True

    def _first_piece(self, piece: bytes) -> bytes | None:
        self._first = False
        raw = cobs_decode(piece) if len(piece) <= self._limit else None
        if (
            raw is None
            or len(raw) < self._min
            or _CRC.unpack_from(raw, len(raw) - CRC_BYTES)[0] != crc32(raw[:-CRC_BYTES])
        ):
            self.counters.resync += 1
            return None
        return raw

    def feed(self, data: bytes) -> list[bytes]:
        """Consume bytes; return the raw frames completed by them (valid COBS, unchecked CRC)."""
        c = self.counters
        c.rx_bytes += len(data)
        pieces = (self._buf + data).split(b"\x00")
        self._buf = pieces.pop()
        out: list[bytes] = []
        for piece in pieces:
            if self._skipping:
                self._skipping = False
                self._first = False
                continue
            if not piece:
                continue
            if self._first:
                first = self._first_piece(piece)
                if first is not None:
                    out.append(first)
                continue
            if len(piece) > self._limit:
                c.length += 1
                continue
            raw = cobs_decode(piece)
            if raw is None:
                c.cobs += 1
            else:
                out.append(raw)
        if len(self._buf) > self._limit:
            if not self._skipping and not self._first:
                c.length += 1
                self._skipping = True
            self._buf = b""
        return out
