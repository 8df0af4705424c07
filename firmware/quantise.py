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

Gains: for period j, ``G = K * lsb_state / lsb_force`` (force LSB per state LSB) is stored as
``round(G * 2**q)`` in int16, with the largest q such that every entry fits int16 **and**
``sum_j |Kq_ij| * limit_j + 2**(q-1) < 2**31`` on every row, ``limit_j`` the clamp of state j.
Since the firmware clamps every state to its limit, the int32 accumulator cannot overflow.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from designer.exceptions import ExoUserError
from firmware.design_io import FirmwareDesign

__all__ = [
    "EST_Q",
    "FORCE_LIMIT",
    "INT16_MAX",
    "INT32_MAX",
    "FixedFormat",
    "QuantisationError",
    "const_q",
    "est_q16",
    "gain_q",
    "quantise",
]

INT16_MAX = 32767
INT32_MAX = 2**31 - 1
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
    K_int: tuple[NDArray[np.int16], ...]
    K_shift: tuple[int, ...]
    K_float: tuple[Array, ...]   # force LSB per state LSB (the float build's table)
    K_rel_error: tuple[float, ...]   # max |K_q - K| / max |K| per period
    acc_bound: tuple[float, ...]
    est_tsv: int   # uint16 mantissas at shift EST_Q
    est_a: int
    est_b: int
    duty_gain: int
    duty_offset: int
    duty_shift: int
    pwm_top: int

    def K_from_int(self, j: int) -> Array:
        """The gain the firmware applies for period j, back in SI units (u = -K x)."""
        G = self.K_int[j].astype(np.float64) / 2.0 ** self.K_shift[j]
        return G * self.force_lsb / self.state_lsb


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
    K_int, K_shift, K_float, errs, accs = [], [], [], [], []
    for j, K in enumerate(d.K):
        G = K * state_lsb[None, :] / force_lsb
        Kq, q, acc = gain_q(G, state_limit, f"periods[{j}].K")
        K_int.append(Kq)
        K_shift.append(q)
        K_float.append(G)
        back = Kq.astype(np.float64) / 2.0**q * force_lsb / state_lsb
        kmax = float(np.max(np.abs(K)))
        errs.append(float(np.max(np.abs(back - K))) / kmax if kmax else 0.0)
        accs.append(acc)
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
        K_int=tuple(K_int), K_shift=tuple(K_shift), K_float=tuple(K_float),
        K_rel_error=tuple(errs), acc_bound=tuple(accs), est_tsv=est_tsv, est_a=est_a,
        # the offset also carries the rounding half, so that full force is exactly TOP
        est_b=est_b, duty_gain=round(g * 2**shift),
        duty_offset=round(o * 2**shift) + 2 ** (shift - 1),
        duty_shift=shift, pwm_top=pwm_top,
    )
