"""One ``exo sil`` run: build, lockstep, compare, check, write — the harness's top level.

Kept apart from the command line so that tests, the benchmark and the end-to-end test call
exactly what ``exo sil`` does.
"""

from __future__ import annotations

import dataclasses
import json
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from designer.sampled import SampledTrace
from hil.build import SilBuild, build_sil
from hil.compare import (
    Deviation,
    deviation,
    deviation_bound,
    error_budget,
    linear_amplitude,
    reference,
    replay,
)
from hil.design_file import SilDesign, load_design
from hil.errors import DesignFileError
from hil.faults import Fault
from hil.lockstep import Lockstep, Scenario, SilTrace
from hil.sil_lib import SilFirmware
from hil.thermal import coil_temperatures, thermal_config

__all__ = ["SilOptions", "SilResult", "p_norm", "resolve_amplitude", "run_sil", "simulate"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class SilOptions:
    """What ``exo sil`` was asked for (see hil/commands.py for the flags)."""

    duration_s: float | None = None
    seed: int = 0
    noise_std_m: float = 0.0
    amplitude: str = "config"
    faults: tuple[Fault, ...] = ()
    disturbance: str = "exact"
    plots: bool = True
    copy_design: bool = False  # also write the design.json run into the output folder


@dataclass
class SilResult:
    """Everything a run produced; ``report`` is what ``sil_report.json`` holds."""

    design: SilDesign
    trace: SilTrace
    ref: SampledTrace | None
    dev: Deviation | None
    p_norm: Array
    report: dict[str, Any]
    files: list[Path] = field(default_factory=list)
    temperatures_C: Array | None = None

    @property
    def ok(self) -> bool:
        return bool(self.report["checks_passed"])


def resolve_amplitude(design: SilDesign, text: str, n_ticks: int) -> float:
    """``config`` (the design's), ``linear`` (largest keeping the loop linear, halved) or N."""
    if text == "config":
        return design.disturbance_amplitude
    if text == "linear":
        return linear_amplitude(design, n_ticks)
    try:
        value = float(text)
    except ValueError:
        value = -1.0
    if not value >= 0:
        raise DesignFileError(
            f"--amplitude {text!r}: give `config`, `linear` or a non-negative number of newtons"
        )
    return value


def p_norm(design: SilDesign, trace: SilTrace) -> Array:
    """||p(t_k)||_2 with p = C x + D F, F the force the ESAs applied."""
    return np.linalg.norm(trace.x @ design.C.T + trace.force @ design.D.T, axis=1)


def simulate(
    design: SilDesign, firmware: SilFirmware, scenario: Scenario
) -> tuple[SilTrace, float]:
    """Run a scenario; return the trace and the wall time of the loop (s)."""
    runner = Lockstep(design, firmware, scenario)
    t0 = time.perf_counter()
    trace = runner.run()
    return trace, time.perf_counter() - t0


def _first(mask: NDArray[np.bool_]) -> int | None:
    idx = np.flatnonzero(mask)
    return int(idx[0]) if idx.size else None


def run_sil(
    design_path: Path,
    out_dir: Path | None,
    options: SilOptions,
    build: SilBuild | None = None,
) -> SilResult:
    """Build (unless ``build`` is given), run, compare with the designer, check, write."""
    design = load_design(design_path)
    duration = options.duration_s if options.duration_s is not None else design.t_end_s
    if not duration > 0:
        raise DesignFileError(f"--duration must be positive, got {duration}")
    n_ticks = round(duration * design.control_rate_hz)
    amplitude = resolve_amplitude(design, options.amplitude, n_ticks)
    design = dataclasses.replace(design, disturbance_amplitude=amplitude)
    with tempfile.TemporaryDirectory(prefix="exo-sil-build-") as tmp:
        build = build or build_sil(design_path, Path(tmp))
        fw = SilFirmware(build.library, design.n_x, design.n_u)
        top = fw.top
        try:
            scenario = Scenario(
                duration_s=duration,
                seed=options.seed,
                noise_std_m=options.noise_std_m,
                faults=options.faults,
                disturbance=options.disturbance,  # type: ignore[arg-type]
            )
            trace, wall = simulate(design, fw, scenario)
        finally:
            fw.close()
    pn = p_norm(design, trace)
    report = _check(design, build, trace, pn, options, duration, amplitude, wall)
    temps = _temperatures(design, design_path, trace, top, report)
    result = SilResult(
        design=design,
        trace=trace,
        ref=report.pop("_ref"),
        dev=report.pop("_dev"),
        p_norm=pn,
        report=report,
        temperatures_C=temps,
    )
    if out_dir is not None:
        result.files = _write(result, out_dir, options, design_path)
    return result


def _temperatures(
    design: SilDesign, design_path: Path, trace: SilTrace, top: int, report: dict[str, Any]
) -> Array | None:
    """Coil temperatures from the bridges' voltages, checked against the design's limit."""
    th = thermal_config(design_path)
    if th is None:
        return None
    temps = coil_temperatures(trace, top, design.supply_voltage, design.control_rate_hz, th)
    peak = temps.max(axis=0)
    report["temperature_C"] = {"max_per_esa": peak.tolist(), "limit": th.limit_C,
                               "ambient": th.ambient_C}
    report["checks"]["temperatures_below_limit"] = {
        "applies": True, "ok": bool(peak.max() <= th.limit_C)
    }
    report["checks_passed"] = all(c["ok"] for c in report["checks"].values() if c["applies"])
    return temps


def _check(
    design: SilDesign,
    build: SilBuild,
    trace: SilTrace,
    pn: Array,
    options: SilOptions,
    duration: float,
    amplitude: float,
    wall: float,
) -> dict[str, Any]:
    n = trace.t.shape[0]
    fault_ticks = [f.tick for f in options.faults]
    # the reference knows neither faults nor a second period: compare before either
    horizon = min([n, *fault_ticks])
    own_fault = _first(trace.fault != 0)  # the firmware faulted by itself (e.g. range)
    if own_fault is not None:
        horizon = min(horizon, own_fault)
    if len(design.schedule_order) > 1:
        horizon = min(horizon, round(design.schedule_dwell_s[0] * design.control_rate_hz))
    report: dict[str, Any] = {
        "design": str(design.source),
        "design_hash": design.design_hash,
        "duration_s": duration,
        "ticks": n,
        "seed": options.seed,
        "noise_std_m": options.noise_std_m,
        "disturbance_amplitude_N": amplitude,
        "disturbance_mode": options.disturbance,
        "wall_s": wall,
        "speed_x_realtime": duration / wall if wall > 0 else float("inf"),
        "uart_bytes": trace.uart_bytes,
        "uart_errors": trace.uart_errors,
        "frames": {
            name: len(trace.frames_named(name))
            for name in ("info", "telemetry", "ack", "fault_event", "pong")
        },
        "first_safe_tick": _first(trace.enable == 0),
        "fault_word_max": int(np.max(trace.fault)) if n else 0,
        "faults_injected": [dataclasses.asdict(f) for f in options.faults],
    }
    ref = dev = None
    checks: dict[str, Any] = {}
    if horizon > 1:
        ref = reference(design, horizon, amplitude)
        budget = error_budget(design, build.fmt, ref)
        bound = deviation_bound(design, budget, horizon)
        sub = dataclasses.replace(
            trace, x=trace.x[:horizon], force=trace.force[:horizon], u=trace.u[:horizon]
        )
        dev = deviation(sub, ref, bound)
        report["comparison"] = {
            "ticks_compared": horizon,
            **dataclasses.asdict(dev),
            "error_budget": budget.parts,
        }
        rep = replay(design, trace, build.fmt, horizon)
        report["replay"] = dataclasses.asdict(rep)
        checks["firmware_arithmetic_within_rounding"] = {"applies": True, "ok": rep.ok}
        if options.noise_std_m > 0:
            checks["deviation_within_bound"] = {
                "applies": False,
                "why": "Gaussian sensor noise has no bound; the firmware-arithmetic check, "
                "which replays the noisy readings, still applies",
            }
        elif dev.saturated:
            checks["deviation_within_bound"] = {
                "applies": False,
                "why": "an ESA saturated: the loops are not linear and the l1 bound does not "
                "hold; use --amplitude linear for a comparison",
            }
        else:
            checks["deviation_within_bound"] = {"applies": True, "ok": dev.ratio <= 1.0}
    mu = max(design.mus)
    p_bound = mu * design.rho
    report["p_norm_max"] = float(pn.max()) if n else 0.0
    report["p_bound_mu_rho"] = p_bound
    if mu > 0 and fault_ticks == []:
        checks["p_within_mu_rho"] = {"applies": True, "ok": bool(pn.max() <= p_bound)}
    else:
        checks["p_within_mu_rho"] = {
            "applies": False,
            "why": "the design certifies no mu" if mu <= 0 else "faults were injected",
        }
    notes = []
    if dev is not None and dev.saturated:
        notes.append(
            f"the disturbance amplitude {amplitude:.4g} N drives an ESA to its force range "
            f"{design.max_force:.4g} N (force-voltage map at {design.supply_voltage:g} V): the "
            "loop is not the linear loop the design certifies; `--amplitude linear` runs the "
            f"largest amplitude that stays linear, halved ({linear_amplitude(design, n):.4g} N)"
        )
    if own_fault is not None:
        notes.append(
            f"the firmware latched fault 0x{int(trace.fault[own_fault]):04x} at tick {own_fault} "
            f"by itself and went to the safe state; the comparisons stop there"
        )
    report["notes"] = notes
    report["checks"] = checks
    report["checks_passed"] = all(c["ok"] for c in checks.values() if c["applies"])
    report["_ref"], report["_dev"] = ref, dev
    return report


def _write(
    result: SilResult, out_dir: Path, options: SilOptions, design_path: Path
) -> list[Path]:
    from hil.trace_io import atomic_outputs, trace_writers

    extra: dict[str, Array] = {}
    if result.ref is not None:
        extra = {"ref_t": result.ref.t, "ref_x": result.ref.x, "ref_u": result.ref.u}
    if result.temperatures_C is not None:
        extra["coil_temperature_C"] = result.temperatures_C
    writers = trace_writers(result.trace, result.p_norm, extra)
    writers["sil_report.json"] = lambda p: p.write_text(
        json.dumps(result.report, indent=2, default=float)
    )
    if options.copy_design:
        text = Path(design_path).read_text()
        writers["design.json"] = lambda p: p.write_text(text)
    if options.plots:
        from hil.plots import plot_run

        writers["sil_plot.png"] = lambda p: plot_run(
            p,
            result.trace,
            result.ref,
            result.p_norm,
            result.report["p_bound_mu_rho"],
            Path(result.design.source).name,
            result.temperatures_C,
            (result.report.get("temperature_C") or {}).get("limit"),
        )
    return atomic_outputs(out_dir, writers)
