"""What the board's ADC reads: positions to 10-bit counts, with optional noise and faults.

The calibration is the firmware's (design.json ``firmware.adc``): an ideal converter with
transitions at half a count, counts = floor(zero_count + x / metres_per_count + 1/2), clipped
to 0..1023.  The reading therefore differs from the true position by at most half a count
(``metres_per_count / 2``) inside the range.  Sensor noise, when asked for, is Gaussian in
metres, added before the quantiser and drawn from a seeded generator, so a run is
reproducible.  Fault injection overrides single channels: stuck at its last reading or held
at a given count (0 or 1023 is out of the firmware's valid window).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from hil.design_file import AdcCalibration
from hil.errors import DesignFileError

__all__ = ["ADC_CHANNELS", "ADC_MAX", "AdcModel"]

ADC_CHANNELS = 16
ADC_MAX = 1023
# the clip ufunc itself; np.clip's Python wrapper costs several times more per call
_clip = np.clip if not hasattr(np, "_core") else getattr(np._core.umath, "clip", np.clip)


class AdcModel:
    """Positions (m, per mass) to the 16 channels' counts.

    Parameters
    ----------
    cal : the design's calibration and channel map.
    noise_std_m : standard deviation of the position noise, m (0: none).
    seed : seed of the noise generator.
    """

    def __init__(self, cal: AdcCalibration, noise_std_m: float = 0.0, seed: int = 0) -> None:
        if noise_std_m < 0:
            raise DesignFileError(f"sensor noise must be >= 0 m, got {noise_std_m}")
        self.cal = cal
        self.noise_std_m = float(noise_std_m)
        self.rng = np.random.default_rng(seed)
        self._channels = np.asarray(cal.channels, dtype=np.intp)
        self._scale = 1.0 / cal.metres_per_count
        self._offset = cal.zero_count + 0.5
        self._tmp = np.zeros(len(cal.channels))
        self._rest = int(np.floor(cal.zero_count + 0.5))  # unused channels read x = 0
        self._out = np.full(ADC_CHANNELS, self._rest, dtype=np.uint16)
        self._held: dict[int, int] = {}
        self._identity = list(cal.channels) == list(range(len(cal.channels)))

    def counts(self, positions: NDArray[np.float64]) -> NDArray[np.uint16]:
        """The counts of all 16 channels for the given positions (a new array)."""
        out = np.empty(ADC_CHANNELS, dtype=np.uint16)
        self.counts_into(positions, out)
        return out

    def counts_into(self, positions: NDArray[np.float64], out: NDArray[np.uint16]) -> None:
        """:meth:`counts` written into ``out`` (16 channels), for the lockstep's trace rows."""
        tmp = self._tmp
        np.multiply(positions, self._scale, out=tmp)
        if self.noise_std_m:
            tmp += self.rng.standard_normal(tmp.shape[0]) * (self.noise_std_m * self._scale)
        tmp += self._offset
        np.floor(tmp, out=tmp)
        np.minimum(tmp, ADC_MAX, out=tmp)  # np.clip costs ~10x more per call
        np.maximum(tmp, 0.0, out=tmp)
        if self._identity:
            out[: tmp.shape[0]] = tmp
            if tmp.shape[0] < ADC_CHANNELS:
                out[tmp.shape[0] :] = self._rest
        else:
            out[:] = self._rest
            out[self._channels] = tmp
        for ch, value in self._held.items():
            out[ch] = value
        self._out = out

    def scaled_map(self, n_x: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """(Cy, c0) with Cy x + c0 = x_p / metres_per_count + zero_count + 1/2 per sensor.

        A plant that computes this alongside its state (:meth:`hil.plant.Plant.set_output_map`)
        lets :meth:`convert_scaled` finish the conversion in two vector operations.
        """
        n = len(self.cal.channels)
        Cy = np.zeros((n, n_x))
        Cy[:, :n] = np.eye(n) * self._scale
        return Cy, np.full(n, self._offset)

    def convert_scaled(self, scaled: NDArray[np.float64], out: NDArray[np.uint16]) -> None:
        """:meth:`counts_into` from the scaled positions of :meth:`scaled_map`.

        Clipping to [0, 1023] first makes the cast's truncation a floor, so this is the same
        quantiser as :meth:`counts_into` (a test holds them equal).
        """
        tmp = self._tmp
        if self.noise_std_m:
            np.add(
                scaled,
                self.rng.standard_normal(tmp.shape[0]) * (self.noise_std_m * self._scale),
                out=tmp,
            )
            _clip(tmp, 0.0, ADC_MAX, out=tmp)
        else:
            _clip(scaled, 0.0, ADC_MAX, out=tmp)
        if self._identity:
            out[: tmp.shape[0]] = tmp
        else:
            out[self._channels] = tmp
        for ch, value in self._held.items():
            out[ch] = value
        self._out = out

    @property
    def last(self) -> NDArray[np.uint16]:
        """The counts of the last conversion."""
        return self._out

    def to_position(self, counts: NDArray[np.integer]) -> NDArray[np.float64]:
        """Positions as the firmware reads them back from counts (mass order)."""
        c = np.asarray(counts, dtype=float)[..., self._channels]
        return (c - self.cal.zero_count) * self.cal.metres_per_count

    def hold(self, channel: int, count: int | None = None) -> None:
        """Hold ``channel`` at ``count``, or stuck at its last reading when ``count`` is None."""
        if not 0 <= channel < ADC_CHANNELS:
            raise DesignFileError(
                f"ADC channel {channel} does not exist; use 0..{ADC_CHANNELS - 1}"
            )
        value = int(self._out[channel]) if count is None else int(count)
        if not 0 <= value <= ADC_MAX:
            raise DesignFileError(f"an ADC count must be 0..{ADC_MAX}, got {value}")
        self._held[channel] = value

    def release(self, channel: int) -> None:
        """Let ``channel`` follow its sensor again."""
        self._held.pop(channel, None)
