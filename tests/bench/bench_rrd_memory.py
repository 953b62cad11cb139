"""Memory of the .rrd writer over a long run: the recorder process's RSS growth per second.

    python tests/bench/bench_rrd_memory.py [--seconds 60]

Each case is a fresh Python process running elsd.telemetry.Telemetry on a SampleRing fed with
the loop's 12-channel rows at 1 kHz (10 rows every 10 ms), with the file batched every
FILE_BATCH_S (the shipped setting) and, for comparison, every 50 ms drain (as before). RSS is
sampled from /proc after a 5 s warm-up and at the end. A rerun recording stream's memory grows
with the number of chunks it has written (rerun-io/rerun#12623, open in rerun-sdk 0.41), so
the recorder of a long bench run grows by what this prints per second.
"""
from __future__ import annotations

import argparse
import os
import platform
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from elsd import telemetry
from elsd.daemon.loop import ROW_FIELDS
from elsd.telemetry import SampleRing, Telemetry

WARM_UP_S = 5.0


def rss_kb() -> int:
    with open("/proc/self/status") as f:
        return int(next(line for line in f if line.startswith("VmRSS:")).split()[1])


def case(file_batch_s: float, seconds: float) -> None:
    ring = SampleRing(ROW_FIELDS, 4096)
    row = [0.0] * len(ROW_FIELDS)
    cycle = ROW_FIELDS.index("cycle")
    t_s = ROW_FIELDS.index("t_s")
    with tempfile.TemporaryDirectory() as folder:
        with Telemetry(ring, Path(folder) / "t.rrd", recording_id="bench",
                       file_batch_s=file_batch_s) as tel:
            start = time.monotonic()
            sample = None
            k = 0
            while time.monotonic() - start < seconds:
                for _ in range(10):
                    row[cycle], row[t_s] = k, k * 1e-3
                    row[cycle + 1] = (k % 1000) * 0.01
                    ring.push(row)
                    k += 1
                time.sleep(0.01)
                if sample is None and time.monotonic() - start >= WARM_UP_S:
                    sample = (time.monotonic(), rss_kb())
            end = (time.monotonic(), rss_kb())
        size_kb = (Path(folder) / "t.rrd").stat().st_size / 1024
    rate = (end[1] - sample[1]) / (end[0] - sample[0])
    print(f"file batch {file_batch_s:g} s: RSS {sample[1]} -> {end[1]} kB over "
          f"{end[0] - sample[0]:.0f} s: {rate:+.1f} kB/s ({rate * 3.6:+.0f} MB/hour); "
          f"{k} samples in {tel.batches_sent} file batches, .rrd {size_kb:.0f} kB")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seconds", type=float, default=60.0)
    parser.add_argument("--case", type=float, default=None, help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.case is not None:
        case(args.case, args.seconds)
        return
    print(f"# bench_rrd_memory {time.strftime('%Y-%m-%d %H:%M:%S %Z')}, Linux {platform.release()}, "
          f"Python {platform.python_version()}, load {os.getloadavg()[0]:.2f}, {args.seconds:g} s per case")
    for file_batch_s in (telemetry.FILE_BATCH_S, telemetry.DRAIN_PERIOD_S):
        subprocess.run([sys.executable, __file__, "--case", repr(file_batch_s),
                        "--seconds", repr(args.seconds)], check=True)


if __name__ == "__main__":
    main()
