"""The run's recordings in their own processes: the loop hands telemetry rows and CAN frames
over through shared memory; one child process feeds the rows to `elsd.telemetry.Telemetry` (the
.rrd, a live viewer: rerun), another the frames to `elsd.canlog.CanLog` (candump -L: python-can
only). Two children, so that the CAN log imports nothing of rerun: a missing or broken rerun, or
a crash inside it, costs the telemetry and never the CAN log.

Why processes and not threads of the daemon: both writers are Python and hold the GIL while
they work. Measured here (2026-12-13): one telemetry drain of 50 rows (rerun's send_columns)
takes ~2.4 ms and kept another thread of the same process off the CPU for up to 5 ms with
sys.setswitchinterval at 50 us: the loop woke 2.7 ms late and the drive's watchdog tripped on
the CYCLE gap. The CAN log formats ~3.8 us per frame, ~2 ms of GIL every 100 ms at 1 kHz: with
the loop woken inside such a burst, up to a switch interval late. In a child process they take
what they like; what the loop pays is one row copy and ~0.2 us per frame.

Shared memory: a file in /dev/shm mapped by the three processes. A header of int64 counters,
then a ring of float64 rows, then a ring of 24-byte frame records (timestamp f64, CAN ID with
the SocketCAN EFF/RTR/ERR flags u32, DLC u8, is_rx u8, data 8 bytes). One producer (the loop)
and one consumer (its child) per ring; each counter has one writer. The producer writes the
entry, then `published`; the consumer reads `published`, copies the entries, then writes
`consumed`, and `written` once its file holds them (written and flushed). That order is kept by
x86-64 (stores are not reordered with stores, loads not with loads); a weakly ordered CPU could
let the consumer see an entry a moment before it is complete, which would garble one sample or
log line, never the loop. A full ring drops the new entry and counts it: the loop never waits.

Events (state transitions) go to the telemetry child as JSON lines on its stdin, from the
daemon's main thread. At the end of stdin (close(), or the daemon died) each child drains its
ring, finalizes its file and prints its counters as one JSON line on stdout. A child that exits
before that has died: the daemon's `Recorder.check` reports it, and counts as lost everything
offered that its file is not known to hold.
"""
from __future__ import annotations

import argparse
import contextlib
import json
import mmap
import os
import signal
import struct
import subprocess
import sys
import tempfile
import time
import traceback
from pathlib import Path

import can
import numpy as np

HEADER = 10    # int64: rows published, consumed, dropped; frames published, consumed, dropped;
               # rows, frames written (in the file and flushed); telemetry, CAN log ready
(ROWS_PUBLISHED, ROWS_CONSUMED, ROWS_DROPPED, FRAMES_PUBLISHED, FRAMES_CONSUMED, FRAMES_DROPPED,
 ROWS_WRITTEN, FRAMES_WRITTEN, TELEMETRY_READY, CAN_LOG_READY) = range(HEADER)
READY_SLOT = {"telemetry": TELEMETRY_READY, "can_log": CAN_LOG_READY}
FRAME = struct.Struct("<dIBB2x8s")
CAN_EFF_FLAG, CAN_RTR_FLAG, CAN_ERR_FLAG = 0x80000000, 0x40000000, 0x20000000
POLL_S = 0.01                   # the child copies new entries this often
CLOSE_TIMEOUT_S = 30.0


class Layout:
    """Where the header, rows and frames sit in the shared file."""

    def __init__(self, channels: int, row_capacity: int, frame_capacity: int):
        self.channels = channels
        self.row_capacity = row_capacity
        self.frame_capacity = frame_capacity
        self.rows_offset = 8 * HEADER
        self.frames_offset = self.rows_offset + 8 * row_capacity * channels
        self.size = self.frames_offset + FRAME.size * frame_capacity

    def map(self, path: Path, create: bool):
        fd = os.open(path, os.O_RDWR | (os.O_CREAT | os.O_EXCL if create else 0), 0o600)
        try:
            if create:
                os.ftruncate(fd, self.size)
            buffer = mmap.mmap(fd, self.size)
        finally:
            os.close(fd)
        header = np.frombuffer(buffer, dtype=np.int64, count=HEADER)
        rows = np.frombuffer(buffer, dtype=np.float64, count=self.row_capacity * self.channels,
                             offset=self.rows_offset).reshape(self.row_capacity, self.channels)
        return buffer, header, rows


class RowRing:
    """Producer side for telemetry rows, with SampleRing's push(): O(1), never blocks."""

    def __init__(self, header, rows):
        self._header = header
        self._rows = rows
        self.capacity = len(rows)
        self._published = 0

    def push(self, row) -> bool:
        header, published = self._header, self._published
        if published - header[ROWS_CONSUMED] >= self.capacity:
            header[ROWS_DROPPED] += 1
            return False
        self._rows[published % self.capacity] = row
        self._published = published + 1
        header[ROWS_PUBLISHED] = published + 1
        return True


class FrameRing:
    """Producer side for CAN frames, with CanLog's record(): O(1), never blocks."""

    def __init__(self, header, buffer, offset: int, capacity: int):
        self._header = header
        self._buffer = buffer
        self._offset = offset
        self.capacity = capacity
        self._published = 0
        self._pack = FRAME.pack_into

    def record(self, msg: can.Message) -> None:
        header, published = self._header, self._published
        if published - header[FRAMES_CONSUMED] >= self.capacity:
            header[FRAMES_DROPPED] += 1
            return
        can_id = msg.arbitration_id
        if msg.is_extended_id:
            can_id |= CAN_EFF_FLAG
        if msg.is_remote_frame:
            can_id |= CAN_RTR_FLAG
        if msg.is_error_frame:
            can_id |= CAN_ERR_FLAG
        self._pack(self._buffer, self._offset + FRAME.size * (published % self.capacity),
                   msg.timestamp, can_id, msg.dlc, 1 if msg.is_rx else 0, msg.data or b"")
        self._published = published + 1
        header[FRAMES_PUBLISHED] = published + 1


class Writer:
    """One recorder child (`kind`: telemetry or can_log) writing `file`, as the daemon sees it.
    Its stdout carries one JSON line at the end: its counters, or {"failure": ...}."""

    def __init__(self, kind: str, args: list[str], file: Path, log_path: Path | None):
        self.kind = kind
        self.file = file
        log = open(log_path, "ab") if log_path else subprocess.DEVNULL
        try:
            self.process = subprocess.Popen(args, stdin=subprocess.PIPE, stdout=subprocess.PIPE,
                                            stderr=log)
        finally:
            if log is not subprocess.DEVNULL:
                log.close()                    # the child holds its own descriptor
        self.counters: dict | None = None      # the child's report after an orderly close
        self.death: dict | None = None         # how it ended, if not in order
        self.truncated_file: Path | None = None

    @property
    def state(self) -> str:
        return "died" if self.death else "closed" if self.counters is not None else "running"

    def report(self) -> dict:
        """The exited child's last line: its counters or its error; {} if it printed none.
        Reads only what is in the pipe (a viewer the child spawned may hold it open)."""
        fd, out = self.process.stdout.fileno(), b""
        os.set_blocking(fd, False)
        with contextlib.suppress(BlockingIOError, OSError):
            while chunk := os.read(fd, 1 << 16):
                out += chunk
        try:
            return json.loads(out.decode().strip().splitlines()[-1])
        except (ValueError, IndexError):
            return {}

    def died(self, how: str, cycle: int | None) -> None:
        """Record the death (when and at which loop cycle it was found: at the daemon's next
        check, every 0.1 s once the loop runs) and mark what the child left of its file as truncated: a
        telemetry.rrd without its footer, a can.log that ends where the child stopped."""
        self.death = {"found_utc": utc_now(), "found_at_cycle": cycle,
                      "exit_status": self.process.returncode, "reason": how}
        if self.file.exists():
            self.truncated_file = self.file.with_name(f"{self.file.stem}.truncated{self.file.suffix}")
            try:
                os.replace(self.file, self.truncated_file)
            except OSError as exc:
                self.death["reason"] += f"; could not mark {self.file} as truncated: {exc}"
                self.truncated_file = None

    def describe(self) -> str:
        d = self.death
        where = "" if d["found_at_cycle"] is None else f" at cycle {d['found_at_cycle']}"
        left = (f"what it wrote is kept as {self.truncated_file}" if self.truncated_file
                else f"{self.file} was not written" if not self.file.exists()
                else f"{self.file} is incomplete")
        return f"{WRITER_NAMES[self.kind]} (pid {self.process.pid}) found dead{where}: {d['reason']}; {left}"


WRITER_NAMES = {"telemetry": "telemetry recorder", "can_log": "CAN log recorder"}
UNITS = {"telemetry": "rows", "can_log": "frames"}


def utc_now() -> str:
    return time.strftime("%Y-%m-%dT%H:%M:%SZ", time.gmtime())


def exit_reason(returncode: int, report: dict) -> str:
    if "failure" in report:
        return report["failure"]
    if returncode < 0:
        return f"killed by {signal.Signals(-returncode).name}"
    return f"exited with status {returncode} without its counters"


class Recorder:
    """The daemon's handle on the recorder children: one for the telemetry (.rrd, rerun), one
    for the CAN log (imports nothing of rerun), so that a broken rerun or a dead writer costs
    its own record only. `ring` (push rows) is None without telemetry, `canlog` (record frames)
    None without a CAN log; post_event, check, stats and close from the daemon's main thread.

    A child that exits before close() has died: `check` finds it (the daemon calls it every
    0.1 s), renames what it left (telemetry.truncated.rrd, can.truncated.log) and from then on
    every row or frame the loop offers counts as lost (the ring fills, then drops, never
    waits)."""

    def __init__(self, channels: tuple[str, ...], row_capacity: int, frame_capacity: int,
                 rrd: Path | None, can_log: Path | None, can_channel: str, recording_id: str,
                 spawn: bool = False, connect: str | None = None, log_path: Path | None = None):
        shm_dir = "/dev/shm" if os.path.isdir("/dev/shm") else tempfile.gettempdir()
        self.path = Path(shm_dir) / f"elsd-recorder-{os.getpid()}-{time.monotonic_ns()}"
        self.layout = Layout(len(channels), row_capacity if rrd else 1, frame_capacity if can_log else 1)
        self._buffer, self._header, rows = self.layout.map(self.path, create=True)
        rows[:] = np.nan                  # fault every page in now, not on the hot path
        self._buffer[self.layout.frames_offset:] = bytes(self.layout.size - self.layout.frames_offset)
        self.ring = RowRing(self._header, rows) if rrd else None
        self.canlog = FrameRing(self._header, self._buffer, self.layout.frames_offset,
                                self.layout.frame_capacity) if can_log else None
        common = ["--shm", str(self.path), "--channels", ",".join(channels),
                  "--rows", str(self.layout.row_capacity), "--frames", str(self.layout.frame_capacity)]
        module = [sys.executable, "-m", "elsd.daemon.recorder"]
        self.writers: dict[str, Writer] = {}
        if rrd:
            args = [*module, "telemetry", *common, "--rrd", str(rrd), "--recording-id", recording_id]
            if spawn:
                args.append("--spawn")
            if connect:
                args += ["--connect", connect]
            self.writers["telemetry"] = Writer("telemetry", args, rrd, log_path)
        if can_log:
            self.writers["can_log"] = Writer(
                "can_log", [*module, "can-log", *common, "--can-log", str(can_log),
                            "--can-channel", can_channel], can_log, log_path)
        self._closed = False
        self._final_header = None

    def wait_ready(self, timeout_s: float) -> list[str]:
        """Wait until each child has its writer open (its imports done, its file created) or has
        died, so that a run's first rows are not offered to a ring nobody drains yet (in the
        TCG test guest importing rerun takes longer than the ring holds). The writers still not
        ready after timeout_s; they may yet come up, and what they miss is counted as lost."""
        deadline = time.monotonic() + timeout_s
        while True:
            waiting = [kind for kind, w in self.writers.items()
                       if not self._header[READY_SLOT[kind]] and w.process.poll() is None]
            if not waiting or time.monotonic() > deadline:
                return waiting
            time.sleep(POLL_S)

    def post_event(self, text: str, level: str = "INFO", *, cycle: int, t_s: float) -> None:
        """To the telemetry's text log (a write to its child's stdin pipe)."""
        writer = self.writers.get("telemetry")
        if writer is None or writer.state != "running":
            return
        line = json.dumps({"text": text, "level": level, "cycle": cycle, "t_s": t_s})
        with contextlib.suppress(OSError, ValueError):
            writer.process.stdin.write(line.encode() + b"\n")
            writer.process.stdin.flush()

    def check(self, cycle: int | None = None) -> list[Writer]:
        """The writers that have died since the last check (`cycle`: the loop's, for the record)."""
        dead = []
        for writer in self.writers.values():
            if writer.state == "running" and writer.process.poll() is not None:
                writer.died(exit_reason(writer.process.returncode, writer.report()), cycle)
                dead.append(writer)
        return dead

    def incomplete(self) -> list[str]:
        """The records (telemetry, can_log) whose writer died or that lost anything."""
        stats = self.stats()
        return [kind for kind in self.writers
                if stats[kind]["state"] == "died" or stats[kind][f"{UNITS[kind]}_lost"]]

    @property
    def complete(self) -> bool | None:
        """True: every record closed in order with nothing lost; False: a writer died or
        something was lost; None: still recording, nothing lost so far."""
        if self.incomplete():
            return False
        return True if self._closed else None

    def stats(self) -> dict:
        """Per writer: its state, its counters, and what the loop offered, what is known to be
        in the file (written and flushed) and the difference, lost (dropped rows and frames
        included); `complete`, and the drops at the daemon's side of the rings."""
        h = self._header if self._header is not None else self._final_header
        out: dict = {}
        for kind, writer in self.writers.items():
            unit = UNITS[kind]
            published, dropped, saved = (
                (h[ROWS_PUBLISHED], h[ROWS_DROPPED], h[ROWS_WRITTEN]) if kind == "telemetry"
                else (h[FRAMES_PUBLISHED], h[FRAMES_DROPPED], h[FRAMES_WRITTEN]))
            offered = published + dropped
            # while the child runs, what is in flight is not lost: only the drops are
            lost = dropped if writer.state == "running" else offered - saved
            out[kind] = {"state": writer.state, "pid": writer.process.pid,
                         "file": str(writer.truncated_file or writer.file),
                         "truncated": writer.truncated_file is not None,
                         f"{unit}_offered": int(offered), f"{unit}_saved": int(saved),
                         f"{unit}_lost": int(lost), "death": writer.death,
                         **(writer.counters or {})}
        out["dropped_at_daemon"] = {"rows": int(h[ROWS_DROPPED]), "frames": int(h[FRAMES_DROPPED])}
        return out

    def complete_files(self) -> set[str]:
        """The writers whose file exists and is complete (or, while running, is being written)."""
        return {kind for kind, w in self.writers.items()
                if w.state != "died" and w.file.exists()}

    def close(self, cycle: int | None = None) -> list[Writer]:
        """Each child drains its ring, finalizes its file and reports; the writers that died
        (before or during the close). Idempotent."""
        if self._closed:
            return []
        dead = self.check(cycle)
        for writer in self.writers.values():
            if writer.state == "running":
                with contextlib.suppress(OSError, ValueError):
                    writer.process.stdin.close()
        for writer in self.writers.values():
            if writer.state != "running":
                continue
            try:
                writer.process.wait(CLOSE_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                writer.process.kill()
                writer.process.wait()
                writer.died(f"did not finish its file within {CLOSE_TIMEOUT_S:g} s; killed", cycle)
                dead.append(writer)
                continue
            report = writer.report()
            if writer.process.returncode == 0 and report and "failure" not in report:
                writer.counters = report
            else:
                writer.died(exit_reason(writer.process.returncode, report), cycle)
                dead.append(writer)
        self._closed = True
        self._final_header = self._header.copy()
        self.ring = self.canlog = None
        self._header = None
        with contextlib.suppress(BufferError):
            self._buffer.close()
        with contextlib.suppress(FileNotFoundError):
            self.path.unlink()
        return dead


def _open_shared(args) -> tuple:
    channels = tuple(args.channels.split(","))
    layout = Layout(len(channels), args.rows, args.frames)
    return (channels, layout, *layout.map(args.shm, create=False))


def _serve(drain, on_line=None) -> None:
    """The child's life: every POLL_S, drain() copies the new entries out of the shared ring
    (True: none left); each line on stdin goes to on_line. At the end of stdin (the daemon
    closed it, or died) one last drain of everything, and back to the caller, who finalizes."""
    import threading

    stdin_closed = threading.Event()

    def read_stdin() -> None:
        for line in sys.stdin:
            if on_line is not None:
                on_line(line)
        stdin_closed.set()

    threading.Thread(target=read_stdin, daemon=True).start()
    while True:
        stopping = stdin_closed.is_set()
        if drain() and stopping:
            return
        time.sleep(POLL_S)


def telemetry_main(args) -> dict:
    from elsd.telemetry import SampleRing, Telemetry   # rerun: in this child only

    channels, layout, buffer, header, rows = _open_shared(args)
    local = SampleRing(channels, args.rows)
    telemetry = Telemetry(local, args.rrd, recording_id=args.recording_id, spawn=args.spawn,
                          connect=args.connect)
    header[TELEMETRY_READY] = 1
    done = int(header[ROWS_CONSUMED])

    def drain() -> bool:
        nonlocal done
        up = int(header[ROWS_PUBLISHED])
        while done < up:
            if not local.push(rows[done % args.rows]):
                break               # the telemetry thread is behind: retry on the next poll
            done += 1
        header[ROWS_CONSUMED] = done
        header[ROWS_WRITTEN] = telemetry.samples_flushed
        return done == int(header[ROWS_PUBLISHED])

    def post(line: str) -> None:
        with contextlib.suppress(ValueError, KeyError):
            event = json.loads(line)
            telemetry.post_event(event["text"], event["level"], cycle=event["cycle"], t_s=event["t_s"])

    _serve(drain, post)
    telemetry.close()
    header[ROWS_WRITTEN] = telemetry.samples_flushed
    stats = telemetry.stats() | {"samples_dropped": int(header[ROWS_DROPPED]) + local.dropped}
    _release(args.shm, buffer, header, rows)
    return stats


def can_log_main(args) -> dict:
    from elsd.canlog import CanLog                     # python-can only: no rerun here

    _, layout, buffer, header, rows = _open_shared(args)
    canlog = CanLog(args.can_log, channel=args.can_channel)
    header[CAN_LOG_READY] = 1
    done = int(header[FRAMES_CONSUMED])

    def drain() -> bool:
        nonlocal done
        up = int(header[FRAMES_PUBLISHED])
        while done < up:
            stamp, can_id, dlc, rx, data = FRAME.unpack_from(
                buffer, layout.frames_offset + FRAME.size * (done % args.frames))
            remote = bool(can_id & CAN_RTR_FLAG)
            canlog.record(can.Message(
                timestamp=stamp, arbitration_id=can_id & 0x1FFFFFFF,
                is_extended_id=bool(can_id & CAN_EFF_FLAG), is_remote_frame=remote,
                is_error_frame=bool(can_id & CAN_ERR_FLAG), dlc=dlc,
                data=None if remote else data[:dlc], is_rx=bool(rx), check=False))
            done += 1
        header[FRAMES_CONSUMED] = done
        header[FRAMES_WRITTEN] = canlog.frames_flushed
        return done == int(header[FRAMES_PUBLISHED])

    _serve(drain)
    canlog.close()
    header[FRAMES_WRITTEN] = canlog.frames_flushed
    stats = canlog.stats() | {"frames_dropped": int(header[FRAMES_DROPPED]) + canlog.frames_dropped}
    _release(args.shm, buffer, header, rows)
    return stats


def _release(shm: Path, buffer, header, rows) -> None:
    del header, rows
    with contextlib.suppress(BufferError):
        buffer.close()
    if os.getppid() != DAEMON_PID:     # the daemon died (SIGKILL), so it cannot remove it
        with contextlib.suppress(FileNotFoundError):
            shm.unlink()


DAEMON_PID = os.getppid()   # in a child: the daemon that started it


def child_main(argv: list[str] | None = None) -> int:
    """`python -m elsd.daemon.recorder telemetry|can-log ...` (started by the daemon). The
    last line on stdout: the counters, or {"failure": ...} (with the traceback on stderr)."""
    parser = argparse.ArgumentParser(description="elsd run's recorder (started by the daemon)")
    parser.add_argument("kind", choices=("telemetry", "can-log"))
    parser.add_argument("--shm", type=Path, required=True)
    parser.add_argument("--channels", required=True)
    parser.add_argument("--rows", type=int, required=True)
    parser.add_argument("--frames", type=int, required=True)
    parser.add_argument("--recording-id")
    parser.add_argument("--can-channel")
    parser.add_argument("--rrd", type=Path)
    parser.add_argument("--can-log", type=Path)
    parser.add_argument("--spawn", action="store_true")
    parser.add_argument("--connect", default=None)
    args = parser.parse_args(argv)
    try:
        stats = telemetry_main(args) if args.kind == "telemetry" else can_log_main(args)
    except Exception as exc:
        traceback.print_exc()
        print(json.dumps({"failure": f"{type(exc).__name__}: {exc}"}), flush=True)
        return 1
    print(json.dumps(stats), flush=True)
    return 0


if __name__ == "__main__":
    raise SystemExit(child_main())
