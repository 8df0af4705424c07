"""One ``exo pil`` run: the AVR build of a design in simavr against the SIL's plant.

The plant, the ADC model and the bridge/force model are the SIL's own (hil/plant.py,
hil/adc.py, hil/actuator.py); only the time base differs.  The harness stops the CPU every
``Ts / substeps`` (default 4 per control period), on a grid that starts at the firmware's
first Timer1 tick (``--sync-vector``), so every tick is a lockstep boundary as in SIL:

* at a boundary the plant reports x(t) as ADC codes, which the ADC serves to conversions that
  *start* before the next boundary (sample and hold at the start, as the hardware does);
* the PWM, direction and enable registers read at a boundary drive the plant until the next
  one; a PWM update written mid-substep therefore acts up to ``Ts / substeps`` late;
* the plant is frozen at rest until the firmware runs: the ``start`` frame is sent after
  the info frame, early in a control period, so the firmware processes it at the next tick;
  that tick is t = 0 of the scenario, matching SIL's tick 0.

Differences to SIL that remain, all from timing (see hil/pil/agreement.py for the bound):
when each channel is sampled inside the period, when the new PWM takes effect, and the
fast-PWM duty (OCR + 1) / (TOP + 1) against SIL's OCR / TOP.
"""

from __future__ import annotations

import dataclasses
import os
import re
import subprocess
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import numpy as np
from numpy.typing import NDArray

from firmware.pins import PinMap, validate_pin_map
from hil.actuator import ActuatorModel
from hil.adc import ADC_CHANNELS, AdcModel
from hil.design_file import SilDesign, load_design
from hil.pil.harness import F_CPU, REPO_ROOT, HarnessError, build_harness, run_with_plant
from hil.pil.plant_link import Drive, Reply, Snapshot, drive_from_snapshot
from hil.plant import DisturbanceMode, Plant
from hil.wire import Frame, FrameDecoder, Spec, load_spec

__all__ = [
    "STEP_SYMBOL",
    "TICK_VECTOR",
    "NetworkPlant",
    "PilBuild",
    "PilOptions",
    "PilResult",
    "PilTrace",
    "build_pil_firmware",
    "run_pil",
]

Array = NDArray[np.float64]
FIRMWARE_DIR = REPO_ROOT / "firmware"
STEP_SYMBOL = "exo_app_tick"  # the full control step (firmware/core/app.h)
TICK_VECTOR = 17  # TIMER1_COMPA on the ATmega2560: the control tick
# Read back at the end: the firmware's own step timer and its painted-stack scan.
FIRMWARE_SYMBOLS = ("exo_step_cycles_max", "exo_step_cycles_last", "hal_avr_stack_free")


@dataclass(frozen=True)
class PilOptions:
    """What ``exo pil`` was asked for."""

    duration_s: float | None = None
    substeps: int = 4
    amplitude: str = "config"
    disturbance: DisturbanceMode = "exact"
    seed: int = 0
    noise_std_m: float = 0.0
    positive_dir_level: int = 0
    timeout_s: float | None = None  # wall-clock limit; default from the duration
    pty_link: Path | None = None  # UART on a pseudo-terminal (linked here), in real time


@dataclass
class PilTrace:
    """Row k is control tick k after ``start`` (t = k Ts), as in :class:`hil.lockstep.SilTrace`.

    ``x`` is the plant state at t_k, ``adc`` the codes served from t_k, ``force`` the mean
    force over [t_k, t_k + Ts), ``duty``/``direction``/``enable`` the drive read at the
    first boundary after t_k; ``frames`` the decoded UART frames with the tick they ended in.
    """

    t: Array
    x: Array
    adc: NDArray[np.uint16]
    force: Array
    duty: Array
    direction: NDArray[np.uint8]
    enable: NDArray[np.uint8]
    frames: list[tuple[int, Frame]] = field(default_factory=list)
    scales: dict[str, float] = field(default_factory=dict)
    uart_errors: dict[str, int] = field(default_factory=dict)
    start_cycle: int = 0
    undriven_pins: tuple[int, ...] = ()
    sub_duty: Array | None = None  # (ticks + 1, substeps, n_u): drive at every boundary
    sub_dir: NDArray[np.uint8] | None = None
    sub_en: NDArray[np.uint8] | None = None
    sub_codes: NDArray[np.uint16] | None = None  # ADC codes served from every boundary
    # per tick and channel: the boundary (k * substeps + m, from t = 0; negative before it)
    # whose code the tick's step read, from the harness's --provenance; -1 for no step
    provenance: NDArray[np.int64] | None = None

    def telemetry(self, name: str) -> tuple[NDArray[np.int64], NDArray[Any]]:
        """(tick, values) of a telemetry field over the run's telemetry frames."""
        rows = [(k, f.fields[name]) for k, f in self.frames if f.name == "telemetry" and k >= 0]
        ticks = np.array([k for k, _ in rows], dtype=np.int64)
        return ticks, np.array([v for _, v in rows])


class NetworkPlant:
    """The ESA network behind the PIL harness (a :class:`hil.pil.plant_link.PilPlant`)."""

    def __init__(
        self,
        design: SilDesign,
        pins: PinMap,
        substeps: int,
        n_ticks: int,
        options: PilOptions,
        spec: Spec | None = None,
        host_driven: bool = False,
    ) -> None:
        if substeps < 1:
            raise HarnessError(f"substeps must be >= 1, got {substeps}")
        cycles = F_CPU * design.Ts / substeps
        if abs(cycles - round(cycles)) > 1e-9:
            raise HarnessError(
                f"Ts / substeps = {design.Ts / substeps} s is not a whole number of 16 MHz "
                "cycles; choose substeps dividing the tick's cycle count"
            )
        self.design, self.pins, self.N, self.n_ticks = design, pins, substeps, n_ticks
        self.cycles_per_sub = round(cycles)
        self.plant = Plant(design.A, design.Bu, design.Bd, design.Ts / substeps,
                           design.disturbance_omega, options.disturbance)
        self.adc = AdcModel(design.adc, options.noise_std_m, options.seed)
        # duty arrives as a fraction of the period: TOP = 1 makes the model's count the fraction
        self.act = ActuatorModel(1, design.supply_voltage, design.force_per_volt,
                                 design.force_offset, options.positive_dir_level)
        self.spec = spec or load_spec()
        self.decoder = FrameDecoder(self.spec, design.n_x, design.n_u)
        hb = design.heartbeat_timeout_ms
        self.hb_ticks = max(1, round(hb / 4000.0 * design.control_rate_hz)) if hb > 0 else 0
        self.tx_seq = 0
        self.n = 0  # boundaries served
        self.start_sent_at: int | None = None
        self.start_acked = False
        # --pty: the host on the pseudo-terminal sends `start`; the plant runs from the first
        # tick and the UART bytes never reach this side.
        self.host_driven = host_driven
        self.run_from: int | None = 1 if host_driven else None  # exchange of tick 0
        self.force = np.zeros(design.n_u)
        self.recent: dict[int, Drive] = {}
        self.period = -1
        self.frames: list[tuple[int, Frame]] = []
        self.scales: dict[str, float] = {}
        self.undriven: set[int] = set()
        n, d = n_ticks, design
        self.x = np.zeros((n, d.n_x))
        self.codes = np.zeros((n, ADC_CHANNELS), dtype=np.uint16)
        self.F = np.zeros((n, d.n_u))
        self.duty = np.zeros((n, d.n_u))
        self.dir = np.zeros((n, d.n_u), dtype=np.uint8)
        self.en = np.zeros(n, dtype=np.uint8)
        # the drive at every boundary: when, inside its period, each output changed
        self.sub_duty = np.zeros((n + 1, substeps, d.n_u))
        self.sub_dir = np.zeros((n + 1, substeps, d.n_u), dtype=np.uint8)
        self.sub_en = np.zeros((n + 1, substeps), dtype=np.uint8)
        self.sub_codes = np.zeros((n + 1, substeps, ADC_CHANNELS), dtype=np.uint16)
        self.set_period(0)

    def set_period(self, period: int) -> None:
        if period != self.period and 0 <= period < len(self.design.gammas):
            self.period = period
            self.plant.set_disturbance(
                self.design.disturbance_amplitude * self.design.disturbance_mask(period)
            )

    def _frame(self, name: str, **values: Any) -> bytes:
        data = self.spec.encode(name, self.tx_seq, 0, **values)
        self.tx_seq = (self.tx_seq + 1) & 0xFFFF
        return data

    def tick_of_boundary(self) -> int:
        """Scenario tick of the current boundary (negative before ``start``)."""
        if self.run_from is None:
            return -1
        return (self.n - self.run_from) // self.N

    def respond(self, snap: Snapshot) -> Reply:
        n, N = self.n, self.N
        running = self.run_from is not None and n > self.run_from
        if running:
            self.plant.step(self.force)  # [previous boundary, this one) with its drive
        drive = drive_from_snapshot(snap, self.pins)
        if self.run_from is not None:  # before hal_init the pins are inputs, as on the board
            self.undriven.update(drive.undriven)
        self.recent[n] = drive
        self.recent.pop(n - 4 * N, None)
        for frame in self.decoder.feed(snap.uart):
            self.frames.append((self.tick_of_boundary(), frame))
            if frame.name == "info" and not self.scales:
                self.scales = {key: float(frame.fields[key])
                               for key in ("position_lsb", "velocity_lsb", "force_lsb")}
            elif frame.name == "telemetry":
                self.set_period(int(frame.fields["period"]))
            elif (frame.name == "ack"
                  and frame.fields["command_type"] == self.spec.frames["start"]["id"]):
                self.start_acked = True
        # t = 0 is the tick whose step first drives the bridges, as SIL's tick 0 is the first
        # tick run after `start`: the write is seen at the first boundary after it.
        if self.run_from is None and self.start_sent_at is not None and self._driving(drive):
            self._begin(n)
        out = b""
        # Early in a period, once the firmware has announced itself.
        # (exchange 0 is at cycle 0, exchange 1 the first tick: tick boundaries are n = 1 + j N)
        if self.start_sent_at is None and self.scales and n >= 1 and (n - 1) % N <= (N - 1) // 2:
            out = self._frame("start")
            self.start_sent_at = n
        k = self.tick_of_boundary()
        self.force = self._force(drive)
        x = self.plant.x
        codes = self.adc.counts(x[: self.design.n_mass])
        stop = False
        if self.run_from is not None:
            if 0 <= k <= self.n_ticks:
                self._record(k, n - self.run_from, x, codes, drive)
            if self.hb_ticks and (n - self.run_from) % (N * self.hb_ticks) == 0:
                out += self._frame("heartbeat")
            stop = k >= self.n_ticks
        self.n = n + 1
        return Reply(adc=codes.copy(), stop=stop, uart=out)

    def _force(self, drive: Drive) -> Array:
        if self.run_from is None:
            return np.zeros(self.design.n_u)
        return self.act.force(drive.duty, drive.direction, drive.enable)

    def _driving(self, drive: Drive) -> bool:
        if self.pins.enable is not None:
            return bool(drive.enable)
        return bool(np.any(drive.duty > 0))

    def _begin(self, n: int) -> None:
        """The step that first drove the outputs ran in the tick before boundary ``n``.

        Its tick is t = 0.  The plant was held at rest until now; advance it over the
        boundaries since t = 0 with the drive each of them saw (the conversions for tick 0
        saw x = 0, which is the state at t = 0).
        """
        b0 = 1 + ((n - 2) // self.N) * self.N  # the tick boundary before the write
        self.run_from = b0
        for b in range(b0, n):
            d = self.recent[b]
            self.force = self._force(d)
            self._record((b - b0) // self.N, b - b0, self.plant.x, self.adc.counts(
                self.plant.x[: self.design.n_mass]), d)
            self.plant.step(self.force)
        # frames already filed before t = 0 was known keep tick -1

    def _record(self, k: int, sub: int, x: Array, codes: NDArray[np.uint16], d: Drive) -> None:
        m = sub % self.N
        self.sub_codes[k, m] = codes
        self.sub_duty[k, m] = d.duty
        self.sub_dir[k, m] = d.direction
        self.sub_en[k, m] = d.enable
        if k >= self.n_ticks:  # the boundary closing the last tick: only its drive
            return
        if m == 0:
            self.x[k] = x
            self.codes[k] = codes
        if sub % self.N == 1 or self.N == 1:
            self.duty[k] = d.duty
            self.dir[k] = d.direction
            self.en[k] = d.enable
        self.F[k] += self.force / self.N

    def trace(self) -> PilTrace:
        n = max(0, min(self.tick_of_boundary(), self.n_ticks))
        return PilTrace(
            t=np.arange(n) * self.design.Ts,
            x=self.x[:n],
            adc=self.codes[:n],
            force=self.F[:n],
            duty=self.duty[:n],
            direction=self.dir[:n],
            enable=self.en[:n],
            frames=list(self.frames),
            scales=dict(self.scales),
            uart_errors=dict(self.decoder.errors),
            start_cycle=0 if self.run_from is None else self.run_from * self.cycles_per_sub,
            undriven_pins=tuple(sorted(self.undriven)),
            sub_duty=self.sub_duty[: n + 1],
            sub_dir=self.sub_dir[: n + 1],
            sub_en=self.sub_en[: n + 1],
            sub_codes=self.sub_codes[: n + 1],
        )


PROVENANCE_DTYPE = np.dtype([("t0", "<u8"), ("exchange", "<u4", (ADC_CHANNELS,))])


def _provenance(prov: NDArray[Any], rep: dict[str, Any], plant: NetworkPlant) -> NDArray[np.int64]:
    """Steps to scenario ticks; exchanges to boundaries counted from t = 0.

    Exchange 0 is the one at cycle 0, exchange 1 the first tick (the grid's origin), so the
    boundary of grid tick j is exchange 1 + j N; a step belongs to the tick it started in.
    """
    N, run_from = plant.N, plant.run_from
    assert run_from is not None
    out = np.full((plant.n_ticks, ADC_CHANNELS), -1, dtype=np.int64)
    tick_cycles = plant.cycles_per_sub * N
    sync = int(rep["sync_cycle"])
    for rec in prov:
        if rec["t0"] < sync:
            continue
        grid_tick = (int(rec["t0"]) - sync) // tick_cycles
        k, rem = divmod(1 + grid_tick * N - run_from, N)
        if rem == 0 and 0 <= k < plant.n_ticks:
            out[k] = rec["exchange"].astype(np.int64) - run_from
    return out


@dataclass(frozen=True)
class PilBuild:
    """The PIL build of a design: the ELF (with the AVR_MCU section) and its paint byte."""

    elf: Path
    generated: Any
    paint_byte: int


def _paint_byte() -> int:
    text = (FIRMWARE_DIR / "hal" / "avr" / "hal_avr.h").read_text()
    m = re.search(r"#define\s+HAL_AVR_STACK_PAINT\s+(0x[0-9A-Fa-f]+|\d+)", text)
    if not m:
        raise HarnessError("firmware/hal/avr/hal_avr.h defines no HAL_AVR_STACK_PAINT")
    return int(m.group(1), 0)


def build_pil_firmware(design_path: Path, workdir: Path, timeout_s: float = 300) -> PilBuild:
    """Codegen, then ``make avr PIL=1`` of the firmware's Makefile into ``workdir``."""
    from firmware.codegen import codegen

    gen_dir, build_dir = workdir / "generated", workdir / "build"
    generated = codegen(design_path, gen_dir)
    cmd = ["make", "-s", "-C", str(FIRMWARE_DIR), "avr", "PIL=1", f"GENERATED_DIR={gen_dir}",
           f"BUILD_DIR={build_dir}"]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout_s,
                          stdin=subprocess.DEVNULL, env={**os.environ, "MAKEFLAGS": ""})
    if proc.returncode != 0:
        tail = "\n".join((proc.stdout + proc.stderr).strip().splitlines()[-25:])
        raise HarnessError(f"`{' '.join(cmd)}` failed (exit {proc.returncode}):\n{tail}")
    elf = build_dir / "avr-pil" / "exo.elf"
    if not elf.is_file():
        raise HarnessError(f"`{' '.join(cmd)}` produced no {elf}")
    return PilBuild(elf=elf, generated=generated, paint_byte=_paint_byte())


@dataclass
class PilResult:
    design: SilDesign
    trace: PilTrace
    harness: dict[str, Any]
    wall_s: float
    build: PilBuild


def pins_of(design: SilDesign) -> PinMap:
    fw = design.raw["firmware"]
    return validate_pin_map(fw["pwm_pins"], fw["dir_pins"], fw.get("enable_pin"),
                            fw["adc_channels"], design.n_u, design.n_mass)


def run_pil(
    design_path: Path,
    options: PilOptions,
    workdir: Path | None = None,
    build: PilBuild | None = None,
) -> PilResult:
    """Build (unless given), run the scenario in simavr, return the trace and the report."""
    from hil.run import resolve_amplitude

    design = load_design(design_path)
    duration = options.duration_s if options.duration_s is not None else design.t_end_s
    if not duration > 0:
        raise HarnessError(f"--duration must be positive, got {duration}")
    n_ticks = round(duration * design.control_rate_hz)
    amplitude = resolve_amplitude(design, options.amplitude, n_ticks)
    design = dataclasses.replace(design, disturbance_amplitude=amplitude)
    with tempfile.TemporaryDirectory(prefix="exo-pil-") as tmp:
        work = Path(workdir) if workdir else Path(tmp)
        build = build or build_pil_firmware(design_path, work)
        exe = build_harness()
        host = options.pty_link is not None
        plant = NetworkPlant(design, pins_of(design), options.substeps, n_ticks, options,
                             host_driven=host)
        # Boot (table CRC, info frame) plus the scenario, with a second of slack.
        seconds = duration + 1.0
        uart = ["--pty-link", str(options.pty_link), "--realtime"] if host else ["--uart-pipe"]
        args = ["--elf", str(build.elf), *uart, "--seconds", f"{seconds:.6f}",
                "--substep", str(plant.cycles_per_sub), "--sync-vector", str(TICK_VECTOR),
                "--step-symbol", STEP_SYMBOL, "--paint-byte", str(build.paint_byte),
                "--tick-cycles", str(plant.cycles_per_sub * plant.N)]
        for sym in FIRMWARE_SYMBOLS:
            args += ["--read-symbol", sym]
        prov_file = work / "harness" / "provenance.bin"
        prov_file.parent.mkdir(parents=True, exist_ok=True)
        args += ["--provenance", str(prov_file)]
        timeout = options.timeout_s or 60.0 + (1.5 if host else 4.0) * seconds
        t0 = time.perf_counter()
        rep = run_with_plant(exe, args, plant, work / "harness", timeout_s=timeout)
        wall = time.perf_counter() - t0
        prov = np.fromfile(prov_file, dtype=PROVENANCE_DTYPE)
    trace = plant.trace()
    if plant.run_from is not None:
        trace.provenance = _provenance(prov, rep, plant)
    if plant.run_from is None or (not host and not plant.start_acked):
        raise HarnessError(
            "the firmware never started: "
            + ("no info frame arrived at boot" if not plant.scales else "start was not acted on")
            + f" (harness exit: {rep['exit']}, {rep['uart']['to_host']} UART bytes)"
        )
    return PilResult(design=design, trace=trace, harness=rep, wall_s=wall, build=build)
