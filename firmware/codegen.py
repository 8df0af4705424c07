"""``exo codegen``: design.json -> ``exo_design.h`` and ``exo_protocol.h`` through Jinja2.

The templates (``firmware/templates/*.in.h``) only select blocks and loop over lists; every
number is computed here, from design.json alone (acados-style: JSON is the contract).
Outputs are written to a temporary file and renamed, so a failure never leaves a partial
header behind.
"""

from __future__ import annotations

import math
import os
import struct
import tempfile
import zlib
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import jinja2
import numpy as np

from designer.exceptions import ExoUserError
from firmware.design_io import FirmwareDesign, load_design
from firmware.pins import PinMap, validate_pin_map
from firmware.protocol_spec import Spec, load_spec
from firmware.quantise import FORCE_LIMIT, INT16_MAX, FixedFormat, QuantisationError, quantise

__all__ = [
    "FW_VERSION",
    "F_CPU",
    "TEMPLATES",
    "Generated",
    "codegen",
    "design_context",
    "render",
    "tables_image",
]

F_CPU = 16_000_000
FW_VERSION = 0x0100  # major*256 + minor
TEMPLATES = [("exo_design.in.h", "exo_design.h"), ("exo_protocol.in.h", "exo_protocol.h")]
TEMPLATE_DIR = Path(__file__).parent / "templates"


@dataclass(frozen=True)
class Generated:
    """What codegen produced, for reports and tests."""

    design: FirmwareDesign
    fmt: FixedFormat
    pins: PinMap
    spec: Spec
    number_format: str
    tables_crc: int
    tables_bytes: int
    files: tuple[Path, ...]
    context: dict[str, Any]


def _f32_bits(x: float) -> int:
    return int(struct.unpack("<I", struct.pack("<f", x))[0])


def _c_float(x: float) -> str:
    """A C float literal that reads back to the same float32 (9 significant digits)."""
    t = f"{x:.9g}"
    if not any(c in t for c in ".en"):
        t += ".0"
    return t + "f"


def _timing(fw: dict[str, Any], src: str) -> dict[str, int]:
    rate = int(fw["control_rate_hz"])
    ocr = round(F_CPU / (8 * rate)) - 1
    if abs(F_CPU / (8 * (ocr + 1)) - rate) > 1e-3 * rate:
        raise ExoUserError(f"{src}: firmware.control_rate_hz = {rate} cannot be made within 0.1% "
                           "by Timer1 at 16 MHz / 8; choose a divisor of 2 MHz (e.g. 500, 1000)")
    pwm_hz = fw.get("pwm_frequency_hz", 20000)
    if isinstance(pwm_hz, bool) or not isinstance(pwm_hz, int) or not 15000 <= pwm_hz <= 100000:
        raise ExoUserError(f"{src}: firmware.pwm_frequency_hz = {pwm_hz!r} must be an integer in "
                           "15000..100000 (inaudible, and >= 160 duty steps)")
    top = round(F_CPU / pwm_hz) - 1
    baud = fw.get("baud", 1_000_000)
    if isinstance(baud, bool) or not isinstance(baud, int) or baud < 9600:
        raise ExoUserError(f"{src}: firmware.baud = {baud!r} must be an integer >= 9600")
    ubrr = round(F_CPU / (8 * baud)) - 1
    if ubrr < 0 or abs(F_CPU / (8 * (ubrr + 1)) / baud - 1) > 0.02:
        raise ExoUserError(f"{src}: firmware.baud = {baud} is more than 2% off what USART0 makes "
                           "at 16 MHz with U2X; use 1000000, 500000, 250000 or 2000000")
    dec = fw.get("telemetry_decimation", 5)
    if isinstance(dec, bool) or not isinstance(dec, int) or not 1 <= dec <= 255:
        raise ExoUserError(f"{src}: firmware.telemetry_decimation = {dec!r} must be 1..255")
    hb = fw.get("heartbeat_timeout_ms", 0)
    if isinstance(hb, bool) or not isinstance(hb, int) or not 0 <= hb <= 60000:
        raise ExoUserError(f"{src}: firmware.heartbeat_timeout_ms = {hb!r} must be 0..60000")
    return {
        "rate": rate, "timer1_ocr": ocr, "tick_us": round(1e6 / rate), "pwm_hz": pwm_hz,
        "pwm_top": top, "baud": baud, "ubrr": ubrr, "decimation": dec,
        "heartbeat_ticks": math.ceil(hb * rate / 1000),
    }


def tables_image(ctx: dict[str, Any]) -> bytes:
    """The little-endian byte image of ``exo_tables_t`` (what the firmware's CRC covers)."""
    out = bytearray()
    out += struct.pack(f"<{len(ctx['dwell_ticks'])}I", *ctx["dwell_ticks"])
    out += struct.pack("<ii", ctx["duty_gain"], ctx["duty_offset"])
    kfmt = {"float": "f", 16: "h", 8: "b"}[
        "float" if ctx["number_format"] == "float" else ctx["gain_bits"]]
    gains = b"".join(struct.pack(f"<{len(row)}{kfmt}", *row)
                     for period in ctx["K_values"] for row in period)
    if not ctx["gains_last"]:
        out += gains
    out += struct.pack(f"<{len(ctx['K_shift'])}h", *ctx["K_shift"])
    out += struct.pack(f"<{len(ctx['masks'])}H", *ctx["masks"])
    out += struct.pack(f"<{len(ctx['order'])}H", *ctx["order"])
    out += struct.pack("<3H", *ctx["est"])
    out += struct.pack("<hhHHhh", ctx["duty_shift"], ctx["adc_zero"], ctx["adc_min"],
                       ctx["adc_max"], ctx["pos_limit"], ctx["vel_limit"])
    if ctx["gains_last"]:
        out += gains
    out += bytes(ctx["hash_bytes"])
    return bytes(out)


def design_context(d: FirmwareDesign, spec_path: Path | None = None) -> tuple[dict[str, Any], Any]:
    """Everything the templates need, computed and checked."""
    fw = d.firmware
    src = d.source
    fmt_name = fw.get("number_format", "fixed")
    if fmt_name not in ("fixed", "float"):
        raise ExoUserError(f"{src}: firmware.number_format = {fmt_name!r}; use \"fixed\" or "
                           "\"float\"")
    t = _timing(fw, src)
    pins = validate_pin_map(
        fw.get("pwm_pins", []), fw.get("dir_pins", []), fw.get("enable_pin"),
        fw.get("adc_channels", []), d.n_u, d.n_mass, bool(fw.get("can", False)),
    )
    fmt = quantise(d, t["pwm_top"])
    if fmt.vel_limit != INT16_MAX:
        # hal_estimate clamps the velocity estimate at INT16_MAX (firmware/hal/hal.h)
        raise QuantisationError(f"{src}: velocity limit {fmt.vel_limit}: the firmware's "
                                f"estimator clamps at {INT16_MAX}")
    kw: dict[str, Any] = {"NX": d.n_x, "NU": d.n_u}
    spec = load_spec(kw) if spec_path is None else load_spec(kw, spec_path)
    telem = spec.header_len + spec.frame("telemetry").payload_len + 4
    if telem > spec.max_frame_bytes:
        raise ExoUserError(f"{src}: a telemetry frame of this design takes {telem} bytes, more "
                           f"than the protocol's max_frame_bytes = {spec.max_frame_bytes}")
    if fmt_name == "float":
        # rounded to float32 first: 9 digits of a float32 read back to exactly it in C
        K_values = [[[float(np.float32(v)) for v in row] for row in G] for G in fmt.K_float]
        K_rows = [[[_c_float(v) for v in row] for row in G] for G in K_values]
        K_shift = [0] * d.n_periods
        notes = ["Gains: float, force LSB per state LSB (no quantisation beyond float32)."]
    else:
        K_values = [[[int(v) for v in row] for row in Kq] for Kq in fmt.K_int]
        K_rows = [[[str(v) for v in row] for row in P] for P in K_values]
        K_shift = list(fmt.K_shift)
        notes = [f"Gain word: {fmt.gain_bits_reason}."] + [_gain_note(fmt, j)
                                                           for j in range(d.n_periods)]
    wide = fmt_name != "float" and fmt.gain_bits == 16
    masks = [sum(1 << i for i, g in enumerate(gam) if g) for gam in d.gamma]
    max_active = max(sum(gam) for gam in d.gamma)
    ctx: dict[str, Any] = {
        **t,
        "source": Path(src).name, "design_hash": d.hash_hex,
        "hash_bytes": list(bytes.fromhex(d.hash_hex)),
        "nx": d.n_x, "nu": d.n_u, "nmass": d.n_mass, "np": d.n_periods, "n_order": len(d.order),
        "number_format": fmt_name, "fw_version": FW_VERSION,
        "gain_bits": fmt.gain_bits, "k_vel_shift": fmt.K_vel_shift,
        # int8 gains go last, before the hash (1-byte members: no padding either way)
        "gains_last": fmt_name != "float" and fmt.gain_bits == 8,
        "pos_shift": fmt.pos_shift, "force_limit": FORCE_LIMIT,
        "pos_lsb_txt": f"{fmt.pos_lsb:.6g}", "vel_lsb_txt": f"{fmt.vel_lsb:.6g}",
        "force_lsb_txt": f"{fmt.force_lsb:.6g}", "v_range_txt": f"{fmt.v_range:.4g}",
        "w_max_txt": f"{fmt.w_max:.4g}", "max_force_txt": f"{d.max_force:.4g}",
        "pos_lsb_bits": _f32_bits(fmt.pos_lsb), "vel_lsb_bits": _f32_bits(fmt.vel_lsb),
        "force_lsb_bits": _f32_bits(fmt.force_lsb),
        "gain_notes": notes,
        "pwm_pins": [p[0] for p in pins.pwm], "pwm_timers": [p[1] for p in pins.pwm],
        "pwm_channels": [f"'{p[2]}'" for p in pins.pwm],
        "pwm_ports": [f"'{p[3]}'" for p in pins.pwm], "pwm_bits": [p[4] for p in pins.pwm],
        "pwm_timer_set": sum(1 << t_ for t_ in {p[1] for p in pins.pwm}),
        "dir_pins": [p[0] for p in pins.dir], "dir_ports": [f"'{p[1]}'" for p in pins.dir],
        "dir_bits": [p[2] for p in pins.dir], "enable": pins.enable,
        "adc_channels": list(pins.adc_channels), "can": bool(fw.get("can", False)),
        "dwell_ticks": [max(1, round(s * t["rate"])) for s in d.dwell_s],
        "compensate": int(d.compensate_offset), "duty_gain": fmt.duty_gain,
        "duty_offset": fmt.duty_offset, "duty_shift": fmt.duty_shift,
        "K_values": K_values, "K_rows": K_rows, "K_shift": K_shift, "masks": masks,
        "order": list(d.order), "max_active": max_active,
        # one shift for every period (8..15): the 16-bit AVR kernel unrolls it
        # (hal/avr/hal_flash.h); the 8-bit kernel takes each period's shift at run time
        "k_shift_all": (K_shift[0] if wide and len(set(K_shift)) == 1
                        and 8 <= K_shift[0] < 16 else None),
        # shifts that differ but all lie in 8..15: the kernel's byte shift plus a short loop
        "k_shift_8_15": (wide and len(set(K_shift)) > 1
                         and all(8 <= q < 16 for q in K_shift)),
        "est": [fmt.est_tsv, fmt.est_a, fmt.est_b],
        # zero * 2^POS_SHIFT modulo 2^16, as int16: the firmware only ever subtracts it
        # modulo 2^16 from count * 2^POS_SHIFT (hal_estimate), exact for every count in the
        # window; the true value overflows int16 for a zero high in the ADC's range
        "adc_zero": (fmt.adc_zero + 0x8000) % 0x10000 - 0x8000,
        "adc_min": int(d.adc["valid_min_count"]),
        "adc_max": int(d.adc["valid_max_count"]), "pos_limit": fmt.pos_limit,
        "vel_limit": fmt.vel_limit, "spec": spec,
    }
    ctx.update(_switch_slew(d, fmt.force_lsb, t["rate"]))
    if any(v > 0xFFFFFFFF for v in ctx["dwell_ticks"]):
        raise ExoUserError(f"{src}: schedule.dwell_s is too long for a 32-bit tick counter")
    image = tables_image(ctx)
    ctx["tables_bytes"] = len(image)
    ctx["tables_crc"] = zlib.crc32(image)
    return ctx, (fmt, pins, spec)


def _gain_note(fmt: FixedFormat, j: int) -> str:
    """One period's gain format, for the header and ``exo codegen``."""
    q = fmt.K_shift[j]
    if fmt.gain_bits == 16:
        word = f"Q{15 - q}.{q} (int16 / 2^{q})"
    else:
        word = (f"int8 / 2^{q}, velocities x 2^{fmt.K_vel_shift}")
    return (f"Period {j}: gains {word}, max relative error {fmt.K_rel_error[j]:.2e}, "
            f"|accumulator| <= {fmt.acc_bound[j]:.4g} < 2^31")


def _switch_slew(d: FirmwareDesign, force_lsb: float, rate: float) -> dict[str, int]:
    """The force slew limit after a period switch (firmware/core/app.c, docs/firmware.md).

    The designer certifies that the commanded force may jump by at most J (the largest
    force_jump_bound_N, a 2-norm over the ESAs, so a bound on each one) at a switch and the
    switched bound on ||p|| still holds.  The firmware spreads that jump over the transition
    (switch_transition_s, T ticks): per tick each ESA's force moves by at most ceil(J / T),
    so it never changes faster than the certified jump spread over T, nor in total by more
    than the jump itself over the transition.  The limit holds until no ESA needs it (the
    force has caught up with u = -K x), at most 8 T ticks.  No switching check in the design:
    no limit (EXO_SWITCH_SLEW 0).
    """
    if d.switch_jump_N is None or d.n_periods < 2:
        return {"switch_slew": 0, "switch_max_ticks": 0}
    ticks = min(255, max(1, round(d.switch_transition_s * rate)))
    slew = math.ceil(d.switch_jump_N / force_lsb / ticks)
    return {"switch_slew": min(FORCE_LIMIT - 1, max(1, slew)),
            "switch_max_ticks": min(255, 8 * ticks)}


def _env() -> jinja2.Environment:
    return jinja2.Environment(
        loader=jinja2.FileSystemLoader(str(TEMPLATE_DIR)),
        undefined=jinja2.StrictUndefined, trim_blocks=True, lstrip_blocks=True,
        keep_trailing_newline=True, autoescape=False,
    )


def render(ctx: dict[str, Any]) -> dict[str, str]:
    """Render every template of :data:`TEMPLATES`; returns {output name: text}."""
    env = _env()
    return {out: env.get_template(tpl).render(**ctx) for tpl, out in TEMPLATES}


def _write_atomic(path: Path, text: str) -> None:
    fd, tmp = tempfile.mkstemp(dir=path.parent, prefix=f".{path.name}.")
    try:
        with os.fdopen(fd, "w") as f:
            f.write(text)
        os.replace(tmp, path)
    except BaseException:
        Path(tmp).unlink(missing_ok=True)
        raise


def codegen(design_path: str | Path, out_dir: str | Path, check_hash: bool = True) -> Generated:
    """Read, check and quantise a design and write the headers into ``out_dir``."""
    d, _doc = load_design(design_path, check_hash)
    ctx, (fmt, pins, spec) = design_context(d)
    texts = render(ctx)  # render everything before writing anything
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    files = []
    for name, text in texts.items():
        _write_atomic(out / name, text)
        files.append(out / name)
    return Generated(d, fmt, pins, spec, ctx["number_format"], ctx["tables_crc"],
                     ctx["tables_bytes"], tuple(files), ctx)
