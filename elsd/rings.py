"""Single-producer / single-consumer rings that never block the producer: `SampleRing` (the
loop's telemetry rows, float64) and `FrameRing` (CAN frames as fixed 80-byte records). Each
lives in a buffer: a private one (producer and consumer threads of one process) or a shared
memory segment (the daemon's loop and a recorder child, elsd/daemon/recorder.py), the same
code either way. A ring's region starts with three int64 counters, then its entries:

    published   entries ever written   (producer only)
    consumed    entries ever taken     (consumer only)
    dropped     entries refused full   (producer only)

Order: the producer writes the entry, then `published`; the consumer reads `published`,
copies the entries below it, then writes `consumed`; the producer never writes a slot in
[consumed, published). Between threads of one process the GIL orders this (a hand-over is a
full barrier; a counter store is one memoryview item store). Between processes x86-64 keeps it
(stores are not reordered with stores, loads not with loads); a weakly ordered CPU could let
the consumer see an entry a moment before it is complete, which would garble one sample or log
line, never the loop. On a free-threaded build the in-process case rests on x86-64 too.

A full ring drops the new entry and counts it: the producer never waits.
"""
from __future__ import annotations

import struct

import can
import numpy as np

from elsd.canid import CAN_EFF_FLAG, CAN_EFF_MASK, CAN_ERR_FLAG, CAN_RTR_FLAG, id_word

PUBLISHED, CONSUMED, DROPPED = range(3)
COUNTERS_BYTES = 8 * 3


class _Ring:
    """The counters of a ring at `offset` in `buffer` (writable, bytes-like)."""

    def __init__(self, capacity: int, buffer, offset: int, entry_bytes: int, attach: bool):
        if capacity < 2:
            raise ValueError(f"{type(self).__name__} capacity must be at least 2 entries, got {capacity}")
        self.capacity = capacity
        if buffer is None:
            buffer = bytearray(self.nbytes_for(capacity, entry_bytes))
        self._counters = memoryview(buffer)[offset:offset + COUNTERS_BYTES].cast("q")
        if not attach:
            self._counters[PUBLISHED] = self._counters[CONSUMED] = self._counters[DROPPED] = 0

    @staticmethod
    def nbytes_for(capacity: int, entry_bytes: int) -> int:
        return COUNTERS_BYTES + capacity * entry_bytes

    @property
    def published(self) -> int:
        """Entries accepted since the ring was made (taken or not)."""
        return self._counters[PUBLISHED]

    @property
    def consumed(self) -> int:
        return self._counters[CONSUMED]

    @property
    def dropped(self) -> int:
        """Entries refused because the ring was full."""
        return self._counters[DROPPED]

    def detach(self) -> None:
        """Go on in a private copy of the counters and entries, so that no view of the buffer
        is left and a shared segment can be closed. What is pushed afterwards reaches no one;
        the counters stay readable."""
        self._counters = memoryview(bytearray(self._counters)).cast("q")


class SampleRing(_Ring):
    """A ring of float64 rows, one column per channel. The producer (the loop) calls `push`,
    the consumer (the telemetry's thread) `drain`. Without `buffer`, a private ring.
    `attach`: the ring another process made in `buffer` (as it is); otherwise it is new and
    every page is written now (rows NaN): with untouched pages the first push into each 4 KiB
    page would take a page fault on the hot path (unless memory is mlock'ed)."""

    def __init__(self, channels: tuple[str, ...], capacity: int, buffer=None, offset: int = 0,
                 attach: bool = False) -> None:
        if len(set(channels)) != len(channels):
            raise ValueError(f"SampleRing channels must be distinct, got {channels}")
        self.channels = tuple(channels)
        super().__init__(capacity, buffer, offset, 8 * len(self.channels), attach)
        if buffer is None:
            buffer = self._counters.obj
        self._rows = np.frombuffer(buffer, dtype=np.float64, count=capacity * len(self.channels),
                                   offset=offset + COUNTERS_BYTES).reshape(capacity, len(self.channels))
        if not attach:
            self._rows[:] = np.nan

    @staticmethod
    def nbytes(n_channels: int, capacity: int) -> int:
        """Bytes a ring of `capacity` rows of `n_channels` takes in a buffer."""
        return _Ring.nbytes_for(capacity, 8 * n_channels)

    def push(self, row) -> bool:
        """Copy one row (an array or sequence of len(channels) floats) into the ring. O(1),
        never blocks, allocates no Python object that outlives the call. False: the ring was
        full and the row was dropped."""
        counters = self._counters
        published = counters[PUBLISHED]
        if published - counters[CONSUMED] >= self.capacity:
            counters[DROPPED] += 1
            return False
        self._rows[published % self.capacity] = row
        counters[PUBLISHED] = published + 1
        return True

    def drain(self) -> np.ndarray:
        """A copy of every row published since the last drain, oldest first, as a contiguous
        (n, len(channels)) array; n may be 0. Consumer side only."""
        counters = self._counters
        consumed, published = counters[CONSUMED], counters[PUBLISHED]
        start, end = consumed % self.capacity, published % self.capacity
        if published == consumed:
            rows = self._rows[:0].copy()
        elif start < end:
            rows = self._rows[start:end].copy()
        else:                                   # wraps (or the ring is exactly full)
            rows = np.concatenate((self._rows[start:], self._rows[:end]))
        counters[CONSUMED] = published
        return rows

    def newest(self) -> np.ndarray | None:
        """A copy of the most recently published row, or None before the first push."""
        published = self._counters[PUBLISHED]
        if published == 0:
            return None
        return self._rows[(published - 1) % self.capacity].copy()

    def detach(self) -> None:
        super().detach()
        self._rows = self._rows.copy()


# timestamp f64, CAN ID with the SocketCAN EFF/RTR/ERR flags u32, DLC u8, is_rx u8, CAN FD
# flags u8 (FD, BRS, ESI), data 64 bytes (a CAN FD frame's most)
FRAME = struct.Struct("<dIBBBx64s")
FD, FD_BRS, FD_ESI = 1, 2, 4


class FrameRing(_Ring):
    """A ring of CAN frames (classic and FD) for the CAN log. The producer (the loop) calls
    `record`, the consumer (the CAN log's writer thread) `drain`."""

    def __init__(self, capacity: int, buffer=None, offset: int = 0, attach: bool = False) -> None:
        super().__init__(capacity, buffer, offset, FRAME.size, attach)
        self._records = self._counters.obj if buffer is None else buffer
        self._offset = offset + COUNTERS_BYTES
        self._pack = FRAME.pack_into
        if not attach:
            self._records[self._offset:self._offset + capacity * FRAME.size] = bytes(capacity * FRAME.size)

    @staticmethod
    def nbytes(capacity: int) -> int:
        return _Ring.nbytes_for(capacity, FRAME.size)

    def record(self, msg: can.Message) -> None:
        """Copy one frame into the ring. O(1), never blocks (a full ring drops and counts)."""
        counters = self._counters
        published = counters[PUBLISHED]
        if published - counters[CONSUMED] >= self.capacity:
            counters[DROPPED] += 1
            return
        can_id = id_word(msg)
        fd = (FD if msg.is_fd else 0) | (FD_BRS if msg.bitrate_switch else 0) | (
            FD_ESI if msg.error_state_indicator else 0)
        self._pack(self._records, self._offset + FRAME.size * (published % self.capacity),
                   msg.timestamp, can_id, msg.dlc, 1 if msg.is_rx else 0, fd, msg.data or b"")
        counters[PUBLISHED] = published + 1

    def drain(self) -> list[can.Message]:
        """Every frame published since the last drain, oldest first. Consumer side only."""
        counters = self._counters
        consumed, published = counters[CONSUMED], counters[PUBLISHED]
        frames = []
        for k in range(consumed, published):
            stamp, can_id, dlc, rx, fd, data = FRAME.unpack_from(
                self._records, self._offset + FRAME.size * (k % self.capacity))
            remote = bool(can_id & CAN_RTR_FLAG)
            frames.append(can.Message(
                timestamp=stamp, arbitration_id=can_id & CAN_EFF_MASK,
                is_extended_id=bool(can_id & CAN_EFF_FLAG), is_remote_frame=remote,
                is_error_frame=bool(can_id & CAN_ERR_FLAG), dlc=dlc,
                data=None if remote else data[:dlc], is_rx=bool(rx), is_fd=bool(fd & FD),
                bitrate_switch=bool(fd & FD_BRS), error_state_indicator=bool(fd & FD_ESI),
                check=False))
        counters[CONSUMED] = published
        return frames

    def detach(self) -> None:
        super().detach()
        self._records = bytearray(self._offset + self.capacity * FRAME.size)
