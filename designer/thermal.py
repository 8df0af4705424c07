"""First-order thermal model of the ESA coils and the heat a design drives through them.

Each ESA is one lumped body, C dT/dt = P(t) - (T - T_amb)/R_th, heated by the Joule loss of
its coils.  Over a cyclic schedule with a constant heat P_j in period j (length L), the
temperature rise Theta = T - T_amb at the end of period j obeys
Theta_j = a Theta_{j-1} + (1 - a) R_th P_j with a = exp(-L/tau), tau = R_th C.  The periodic
orbit is linear in the heats, and it bounds every trajectory that starts at ambient: the
difference to the orbit decays as exp(-t/tau) from a non-positive start.  Within a period the
temperature moves monotonically towards R_th P_j, so its maximum is at a period end.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from designer.config import ActuatorConfig, ThermalConfig

__all__ = [
    "coil_power_W",
    "periodic_rise_matrix",
    "periodic_temperatures",
    "step_response",
]

Array = NDArray[np.float64]


def coil_power_W(force_N: Array, act: ActuatorConfig, th: ThermalConfig) -> Array:
    """Joule heat of an ESA commanded to ``force_N`` (N, per ESA, any sign).

    The firmware applies V = (|F| - offset)/slope for a non-zero command when it compensates
    the offset (else |F|/slope), clipped at the supply; the coil current is V/R.
    """
    f = np.abs(np.asarray(force_N, dtype=float))
    extra = -act.force_offset_N if act.compensate_offset else 0.0
    volts = np.where(f > 0, (f + extra) / act.force_per_volt_N_per_V, 0.0)
    volts = np.minimum(volts, act.supply_voltage_V)
    return volts**2 / th.coil_resistance_ohm


def periodic_rise_matrix(count: int, length_s: float, th: ThermalConfig) -> Array:
    """Matrix G with Theta_end = G @ P on the periodic orbit of a cyclic schedule.

    ``Theta_end[j]`` is the temperature rise above ambient at the end of period j when period
    q's heat is ``P[q]`` (W), the schedule repeating forever.
    """
    tau = th.thermal_resistance_K_per_W * th.thermal_capacitance_J_per_K
    a = float(np.exp(-length_s / tau))
    G = np.zeros((count, count))
    denom = 1.0 - a**count
    for j in range(count):
        for q in range(count):
            lag = (j - q) % count
            G[j, q] = (a**lag) * (1.0 - a) * th.thermal_resistance_K_per_W / denom
    return G


def periodic_temperatures(power_W: Array, length_s: float, th: ThermalConfig) -> Array:
    """Temperatures (deg C) at the end of each period on the periodic orbit.

    ``power_W`` has shape (T, n_esa); the result has the same shape.
    """
    p = np.asarray(power_W, dtype=float)
    G = periodic_rise_matrix(p.shape[0], length_s, th)
    return th.ambient_C + G @ p


def step_response(power_W: float, t_s: Array, th: ThermalConfig) -> Array:
    """Closed form from ambient under a constant heat: T_amb + R P (1 - exp(-t/tau))."""
    tau = th.thermal_resistance_K_per_W * th.thermal_capacitance_J_per_K
    t = np.asarray(t_s, dtype=float)
    return th.ambient_C + th.thermal_resistance_K_per_W * power_W * (1.0 - np.exp(-t / tau))
