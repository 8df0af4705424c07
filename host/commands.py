"""``exo host run|send|info|status``: the host daemon and its clients.

Exit status: 0 success; 1 the firmware refused a command or did not answer in time, or the
link is down; 2 a user error (wrong port, busy port, missing CAN interface, no daemon running,
a bad argument), with a message and no traceback.
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import time
from pathlib import Path
from typing import Any

from designer.exceptions import ExoUserError
from host.codec import FrameDecoder, FrameEncoder, LinkCounters
from host.control import default_socket_path, request
from host.daemon import COMMANDS, Daemon, DaemonOptions
from host.errors import LinkLost
from host.spec import default_spec
from host.transport import make_transport
from host.view import make_view

__all__ = ["format_info", "register"]


def _add_link(parser: argparse.ArgumentParser, required: bool) -> None:
    group = parser.add_mutually_exclusive_group(required=required)
    group.add_argument("--port", help="serial port of the board, e.g. /dev/ttyACM0")
    group.add_argument(
        "--can",
        metavar="INTERFACE:CHANNEL",
        help="python-can interface and channel, e.g. socketcan:can0, virtual:test",
    )
    parser.add_argument(
        "--baud", type=int, default=1_000_000, help="serial baud rate (default 1000000)"
    )


def _add_socket(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "--socket",
        type=Path,
        default=None,
        help=f"control socket (default {default_socket_path()}, or $EXO_HOST_SOCKET)",
    )


def register(subparsers: argparse._SubParsersAction) -> None:  # type: ignore[type-arg]
    """Add ``exo host`` and its sub-commands to the ``exo`` parser."""
    host = subparsers.add_parser(
        "host", help="run the host daemon, send it commands, ask the board"
    )
    sub = host.add_subparsers(dest="host_command", metavar="HOST_COMMAND", required=True)

    run = sub.add_parser("run", help="connect to the board, log every frame, serve commands")
    _add_link(run, required=True)
    run.add_argument("--log", type=Path, help="record to LOG.csv and LOG.mcap (never overwritten)")
    _add_socket(run)
    run.add_argument(
        "--status-interval",
        type=float,
        default=2.0,
        help="seconds between status lines when stdout is not a terminal (default 2)",
    )
    run.add_argument(
        "--reply-timeout",
        type=float,
        default=1.0,
        help="seconds to wait for the firmware's answer to a command (default 1)",
    )
    run.set_defaults(func=_run)

    send = sub.add_parser("send", help="send a command to the board through the running daemon")
    send.add_argument(
        "send_command",
        metavar="command",
        choices=list(COMMANDS),
        help="start, stop, period N, auto, hold, ping, decimation N",
    )
    send.add_argument("value", nargs="?", type=int, help="N for `period` and `decimation`")
    _add_socket(send)
    send.add_argument("--json", action="store_true", help="print the daemon's reply as JSON")
    send.set_defaults(func=_send)

    info = sub.add_parser(
        "info",
        help="print the running design's hash and firmware version "
        "(through the daemon, or directly with --port/--can)",
    )
    _add_link(info, required=False)
    _add_socket(info)
    info.add_argument("--timeout", type=float, default=2.0, help="seconds to wait (direct mode)")
    info.add_argument("--json", action="store_true", help="print the info fields as JSON")
    info.set_defaults(func=_info)

    status = sub.add_parser("status", help="print the running daemon's link state and counters")
    _add_socket(status)
    status.add_argument("--json", action="store_true", help="print the whole snapshot as JSON")
    status.set_defaults(func=_status)


def _socket(args: argparse.Namespace) -> Path:
    return args.socket if args.socket is not None else default_socket_path()


def _run(args: argparse.Namespace) -> int:
    spec = default_spec()
    transport = make_transport(spec, LinkCounters(), port=args.port, baud=args.baud, can=args.can)
    tty = sys.stdout.isatty()
    if args.status_interval <= 0 or args.reply_timeout <= 0:
        raise ExoUserError("--status-interval and --reply-timeout must be positive seconds")
    options = DaemonOptions(
        reply_timeout=args.reply_timeout, view_interval=0.25 if tty else args.status_interval
    )
    daemon = Daemon(transport, _socket(args), args.log, make_view(sys.stdout), options, spec)
    daemon.open()  # user errors (port, socket, log) raise here, before any signal handling
    log = (
        f"{daemon.log.csv_path} and {daemon.log.mcap_path}" if daemon.log else "nothing (no --log)"
    )
    print(
        f"exo host: {transport.describe()}; commands on {daemon.socket_path}; recording {log}",
        flush=True,
    )
    stop = threading.Event()

    def _on_signal(signum: int, _frame: Any) -> None:
        stop.set()

    signals = (signal.SIGTERM, signal.SIGINT, signal.SIGHUP)
    previous = {s: signal.signal(s, _on_signal) for s in signals}
    try:
        daemon.run_opened(stop)
    finally:
        for s, handler in previous.items():
            signal.signal(s, handler)
    return 0


def _ask(args: argparse.Namespace, body: dict[str, Any], timeout: float = 10.0) -> dict[str, Any]:
    reply = request(_socket(args), body, timeout=timeout)
    if not reply.get("ok") and reply.get("user_error"):
        raise ExoUserError(str(reply.get("error")))
    return reply


def _send(args: argparse.Namespace) -> int:
    name = args.send_command
    arg = COMMANDS[name][1]
    if arg is not None and args.value is None:
        raise ExoUserError(f"`exo host send {name}` needs a number: exo host send {name} N")
    if arg is None and args.value is not None:
        raise ExoUserError(
            f"`exo host send {args.send_command}` takes no argument (got {args.value})"
        )
    body: dict[str, Any] = {"op": "send", "command": args.send_command}
    if args.value is not None:
        body["value"] = args.value
    reply = _ask(args, body)
    if args.json:
        print(json.dumps(reply, indent=2, sort_keys=True))
    if not reply.get("ok"):
        print(f"exo host send {args.send_command}: {reply.get('error')}", file=sys.stderr)
        return 1
    frame = reply["reply"]
    if not args.json:
        if frame["type"] == "pong":
            print(
                f"{args.send_command}: pong token {frame['fields']['token']:#010x} "
                f"({reply['rtt_ms']:.1f} ms)"
            )
        else:
            print(
                f"{name}: {reply['result']} (ack of seq {frame['fields']['command_seq']}, "
                f"{reply['rtt_ms']:.1f} ms)"
            )
    if reply.get("result", "ok") != "ok":
        print(
            f"exo host send {args.send_command}: the firmware answered {reply['result']}",
            file=sys.stderr,
        )
        return 1
    return 0


def format_info(fields: dict[str, Any]) -> str:
    """Human text of an ``info`` frame's fields (``design_hash`` as hex)."""
    fw = int(fields["fw_version"])
    return "\n".join(
        [
            f"design hash      {fields['design_hash']}",
            f"firmware         {fw >> 8}.{fw & 0xFF} ({fw:#06x})",
            f"table CRC        {int(fields['table_crc']):#010x}",
            f"dimensions       nx {fields['nx']}  nu {fields['nu']}  periods {fields['n_periods']}",
            f"control rate     {fields['control_rate_hz']} Hz",
            f"LSBs             position {fields['position_lsb']:g} m  velocity "
            f"{fields['velocity_lsb']:g} m/s  force {fields['force_lsb']:g} N",
            f"reset cause      {int(fields['reset_cause']):#04x}",
        ]
    )


def _info_direct(args: argparse.Namespace) -> dict[str, Any]:
    spec = default_spec()
    counters = LinkCounters()
    transport = make_transport(spec, counters, port=args.port, baud=args.baud, can=args.can)
    transport.open()
    decoder = FrameDecoder("device_to_host", spec, counters=counters)
    encoder = FrameEncoder("host_to_device", spec)
    try:
        transport.send(encoder.encode("get_info", {}))
        deadline = time.monotonic() + args.timeout
        while time.monotonic() < deadline:
            for raw in transport.receive(0.05):
                frame = decoder.decode(raw, time.time())
                if frame is not None and frame.name == "info":
                    return {"type": "info", "seq": frame.seq, "fields": frame.fields}
    except LinkLost as exc:
        raise ExoUserError(f"the link failed while asking for info: {exc}") from exc
    finally:
        transport.close()
    raise ExoUserError(
        f"no info frame from {transport.describe()} within {args.timeout:g} s "
        f"({counters.accepted} frames accepted, {counters.rejected} rejected): check the baud "
        "rate and that the board runs the exomuscle firmware"
    )


def _info(args: argparse.Namespace) -> int:
    from host.logger import to_jsonable

    if args.port is not None or args.can is not None:
        fields = to_jsonable(_info_direct(args)["fields"])
    else:
        reply = _ask(args, {"op": "info"})
        if not reply.get("ok"):
            print(f"exo host info: {reply.get('error')}", file=sys.stderr)
            return 1
        fields = reply["reply"]["fields"]
    print(json.dumps(fields, indent=2, sort_keys=True) if args.json else format_info(fields))
    return 0


def _status(args: argparse.Namespace) -> int:
    from host.view import rates, render_line

    reply = _ask(args, {"op": "status"})
    snap = reply["status"]
    print(
        json.dumps(snap, indent=2, sort_keys=True)
        if args.json
        else render_line(snap, rates(None, snap))
    )
    return 0
