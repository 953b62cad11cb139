"""Benchmark: `elsd tune --controller stsmc --method gwo` with the default budget (20 agents x
20 iterations = 400 closed-loop runs of 10 s at 1 kHz control, plant substepped at 10 kHz), and
the speed of the fast engine against the plain reference loop, measured in one run.

    python tests/bench/bench_tune.py [--repeats 3]
"""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time

import numpy as np


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()

    from elsd.sim.engine import SimSetup, simulate_batch, simulate_reference
    from elsd.scenario import get_scenario
    from plant_emulator.params import load_params

    walls = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.repeats):
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "elsd.cli", "tune", "--controller", "stsmc",
                            "--method", "gwo", "--seed", str(i), "--quiet",
                            "--out", os.path.join(tmp, "g.yaml")], check=True, stdout=subprocess.DEVNULL)
            walls.append(time.perf_counter() - t0)
    print(f"elsd tune --controller stsmc --method gwo (400 runs x 10 s): wall "
          f"median {statistics.median(walls):.2f} s, all {[round(w, 2) for w in walls]} s "
          f"(first includes numba cache load)")

    setup = SimSetup(get_scenario("rated-sine-1hz"), load_params())
    gains = np.array([[500.0, 0.004, 20.0]])
    sig = setup.signals()
    simulate_batch(setup, "stsmc", gains, sig=sig)            # warm
    batch = np.repeat(gains, 20, axis=0)
    fast = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        simulate_batch(setup, "stsmc", batch, sig=sig)
        fast.append((time.perf_counter() - t0) / batch.shape[0])
    ref = []
    for _ in range(args.repeats):
        t0 = time.perf_counter()
        simulate_reference(setup, "stsmc", gains[0])
        ref.append(time.perf_counter() - t0)
    f, r = statistics.median(fast), statistics.median(ref)
    print(f"one 10 s closed-loop run: fast engine (batch of 20, 2 threads) {f * 1e3:.2f} ms/run, "
          f"reference loop {r * 1e3:.1f} ms/run, ratio {r / f:.0f}x (medians of {args.repeats})")


if __name__ == "__main__":
    main()
