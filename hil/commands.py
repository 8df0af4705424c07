"""``exo sil``: the firmware compiled natively, in lockstep with the simulated ESA network.

Exit status: 0 when every check that applies holds (deviation from the designer's sampled
loop within its derived bound, ||p||_2 <= mu rho); 1 when one fails; 2 on a user error.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path
from typing import Any

from hil.errors import DesignFileError
from hil.faults import FAULT_KINDS, parse_fault

__all__ = ["register"]


def register(subparsers: Any) -> None:
    """Add ``exo sil`` to the ``exo`` command."""
    p = subparsers.add_parser(
        "sil",
        help="run the firmware natively in lockstep with the simulated network",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument(
        "design",
        nargs="?",
        type=Path,
        help="design.json (default: design the built-in example with method A first)",
    )
    p.add_argument(
        "--duration",
        type=float,
        default=None,
        help="simulated seconds (default: the design's simulation.t_end_s)",
    )
    p.add_argument(
        "--out",
        type=Path,
        default=Path("out/sil"),
        help="folder for sil_trace.csv/.npz, sil_report.json, sil_plot.png",
    )
    p.add_argument("--seed", type=int, default=0, help="seed of the sensor noise")
    p.add_argument(
        "--noise",
        type=float,
        default=0.0,
        metavar="METRES",
        help="standard deviation of the position sensor noise, m (default 0)",
    )
    p.add_argument(
        "--amplitude",
        default="config",
        help="disturbance amplitude: `config` (the design's), `linear` (half the "
        "largest that keeps every ESA below its force range and every position "
        "inside the ADC window) or newtons",
    )
    p.add_argument(
        "--disturbance",
        choices=("exact", "zoh"),
        default="exact",
        help="integrate the cosine exactly (default) or hold it per tick",
    )
    p.add_argument(
        "--fault",
        action="append",
        default=[],
        metavar="KIND@S[:ARG]",
        help=f"inject a fault; KIND one of {', '.join(FAULT_KINDS)}; ARG: ADC "
        "channel or table byte (repeatable)",
    )
    p.add_argument(
        "--library",
        type=Path,
        default=None,
        help="use this prebuilt libexo_sil.so (built from the same design)",
    )
    p.add_argument("--no-plots", action="store_true", help="skip sil_plot.png")
    p.add_argument(
        "--pty",
        action="store_true",
        help="expose the firmware's UART as a pseudo-terminal, paced to real time",
    )
    p.add_argument(
        "--speed",
        type=float,
        default=1.0,
        help="pty mode: simulated seconds per wall second (default 1)",
    )
    p.set_defaults(func=_run)
    from hil.pil.commands import register as register_pil  # `exo pil`, hil/pil/commands.py
    register_pil(subparsers)


def _default_design(tmp: Path) -> Path:
    from hil.default_design import design_default

    return design_default(tmp)


def _run(args: argparse.Namespace) -> int:
    from hil.design_file import load_design
    from hil.run import SilOptions, run_sil

    if args.duration is not None and not args.duration > 0:
        raise DesignFileError(f"--duration must be positive, got {args.duration}")
    if args.noise < 0:
        raise DesignFileError(f"--noise must be >= 0 m, got {args.noise}")
    with tempfile.TemporaryDirectory(prefix="exo-sil-") as tmp:
        design_path = args.design if args.design is not None else _default_design(Path(tmp))
        design = load_design(design_path)
        faults = tuple(parse_fault(f, design.control_rate_hz) for f in args.fault)
        build = _prebuilt(args.library, design_path, Path(tmp)) if args.library else None
        options = SilOptions(
            duration_s=args.duration,
            seed=args.seed,
            noise_std_m=args.noise,
            amplitude=args.amplitude,
            faults=faults,
            disturbance=args.disturbance,
            plots=not args.no_plots, copy_design=args.design is None,
        )
        if args.pty:
            return _run_pty(design_path, options, args, build, Path(tmp))
        result = run_sil(design_path, args.out, options, build)
    _print_summary(result.report, result.files)
    return 0 if result.ok else 1


def _prebuilt(library: Path, design_path: Path, tmp: Path) -> Any:
    from firmware.codegen import codegen
    from hil.build import SilBuild

    if not library.is_file():
        raise DesignFileError(f"--library {library}: no such file")
    return SilBuild(library=library, generated=codegen(design_path, tmp / "generated"))


def _run_pty(
    design_path: Path, options: Any, args: argparse.Namespace, build: Any, tmp: Path
) -> int:
    import dataclasses

    from hil.build import build_sil
    from hil.design_file import load_design
    from hil.lockstep import Lockstep, Scenario
    from hil.pty_bridge import run_pty
    from hil.run import p_norm, resolve_amplitude
    from hil.sil_lib import SilFirmware
    from hil.trace_io import atomic_outputs, trace_writers

    if not args.speed > 0:
        raise DesignFileError(f"--speed must be positive, got {args.speed}")
    if any(f.kind == "heartbeat_loss" for f in options.faults):
        raise DesignFileError(
            "--fault heartbeat_loss does nothing with --pty: the host sends the heartbeats; "
            "stop the host daemon to lose them"
        )
    design = load_design(design_path)
    duration = options.duration_s if options.duration_s is not None else design.t_end_s
    n_ticks = round(duration * design.control_rate_hz)
    amplitude = resolve_amplitude(design, options.amplitude, n_ticks)
    design = dataclasses.replace(design, disturbance_amplitude=amplitude)
    build = build or build_sil(design_path, tmp)
    fw = SilFirmware(build.library, design.n_x, design.n_u)
    scenario = Scenario(
        duration_s=duration,
        seed=options.seed,
        noise_std_m=options.noise_std_m,
        faults=options.faults,
        disturbance=options.disturbance,
        start=False,
        heartbeat_period_s=0.0,
    )
    runner = Lockstep(design, fw, scenario)

    def ready(path: str) -> None:
        print(f"exo sil: firmware UART on {path}", flush=True)
        print(f"exo sil: connect with `exo host run --port {path}`", flush=True)

    try:
        trace, stats = run_pty(runner, args.speed, ready)
    finally:
        fw.close()
    pn = p_norm(design, trace)
    report = {
        "design": str(design_path),
        "design_hash": design.design_hash,
        "mode": "pty",
        "slave_path": stats.slave_path,
        "speed": args.speed,
        "ticks": int(trace.t.shape[0]),
        "bytes_to_host": stats.bytes_to_host,
        "bytes_dropped": stats.bytes_dropped,
        "bytes_from_host": stats.bytes_from_host,
        "late_ticks": stats.late_ticks,
        "stopped_by_signal": stats.stopped_by_signal,
        "disturbance_amplitude_N": amplitude,
        "uart_errors": trace.uart_errors,
    }
    writers = trace_writers(trace, pn, {})
    writers["sil_report.json"] = lambda p: p.write_text(json.dumps(report, indent=2))
    files = atomic_outputs(args.out, writers)
    _print_summary(report, files)
    return 0


def _print_summary(report: dict[str, Any], files: list[Path]) -> None:
    out = sys.stdout
    print(f"exo sil: {report['ticks']} ticks of {report.get('design')}", file=out)
    if "speed_x_realtime" in report:
        print(
            f"  speed: {report['speed_x_realtime']:.0f}x real time ({report['wall_s']:.2f} s wall)",
            file=out,
        )
    comp = report.get("comparison")
    if comp:
        print(
            f"  largest deviation from the designer's sampled loop over "
            f"{comp['ticks_compared']} ticks: position {comp['max_position_m']:.3e} m "
            f"(bound {comp['bound_position_m']:.3e}), velocity "
            f"{comp['max_velocity_m_s']:.3e} m/s (bound {comp['bound_velocity_m_s']:.3e}), "
            f"force {comp['max_force_dev_n']:.3e} N; worst ratio {comp['ratio']:.3f}",
            file=out,
        )
    rep = report.get("replay")
    if rep:
        print(f"  firmware arithmetic vs float on the same ADC readings: x_hat "
              f"{rep['max_xhat_pos_m']:.2e} m (bound {rep['bound_xhat_pos_m']:.2e}), "
              f"u {rep['max_u_n']:.2e} N (bound {rep['bound_u_n']:.2e}), PWM "
              f"{rep['max_force_n']:.2e} N (bound {rep['bound_force_n']:.2e})", file=out)
    if "p_norm_max" in report:
        print(
            f"  max ||p(t)||_2 = {report['p_norm_max']:.4g}, mu rho = "
            f"{report['p_bound_mu_rho']:.4g}",
            file=out,
        )
    for name, check in report.get("checks", {}).items():
        state = (
            ("ok" if check["ok"] else "FAILED")
            if check["applies"]
            else f"not applicable ({check['why']})"
        )
        print(f"  check {name}: {state}", file=out)
    for note in report.get("notes", []):
        print(f"  note: {note}", file=out)
    if report.get("first_safe_tick") is not None:
        print(
            f"  safe state (enable low) first at tick {report['first_safe_tick']}, "
            f"fault word max 0x{report['fault_word_max']:04x}",
            file=out,
        )
    for f in files:
        print(f"  wrote {f}", file=out)
