"""Renders the frame reference of ``docs/protocol.md`` from ``protocol.toml`` (Jinja2).

The prose of the document is written by hand; the part between the BEGIN/END markers is
generated, so the document cannot drift from the spec (a test re-renders and compares).
Run ``python -m host.protocol_doc docs/protocol.md`` after changing the spec.
"""

from __future__ import annotations

import sys
from dataclasses import asdict
from pathlib import Path
from typing import Any

import jinja2

from host.spec import CRC_BYTES, Dims, FieldSpec, ProtocolSpec, default_spec

__all__ = ["BEGIN", "END", "render_frames", "update_document"]

BEGIN = "<!-- BEGIN GENERATED FROM protocol.toml"
END = "<!-- END GENERATED FROM protocol.toml -->"
_SIZES = {"u8": 1, "u16": 2, "u32": 4, "i16": 2, "i32": 4, "f32": 4}


def _expr(const: int, terms: dict[str, int]) -> str:
    return " + ".join([str(const)] + [f"{k}·{d}" for d, k in terms.items() if k])


def _offsets(fields: tuple[FieldSpec, ...], start: int) -> tuple[list[dict[str, Any]], int, dict]:
    """Field rows with symbolic offsets (``18 + 2·NX``), and the end as (constant, terms)."""
    const, terms = start, {"NX": 0, "NU": 0}
    rows = []
    for f in fields:
        rows.append(
            {"offset": _expr(const, terms), "name": f.name, "type": f.type_text, "doc": f.doc}
        )
        if f.dim is not None:
            terms[f.dim] += _SIZES[f.scalar]
        else:
            const += _SIZES[f.scalar] * (f.length or 1)
    return rows, const, terms


def render_frames(spec: ProtocolSpec | None = None) -> str:
    """The generated section, markers included."""
    spec = spec or default_spec()
    header_rows, _, _ = _offsets(spec.header_fields, 0)
    frames = []
    for frame in sorted(spec.frames.values(), key=lambda f: f.id):
        rows, const, terms = _offsets(frame.fields, spec.header.size)
        example = ""
        if frame.needs_dims:
            example = str(spec.header.size + frame.layout(Dims(32, 8)).size + CRC_BYTES)
        frames.append(
            {
                "name": frame.name,
                "id": f"0x{frame.id:02X}",
                "direction": frame.direction.replace("_", " "),
                "can_id": f"0x{spec.can.base(frame.direction) + frame.id:03X}",
                "doc": frame.doc or "(no description in the spec)",
                "fields": rows,
                "size": _expr(const + CRC_BYTES, terms),
                "example": example,
            }
        )
    env = jinja2.Environment(
        loader=jinja2.FileSystemLoader(Path(__file__).parent / "templates"),
        trim_blocks=True,
        lstrip_blocks=True,
        keep_trailing_newline=True,
        autoescape=False,
    )
    can = [(k, f"0x{v:03X}" if k.endswith("base") else v) for k, v in asdict(spec.can).items()]
    return env.get_template("protocol_frames.md.j2").render(
        version=spec.version,
        max_frame_bytes=spec.max_frame_bytes,
        header=header_rows,
        header_size=spec.header.size,
        frames=frames,
        results=sorted(spec.results.items(), key=lambda kv: kv[1]),
        faults=[(k, f"0x{v:04X}") for k, v in sorted(spec.faults.items(), key=lambda kv: kv[1])],
        can=can,
    )


def update_document(path: Path | str, spec: ProtocolSpec | None = None) -> bool:
    """Replace the generated section of ``path``; return True if the file changed."""
    path = Path(path)
    text = path.read_text(encoding="utf-8")
    i, j = text.find(BEGIN), text.find(END)
    if i < 0 or j < 0:
        raise ValueError(f"{path}: no generated section ({BEGIN} ... {END})")
    new = text[:i] + render_frames(spec) + text[j + len(END) + 1 :]
    if new != text:
        path.write_text(new, encoding="utf-8")
        return True
    return False


if __name__ == "__main__":
    for arg in sys.argv[1:]:
        print(f"{arg}: {'updated' if update_document(arg) else 'up to date'}")
