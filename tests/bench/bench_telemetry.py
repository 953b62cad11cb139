"""Benchmark of the telemetry and CAN-log paths: what the loop pays, what the consumers pay,
and what a 1 kHz loop sees while both consumers run.

    python tests/bench/bench_telemetry.py                 # ~1 min
    python tests/bench/bench_telemetry.py --seconds 30    # longer loop runs
    python tests/bench/bench_telemetry.py --switch-interval-us 100 --consumer-fifo 10

1. Producer calls, timed one by one with perf_counter_ns (the timer's own cost is printed and
   included): SampleRing.push of the loop's 12-channel row (a private ring, and the shared-
   memory ring the daemon's loop publishes into, read by the recorder child), CanLog.record
   of a frame and the loop's frame record into the shared frame ring.
2. Consumer work per batch: one telemetry batch (drain + send_columns to an .rrd, 50 ms of
   rows at 1 kHz and at 5 kHz) and one CAN-log batch (100 ms of frames at 1 kHz, 5 per period).
3. A 1 kHz loop (the daemon's clock: sleep, then spin the last 150 µs) pushing a row and
   recording 5 frames per period, first alone, then with Telemetry and CanLog running. Their
   threads share the GIL with the loop: the difference is what they cost the loop. Run as root
   for SCHED_FIFO on the loop (the consumer threads are started before, so they stay normal).
"""

import argparse
import datetime
import os
import platform
import sys
import tempfile
import threading
import time
from pathlib import Path

import can
import numpy as np
import rerun as rr

from elsd import telemetry
from elsd.canlog import CanLog
from elsd.daemon import recorder
from elsd.daemon.loop import ROW_FIELDS
from elsd.rings import FrameRing
from elsd.rt import LoopStats, PeriodicClock, gc_suspended, prepare_realtime
from elsd.telemetry import SampleRing, Telemetry

FRAMES_PER_PERIOD = 5       # SYNC + ACT_CMD out, three answers in


def percentiles_us(ns) -> str:
    a = np.asarray(ns) / 1e3
    return (f"median {np.median(a):.3f}  p99 {np.percentile(a, 99):.3f}  "
            f"p99.9 {np.percentile(a, 99.9):.3f}  max {a.max():.1f} µs  (n={len(a)})")


def timer_overhead_ns(n: int) -> np.ndarray:
    clock = time.perf_counter_ns
    out = np.empty(n, dtype=np.int64)
    for i in range(n):
        t0 = clock()
        out[i] = clock() - t0
    return out


def timed_pushes(ring: SampleRing, n: int) -> np.ndarray:
    """n timed pushes of one row into ring (drained every 2048, untimed, so it never fills)."""
    row = np.arange(len(ROW_FIELDS), dtype=np.float64)
    clock = time.perf_counter_ns
    out = np.empty(n, dtype=np.int64)
    with gc_suspended():
        for i in range(n):
            if i % 2048 == 0:
                ring.drain()                # untimed: keep the ring from filling
            t0 = clock()
            ring.push(row)
            out[i] = clock() - t0
    return out


def bench_push(n: int) -> np.ndarray:
    return timed_pushes(SampleRing(ROW_FIELDS, 4096), n)


def bench_shared_push(n: int) -> np.ndarray:
    """The daemon loop's publish: push into the SampleRing in the recorder's shared memory
    segment (what the recorder child consumes is drained here, untimed)."""
    size = SampleRing.nbytes(len(ROW_FIELDS), 4096)
    segment = recorder.open_segment(f"elsd-bench-{os.getpid()}-{time.monotonic_ns()}", size)
    ring = SampleRing(ROW_FIELDS, 4096, segment.buf)
    out = timed_pushes(ring, n)
    ring.detach()
    recorder.remove_segment(segment)
    return out


def bench_shared_record(n: int) -> np.ndarray:
    """The daemon loop's frame record: into the FrameRing in a shared memory segment, as the
    CAN log's recorder child reads it (drained here, untimed)."""
    segment = recorder.open_segment(f"elsd-bench-{os.getpid()}-{time.monotonic_ns()}",
                                    FrameRing.nbytes(4096))
    ring = FrameRing(4096, segment.buf)
    frames = [frame(k) for k in range(FRAMES_PER_PERIOD)]
    clock = time.perf_counter_ns
    out = np.empty(n, dtype=np.int64)
    with gc_suspended():
        for i in range(n):
            if i % 2048 == 0:
                ring.drain()
            msg = frames[i % FRAMES_PER_PERIOD]
            t0 = clock()
            ring.record(msg)
            out[i] = clock() - t0
    ring.detach()
    recorder.remove_segment(segment)
    return out


def frame(k: int) -> can.Message:
    return can.Message(timestamp=1.7e9 + k * 1e-4, arbitration_id=0x100 + k % 5,
                       is_extended_id=False, data=bytearray(k.to_bytes(8, "little")),
                       is_rx=k % 5 >= 2, check=False)


def bench_record(n: int, folder: Path) -> np.ndarray:
    frames = [frame(k) for k in range(n)]
    canlog = CanLog(folder / "bench.log", channel="vcan0", capacity=n)
    clock = time.perf_counter_ns
    out = np.empty(n, dtype=np.int64)
    with gc_suspended():
        for i, msg in enumerate(frames):
            t0 = clock()
            canlog.record(msg)
            out[i] = clock() - t0
    canlog.close()
    assert canlog.frames_dropped == 0
    return out


def bench_telemetry_batch(rows_per_batch: int, batches: int, folder: Path) -> tuple:
    """Drain + encode + send one batch to a file stream, as the telemetry thread does."""
    ring = SampleRing(ROW_FIELDS, 2 * rows_per_batch)
    path = folder / f"batch{rows_per_batch}.rrd"
    stream = rr.RecordingStream(telemetry.APPLICATION_ID, recording_id=f"bench{rows_per_batch}")
    stream.set_sinks(rr.FileSink(path))
    entities = [(i, f"{telemetry.SAMPLES_ROOT}/{name}") for i, name in enumerate(ROW_FIELDS)
                if name not in (telemetry.CYCLE_CHANNEL, telemetry.TIME_CHANNEL)]
    cycle_index, time_index = ROW_FIELDS.index("cycle"), ROW_FIELDS.index("t_s")
    row = np.zeros(len(ROW_FIELDS))
    out = np.empty(batches, dtype=np.int64)
    k = 0
    for b in range(batches):
        for _ in range(rows_per_batch):
            row[:] = np.sin(k * 1e-3)
            row[cycle_index], row[time_index] = k, k * 1e-3
            ring.push(row)
            k += 1
        t0 = time.perf_counter_ns()
        batch = telemetry._Batch(ring.drain(), cycle_index, time_index, [])
        telemetry._send(stream, batch, entities)
        out[b] = time.perf_counter_ns() - t0
    stream.flush()
    stream.disconnect()
    samples = k * len(entities)
    return out, path.stat().st_size / samples


def bench_canlog_batch(frames_per_batch: int, batches: int, folder: Path) -> np.ndarray:
    canlog = CanLog(folder / "batch.log", channel="vcan0")
    canlog._stop.set()                      # stop its thread: we call the batch write here
    canlog._thread.join()
    out = np.empty(batches, dtype=np.int64)
    for b in range(batches):
        for k in range(frames_per_batch):
            canlog.record(frame(b * frames_per_batch + k))
        t0 = time.perf_counter_ns()
        canlog._write_pending()
        out[b] = time.perf_counter_ns() - t0
    canlog.close()
    return out


def loop(seconds: float, ring: SampleRing, canlog: CanLog | None, result: dict) -> None:
    """The loop thread: real-time itself (policy and affinity are per thread, and the consumer
    threads were started before, so they stay under the default scheduler)."""
    result["warnings"] = prepare_realtime(priority=50, cpu=1, lock_memory=True)
    frames = [frame(k) for k in range(FRAMES_PER_PERIOD)]
    cycles = round(seconds * 1000)
    clock = PeriodicClock(1e-3)
    stats = LoopStats(1e-3)
    row = np.zeros(len(ROW_FIELDS))
    cycle_index, time_index = ROW_FIELDS.index("cycle"), ROW_FIELDS.index("t_s")
    push_ns = np.empty(cycles, dtype=np.int64)
    monotonic_ns = time.monotonic_ns
    with gc_suspended():
        for k in range(cycles):
            late_ns = clock.wait_next()
            t0 = monotonic_ns()
            row[cycle_index], row[time_index] = k, k * 1e-3
            if canlog is not None:
                for msg in frames:
                    canlog.record(msg)
            t1 = monotonic_ns()
            ring.push(row)
            t2 = monotonic_ns()
            push_ns[k] = t2 - t1
            if canlog is None and k % 50 == 0:
                ring.drain()                # no consumer: keep the ring from filling
            stats.record(late_ns, t2 - t0, clock.skipped_last)
    result["summary"], result["push_ns"] = stats.summary(), push_ns


def loop_run(seconds: float, consumers: bool, folder: Path, consumer_fifo: int | None) -> dict:
    ring = SampleRing(ROW_FIELDS, 16384)
    tel = canlog = None
    if consumers:
        tel = Telemetry(ring, folder / "loop.rrd", recording_id=f"loop-{time.time_ns()}")
        canlog = CanLog(folder / "loop.log", channel="vcan0")
        if consumer_fifo is not None:
            # Linux: a thread id is a valid pid for sched_setscheduler.
            for thread in (tel._thread, canlog._thread):
                os.sched_setscheduler(thread.native_id, os.SCHED_FIFO,
                                      os.sched_param(consumer_fifo))
    result: dict = {}
    thread = threading.Thread(target=loop, args=(seconds, ring, canlog, result))
    thread.start()
    thread.join()
    if tel is not None:
        tel.close()
        canlog.close()
        result["consumers"] = tel.stats() | {"frames_written": canlog.frames_written,
                                             "frames_dropped": canlog.frames_dropped}
    return result


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--calls", type=int, default=200_000, help="timed calls per producer")
    parser.add_argument("--seconds", type=float, default=10.0, help="length of each loop run")
    parser.add_argument("--switch-interval-us", type=float, default=None,
                        help="sys.setswitchinterval for the whole run (Python's default: 5000)")
    parser.add_argument("--consumer-fifo", type=int, default=None, metavar="PRIORITY",
                        help="run the consumer threads under SCHED_FIFO at this priority "
                             "(below the loop's 50)")
    args = parser.parse_args()
    if args.switch_interval_us is not None:
        sys.setswitchinterval(args.switch_interval_us * 1e-6)
    print(f"{datetime.datetime.now().astimezone().isoformat(timespec='seconds')}  "
          f"Linux {platform.release()}, Python {platform.python_version()}, "
          f"{os.cpu_count()} CPUs, load avg {os.getloadavg()[0]:.2f}, "
          f"rerun-sdk {rr.__version__}, python-can {can.__version__}, GIL switch interval "
          f"{sys.getswitchinterval() * 1e6:.0f} µs, consumer threads "
          f"{f'SCHED_FIFO {args.consumer_fifo}' if args.consumer_fifo else 'SCHED_OTHER'}")
    with tempfile.TemporaryDirectory() as tmp:
        folder = Path(tmp)
        print("\n1. producer calls (each timed alone; includes the timer)")
        print(f"   timer alone          {percentiles_us(timer_overhead_ns(args.calls))}")
        print(f"   SampleRing.push      {percentiles_us(bench_push(args.calls))}")
        print(f"   shared ring push     {percentiles_us(bench_shared_push(args.calls))}")
        print(f"   CanLog.record        {percentiles_us(bench_record(args.calls, folder))}")
        print(f"   shared frame record  {percentiles_us(bench_shared_record(args.calls))}")

        print("\n2. consumer work per batch")
        for rows, label in ((50, "1 kHz"), (250, "5 kHz")):
            cost, bytes_per_sample = bench_telemetry_batch(rows, 400, folder)
            print(f"   telemetry, {rows:3d} rows x 10 channels (50 ms at {label}): "
                  f"{percentiles_us(cost)}; .rrd {bytes_per_sample:.1f} B/sample")
        cost = bench_canlog_batch(100 * FRAMES_PER_PERIOD, 100, folder)
        print(f"   CAN log, {100 * FRAMES_PER_PERIOD} frames (100 ms at 1 kHz): "
              f"{percentiles_us(cost)}; per frame {np.median(cost) / 500 / 1e3:.2f} µs")

        print(f"\n3. 1 kHz loop, {args.seconds:g} s per run")
        for label, consumers in (("alone", False), ("with consumers", True)):
            result = loop_run(args.seconds, consumers, folder, args.consumer_fifo)
            for warning in result["warnings"]:
                print(f"   warning: {warning}")
            summary, late = result["summary"], result["summary"]["late_us"]
            print(f"   {label:<15} wake-up late µs: p50 {late['p50']:.1f}  p99 {late['p99']:.1f}"
                  f"  p99.9 {late['p99.9']:.1f}  max {late['max']:.1f};  misses "
                  f"{summary['misses']}\n   {'':<15} push {percentiles_us(result['push_ns'])}")
            if consumers:
                c = result["consumers"]
                print(f"   {'':<15} sent {c['samples_sent']} samples in {c['batches_sent']} "
                      f"batches, dropped {c['samples_dropped']}; CAN frames written "
                      f"{c['frames_written']}, dropped {c['frames_dropped']}")


if __name__ == "__main__":
    main()
