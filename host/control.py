"""The daemon's control socket: a Unix stream socket, one JSON request and reply per line.

A Unix socket rather than TCP: it is reachable from this machine only, its permissions are those
of its directory (created 0700, so only the user who runs the daemon can command the board), and
it needs no port number. Default path: ``$XDG_RUNTIME_DIR/exomuscle/host.sock``, or
``/tmp/exomuscle-<uid>/host.sock`` without XDG_RUNTIME_DIR; ``--socket`` or ``EXO_HOST_SOCKET``
override it.

Requests: ``{"op": "send", "command": "start"|"stop"|"period"|"auto"|"hold"|"ping"|"decimation",
"value": n}``, ``{"op": "info"}``, ``{"op": "status"}``. Replies: ``{"ok": true, ...}`` or
``{"ok": false, "error": "...", "user_error": bool}``.
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import socketserver
import stat
import threading
from collections.abc import Callable
from pathlib import Path
from typing import Any

from host.errors import DaemonNotRunning, LinkError

__all__ = ["ControlServer", "default_socket_path", "request"]

_MAX_LINE = 1 << 16
_UNIX_PATH_MAX = 107


def default_socket_path() -> Path:
    """``$EXO_HOST_SOCKET``, else the per-user run directory's ``host.sock``."""
    env = os.environ.get("EXO_HOST_SOCKET")
    if env:
        return Path(env)
    runtime = os.environ.get("XDG_RUNTIME_DIR")
    base = Path(runtime) / "exomuscle" if runtime else Path(f"/tmp/exomuscle-{os.getuid()}")
    return base / "host.sock"


def _check_path(path: Path) -> None:
    if len(os.fsencode(path)) > _UNIX_PATH_MAX:
        raise LinkError(
            f"control socket path {path} is longer than {_UNIX_PATH_MAX} bytes, the Unix socket "
            "limit; pass a shorter --socket"
        )


def request(path: Path | str, payload: dict[str, Any], timeout: float = 5.0) -> dict[str, Any]:
    """Send one request to the daemon and return its reply.

    Raises
    ------
    DaemonNotRunning
        If nothing listens on ``path``.
    """
    path = Path(path)
    _check_path(path)
    with socket.socket(socket.AF_UNIX, socket.SOCK_STREAM) as sock:
        sock.settimeout(timeout)
        try:
            sock.connect(str(path))
        except (FileNotFoundError, ConnectionRefusedError) as exc:
            raise DaemonNotRunning(
                f"no exo host daemon answers on {path}: start one with "
                "`exo host run --port PORT` (or pass its --socket)"
            ) from exc
        sock.sendall(json.dumps(payload).encode() + b"\n")
        buf = b""
        try:
            while not buf.endswith(b"\n"):
                chunk = sock.recv(65536)
                if not chunk:
                    break
                buf += chunk
        except TimeoutError as exc:
            raise DaemonNotRunning(
                f"the daemon on {path} did not reply within {timeout} s"
            ) from exc
    if not buf:
        raise DaemonNotRunning(f"the daemon on {path} closed the connection without a reply")
    return json.loads(buf)


class ControlServer:
    """Serves requests on a Unix socket, each answered by ``handler(request) -> reply``.

    ``handler`` runs in the connection's thread and may block (the daemon answers through its
    main loop); connections are served concurrently.

    Parameters
    ----------
    path
        Socket path; its directory is created 0700. An existing socket that nobody answers on
        (left by a killed daemon) is removed; one that answers is a running daemon: error.
    handler
        Callable from a request dict to a reply dict.
    """

    def __init__(
        self, path: Path | str, handler: Callable[[dict[str, Any]], dict[str, Any]]
    ) -> None:
        self.path = Path(path)
        _check_path(self.path)
        self.path.parent.mkdir(mode=0o700, parents=True, exist_ok=True)
        owner = self.path.parent.stat().st_uid
        if owner != os.getuid():
            raise LinkError(
                f"the control socket directory {self.path.parent} belongs to uid {owner}, not "
                "to you: another user could command your board; pass a --socket in a directory "
                "of yours"
            )
        if self.path.exists() or self.path.is_symlink():
            if not stat.S_ISSOCK(self.path.lstat().st_mode):
                raise LinkError(
                    f"control socket path {self.path} exists and is not a socket; remove it or "
                    "pass another --socket"
                )
            try:
                request(self.path, {"op": "status"}, timeout=1.0)
            except (DaemonNotRunning, OSError, ValueError):
                self.path.unlink()
            else:
                raise LinkError(
                    f"another exo host daemon already runs on {self.path}; stop it, or start this "
                    "one with another --socket"
                )
        outer_handler = handler

        class _Handler(socketserver.StreamRequestHandler):
            timeout = 10.0

            def handle(self) -> None:
                try:
                    line = self.rfile.readline(_MAX_LINE)
                    req = json.loads(line)
                    if not isinstance(req, dict):
                        raise ValueError("request is not a JSON object")
                except (ValueError, OSError) as exc:
                    reply: dict[str, Any] = {
                        "ok": False,
                        "error": f"bad request: {exc}",
                        "user_error": True,
                    }
                else:
                    reply = outer_handler(req)
                with contextlib.suppress(OSError):
                    self.wfile.write(json.dumps(reply).encode() + b"\n")

        class _Server(socketserver.ThreadingMixIn, socketserver.UnixStreamServer):
            daemon_threads = True

        self._server = _Server(str(self.path), _Handler)
        os.chmod(self.path, 0o600)
        self._thread = threading.Thread(
            target=self._server.serve_forever,
            kwargs={"poll_interval": 0.1},
            name="exo-control",
            daemon=True,
        )

    def start(self) -> None:
        self._thread.start()

    def close(self) -> None:
        """Stop serving and remove the socket file."""
        if self._thread.is_alive():  # shutdown() would wait forever on a loop never started
            self._server.shutdown()
            self._thread.join(timeout=2.0)
        self._server.server_close()
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()
