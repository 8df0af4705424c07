"""The frame spec (``firmware/protocol/protocol.toml``) as data for the C template and tests.

Parsed and checked once, by :func:`host.spec.load_spec` (the host's codec reads the same file:
one parser, one set of rules); here its fields get byte offsets, with the array lengths
``NX``/``NU`` resolved from the design's dimensions, so every offset in the rendered
``exo_protocol.h`` is a number the compiler can check against the spec.
"""

from __future__ import annotations

import struct
from dataclasses import dataclass
from pathlib import Path

from host.spec import DEFAULT_SPEC_PATH, CanMap, Dims, FieldSpec
from host.spec import load_spec as load_protocol

__all__ = ["SPEC_PATH", "Field", "Frame", "Spec", "load_spec"]

SPEC_PATH = DEFAULT_SPEC_PATH
_STRUCT = {"u8": "B", "i8": "b", "u16": "H", "i16": "h", "u32": "I", "i32": "i", "f32": "f"}


@dataclass(frozen=True)
class Field:
    name: str
    type: str        # scalar type of one element
    count: int       # 1 for scalars
    offset: int      # from the start of the payload (or of the header)
    is_array: bool

    @property
    def size(self) -> int:
        return struct.calcsize("<" + _STRUCT[self.type]) * self.count


@dataclass(frozen=True)
class Frame:
    name: str
    id: int
    direction: str
    fields: tuple[Field, ...]

    @property
    def payload_len(self) -> int:
        return sum(f.size for f in self.fields)


@dataclass(frozen=True)
class Spec:
    version: int
    max_frame_bytes: int
    header: tuple[Field, ...]
    frames: tuple[Frame, ...]
    results: dict[str, int]
    faults: dict[str, int]
    can: CanMap

    @property
    def header_len(self) -> int:
        return sum(f.size for f in self.header)

    def frame(self, name: str) -> Frame:
        for f in self.frames:
            if f.name == name:
                return f
        raise KeyError(name)


def _fields(specs: tuple[FieldSpec, ...], dims: Dims) -> tuple[Field, ...]:
    out, off = [], 0
    for f in specs:
        fld = Field(f.name, f.scalar, f.count(dims), off, f.is_array)
        out.append(fld)
        off += fld.size
    return tuple(out)


def load_spec(dims: dict[str, int], path: Path = SPEC_PATH) -> Spec:
    """The spec with array lengths from ``dims`` (``{"NX": .., "NU": ..}``), in file order.

    Raises :class:`host.errors.ProtocolSpecError` (a user error) for a malformed file.
    """
    proto = load_protocol(path)
    d = Dims(nx=int(dims["NX"]), nu=int(dims["NU"]))
    return Spec(
        version=proto.version,
        max_frame_bytes=proto.max_frame_bytes,
        header=_fields(proto.header_fields, d),
        frames=tuple(Frame(f.name, f.id, f.direction, _fields(f.fields, d))
                     for f in proto.frames.values()),
        results=dict(proto.results),
        faults=dict(proto.faults),
        can=proto.can,
    )
