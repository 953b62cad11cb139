"""The control loop's own work per RUNNING period, through the drive adapter, one process.

    python tests/bench/bench_loop_step.py [--periods 5000] [--repeats 10]

`ControlLoop.step` against an in-process DBC bench that answers every SYNC at once (no bus, no
codec: the loop, the supervisor, drive_output's sequencer, the adapter's lifecycle and the
controller kernel only), on a flat profile. Prints the median, min and max of the per-step
time over the repeats, and the memory tracemalloc sees the steps keep (the hot path allocates
nothing it need not). Compare two trees by running it with each on PYTHONPATH.
"""
from __future__ import annotations

import argparse
import statistics
import time
import sys
import tracemalloc
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))     # `tests` as a package

from elsd.daemon.state import State  # noqa: E402
from tests.support.instant_bench import InstantBench, instant_loop  # noqa: E402


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--periods", type=int, default=5000)
    ap.add_argument("--repeats", type=int, default=10)
    args = ap.parse_args()
    loop, _ = instant_loop(InstantBench(), 2000 + args.periods * (args.repeats + 1))
    k = 1
    while k < 2000:                              # ARMED, then warm
        loop.step(k, 0)
        k += 1
    assert loop.state is State.RUNNING
    per_step = []
    for _ in range(args.repeats):
        start = time.perf_counter_ns()
        for _ in range(args.periods):
            loop.step(k, 0)
            k += 1
        per_step.append((time.perf_counter_ns() - start) / args.periods / 1e3)
    tracemalloc.start()
    before, _ = tracemalloc.get_traced_memory()
    for _ in range(args.periods):
        loop.step(k, 0)
        k += 1
    after, peak = tracemalloc.get_traced_memory()
    tracemalloc.stop()
    assert loop.state is State.RUNNING
    print(f"step: median {statistics.median(per_step):.2f} us, min {min(per_step):.2f}, "
          f"max {max(per_step):.2f} ({args.repeats} x {args.periods} RUNNING periods); "
          f"kept {after - before} B, peak {peak - before} B over {args.periods} periods")


if __name__ == "__main__":
    main()
