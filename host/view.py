"""What the daemon shows while it runs: a live screen on a terminal, status lines otherwise.

Both views render a :meth:`host.daemon.Daemon.snapshot`; rates are computed here from two
consecutive snapshots, so the daemon only keeps cumulative counts.
"""

from __future__ import annotations

from typing import Any, TextIO

__all__ = ["LineView", "TtyView", "make_view", "rates", "render_line", "render_screen"]

_FLAGS = ("running", "auto", "safe", "heartbeat")


def rates(prev: dict[str, Any] | None, cur: dict[str, Any]) -> dict[str, float]:
    """Frames per second per type, and ``rx_bytes``, between two snapshots.

    Without a previous snapshot (the first update, or ``exo host status``), the daemon's own
    rates over its last stats interval.
    """
    if prev is None:
        return dict(cur.get("rates", {}))
    dt = cur["time"] - prev["time"]
    if dt <= 0:
        return dict(cur.get("rates", {}))
    out = {k: (v - prev["frames"].get(k, 0)) / dt for k, v in cur["frames"].items()}
    out["rx_bytes"] = (cur["counters"]["rx_bytes"] - prev["counters"]["rx_bytes"]) / dt
    return out


def _flags(bits: int) -> str:
    names = [n for i, n in enumerate(_FLAGS) if bits & (1 << i)]
    return ",".join(names) or "-"


def _faults(snapshot: dict[str, Any], bits: int) -> str:
    names = [n for n, v in snapshot.get("fault_names", {}).items() if bits & v]
    return ",".join(names) if names else ("none" if bits == 0 else f"{bits:#06x}")


def _link(snapshot: dict[str, Any]) -> str:
    if snapshot["link_up"]:
        return "UP"
    retry = snapshot.get("retry_in_s")
    down = snapshot["time"] - (snapshot.get("down_since") or snapshot["time"])
    return (
        f"DOWN for {down:.1f} s ({snapshot.get('down_reason', '')}); "
        f"retry #{snapshot.get('retry_attempts', 0) + 1} in {retry or 0:.1f} s"
    )


def render_line(snapshot: dict[str, Any], rate: dict[str, float]) -> str:
    """One status line (for logs and pipes)."""
    c = snapshot["counters"]
    tel = snapshot.get("telemetry")
    parts = [
        f"t={snapshot['uptime_s']:.1f}s",
        f"link={_link(snapshot)}",
        f"telemetry={rate.get('telemetry', 0.0):.1f}/s",
    ]
    if tel:
        f = tel["fields"]
        parts += [
            f"tick={f['tick']}",
            f"period={f['period']}",
            f"flags={_flags(f['flags'])}",
            f"fault={_faults(snapshot, f['fault'])}",
        ]
    parts += [
        f"accepted={c['accepted']}",
        f"lost={c['lost']}",
        f"crc={c['crc']}",
        f"cobs={c['cobs']}",
        f"length={c['length']}",
        f"version={c['version']}",
        f"unknown_type={c['unknown_type']}",
        f"segment={c['segment']}",
        f"reconnects={snapshot['reconnects']}",
        f"logged={snapshot['log_records']}",
    ]
    if snapshot.get("held_telemetry"):
        parts.append(f"held={snapshot['held_telemetry']}(no info yet)")
    return "exo host: " + " ".join(parts)


def _row(label: str, values: list[float], fmt: str) -> list[str]:
    lines = []
    for i in range(0, len(values), 8):
        chunk = " ".join(format(v, fmt) for v in values[i : i + 8])
        lines.append(f"  {label}[{i:2d}..{min(i + 8, len(values)) - 1:2d}] {chunk}")
    return lines


def render_screen(snapshot: dict[str, Any], rate: dict[str, float]) -> str:
    """The live screen: link, design, period, flags, states, inputs, rates, counters."""
    c = snapshot["counters"]
    info = snapshot.get("info")
    tel = snapshot.get("telemetry")
    lines = [
        f"exo host  {snapshot['transport']}  uptime {snapshot['uptime_s']:.1f} s",
        f"link      {_link(snapshot)}  reconnects {snapshot['reconnects']}",
    ]
    if info:
        fw = int(info["fw_version"])
        lines.append(
            f"design    {info['design_hash'][:16]}…  fw {fw >> 8}.{fw & 0xFF}  "
            f"nx {info['nx']}  nu {info['nu']}  periods {info['n_periods']}  "
            f"rate {info['control_rate_hz']} Hz"
        )
    else:
        lines.append("design    (no info frame yet; telemetry held until it arrives)")
    if tel:
        f = tel["fields"]
        dt = snapshot.get("telemetry_dt_us")
        lines.append(
            f"state     tick {f['tick']}  period {f['period']}  flags {_flags(f['flags'])}  "
            f"active {f['active_mask']:#06x}  fault {_faults(snapshot, f['fault'])}"
        )
        lines.append(
            f"timing    telemetry every {dt / 1000 if dt else 0:.2f} ms (firmware clock)  "
            f"{rate.get('telemetry', 0.0):.1f} frames/s  "
            f"{rate.get('rx_bytes', 0.0) / 1000:.1f} kB/s"
        )
        if info and "x_hat" in f:
            nx = len(f["x_hat"])
            half = nx // 2
            pos = [v * float(info["position_lsb"] or 0) * 1e3 for v in f["x_hat"][:half]]
            vel = [v * float(info["velocity_lsb"] or 0) * 1e3 for v in f["x_hat"][half:]]
            u = [v * float(info["force_lsb"] or 0) for v in f["u"]]
            lines.append("x_hat     positions (mm)")
            lines += _row("p", pos, "8.3f")
            lines.append("          velocities (mm/s)")
            lines += _row("v", vel, "8.3f")
            lines.append("u         forces (N)")
            lines += _row("u", u, "8.4f")
    else:
        lines.append("state     (no telemetry yet)")
    lines.append(
        f"frames    accepted {c['accepted']}  lost {c['lost']}  restarts {c['seq_restart']}"
    )
    lines.append(
        f"rejected  crc {c['crc']}  cobs {c['cobs']}  length {c['length']}  "
        f"version {c['version']}  unknown_type {c['unknown_type']}  segment {c['segment']}"
    )
    if snapshot.get("last_fault"):
        lines.append(f"fault     last event {snapshot['last_fault']}")
    log = snapshot.get("log")
    lines.append(
        f"log       {log[0] if log else '(not recording)'}  records {snapshot['log_records']}"
    )
    return "\n".join(lines) + "\n"


class TtyView:
    """Redraws the live screen in place (ANSI home + clear)."""

    def __init__(self, stream: TextIO) -> None:
        self.stream = stream
        self._prev: dict[str, Any] | None = None

    def update(self, snapshot: dict[str, Any]) -> None:
        text = render_screen(snapshot, rates(self._prev, snapshot))
        self._prev = snapshot
        self.stream.write("\x1b[H\x1b[J" + text)
        self.stream.flush()


class LineView:
    """Prints one status line per update."""

    def __init__(self, stream: TextIO) -> None:
        self.stream = stream
        self._prev: dict[str, Any] | None = None

    def update(self, snapshot: dict[str, Any]) -> None:
        self.stream.write(render_line(snapshot, rates(self._prev, snapshot)) + "\n")
        self._prev = snapshot
        self.stream.flush()


def make_view(stream: TextIO) -> TtyView | LineView:
    """The live screen if ``stream`` is a terminal, status lines otherwise."""
    return TtyView(stream) if stream.isatty() else LineView(stream)
