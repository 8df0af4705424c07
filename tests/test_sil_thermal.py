"""Coil temperatures of a SIL run against the thermal model's closed form."""

from __future__ import annotations

import numpy as np

from designer.config import ThermalConfig
from designer.thermal import step_response
from hil.lockstep import SilTrace
from hil.thermal import coil_temperatures

TH = ThermalConfig(coil_resistance_ohm=5.4, thermal_resistance_K_per_W=20.0,
                   thermal_capacitance_J_per_K=3.0, ambient_C=25.0, limit_C=80.0)


def _trace(n: int, duty: np.ndarray, enable: np.ndarray) -> SilTrace:
    z = np.zeros
    return SilTrace(t=np.arange(n) / 500.0, x=z((n, 4)), adc=z((n, 16), np.uint16),
                    x_hat=z((n, 4), np.int16), u=z((n, 2), np.int16), force=z((n, 2)),
                    duty=duty.astype(np.int16), direction=z((n, 2), np.uint8),
                    enable=enable.astype(np.uint8), period=z(n, np.uint8),
                    flags=z(n, np.uint8), fault=z(n, np.uint16), micros=z(n, np.uint32))


def test_constant_duty_heats_as_the_closed_form():
    n, top = 60_000, 799
    duty = np.zeros((n, 2))
    duty[:, 0] = 400  # about half of 12 V on ESA 1, nothing on ESA 2
    temps = coil_temperatures(_trace(n, duty, np.ones(n)), top, 12.0, 500.0, TH)
    power = (400 / top * 12.0) ** 2 / TH.coil_resistance_ohm
    expected = step_response(power, np.arange(n) / 500.0, TH)
    assert np.allclose(temps[:, 0], expected, atol=1e-9)
    assert np.all(temps[:, 1] == TH.ambient_C)


def test_a_disabled_bridge_does_not_heat():
    n, top = 1000, 799
    duty = np.full((n, 2), top)
    temps = coil_temperatures(_trace(n, duty, np.zeros(n)), top, 12.0, 500.0, TH)
    assert np.all(temps == TH.ambient_C)
