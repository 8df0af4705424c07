"""The harness's minimal protocol codec against the host's: two readings of one spec agree."""

from __future__ import annotations

import numpy as np

import host.codec as host_codec
from hil.wire import FrameDecoder, cobs_decode, cobs_encode, load_spec


def test_cobs_round_trip_including_long_zero_free_runs() -> None:
    rng = np.random.default_rng(2)
    for n in (0, 1, 253, 254, 255, 300, 600):
        for zeros in (0.0, 0.1):
            data = bytes(
                0 if rng.random() < zeros else int(v) for v in rng.integers(1, 256, n)
            )
            enc = cobs_encode(data)
            assert 0 not in enc
            assert cobs_decode(enc) == data
    assert cobs_decode(b"\x05ab") is None  # code runs past the end


def test_host_frames_equal_the_harness_frames_byte_for_byte() -> None:
    spec = load_spec()
    enc = host_codec.FrameEncoder("host_to_device")
    for seq, (name, fields) in enumerate(
        [("start", {}), ("heartbeat", {}), ("select_period", {"period": 3}),
         ("ping", {"token": 0xDEADBEEF}), ("set_decimation", {"decimation": 7})]
    ):
        ours = spec.encode(name, seq, 0, **fields)
        theirs = enc.cobs(enc.encode(name, fields, timestamp_us=0, seq=seq))
        assert ours == theirs, name


def test_harness_decodes_host_encoded_device_frames() -> None:
    from host.spec import Dims

    spec = load_spec()
    nx, nu = 32, 8
    enc = host_codec.FrameEncoder("device_to_host", dims=Dims(nx, nu))
    tel = {
        "tick": 123456, "period": 2, "flags": 0b101, "active_mask": 0x00B4, "fault": 0x0004,
        "x_hat": list(range(-16, 16)), "u": [-32768, 32767, 0, 1, -1, 5, 6, 7],
    }
    raw = enc.cobs(enc.encode("telemetry", tel, timestamp_us=999)) + b"\x00\x00garbage\x00"
    info = {
        "design_hash": bytes(range(32)), "fw_version": 0x0102, "table_crc": 0x12345678,
        "nx": nx, "nu": nu, "n_periods": 3, "control_rate_hz": 500, "position_lsb": 0.5,
        "velocity_lsb": 0.25, "force_lsb": 0.125, "reset_cause": 8,
    }
    raw += enc.cobs(enc.encode("info", info))
    dec = FrameDecoder(spec, nx, nu)
    frames = dec.feed(raw[:40]) + dec.feed(raw[40:])
    assert [f.name for f in frames] == ["telemetry", "info"]
    got = frames[0].fields
    assert frames[0].timestamp_us == 999
    assert {k: list(v) if isinstance(v, tuple) else v for k, v in got.items()} == tel
    assert bytes(frames[1].fields["design_hash"]) == info["design_hash"]
    assert frames[1].fields["force_lsb"] == 0.125
    assert dec.errors["cobs"] + dec.errors["crc"] == 1  # the garbage, counted once
