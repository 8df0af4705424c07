"""PIL against SIL: which differences timing and the AVR's PWM explain, and what is left.

The AVR build and the SIL build run the same portable core on the same inputs; what differs
is *when* things happen and how the AVR timer turns a count into a duty:

1. **Actuation time.**  In SIL the outputs of tick k act over all of [t_k, t_k + Ts).  On the
   AVR they take effect when the step writes them, some hundreds of microseconds to a whole
   period later (measured: the cycles of ``exo_app_tick``).  PIL sees the new drive at the
   first lockstep boundary after the write.
2. **Fast PWM.**  Mode 14 drives the pin high for OCR + 1 of TOP + 1 counts; the SIL bridge
   model takes OCR / TOP.  Up to one count of duty, kf * supply / TOP newtons.
3. **Sampling.**  Conversions started inside a substep see the plant state of its start; the
   firmware starts all 16 at the tick and they finish in 16 x 26 us, inside the first
   substep, so they read x(t_k) exactly as SIL does.

:func:`sil_with_pil_timing` runs the SIL firmware through the SIL's own lockstep
(hil/lockstep.py), with (1) and (2) put in: the plant steps in the same substeps and each
ESA's new force starts at the boundary where the PIL run saw it change.  What remains
between that trace and the PIL trace is not timing any more: it is a difference in what the
firmware computed (integer widths, promotions, an uninitialised variable), and for the same
code on the same integers it is zero up to floating-point rounding of the plant.  The
agreement test holds it at :data:`RESIDUAL_TOL_M` on positions, far below one ADC count;
the plain PIL-SIL difference is reported beside it, with the timing that causes it.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import NDArray

from hil.actuator import ActuatorModel
from hil.design_file import SilDesign
from hil.lockstep import Lockstep, Scenario, SilTrace
from hil.pil.run import PilTrace
from hil.plant import Plant
from hil.sil_lib import SilFirmware

__all__ = [
    "RESIDUAL_TOL_M",
    "Agreement",
    "Alignment",
    "AvrPwmActuator",
    "TimedPlant",
    "TimingBound",
    "agreement",
    "component_switches",
    "find_alignment",
    "replay",
    "sample_offsets",
    "sil_with_pil_timing",
    "switch_boundaries",
    "timing_bound",
]

Array = NDArray[np.float64]
# A millionth of an ADC count (4e-5 m): rounding of the plant's float arithmetic only.
RESIDUAL_TOL_M = 4e-11


class AvrPwmActuator(ActuatorModel):
    """The SIL bridge model with the duty of the ATmega2560's fast PWM, (OCR + 1) / (TOP + 1).

    ``zero_is_off``: the firmware disconnects the compare output for a zero duty (PIL saw a
    duty of exactly 0 on an enabled bridge), instead of leaving the one-count spike of
    OCR = 0.
    """

    zero_is_off = False

    def voltage(
        self, duty: NDArray[np.integer], direction: NDArray[np.integer], enable: int
    ) -> Array:
        d = np.asarray(duty, dtype=float)
        frac = np.where(d >= self.top, 1.0, (np.clip(d, 0, self.top) + 1) / (self.top + 1))
        if self.zero_is_off:
            frac = np.where(d <= 0, 0.0, frac)
        sign = np.where(np.asarray(direction) == self.positive_dir_level, 1.0, -1.0)
        v = sign * frac * self.supply_voltage
        return v if enable else np.zeros_like(v)


def _first_stable(sub: NDArray[Any], final: NDArray[Any]) -> NDArray[np.int64]:
    """Per tick (and channel), the first substep from which ``sub`` equals the next tick's
    first value; N when only the next tick shows it."""
    n, N = sub.shape[0] - 1, sub.shape[1]
    out = np.full((n, *sub.shape[2:]), N, dtype=np.int64)
    for j in range(N - 1, -1, -1):
        same = sub[:n, j] == final
        out = np.where(same & (out == j + 1), j, out)
    return out


def component_switches(trace: PilTrace) -> tuple[NDArray[np.int64], NDArray[np.int64],
                                                 NDArray[np.int64]]:
    """Duty, direction and enable each switch at their own boundary: the firmware writes the
    direction pin and the compare register at different instants, and a boundary between the
    two sees the old duty with the new direction (on the board, for those microseconds)."""
    assert trace.sub_duty is not None and trace.sub_dir is not None and trace.sub_en is not None
    d, r, e = trace.sub_duty, trace.sub_dir, trace.sub_en
    return (_first_stable(d, d[1:, 0]), _first_stable(r, r[1:, 0]), _first_stable(e, e[1:, 0]))


def switch_boundaries(trace: PilTrace) -> NDArray[np.int64]:
    """Per tick and ESA, the first substep from which the drive equals the next tick's.

    ``N`` (the number of substeps) means the new drive was first seen at the next tick.
    """
    assert trace.sub_duty is not None and trace.sub_dir is not None and trace.sub_en is not None
    n = trace.x.shape[0]
    N, n_u = trace.sub_duty.shape[1], trace.sub_duty.shape[2]
    out = np.full((n, n_u), N, dtype=np.int64)
    for k in range(n):
        final_d, final_r = trace.sub_duty[k + 1, 0], trace.sub_dir[k + 1, 0]
        final_e = trace.sub_en[k + 1, 0]
        for j in range(N - 1, -1, -1):
            same = ((trace.sub_duty[k, j] == final_d) & (trace.sub_dir[k, j] == final_r)
                    & (trace.sub_en[k, j] == final_e))
            out[k] = np.where(same & (out[k] == j + 1), j, out[k])
    return out


class TimedPlant:
    """The SIL's plant in PIL's substeps, with PIL's timing put in.

    Tick k's force starts, per ESA, at the substep where the PIL run saw it change; the ADC
    reads each channel from the substep boundary the PIL conversions were served from
    (``sample_offset[c]`` substeps after t_k, negative when the firmware samples ahead of the
    tick).  Quacks like :class:`hil.plant.Plant` for :class:`hil.lockstep.Lockstep`, whose
    ADC reads :attr:`x`; the true state at each tick is kept in :attr:`tick_states`.
    """

    def __init__(self, design: SilDesign, substeps: int, switch: NDArray[np.int64],
                 sample_offset: NDArray[np.int64], disturbance: Any = "exact",
                 provenance: NDArray[np.int64] | None = None,
                 outputs: tuple[SilFirmware, ActuatorModel, tuple[Any, Any, Any]] | None = None,
                 ) -> None:
        self.p = Plant(design.A, design.Bu, design.Bd, design.Ts / substeps,
                       design.disturbance_omega, disturbance)
        self.N, self.switch, self.offset = substeps, switch, sample_offset
        self.n_mass = design.n_mass
        self.channels = np.asarray(design.adc.channels)
        self.provenance = provenance
        # with ``outputs`` (firmware, bridge model, component switches) the force of every
        # substep is built from the old and new duty, direction and enable separately
        self.outputs = outputs
        self.old_out: tuple[Array, Array, int] | None = None
        self.done = 0  # substeps of the current tick already run
        self.k = 0
        self.old = np.zeros(design.n_u)
        self.history: list[Array] = [self.p.x.copy()]  # state at every boundary
        self.tick_states: list[Array] = [self.p.x.copy()]

    @property
    def x(self) -> Array:
        """The state the ADC sees at tick k: per mass, from its channel's boundary."""
        out = self.history[-1].copy()
        base = self.k * self.N
        prov = None
        if self.provenance is not None and self.k < self.provenance.shape[0]:
            prov = self.provenance[self.k]
        for mass, ch in enumerate(self.channels):
            b = int(prov[ch]) if prov is not None and prov[ch] >= -base - 1 and \
                prov[ch] != -1 else base + int(self.offset[ch])
            out[mass] = self.history[min(max(b, 0), len(self.history) - 1)][mass]
        return out

    def reset(self, x0: Array | None = None) -> None:
        self.p.reset(x0)
        self.k = 0
        self.old[:] = 0.0
        self.old_out = None
        self.done = 0
        self.history = [self.p.x.copy()]
        self.tick_states = [self.p.x.copy()]

    def set_disturbance(self, weights: Array) -> None:
        self.p.set_disturbance(weights)

    def step(self, force: Array) -> Array:
        k = min(self.k, self.switch.shape[0] - 1)
        m = self.switch[k]
        if self.outputs is not None:
            fw, act, (sd, sr, se) = self.outputs
            en = fw.read_outputs()
            new = (fw.duty.astype(float), fw.direction.astype(float), en)
            old = self.old_out or (np.zeros_like(new[0]), np.zeros_like(new[1]), 0)
            n_u = len(self.old)
            for j in range(self.done, self.N):
                duty = np.where(j >= sd[k], new[0][:n_u], old[0][:n_u])
                dirs = np.where(j >= sr[k], new[1][:n_u], old[1][:n_u])
                enab = new[2] if j >= se[k] else old[2]
                self.p.step(act.force(duty, dirs, enab))
                self.history.append(self.p.x.copy())
            self.old_out = (new[0].copy(), new[1].copy(), new[2])
        else:
            for j in range(self.done, self.N):
                self.p.step(np.where(j >= m, force, self.old))
                self.history.append(self.p.x.copy())
        self.done = 0
        self.old = np.array(force, dtype=float)
        self.k += 1
        self.tick_states.append(self.p.x.copy())
        return self.p.x


def sample_offsets(adc_phase: list[list[int]], substeps: int) -> NDArray[np.int64]:
    """Per channel, the substep (relative to its tick) the PIL conversions mostly fell in.

    A conversion in the second half of a period belongs to the next tick's sweep when the
    first channel is sampled there too (the firmware starts the sweep ahead of the tick).
    """
    modes = np.array([int(np.argmax(h)) if sum(h) else 0 for h in adc_phase], dtype=np.int64)
    ahead = modes[0] >= substeps // 2 and substeps > 1
    out = modes.copy()
    if ahead:
        out = np.where(modes >= substeps // 2, modes - substeps, modes)
    return out


@dataclass(frozen=True)
class Alignment:
    """Which ADC codes the AVR step of tick k consumed, found by replaying them into SIL.

    ``offset``: substeps from t_k to the boundary whose codes the step used (negative: the
    past; None: the harness's per-step provenance); ``report_lag``: ticks between the step
    the first telemetry frame describes and the tick it arrived in (the later frames are
    placed by the firmware's tick counter in them: how long a frame takes to arrive varies
    with the step, which holds the transmitter, and with the idle time that frames it).
    ``matched`` of ``frames``
    telemetry frames had x_hat and u equal, bit for bit, to the SIL firmware's fed the same
    codes.
    """

    offset: int | None
    report_lag: int
    matched: int
    frames: int
    first_mismatch_tick: int | None


def replay(design: SilDesign, firmware: SilFirmware, pil: PilTrace, offset: int | None,
           n_ticks: int) -> tuple[NDArray[np.int16], NDArray[np.int16]]:
    """The SIL firmware stepped open loop on the codes PIL served ``offset`` substeps from
    each tick, or (``offset`` None) on exactly the codes each AVR step read, from the
    harness's provenance; returns its x_hat and u after every tick."""
    assert pil.sub_codes is not None
    N = pil.sub_codes.shape[1]
    flat = pil.sub_codes.reshape(-1, pil.sub_codes.shape[2])
    runner = Lockstep(design, firmware, Scenario(duration_s=n_ticks * design.Ts))
    runner.boot()
    xh = np.zeros((n_ticks, design.n_x), dtype=np.int16)
    u = np.zeros((n_ticks, design.n_u), dtype=np.int16)
    prov = pil.provenance
    ch = np.arange(flat.shape[1])
    for k in range(n_ticks):
        if offset is None and prov is not None and k < prov.shape[0] and np.all(prov[k] != -1):
            rows = np.clip(prov[k], 0, flat.shape[0] - 1)
            firmware.set_adc(flat[rows, ch])
        else:
            b = k * N + (offset or 0)
            firmware.set_adc(flat[min(max(0, b), flat.shape[0] - 1)])
        if k == 0:
            firmware.uart_write(runner.host_frame("start"))
        firmware.tick()
        firmware.read_outputs()
        st = firmware.read_state()
        xh[k], u[k] = st.x_hat, st.u
    return xh, u


def find_alignment(design: SilDesign, make_firmware: Any, pil: PilTrace) -> Alignment:
    """Try every input offset up to two periods back and a report lag of 0 to 3 ticks; keep
    the pair under which most telemetry frames agree exactly."""
    assert pil.sub_codes is not None
    N = pil.sub_codes.shape[1]
    recv, xh_pil = pil.telemetry("x_hat")
    _, u_pil = pil.telemetry("u")
    _, fw_tick = pil.telemetry("tick")
    # each frame at the tick it would have arrived in with the first frame's delay
    ticks = fw_tick.astype(np.int64) - int(fw_tick[0]) + int(recv[0]) if len(recv) else recv
    n = pil.x.shape[0]
    best: Alignment | None = None
    offsets: list[int | None] = [None] if pil.provenance is not None else []
    for offset in [*offsets, *range(-2 * N, N)]:
        fw = make_firmware()
        try:
            xh, u = replay(design, fw, pil, offset, n)
        finally:
            fw.close()
        for lag in range(4):  # the frame is queued in a later step and takes ~1 ms to send
            ok, first, total = 0, None, 0
            for k, a, b in zip(ticks, xh_pil, u_pil, strict=True):
                j = int(k) - lag
                if not 0 <= j < n:
                    continue
                total += 1
                if np.array_equal(a, xh[j]) and np.array_equal(b, u[j]):
                    ok += 1
                elif first is None:
                    first = j
            cand = Alignment(offset, lag, ok, total, first)
            if best is None or cand.matched > best.matched:
                best = cand
    assert best is not None
    return best


def sil_with_pil_timing(
    design: SilDesign, firmware: SilFirmware, pil: PilTrace, input_offset: int | None,
    scenario: Scenario,
) -> SilTrace:
    """The SIL lockstep with the PIL run's timing and the AVR's fast-PWM duty.

    ``input_offset``: where the step's ADC codes come from (:func:`find_alignment`).  The
    returned trace's ``x`` is the plant's true state at each tick.
    """
    assert pil.sub_duty is not None
    N = pil.sub_duty.shape[1]
    runner = Lockstep(design, firmware, scenario)
    act = AvrPwmActuator(firmware.top, design.supply_voltage, design.force_per_volt,
                         design.force_offset, scenario.positive_dir_level)
    assert pil.sub_en is not None
    act.zero_is_off = bool(np.any((pil.sub_duty == 0.0) & (pil.sub_en[..., None] == 1)))
    plant = TimedPlant(design, N, switch_boundaries(pil),
                       np.full(16, input_offset or 0, dtype=np.int64), scenario.disturbance,
                       pil.provenance, (firmware, act, component_switches(pil)))
    runner.plant = plant  # type: ignore[assignment]
    runner.act = act
    trace = runner.run()
    trace.x = np.array(plant.tick_states[: trace.x.shape[0]])
    return trace


@dataclass(frozen=True)
class Agreement:
    ticks: int
    sil_max_position_m: float
    pil_vs_sil_position_m: float  # the plain difference: timing and PWM
    pil_vs_sil_velocity_m_s: float
    residual_position_m: float  # after modelling the timing: what the firmware computed
    residual_velocity_m_s: float
    residual_adc_counts: int  # largest difference of the codes served
    switch_substep_hist: dict[int, int]
    ok: bool

    def as_dict(self) -> dict[str, Any]:
        return {k: getattr(self, k) for k in self.__dataclass_fields__}


def agreement(design: SilDesign, pil: PilTrace, sil: SilTrace, timed: SilTrace) -> Agreement:
    n = min(pil.x.shape[0], sil.x.shape[0], timed.x.shape[0])
    nm = design.n_mass
    d_plain = np.abs(pil.x[:n] - sil.x[:n])
    d_res = np.abs(pil.x[:n] - timed.x[:n])
    adc_res = int(np.max(np.abs(pil.adc[:n].astype(int) - timed.adc[:n].astype(int)))) if n else 0
    sw = switch_boundaries(pil)
    hist = {int(v): int(c) for v, c in zip(*np.unique(sw, return_counts=True), strict=True)}
    res_pos = float(d_res[:, :nm].max()) if n else 0.0
    return Agreement(
        ticks=n,
        sil_max_position_m=float(np.abs(sil.x[:n, :nm]).max()) if n else 0.0,
        pil_vs_sil_position_m=float(d_plain[:, :nm].max()) if n else 0.0,
        pil_vs_sil_velocity_m_s=float(d_plain[:, nm:].max()) if n else 0.0,
        residual_position_m=res_pos,
        residual_velocity_m_s=float(d_res[:, nm:].max()) if n else 0.0,
        residual_adc_counts=adc_res,
        switch_substep_hist=hist,
        ok=n > 0 and res_pos <= RESIDUAL_TOL_M,
    )


@dataclass(frozen=True)
class TimingBound:
    """The PIL-SIL deviation that timing and the AVR's PWM explain, per state (linear loop)."""

    bound: Array
    input_age_s: float  # how old the codes a step uses can be, relative to its tick
    actuation_delay_s: float  # tick to the new PWM acting in the PIL plant
    eta_m: float
    eps_n: Array
    deviation: Array  # max |x_pil - x_sil| per state
    ratio: float  # max deviation / bound over the states
    ok: bool

    def as_dict(self) -> dict[str, Any]:
        d = {k: getattr(self, k) for k in self.__dataclass_fields__}
        for k in ("bound", "eps_n", "deviation"):
            d[k] = np.asarray(d[k]).tolist()
        return d


def timing_bound(
    design: SilDesign, pil: PilTrace, sil: SilTrace, harness: dict[str, Any], substeps: int
) -> TimingBound:
    """Bound |x_pil(k) - x_sil(k)| by the errors timing injects into the SIL loop each tick.

    * sensors: a step may use codes up to ``input_age`` old (two periods: the sweep runs
      ahead of the tick and the step can start late), so each reading is off by at most
      v_max * input_age, plus one count for quantising a different value;
    * forces: tick k's output acts ``actuation_delay`` late (the measured worst tick -> last
      PWM write, rounded up to the lockstep grid), so the force over the period is off by
      |u_k - u_{k-1}| * delay / Ts at most, plus one PWM count for fast PWM's (OCR+1)/(TOP+1).

    v_max and |u_k - u_{k-1}| come from the SIL trace with a factor 2 of headroom (the PIL
    signals differ from SIL's by the deviation being bounded).  These enter the SIL
    engineer's :func:`hil.compare.deviation_bound` (the l1 sum of the sampled closed loop's
    responses), which holds while the loop is linear.
    """
    from hil.compare import ErrorBudget, deviation_bound

    Ts, nm = design.Ts, design.n_mass
    n = min(pil.x.shape[0], sil.x.shape[0])
    sub = Ts / substeps
    act_cycles = float(harness["actuation_latency"]["max"])
    delay = min(Ts, np.ceil(act_cycles / (16e6 * sub)) * sub)
    age = 2 * Ts
    vmax = 2 * float(np.max(np.abs(sil.x[:n, nm:]))) if n else 0.0
    du = 2 * np.max(np.abs(np.diff(sil.force[:n], axis=0)), axis=0) if n > 1 else np.zeros(
        design.n_u)
    top = round(16e6 / float(design.raw["firmware"]["pwm_frequency_hz"])) - 1
    count = design.force_per_volt * design.supply_voltage / top
    eta = vmax * age + design.adc.metres_per_count
    eps = du * delay / Ts + count
    budget = ErrorBudget(eta_m=eta, xi_pos_m=0.0, xi_vel_m_s=0.0, eps_n=eps,
                         parts={"input_age_s": age, "actuation_delay_s": delay})
    bound = deviation_bound(design, budget, n)
    dev = np.max(np.abs(pil.x[:n] - sil.x[:n]), axis=0) if n else np.zeros(design.n_x)
    ratio = float(np.max(dev / bound)) if n else 0.0
    return TimingBound(bound, age, float(delay), eta, eps, dev, ratio, n > 0 and ratio <= 1.0)
