"""The frame specification, read from ``firmware/protocol/protocol.toml`` at import time.

The TOML file is the one source of truth for every frame between the firmware and the host: the
C header is rendered from it and this module builds the Python layouts from it, so a field added
there appears here with no second edit. Arrays sized ``NX``/``NU`` take their lengths from the
running design (the ``info`` frame); :meth:`FrameSpec.layout` therefore takes those dimensions.
"""

from __future__ import annotations

import re
import struct
import tomllib
from dataclasses import dataclass, field
from functools import cache
from pathlib import Path
from typing import Any

from host.errors import ProtocolSpecError

__all__ = [
    "DEFAULT_SPEC_PATH",
    "CanMap",
    "Dims",
    "FieldSpec",
    "FrameLayout",
    "FrameSpec",
    "ProtocolSpec",
    "default_spec",
    "load_spec",
]

DEFAULT_SPEC_PATH = (
    Path(__file__).resolve().parent.parent / "firmware" / "protocol" / "protocol.toml"
)

# struct codes and sizes of the scalar types the spec may name
_SCALARS: dict[str, str] = {"u8": "B", "u16": "H", "u32": "I", "i16": "h", "i32": "i", "f32": "f"}
_TYPE_RE = re.compile(r"^(u8|u16|u32|i16|i32|f32)(?:\[(NX|NU|[1-9][0-9]*)\])?$")
_HEADER_NAMES = ("version", "type", "seq", "timestamp_us")
_DIRECTIONS = ("device_to_host", "host_to_device")
CRC_BYTES = 4


@dataclass(frozen=True, slots=True)
class Dims:
    """The design's dimensions that size ``NX``/``NU`` arrays (from the ``info`` frame)."""

    nx: int
    nu: int


@dataclass(frozen=True, slots=True)
class FieldSpec:
    """One payload field: a scalar, or an array of ``length`` or of the design dimension ``dim``."""

    name: str
    scalar: str
    length: int | None = None
    dim: str | None = None
    doc: str = ""

    @property
    def is_array(self) -> bool:
        return self.length is not None or self.dim is not None

    @property
    def is_bytes(self) -> bool:
        """A literal-length ``u8`` array is opaque bytes (a hash), shown as hex, not numbers."""
        return self.scalar == "u8" and self.length is not None

    @property
    def type_text(self) -> str:
        if self.dim is not None:
            return f"{self.scalar}[{self.dim}]"
        if self.length is not None:
            return f"{self.scalar}[{self.length}]"
        return self.scalar

    def count(self, dims: Dims | None) -> int:
        """Number of scalars, or raise ``KeyError`` when a design dimension is still unknown."""
        if self.length is not None:
            return self.length
        if self.dim is None:
            return 1
        if dims is None:
            raise KeyError(self.dim)
        return dims.nx if self.dim == "NX" else dims.nu


@dataclass(frozen=True, slots=True)
class FrameLayout:
    """A compiled payload layout for fixed dimensions: one ``struct`` plus how to regroup it."""

    struct: struct.Struct
    # (field name, first index in the flat tuple, count, kind) with kind 0 scalar, 1 list, 2 bytes
    slots: tuple[tuple[str, int, int, int], ...]

    @property
    def size(self) -> int:
        return self.struct.size

    def unpack(self, payload: bytes) -> dict[str, Any]:
        flat = self.struct.unpack(payload)
        out: dict[str, Any] = {}
        for name, start, count, kind in self.slots:
            if kind == 0:
                out[name] = flat[start]
            elif kind == 1:
                out[name] = list(flat[start : start + count])
            else:
                out[name] = flat[start]  # "32s" unpacks to one bytes object
        return out

    def pack(self, values: dict[str, Any]) -> bytes:
        flat: list[Any] = []
        for name, _start, count, kind in self.slots:
            if name not in values:
                raise KeyError(f"missing field {name!r}")
            value = values[name]
            if kind == 0:
                flat.append(value)
            elif kind == 2:
                flat.append(bytes(value))
            else:
                seq = list(value)
                if len(seq) != count:
                    raise ValueError(f"field {name!r} needs {count} values, got {len(seq)}")
                flat.extend(seq)
        return self.struct.pack(*flat)


@dataclass(frozen=True)
class FrameSpec:
    """One frame type of the spec."""

    name: str
    id: int
    direction: str
    doc: str
    fields: tuple[FieldSpec, ...]
    _cache: dict[Any, FrameLayout] = field(default_factory=dict, compare=False, repr=False)

    @property
    def needs_dims(self) -> bool:
        return any(f.dim is not None for f in self.fields)

    def fixed_fields(self) -> tuple[FieldSpec, ...]:
        """The leading fields whose size does not depend on the design (decodable before info)."""
        out: list[FieldSpec] = []
        for f in self.fields:
            if f.dim is not None:
                break
            out.append(f)
        return tuple(out)

    def layout(self, dims: Dims | None) -> FrameLayout:
        """The compiled layout for ``dims``; ``KeyError`` if the frame needs dims and has none."""
        key = dims if self.needs_dims else None
        cached = self._cache.get(key)
        if cached is None:
            cached = _compile(self.fields, key)
            self._cache[key] = cached
        return cached

    def prefix_layout(self) -> FrameLayout:
        """Layout of :meth:`fixed_fields` only."""
        cached = self._cache.get("prefix")
        if cached is None:
            cached = _compile(self.fixed_fields(), None)
            self._cache["prefix"] = cached
        return cached


@dataclass(frozen=True, slots=True)
class CanMap:
    """The CAN identifier map and segmentation constants of the ``[can]`` section."""

    host_to_device_base: int
    device_to_host_base: int
    counter_bits: int
    index_bits: int
    first_segment_data: int
    next_segment_data: int

    def base(self, direction: str) -> int:
        return (
            self.device_to_host_base if direction == "device_to_host" else self.host_to_device_base
        )


@dataclass(frozen=True)
class ProtocolSpec:
    """The whole protocol: version, header, frames by id and name, result and fault codes."""

    path: Path
    version: int
    max_frame_bytes: int
    header: struct.Struct
    header_fields: tuple[FieldSpec, ...]
    frames: dict[int, FrameSpec]
    results: dict[str, int]
    faults: dict[str, int]
    can: CanMap

    def by_name(self, name: str) -> FrameSpec:
        for frame in self.frames.values():
            if frame.name == name:
                return frame
        raise KeyError(name)

    @property
    def min_frame_bytes(self) -> int:
        return self.header.size + CRC_BYTES

    def result_name(self, code: int) -> str:
        for name, value in self.results.items():
            if value == code:
                return name
        return f"result_{code}"

    def fault_names(self, bits: int) -> list[str]:
        return [name for name, value in self.faults.items() if bits & value]


def _compile(fields: tuple[FieldSpec, ...], dims: Dims | None) -> FrameLayout:
    fmt = ["<"]
    slots: list[tuple[str, int, int, int]] = []
    index = 0
    for f in fields:
        count = f.count(dims)
        if f.is_bytes:
            fmt.append(f"{count}s")
            slots.append((f.name, index, count, 2))
            index += 1
        elif f.is_array:
            fmt.append(f"{count}{_SCALARS[f.scalar]}")
            slots.append((f.name, index, count, 1))
            index += count
        else:
            fmt.append(_SCALARS[f.scalar])
            slots.append((f.name, index, 1, 0))
            index += 1
    return FrameLayout(struct.Struct("".join(fmt)), tuple(slots))


def _field(raw: Any, where: str) -> FieldSpec:
    if not isinstance(raw, dict) or "name" not in raw or "type" not in raw:
        raise ProtocolSpecError(f"{where}: every field needs a `name` and a `type`")
    match = _TYPE_RE.match(str(raw["type"]))
    if match is None:
        raise ProtocolSpecError(
            f"{where}: field {raw['name']!r} has type {raw['type']!r}; use one of "
            f"{', '.join(_SCALARS)} optionally followed by [NX], [NU] or [<n>]"
        )
    scalar, size = match.group(1), match.group(2)
    length = int(size) if size is not None and size.isdigit() else None
    dim = size if size in ("NX", "NU") else None
    return FieldSpec(str(raw["name"]), scalar, length, dim, str(raw.get("doc", "")))


def load_spec(path: Path | str = DEFAULT_SPEC_PATH) -> ProtocolSpec:
    """Parse and check a protocol spec.

    Parameters
    ----------
    path
        The TOML file; by default the project's ``firmware/protocol/protocol.toml``.

    Returns
    -------
    ProtocolSpec
        Compiled header, frames by id, result and fault codes, CAN map.

    Raises
    ------
    ProtocolSpecError
        If the file is missing, not TOML, or breaks a rule the codec relies on (header fields,
        unique ids and names, known types, a direction per frame, a ``[can]`` section).
    """
    path = Path(path)
    try:
        data = tomllib.loads(path.read_text(encoding="utf-8"))
    except FileNotFoundError as exc:
        raise ProtocolSpecError(f"{path}: protocol spec not found") from exc
    except tomllib.TOMLDecodeError as exc:
        raise ProtocolSpecError(f"{path}: not valid TOML: {exc}") from exc
    where = str(path)
    header_fields = tuple(_field(h, f"{where} [[header]]") for h in data.get("header", []))
    if tuple(h.name for h in header_fields) != _HEADER_NAMES or any(
        h.is_array for h in header_fields
    ):
        raise ProtocolSpecError(
            f"{where}: [[header]] must be the scalars {', '.join(_HEADER_NAMES)} in that order; "
            f"found {[h.name for h in header_fields]}"
        )
    header = struct.Struct("<" + "".join(_SCALARS[h.scalar] for h in header_fields))
    frames: dict[int, FrameSpec] = {}
    names: set[str] = set()
    for i, raw in enumerate(data.get("frame", [])):
        fwhere = f"{where} [[frame]] #{i + 1}"
        try:
            name, fid, direction = str(raw["name"]), int(raw["id"]), str(raw["direction"])
        except KeyError as exc:
            raise ProtocolSpecError(f"{fwhere}: missing key {exc}") from exc
        if direction not in _DIRECTIONS:
            raise ProtocolSpecError(f"{fwhere} ({name}): direction must be one of {_DIRECTIONS}")
        if fid in frames or name in names or not 0 < fid < 256:
            raise ProtocolSpecError(
                f"{fwhere} ({name}): id {fid:#x} or name repeated or outside 1..255"
            )
        fields = tuple(_field(f, f"{fwhere} ({name})") for f in raw.get("fields", []))
        frames[fid] = FrameSpec(name, fid, direction, str(raw.get("doc", "")), fields)
        names.add(name)
    try:
        can = CanMap(**{k: int(v) for k, v in data["can"].items()})
        version, max_bytes = int(data["version"]), int(data["max_frame_bytes"])
    except (KeyError, TypeError) as exc:
        raise ProtocolSpecError(
            f"{where}: missing or malformed key or [can] section: {exc}"
        ) from exc
    if can.counter_bits + can.index_bits != 8:
        raise ProtocolSpecError(f"{where} [can]: counter_bits + index_bits must be 8")
    return ProtocolSpec(
        path=path,
        version=version,
        max_frame_bytes=max_bytes,
        header=header,
        header_fields=header_fields,
        frames=frames,
        results={str(k): int(v) for k, v in data.get("results", {}).items()},
        faults={str(k): int(v) for k, v in data.get("faults", {}).items()},
        can=can,
    )


@cache
def default_spec() -> ProtocolSpec:
    """The project's spec, parsed once per process."""
    return load_spec(DEFAULT_SPEC_PATH)
