"""The AVR firmware's timing as a model of cycles, for the designer and the benchmarks.

The constants are what the firmware's hand-written loops execute (counted by instruction, and
measured in simavr by ``bench/firmware_cycles.py``: 8 ESAs x 32 states, 16 sensors: estimate
2 469, kernel 6 739 with 16-bit gains and 4 232 with 8-bit ones, the rest of the step 1 051).  The
designer uses :func:`loop_delay_s` to verify the sampled loop with the delay the board adds:
a sensor's sample is taken before the tick (the ADC sequence runs in the idle end of the
previous period, hal/avr/hal.c ADC_LEAD), and u = -K x reaches the bridges when the step has
computed it, then at the next PWM period (the compare registers are double-buffered).
"""

from __future__ import annotations

__all__ = [
    "F_CPU_HZ",
    "estimator_cycles",
    "kernel_cycles",
    "loop_delay_s",
    "shift_cycles",
    "step_budget_cycles",
    "step_cycles",
]

F_CPU_HZ = 16_000_000
FLOOR_CYCLES_PER_MAC = 8  # also per 16x16 product of the estimator: 4 MUL/MULSU
# the gain kernel by gain word (firmware/quantise.py): (per MAC, per state and group of
# rows, per state once: sum_j x'_j in the first group's pass), measured in simavr on 8 x 32
# with 16-bit gains (6 739 cycles) and 8-bit ones (4 232 at e = 1, q = 6; 4 163..4 381 over q)
KERNEL_CYCLES = {16: (23, 5, 3), 8: (13, 5, 4)}
# 16-bit: a row's starting value, shift, clamp and store, and the call's share
KERNEL16_ROW = 54
# 8-bit, in e and q (hal_flash.h, counted by instruction and within 25 cycles of simavr, on
# the safe side): a row's shift to the byte boundary and clamp, a group's, and the call's
KERNEL8_ROW_BASE = 29
KERNEL8_GROUP_BASE = 16
KERNEL8_ONCE = 100
# e and q of the designs measured (the paper's network: e = 1..2, q = 5..6), for estimates
# made before a design's gains are quantised
TYPICAL_VEL_SHIFT = 1
TYPICAL_SHIFT = 6
# the control step's budget: a quarter of the control period (DESIGN.md, issue 6: 8 000
# cycles at 500 Hz), so that the idle time keeps the telemetry, the ADC sequence and the
# next period's gain copy
STEP_BUDGET_FRACTION = 0.25
ESTIMATOR_PRODUCTS_PER_SENSOR = 3  # v tsv, r a, r b
ESTIMATOR_CYCLES_PER_SENSOR = 135  # hal_estimate's common path, the shift by POS_SHIFT apart
ESTIMATOR_CYCLES_ONCE = 134  # its call, register saves and constant loads
# the step beside the estimate and the kernel (tick bookkeeping, duty conversion, PWM
# writes, telemetry enqueue): 1 051 measured on 8 ESAs
STEP_REST_CYCLES = 1_100
# one sensor's slot in the ADC sequence: a conversion (13 ADC clocks of 32 cycles) and the
# ISR with the UART interrupts nesting in it (hal/avr/hal.c ADC_LEAD)
ADC_SLOT_CYCLES = 13 * 32 + 400
WORST_POS_SHIFT = 7  # the slowest count << POS_SHIFT below the byte move (shift_cycles)


def shift_cycles(pos_shift: int) -> int:
    """hal_estimate's count << POS_SHIFT: a byte move from 8, SWAP for 4 bits at once."""
    if pos_shift >= 8:
        return 2 + (pos_shift - 8)
    if pos_shift >= 4:
        return 6 + 2 * (pos_shift - 4)
    return 2 * pos_shift


def estimator_cycles(n_mass: int, pos_shift: int) -> int:
    """Cycles of hal_estimate with every sensor inside the window and no clamp."""
    return n_mass * (ESTIMATOR_CYCLES_PER_SENSOR + shift_cycles(pos_shift)) + ESTIMATOR_CYCLES_ONCE


def _shift8(q: int) -> tuple[int, int]:
    """(cycles a row, bits a group) of the 8-bit kernel's shift by q: left to the byte
    boundary for 4 <= q < 8, right and a byte up below 4, right above 8."""
    if q < 4:
        return 4 * q + 3, q
    if q < 8:
        return 4 * (8 - q), 8 - q
    return 3 * (q - 8), q - 8


def kernel_cycles(n_active: int, n_x: int, gain_bits: int = 16,
                  vel_shift: int = TYPICAL_VEL_SHIFT, shift: int = TYPICAL_SHIFT) -> int:
    """Cycles of the firmware's gain kernel (``hal_gain_rows``, the call included): groups
    of 4 rows, the last of 2; the 8-bit kernel's for the period's e (vel_shift) and q
    (shift)."""
    per_mac, per_state_group, per_state = KERNEL_CYCLES[gain_bits]
    rows = n_active + (n_active & 1)
    groups = rows // 4 + (rows % 4 != 0)
    loop = rows * n_x * per_mac + groups * n_x * per_state_group + n_x * per_state
    if gain_bits == 16:
        return loop + rows * KERNEL16_ROW
    row_shift, group_bits = _shift8(shift)
    return (loop + rows * (KERNEL8_ROW_BASE + 4 * vel_shift + row_shift)
            + groups * (KERNEL8_GROUP_BASE + 3 * group_bits) + KERNEL8_ONCE + 4 * vel_shift)


def step_cycles(n_active: int, n_x: int, n_mass: int, pos_shift: int = WORST_POS_SHIFT,
                gain_bits: int = 16, vel_shift: int = TYPICAL_VEL_SHIFT,
                shift: int = TYPICAL_SHIFT) -> int:
    """The control step, tick to its last PWM write: estimate, kernel and the rest."""
    return (estimator_cycles(n_mass, pos_shift)
            + kernel_cycles(n_active, n_x, gain_bits, vel_shift, shift) + STEP_REST_CYCLES)


def step_budget_cycles(control_rate_hz: float) -> int:
    """The most cycles a control step may take at this rate."""
    return int(STEP_BUDGET_FRACTION * F_CPU_HZ / control_rate_hz)


def loop_delay_s(n_active: int, n_x: int, n_mass: int, pwm_frequency_hz: float,
                 gain_bits: int = 16) -> float:
    """Mean time from a sensor's sample to the force it causes, in seconds.

    Sensor i (of n) is sampled (n - i) ADC slots before the tick, (n + 1)/2 slots on
    average; the step then takes :func:`step_cycles` to write the last compare register,
    which the PWM takes over at its next period, half of one on average.
    """
    mean_age = ADC_SLOT_CYCLES * (n_mass + 1) / 2.0
    return ((mean_age + step_cycles(n_active, n_x, n_mass, gain_bits=gain_bits)) / F_CPU_HZ
            + 0.5 / float(pwm_frequency_hz))
