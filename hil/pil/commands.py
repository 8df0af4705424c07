"""``exo pil``: the design's real AVR binary, cycle-accurate in simavr, against the SIL's plant.

Runs the scenario of ``exo sil`` (same plant, ADC, bridge and force models, same start and
heartbeat frames) with the firmware built for the ATmega2560 (``make avr PIL=1``), and
reports what only the real binary can tell: cycles per control step, CPU load, the tick to
PWM-update latency, the worst interrupt latency, the stack high-water mark, and the speed of
the simulation.  With ``--compare`` it also runs SIL and checks that the difference is what
timing explains (hil/pil/agreement.py).

Exit status: 0 when every check holds (step within the cycle budget, no overrun, and with
``--compare`` the agreement bound); 1 when one fails; 2 on a user error.
"""

from __future__ import annotations

import argparse
import json
import sys
import tempfile
from pathlib import Path
from typing import Any

import numpy as np

from designer.exceptions import ExoUserError
from firmware.timing import step_budget_cycles

__all__ = ["register", "timing_summary"]


def register(subparsers: Any) -> None:
    """Add ``exo pil`` to the ``exo`` command."""
    p = subparsers.add_parser(
        "pil",
        help="run the real AVR firmware in simavr against the simulated network",
        description=__doc__,
        formatter_class=argparse.RawDescriptionHelpFormatter,
    )
    p.add_argument("design", nargs="?", type=Path,
                   help="design.json (default: the firmware's fixture design of the built-in "
                   "example)")
    p.add_argument("--duration", type=float, default=None,
                   help="simulated seconds (default: the design's simulation.t_end_s)")
    p.add_argument("--out", type=Path, default=Path("out/pil"),
                   help="folder for pil_report.json and pil_trace.npz")
    p.add_argument("--substeps", type=int, default=4,
                   help="plant steps per control period (lockstep resolution, default 4)")
    p.add_argument("--amplitude", default="config",
                   help="disturbance amplitude: `config`, `linear` or newtons (as exo sil)")
    p.add_argument("--pty", type=Path, default=None, metavar="LINK",
                   help="put the firmware's UART on a pseudo-terminal (symlinked at LINK) in "
                   "real time, for `exo host run --port LINK`; the host sends start")
    p.add_argument("--compare", action="store_true",
                   help="also run SIL and check the difference against the timing bound")
    p.set_defaults(func=_run)


def timing_summary(rep: dict[str, Any], rate_hz: float) -> dict[str, Any]:
    """The timing figures of a harness report, with the budget verdicts."""
    f_cpu = float(rep["f_cpu"])
    step = rep["step"]
    period = f_cpu / rate_hz
    budget = step_budget_cycles(rate_hz)
    irq = rep["interrupts"]
    return {
        "step_cycles": {k: step[k] for k in ("count", "min", "median", "max")},
        "step_budget_cycles": budget,
        "step_within_budget": step["count"] > 0 and step["max"] <= budget,
        "cpu_load_at_rate": {
            "median": step["median"] / period,
            "max": step["max"] / period,
            "mean": step["total"] / max(1, step["count"]) / period,
        },
        "actuation_latency_cycles": rep["actuation_latency"],
        "worst_interrupt_latency_cycles": {
            v: irq[v]["worst_latency"] for v in irq
        },
        "stack": rep["stack"],
        "firmware_symbols": rep.get("symbols", {}),
        "mcycles_per_s": rep["mcycles_per_s"],
        "mcycles_per_cpu_s": rep["mcycles_per_cpu_s"],
        "simulated_s": rep["cycles"] / f_cpu,
        "wall_s": rep["wall_s"],
        "step_profile": rep.get("step_profile", [])[:10],
        "max_step_profile": rep.get("max_step_profile", [])[:10],
    }


def _default_design(tmp: Path) -> Path:
    try:
        from hil.default_design import design_default  # the SIL's default, when it exists
    except ImportError:
        from firmware.testing import write_fixture

        return write_fixture(tmp / "design.json")
    return Path(design_default(tmp))


def _run(args: argparse.Namespace) -> int:
    from hil.pil.run import PilOptions, run_pil

    if args.duration is not None and not args.duration > 0:
        raise ExoUserError(f"--duration must be positive, got {args.duration}")
    if args.substeps < 1:
        raise ExoUserError(f"--substeps must be >= 1, got {args.substeps}")
    if args.design is not None and not args.design.is_file():
        raise ExoUserError(f"{args.design}: no such design file")
    with tempfile.TemporaryDirectory(prefix="exo-pil-cli-") as tmp:
        design_path = args.design if args.design is not None else _default_design(Path(tmp))
        if args.pty is not None and args.compare:
            raise ExoUserError("--compare needs the scenario's own start; drop --pty")
        options = PilOptions(duration_s=args.duration, substeps=args.substeps,
                             amplitude=args.amplitude, pty_link=args.pty)
        if args.pty is not None:
            print(f"exo pil: firmware UART on {args.pty} (real time); connect with "
                  f"`exo host run --port {args.pty}`", flush=True)
        result = run_pil(design_path, options, Path(tmp) / "work")
        d = result.design
        report: dict[str, Any] = {
            "design": str(args.design or "default"),
            "design_hash": d.design_hash,
            "ticks": int(result.trace.t.shape[0]),
            "substeps": args.substeps,
            "timing": timing_summary(result.harness, d.control_rate_hz),
            "uart_errors": result.trace.uart_errors,
            "telemetry_frames": len(result.trace.telemetry("tick")[0]),
            "fault_word_max": int(np.max(result.trace.telemetry("fault")[1], initial=0)),
            "undriven_pins": list(result.trace.undriven_pins),
            "harness": result.harness,
        }
        ok = bool(report["timing"]["step_within_budget"])
        if args.compare:
            report["comparison"] = _compare(design_path, result, Path(tmp))
            ok = ok and bool(report["comparison"]["timing_bound"]["ok"])
            ok = ok and bool(report["comparison"]["replay"]["ok"])
    report["checks_passed"] = ok
    args.out.mkdir(parents=True, exist_ok=True)
    (args.out / "pil_report.json").write_text(json.dumps(report, indent=2, default=_jsonable))
    t = result.trace
    np.savez_compressed(args.out / "pil_trace.npz", t=t.t, x=t.x, adc=t.adc, force=t.force,
                        duty=t.duty, direction=t.direction, enable=t.enable)
    _print(report, args.out)
    return 0 if ok else 1


def _jsonable(o: Any) -> Any:
    if isinstance(o, np.ndarray):
        return o.tolist()
    if isinstance(o, np.generic):
        return o.item()
    raise TypeError(type(o).__name__)


def _compare(design_path: Path, result: Any, tmp: Path) -> dict[str, Any]:
    from hil.build import build_sil
    from hil.lockstep import Scenario
    from hil.pil.agreement import timing_bound
    from hil.run import simulate
    from hil.sil_lib import SilFirmware

    d = result.design
    sb = build_sil(design_path, tmp / "sil")
    fw = SilFirmware(sb.library, d.n_x, d.n_u)
    try:
        sil, _ = simulate(d, fw, Scenario(duration_s=result.trace.t.shape[0] * d.Ts))
    finally:
        fw.close()
    from hil.pil.agreement import find_alignment

    tb = timing_bound(d, result.trace, sil, result.harness, result.trace.sub_duty.shape[1])
    al = find_alignment(d, lambda: SilFirmware(sb.library, d.n_x, d.n_u), result.trace)
    n = min(sil.x.shape[0], result.trace.x.shape[0])
    return {
        "ticks": n,
        "sil_max_position_m": float(np.abs(sil.x[:n, : d.n_mass]).max()) if n else 0.0,
        "max_position_dev_m": float(tb.deviation[: d.n_mass].max()),
        "max_velocity_dev_m_s": float(tb.deviation[d.n_mass:].max()),
        "timing_bound": tb.as_dict(),
        "replay": {"offset": al.offset, "report_lag_ticks": al.report_lag,
                   "frames_bit_exact": al.matched, "frames": al.frames,
                   "ok": al.frames > 0 and al.matched == al.frames},
    }


def _print(report: dict[str, Any], out: Path) -> None:
    t = report["timing"]
    s = t["step_cycles"]
    o = sys.stdout
    print(f"exo pil: {report['ticks']} ticks of {report['design']} ({t['simulated_s']:.2f} s "
          f"simulated in {t['wall_s']:.2f} s: {t['mcycles_per_s']:.1f} Mcycles/s wall, "
          f"{t['mcycles_per_cpu_s']:.1f} per CPU second)", file=o)
    print(f"  control step (exo_app_tick): {s['min']} / {s['median']} / {s['max']} cycles "
          f"min / median / max over {s['count']}; budget {t['step_budget_cycles']}: "
          f"{'ok' if t['step_within_budget'] else 'OVER BUDGET'}", file=o)
    load = t["cpu_load_at_rate"]
    print(f"  CPU load at the control rate: median {100 * load['median']:.1f} %, worst "
          f"{100 * load['max']:.1f} %", file=o)
    a = t["actuation_latency_cycles"]
    print(f"  tick -> last PWM write: {a['min']} / {a['median']} / {a['max']} cycles", file=o)
    print(f"  worst interrupt latency (cycles, by vector): "
          f"{t['worst_interrupt_latency_cycles']}", file=o)
    st = t["stack"]
    print(f"  stack high-water mark: {st['max_depth']} bytes seen, {st['painted_depth']} bytes "
          f"by the paint", file=o)
    if "comparison" in report:
        c = report["comparison"]
        tb = c["timing_bound"]
        print(f"  PIL vs SIL over {c['ticks']} ticks: position {c['max_position_dev_m']:.3e} m "
              f"(SIL peak {c['sil_max_position_m']:.3e} m); timing explains up to ratio 1, "
              f"got {tb['ratio']:.3f}: {'ok' if tb['ok'] else 'FAILED'}", file=o)
        rp = c["replay"]
        print(f"  AVR vs SIL arithmetic on the codes each step read: {rp['frames_bit_exact']} of "
              f"{rp['frames']} telemetry frames bit-exact: {'ok' if rp['ok'] else 'FAILED'}",
              file=o)
    print(f"  wrote {out / 'pil_report.json'} and {out / 'pil_trace.npz'}", file=o)
