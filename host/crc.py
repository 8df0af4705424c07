"""CRC-32/ISO-HDLC, the frame check of the protocol (the same CRC as ``zlib.crc32``).

Named here so that the firmware's table-driven implementation has one reference to be tested
against: ``crc32(b"123456789") == CHECK_VALUE``.
"""

from __future__ import annotations

import zlib

__all__ = ["CHECK_VALUE", "crc32"]

#: CRC of the ASCII bytes ``123456789``, the catalogue check value of CRC-32/ISO-HDLC
CHECK_VALUE = 0xCBF43926


def crc32(data: bytes) -> int:
    """CRC-32 (poly 0x04C11DB7 reflected, init and final xor 0xFFFFFFFF) of ``data``."""
    return zlib.crc32(data) & 0xFFFFFFFF
