"""Coil temperatures of a SIL run, from the voltage the firmware actually put on each bridge.

The design's thermal model (designer/thermal.py, C dT/dt = V^2/R - (T - T_amb)/R_th) driven
by every tick's PWM, V = duty/TOP * supply while the bridge is enabled, integrated exactly over
each tick (V is constant over a tick).  V^2/R with the average voltage is the coil's heat when
its inductance smooths the 20 kHz current to nearly DC, the same figure the designer's
schedule uses; a purely resistive coil would heat by duty * supply^2 / R, more.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from designer.config import ThermalConfig
from hil.lockstep import SilTrace

__all__ = ["coil_temperatures", "thermal_config"]

Array = NDArray[np.float64]


def thermal_config(design_path: Path) -> ThermalConfig | None:
    """The thermal model of the design's config, or None when it has none."""
    doc = json.loads(Path(design_path).read_text())
    raw = ((doc.get("config") or {}).get("periods") or {}).get("thermal")
    return None if raw is None else ThermalConfig.model_validate(raw)


def coil_temperatures(
    trace: SilTrace, top: int, supply_V: float, rate_hz: float, th: ThermalConfig
) -> Array:
    """Temperature of every ESA's coils (deg C) at every tick, from ambient at t = 0."""
    volts = trace.duty.astype(float) / float(top) * supply_V * (trace.enable[:, None] != 0)
    heat = volts**2 / th.coil_resistance_ohm
    tau = th.thermal_resistance_K_per_W * th.thermal_capacitance_J_per_K
    a = float(np.exp(-1.0 / (rate_hz * tau)))
    rise = np.zeros(heat.shape[1])
    out = np.empty(heat.shape)
    for k in range(heat.shape[0]):
        out[k] = rise
        rise = a * rise + (1.0 - a) * th.thermal_resistance_K_per_W * heat[k]
    return th.ambient_C + out
