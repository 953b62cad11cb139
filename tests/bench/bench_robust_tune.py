"""Benchmark: the default robust tune as the shipped gain files were made (20 agents x 20
iterations over the robust set: 4 scenarios x 8 plants, 2 guards, the K1-margin test), wall
time of the whole command including start-up.

    python tests/bench/bench_robust_tune.py [--controller stsmc|pid] [--repeats 1]
    python tests/bench/bench_robust_tune.py --survey [--agents 60]

--survey measures the two choices behind the robust cost (docs/model.md, "Robust tuning"): how
many log-uniform random gain vectors of the default box are feasible (why infeasible vectors
are ranked, not +inf), and whether "the K1 x 2 run does not trip" would do as the margin test
(against the margin scan's own test at K1 x 2), with the time each takes.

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


def survey(agents: int) -> None:
    from dataclasses import replace

    import numpy as np

    from elsd.control import ControlOptions
    from elsd.sim.engine import simulate_batch
    from elsd.tune.robust import RobustCost
    from elsd.tune.tuner import tuning_bounds
    from plant_emulator.params import load_params

    params = load_params()
    for controller, compensation, observer, bounds in (
            ("pid", "none", "none", None), ("pid", "motion", "none", None),
            ("stsmc", "none", "none", {"q": (1e-4, 1000.0)}), ("stsmc", "motion", "eso", {"q": (1e-4, 1000.0)})):
        lb, ub = np.log10(tuning_bounds(controller, bounds))
        pack = 10.0 ** (lb + np.random.default_rng(0).random((agents, lb.size)) * (ub - lb))
        cost = RobustCost(params, controller, options=ControlOptions(compensation, observer))
        passed = np.all(np.isfinite(np.vstack([cost.runs(pack), *(
            simulate_batch(c.setup, controller, pack, sig=c.sig).costs for c in cost.guard_cases)])), axis=0)
        label = f"{controller} (compensation {compensation}, observer {observer})"
        # the margin tests on the vectors stable on the nominal plant
        stable = pack[np.isfinite(cost.runs(pack)[0])]
        t0 = time.perf_counter()
        scan = cost.margin_kept(stable)
        t_scan = time.perf_counter() - t0
        m = cost.margin_setup
        doubled = replace(m.on(replace(params, K_d=2.0 * params.K_d)), scenario=m.scenario.with_(duration_s=10.0))
        t0 = time.perf_counter()
        no_trip = np.isfinite(simulate_batch(doubled, controller, stable).costs)
        t_trip = time.perf_counter() - t0
        print(f"{label}: {passed.sum()}/{agents} random vectors pass every run and guard, "
              f"{(passed & cost.margin_kept(pack)).sum()}/{agents} also the margin; of the {len(stable)} stable "
              f"on the nominal 1 Hz run, K1 x 2 stable by the scan's test {scan.sum()} ({t_scan:.2f} s), "
              f"K1 x 2 10 s run untripped {no_trip.sum()} ({t_trip:.2f} s), untripped but unstable "
              f"{(no_trip & ~scan).sum()}, tripped but stable {(~no_trip & scan).sum()}")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--controller", choices=("stsmc", "pid"), default="stsmc")
    ap.add_argument("--repeats", type=int, default=1)
    ap.add_argument("--survey", action="store_true")
    ap.add_argument("--agents", type=int, default=60)
    args = ap.parse_args()
    if args.survey:
        survey(args.agents)
        return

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
