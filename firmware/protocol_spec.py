"""The frame spec (``firmware/protocol/protocol.toml``) as data for the C template and tests.

Array lengths ``NX``/``NU`` are resolved with the design's dimensions, so every offset in the
rendered ``exo_protocol.h`` is a number the compiler can check against the spec.
"""

from __future__ import annotations

import re
import tomllib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from designer.exceptions import ExoUserError

__all__ = ["SPEC_PATH", "CanSpec", "Field", "Frame", "Spec", "load_spec"]

SPEC_PATH = Path(__file__).parent / "protocol" / "protocol.toml"
SCALAR_SIZE = {"u8": 1, "i8": 1, "u16": 2, "i16": 2, "u32": 4, "i32": 4, "f32": 4}
_ARRAY = re.compile(r"^(u8|i8|u16|i16|u32|i32|f32)\[([A-Z]+|\d+)\]$")


@dataclass(frozen=True)
class Field:
    name: str
    type: str        # scalar type of one element
    count: int       # 1 for scalars
    offset: int      # from the start of the payload (or of the header)
    is_array: bool

    @property
    def size(self) -> int:
        return SCALAR_SIZE[self.type] * self.count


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
class CanSpec:
    host_to_device_base: int
    device_to_host_base: int
    counter_bits: int
    index_bits: int
    first_segment_data: int
    next_segment_data: int


@dataclass(frozen=True)
class Spec:
    version: int
    max_frame_bytes: int
    header: tuple[Field, ...]
    frames: tuple[Frame, ...]
    results: dict[str, int]
    faults: dict[str, int]
    can: CanSpec

    @property
    def header_len(self) -> int:
        return sum(f.size for f in self.header)

    def frame(self, name: str) -> Frame:
        for f in self.frames:
            if f.name == name:
                return f
        raise KeyError(name)


def _fields(raw: list[dict[str, Any]], dims: dict[str, int], where: str) -> tuple[Field, ...]:
    out, off = [], 0
    for f in raw:
        t = f["type"]
        if t in SCALAR_SIZE:
            fld = Field(f["name"], t, 1, off, False)
        else:
            m = _ARRAY.match(t)
            if not m:
                raise ExoUserError(f"{SPEC_PATH}: {where}.{f['name']}: unknown type {t!r}")
            n = m.group(2)
            count = int(n) if n.isdigit() else dims[n]
            fld = Field(f["name"], m.group(1), count, off, True)
        out.append(fld)
        off += fld.size
    return tuple(out)


def load_spec(dims: dict[str, int], path: Path = SPEC_PATH) -> Spec:
    """Parse the spec with array lengths from ``dims`` (``{"NX": .., "NU": ..}``)."""
    raw = tomllib.loads(path.read_text())
    frames = tuple(
        Frame(f["name"], int(f["id"]), f["direction"],
              _fields(f.get("fields", []), dims, f["name"]))
        for f in raw["frame"]
    )
    return Spec(
        version=int(raw["version"]),
        max_frame_bytes=int(raw["max_frame_bytes"]),
        header=_fields(raw["header"], dims, "header"),
        frames=frames,
        results={k: int(v) for k, v in raw["results"].items()},
        faults={k: int(v) for k, v in raw["faults"].items()},
        can=CanSpec(**{k: int(v) for k, v in raw["can"].items()}),
    )
