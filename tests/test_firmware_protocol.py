"""The C side of the protocol against its one spec (firmware/protocol/protocol.toml).

A small decoder here, written from the spec alone (not from the firmware's Python), decodes
what the SIL build of the firmware transmits and encodes the commands it receives."""

from __future__ import annotations

import ctypes
import re
import struct
import subprocess
import tomllib
import zlib
from pathlib import Path
from typing import Any

import pytest

from firmware.codegen import Generated, codegen
from firmware.testing import fixture_design, write_fixture

ROOT = Path(__file__).resolve().parent.parent
SPEC = tomllib.loads((ROOT / "firmware" / "protocol" / "protocol.toml").read_text())
FMT = {"u8": "B", "i8": "b", "u16": "H", "i16": "h", "u32": "I", "i32": "i", "f32": "f"}


def _layout(fields: list[dict[str, Any]], dims: dict[str, int]) -> list[tuple[str, str, int]]:
    out = []
    for f in fields:
        m = re.fullmatch(r"(\w+)\[(\w+)\]", f["type"])
        if m:
            n = m.group(2)
            out.append((f["name"], m.group(1), int(n) if n.isdigit() else dims[n]))
        else:
            out.append((f["name"], f["type"], 0))
    return out


def _struct(fields: list[dict[str, Any]], dims: dict[str, int]) -> str:
    return "<" + "".join(f"{n}{FMT[t]}" if n else FMT[t] for _, t, n in _layout(fields, dims))


def cobs_encode(data: bytes) -> bytes:
    out, block = bytearray(), bytearray()
    for b in data:
        if b == 0:
            out += bytes([len(block) + 1]) + block
            block = bytearray()
        else:
            block.append(b)
            if len(block) == 254:
                out += b"\xff" + block
                block = bytearray()
    out += bytes([len(block) + 1]) + block
    return bytes(out) + b"\x00"


def cobs_decode(data: bytes) -> bytes:
    out, i = bytearray(), 0
    while i < len(data):
        code = data[i]
        assert code != 0 and i + code <= len(data) + 0
        out += data[i + 1:i + code]
        i += code
        if code != 0xFF and i < len(data):
            out.append(0)
    return bytes(out)


class Decoder:
    def __init__(self, dims: dict[str, int]) -> None:
        self.dims = dims
        self.by_id = {f["id"]: f for f in SPEC["frame"]}
        self.hdr = "<" + "".join(FMT[h["type"]] for h in SPEC["header"])

    def decode(self, raw: bytes) -> dict[str, Any]:
        body, crc = raw[:-4], struct.unpack("<I", raw[-4:])[0]
        assert zlib.crc32(body) == crc, "bad CRC"
        hlen = struct.calcsize(self.hdr)
        hdr = dict(zip([h["name"] for h in SPEC["header"]], struct.unpack(self.hdr, body[:hlen]),
                       strict=True))
        assert hdr["version"] == SPEC["version"]
        spec = self.by_id[hdr["type"]]
        assert spec["direction"] == "device_to_host"
        fmt = _struct(spec.get("fields", []), self.dims)
        assert len(body) - hlen == struct.calcsize(fmt), f"length of {spec['name']}"
        vals = list(struct.unpack(fmt, body[hlen:]))
        fields: dict[str, Any] = {}
        for name, _t, n in _layout(spec.get("fields", []), self.dims):
            if n:
                fields[name], vals = vals[:n], vals[n:]
            else:
                fields[name] = vals.pop(0)
        return {"name": spec["name"], **hdr, **fields}

    def frames(self, wire: bytes) -> list[dict[str, Any]]:
        assert wire == b"" or wire.endswith(b"\x00")
        return [self.decode(cobs_decode(p)) for p in wire.split(b"\x00")[:-1]]


def encode_command(name: str, seq: int, **fields: Any) -> bytes:
    spec = next(f for f in SPEC["frame"] if f["name"] == name)
    assert spec["direction"] == "host_to_device"
    hdr = struct.pack("<" + "".join(FMT[h["type"]] for h in SPEC["header"]),
                      SPEC["version"], spec["id"], seq, 0)
    payload = struct.pack(_struct(spec["fields"], {}), *[fields[f["name"]] for f in spec["fields"]])
    body = hdr + payload
    return cobs_encode(body + struct.pack("<I", zlib.crc32(body)))


class Sil:
    def __init__(self, lib: Path) -> None:
        self.L = ctypes.CDLL(str(lib))
        self.L.sil_uart_read.restype = ctypes.c_size_t
        self.L.sil_uart_read.argtypes = [ctypes.c_void_p, ctypes.c_size_t]
        self.L.sil_uart_write.argtypes = [ctypes.c_char_p, ctypes.c_size_t]
        self.L.sil_micros.restype = ctypes.c_uint32
        self.L.sil_pwm_top.restype = ctypes.c_uint16

    def read(self) -> bytes:
        buf = (ctypes.c_uint8 * 65536)()
        n = self.L.sil_uart_read(buf, 65536)
        return bytes(buf[:n])

    def write(self, data: bytes) -> None:
        self.L.sil_uart_write(data, len(data))

    def adc(self, counts: list[int]) -> None:
        self.L.sil_set_adc((ctypes.c_uint16 * 16)(*counts))

    def state(self) -> tuple[list[int], list[int], int, int, int]:
        x, u = (ctypes.c_int16 * 32)(), (ctypes.c_int16 * 16)()
        f, p, fl = ctypes.c_uint16(), ctypes.c_uint8(), ctypes.c_uint8()
        self.L.sil_get_state(x, u, ctypes.byref(f), ctypes.byref(p), ctypes.byref(fl))
        return list(x), list(u), f.value, p.value, fl.value


@pytest.fixture(scope="module")
def built(tmp_path_factory: pytest.TempPathFactory) -> tuple[Generated, Sil, dict[str, Any]]:
    d = tmp_path_factory.mktemp("proto")
    doc = fixture_design()
    g = codegen(write_fixture(d / "design.json", doc), d / "generated")
    r = subprocess.run(["make", "-s", "-C", str(ROOT / "firmware"), "sil",
                        f"GENERATED_DIR={d / 'generated'}", f"BUILD_DIR={d}"],
                       capture_output=True, text=True, timeout=300, stdin=subprocess.DEVNULL)
    assert r.returncode == 0, r.stderr
    return g, Sil(d / "sil" / "libexo_sil.so"), doc


def test_generated_c_header_matches_spec(built) -> None:
    g = built[0]
    h = (g.files[1]).read_text()
    defs = dict(re.findall(r"#define (EXO_\w+) (0x[0-9A-F]+|\d+)u", h))
    num = {k: int(v, 0) for k, v in defs.items()}
    assert num["EXO_PROTO_VERSION"] == SPEC["version"]
    assert num["EXO_PROTO_MAX_FRAME"] == SPEC["max_frame_bytes"]
    dims = {"NX": 32, "NU": 8}
    for f in SPEC["frame"]:
        up = f["name"].upper()
        assert num[f"EXO_FRAME_{up}"] == f["id"]
        assert num[f"EXO_{up}_LEN"] == struct.calcsize(_struct(f.get("fields", []), dims))
        off = 0
        for name, t, n in _layout(f.get("fields", []), dims):
            assert num[f"EXO_{up}_OFF_{name.upper()}"] == off, (f["name"], name)
            off += struct.calcsize("<" + FMT[t]) * (n or 1)
    for k, v in SPEC["faults"].items():
        assert num[f"EXO_FAULT_{k.upper()}"] == v
    for k, v in SPEC["results"].items():
        assert num[f"EXO_RESULT_{k.upper()}"] == v


def test_boot_info_frame(built) -> None:
    g, sil, doc = built
    sil.L.sil_reset(1)
    (info,) = Decoder({"NX": 32, "NU": 8}).frames(sil.read())
    assert info["name"] == "info" and info["seq"] == 0
    assert bytes(info["design_hash"]).hex() == doc["hash"]
    assert info["table_crc"] == g.tables_crc
    assert (info["nx"], info["nu"], info["n_periods"], info["control_rate_hz"]) == (32, 8, 1, 500)
    assert info["fw_version"] == 0x0100 and info["reset_cause"] == 1
    f32 = lambda v: struct.unpack("<f", struct.pack("<f", v))[0]  # noqa: E731
    assert info["position_lsb"] == f32(g.fmt.pos_lsb)
    assert info["velocity_lsb"] == f32(g.fmt.vel_lsb)
    assert info["force_lsb"] == f32(g.fmt.force_lsb)


def test_telemetry_and_commands(built) -> None:
    _, sil, _ = built
    dec = Decoder({"NX": 32, "NU": 8})
    sil.L.sil_reset(1)
    sil.read()
    counts = [512 + 3 * i for i in range(16)]
    sil.adc(counts)
    seen = []
    for _ in range(25):
        sil.L.sil_tick()
        frames = dec.frames(sil.read())
        x, u, fault, period, flags = sil.state()
        for fr in frames:
            assert fr["name"] == "telemetry"
            assert fr["x_hat"] == x and fr["u"] == u[:8]
            assert (fr["fault"], fr["period"], fr["flags"]) == (fault, period, flags)
            assert fr["timestamp_us"] == sil.L.sil_micros() == fr["tick"] * 2000
        seen += frames
    assert [f["tick"] for f in seen] == [5, 10, 15, 20, 25]  # decimation 5 of the config
    assert [f["seq"] for f in seen] == [1, 2, 3, 4, 5]
    assert seen[0]["active_mask"] == 0xFF and seen[0]["flags"] & 0x04  # stopped: safe state
    # the first tick primes x_hat with the measurement itself
    assert seen[0]["x_hat"][:16] == [c * 32 - 16368 for c in counts]
    sil.write(encode_command("ping", 7, token=0xDEADBEEF) + encode_command("start", 8)
              + encode_command("get_info", 9))
    sil.L.sil_tick()
    frames = dec.frames(sil.read())
    names = [f["name"] for f in frames]
    assert names == ["pong", "ack", "info"], names
    assert frames[0]["token"] == 0xDEADBEEF
    assert (frames[1]["command_type"], frames[1]["command_seq"], frames[1]["result"]) == \
        (0x10, 8, SPEC["results"]["ok"])
    for _ in range(5):
        sil.L.sil_tick()
    tel = dec.frames(sil.read())[-1]
    assert tel["flags"] & 0x01 and not tel["flags"] & 0x04  # running
    assert any(v != 0 for v in tel["u"])


# ------------------------------------------------------------------ CAN transport
CAN = SPEC["can"]


def can_segments(raw: bytes, base: int, counter: int) -> list[tuple[int, bytes]]:
    """The spec's segmentation, written from protocol.toml's comment."""
    can_id = base + raw[1]
    top = counter << CAN["index_bits"]
    first, nxt = CAN["first_segment_data"], CAN["next_segment_data"]
    out = [(can_id, bytes((top, len(raw))) + raw[:first])]
    for k, start in enumerate(range(first, len(raw), nxt), 1):
        out.append((can_id, bytes((top | k,)) + raw[start:start + nxt]))
    return out


def can_reassemble(frames: list[tuple[int, bytes]]) -> list[bytes]:
    msgs, part = [], {}
    imask = (1 << CAN["index_bits"]) - 1
    for can_id, d in frames:
        assert CAN["device_to_host_base"] <= can_id < CAN["device_to_host_base"] + 256
        ctr, idx = d[0] >> CAN["index_bits"], d[0] & imask
        if idx == 0:
            assert can_id not in part, "a message started before the last one ended"
            part[can_id] = [ctr, 1, d[1], bytearray(d[2:])]
        else:
            p = part[can_id]
            assert (p[0], p[1]) == (ctr, idx), "segment out of order"
            p[3] += d[1:]
            p[1] += 1
        p = part[can_id]
        assert len(d) <= 8 and len(p[3]) <= p[2]
        if len(p[3]) == p[2]:
            msgs.append(bytes(p[3]))
            del part[can_id]
    assert not part, "an unfinished message"
    return msgs


@pytest.fixture(scope="module")
def can_sil(tmp_path_factory: pytest.TempPathFactory) -> Sil:
    from firmware.testing import variant_config

    d = tmp_path_factory.mktemp("can")
    cfg, text = variant_config(can=True)
    codegen(write_fixture(d / "design.json", fixture_design(cfg, text)), d / "generated")
    r = subprocess.run(["make", "-s", "-C", str(ROOT / "firmware"), "sil",
                        f"GENERATED_DIR={d / 'generated'}", f"BUILD_DIR={d}"],
                       capture_output=True, text=True, timeout=300, stdin=subprocess.DEVNULL)
    assert r.returncode == 0, r.stderr
    h = (d / "generated" / "exo_protocol.h").read_text()
    for key, macro in [("host_to_device_base", "H2D_BASE"), ("device_to_host_base", "D2H_BASE"),
                       ("index_bits", "INDEX_BITS"), ("first_segment_data", "FIRST_DATA")]:
        assert re.search(rf"#define EXO_CAN_{macro} (0x[0-9A-F]+|\d+)u", h)
        assert int(re.search(rf"#define EXO_CAN_{macro} (0x[0-9A-F]+|\d+)u", h).group(1), 0) \
            == CAN[key]
    s = Sil(d / "sil" / "libexo_sil.so")
    s.L.sil_can_read.argtypes = [ctypes.c_void_p, ctypes.c_void_p, ctypes.c_void_p]
    s.L.sil_can_write.argtypes = [ctypes.c_uint16, ctypes.c_char_p, ctypes.c_uint8]
    s.L.sil_can_segment_drops.restype = ctypes.c_uint16
    return s


def _can_drain(s: Sil) -> list[tuple[int, bytes]]:
    out = []
    cid, dlc, data = ctypes.c_uint16(), ctypes.c_uint8(), (ctypes.c_uint8 * 8)()
    while s.L.sil_can_read(ctypes.byref(cid), data, ctypes.byref(dlc)):
        out.append((cid.value, bytes(data[:dlc.value])))
    return out


def _can_send(s: Sil, frames: list[tuple[int, bytes]]) -> None:
    for can_id, d in frames:
        assert s.L.sil_can_write(can_id, d, len(d)) == 1


def test_can_carries_the_same_frames_as_serial(can_sil: Sil) -> None:
    s = can_sil
    s.L.sil_reset(1)
    s.adc([512] * 16)
    for _ in range(10):
        s.L.sil_tick()
    serial = [cobs_decode(p) for p in s.read().split(b"\x00")[:-1]]
    frames = _can_drain(s)
    assert can_reassemble(frames) == serial  # the same bytes, in the same order
    assert len(serial) == 3  # info at boot, two telemetry frames
    tel = [f for f in frames if f[0] == CAN["device_to_host_base"] + 0x01]
    assert len(tel) == 2 * (1 + -(-(len(serial[1]) - 6) // 7))  # 15 segments each
    # the message counter advances per CAN id
    assert {f[1][0] >> 6 for f in tel} == {0, 1}


def test_commands_over_can(can_sil: Sil) -> None:
    s = can_sil
    s.L.sil_reset(1)
    s.adc([512] * 16)
    s.L.sil_tick()
    s.read()
    _can_drain(s)
    ping = cobs_decode(encode_command("ping", 3, token=0x01020304)[:-1])
    start = cobs_decode(encode_command("start", 4)[:-1])
    _can_send(s, can_segments(ping, CAN["host_to_device_base"], 0)
              + can_segments(start, CAN["host_to_device_base"], 0))
    s.L.sil_tick()
    dec = Decoder({"NX": 32, "NU": 8})
    replies = [dec.decode(m) for m in can_reassemble(_can_drain(s))]
    assert [r["name"] for r in replies][:2] == ["pong", "ack"]
    assert replies[0]["token"] == 0x01020304 and replies[1]["result"] == 0
    assert s.state()[4] & 0x01  # running
    # a message that lost its middle segment is dropped and counted, never executed
    stop = cobs_decode(encode_command("stop", 5)[:-1])
    segs = can_segments(stop, CAN["host_to_device_base"], 1)
    assert len(segs) == 2
    before = s.L.sil_can_segment_drops()
    _can_send(s, segs[1:])  # no segment 0
    s.L.sil_tick()
    assert s.L.sil_can_segment_drops() == before + 1
    assert s.state()[4] & 0x01  # still running: the broken stop did nothing
    _can_send(s, segs)
    s.L.sil_tick()
    assert not s.state()[4] & 0x01  # the whole stop arrived


def test_sequence_numbers_stay_in_order_through_a_fault(built) -> None:
    _, sil, _ = built
    dec = Decoder({"NX": 32, "NU": 8})
    sil.L.sil_reset(1)
    sil.adc([512] * 16)
    wire = b""
    for k in range(12):
        if k == 4:  # the fault latches on a telemetry tick (tick 5)
            sil.adc([512] * 15 + [1023])
        sil.L.sil_tick()
        wire += sil.read()
    frames = dec.frames(wire)
    assert [f["seq"] for f in frames] == list(range(len(frames)))
    names = [f["name"] for f in frames]
    assert "fault_event" in names
    ev = frames[names.index("fault_event")]
    assert (ev["fault"], ev["detail"], ev["tick"]) == (1, 15, 5)
