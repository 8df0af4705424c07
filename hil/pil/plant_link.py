"""The lockstep link between ``exo-pil`` and a plant written in Python.

Every ``substep`` cycles of simulated time the harness stops the CPU and sends one
:class:`Snapshot` (cycle counter, the registers of timers 1/3/4/5, every PORT and DDR
register, and in ``--uart-pipe`` mode the bytes the firmware sent since the last one); the
plant answers with the 16 ADC codes to serve until the next snapshot, an optional stop flag,
and bytes for the firmware's UART receiver.  The message layouts below are the C harness's
(hil/pil/exo_pil.c, ``plant_exchange``); :func:`check_layout` keeps the two in step.

Any plant fits: implement :class:`PilPlant`.  :func:`drive_from_snapshot` decodes what the
H-bridges see (duty, direction, enable) from the registers exactly as the ATmega2560's timers
produce it, so a plant never needs to know the firmware's internals.
"""

from __future__ import annotations

import os
import re
import struct
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from firmware.pins import PORT_LETTERS, PinMap
from hil.pil.harness import F_CPU, HarnessError

__all__ = [
    "FROM_PLANT",
    "TIMERS",
    "TO_PLANT",
    "Drive",
    "PilPlant",
    "Reply",
    "Snapshot",
    "TimerRegs",
    "check_layout",
    "drive_from_snapshot",
    "serve",
]

TIMERS = (1, 3, 4, 5)
N_ADC = 16
TO_PLANT_MAGIC = 0x50584F45
FROM_PLANT_MAGIC = 0x41584F45
# magic, cycle, 4 x (TCCRnA, TCCRnB, OCRnA, OCRnB, OCRnC, ICRn), 11 PORT, 11 DDR, n uart bytes
TO_PLANT = struct.Struct("<IQ" + "BBHHHH" * len(TIMERS) + f"{len(PORT_LETTERS)}B" * 2 + "H")
# magic, 16 ADC codes, stop, n uart bytes
FROM_PLANT = struct.Struct(f"<I{N_ADC}HBH")

# Waveform generation modes of the 16-bit timers (ATmega2560 datasheet, table 17-2).
_FAST = {5: 0xFF, 6: 0x1FF, 7: 0x3FF, 14: "ICR", 15: "OCRA"}
_PHASE = {1: 0xFF, 2: 0x1FF, 3: 0x3FF, 8: "ICR", 9: "OCRA", 10: "ICR", 11: "OCRA"}


@dataclass(frozen=True)
class TimerRegs:
    """The registers of one 16-bit timer that decide its three PWM outputs."""

    tccra: int
    tccrb: int
    ocr: tuple[int, int, int]  # A, B, C
    icr: int

    @property
    def wgm(self) -> int:
        return ((self.tccrb >> 3) & 0x3) << 2 | (self.tccra & 0x3)

    def com(self, channel: str) -> int:
        shift = {"A": 6, "B": 4, "C": 2}[channel]
        return (self.tccra >> shift) & 0x3

    def top(self) -> int | None:
        """TOP of a PWM mode, None outside PWM."""
        mode = self.wgm
        t = _FAST.get(mode, _PHASE.get(mode))
        if t is None:
            return None
        if t == "ICR":
            return self.icr
        if t == "OCRA":
            return self.ocr[0]
        assert isinstance(t, int)
        return t

    def duty(self, channel: str) -> float | None:
        """Fraction of the period the OCnx pin is high, None when the timer does not drive it.

        Fast PWM, non-inverting: high from BOTTOM through the compare match, (OCR + 1) /
        (TOP + 1) of the period, and always high once OCR >= TOP.  Phase correct: OCR / TOP.
        Inverting modes are the complement.  A stopped timer (no clock) holds its pin.
        """
        com = self.com(channel)
        top = self.top()
        if com < 2 or top is None or top == 0:
            return None
        ocr = self.ocr["ABC".index(channel)]
        if self.wgm in _FAST:
            high = 1.0 if ocr >= top else (ocr + 1) / (top + 1)
        else:
            high = min(ocr, top) / top
        return high if com == 2 else 1.0 - high


@dataclass(frozen=True)
class Snapshot:
    """One lockstep sample of the simulated board."""

    cycle: int
    timers: dict[int, TimerRegs]
    port: dict[str, int]
    ddr: dict[str, int]
    uart: bytes

    @property
    def t(self) -> float:
        return self.cycle / F_CPU

    @classmethod
    def parse(cls, head: bytes, uart: bytes) -> Snapshot:
        v = TO_PLANT.unpack(head)
        if v[0] != TO_PLANT_MAGIC:
            raise HarnessError(f"bad snapshot magic 0x{v[0]:08x} from exo-pil")
        timers = {}
        for i, n in enumerate(TIMERS):
            a, b, oa, ob, oc, icr = v[2 + 6 * i : 8 + 6 * i]
            timers[n] = TimerRegs(a, b, (oa, ob, oc), icr)
        base = 2 + 6 * len(TIMERS)
        nports = len(PORT_LETTERS)
        port = dict(zip(PORT_LETTERS, v[base : base + nports], strict=True))
        ddr = dict(zip(PORT_LETTERS, v[base + nports : base + 2 * nports], strict=True))
        return cls(cycle=v[1], timers=timers, port=port, ddr=ddr, uart=uart)

    def pin(self, port: str, bit: int) -> int | None:
        """Level driven on a GPIO pin, None if it is an input (floating on the bridge)."""
        if not (self.ddr[port] >> bit) & 1:
            return None
        return (self.port[port] >> bit) & 1


@dataclass(frozen=True)
class Drive:
    """What the H-bridges see: per ESA the duty fraction 0..1, the direction level, and the
    common enable; ``undriven`` lists pins the firmware left as inputs (they read as 0)."""

    duty: NDArray[np.float64]
    direction: NDArray[np.uint8]
    enable: int
    undriven: tuple[int, ...]


def drive_from_snapshot(snap: Snapshot, pins: PinMap) -> Drive:
    """Decode the PWM, direction and enable pins of the pin map from a snapshot."""
    n = len(pins.pwm)
    duty = np.zeros(n)
    direction = np.zeros(n, dtype=np.uint8)
    undriven: list[int] = []
    for i, (pin, timer, channel, port, bit) in enumerate(pins.pwm):
        level = snap.pin(port, bit)
        d = snap.timers[timer].duty(channel) if level is not None else None
        if level is None:
            undriven.append(pin)
        # With the compare output disconnected the pin is a plain GPIO at its PORT level.
        duty[i] = d if d is not None else float(level or 0)
    for i, (pin, port, bit) in enumerate(pins.dir):
        level = snap.pin(port, bit)
        if level is None:
            undriven.append(pin)
        direction[i] = level or 0
    enable = 1
    if pins.enable is not None:
        pin, port, bit = pins.enable
        level = snap.pin(port, bit)
        if level is None:
            undriven.append(pin)
        enable = level or 0
    return Drive(duty, direction, enable, tuple(undriven))


@dataclass
class Reply:
    """The plant's answer to one snapshot."""

    adc: NDArray[np.integer]
    stop: bool = False
    uart: bytes = b""


class PilPlant(Protocol):
    """Anything that answers snapshots: the network plant, a test loopback, a recorder."""

    def respond(self, snap: Snapshot) -> Reply: ...


def _read_exact(fd: int, n: int) -> bytes | None:
    chunks = []
    while n:
        b = os.read(fd, n)
        if not b:
            return None
        chunks.append(b)
        n -= len(b)
    return b"".join(chunks)


def serve(plant: PilPlant, from_harness: int, to_harness: int) -> int:
    """Answer snapshots until the harness closes its end; return how many were served."""
    served = 0
    while True:
        head = _read_exact(from_harness, TO_PLANT.size)
        if head is None:
            return served
        n_uart = struct.unpack_from("<H", head, TO_PLANT.size - 2)[0]
        uart = _read_exact(from_harness, n_uart) if n_uart else b""
        if uart is None:
            return served
        reply = plant.respond(Snapshot.parse(head, uart))
        codes = np.asarray(reply.adc, dtype=np.int64)
        if codes.shape != (N_ADC,) or codes.min() < 0 or codes.max() > 1023:
            raise HarnessError(f"the plant must answer 16 ADC codes in 0..1023, got {codes!r}")
        if len(reply.uart) > 4096:
            raise HarnessError("the plant may send at most 4096 UART bytes per snapshot")
        msg = FROM_PLANT.pack(FROM_PLANT_MAGIC, *codes.tolist(), int(reply.stop), len(reply.uart))
        try:
            os.write(to_harness, msg + reply.uart)
        except BrokenPipeError:
            return served
        served += 1


def check_layout(source: Path | None = None) -> None:
    """Raise if the C harness's message sizes differ from :data:`TO_PLANT`/:data:`FROM_PLANT`."""
    src = (source or Path(__file__).with_name("exo_pil.c")).read_text()
    n_timers = int(re.search(r"#define N_TIMERS (\d+)", src).group(1))  # type: ignore[union-attr]
    n_ports = int(re.search(r"#define N_PORTS (\d+)", src).group(1))  # type: ignore[union-attr]
    n_adc = int(re.search(r"#define N_ADC (\d+)", src).group(1))  # type: ignore[union-attr]
    to_len = 4 + 8 + n_timers * 10 + 2 * n_ports + 2
    from_len = 4 + 2 * n_adc + 1 + 2
    if (to_len, from_len) != (TO_PLANT.size, FROM_PLANT.size) or n_timers != len(TIMERS):
        raise HarnessError(
            f"exo_pil.c messages are {to_len}/{from_len} bytes, plant_link.py expects "
            f"{TO_PLANT.size}/{FROM_PLANT.size}"
        )
