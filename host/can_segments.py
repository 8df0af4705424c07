"""Cutting protocol frames into 8-byte CAN data frames and putting them back together.

The ID map and segment layout are the ``[can]`` section of ``protocol.toml`` (documented in
``docs/protocol.md``). Each CAN frame carries a 2-bit message counter and a 6-bit segment index;
segment 0 also carries the total length. A reassembly is kept per CAN id, and a message with a
missing, repeated or foreign segment is discarded and counted as one ``segment`` rejection, so a
lost segment can never splice two messages into one; the frame CRC-32 is checked afterwards as
on the serial link.
"""

from __future__ import annotations

from dataclasses import dataclass

from host.codec import LinkCounters
from host.spec import ProtocolSpec

__all__ = ["CanReassembler", "CanSegmenter", "segment_count"]


def segment_count(length: int, first: int = 6, nxt: int = 7) -> int:
    """Number of CAN frames for a protocol frame of ``length`` bytes."""
    return 1 + max(0, -(-(length - first) // nxt))


class CanSegmenter:
    """Splits raw frames of one direction into ``(can_id, data)`` pairs.

    Parameters
    ----------
    spec
        The protocol (ID bases, segment sizes).
    direction
        Direction of the frames this side sends.
    """

    def __init__(self, spec: ProtocolSpec, direction: str) -> None:
        self.spec = spec
        self.base = spec.can.base(direction)
        self._counters: dict[int, int] = {}
        self._shift = spec.can.index_bits
        self._cmask = (1 << spec.can.counter_bits) - 1

    def split(self, raw: bytes) -> list[tuple[int, bytes]]:
        """The CAN frames for one raw frame (header, payload, CRC); the type byte picks the id."""
        can = self.spec.can
        can_id = self.base + raw[1]
        counter = self._counters.get(can_id, 0)
        self._counters[can_id] = (counter + 1) & self._cmask
        top = counter << self._shift
        first = can.first_segment_data
        out = [(can_id, bytes((top, len(raw))) + raw[:first])]
        index = 1
        for start in range(first, len(raw), can.next_segment_data):
            out.append((can_id, bytes((top | index,)) + raw[start : start + can.next_segment_data]))
            index += 1
        return out


@dataclass(slots=True)
class _Partial:
    counter: int
    expected_len: int
    next_index: int
    data: bytearray


class CanReassembler:
    """Rebuilds raw frames from CAN frames of one direction, counting broken messages.

    Parameters
    ----------
    spec
        The protocol.
    direction
        Direction of the frames this side receives; CAN ids outside its range are ignored
        (they belong to the other direction or to other nodes on the bus).
    counters
        Where ``segment`` rejections are counted.
    """

    def __init__(self, spec: ProtocolSpec, direction: str, counters: LinkCounters) -> None:
        self.spec = spec
        self.counters = counters
        self.base = spec.can.base(direction)
        self._partial: dict[int, _Partial] = {}
        self._orphan: dict[int, int] = {}
        self._shift = spec.can.index_bits
        self._imask = (1 << spec.can.index_bits) - 1

    def owns(self, can_id: int) -> bool:
        """Whether ``can_id`` is in this direction's range (base .. base + 255)."""
        return self.base <= can_id < self.base + 256

    def reset(self) -> None:
        """Drop every partial message (after a reconnect)."""
        self._partial.clear()
        self._orphan.clear()

    def feed(self, can_id: int, data: bytes) -> bytes | None:
        """Take one CAN frame; return a complete raw frame when this segment finishes one."""
        if not data:
            self.counters.segment += 1
            return None
        self.counters.rx_bytes += len(data)
        ctrl = data[0]
        counter, index = ctrl >> self._shift, ctrl & self._imask
        can = self.spec.can
        part = self._partial.get(can_id)
        if index == 0:
            if part is not None:  # the previous message never finished
                self.counters.segment += 1
            self._orphan.pop(can_id, None)
            if len(data) < 2:
                self.counters.segment += 1
                self._partial.pop(can_id, None)
                return None
            part = _Partial(counter, data[1], 1, bytearray(data[2:]))
            if len(data) - 2 > can.first_segment_data or len(part.data) > part.expected_len:
                self.counters.segment += 1
                self._partial.pop(can_id, None)
                return None
            self._partial[can_id] = part
        else:
            if part is not None and (part.counter != counter or part.next_index != index):
                self.counters.segment += 1  # the message in progress is broken
                del self._partial[can_id]
                if part.counter == counter:  # same message: its remaining segments are orphans
                    self._orphan[can_id] = counter
                    return None
                part = None  # a later message whose segment 0 was lost as well
            if part is None:
                # a run of orphan segments of one message counts once
                if self._orphan.get(can_id) != counter:
                    self.counters.segment += 1
                self._orphan[can_id] = counter
                return None
            part.data += data[1:]
            part.next_index += 1
            if len(part.data) > part.expected_len or len(data) - 1 > can.next_segment_data:
                self.counters.segment += 1
                del self._partial[can_id]
                return None
        if len(part.data) == part.expected_len:
            del self._partial[can_id]
            return bytes(part.data)
        return None
