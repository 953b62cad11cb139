"""Benchmark: a 10,000-run campaign (10 s runs at 1 kHz, rated sines, Monte Carlo +-30 % on J_d,
K_s, K_d) on the local executor and on a LocalCluster of 2 workers in the same run; the RSS of
the campaign process as the runs go; Dask's cost per task (empty tasks) for the estimate of
docs/campaigns.md. Targets (issue 13): local <= 60 s, LocalCluster(2) within 1.3x of local,
RSS not growing with the runs.

    python tests/bench/bench_campaign.py [--samples 2500]     # 2 controllers x 2 scenarios x samples
"""
from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
import time
from pathlib import Path

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from elsd.campaign import run_campaign  # noqa: E402
from elsd.campaign.executors import DaskExecutor, LocalExecutor  # noqa: E402
from elsd.campaign.runs import batch_runs, warm  # noqa: E402
from elsd.campaign.spec import load_spec  # noqa: E402

SPEC = """\
schema: els-campaign/1
controllers: [{{shipped: stsmc_gwo}}, {{shipped: pid_zn}}]
scenarios: [rated-sine-1hz, rated-sine-10hz]
plant:
  monte_carlo:
    samples: {samples}
    seed: 13
    parameters:
      J_d: {{distribution: uniform, low: 0.0024521, high: 0.0045539}}
      K_s: {{distribution: uniform, low: 700.0, high: 1300.0}}
      K_d: {{distribution: uniform, low: 14.0, high: 26.0}}
"""


def rss_mb() -> float:
    for line in Path("/proc/self/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def timed(spec, out: Path, executor) -> tuple[float, float, list[tuple[int, float]]]:
    """(wall, this process's CPU time, [(runs done, RSS MB)])."""
    done, samples = [0], []

    def progress(runs):
        done[0] += runs
        samples.append((done[0], rss_mb()))
    t0, c0 = time.perf_counter(), time.process_time()
    run_campaign(spec, out, executor, progress=progress)
    return time.perf_counter() - t0, time.process_time() - c0, samples


def task_overhead(executor: DaskExecutor, n: int = 400) -> float:
    """Wall per empty task through the executor's own map (submit, schedule, gather)."""
    t0 = time.perf_counter()
    for _ in executor.map(_nothing, range(n)):
        pass
    return (time.perf_counter() - t0) / n


def _nothing(item, parallel):
    return item


def client_cost(spec, folder: Path, n_batches: int = 10) -> tuple[float, float]:
    """The client's CPU per run (what does not spread over workers): building the tasks, and
    turning a batch's results into rows and writing its part."""
    from elsd.campaign import _write_atomic, batch_table
    from elsd.campaign.runs import batches, make_task, run_task
    import pyarrow.parquet as pq

    cut = batches(spec)[:n_batches]
    runs = sum(n for _, n in cut)
    c0 = time.process_time()
    tasks = [make_task(spec, b, first, n) for b, (first, n) in enumerate(cut)]
    c1 = time.process_time()
    result = run_task(tasks[0], True)
    c2 = time.process_time()
    for task in tasks:
        table = batch_table(spec, task.first_run, result)
        _write_atomic(folder / f"part-{task.batch}.parquet", lambda p: pq.write_table(table, p))
    return (c1 - c0) / runs, (time.process_time() - c2) / runs


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--samples", type=int, default=2500)
    args = ap.parse_args()
    tmp = Path(tempfile.mkdtemp(prefix="bench-campaign-"))
    try:
        (tmp / "spec.yaml").write_text(SPEC.format(samples=args.samples))
        spec = load_spec(tmp / "spec.yaml")
        print(f"{spec.n_runs} runs of 10 s at 1 kHz, {batch_runs(spec)} runs a batch")
        local = LocalExecutor()
        warm(True)
        tasks, rows = client_cost(spec, tmp)
        print(f"client CPU per run: tasks {1e3 * tasks:.3f} ms, rows and part {1e3 * rows:.3f} ms")
        wall_local, cpu_local, rss = timed(spec, tmp / "local", local)
        quarter = next(r for n, r in rss if n >= spec.n_runs // 4)
        print(f"local ({local.workers} threads): wall {wall_local:.1f} s, {1e3 * wall_local / spec.n_runs:.2f} ms/run, "
              f"CPU {1e3 * cpu_local / spec.n_runs:.2f} core-ms/run; "
              f"RSS {quarter:.0f} MB at {spec.n_runs // 4} runs, {rss[-1][1]:.0f} MB at {spec.n_runs} "
              f"(max {max(r for _, r in rss):.0f} MB)")
        t0 = time.perf_counter()
        dask = DaskExecutor(local_workers=2, warm=warm)
        start = time.perf_counter() - t0
        try:
            per_task = task_overhead(dask)
            wall_dask, cpu_client, _ = timed(spec, tmp / "dask", dask)
        finally:
            dask.close()
        same = (tmp / "local" / "runs.parquet").read_bytes() == (tmp / "dask" / "runs.parquet").read_bytes()
        print(f"LocalCluster(2 workers): start {start:.1f} s, wall {wall_dask:.1f} s, ratio to local "
              f"{wall_dask / wall_local:.2f}; client CPU {1e3 * cpu_client / spec.n_runs:.3f} ms/run; "
              f"empty task through the executor {1e3 * per_task:.2f} ms; tables bit-identical: {same}")
    finally:
        shutil.rmtree(tmp, ignore_errors=True)


if __name__ == "__main__":
    main()
