"""The Python side of the protocol: spec parsing, COBS, CRC, encode/decode, rejection counts."""

from __future__ import annotations

import random
import struct
import time
import tomllib
from dataclasses import dataclass

import pytest

from host.cobs import cobs_decode, cobs_encode, max_encoded_size
from host.codec import CobsDeframer, FrameDecoder, FrameEncoder, LinkCounters
from host.crc import CHECK_VALUE, crc32
from host.errors import ProtocolSpecError
from host.spec import DEFAULT_SPEC_PATH, Dims, default_spec, load_spec

SPEC = default_spec()
DIMS = Dims(32, 8)


def sample_fields(name: str, dims: Dims = DIMS, k: int = 0) -> dict:
    """Valid values for every field of frame ``name`` (varied by ``k``)."""
    out: dict = {}
    rng = random.Random(k)
    for f in SPEC.by_name(name).fields:
        lo, hi = {
            "u8": (0, 255),
            "u16": (0, 65535),
            "u32": (0, 2**32 - 1),
            "i16": (-32768, 32767),
            "i32": (-(2**31), 2**31 - 1),
        }.get(f.scalar, (0, 0))
        if f.is_bytes:
            out[f.name] = bytes(rng.randrange(256) for _ in range(f.count(dims)))
        elif f.scalar == "f32":
            out[f.name] = struct.unpack("<f", struct.pack("<f", rng.uniform(-1, 1)))[0]
        elif f.is_array:
            out[f.name] = [rng.randint(lo, hi) for _ in range(f.count(dims))]
        else:
            out[f.name] = rng.randint(lo, hi)
    if name == "info":
        out["nx"], out["nu"] = dims.nx, dims.nu
    return out


def test_spec_matches_toml_file():
    data = tomllib.loads(DEFAULT_SPEC_PATH.read_text())
    assert SPEC.version == data["version"]
    assert {f.name: f.id for f in SPEC.frames.values()} == {
        f["name"]: f["id"] for f in data["frame"]
    }
    assert SPEC.header.size == 8
    tel = SPEC.by_name("telemetry")
    assert tel.layout(DIMS).size == 4 + 1 + 1 + 2 + 2 + 2 * 32 + 2 * 8
    assert SPEC.by_name("info").layout(None).size == 32 + 2 + 4 + 1 + 1 + 1 + 2 + 4 * 3 + 1
    with pytest.raises(KeyError):
        tel.layout(None)


def test_bad_spec_is_a_user_error(tmp_path):
    bad = tmp_path / "p.toml"
    bad.write_text(
        DEFAULT_SPEC_PATH.read_text().replace(
            'type = "u32", doc = "control tick', 'type = "u24", doc = "control tick'
        )
    )
    with pytest.raises(ProtocolSpecError, match="u24"):
        load_spec(bad)
    with pytest.raises(ProtocolSpecError, match="not found"):
        load_spec(tmp_path / "missing.toml")


def test_crc_is_crc32_iso_hdlc():
    assert crc32(b"123456789") == CHECK_VALUE


@pytest.mark.parametrize("n", [0, 1, 2, 253, 254, 255, 508, 600])
def test_cobs_roundtrip_and_no_zeros(n):
    rng = random.Random(n)
    for zeros in (0.0, 0.3, 1.0):
        data = bytes(0 if rng.random() < zeros else rng.randrange(1, 256) for _ in range(n))
        enc = cobs_encode(data)
        assert b"\x00" not in enc
        assert len(enc) <= max_encoded_size(n)
        assert cobs_decode(enc) == data


def test_cobs_decodes_the_encoding_without_trailing_code():
    """Encoders differ on a final 254-byte block (with or without a trailing 0x01): both decode."""
    data = bytes(range(1, 255))
    assert cobs_decode(b"\xff" + data) == data
    assert cobs_decode(b"\xff" + data + b"\x01") == data


def test_cobs_rejects_bad_codes():
    assert cobs_decode(b"\x05ab") is None  # code points past the end
    assert cobs_decode(b"\x02a\x00") is None  # a zero inside


@pytest.mark.parametrize("frame", sorted(f.name for f in SPEC.frames.values()))
def test_every_frame_roundtrips(frame):
    spec = SPEC.by_name(frame)
    enc = FrameEncoder(spec.direction, SPEC, DIMS)
    dec = FrameDecoder(spec.direction, SPEC, dims=DIMS)
    fields = sample_fields(frame)
    raw = enc.encode(frame, fields, timestamp_us=123456)
    out = dec.decode(cobs_decode(cobs_encode(raw)))
    assert out is not None and out.complete
    assert (out.name, out.seq, out.timestamp_us, out.fields) == (frame, 0, 123456, fields)


def test_telemetry_before_info_is_held_then_completed():
    enc = FrameEncoder("device_to_host", SPEC, DIMS)
    dec = FrameDecoder()
    tel = sample_fields("telemetry")
    early = dec.decode(enc.encode("telemetry", tel))
    assert early is not None and not early.complete
    assert early.fields == {k: tel[k] for k in ("tick", "period", "flags", "active_mask", "fault")}
    info = dec.decode(enc.encode("info", sample_fields("info")))
    assert info is not None and dec.dims == DIMS
    done = dec.complete(early)
    assert done is not None and done.fields == tel
    # a held frame that does not fit the dims announced later is a length rejection
    dec2 = FrameDecoder()
    other = Dims(30, 8)
    held = dec2.decode(
        FrameEncoder("device_to_host", SPEC, other).encode(
            "telemetry", sample_fields("telemetry", other)
        )
    )
    assert held is not None and not held.complete
    dec2.decode(enc.encode("info", sample_fields("info")))
    assert dec2.complete(held) is None
    assert (dec2.counters.length, dec2.counters.accepted) == (1, 1)


def test_sequence_gaps_count_loss_and_restarts():
    enc = FrameEncoder("device_to_host", SPEC, DIMS)
    dec = FrameDecoder(dims=DIMS)
    for seq in [65533, 65534, 65535, 0, 3, 4, 10, 2]:
        assert dec.decode(enc.encode("pong", {"token": 1}, seq=seq)) is not None
    c = dec.counters
    assert (c.accepted, c.lost, c.seq_restart) == (8, 2 + 5, 1)
    dec.reset_sequence()
    dec.decode(enc.encode("pong", {"token": 1}, seq=40000))
    assert c.lost == 7 and c.seq_restart == 1


def _raw(version: int, type_id: int, seq: int, payload: bytes) -> bytes:
    body = SPEC.header.pack(version, type_id, seq, 0) + payload
    return body + struct.pack("<I", crc32(body))


@dataclass
class CorruptedStream:
    """A serial byte stream of clean and corrupted telemetry frames, and what it must yield."""

    wire: bytes
    clean: list[tuple[int, bytes]]  # (seq, payload) of every clean frame, in order
    expected: dict[str, int]  # exact minimum count per rejection kind
    n_corrupt: int
    bad_pieces: int  # non-empty pieces between delimiters that are not clean frames


def corrupted_stream(n_frames: int, rng: random.Random, first_seq: int = 0) -> CorruptedStream:
    """About half the frames damaged, each one way: wrong version, unknown type, wrong size,
    a bit flipped under the CRC, a bad COBS code, or random wire damage (bit flips, a dropped or
    inserted byte, truncation, garbage). The first and last frames are clean.
    """
    tel_layout = SPEC.by_name("telemetry").layout(DIMS)
    payloads = [tel_layout.pack(sample_fields("telemetry", k=k)) for k in range(64)]
    expected = {"version": 0, "unknown_type": 0, "crc": 0, "length": 0, "cobs": 0}
    clean: list[tuple[int, bytes]] = []
    wire = bytearray()
    n_corrupt = 0
    for i in range(n_frames):
        seq = (first_seq + i) & 0xFFFF
        payload = payloads[i & 63]
        raw = _raw(1, 0x01, seq, payload)
        if i == 0 or i == n_frames - 1 or rng.random() < 0.48:
            clean.append((seq, payload))
            wire += cobs_encode(raw)
            wire += b"\x00"
            continue
        n_corrupt += 1
        kind = rng.randrange(10)
        if kind == 0:  # a frame of another protocol version, CRC valid
            body, expected["version"] = (
                cobs_encode(_raw(2, 0x01, seq, payload)),
                expected["version"] + 1,
            )
        elif kind == 1:  # a type this direction does not know, CRC valid
            body, expected["unknown_type"] = (
                cobs_encode(_raw(1, 0x7E, seq, payload)),
                expected["unknown_type"] + 1,
            )
        elif kind == 2:  # CRC valid but a payload of the wrong size for telemetry
            body, expected["length"] = (
                cobs_encode(_raw(1, 0x01, seq, payload[:-2])),
                expected["length"] + 1,
            )
        elif kind == 3:  # one bit flipped before COBS: COBS fine, CRC must catch it
            bad = bytearray(raw)
            bad[rng.randrange(len(bad))] ^= 1 << rng.randrange(8)
            body, expected["crc"] = cobs_encode(bytes(bad)), expected["crc"] + 1
        elif kind == 4:  # a COBS code (0xFE) pointing past the end of the piece
            body = b"\xfe" + bytes(rng.randrange(1, 256) for _ in range(rng.randint(1, 100)))
            expected["cobs"] += 1
        else:  # random damage on the wire: flips, drop, insert, truncate, garbage
            body = bytearray(cobs_encode(raw))
            if kind == 5:
                for bit in rng.sample(range(8 * len(body)), rng.randint(1, 3)):  # distinct bits
                    body[bit >> 3] ^= 1 << (bit & 7)
            elif kind == 6:
                del body[rng.randrange(len(body))]
            elif kind == 7:
                # (a 0x00 added before or after the frame is a delimiter, not damage)
                value = rng.randrange(256)
                where = rng.randrange(1, len(body)) if value == 0 else rng.randrange(len(body) + 1)
                body.insert(where, value)
            elif kind == 8:
                body = body[: rng.randrange(len(body))]
            else:
                body = bytearray(rng.randbytes(rng.randint(1, 400)))
        wire += body
        wire += b"\x00"
    wire = bytes(wire)
    bad_pieces = sum(1 for p in wire.split(b"\x00") if p) - len(clean)
    return CorruptedStream(wire, clean, expected, n_corrupt, bad_pieces)


def test_100k_corrupted_frames_no_false_frame_counters_right():
    """>= 100,000 corrupted frames mixed with clean ones: every clean frame and nothing else."""
    rng = random.Random(20261213)
    n_frames = 210_000
    stream = corrupted_stream(n_frames, rng)
    wire, clean, expected, n_corrupt = stream.wire, stream.clean, stream.expected, stream.n_corrupt
    bad_pieces = stream.bad_pieces
    assert n_corrupt >= 100_000

    counters = LinkCounters()
    deframer = CobsDeframer(counters, SPEC.max_frame_bytes)
    dec = FrameDecoder(dims=DIMS, counters=counters)
    accepted = []
    pos = 0
    t0, cpu0 = time.perf_counter(), time.process_time()
    while pos < len(wire):
        step = rng.randint(1, 4096)
        for raw in deframer.feed(wire[pos : pos + step]):
            frame = dec.decode(raw)
            if frame is not None:
                accepted.append((frame.seq, frame.payload))
        pos += step
    elapsed, cpu = time.perf_counter() - t0, time.process_time() - cpu0

    assert accepted == clean  # zero false frames, zero clean frames lost
    assert counters.accepted == len(clean)
    assert counters.rejected == bad_pieces  # one rejection per damaged piece, none missed
    assert counters.version == expected["version"]
    assert counters.unknown_type == expected["unknown_type"]
    for kind in ("crc", "length", "cobs"):
        assert getattr(counters, kind) >= expected[kind] > 0
    assert counters.lost == n_corrupt and counters.seq_restart == 0
    assert counters.rx_bytes == len(wire)
    print(
        f"{n_frames} frames ({n_corrupt} corrupted, {len(wire)} bytes) decoded in "
        f"{elapsed:.2f} s ({cpu:.2f} s CPU): {counters.as_dict()}"
    )
    # CPU time, not wall time: the bound must hold on a loaded 2-core machine too
    assert cpu < 20.0, f"decoding {n_frames} frames took {cpu:.1f} s of CPU"


def test_garbage_without_zeros_is_bounded_and_counted_once():
    counters = LinkCounters()
    deframer = CobsDeframer(counters, SPEC.max_frame_bytes)
    for _ in range(100):
        assert deframer.feed(b"\x07" * 1000) == []
    assert counters.length == 1 and len(deframer._buf) <= max_encoded_size(SPEC.max_frame_bytes)
    raw = FrameEncoder("device_to_host", SPEC).encode("pong", {"token": 5})
    assert deframer.feed(b"\x00" + cobs_encode(raw) + b"\x00") == [raw]
    assert counters.length == 1
