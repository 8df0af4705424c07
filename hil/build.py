"""Turn a design.json into a loaded SIL firmware: codegen, native build, load.

``exo codegen`` (``firmware.codegen.codegen``) renders the headers into a private folder, and
the firmware's Makefile (target ``sil``) compiles the portable core with the SIL HAL against
them.  Each build goes into its own folder, so concurrent runs (tests, engineers) never load
each other's library.
"""

from __future__ import annotations

import os
import subprocess
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from hil.errors import SilBuildError

__all__ = ["FIRMWARE_DIR", "SilBuild", "build_sil"]

FIRMWARE_DIR = Path(__file__).resolve().parent.parent / "firmware"
BUILD_TIMEOUT_S = 300


@dataclass(frozen=True)
class SilBuild:
    """A built SIL library and what codegen computed for it (``firmware.codegen.Generated``)."""

    library: Path
    generated: Any

    @property
    def fmt(self) -> Any:
        """The fixed-point formats (``firmware.quantise.FixedFormat``)."""
        return self.generated.fmt


def build_sil(design_path: Path, workdir: Path) -> SilBuild:
    """Generate the headers of ``design_path`` and build ``libexo_sil.so`` under ``workdir``.

    Raises
    ------
    SilBuildError
        When make fails (its output is quoted) or does not produce the library.
    """
    from firmware.codegen import codegen  # the firmware engineer's API

    gen_dir = workdir / "generated"
    build_dir = workdir / "build"
    generated = codegen(design_path, gen_dir)
    cmd = [
        "make",
        "-C",
        str(FIRMWARE_DIR),
        "sil",
        f"GENERATED_DIR={gen_dir}",
        f"BUILD_DIR={build_dir}",
    ]
    try:
        proc = subprocess.run(
            cmd,
            capture_output=True,
            text=True,
            timeout=BUILD_TIMEOUT_S,
            stdin=subprocess.DEVNULL,
            env={**os.environ, "MAKEFLAGS": ""},
        )
    except FileNotFoundError:
        raise SilBuildError("`make` is not installed; run scripts/setup.sh") from None
    except subprocess.TimeoutExpired:
        raise SilBuildError(f"`{' '.join(cmd)}` took more than {BUILD_TIMEOUT_S} s") from None
    if proc.returncode != 0:
        tail = "\n".join((proc.stdout + proc.stderr).strip().splitlines()[-25:])
        raise SilBuildError(
            f"building the SIL library failed (`{' '.join(cmd)}`, exit {proc.returncode}):\n{tail}"
        )
    library = build_dir / "sil" / "libexo_sil.so"
    if not library.is_file():
        found = sorted(build_dir.rglob("libexo_sil.so"))
        if not found:
            raise SilBuildError(
                f"`{' '.join(cmd)}` succeeded but wrote no libexo_sil.so under {build_dir}"
            )
        library = found[0]
    return SilBuild(library=library, generated=generated)
