"""The SIL firmware as a Python object: the shared library's C API through ctypes.

The library (``build/sil/libexo_sil.so``, make target ``sil`` in firmware/Makefile) is the
firmware's portable core with its SIL HAL; its whole state lives in the library's globals.
To give every :class:`SilFirmware` its own state, even for two designs in one process, the
file is copied to a private temporary path before it is loaded (``dlopen`` returns the
already-loaded image for a path it has seen).  Every call passes preallocated buffers, so the
lockstep loop allocates nothing per tick.
"""

from __future__ import annotations

import ctypes
import shutil
import tempfile
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from hil.errors import SilLibraryError

__all__ = ["RESET_POWER_ON", "RESET_WATCHDOG", "SilFirmware", "SilState"]

RESET_POWER_ON = 1
RESET_WATCHDOG = 8

# name: (restype, argtypes) — the contract of firmware/hal/sil/sil_api.h.  Pointers are
# passed as plain addresses (c_void_p), so the hot path can hand the library the address of
# a row of a trace array and let it write there directly.
_vp = ctypes.c_void_p
_API: dict[str, tuple[object, list[object]]] = {
    "sil_reset": (None, [ctypes.c_uint8]),
    "sil_set_adc": (None, [_vp]),
    "sil_tick": (None, []),
    "sil_get_outputs": (None, [_vp, _vp, _vp]),
    "sil_pwm_top": (ctypes.c_uint16, []),
    "sil_uart_read": (ctypes.c_size_t, [_vp, ctypes.c_size_t]),
    "sil_uart_write": (None, [ctypes.c_char_p, ctypes.c_size_t]),
    "sil_micros": (ctypes.c_uint32, []),
    "sil_corrupt_table": (None, [ctypes.c_uint16]),
    "sil_get_state": (None, [_vp, _vp, _vp, _vp, _vp]),
}


class SilState:
    """Preallocated buffers of one :meth:`SilFirmware.read_state` call (firmware units)."""

    def __init__(self, n_x: int, n_u: int) -> None:
        self.x_hat = np.zeros(n_x, dtype=np.int16)
        self.u = np.zeros(n_u, dtype=np.int16)
        self.fault = np.zeros(1, dtype=np.uint16)
        self.period = np.zeros(1, dtype=np.uint8)
        self.flags = np.zeros(1, dtype=np.uint8)


class SilFirmware:
    """One loaded instance of the SIL firmware.

    Parameters
    ----------
    library : path of ``libexo_sil.so``.
    n_x, n_u : dimensions of the design it was built for (sizes of the state buffers).

    Raises
    ------
    SilLibraryError
        If the file is missing, cannot be loaded, or lacks a function of the SIL API.
    """

    def __init__(self, library: str | Path, n_x: int, n_u: int) -> None:
        src = Path(library)
        if not src.is_file():
            raise SilLibraryError(
                f"{src}: no SIL library; build it with `make -C firmware sil "
                "GENERATED_DIR=DIR` after `exo codegen DESIGN.json --out DIR`"
            )
        self._tmp = tempfile.TemporaryDirectory(prefix="exo-sil-")
        private = Path(self._tmp.name) / src.name
        shutil.copyfile(src, private)
        try:
            self._lib = ctypes.CDLL(str(private))
        except OSError as exc:
            raise SilLibraryError(f"{src}: cannot be loaded ({exc}); rebuild it") from None
        for name, (restype, argtypes) in _API.items():
            try:
                fn = getattr(self._lib, name)
            except AttributeError:
                raise SilLibraryError(
                    f"{src}: does not export `{name}` of the SIL API (firmware/hal/sil/"
                    "sil_api.h); rebuild it from the current firmware sources"
                ) from None
            fn.restype = restype
            fn.argtypes = argtypes
        self.n_x, self.n_u = n_x, n_u
        self.path = src
        self.top = int(self._lib.sil_pwm_top())
        self.duty = np.zeros(8, dtype=np.int16)
        self.direction = np.zeros(8, dtype=np.uint8)
        self._enable = ctypes.c_uint8(0)
        self.state = SilState(n_x, n_u)
        self._adc = np.zeros(16, dtype=np.uint16)
        self._rx_size = 4096
        self._rx = (ctypes.c_uint8 * self._rx_size)()
        # bound C entry points and argument pointers of the hot path
        self._tick = self._lib.sil_tick
        self._set_adc = self._lib.sil_set_adc
        self._get_outputs = self._lib.sil_get_outputs
        self._get_state = self._lib.sil_get_state
        self._uart_read = self._lib.sil_uart_read
        self._p_adc = self._adc.ctypes.data
        self._p_duty = self.duty.ctypes.data
        self._p_dir = self.direction.ctypes.data
        self._p_en = ctypes.addressof(self._enable)
        s = self.state
        self._p_state = (
            s.x_hat.ctypes.data,
            s.u.ctypes.data,
            s.fault.ctypes.data,
            s.period.ctypes.data,
            s.flags.ctypes.data,
        )
        self._rx_addr = ctypes.addressof(self._rx)
        self._p_rx = self._rx_addr
        #: the raw entry points, for a caller that passes its own addresses
        self.c_set_adc = self._set_adc
        self.c_tick = self._tick
        self.c_get_outputs = self._get_outputs
        self.c_get_state = self._get_state
        self.c_micros = self._lib.sil_micros

    def close(self) -> None:
        """Forget the private copy (the image stays mapped until the process exits)."""
        self._tmp.cleanup()

    def reset(self, cause: int = RESET_POWER_ON) -> None:
        """Reset the firmware: boot runs again (table CRC check, info frame)."""
        self._lib.sil_reset(int(cause))

    def set_adc(self, counts: NDArray[np.uint16]) -> None:
        """What the 16 ADC channels read at the next tick."""
        self._adc[:] = counts
        self._set_adc(self._p_adc)

    def tick(self) -> None:
        """One control period of the firmware."""
        self._tick()

    def read_outputs(self) -> int:
        """Fill :attr:`duty` and :attr:`direction`; return the enable pin's level."""
        self._get_outputs(self._p_duty, self._p_dir, self._p_en)
        return int(self._enable.value)

    def read_state(self) -> SilState:
        """Fill and return :attr:`state` (x_hat, u, fault, period, flags)."""
        self._get_state(*self._p_state)
        return self.state

    def uart_read(self) -> bytes:
        """Every byte the firmware transmitted since the last call."""
        n = self._uart_read(self._p_rx, self._rx_size)
        if n < self._rx_size:
            return ctypes.string_at(self._rx_addr, n) if n else b""
        chunks = [ctypes.string_at(self._rx_addr, n)]
        while n == self._rx_size:
            n = self._uart_read(self._p_rx, self._rx_size)
            chunks.append(ctypes.string_at(self._rx_addr, n))
        return b"".join(chunks)

    def uart_write(self, data: bytes) -> None:
        """Bytes arriving on the firmware's RX line."""
        if data:
            self._lib.sil_uart_write(bytes(data), len(data))

    def micros(self) -> int:
        """The firmware's clock, us."""
        return int(self._lib.sil_micros())

    def corrupt_table(self, byte_index: int) -> None:
        """Flip a bit of the tables; the firmware sees it at its next reset."""
        self._lib.sil_corrupt_table(int(byte_index))
