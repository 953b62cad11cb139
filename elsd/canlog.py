"""The CAN log of a run: every frame sent and received, in the candump `-L` format

    (1700000000.123456) can0 123#DEADBEEF R

that python-can (`can.LogReader`, `python -m can.player`) and can-utils (`canplayer`,
`log2asc`) read. The trailing R/T is the direction (python-can's `is_rx`); can-utils 2020.11
`log2asc` turns it into Rx/Tx and `canplayer` ignores it.

Frames are handed over with `CanLog.record` (a deque append); a writer thread formats them
with python-can's `CanutilsLogWriter` and writes them every FLUSH_PERIOD_S. In the daemon the
CAN log's recorder child records what it drains from the loop's shared FrameRing
(elsd/daemon/recorder.py); what these cost: docs/performance.md.
"""
from __future__ import annotations

import copy
import logging
import threading
import time
from collections import deque
from pathlib import Path

import can

log = logging.getLogger("elsd.canlog")

FLUSH_PERIOD_S = 0.1
YIELD_EVERY_FRAMES = 64            # a frame takes ~3 µs of GIL: hand it to the loop every ~0.2 ms
CAPACITY_FRAMES = 1 << 16          # ~6 s of a 5 kHz loop's ~2 frames per period, unwritten
CLOSE_WAIT_S = 10.0


class CanLog:
    """candump -L log at `path`, every frame under the interface name `channel` (whatever
    the bus calls itself: a unix-bus socket path is not an interface name).

    `record` keeps a reference to the Message, so a recorded Message must not be changed
    afterwards: python-can buses return a new Message from every recv, and ElsCanDrive encodes
    a new one for every send. Its timestamp is written as is (python-can's writer repeats the
    previous timestamp for a missing or decreasing one), and its direction is `is_rx`: a
    frame we sent must carry is_rx=False.

    Not lost: every frame recorded before close() is written, on an orderly stop or a fault,
    unless the ring of CAPACITY_FRAMES unwritten frames overflows (then the new frame is
    dropped and counted) or the file cannot be written (`error`).
    """

    def __init__(self, path: str | Path, channel: str = "can0",
                 capacity: int = CAPACITY_FRAMES) -> None:
        if not channel or any(c.isspace() for c in channel):
            raise ValueError(f"CAN log: channel must be an interface name without spaces, "
                             f"got {channel!r}")
        self.path = Path(path)
        self.channel = channel
        self.capacity = capacity
        self._frames: deque[can.Message] = deque()
        self.frames_written = 0         # writer thread only
        self.frames_flushed = 0         # of those, handed to the OS (flushed): in the file
        self.frames_dropped = 0         # record()'s thread, then close()
        self.error: str | None = None
        self._closed = False
        self._close_lock = threading.Lock()
        self._writer = can.CanutilsLogWriter(self.path, channel=channel)
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, name="elsd-canlog", daemon=True)
        self._thread.start()

    def record(self, msg: can.Message) -> None:
        """Queue a frame for the log. O(1), never blocks, allocates nothing (the deque grows
        in blocks of 64 entries). Call it from one thread (the loop's read and write) so the
        drop count is exact; the append itself is thread-safe."""
        if self._closed or len(self._frames) >= self.capacity:
            self.frames_dropped += 1
            return
        self._frames.append(msg)

    def _run(self) -> None:
        while not self._stop.wait(FLUSH_PERIOD_S):
            self._write_pending()
        self._write_pending()

    def _write_pending(self) -> None:
        if self.error is not None:
            return
        frames, writer = self._frames, self._writer
        try:
            while frames:
                # A copy carries our interface name without touching the caller's Message.
                msg = copy.copy(frames[0])
                msg.channel = self.channel
                writer.on_message_received(msg)
                frames.popleft()
                self.frames_written += 1
                if self.frames_written % YIELD_EVERY_FRAMES == 0:
                    time.sleep(0)
            writer.file.flush()
            self.frames_flushed = self.frames_written
        except (OSError, ValueError) as exc:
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
        # Frames appended after the writer's last pass (a record() that raced close()), or
        # left behind by a write error, are not in the file.
        self.frames_dropped += len(self._frames)
        self._frames.clear()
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
