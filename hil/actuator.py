"""What the H-bridges and the ESAs do with the firmware's PWM outputs.

Voltage: V = duty / TOP * supply, positive when the direction pin is at
``positive_dir_level``, negative otherwise, and zero when the enable pin is low.  Force: the
measured force-voltage map of one ESA, F = kf V + F0 for V > 0 (kf = 0.0146 N/V,
F0 = -0.0088 N by default), mirrored for V < 0 (F = kf V - F0), and F = 0 at V = 0 (no
current).  The offset F0 is the actuator's own; a firmware that compensates it
(``compensate_offset``) adds |F0| / kf volts to every non-zero command, and what remains is
the PWM resolution kf * supply / TOP per count.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from hil.errors import DesignFileError

__all__ = ["ActuatorModel"]


class ActuatorModel:
    """PWM duty, direction and enable to the force each ESA applies.

    Parameters
    ----------
    top : PWM counter top (duty TOP is full supply).
    supply_voltage : bridge supply, V.
    force_per_volt : kf, N/V.
    force_offset : F0, N (the map's intercept for V > 0).
    positive_dir_level : level of the direction pin that gives a positive voltage.
    """

    def __init__(
        self,
        top: int,
        supply_voltage: float,
        force_per_volt: float,
        force_offset: float,
        positive_dir_level: int = 0,
    ) -> None:
        if top <= 0:
            raise DesignFileError(f"PWM TOP must be positive, got {top}")
        self.top = int(top)
        self.supply_voltage = float(supply_voltage)
        self.force_per_volt = float(force_per_volt)
        self.force_offset = float(force_offset)
        self.positive_dir_level = int(positive_dir_level)
        self._volts_per_count = self.supply_voltage / self.top
        # The hot path looks forces up in a table indexed by (direction level, duty): the
        # same arithmetic as :meth:`voltage` and the map, evaluated once per duty count.
        duty = np.arange(self.top + 1)
        table = np.zeros((2, self.top + 1))
        for level in (0, 1):
            table[level] = self._map(self.voltage(duty, np.full_like(duty, level), 1))
        self._table = table
        self._zero = np.zeros(8)

    @property
    def force_lsb(self) -> float:
        """Force of one duty count, N: the PWM resolution."""
        return self.force_per_volt * self._volts_per_count

    def voltage(
        self, duty: NDArray[np.integer], direction: NDArray[np.integer], enable: int
    ) -> NDArray[np.float64]:
        """Bridge voltages, V."""
        d = np.clip(np.asarray(duty, dtype=float), 0, self.top)
        sign = np.where(np.asarray(direction) == self.positive_dir_level, 1.0, -1.0)
        v = sign * d * self._volts_per_count
        return v if enable else np.zeros_like(v)

    def _map(self, v: NDArray[np.float64]) -> NDArray[np.float64]:
        return np.where(v != 0.0, self.force_per_volt * v + np.sign(v) * self.force_offset, 0.0)

    def force(
        self, duty: NDArray[np.integer], direction: NDArray[np.integer], enable: int
    ) -> NDArray[np.float64]:
        """Forces, N, from the force-voltage map with its offset (a fresh array)."""
        return self._map(self.voltage(duty, direction, enable))

    def force_into(
        self, duty: NDArray[np.int16], direction: NDArray[np.uint8], out: NDArray[np.float64]
    ) -> None:
        """The forces of an enabled bridge set, by table look-up, written into ``out``.

        Direction levels must be 0 or 1 and duties 0..TOP (the SIL API's contract).
        """
        out[:] = self._table[direction, duty]

    def force_fast(
        self, duty: NDArray[np.int16], direction: NDArray[np.uint8], enable: int
    ) -> NDArray[np.float64]:
        """:meth:`force` for 8 channels by table look-up; returns a reused buffer.

        Direction levels must be 0 or 1 and duties 0..TOP (the SIL API's contract).
        """
        if not enable:
            return self._zero
        return self._table[direction, duty]
