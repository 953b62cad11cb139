"""Benchmark: the default robust tune, `elsd tune --controller C --set robust` (20 agents x 20
iterations; every agent runs each scenario of the set on each plant corner plus the K1-margin
run), wall time of the whole command including start-up.

    python tests/bench_robust_tune.py [--controller stsmc] [--repeats 3]
"""
from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--controller", choices=("stsmc", "pid"), default="stsmc")
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()

    from elsd.tune.robust import DEFAULT_SET, RobustCost
    from plant_emulator.params import load_params

    cost = RobustCost(load_params(), args.controller, DEFAULT_SET)
    runs = 20 * 20 * (len(cost.cases) + 1)
    seconds = sum(c.sig.shape[1] * c.setup.dt for c in cost.cases) + cost.margin_case.sig.shape[1] * cost.margin_case.setup.dt
    walls = []
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.repeats):
            t0 = time.perf_counter()
            subprocess.run([sys.executable, "-m", "elsd.cli", "tune", "--controller", args.controller,
                            "--set", DEFAULT_SET, "--seed", str(i), "--quiet",
                            "--out", os.path.join(tmp, "g.yaml")], check=True, stdout=subprocess.DEVNULL)
            walls.append(time.perf_counter() - t0)
    print(f"elsd tune --controller {args.controller} --set {DEFAULT_SET} ({runs} closed-loop runs, "
          f"{seconds:g} s simulated per agent): wall median {statistics.median(walls):.1f} s, "
          f"all {[round(w, 1) for w in walls]} s, {statistics.median(walls) / runs * 1e3:.2f} ms/run")


if __name__ == "__main__":
    main()
