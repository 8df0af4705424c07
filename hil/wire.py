"""A minimal codec of the telemetry protocol, read from firmware/protocol/protocol.toml.

The harness must talk to the firmware without depending on the host daemon (the PIL harness
reuses it too): start it, send heartbeats, and read the info, telemetry and fault frames back
for its checks.  Everything here is derived from the one spec at run time (field names,
types, ids, header layout, fault bits), so it cannot drift from the C side: COBS framing,
CRC-32/ISO-HDLC over header + payload, little-endian fields, arrays sized by NX/NU.
"""

from __future__ import annotations

import struct
import tomllib
import zlib
from dataclasses import dataclass, field
from importlib import resources
from typing import Any

__all__ = [
    "Frame",
    "FrameDecoder",
    "Spec",
    "cobs_decode",
    "cobs_encode",
    "load_spec",
]

_SCALAR = {"u8": "B", "u16": "H", "u32": "I", "i16": "h", "i32": "i", "f32": "f"}


def cobs_encode(data: bytes) -> bytes:
    """COBS-encode ``data`` (no terminating zero)."""
    out = bytearray()
    block = bytearray()
    for b in data:
        if b == 0:
            out.append(len(block) + 1)
            out += block
            block.clear()
        else:
            block.append(b)
            if len(block) == 254:
                out.append(255)
                out += block
                block.clear()
    out.append(len(block) + 1)
    out += block
    return bytes(out)


def cobs_decode(data: bytes) -> bytes | None:
    """Decode one COBS block (without its zero); None when the codes do not fit.

    Every code byte but the first becomes the zero it stands for, in place, so the loop runs
    once per code with no slicing; a 255 code (a zero-free run of 254, which stands for no
    zero) is removed afterwards.
    """
    n = len(data)
    out = bytearray(data)
    i = 0
    prev = 0
    drop = []
    while i < n:
        code = out[i]
        if code == 0:
            return None
        if i:
            if prev == 255:
                drop.append(i)
            else:
                out[i] = 0
        prev = code
        i += code
    if i != n:
        return None
    for j in reversed(drop):
        del out[j]
    del out[0]
    return bytes(out)


@dataclass(frozen=True)
class Frame:
    """One decoded frame: header fields and the payload's fields by name."""

    name: str
    type_id: int
    seq: int
    timestamp_us: int
    fields: dict[str, Any]


@dataclass(frozen=True)
class Spec:
    """The protocol spec, with the layout of every frame for given NX, NU."""

    version: int
    header: list[tuple[str, str]]
    frames: dict[str, dict[str, Any]]
    faults: dict[str, int]
    results: dict[str, int]
    by_id: dict[int, str] = field(default_factory=dict)

    def _fmt(self, type_name: str, nx: int, nu: int) -> tuple[str, int]:
        if "[" in type_name:
            base, n = type_name[:-1].split("[")
            count = {"NX": nx, "NU": nu}.get(n)
            return _SCALAR[base], int(n) if count is None else count
        return _SCALAR[type_name], 0

    def layout(self, name: str, nx: int, nu: int) -> tuple[str, list[tuple[str, int]]]:
        """struct format of the payload and (field, array length or 0) pairs."""
        fmt, names = "<", []
        for f in self.frames[name]["fields"]:
            code, count = self._fmt(f["type"], nx, nu)
            fmt += f"{count}{code}" if count else code
            names.append((f["name"], count))
        return fmt, names

    def header_format(self) -> str:
        return "<" + "".join(_SCALAR[t] for _, t in self.header)

    def encode(
        self, name: str, seq: int, timestamp_us: int = 0, nx: int = 0, nu: int = 0, **values: Any
    ) -> bytes:
        """A complete frame on the wire: COBS(header | payload | crc32) + 0x00."""
        frame = self.frames[name]
        fmt, names = self.layout(name, nx, nu)
        flat: list[Any] = []
        for fname, count in names:
            v = values[fname]
            flat.extend(v if count else [v])
        hdr = struct.pack(
            self.header_format(), self.version, frame["id"], seq & 0xFFFF, timestamp_us & 0xFFFFFFFF
        )
        body = hdr + struct.pack(fmt, *flat)
        return cobs_encode(body + struct.pack("<I", zlib.crc32(body))) + b"\x00"


def load_spec() -> Spec:
    """Parse protocol.toml from the firmware package."""
    text = resources.files("firmware").joinpath("protocol/protocol.toml").read_text()
    raw = tomllib.loads(text)
    frames = {f["name"]: f for f in raw["frame"]}
    return Spec(
        version=int(raw["version"]),
        header=[(h["name"], h["type"]) for h in raw["header"]],
        frames=frames,
        faults=dict(raw["faults"]),
        results=dict(raw["results"]),
        by_id={int(f["id"]): f["name"] for f in raw["frame"]},
    )


class FrameDecoder:
    """Splits a byte stream at zeros and decodes every valid frame; counts the others.

    Parameters
    ----------
    spec : the protocol spec.
    nx, nu : array sizes of the running design (from its info frame or its design.json).
    """

    def __init__(self, spec: Spec, nx: int, nu: int) -> None:
        self.spec, self.nx, self.nu = spec, nx, nu
        self._buf = bytearray()
        self._hdr = struct.Struct(spec.header_format())
        self._layouts = {
            name: (struct.Struct(fmt), names)
            for name in spec.frames
            for fmt, names in [spec.layout(name, nx, nu)]
        }
        self.errors: dict[str, int] = {"cobs": 0, "crc": 0, "version": 0, "type": 0, "length": 0}

    def feed(self, data: bytes) -> list[Frame]:
        """Decode every frame completed by ``data``."""
        self._buf += data
        out = []
        while True:
            end = self._buf.find(0)
            if end < 0:
                return out
            chunk = bytes(self._buf[:end])
            del self._buf[: end + 1]
            if chunk:
                frame = self._decode(chunk)
                if frame is not None:
                    out.append(frame)

    def _decode(self, chunk: bytes) -> Frame | None:
        raw = cobs_decode(chunk)
        if raw is None or len(raw) < self._hdr.size + 4:
            self.errors["cobs"] += 1
            return None
        body, crc = raw[:-4], struct.unpack("<I", raw[-4:])[0]
        if zlib.crc32(body) != crc:
            self.errors["crc"] += 1
            return None
        version, type_id, seq, ts = self._hdr.unpack_from(body)
        if version != self.spec.version:
            self.errors["version"] += 1
            return None
        name = self.spec.by_id.get(type_id)
        if name is None:
            self.errors["type"] += 1
            return None
        st, names = self._layouts[name]
        payload = body[self._hdr.size :]
        if len(payload) != st.size:
            self.errors["length"] += 1
            return None
        values = st.unpack(payload)
        fields: dict[str, Any] = {}
        i = 0
        for fname, count in names:
            if count:
                fields[fname] = values[i : i + count]
                i += count
            else:
                fields[fname] = values[i]
                i += 1
        return Frame(name=name, type_id=type_id, seq=seq, timestamp_us=ts, fields=fields)
