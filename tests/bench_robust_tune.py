"""Benchmark: the default robust tune as the shipped gain files were made (20 agents x 20
iterations over the robust set: 4 scenarios x 8 plants, 2 guards, the K1-margin test), wall
time of the whole command including start-up.

    python tests/bench_robust_tune.py [--controller stsmc|pid] [--repeats 1]

One repeat takes minutes on the shared 2-core machine; the runs after a vector's first trip are
skipped, so the time depends on how much of the pack is feasible.
"""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time

# the commands that made elsd/data/gains/{stsmc_gwo,pid_gwo}.yaml (with --seed 1)
SHIPPED = {
    "stsmc": ["--controller", "stsmc", "--set", "robust", "--compensation", "motion", "--observer", "eso",
              "--bounds", "q=0.0001:1000"],
    "pid": ["--controller", "pid", "--set", "robust", "--compensation", "motion"],
}


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--controller", choices=("stsmc", "pid"), default="stsmc")
    ap.add_argument("--repeats", type=int, default=1)
    args = ap.parse_args()

    from elsd.tune.robust import DEFAULT_SET, RobustCost
    from plant_emulator.params import load_params

    argv = ["tune", *SHIPPED[args.controller]]
    cost = RobustCost(load_params(), args.controller, DEFAULT_SET)
    simulated = sum(c.sig.shape[1] * c.setup.dt for c in (*cost.cases, *cost.guard_cases))
    walls = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.repeats):
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "elsd.cli", *argv, "--seed", str(1 + i), "--quiet",
                            "--out", os.path.join(tmp, "g.yaml")], check=True, stdout=subprocess.DEVNULL)
            walls.append(time.perf_counter() - t0)
    print(f"elsd {' '.join(argv)} --seed 1..: {len(cost.cases)} runs + {len(cost.guard_cases)} guards "
          f"({simulated:g} s simulated) per agent, 400 agents; wall median {statistics.median(walls):.1f} s, "
          f"all {[round(w, 1) for w in walls]} s; load average {os.getloadavg()[0]:.1f}")


if __name__ == "__main__":
    main()
