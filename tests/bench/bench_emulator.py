"""Benchmark of the plant emulator in real-time mode: physics cost and memory over a long run.

    python tests/bench/bench_emulator.py --minutes 3

1. Physics cost at the default substep, in-process: time spent in Plant.advance per simulated
   second, the plant advanced in 1 ms chunks (one per SYNC) with friction and limits on.
2. The real process: a hub of the unix bus, `plant-emulator` in real-time mode, and this
   script as a 1 kHz daemon (absolute deadlines, sleep then spin: elsd.rt.PeriodicClock)
   sending ACT_CMD and SYNC every period and reading the three answers. The emulator's RSS is
   sampled from /proc every 10 s; growth is measured from the sample after a 10 s warm-up to
   the last. Its own measured physics cost (advance time / plant time) comes from its JSON
   summary, and its CPU use from /proc/<pid>/stat.

The daemon here is open loop (U_d a 0.05 V sine, the actuator a 0.5 rad 1 Hz sine): the cost
of the physics does not depend on where U_d comes from, and the shipped gains are not stable
with the protocol's one-period delay (see the emulator's report).
"""
from __future__ import annotations

import argparse
import datetime
import json
import math
import os
import platform
import signal
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

import numpy as np

from elsd.bus import open_bus
from elsd.protocol import Receiver, Transmitter, default_protocol
from elsd.rt import PeriodicClock, gc_suspended, prepare_realtime
from plant_emulator.config import load_config
from plant_emulator.model import ALL_EFFECTS, Plant
from plant_emulator.node import Bench

PERIOD_S = 1e-3
RSS_EVERY_S = 10.0
WARM_UP_S = 10.0


def physics_cost_in_process(seconds: float = 20.0) -> float:
    config = load_config()
    plant = Plant(config.params, config.substep_s, ALL_EFFECTS)
    plant.advance(0.0, 0.0, 0.0, 0.0, PERIOD_S)
    n = round(seconds / PERIOD_S)
    spent = 0
    for k in range(n):
        t = k * PERIOD_S
        u = 0.05 * math.sin(2 * math.pi * 2 * t)
        theta = 0.5 * math.sin(2 * math.pi * t)
        omega = 0.5 * 2 * math.pi * math.cos(2 * math.pi * t)
        t0 = time.perf_counter_ns()
        plant.advance(u, theta, omega, 0.0, PERIOD_S)
        spent += time.perf_counter_ns() - t0
    return spent * 1e-9 / seconds


def sync_handling_in_process(cycles: int = 5000) -> dict[str, float]:
    """One SYNC through a real-time Bench: advance to its instant, apply, sample, encode and
    `send` three answers (to a list), in us; ACT_CMD and HEARTBEAT as the daemon sends them."""
    sent: list = []
    bench = Bench(load_config(), sent.append)
    protocol = default_protocol()
    tx = Transmitter(protocol)
    running = protocol.enum("HEARTBEAT", "STATE").RUNNING
    spent = []
    with gc_suspended():
        for k in range(cycles):
            t = (k + 1) * PERIOD_S
            if k % 100 == 0:
                bench.on_frame(tx.encode("HEARTBEAT", {"STATE": running}), t - 3e-4)
            bench.on_frame(tx.encode("ACT_CMD", {"COUNTER": k & 0x0F, "ACT_ENABLE": 1,
                                                 "THETA_A_REF": 0.1, "OMEGA_A_REF": 0.0}), t - 2e-4)
            sync = tx.encode("SYNC", {"CYCLE": k, "DRIVE_MODE": 0, "DRIVE_ENABLE": 1, "U_D": 0.01})
            t0 = time.perf_counter_ns()
            bench.on_frame(sync, t)
            spent.append(time.perf_counter_ns() - t0)
            sent.clear()
    return percentiles(np.array(spent[100:]) * 1e-3)


def percentiles(x: np.ndarray) -> dict[str, float]:
    return {"p50": float(np.percentile(x, 50)), "p99": float(np.percentile(x, 99)),
            "p99.9": float(np.percentile(x, 99.9)), "max": float(x.max())}


def rss_kb(pid: int) -> int:
    with open(f"/proc/{pid}/status") as fh:
        return next(int(line.split()[1]) for line in fh if line.startswith("VmRSS:"))


def cpu_s(pid: int) -> float:
    with open(f"/proc/{pid}/stat") as fh:
        fields = fh.read().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def steal_s() -> float:
    """Time the hypervisor ran something else on this VM's CPUs (/proc/stat "steal")."""
    fields = next(line.split() for line in open("/proc/stat") if line.startswith("cpu "))
    return int(fields[8]) / os.sysconf("SC_CLK_TCK")


def run(minutes: float, priority: int | None) -> dict:
    channel = f"@els-bench-{uuid.uuid4().hex[:8]}"
    workdir = Path(tempfile.mkdtemp(prefix="bench-emulator-"))
    summary_path = workdir / "summary.json"
    hub = subprocess.Popen([sys.executable, "-m", "elsd.bus.hub", "--path", channel],
                           stdout=subprocess.PIPE, text=True)
    assert hub.stdout.readline().strip() == f"ready {channel}"
    if priority is not None:        # the hub carries every frame both ways: the daemon's priority
        try:
            os.sched_setscheduler(hub.pid, os.SCHED_FIFO, os.sched_param(priority))
        except OSError as exc:
            print(f"  warning: hub left at normal scheduling: {exc.strerror}")
    config = workdir / "emulator.yaml"
    config.write_text(f"realtime: {{priority: {'null' if priority is None else priority - 5}}}\n")
    emulator = subprocess.Popen(
        [str(Path(sys.executable).with_name("plant-emulator")), "--config", str(config),
         "--mode", "real-time", "--bus-interface", "unix", "--bus-channel", channel,
         "--summary", str(summary_path)],
        stderr=subprocess.PIPE, text=True)
    emulator.stderr.readline()
    protocol = default_protocol()
    running = protocol.enum("HEARTBEAT", "STATE").RUNNING
    tx, rx = Transmitter(protocol), Receiver(protocol)
    warnings = prepare_realtime(priority, None, lock_memory=False)
    rss: list[tuple[float, int]] = []
    latencies_ns: list[int] = []
    reactions_s: list[float] = []
    echo_rx = Receiver(protocol)         # our own frames, back from the hub with its stamp
    sync_stamps = [math.nan] * 16         # hub stamp of SYNC(k), at k mod 16
    missing = 0
    try:
        with open_bus({"interface": "unix", "channel": channel, "receive_own_messages": True}) as bus, \
                gc_suspended():
            clock = PeriodicClock(PERIOD_S)
            n = round(minutes * 60 / PERIOD_S)
            start = time.monotonic()
            next_rss = 0.0
            cpu_start, steal_start = cpu_s(emulator.pid), steal_s()
            for k in range(n):
                clock.wait_next()
                t = k * PERIOD_S
                if k % 100 == 0:
                    bus.send(tx.encode("HEARTBEAT", {"STATE": running}))
                bus.send(tx.encode("ACT_CMD", {
                    "COUNTER": k & 0x0F, "ACT_ENABLE": 1,
                    "THETA_A_REF": 0.5 * math.sin(2 * math.pi * t),
                    "OMEGA_A_REF": 0.5 * 2 * math.pi * math.cos(2 * math.pi * t)}))
                sent_ns = time.monotonic_ns()
                bus.send(tx.encode("SYNC", {"CYCLE": k & 0xFFFF, "DRIVE_MODE": 0, "DRIVE_ENABLE": 1,
                                            "U_D": 0.05 * math.sin(2 * math.pi * 2 * t)}))
                got = 0
                deadline_ns = sent_ns + int(0.8 * PERIOD_S * 1e9)
                while got < 3:
                    msg = bus.recv(max(0.0, (deadline_ns - time.monotonic_ns()) * 1e-9))
                    if msg is None:
                        break
                    if not msg.is_rx:
                        echo = echo_rx.decode(msg)
                        if echo is not None and echo.name == "SYNC":
                            sync_stamps[echo.counter] = msg.timestamp
                        continue
                    record = rx.decode(msg)
                    if record is not None and record.counter == k & 0x0F:
                        got += 1
                        if record.name == "TORQUE":
                            latencies_ns.append(time.monotonic_ns() - sent_ns)
                            reactions_s.append(msg.timestamp - sync_stamps[k & 0x0F])
                            sync_stamps[k & 0x0F] = math.nan
                missing += 3 - got
                elapsed = time.monotonic() - start
                if elapsed >= next_rss:
                    rss.append((elapsed, rss_kb(emulator.pid)))
                    next_rss += RSS_EVERY_S
            rss.append((time.monotonic() - start, rss_kb(emulator.pid)))
            cpu_used, steal = cpu_s(emulator.pid) - cpu_start, steal_s() - steal_start
            daemon_clock = {"misses": clock.misses, "skipped": clock.skipped}
            wall = time.monotonic() - start
    finally:
        emulator.send_signal(signal.SIGTERM)
        emulator.wait(timeout=30)
        hub.send_signal(signal.SIGTERM)
        hub.wait(timeout=10)
    summary = json.loads(summary_path.read_text())
    base = next(kb for t, kb in rss if t >= WARM_UP_S) if rss[-1][0] >= WARM_UP_S else rss[0][1]
    lat = np.array(latencies_ns) * 1e-3
    reaction = np.array(reactions_s) * 1e6
    reaction = reaction[np.isfinite(reaction)]
    return {
        "warnings": warnings, "cycles": n, "wall_s": wall, "steal_s": steal,
        "daemon_clock": daemon_clock,
        "answers_missing_within_0.8_period": missing,
        "torque_latency_us": percentiles(lat),
        "emulator_reaction_us": percentiles(reaction),
        "emulator_cpu_fraction": cpu_used / wall,
        "emulator_physics_cost": summary["physics"]["cost_fraction_of_real_time"],
        "emulator_advance_calls_per_s": summary["physics"]["advance_calls"] / summary["simulated_s"],
        "emulator_summary": summary,
        "rss_kb": rss, "rss_after_warm_up_kb": base, "rss_end_kb": rss[-1][1],
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--minutes", type=float, default=3.0, help="length of the real-time run")
    parser.add_argument("--priority", type=int, default=None,
                        help="SCHED_FIFO priority of this daemon; the hub gets the same, the emulator 5 less "
                             "(default: normal scheduling for both)")
    args = parser.parse_args()
    print(f"date {datetime.date.today()}, {platform.node()}, {os.cpu_count()} CPUs, "
          f"Python {platform.python_version()}, load average {os.getloadavg()[0]:.2f}")
    substep = load_config().substep_s
    cost = physics_cost_in_process()
    print(f"physics cost in-process, substep {substep * 1e6:g} us, 1 ms chunks: "
          f"{100 * cost:.2f} % of real time ({cost * 1e3:.1f} us per simulated ms)")
    handling = sync_handling_in_process()
    print(f"one SYNC handled in-process (advance, apply, sample, encode + send 3 answers): "
          f"p50 {handling['p50']:.1f} us, p99 {handling['p99']:.1f} us, max {handling['max']:.0f} us")
    r = run(args.minutes, args.priority)
    for warning in r["warnings"]:
        print(f"  warning: {warning}")
    lat = r["torque_latency_us"]
    scheduling = (f"SCHED_FIFO {args.priority} (daemon, hub) / {args.priority - 5} (emulator)"
                  if args.priority else "normal scheduling")
    print(f"real-time run, {scheduling}: {r['cycles']} cycles in {r['wall_s']:.1f} s; answers "
          f"missing within 0.8 period: {r['answers_missing_within_0.8_period']}")
    print(f"  this daemon's clock: {r['daemon_clock']['misses']} overruns, "
          f"{r['daemon_clock']['skipped']} periods skipped; hypervisor steal {r['steal_s']:.2f} s")
    rt = r["emulator_summary"]["real_time"]
    print(f"  emulator: frames older than a period when read {rt['frames_older_than_a_period']}, "
          f"oldest {rt['max_frame_age_s'] * 1e3:.2f} ms")
    print(f"  emulator physics cost (its own measure): {100 * r['emulator_physics_cost']:.2f} % of "
          f"real time, {r['emulator_advance_calls_per_s']:.0f} advance calls per s")
    print(f"  emulator CPU use (whole process): {100 * r['emulator_cpu_fraction']:.1f} % of one CPU")
    print(f"  SYNC sent -> TORQUE received: p50 {lat['p50']:.0f} us, p99 {lat['p99']:.0f} us, "
          f"p99.9 {lat['p99.9']:.0f} us, max {lat['max']:.0f} us")
    re = r["emulator_reaction_us"]
    print(f"  hub stamp of SYNC -> of its TORQUE (the emulator's reaction): p50 {re['p50']:.0f} us, "
          f"p99 {re['p99']:.0f} us, p99.9 {re['p99.9']:.0f} us, max {re['max']:.0f} us")
    growth = r["rss_end_kb"] - r["rss_after_warm_up_kb"]
    print(f"  emulator RSS: {r['rss_after_warm_up_kb']} kB after {WARM_UP_S:g} s, {r['rss_end_kb']} kB "
          f"at {r['wall_s']:.0f} s: growth {growth:+d} kB")
    print(f"  RSS samples (s, kB): {[(round(t), kb) for t, kb in r['rss_kb']]}")
    frames = r["emulator_summary"]["frames"]
    print(f"  emulator frames: received {frames['received']}, dropped {frames['dropped']}, "
          f"drive state at the end {r['emulator_summary']['drive']['final_state']}, "
          f"trips {r['emulator_summary']['drive']['trips']}")


if __name__ == "__main__":
    main()
