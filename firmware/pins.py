"""The Arduino Mega 2560 pin map and the validation of the config's pin assignment.

Pin numbers are the Arduino Mega's (as printed on the board); the port/bit table is the one
of the Arduino core's ``variants/mega/pins_arduino.h`` (a test checks it against that file
when it is installed).  PWM needs a 16-bit timer whose TOP we can set for >= 15 kHz with
~10 bits of resolution: timers 3, 4 and 5.  Timer 1 is the control tick, timers 0 and 2 are
8-bit, so their pins are refused with the list of valid ones.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

from designer.exceptions import ExoUserError

__all__ = [
    "PORT_LETTERS",
    "PWM_CHANNELS",
    "PinMap",
    "PinMapError",
    "pin_port_bit",
    "validate_pin_map",
]

PORT_LETTERS = "ABCDEFGHJKL"  # ATmega2560 has no port I

# Arduino Mega digital pin -> (port letter, bit), pins 0..69 (54..69 are A0..A15).
_PORT_BIT = [
    "E0", "E1", "E4", "E5", "G5", "E3", "H3", "H4", "H5", "H6", "B4", "B5",
    "B6", "B7", "J1", "J0", "H1", "H0", "D3", "D2", "D1", "D0", "A0", "A1",
    "A2", "A3", "A4", "A5", "A6", "A7", "C7", "C6", "C5", "C4", "C3", "C2",
    "C1", "C0", "D7", "G2", "G1", "G0", "L7", "L6", "L5", "L4", "L3", "L2",
    "L1", "L0", "B3", "B2", "B1", "B0", "F0", "F1", "F2", "F3", "F4", "F5",
    "F6", "F7", "K0", "K1", "K2", "K3", "K4", "K5", "K6", "K7",
]

# Pins on an output-compare channel of a 16-bit timer the firmware can use for PWM:
# pin -> (timer, channel).
PWM_CHANNELS: dict[int, tuple[int, str]] = {
    5: (3, "A"), 2: (3, "B"), 3: (3, "C"),
    6: (4, "A"), 7: (4, "B"), 8: (4, "C"),
    46: (5, "A"), 45: (5, "B"), 44: (5, "C"),
}

# Output-compare pins the firmware cannot use, and why (named in the error).
_OTHER_TIMER_PINS = {
    4: "OC0B of the 8-bit Timer0", 13: "OC0A/OC1C (Timer0 is 8-bit, Timer1 is the control tick)",
    9: "OC2B of the 8-bit Timer2", 10: "OC2A of the 8-bit Timer2",
    11: "OC1A of Timer1, the control tick", 12: "OC1B of Timer1, the control tick",
}

_RESERVED = {0: "USART0 RX (the host link)", 1: "USART0 TX (the host link)"}
_SPI = {50: "SPI MISO", 51: "SPI MOSI", 52: "SPI SCK", 53: "SPI SS"}


class PinMapError(ExoUserError, ValueError):
    """The firmware pin map is impossible on the Arduino Mega 2560."""


def pin_port_bit(pin: int) -> tuple[str, int]:
    """Port letter and bit of an Arduino Mega digital pin (0..69)."""
    if not 0 <= pin < len(_PORT_BIT):
        raise PinMapError(f"pin {pin} does not exist on the Arduino Mega 2560 (pins 0..69)")
    s = _PORT_BIT[pin]
    return s[0], int(s[1])


@dataclass(frozen=True)
class PinMap:
    """A validated pin map: per ESA (timer, channel, port, bit) of its PWM pin, its direction
    pin's (port, bit), the enable pin, and the ADC channel of each position sensor."""

    pwm: tuple[tuple[int, int, str, str, int], ...]   # (pin, timer, channel, port, bit)
    dir: tuple[tuple[int, str, int], ...]             # (pin, port, bit)
    enable: tuple[int, str, int] | None
    adc_channels: tuple[int, ...]


def _where(field: str) -> str:
    return f"design.json firmware.{field} (from muscle.toml [firmware] {field})"


def validate_pin_map(
    pwm_pins: Sequence[int],
    dir_pins: Sequence[int],
    enable_pin: int | None,
    adc_channels: Sequence[int],
    n_u: int,
    n_sensors: int,
    can: bool = False,
) -> PinMap:
    """Check the pin assignment and resolve it to ports; raise :class:`PinMapError`.

    Checks: one PWM and one direction pin per ESA, every PWM pin on a timer 3/4/5 output
    compare channel, no pin used twice (ADC inputs A0..A15 and the UART pins included), one
    ADC channel per position sensor, each 0..15 and distinct.
    """
    valid = ", ".join(str(p) for p in sorted(PWM_CHANNELS))
    if len(pwm_pins) != n_u:
        raise PinMapError(
            f"{_where('pwm_pins')}: {len(pwm_pins)} pins for {n_u} ESAs; give one PWM pin per "
            f"ESA, chosen from {valid}"
        )
    if len(dir_pins) != n_u:
        raise PinMapError(
            f"{_where('dir_pins')}: {len(dir_pins)} pins for {n_u} ESAs; give one direction "
            "pin per ESA"
        )
    if len(adc_channels) != n_sensors:
        raise PinMapError(
            f"{_where('adc_channels')}: {len(adc_channels)} channels for {n_sensors} position "
            "sensors; give one ADC channel (0..15) per mass"
        )
    used: dict[int, str] = {}

    def claim(pin: int, role: str, field: str) -> None:
        if not isinstance(pin, int) or isinstance(pin, bool):
            raise PinMapError(f"{_where(field)}: {pin!r} is not a pin number; use 0..69")
        pin_port_bit(pin)  # range check
        if pin in _RESERVED:
            raise PinMapError(
                f"{_where(field)}: pin {pin} is {_RESERVED[pin]}; choose another pin"
            )
        if can and pin in _SPI:
            raise PinMapError(
                f"{_where(field)}: pin {pin} is {_SPI[pin]}, needed by the MCP2515 CAN "
                "controller (firmware.can = true); choose another pin"
            )
        if pin in used:
            raise PinMapError(
                f"{_where(field)}: pin {pin} is used twice ({used[pin]} and {role}); "
                "give every signal its own pin"
            )
        used[pin] = role

    for ch in adc_channels:
        if not isinstance(ch, int) or isinstance(ch, bool) or not 0 <= ch <= 15:
            raise PinMapError(f"{_where('adc_channels')}: {ch!r} is not an ADC channel; use 0..15")
        claim(54 + ch, f"ADC input A{ch}", "adc_channels")
    pwm = []
    for i, pin in enumerate(pwm_pins):
        if pin not in PWM_CHANNELS:
            why = _OTHER_TIMER_PINS.get(pin, "not an output-compare pin")
            raise PinMapError(
                f"{_where('pwm_pins')}[{i}]: pin {pin} cannot carry the PWM of ESA {i + 1} "
                f"({why}); the valid PWM pins (16-bit timers 3, 4, 5) are {valid}"
            )
        claim(pin, f"PWM of ESA {i + 1}", "pwm_pins")
        timer, chan = PWM_CHANNELS[pin]
        port, bit = pin_port_bit(pin)
        pwm.append((pin, timer, chan, port, bit))
    dirs = []
    for i, pin in enumerate(dir_pins):
        claim(pin, f"direction of ESA {i + 1}", "dir_pins")
        port, bit = pin_port_bit(pin)
        dirs.append((pin, port, bit))
    enable = None
    if enable_pin is not None:
        claim(enable_pin, "bridge enable", "enable_pin")
        port, bit = pin_port_bit(enable_pin)
        enable = (enable_pin, port, bit)
    return PinMap(tuple(pwm), tuple(dirs), enable, tuple(int(c) for c in adc_channels))
