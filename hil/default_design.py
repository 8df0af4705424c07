"""The design ``exo sil`` runs when it is given none: the built-in example, designed first.

Method A at one fixed decay rate is the quick path through the designer (one LMI solve plus
verification, no search): ``exo design --method A --alpha 0.1 --out DIR``, where 0.1 is the
paper's alpha of Scenario C.  It runs as a child process with a time limit, so a stuck
solver cannot hang the harness.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from hil.errors import SilBuildError

__all__ = ["DEFAULT_ALPHA", "design_default"]

DEFAULT_ALPHA = 0.1
DESIGN_TIMEOUT_S = 600


def design_default(workdir: Path, alpha: float = DEFAULT_ALPHA) -> Path:
    """Design the built-in example into ``workdir/design``; return its design.json."""
    out = workdir / "design"
    cmd = [
        sys.executable,
        "-m",
        "designer.cli",
        "design",
        "--method",
        "A",
        "--alpha",
        repr(alpha),
        "--out",
        str(out),
    ]
    try:
        proc = subprocess.run(
            cmd,
            capture_output=True,
            text=True,
            timeout=DESIGN_TIMEOUT_S,
            stdin=subprocess.DEVNULL,
        )
    except subprocess.TimeoutExpired:
        raise SilBuildError(
            f"designing the default example took more than {DESIGN_TIMEOUT_S} s; "
            "give a design.json to `exo sil`"
        ) from None
    path = out / "design.json"
    if proc.returncode != 0 or not path.is_file():
        tail = "\n".join((proc.stdout + proc.stderr).strip().splitlines()[-15:])
        raise SilBuildError(
            f"`exo design --method A --alpha {alpha}` failed (exit {proc.returncode}); give "
            f"a design.json to `exo sil` instead:\n{tail}"
        )
    return path
