"""Benchmark: the robust tune as the shipped gain files were made (20 agents x 20 iterations over
the set robust-margin: 4 scenarios x 8 plants, 2 guards, the K1 margin x 3 on 6 rated scenarios,
the result's 144 stability runs), wall
time of the whole command including start-up, and the machine's load average before and after
(a figure measured on a loaded machine is not the idle one: say which).

    python tests/bench/bench_robust_tune.py [--controller stsmc|pid] [--repeats 1] [--set robust|robust-joint]
    (default: the README's main job, `elsd tune --controller stsmc --set robust-margin ... --filter none`)
    python tests/bench/bench_robust_tune.py --survey [--agents 60]

--set robust-joint times the same command on issue 19's joint set (4 scenarios x 32 plants: the
single corners, the 16 joint +-30 % corners, 8 Monte Carlo plants; the margin on every rated
scenario). Both tunes run with the leader screen (elsd/tune/robust.py LeaderScreen): the runs and
margin tests of vectors that cannot lead are not made, with the same result.

--survey measures the two choices behind the robust cost (docs/model.md, "Robust tuning"): how
many log-uniform random gain vectors of the default box are feasible (why infeasible vectors
are ranked, not +inf), and whether "the K1 x 2 run does not trip" would do as the margin test
(against the margin scan's own test at K1 x 2), with the time each takes.

Measured 2026-12-24 (issue 19, 2 cores): the README's main job (stsmc, --set robust, seed 1)
77.8 s wall with the leader screen at load average 0.6 before / 1.9 after (the tune's own two
threads), 56,420 s simulated in the runs and 50 margin tests; without the screen 120.6 s at load
1.8 / 2.7, 81,920 s and 174 tests; the same gain file. --set robust-joint (seed 1): no feasible
vector in 20 x 20 (exit 2), 24 min 35 s wall, 520 s CPU at load 5.8-9.2: not within 90 s.

Measured 2026-12-24 15:13-15:25 (issue 19, helper SPEED, 2 cores shared with the other helpers
and the lead: none of these is the idle figure), `--set robust-margin --filter none` (the job that
makes elsd/data/gains/stsmc_gwo.yaml, the same file and history before and after), back to
back: before (main b096580) 79.8 s wall / 93.6 s CPU at load 3.4 -> 3.2, 87.8 s / 103.2 s at
1.7 -> 2.9, 57.7 s / 100.4 s at 2.5 -> 2.2; after (the waves, the batched margin tests, the
cheapest-to-fail order) 82.4 s / 93.1 s at 3.2 -> 3.2, 59.3 s / 102.1 s at 3.0 -> 2.6,
88.1 s / 95.5 s at 2.2 -> 3.0. The work, which the load does not change: 68,030 s simulated
before, 44,010 s after; with one thread (NUMBA_NUM_THREADS=1, both at once, load 2.2-3.4) 139.45 s
user CPU before, 89.18 s after, against 86.16 s (before) / 49.81 s (after) for the README's current
`--set robust` job (docs/measurements/issue19-speed.md). CPU seconds with two threads count
OpenMP's spinning threads, which rise with the load.

Measured 2026-12-24 15:56-16:00 UTC (the lead, nothing else running, the tree with the result's
144 stability runs on the joint +-20 % corners and the Monte Carlo plants): `--set robust-margin
--filter none --repeats 3` (seeds 1, 2, 3) wall median 54.5 s (58.0, 51.3, 54.5 s), CPU median
102.0 s, load average 1.4 before / 1.8 after (the tune's own two threads); one run of seed 1 before
it 58.8 s (load 0.4 before); issue 11's `--set robust` job 30.3 s right after.

One repeat takes minutes on the shared 2-core machine; the runs after a vector's first trip are
skipped, so the time depends on how much of the pack is feasible.
"""
from __future__ import annotations

import argparse
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time

# the commands that made elsd/data/gains/{stsmc_gwo,pid_gwo}.yaml (with --seed 1; the first is the
# README's main job), and those of issue 11's files (tests/data/gains/*_issue11.yaml, --set robust)
SHIPPED = {
    "stsmc": ["--controller", "stsmc", "--set", "robust-margin", "--compensation", "motion", "--observer", "eso",
              "--filter", "none"],
    "pid": ["--controller", "pid", "--set", "robust-margin", "--compensation", "motion", "--observer", "eso",
            "--filter", "none", "--law-option", "reference_feedforward=1"],
}
ISSUE_11 = {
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
    ap.add_argument("--set", dest="scenario_set", default="robust-margin",
                    help="the tune's set (default: the README's, robust-margin; robust: issue 11's command)")
    ap.add_argument("--filter", default=None, help="the torque-rate filter (elsd tune --filter; default: the "
                    "command's, none for robust-margin, svf for robust)")
    args = ap.parse_args()
    if args.survey:
        survey(args.agents)
        return

    from elsd.tune.robust import RobustCost
    from plant_emulator.params import load_params

    argv = ["tune", *(ISSUE_11 if args.scenario_set == "robust" else SHIPPED)[args.controller]]
    argv[argv.index("--set") + 1] = args.scenario_set
    if args.filter is not None:
        argv = [*argv[:argv.index("--filter")], *argv[argv.index("--filter") + 2:]] if "--filter" in argv else argv
        argv += ["--filter", args.filter]
    cost = RobustCost(load_params(), args.controller, args.scenario_set)
    simulated = sum(c.sig.shape[1] * c.setup.dt for c in (*cost.cases, *cost.guard_cases))
    walls, cpus = [], []
    load_before = os.getloadavg()[0]
    with tempfile.TemporaryDirectory() as tmp:
        for i in range(args.repeats):
            t0, c0 = time.perf_counter(), resource.getrusage(resource.RUSAGE_CHILDREN)
            done = subprocess.run([sys.executable, "-m", "elsd.cli", *argv, "--seed", str(1 + i), "--quiet",
                                   "--out", os.path.join(tmp, "g.yaml")], stdout=subprocess.DEVNULL,
                                  stderr=subprocess.PIPE, text=True)
            walls.append(time.perf_counter() - t0)
            c1 = resource.getrusage(resource.RUSAGE_CHILDREN)
            cpus.append(c1.ru_utime + c1.ru_stime - c0.ru_utime - c0.ru_stime)
            if done.returncode != 0:        # e.g. no feasible vector on the joint set: timed, said
                print(f"seed {1 + i}: exit {done.returncode}: {done.stderr.strip()}")
    print(f"elsd {' '.join(argv)} --seed 1..: {len(cost.cases)} runs + {len(cost.guard_cases)} guards "
          f"({simulated:g} s simulated) per agent, 400 agents, {len(cost.margin_setups)} margin scenario(s); "
          f"wall median {statistics.median(walls):.1f} s, all {[round(w, 1) for w in walls]} s; "
          f"CPU (user + system) median {statistics.median(cpus):.1f} s; "
          f"load average {load_before:.1f} before, {os.getloadavg()[0]:.1f} after, {os.cpu_count()} cores")


if __name__ == "__main__":
    main()
