"""The ``exo`` command: one entry point, one sub-command module per part of the toolchain.

Each part registers its own sub-commands through a ``register(subparsers)`` function, so the
designer, the firmware tools, the SIL/PIL harnesses and the host daemon stay independent.
A user mistake (:class:`~designer.exceptions.ExoUserError`) prints its message and exits 2,
never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence

from designer.exceptions import ExoUserError

__all__ = ["main"]

# Modules that contribute sub-commands, in the order they appear in `exo --help`.
COMMAND_MODULES = (
    "designer.commands",
    "firmware.commands",
    "hil.commands",
    "host.commands",
)


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="exo",
        description="exomuscle: robust control and actuator selection for ESA networks, "
        "from the model to the running firmware.",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name in COMMAND_MODULES:
        try:
            module = importlib.import_module(name)
        except ModuleNotFoundError as exc:
            if exc.name != name:
                raise
            continue
        module.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.func(args) or 0)
    except ExoUserError as exc:
        print(f"exo {args.command}: error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        print(f"exo {args.command}: interrupted", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
