"""The CAN transport: ID map, segmentation, loss detection, over python-can's virtual bus."""

from __future__ import annotations

import random
import time
import uuid

import can
import pytest

from designer.cli import main
from host.can_link import CanTransport
from host.can_segments import CanReassembler, CanSegmenter, segment_count
from host.codec import FrameDecoder, FrameEncoder, LinkCounters
from host.control import request
from host.daemon import Daemon, DaemonOptions
from host.emulator import DeviceEmulator
from host.errors import LinkError
from host.logread import read_csv_log
from host.spec import Dims, default_spec

SPEC = default_spec()
DIMS = Dims(32, 8)


def _telemetry(enc: FrameEncoder, k: int) -> bytes:
    return enc.encode(
        "telemetry",
        {
            "tick": k,
            "period": 1,
            "flags": 1,
            "active_mask": 3,
            "fault": 0,
            "x_hat": [k % 7 - 3] * 32,
            "u": [k % 5] * 8,
        },
    )


def test_id_map_and_segment_layout():
    seg = CanSegmenter(SPEC, "device_to_host")
    raw = _telemetry(FrameEncoder("device_to_host", SPEC, DIMS), 1)
    parts = seg.split(raw)
    assert len(raw) == 8 + 90 + 4
    assert len(parts) == segment_count(len(raw)) == 1 + 14
    assert {cid for cid, _ in parts} == {SPEC.can.device_to_host_base + 0x01}
    assert parts[0][1][:2] == bytes((0, len(raw)))
    assert [d[0] & 0x3F for _, d in parts] == list(range(15))
    assert all(len(d) <= 8 for _, d in parts)
    assert b"".join(d[2:] if i == 0 else d[1:] for i, (_, d) in enumerate(parts)) == raw
    # the next message on that id carries counter 1
    assert seg.split(raw)[0][1][0] >> 6 == 1
    stop = CanSegmenter(SPEC, "host_to_device").split(
        FrameEncoder("host_to_device", SPEC).encode("stop", {})
    )
    assert stop[0][0] == SPEC.can.host_to_device_base + 0x11 < parts[0][0]  # stop wins arbitration
    assert segment_count(SPEC.max_frame_bytes) <= 1 << SPEC.can.index_bits


def test_lost_segments_never_yield_a_false_frame():
    rng = random.Random(7)
    enc = FrameEncoder("device_to_host", SPEC, DIMS)
    seg = CanSegmenter(SPEC, "device_to_host")
    counters = LinkCounters()
    rea = CanReassembler(SPEC, "device_to_host", counters)
    dec = FrameDecoder(dims=DIMS, counters=counters)
    sent, got, damaged = [], [], 0
    for k in range(3000):
        raw = _telemetry(enc, k)
        parts = seg.split(raw)
        if 0 < k < 2999 and rng.random() < 0.3:  # first and last clean: exact counts
            damaged += 1
            del parts[rng.randrange(len(parts))]  # one segment lost
        else:
            sent.append(raw)
        for cid, data in parts:
            out = rea.feed(cid, data)
            if out is not None:
                frame = dec.decode(out)
                assert frame is not None
                got.append(out)
    assert got == sent
    assert counters.crc == 0  # broken messages are caught by the segment check, not the CRC
    assert counters.segment == damaged  # one per broken message, whichever segment was lost
    assert counters.lost == damaged and counters.accepted == len(sent)


def test_virtual_bus_daemon_commands_and_telemetry(tmp_path):
    channel = f"exo-{uuid.uuid4().hex[:8]}"
    sock = tmp_path / "h.sock"
    with DeviceEmulator() as emu:
        emu.start_can("virtual", channel)
        counters = LinkCounters()
        daemon = Daemon(CanTransport("virtual", channel, SPEC, counters), sock, tmp_path / "can")
        daemon.start()
        try:
            assert main(["host", "send", "start", "--socket", str(sock)]) == 0
            assert main(["host", "send", "period", "2", "--socket", str(sock)]) == 0
            reply = request(sock, {"op": "send", "command": "ping"})
            assert reply["ok"] and reply["reply"]["type"] == "pong"
            deadline = time.monotonic() + 5
            while time.monotonic() < deadline and daemon.type_counts.get("telemetry", 0) < 30:
                time.sleep(0.05)
            tel = daemon.telemetry
            assert tel is not None and tel.fields["period"] == 2 and tel.fields["flags"] & 1
            assert emu.running and emu.period == 2
        finally:
            daemon.stop()
    c = counters.as_dict()
    assert c["accepted"] >= 30 and c["rejected"] == 0 and c["lost"] == 0, c


def test_bus_level_segment_loss_is_counted(tmp_path):
    """A foreign node's junk and a lost segment on the real (virtual) bus: counted, not accepted."""
    channel = f"exo-{uuid.uuid4().hex[:8]}"
    host = CanTransport("virtual", channel, SPEC, LinkCounters())
    host.open()
    bus = can.Bus(interface="virtual", channel=channel)
    try:
        enc = FrameEncoder("device_to_host", SPEC)
        seg = CanSegmenter(SPEC, "device_to_host")
        good = enc.encode("pong", {"token": 99})
        broken = seg.split(enc.encode("ack", {"command_type": 16, "command_seq": 1, "result": 0}))
        for cid, data in broken[:1] + broken[2:]:  # segment 1 lost
            bus.send(can.Message(arbitration_id=cid, data=data, is_extended_id=False))
        bus.send(can.Message(arbitration_id=0x7FF, data=b"\x01\x02", is_extended_id=False))
        for cid, data in seg.split(good):
            bus.send(can.Message(arbitration_id=cid, data=data, is_extended_id=False))
        got: list[bytes] = []
        deadline = time.monotonic() + 2
        while time.monotonic() < deadline and not got:
            got += host.receive(0.05)
        assert got == [good]
        assert host.counters.segment == 1
    finally:
        bus.shutdown()
        host.close()


def test_missing_can_interface_is_a_clear_error(capsys, tmp_path):
    with pytest.raises(LinkError, match="no usable interface 'nosuchbus'"):
        CanTransport("nosuchbus", "x", SPEC, LinkCounters()).open()
    code = main(
        ["host", "run", "--can", "socketcan:exo-missing0", "--socket", str(tmp_path / "s.sock")]
    )
    err = capsys.readouterr().err
    assert code == 2 and "cannot open CAN channel 'exo-missing0'" in err and "Traceback" not in err
    assert main(["host", "run", "--can", "socketcan", "--socket", str(tmp_path / "s.sock")]) == 2
    assert "INTERFACE:CHANNEL" in capsys.readouterr().err


def test_can_bus_failure_is_survived_and_recorded(tmp_path):
    """A bus error (interface down) closes the link; the daemon reopens it and logs the gap."""
    channel = f"exo-{uuid.uuid4().hex[:8]}"
    with DeviceEmulator() as emu:
        emu.start_can("virtual", channel)
        transport = CanTransport("virtual", channel, SPEC, LinkCounters())
        daemon = Daemon(
            transport,
            None,
            tmp_path / "canlog",
            options=DaemonOptions(retry_min=0.05, retry_max=0.1),
        )
        daemon.start()
        try:
            deadline = time.monotonic() + 5
            while time.monotonic() < deadline and daemon.type_counts.get("telemetry", 0) < 10:
                time.sleep(0.02)
            bus = transport._bus
            assert bus is not None

            def broken(timeout=None):
                raise can.CanOperationError("network is down")

            bus.recv = broken  # the next receive fails as a socketcan bus that went down does
            deadline = time.monotonic() + 5
            while time.monotonic() < deadline and daemon.reconnects < 1:
                time.sleep(0.02)
            before = daemon.type_counts["telemetry"]
            deadline = time.monotonic() + 5
            while time.monotonic() < deadline and daemon.type_counts["telemetry"] < before + 10:
                time.sleep(0.02)
            assert daemon.up and daemon.type_counts["telemetry"] >= before + 10
        finally:
            daemon.stop()
    names = [
        r["type"] for r in read_csv_log(tmp_path / "canlog.csv").rows if r["record"] == "event"
    ]
    assert "link_down" in names and names.count("link_up") == 2
