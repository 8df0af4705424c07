"""Fixed-point formats of the firmware, each chosen for the most precision that provably
cannot overflow.

Units the firmware works in (all integers):

* position state: ``metres_per_count / 2**POS_SHIFT`` per LSB, POS_SHIFT the largest that
  holds twice the ADC window's half-width in int16 (the estimate is clamped to that);
* velocity state: ``v_range / 32767`` per LSB, with the velocity range derived from the model:
  ``v_range = 4 * w_max * X_half`` (``w_max`` the largest natural frequency of A, ``X_half`` the
  half-width of the ADC window in metres): a free oscillation that fills the window moves at
  ``w_max X_half``; the factor 4 leaves room for forced motion.  The estimate is clamped to it;
* force: ``max_force / 16384`` per LSB; commands are saturated at +-16384.

Gains: for period j, ``G = K * lsb_state / lsb_force`` is in force LSB per state LSB.  The
firmware computes, for each driven row, ``a = sum_j m_j w_j x_j + 2**(q-1)`` and
``u = -clamp(floor(a / 2**q))``, with ``w_j = 1`` on the positions and ``w_j = 2**e`` on the
velocities, in one of two gain words (``[firmware] gain_bits``):

* 16: ``m = round(G * 2**q)`` in int16, e = 0, the largest q such that every entry fits and
  ``sum_j |m_ij| * limit_j + 2**(q-1) < 2**31`` on every row (``limit_j`` the clamp of state
  j): exact to 2^-q, 23 cycles a multiply-accumulate on the AVR (4 hardware multiplies);
* 8: ``m = round(G * 2**q / w_j)`` in int8 (|m| <= 127), 13 cycles a multiply-accumulate (2
  multiplies).  A gain matrix mixes position and velocity columns of different size in these
  units (the velocity columns' largest entry is ~6x the positions' on the paper's network), so
  the velocity half is weighted by 2**e, e the design's rounded-down log2 of that ratio: both
  halves then use the mantissa's 8 bits.  q is the largest in 0..15 with every mantissa in
  range and ``2**max(0, 8 - q) * (sum_j |m_ij| w_j limit_j + 2**(q-1)) < 2**31`` (the AVR
  kernel shifts a left by 8 - q when q < 8).  Relative error ~4e-3 of the largest gain; the
  designer certifies the quantised gain itself (designer/design.py), not the one it computed.

``"auto"`` (the default) keeps 16-bit gains while the firmware's cycle model
(firmware/timing.py) puts the control step within its budget (25 % of the control period,
8 000 cycles at 500 Hz) and takes 8-bit gains when it does not, or when 16 do not fit.
Since the firmware clamps every state to its limit, the int32 accumulator cannot overflow.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from designer.exceptions import ExoUserError
from firmware.design_io import FirmwareDesign
from firmware.timing import step_budget_cycles, step_cycles

__all__ = [
    "EST_Q",
    "FORCE_LIMIT",
    "GAIN_BITS",
    "INT16_MAX",
    "INT32_MAX",
    "FixedFormat",
    "QuantisationError",
    "const_q",
    "est_q16",
    "gain8_q",
    "gain_bits_for",
    "gain_output",
    "gain_q",
    "quantise",
]

INT16_MAX = 32767
INT8_MAX = 127
INT32_MAX = 2**31 - 1
GAIN_BITS = (8, 16)
MAX_VEL_SHIFT = 7
MAX_SHIFT_8 = 15
FORCE_LIMIT = 16384
Array = NDArray[np.float64]


class QuantisationError(ExoUserError, ValueError):
    """A design cannot be represented in the firmware's fixed-point formats."""


def const_q(value: float, name: str, max_q: int = 30) -> tuple[int, int]:
    """(int16 mantissa, shift) of a positive constant with the most precision: value ~ m / 2**q."""
    if not value > 0 or not math.isfinite(value):
        raise QuantisationError(f"{name} = {value} must be positive and finite")
    q = max_q
    while q >= 0 and round(value * 2**q) > INT16_MAX:
        q -= 1
    if q < 0:
        raise QuantisationError(f"{name} = {value:.4g} does not fit a 16-bit fixed-point constant")
    m = round(value * 2**q)
    if m == 0:
        raise QuantisationError(f"{name} = {value:.4g} is too small for a 16-bit constant at shift "
                                f"{max_q}")
    return int(m), q


EST_Q = 16


def est_q16(value: float, name: str) -> int:
    """Unsigned 16-bit mantissa of an estimator constant in [0, 1) at shift 16.

    A fixed shift of 16 makes the rescaling a byte move on the AVR (a variable or odd shift
    of an int32 is a loop of 5 cycles per bit there).
    """
    m = round(value * 2**EST_Q)
    if not 0 < m <= 0xFFFF:
        raise QuantisationError(
            f"{name} = {value:.4g} must lie in (0, 1) for the firmware's estimator; "
            "check the estimator gains in design.json (estimator.alpha, estimator.beta)"
        )
    return int(m)


def gain_q(G: Array, limits: Array, name: str) -> tuple[NDArray[np.int16], int, float]:
    """Quantise one gain table; return (int16 table, q, bound on the accumulator)."""
    amax = float(np.max(np.abs(G))) if G.size else 0.0
    for q in range(30, -1, -1):
        Kq = np.round(G * 2.0**q)
        if amax and np.max(np.abs(Kq)) > INT16_MAX:
            continue
        acc = float(np.max(np.abs(Kq) @ limits)) if G.size else 0.0
        if acc + (2 ** (q - 1) if q else 0) <= INT32_MAX:
            return Kq.astype(np.int16), q, acc
    raise QuantisationError(
        f"{name}: the largest gain is {amax:.4g} force LSB per state LSB, which does not fit int16 "
        "at shift 0; the gains are too large for 16-bit fixed point: set "
        "[firmware] number_format = \"float\""
    )


def gain8_q(G: Array, limits: Array, weights: Array, name: str
            ) -> tuple[NDArray[np.int8], int, float]:
    """Quantise one gain table to int8 mantissas on the column weights; return (table, q,
    bound on |sum_j m_ij w_j x_j|)."""
    amax = float(np.max(np.abs(G))) if G.size else 0.0
    for q in range(MAX_SHIFT_8, -1, -1):
        m = np.round(G * 2.0**q / weights[None, :])
        if amax and np.max(np.abs(m)) > INT8_MAX:
            continue
        acc = float(np.max(np.abs(m) @ (weights * limits))) if G.size else 0.0
        if 2.0 ** max(0, 8 - q) * (acc + (2 ** (q - 1) if q else 0)) < 2**31:
            return m.astype(np.int8), q, acc
    raise QuantisationError(
        f"{name}: the largest gain is {amax:.4g} force LSB per state LSB, more than an 8-bit "
        f"mantissa holds at shift 0; set [firmware] gain_bits = 16 (or \"auto\")"
    )


def gain_output(fmt: FixedFormat, period: int, x: NDArray[np.int64] | list[int]) -> list[int]:
    """The firmware's forces for the integer state x, bit for bit (every row of the table; the
    firmware leaves an undriven row 0, whose gains are 0 here too)."""
    q = fmt.K_shift[period]
    w = fmt.column_weights.astype(np.int64)
    m = fmt.K_int[period].astype(np.int64)
    acc = m @ (w * np.asarray(x, dtype=np.int64)) + (2 ** (q - 1) if q else 0)
    return [int(-min(max(int(a) >> q, -FORCE_LIMIT), FORCE_LIMIT)) for a in acc]


def gain_bits_for(d: FirmwareDesign, pos_shift: int) -> tuple[int, str]:
    """The gain word ``[firmware] gain_bits`` asks for (``"auto"`` resolved), and why."""
    setting = d.firmware.get("gain_bits", 16)
    if setting in GAIN_BITS:
        return int(setting), f"gain_bits = {setting}"
    if setting != "auto":
        raise QuantisationError(f"{d.source}: firmware.gain_bits = {setting!r}; use 8, 16 or "
                                "\"auto\"")
    active = max(sum(g) for g in d.gamma)
    rate = float(d.firmware["control_rate_hz"])
    step16 = step_cycles(active, d.n_x, d.n_mass, pos_shift, gain_bits=16)
    budget = step_budget_cycles(rate)
    if step16 <= budget:
        return 16, (f"auto: 16-bit gains, step ~{step16} cycles within the {budget}-cycle "
                    "budget")
    return 8, (f"auto: 8-bit gains, the step with 16-bit gains (~{step16} cycles) exceeds the "
               f"{budget}-cycle budget")


def step8_note(d: FirmwareDesign, pos_shift: int, vel_shift: int, shifts: list[int]) -> str:
    """The 8-bit step of the slowest period (its e and q known), against the budget."""
    step = max(step_cycles(sum(g), d.n_x, d.n_mass, pos_shift, 8, vel_shift, q)
               for g, q in zip(d.gamma, shifts, strict=True))
    budget = step_budget_cycles(float(d.firmware["control_rate_hz"]))
    verdict = "within" if step <= budget else "OVER"
    return f"the step with 8-bit gains ~{step} cycles, {verdict} the {budget}-cycle budget"


@dataclass(frozen=True)
class FixedFormat:
    """Every fixed-point scale and table of one design."""

    pos_shift: int
    pos_lsb: float          # m per LSB
    vel_lsb: float          # m/s per LSB
    force_lsb: float        # N per LSB
    pos_limit: int
    vel_limit: int
    v_range: float
    w_max: float
    adc_zero: int           # zero_count * 2**pos_shift
    state_lsb: Array        # per state
    state_limit: Array
    gain_bits: int          # 16: int16 gains; 8: int8 mantissas
    gain_bits_reason: str
    K_vel_shift: int        # e: the velocity half's weight 2**e (0 with 16-bit gains)
    K_int: tuple[NDArray[np.int16] | NDArray[np.int8], ...]
    K_shift: tuple[int, ...]
    K_float: tuple[Array, ...]   # force LSB per state LSB (the float build's table)
    K_rel_error: tuple[float, ...]   # max |K_q - K| / max |K| per period
    acc_bound: tuple[float, ...]   # on |sum_j m_ij w_j x_j|, the rounding half apart
    est_tsv: int   # uint16 mantissas at shift EST_Q
    est_a: int
    est_b: int
    duty_gain: int
    duty_offset: int
    duty_shift: int
    pwm_top: int

    def K_from_int(self, j: int) -> Array:
        """The gain the firmware applies for period j, back in SI units (u = -K x)."""
        G = self.K_int[j].astype(np.float64) * self.column_weights / 2.0 ** self.K_shift[j]
        return G * self.force_lsb / self.state_lsb

    @property
    def column_weights(self) -> Array:
        """w_j: 1 on the positions, 2**K_vel_shift on the velocities."""
        return _column_weights(len(self.state_lsb) // 2, self.K_vel_shift)


def _column_weights(n_mass: int, vel_shift: int) -> Array:
    """1 on the n_mass positions, 2**vel_shift on the velocities (the 8-bit word's w_j)."""
    return np.concatenate([np.ones(n_mass), np.full(n_mass, 2.0**vel_shift)])


def _velocity_shift(G: list[Array], n: int) -> int:
    """e for 8-bit gains: log2 of the velocity columns' largest gain over the positions',
    rounded down, in 0..MAX_VEL_SHIFT (every period together: e is one per design)."""
    pos = max((float(np.max(np.abs(g[:, :n]))) for g in G), default=0.0)
    vel = max((float(np.max(np.abs(g[:, n:]))) for g in G), default=0.0)
    if pos <= 0 or vel <= pos:
        return 0
    return min(MAX_VEL_SHIFT, math.floor(math.log2(vel / pos)))


def quantise(d: FirmwareDesign, pwm_top: int) -> FixedFormat:
    """Choose every fixed-point format of ``d`` and quantise its tables."""
    adc = d.adc
    mpc = float(adc["metres_per_count"])
    zero = float(adc["zero_count"])
    half_counts = max(zero - adc["valid_min_count"], adc["valid_max_count"] - zero)
    pos_shift = 0
    while 2 * half_counts * 2 ** (pos_shift + 1) <= INT16_MAX and pos_shift < 12:
        pos_shift += 1
    pos_lsb = mpc / 2**pos_shift
    pos_limit = int(min(INT16_MAX, math.floor(2 * half_counts * 2**pos_shift)))
    eig = np.linalg.eigvals(d.A)
    w_max = float(np.max(np.abs(eig)))
    if w_max <= 0:
        w_max = 2 * math.pi * d.est_rate_hz / 10
    x_half = half_counts * mpc
    v_range = 4.0 * w_max * x_half
    vel_limit = INT16_MAX  # the firmware's estimator clamps here (hal_estimate, hal.h)
    vel_lsb = v_range / vel_limit
    # beta's velocity correction beta*pos_lsb/(Ts*vel_lsb) must stay below 1 (a 0.16
    # mantissa); coarsen the velocity LSB, i.e. widen the range, if it would not.
    Ts = d.Ts
    min_vel_lsb = d.est_beta * pos_lsb / Ts / 0.98
    if vel_lsb < min_vel_lsb:
        vel_lsb = min_vel_lsb
        v_range = vel_lsb * vel_limit
    force_lsb = d.max_force / FORCE_LIMIT
    n = d.n_mass
    state_lsb = np.concatenate([np.full(n, pos_lsb), np.full(n, vel_lsb)])
    state_limit = np.concatenate([np.full(n, float(pos_limit)), np.full(n, float(vel_limit))])
    K_float = [K * state_lsb[None, :] / force_lsb for K in d.K]
    bits, reason = gain_bits_for(d, pos_shift)
    e = _velocity_shift(K_float, n) if bits == 8 else 0
    weights = _column_weights(n, e)
    try:
        tables = [gain8_q(G, state_limit, weights, f"periods[{j}].K") if bits == 8
                  else gain_q(G, state_limit, f"periods[{j}].K") for j, G in enumerate(K_float)]
    except QuantisationError:
        if d.firmware.get("gain_bits") != "auto" or bits == 16:
            raise
        bits, e = 16, 0
        weights = _column_weights(n, e)
        reason += "; they do not fit 8 bits, so 16-bit gains (the step exceeds its budget)"
        tables = [gain_q(G, state_limit, f"periods[{j}].K") for j, G in enumerate(K_float)]
    K_int = [t[0] for t in tables]
    K_shift = [t[1] for t in tables]
    accs = [t[2] for t in tables]
    if bits == 8:
        reason += "; " + step8_note(d, pos_shift, e, K_shift)
    errs = []
    for K, Kq, q in zip(d.K, K_int, K_shift, strict=True):
        back = Kq.astype(np.float64) * weights / 2.0**q * force_lsb / state_lsb
        kmax = float(np.max(np.abs(K)))
        errs.append(float(np.max(np.abs(back - K))) / kmax if kmax else 0.0)
    est_tsv = est_q16(Ts * vel_lsb / pos_lsb, "estimator Ts * velocity LSB / position LSB")
    est_a = est_q16(d.est_alpha, "estimator alpha")
    est_b = est_q16(d.est_beta * pos_lsb / (Ts * vel_lsb), "estimator beta / Ts (in LSB)")
    # duty = (|u| * gain + offset) >> shift; at |u| = FORCE_LIMIT the duty must be TOP.
    # gain < 2^16 so that the product is one 16x16 -> 32 multiply on the AVR (unsigned:
    # FORCE_LIMIT * 65535 + offset < 2^32), the shift a compile-time constant.
    denom = d.force_per_volt * d.supply_voltage
    g = force_lsb * pwm_top / denom
    o = (-d.force_offset * pwm_top / denom) if d.compensate_offset else 0.0
    shift = 30
    while shift > 1 and (round(g * 2**shift) > 0xFFFF
                         or (FORCE_LIMIT * g + abs(o) + 1) * 2**shift >= 2**32):
        shift -= 1
    return FixedFormat(
        pos_shift=pos_shift, pos_lsb=pos_lsb, vel_lsb=vel_lsb, force_lsb=force_lsb,
        pos_limit=pos_limit, vel_limit=vel_limit, v_range=v_range, w_max=w_max,
        adc_zero=round(zero * 2**pos_shift), state_lsb=state_lsb, state_limit=state_limit,
        gain_bits=bits, gain_bits_reason=reason, K_vel_shift=e, K_int=tuple(K_int),
        K_shift=tuple(K_shift), K_float=tuple(K_float),
        K_rel_error=tuple(errs), acc_bound=tuple(accs), est_tsv=est_tsv, est_a=est_a,
        # the offset also carries the rounding half, so that full force is exactly TOP
        est_b=est_b, duty_gain=round(g * 2**shift),
        duty_offset=round(o * 2**shift) + 2 ** (shift - 1),
        duty_shift=shift, pwm_top=pwm_top,
    )
