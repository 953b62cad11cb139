"""Benchmark of the real-time shell: wake-up jitter and misses of an almost empty loop.

    python tests/bench/bench_rt.py --rate 1000 --seconds 60
    python tests/bench/bench_rt.py --rate 5000 --seconds 10

Runs the loop twice in one process under the same scheduling: first sleep-then-spin (the
daemon's clock), then plain sleep to the same absolute deadlines (spin_s=0), so the two can
be compared on the same machine state. Run as root for SCHED_FIFO, mlockall and the CPU
latency request (0 us, as the daemon's realtime.cpu_latency_us: idle CPUs poll;
--no-cpu-latency to compare); without root the warnings say what was not applied and the
loop still runs.

Targets the full daemon must meet later: 0 misses, wake-up p99.9 <= 20 us and max <= 200 us
at 1 kHz; 0 misses at 5 kHz for 10 s.
"""

import argparse
import datetime
import os
import platform
import time

from elsd.rt import CpuLatencyRequest, LoopStats, PeriodicClock, gc_suspended, prepare_realtime


def loop_body(x: float) -> float:
    """A few µs of plain float arithmetic, standing in for read -> update -> write."""
    for k in range(20):
        x = 0.999 * x + 1e-3 * k
    return x


LOOP_CPU = 1


def steal_ms(cpu: int) -> float:
    """Time the hypervisor ran something else on our virtual CPU (/proc/stat "steal", in
    USER_HZ ticks). No scheduling inside the guest can prevent these stalls."""
    fields = next(line.split() for line in open("/proc/stat") if line.startswith(f"cpu{cpu} "))
    return int(fields[8]) * 1000 / os.sysconf("SC_CLK_TCK")


def run(rate_hz: float, seconds: float, spin_s: float) -> dict:
    period_s = 1.0 / rate_hz
    clock = PeriodicClock(period_s, spin_s=spin_s)
    stats = LoopStats(period_s)
    x = 0.0
    steal_before_ms = steal_ms(LOOP_CPU)
    with gc_suspended():
        for _ in range(round(rate_hz * seconds)):
            late_ns = clock.wait_next()
            t0_ns = time.monotonic_ns()
            x = loop_body(x)
            stats.record(late_ns, time.monotonic_ns() - t0_ns, clock.skipped_last)
    return stats.summary() | {"steal_ms": steal_ms(LOOP_CPU) - steal_before_ms}


def applied_state() -> str:
    policy = os.sched_getscheduler(0)
    fifo = (
        f"yes (priority {os.sched_getparam(0).sched_priority})"
        if policy == os.SCHED_FIFO
        else "no"
    )
    locked_kb = next(
        line.split()[1] for line in open("/proc/self/status") if line.startswith("VmLck:")
    )
    return (
        f"SCHED_FIFO: {fifo}; affinity: CPUs {sorted(os.sched_getaffinity(0))}; "
        f"mlock: {'yes' if int(locked_kb) > 0 else 'no'} ({locked_kb} kB locked)"
    )


def print_summary(label: str, s: dict) -> None:
    late, comp = s["late_us"], s["compute_us"]
    print(
        f"{label:<17} cycles {s['count']}, misses {s['misses']} "
        f"(overruns {s['overruns']}, skipped {s['skipped']}), "
        f"hypervisor steal on CPU {LOOP_CPU}: {s['steal_ms']:.0f} ms\n"
        f"{'':<17} wake-up late us: p50 {late['p50']:.1f}  p99 {late['p99']:.1f}  "
        f"p99.9 {late['p99.9']:.1f}  max {late['max']:.1f}\n"
        f"{'':<17} compute us:      p50 {comp['p50']:.1f}  p99 {comp['p99']:.1f}  "
        f"p99.9 {comp['p99.9']:.1f}  max {comp['max']:.1f}"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rate", type=float, default=1000.0, help="loop rate in Hz")
    parser.add_argument("--seconds", type=float, default=10.0, help="duration of each mode")
    parser.add_argument("--spin-us", type=float, default=150.0, help="spin margin in µs")
    parser.add_argument("--no-cpu-latency", action="store_true",
                        help="hold no CPU latency request (the daemon holds 0 us by default)")
    args = parser.parse_args()

    print(
        f"{datetime.datetime.now().astimezone().isoformat(timespec='seconds')}  "
        f"Linux {platform.release()}, Python {platform.python_version()}, "
        f"{os.cpu_count()} CPUs, load avg {os.getloadavg()[0]:.2f}"
    )
    latency = CpuLatencyRequest(None if args.no_cpu_latency else 0)
    warnings = prepare_realtime(priority=50, cpu=LOOP_CPU, lock_memory=True)
    for warning in warnings + ([latency.warning] if latency.warning else []):
        print(f"warning: {warning}")
    print(applied_state() + f"; CPU latency request: {'0 us' if latency.held else 'none'}")
    print(f"rate {args.rate:g} Hz, {args.seconds:g} s per mode")
    print_summary(f"sleep+spin {args.spin_us:g}us", run(args.rate, args.seconds, args.spin_us * 1e-6))
    print_summary("plain sleep", run(args.rate, args.seconds, 0.0))


if __name__ == "__main__":
    main()
