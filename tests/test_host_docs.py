"""docs/protocol.md: its frame reference is the spec rendered, and its prose names every frame."""

from __future__ import annotations

from pathlib import Path

from host.protocol_doc import BEGIN, END, render_frames
from host.spec import default_spec

DOC = Path(__file__).resolve().parent.parent / "docs" / "protocol.md"


def test_generated_reference_matches_the_spec():
    text = DOC.read_text()
    i, j = text.index(BEGIN), text.index(END)
    assert text[i : j + len(END) + 1] == render_frames(), (
        "docs/protocol.md is stale: run `python -m host.protocol_doc docs/protocol.md`"
    )


def test_reference_lists_every_frame_with_its_can_id_and_size():
    spec = default_spec()
    text = render_frames(spec)
    for frame in spec.frames.values():
        can_id = spec.can.base(frame.direction) + frame.id
        assert f"### `{frame.name}` — id 0x{frame.id:02X}" in text
        assert f"CAN id 0x{can_id:03X}" in text
        for field in frame.fields:
            assert f"| `{field.name}` | {field.type_text} |" in text
    assert "Frame size: 22 + 2·NX + 2·NU bytes (102 at NX = 32, NU = 8)." in text
