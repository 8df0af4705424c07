"""The firmware's sub-commands of ``exo``: ``codegen``, ``build``, ``flash``."""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

__all__ = ["register"]


def _codegen(args: argparse.Namespace) -> int:
    from firmware.codegen import codegen

    g = codegen(args.design, args.out)
    d, f = g.design, g.fmt
    print(f"exo codegen: {args.design} (hash {d.hash_hex[:16]}...) -> "
          + ", ".join(str(p) for p in g.files))
    print(f"  {d.n_x} states, {d.n_u} ESAs, {d.n_periods} period(s), number format "
          f"{g.number_format}, tables {g.tables_bytes} bytes, CRC-32 0x{g.tables_crc:08X}")
    if g.number_format == "fixed":
        for line in g.context["gain_notes"]:
            print(f"  {line}")
    print(f"  LSBs: position {f.pos_lsb:.4g} m, velocity {f.vel_lsb:.4g} m/s "
          f"(range +-{f.v_range:.3g} m/s), force {f.force_lsb:.4g} N")
    return 0


def _build(args: argparse.Namespace) -> int:
    from firmware.build import build

    rep, _gen = build(args.design, args.out, pil=args.pil, sil=not args.no_sil)
    print(rep.text())
    print(f"  hex: {rep.hex}")
    if args.pil:
        from firmware.measure import measure_avr

        m = measure_avr(rep.elf, Path(args.out) / "measure", ms=200)
        print(f"  simavr, {m.steps} control steps (sensors unserved: safe-state path): cycles "
              f"min {m.min_cycles} median {m.median_cycles} max {m.max_cycles} of "
              f"{16_000_000 // _gen.design.firmware['control_rate_hz']} per period; painted "
              f"stack used {m.stack_used} bytes")
    if rep.sil_lib:
        print(f"  SIL library: {rep.sil_lib}")
    if not rep.ok():
        print("exo build: error: the firmware is over budget (see above)", file=sys.stderr)
        return 1
    return 0


def _flash(args: argparse.Namespace) -> int:
    from firmware.flash import flash

    res = flash(args.hex, args.port, dry_run=args.dry_run, timeout_s=args.timeout)
    if args.dry_run:
        print(res.output)
    else:
        print(f"exo flash: {args.hex} written and verified through {res.command[6]}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    p = sub.add_parser("codegen", help="render exo_design.h and exo_protocol.h from a design")
    p.add_argument("design", type=Path, help="design.json written by `exo design`")
    p.add_argument("--out", type=Path, default=Path("build/generated"),
                   help="folder for the headers (default build/generated)")
    p.set_defaults(func=_codegen)

    p = sub.add_parser("build", help="codegen + avr-gcc build + flash/RAM budget report")
    p.add_argument("design", type=Path, help="design.json written by `exo design`")
    p.add_argument("--out", type=Path, default=Path("build"),
                   help="build folder (default build/): generated/, avr/, sil/")
    p.add_argument("--pil", action="store_true",
                   help="PIL variant for simavr (AVR_MCU section), in OUT/avr-pil")
    p.add_argument("--no-sil", action="store_true", help="do not build the SIL library")
    p.set_defaults(func=_build)

    p = sub.add_parser("flash", help="program the Arduino Mega 2560 with avrdude")
    p.add_argument("--port", help="serial port (default: found by USB VID/PID)")
    p.add_argument("--hex", type=Path, default=Path("build/avr/exo.hex"),
                   help="Intel hex file (default build/avr/exo.hex)")
    p.add_argument("--dry-run", action="store_true", help="print the avrdude command only")
    p.add_argument("--timeout", type=float, default=90.0,
                   help="seconds before avrdude is stopped (default 90)")
    p.set_defaults(func=_flash)
