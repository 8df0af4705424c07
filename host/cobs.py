"""Consistent Overhead Byte Stuffing: the serial framing, so that 0x00 only ever ends a frame.

A receiver that loses sync (a dropped or inserted byte) resynchronises at the next 0x00, which
is why the serial link uses COBS rather than length-prefixed frames.
"""

from __future__ import annotations

__all__ = ["cobs_decode", "cobs_encode", "max_encoded_size"]


def max_encoded_size(n: int) -> int:
    """Largest COBS encoding of ``n`` bytes, without the 0x00 delimiter."""
    return n + 1 + n // 254


def cobs_encode(data: bytes) -> bytes:
    """Encode ``data`` (may contain zeros) into bytes free of 0x00; the delimiter is not added.

    Parameters
    ----------
    data
        The frame, header to CRC.

    Returns
    -------
    bytes
        The encoding; ``len(data) + 1`` bytes for frames shorter than 254 bytes.
    """
    out = bytearray()
    for block in data.split(b"\x00"):
        while len(block) >= 254:
            out.append(0xFF)
            out += block[:254]
            block = block[254:]
        out.append(len(block) + 1)
        out += block
    return bytes(out)


def cobs_decode(data: bytes) -> bytes | None:
    """Decode one COBS block sequence (the bytes between two delimiters).

    Parameters
    ----------
    data
        Encoded bytes, without the 0x00 delimiter.

    Returns
    -------
    bytes or None
        The decoded frame, or ``None`` when the encoding is invalid (a zero byte, or a code that
        points past the end): the caller counts that as a ``cobs`` rejection.
    """
    out = bytearray()
    i = 0
    n = len(data)
    while i < n:
        code = data[i]
        end = i + code
        if code == 0 or end > n:
            return None
        out += data[i + 1 : end]
        i = end
        if code < 0xFF and i < n:
            out.append(0)
    return bytes(out)
