"""Host-side throughput, in one run: decoder speed against a pseudo-terminal, and daemon CPU share.

Measures, on this machine:

1. the raw byte throughput of a pseudo-terminal (write on the master, read on the slave);
2. frames per second through the decoder alone (COBS, CRC, checks, struct unpack) on a
   pre-encoded telemetry stream (NX = 32, NU = 8, 102-byte frames);
3. frames per second through the pty and the decoder together;
4. the CPU share of ``exo host run`` (a subprocess, logging CSV and MCAP) receiving the default
   telemetry rate (500 Hz / decimation 5 = 100 frames/s) from the device emulator;

and prints the ratios: decoder bytes/s over pty bytes/s, decoder frames/s over the 1 Mbaud UART's
frame capacity, and the daemon's CPU seconds per wall second.

Run: ``.venv/bin/python bench/host_throughput.py [--seconds 5]``.
"""

from __future__ import annotations

import argparse
import os
import shutil
import subprocess
import sys
import tempfile
import threading
import time
import tty
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from host.codec import CobsDeframer, FrameDecoder, FrameEncoder, LinkCounters  # noqa: E402
from host.control import request  # noqa: E402
from host.emulator import DeviceEmulator, daemon_argv, telemetry_values  # noqa: E402
from host.spec import Dims, default_spec  # noqa: E402

SPEC = default_spec()
DIMS = Dims(32, 8)
UART_BYTES_PER_S = 1_000_000 / 10  # 8N1: 10 bits per byte


def telemetry_stream(n: int) -> bytes:
    """``n`` COBS-framed telemetry frames, as the firmware would send them."""
    enc = FrameEncoder("device_to_host", SPEC, DIMS)
    out = bytearray()
    for k in range(n):
        x, u = telemetry_values(k * 5, DIMS.nx, DIMS.nu, True)
        raw = enc.encode(
            "telemetry",
            {
                "tick": k * 5,
                "period": 0,
                "flags": 3,
                "active_mask": 0xFF,
                "fault": 0,
                "x_hat": x,
                "u": u,
            },
            timestamp_us=k * 10_000,
        )
        out += FrameEncoder.cobs(raw)
    return bytes(out)


def pty_throughput(seconds: float, chunk: int = 4096) -> float:
    """Bytes per second from a pty master to its slave (raw mode), reader on a thread."""
    master, slave = os.openpty()
    tty.setraw(slave)
    got = [0]

    def reader() -> None:
        while True:
            try:
                data = os.read(slave, 65536)
            except OSError:  # EIO once the master is closed: the end of the run
                return
            if not data:
                return
            got[0] += len(data)

    thread = threading.Thread(target=reader, daemon=True)
    thread.start()
    data = b"\x55" * chunk
    t0 = time.perf_counter()
    while time.perf_counter() - t0 < seconds:
        os.write(master, data)
    elapsed = time.perf_counter() - t0
    received = got[0]
    os.close(master)
    thread.join(timeout=2)
    os.close(slave)
    return received / elapsed


def decoder_rate(wire: bytes, n_frames: int, chunk: int = 4096) -> tuple[float, float]:
    """(frames/s, bytes/s) of deframing and decoding ``wire`` in ``chunk``-byte reads."""
    counters = LinkCounters()
    deframer = CobsDeframer(counters, SPEC.max_frame_bytes)
    decoder = FrameDecoder(dims=DIMS, counters=counters)
    t0 = time.perf_counter()
    for pos in range(0, len(wire), chunk):
        for raw in deframer.feed(wire[pos : pos + chunk]):
            decoder.decode(raw)
    elapsed = time.perf_counter() - t0
    assert counters.accepted == n_frames and counters.rejected == 0, counters
    return n_frames / elapsed, len(wire) / elapsed


def pty_decode_rate(wire: bytes, n_frames: int) -> float:
    """Frames/s written into a pty and decoded on the other side (the daemon's receive path)."""
    master, slave = os.openpty()
    tty.setraw(slave)
    counters = LinkCounters()
    deframer = CobsDeframer(counters, SPEC.max_frame_bytes)
    decoder = FrameDecoder(dims=DIMS, counters=counters)

    def writer() -> None:
        view = memoryview(wire)
        for pos in range(0, len(wire), 4096):
            os.write(master, view[pos : pos + 4096])

    thread = threading.Thread(target=writer, daemon=True)
    t0 = time.perf_counter()
    thread.start()
    while counters.accepted < n_frames and time.perf_counter() - t0 < 60:
        for raw in deframer.feed(os.read(slave, 65536)):
            decoder.decode(raw)
    elapsed = time.perf_counter() - t0
    thread.join(timeout=5)
    os.close(master)
    os.close(slave)
    return counters.accepted / elapsed


def _cpu_seconds(pid: int) -> float:
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def daemon_cpu_share(seconds: float) -> dict[str, float]:
    """CPU share of ``exo host run`` at 100 telemetry frames/s, logging to CSV and MCAP."""
    tmp = Path(tempfile.mkdtemp(prefix="exob-"))
    emu = DeviceEmulator(nx=32, nu=8, control_rate_hz=500, decimation=5)
    proc = None
    try:
        port = emu.start_pty(tmp / "tty")
        sock = tmp / "h.sock"
        proc = subprocess.Popen(
            daemon_argv(port, tmp / "run", sock, 5),
            cwd=ROOT,
            stdout=subprocess.DEVNULL,
            stderr=subprocess.PIPE,
        )
        deadline = time.monotonic() + 20
        while True:
            try:
                if request(sock, {"op": "status"}, timeout=1)["status"]["info"]:
                    break
            except (OSError, ValueError):
                pass
            if time.monotonic() > deadline or proc.poll() is not None:
                raise RuntimeError("daemon did not start")
            time.sleep(0.05)
        request(sock, {"op": "send", "command": "start"})
        time.sleep(0.5)
        before = request(sock, {"op": "status"})["status"]
        c0, t0 = _cpu_seconds(proc.pid), time.monotonic()
        time.sleep(seconds)
        c1, t1 = _cpu_seconds(proc.pid), time.monotonic()
        after = request(sock, {"op": "status"})["status"]
        frames = after["frames"]["telemetry"] - before["frames"]["telemetry"]
        return {
            "cpu_share": (c1 - c0) / (t1 - t0),
            "telemetry_per_s": frames / (t1 - t0),
            "lost": after["counters"]["lost"],
            "rejected": after["counters"]["rejected"],
            "cpu_ms_per_frame": (c1 - c0) / max(frames, 1) * 1e3,
        }
    finally:
        if proc is not None:
            proc.terminate()
            try:
                proc.wait(timeout=10)
            except subprocess.TimeoutExpired:
                proc.kill()
                proc.wait(timeout=10)
            if proc.stderr is not None:
                proc.stderr.close()
        emu.close()
        shutil.rmtree(tmp, ignore_errors=True)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=5.0, help="CPU-share window (default 5)")
    parser.add_argument("--frames", type=int, default=20_000, help="frames for the decoder runs")
    args = parser.parse_args()

    wire = telemetry_stream(args.frames)
    frame_bytes = len(wire) / args.frames
    pty_bps = pty_throughput(1.0)
    dec_fps, dec_bps = decoder_rate(wire, args.frames)
    pipe_fps = pty_decode_rate(wire, args.frames)
    uart_fps = UART_BYTES_PER_S / frame_bytes
    cpu = daemon_cpu_share(args.seconds)

    print(
        f"telemetry frame on the wire       {frame_bytes:.0f} bytes (NX=32, NU=8, COBS + delimiter)"
    )
    print(
        f"pty raw throughput                {pty_bps / 1e6:8.2f} MB/s "
        f"= {pty_bps / frame_bytes:10.0f} frames/s"
    )
    print(f"decoder alone                     {dec_bps / 1e6:8.2f} MB/s = {dec_fps:10.0f} frames/s")
    print(
        f"pty + decoder                     {pipe_fps * frame_bytes / 1e6:8.2f} MB/s "
        f"= {pipe_fps:10.0f} frames/s"
    )
    print(
        f"UART 1 Mbaud capacity             {UART_BYTES_PER_S / 1e6:8.2f} MB/s "
        f"= {uart_fps:10.0f} frames/s"
    )
    print(f"ratio decoder / pty raw           {dec_bps / pty_bps:8.3f}")
    print(f"ratio (pty + decoder) / pty raw   {pipe_fps * frame_bytes / pty_bps:8.3f}")
    print(f"ratio decoder / UART capacity     {dec_fps / uart_fps:8.1f}")
    print(f"ratio decoder / default rate      {dec_fps / 100:8.0f}  (100 telemetry frames/s)")
    print(
        f"daemon at the default rate        {cpu['telemetry_per_s']:.1f} frames/s received, "
        f"lost {cpu['lost']}, rejected {cpu['rejected']}"
    )
    print(
        f"daemon CPU share                  {cpu['cpu_share'] * 100:8.2f} % of one core "
        f"({cpu['cpu_share'] * 50:.2f} % of 2 cores), "
        f"{cpu['cpu_ms_per_frame']:.3f} ms CPU per frame (logging CSV + MCAP)"
    )


if __name__ == "__main__":
    main()
