"""Errors of the host side. User-fixable ones subclass :class:`~designer.exceptions.ExoUserError`.

The CLI turns any :class:`ExoUserError` into its message and exit status 2, so every class here
that a user can cause carries a message saying what is wrong, where, and how to fix it.
"""

from __future__ import annotations

from designer.exceptions import ExoUserError

__all__ = [
    "DaemonNotRunning",
    "LinkError",
    "LinkLost",
    "LogExists",
    "LogPathError",
    "LogWriteError",
    "ProtocolSpecError",
]


class ProtocolSpecError(ExoUserError, ValueError):
    """``protocol.toml`` is malformed: an unknown type, a duplicate id, a missing header field."""


class LinkError(ExoUserError, OSError):
    """The serial port or CAN interface cannot be opened (wrong name, busy, missing)."""


class LinkLost(Exception):
    """An open link failed (board unplugged); the daemon retries, so this is not a user error."""


class LogExists(ExoUserError, FileExistsError):
    """The log named by ``--log`` already exists; the daemon never overwrites a recording."""


class DaemonNotRunning(ExoUserError, ConnectionError):
    """No daemon answers on the control socket."""


class LogPathError(ExoUserError, OSError):
    """The log named by ``--log`` cannot be created where it was asked for."""


class LogWriteError(ExoUserError, OSError):
    """The recording cannot be written (a full disk, a removed drive): the daemon stops when
    it can no longer hold the unwritten part in memory, or at its end, saying how much of the
    recording is missing from the files."""
