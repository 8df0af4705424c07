"""The lockstep loop: the SIL firmware and the plant, one control period at a time.

Per tick k (t_k = k Ts), in this order:

1. faults scheduled for tick k act (ADC overrides, resets, heartbeat loss);
2. the ADC model turns the plant's positions x_p(t_k) into counts (``sil_set_adc``);
3. host bytes due at tick k (start, heartbeats; in pty mode whatever the host wrote) go to
   the firmware's RX (``sil_uart_write``);
4. the firmware runs one control period (``sil_tick``);
5. its outputs (duty, direction, enable) become forces through the bridge and force-voltage
   model; its state (x_hat, u, fault, period, flags) and the bytes it sent are recorded;
6. the plant advances over [t_k, t_k + Ts) with those forces held (exact discretisation).

The firmware's clock advances only inside ``sil_tick``; the plant's time is k Ts; nothing
reads a wall clock, and the only randomness is the sensor noise from the seeded generator,
so a run is a function of (design, scenario, seed).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hil.actuator import ActuatorModel
from hil.adc import ADC_CHANNELS, AdcModel
from hil.design_file import SilDesign
from hil.errors import DesignFileError, SilCheckError
from hil.faults import Fault
from hil.plant import DisturbanceMode, Plant
from hil.sil_lib import RESET_POWER_ON, RESET_WATCHDOG, SilFirmware
from hil.wire import Frame, FrameDecoder, Spec, load_spec

__all__ = ["Lockstep", "Scenario", "SilTrace"]

Array = NDArray[np.float64]


@dataclass(frozen=True)
class Scenario:
    """What one SIL run does.

    Parameters
    ----------
    duration_s : simulated time, s (ticks 0 .. round(duration * rate) - 1).
    seed : seed of the sensor noise.
    noise_std_m : position noise, m (0: none).
    faults : faults to inject.
    disturbance : ``"exact"`` cosine or ``"zoh"`` (see hil/plant.py).
    heartbeat_period_s : how often the harness sends a heartbeat; None: a quarter of the
        design's heartbeat timeout when it requires one, never otherwise.
    start : send ``start`` before the first tick.
    positive_dir_level : direction-pin level of a positive bridge voltage.
    """

    duration_s: float
    seed: int = 0
    noise_std_m: float = 0.0
    faults: tuple[Fault, ...] = ()
    disturbance: DisturbanceMode = "exact"
    heartbeat_period_s: float | None = None
    start: bool = True
    positive_dir_level: int = 0


@dataclass
class SilTrace:
    """Every tick of a run; row k is tick k.

    ``x`` is the plant state at t_k (before the tick's force acts), ``force`` the force held
    over [t_k, t_k + Ts); ``x_hat``, ``u`` are the firmware's integers after tick k
    (convert with :attr:`scales`); ``period`` is the firmware's own value after tick k, which
    names the period tick k + 1 uses (the firmware rotates last in its tick); ``frames`` are
    the decoded UART frames with the tick after which they were sent.
    """

    t: Array
    x: Array
    adc: NDArray[np.uint16]
    x_hat: NDArray[np.int16]
    u: NDArray[np.int16]
    force: Array
    duty: NDArray[np.int16]
    direction: NDArray[np.uint8]
    enable: NDArray[np.uint8]
    period: NDArray[np.uint8]
    flags: NDArray[np.uint8]
    fault: NDArray[np.uint16]
    micros: NDArray[np.uint32]
    frames: list[tuple[int, Frame]] = field(default_factory=list)
    scales: dict[str, float] = field(default_factory=dict)
    uart_errors: dict[str, int] = field(default_factory=dict)
    uart_bytes: int = 0

    def x_hat_si(self) -> Array:
        """Estimated state in m and m/s (the info frame's LSBs)."""
        n = self.x_hat.shape[1] // 2
        lsb = np.concatenate(
            [np.full(n, self.scales["position_lsb"]), np.full(n, self.scales["velocity_lsb"])]
        )
        return self.x_hat.astype(float) * lsb

    def u_si(self) -> Array:
        """Commanded force after saturation, N."""
        return self.u.astype(float) * self.scales["force_lsb"]

    def frames_named(self, name: str) -> list[tuple[int, Frame]]:
        return [(k, f) for k, f in self.frames if f.name == name]


class Lockstep:
    """Drive one SIL firmware instance against the plant.

    Parameters
    ----------
    design : the design the firmware was built from.
    firmware : the loaded SIL library.
    scenario : what to run.
    spec : protocol spec (default: firmware/protocol/protocol.toml).
    """

    def __init__(
        self,
        design: SilDesign,
        firmware: SilFirmware,
        scenario: Scenario,
        spec: Spec | None = None,
    ) -> None:
        if scenario.duration_s <= 0:
            raise DesignFileError(f"--duration must be positive, got {scenario.duration_s}")
        self.design, self.fw, self.scenario = design, firmware, scenario
        self.spec = spec or load_spec()
        self.plant = Plant(
            design.A,
            design.Bu,
            design.Bd,
            design.Ts,
            design.disturbance_omega,
            scenario.disturbance,
        )
        self.adc = AdcModel(design.adc, scenario.noise_std_m, scenario.seed)
        self.act = ActuatorModel(
            firmware.top,
            design.supply_voltage,
            design.force_per_volt,
            design.force_offset,
            scenario.positive_dir_level,
        )
        self.decoder = FrameDecoder(self.spec, design.n_x, design.n_u)
        self.n_ticks = round(scenario.duration_s * design.control_rate_hz)
        self._faults: dict[int, list[Fault]] = {}
        for f in scenario.faults:
            if not 0 <= f.tick < self.n_ticks:
                raise DesignFileError(
                    f"fault {f.kind} at tick {f.tick} is outside the run (0..{self.n_ticks - 1}); "
                    "schedule it before --duration"
                )
            self._faults.setdefault(f.tick, []).append(f)
        hb = scenario.heartbeat_period_s
        if hb is None and design.heartbeat_timeout_ms > 0:
            hb = design.heartbeat_timeout_ms / 4000.0
        self._hb_ticks = max(1, round(hb * design.control_rate_hz)) if hb else 0
        self._hb_alive = True
        self._tx_seq = 0
        self._period = -1
        self.k = 0
        self.frames: list[tuple[int, Frame]] = []
        self.uart_bytes = 0
        self.uart_log: list[bytes] = []  # every byte the firmware sent, in order
        self.scales: dict[str, float] = {}

    # ------------------------------------------------------------------ host side
    def host_frame(self, name: str, **values: Any) -> bytes:
        """Encode a host-to-device frame with the harness's own sequence counter."""
        data = self.spec.encode(name, self._tx_seq, 0, **values)
        self._tx_seq = (self._tx_seq + 1) & 0xFFFF
        return data

    def _take_uart(self, tick: int) -> bytes:
        data = self.fw.uart_read()
        if data:
            self.uart_log.append(data)
            self.uart_bytes += len(data)
            for frame in self.decoder.feed(data):
                self.frames.append((tick, frame))
                if frame.name == "info" and not self.scales:
                    self.scales = {
                        k: float(frame.fields[k])
                        for k in ("position_lsb", "velocity_lsb", "force_lsb")
                    }
        return data

    # ------------------------------------------------------------------ the loop
    def boot(self) -> bytes:
        """Power the board on with the plant at rest; return what it sent at boot."""
        self._allocate()
        self._scaled = isinstance(self.plant, Plant)
        if self._scaled:
            self.plant.set_output_map(*self.adc.scaled_map(self.design.n_x))
        self.plant.reset()
        self.k = 0
        self.fw.reset(RESET_POWER_ON)
        self._read_period()
        out = self._take_uart(-1)
        if not self.scales:
            raise SilCheckError(
                "the firmware sent no valid info frame at boot; the SIL library does not "
                "follow firmware/protocol/protocol.toml"
            )
        return out

    def _use_period(self, period: int) -> None:
        """Apply the disturbance channels of ``period`` (the design's disturbance model)."""
        if period != self._period and 0 <= period < len(self.design.gammas):
            self._period = period
            self.plant.set_disturbance(
                self.design.disturbance_amplitude * self.design.disturbance_mask(period)
            )

    def _read_period(self) -> None:
        """The period the firmware will use at its next tick (after a boot)."""
        self._next_period = int(self.fw.read_state().period[0])

    def _inject(self, faults: list[Fault]) -> None:
        for f in faults:
            if f.kind == "stuck":
                self.adc.hold(f.channel)
            elif f.kind == "out_of_range":
                self.adc.hold(f.channel, f.count)
            elif f.kind == "stuck_high":
                self.adc.hold(f.channel, 1023)
            elif f.kind == "heartbeat_loss":
                self._hb_alive = False
            elif f.kind == "table_corruption":
                self.fw.corrupt_table(f.byte_index)
                self.fw.reset(RESET_POWER_ON)
                self._read_period()
            elif f.kind == "watchdog":
                self.fw.reset(RESET_WATCHDOG)
                self._read_period()

    def step(self, host_rx: bytes = b"") -> bytes:
        """Run tick k: faults, ADC, host bytes, firmware tick, outputs, plant; return UART out.

        The hot path of every run.  The firmware writes its outputs and state straight into
        row k of the trace arrays (their addresses are passed to the C API), so a tick costs
        a handful of C calls and small vector operations, with no allocation.
        """
        k = self.k
        if k >= self.n_ticks:
            raise SilCheckError(f"the run has {self.n_ticks} ticks; tick {k} is past its end")
        if k in self._faults:
            self._inject(self._faults[k])
        fw, plant = self.fw, self.plant
        if self._scaled:
            self.adc.convert_scaled(plant.y, self._adc[k])
        else:  # a plant of another kind (e.g. PIL's timed plant) gives only its state
            self.adc.counts_into(plant.x[: self.design.n_mass], self._adc[k])
        fw.c_set_adc(self._a_adc + k * self._s_adc)
        rx = host_rx
        if k == 0 and self.scenario.start:
            rx = self.host_frame("start") + rx
        if self._hb_ticks and self._hb_alive and k % self._hb_ticks == 0:
            rx += self.host_frame("heartbeat")
        if rx:
            fw.uart_write(rx)
        fw.c_tick()
        fw.c_get_outputs(
            self._a_duty + k * self._s_duty, self._a_dir + k * self._s_dir, self._a_en + k
        )
        fw.c_get_state(
            self._a_xh + k * self._s_xh,
            self._a_u + k * self._s_u,
            self._a_fault + 2 * k,
            self._a_per + k,
            self._a_flags + k,
        )
        self._us[k] = fw.c_micros()
        force = self._F[k]
        if self._en[k]:
            self.act.force_into(self._duty[k], self._dir[k], force)
        # The firmware rotates at the end of its tick, so the period it reports after tick k
        # is the one tick k + 1 uses; this tick ran with the one reported after tick k - 1.
        self._use_period(self._next_period)
        self._next_period = int(self._per[k])
        out = self._take_uart(k)
        self._x[k] = plant.x
        plant.step(force)
        self.k = k + 1
        return out

    def _allocate(self) -> None:
        n, d = self.n_ticks, self.design
        self._t = np.arange(n) * d.Ts
        self._x = np.zeros((n, d.n_x))
        self._adc = np.zeros((n, ADC_CHANNELS), dtype=np.uint16)
        self._xh = np.zeros((n, d.n_x), dtype=np.int16)
        self._u = np.zeros((n, d.n_u), dtype=np.int16)
        self._F = np.zeros((n, 8))
        self._duty = np.zeros((n, 8), dtype=np.int16)
        self._dir = np.zeros((n, 8), dtype=np.uint8)
        self._en = np.zeros(n, dtype=np.uint8)
        self._per = np.zeros(n, dtype=np.uint8)
        self._flags = np.zeros(n, dtype=np.uint8)
        self._fault = np.zeros(n, dtype=np.uint16)
        self._us = np.zeros(n, dtype=np.uint32)
        # base addresses and row strides, for the C API to write rows in place
        for name in ("adc", "xh", "u", "duty", "dir", "en", "per", "flags", "fault"):
            arr = getattr(self, f"_{name}")
            setattr(self, f"_a_{name}", arr.ctypes.data)
            setattr(self, f"_s_{name}", arr.strides[0])

    def run(self) -> SilTrace:
        """Boot, run the whole scenario, return the trace."""
        self.boot()
        for _ in range(self.n_ticks):
            self.step()
        return self.trace()

    def trace(self) -> SilTrace:
        """The trace of the ticks run so far."""
        n = min(self.k, self.n_ticks)
        return SilTrace(
            t=self._t[:n],
            x=self._x[:n],
            adc=self._adc[:n],
            x_hat=self._xh[:n],
            u=self._u[:n],
            force=self._F[:n, : self.design.n_u],
            duty=self._duty[:n],
            direction=self._dir[:n],
            enable=self._en[:n],
            period=self._per[:n],
            flags=self._flags[:n],
            fault=self._fault[:n],
            micros=self._us[:n],
            frames=list(self.frames),
            scales=dict(self.scales),
            uart_errors=dict(self.decoder.errors),
            uart_bytes=self.uart_bytes,
        )
