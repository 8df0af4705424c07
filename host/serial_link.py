"""The serial transport: pyserial to open and configure the port, COBS framing on top.

The port is opened exclusively twice over: pyserial's ``exclusive=True`` (an advisory
``flock``, which other pyserial users and ModemManager respect) and the ``TIOCEXCL`` ioctl
(further ``open()`` calls by other non-root processes fail with EBUSY), so two daemons, or a
daemon and a terminal program, cannot interleave reads on one board.
"""

from __future__ import annotations

import contextlib
import errno
import fcntl
import os
import select
import termios

import serial

from host.codec import CobsDeframer, FrameEncoder, LinkCounters
from host.errors import LinkError, LinkLost
from host.spec import ProtocolSpec

__all__ = ["SerialTransport", "open_serial"]


def _explain(port: str, exc: BaseException) -> str:
    code = getattr(exc, "errno", None)
    text = str(exc)
    if code == errno.ENOENT or "No such file" in text:
        return (
            f"serial port {port} does not exist: check the name (ls /dev/ttyACM* /dev/ttyUSB* "
            "/dev/serial/by-id/) and that the board is plugged in"
        )
    if code in (errno.EBUSY, errno.EAGAIN) or "exclusively lock" in text or "busy" in text:
        return (
            f"serial port {port} is busy: another process holds it (find it with `fuser {port}`); "
            "if that is a running `exo host run`, talk to it with `exo host send` instead"
        )
    if code == errno.EACCES or "Permission denied" in text:
        return (
            f"no permission to open {port}: add your user to the group owning it "
            "(usually `dialout`) and log in again"
        )
    if code == errno.ENOTTY or "Inappropriate ioctl" in text:
        return f"{port} is not a serial port (not a terminal device); pass the board's tty"
    return f"cannot open serial port {port}: {text}"


def open_serial(port: str, baud: int) -> serial.Serial:
    """Open ``port`` raw, non-blocking, exclusively; raise :class:`LinkError` with the reason."""
    if baud <= 0:
        raise LinkError(f"--baud {baud}: the baud rate must be positive (default 1000000)")
    try:
        ser = serial.Serial(port, baud, timeout=0, write_timeout=1.0, exclusive=True)
    except (serial.SerialException, OSError, ValueError) as exc:
        raise LinkError(_explain(port, exc)) from exc
    try:
        fcntl.ioctl(ser.fileno(), termios.TIOCEXCL)
        _keep_dtr_on_close(ser.fileno())
    except (OSError, termios.error) as exc:
        ser.close()
        raise LinkError(_explain(port, exc)) from exc
    return ser


def _keep_dtr_on_close(fd: int) -> None:
    """Clear HUPCL, so that closing the port leaves DTR asserted.

    The Mega's auto-reset couples DTR's assertion into RESET: the kernel asserts DTR at every
    open, and with HUPCL (Linux's default) drops it at every close, so each open after a
    close (a daemon restart, `exo host info` on the board's port) reset the running
    controller into its bootloader.  With HUPCL cleared DTR stays asserted between opens and
    only the first open after the board is plugged in resets it.  avrdude sets its own line
    states to reset the board for flashing, so `exo flash` is unaffected.
    """
    attrs = termios.tcgetattr(fd)
    attrs[2] &= ~termios.HUPCL
    termios.tcsetattr(fd, termios.TCSANOW, attrs)


class SerialTransport:
    """A board on a serial port (``/dev/ttyACM0``, a USB adapter, or a pseudo-terminal).

    Parameters
    ----------
    port
        Device path; a symlink such as ``/dev/serial/by-id/...`` is followed at every (re)open,
        so a board that comes back under another ttyACM number is found again.
    baud
        Line rate (1 Mbaud by default, exact at 16 MHz with U2X).
    spec, counters
        Protocol and the shared counters (COBS rejections are counted here).
    """

    def __init__(self, port: str, baud: int, spec: ProtocolSpec, counters: LinkCounters) -> None:
        self.port = port
        self.baud = baud
        self.counters = counters
        self._deframer = CobsDeframer(counters, spec.max_frame_bytes)
        self._ser: serial.Serial | None = None

    def describe(self) -> str:
        return f"serial {self.port} @ {self.baud}"

    def open(self) -> None:
        self._ser = open_serial(self.port, self.baud)
        self._deframer.reset()

    def close(self) -> None:
        if self._ser is not None:
            with contextlib.suppress(OSError, serial.SerialException):
                self._ser.close()
            self._ser = None

    def reset(self) -> None:
        self._deframer.reset()

    def receive(self, timeout: float) -> list[bytes]:
        if self._ser is None:
            raise LinkLost("port closed")
        fd = self._ser.fileno()
        try:
            ready, _, _ = select.select([fd], [], [], timeout)
            if not ready:
                return []
            data = os.read(fd, 65536)
        except OSError as exc:
            raise LinkLost(f"{self.port}: {exc.strerror or exc}") from exc
        if not data:
            raise LinkLost(f"{self.port}: device disconnected (readable but no data)")
        return self._deframer.feed(data)

    def send(self, raw: bytes) -> None:
        if self._ser is None:
            raise LinkLost("port closed")
        try:
            self._ser.write(FrameEncoder.cobs(raw))
        except (OSError, serial.SerialException) as exc:
            raise LinkLost(f"{self.port}: write failed: {exc}") from exc
