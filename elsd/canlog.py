"""The CAN log of a run: every frame sent and received, in the candump `-L` format

    (1700000000.123456) can0 123#DEADBEEF R

that python-can (`can.LogReader`, `python -m can.player`) and can-utils (`canplayer`,
`log2asc`) read. The trailing R/T is the direction (python-can's `is_rx`); can-utils 2020.11
`log2asc` turns it into Rx/Tx and `canplayer` ignores it.

Frames are handed over through a FrameRing (elsd/rings.py): `CanLog.record` in one process, or
the daemon's loop into the shared ring that the CAN log's recorder child gives to CanLog
(elsd/daemon/recorder.py). A writer thread drains the ring every FLUSH_PERIOD_S, formats the
frames with python-can's `CanutilsLogWriter` and writes them; what these cost:
docs/performance.md.
"""
from __future__ import annotations

import logging
import threading
import time
from pathlib import Path

import can

from elsd.rings import FrameRing

log = logging.getLogger("elsd.canlog")

FLUSH_PERIOD_S = 0.1
YIELD_EVERY_FRAMES = 64            # a frame takes ~3 µs of GIL: hand it to the loop every ~0.2 ms
CAPACITY_FRAMES = 1 << 16          # ~6 s of a 5 kHz loop's ~2 frames per period, unwritten
CLOSE_WAIT_S = 10.0


class CanLog:
    """candump -L log at `path`, every frame under the interface name `channel` (whatever
    the bus calls itself: a unix-bus socket path is not an interface name), drained from
    `frames` (a FrameRing another process fills) or, without it, from a ring of `capacity`
    frames that `record` fills.

    A frame's timestamp is written as is (python-can's writer repeats the previous timestamp
    for a missing or decreasing one), and its direction is `is_rx`: a frame we sent must carry
    is_rx=False.

    Not lost: every frame recorded before close() is written, on an orderly stop or a fault,
    unless the ring of unwritten frames overflows (then the new frame is dropped and counted)
    or the file cannot be written (`error`).
    """

    def __init__(self, path: str | Path, channel: str = "can0",
                 capacity: int = CAPACITY_FRAMES, frames: FrameRing | None = None) -> None:
        if not channel or any(c.isspace() for c in channel):
            raise ValueError(f"CAN log: channel must be an interface name without spaces, "
                             f"got {channel!r}")
        self.path = Path(path)
        self.channel = channel
        self.frames = frames if frames is not None else FrameRing(capacity)
        self.frames_written = 0         # writer thread only
        self.frames_flushed = 0         # of those, handed to the OS (flushed): in the file
        self._not_written = 0           # recorded after close, or left by a write error
        self.error: str | None = None
        self._closed = False
        self._close_lock = threading.Lock()
        self._writer = can.CanutilsLogWriter(self.path, channel=channel)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="elsd-canlog", daemon=True)
        self._thread.start()

    @property
    def frames_dropped(self) -> int:
        """Frames not written: refused by the full ring, recorded after close, or not
        written because of a write error."""
        return self.frames.dropped + self._not_written

    def record(self, msg: can.Message) -> None:
        """Copy a frame into the ring. O(1), never blocks; call it from one thread (the
        loop's read and write)."""
        if self._closed:
            self._not_written += 1
            return
        self.frames.record(msg)

    def _run(self) -> None:
        while not self._stop.wait(FLUSH_PERIOD_S):
            self._write_pending()
        self._write_pending()

    def _write_pending(self) -> None:
        if self.error is not None:
            return
        writer, batch, done = self._writer, self.frames.drain(), 0
        try:
            for msg in batch:
                msg.channel = self.channel
                writer.on_message_received(msg)
                done += 1
                self.frames_written += 1
                if self.frames_written % YIELD_EVERY_FRAMES == 0:
                    time.sleep(0)
            writer.file.flush()
            self.frames_flushed = self.frames_written
        except (OSError, ValueError) as exc:
            self._not_written += len(batch) - done
            self.error = f"{self.path}: {exc}"
            log.error("CAN log: cannot write %s (%s); further frames are counted as dropped",
                      self.path, exc)

    def close(self) -> None:
        """Write every frame still queued, flush and close the file. Idempotent."""
        with self._close_lock:
            if self._closed:
                return
            self._closed = True
        self._stop.set()
        self._thread.join(CLOSE_WAIT_S)
        if self._thread.is_alive():
            log.error("CAN log: writer still busy after %.0f s; %s may miss its last frames",
                      CLOSE_WAIT_S, self.path)
            return
        # Frames recorded after the writer's last pass (a record() that raced close()), or
        # left behind by a write error, are not in the file.
        self._not_written += self.frames.published - self.frames.consumed
        try:
            self._writer.stop()
        except OSError as exc:
            self.error = self.error or f"{self.path}: {exc}"
            log.error("CAN log: closing %s: %s", self.path, exc)

    def stats(self) -> dict:
        """Counters for summary.json."""
        return {"path": str(self.path), "channel": self.channel,
                "frames_written": self.frames_written, "frames_dropped": self.frames_dropped,
                "error": self.error}

    def __enter__(self) -> CanLog:
        return self

    def __exit__(self, *exc_info) -> None:
        self.close()
