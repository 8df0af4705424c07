"""Designs and builds for the harness's tests, benchmark and end-to-end test.

``fixture_path`` writes the firmware's fixture design (an LQR gain, not a robust design;
firmware/testing.py) with optional firmware overrides, re-hashed so codegen accepts it.
``default_design_path`` runs the real designer (method A at a fixed alpha), see
hil/default_design.py.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from firmware.design_io import canonical_hash
from firmware.testing import fixture_design, write_fixture

__all__ = ["fixture_path", "shared_default_design"]


def fixture_path(path: Path, **firmware: Any) -> Path:
    """Write a fixture design.json with ``firmware`` fields overridden (in both copies)."""
    doc = fixture_design()
    for key, value in firmware.items():
        doc["firmware"][key] = value
        doc["config"]["firmware"][key] = value
    doc["hash"] = canonical_hash(doc)
    return write_fixture(path, doc)


def shared_default_design(base: Path) -> Path:
    """The built-in example designed once under ``base`` (a test session's temp root).

    Designing takes seconds; the SIL test modules that need a real design share this one.
    """
    from hil.default_design import design_default

    work = base / "sil-default-design"
    path = work / "design" / "design.json"
    if not path.is_file():
        work.mkdir(parents=True, exist_ok=True)
        design_default(work)
    return path
