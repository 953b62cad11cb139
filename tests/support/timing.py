"""Whether this machine, right now, can hold the real time a test's subject needs.

A test whose subject is wall-clock behaviour (a closed loop run against a real-time emulator,
a latency target) cannot pass on a machine that holds its processes off the CPU, and must not
pass silently there either. It asks `real_time_shortfall` at the point where it would fail; a
reason means: skip with it (the figures measured), None: assert strictly;
`skip_if_the_machine_cannot_hold_real_time` does both.
"""
from __future__ import annotations

import os
import threading
import time

import pytest

PROBE_S = 0.5               # wake-ups on the period's grid: 500 at 1 kHz, 125 at 250 Hz
SHARE_PROBE_S = 0.1         # a busy loop's CPU share
LATE_MAX_FRACTION = 0.5     # of the period: a wake-up this late can cost the loop a sample
CPU_SHARE_MIN = 0.5         # below it the CPUs have more runnable threads than they can run
PROBE_PRIORITY = 50         # the daemon's loop (realtime.priority), where permitted


def real_time_shortfall(period_s: float) -> str | None:
    """None if a thread at the daemon's loop priority (SCHED_FIFO 50 where permitted) woke on
    a grid of period_s, for PROBE_S, never later than LATE_MAX_FRACTION of the period, and a
    busy thread without that priority got at least CPU_SHARE_MIN of a CPU; else the figures,
    as a sentence that says the machine cannot hold real time."""
    late_ns: list[int] = []
    policy: list[str] = []

    def wake_on_the_grid() -> None:
        try:
            os.sched_setscheduler(0, os.SCHED_FIFO, os.sched_param(PROBE_PRIORITY))   # this thread
            policy.append(f"SCHED_FIFO {PROBE_PRIORITY}")
        except (PermissionError, OSError, AttributeError):
            policy.append("SCHED_OTHER")
        period_ns = round(period_s * 1e9)
        deadline = time.monotonic_ns() + period_ns
        for _ in range(max(1, round(PROBE_S / period_s))):
            time.sleep(max(0, deadline - time.monotonic_ns()) * 1e-9)
            late_ns.append(time.monotonic_ns() - deadline)
            deadline += period_ns

    probe = threading.Thread(target=wake_on_the_grid, name="real-time probe")
    probe.start()
    probe.join()
    share = _busy_cpu_share(SHARE_PROBE_S)
    late_ns.sort()
    worst_ms, p99_ms = late_ns[-1] * 1e-6, late_ns[int(0.99 * (len(late_ns) - 1))] * 1e-6
    figures = (f"{len(late_ns)} wake-ups every {period_s * 1e3:g} ms under {policy[0]}: late by "
               f"p99 {p99_ms:.3f} ms, max {worst_ms:.3f} ms (limit {LATE_MAX_FRACTION * period_s * 1e3:g} ms); "
               f"a busy thread got {share:.0%} of a CPU (limit {CPU_SHARE_MIN:.0%}); "
               f"load average {os.getloadavg()[0]:.1f} on {os.cpu_count()} CPUs")
    if worst_ms * 1e-3 > LATE_MAX_FRACTION * period_s or share < CPU_SHARE_MIN:
        return f"the machine cannot hold real time: {figures}"
    return None


def skip_if_the_machine_cannot_hold_real_time(period_s: float, spoilt: list[str]) -> None:
    """Every attempt of a test was spoilt by what a loaded machine does to real time (late
    answers, skipped periods, a timeout: `spoilt` says how, with its figures): a skip with
    those and the probe's figures if the machine cannot hold real time now; else nothing, and
    the test's own assertions judge what it saw."""
    shortfall = real_time_shortfall(period_s)
    if shortfall is not None:       # named: the skip's location (-rs) is this line, not the test
        test = os.environ.get("PYTEST_CURRENT_TEST", "").split(" ")[0]
        pytest.skip(f"{test}: {shortfall}; the test's runs: {'; '.join(spoilt)}")


def lost_periods(summary: dict) -> int:
    """RUNNING periods the controller did not step on a fresh sample: its answers not all in
    within the window (it stepped on the previous one), or skipped by a clock woken late. The
    offline engine has none, so its IAE is comparable only without them (docs/performance.md:
    the host's stalls, not the daemon's work, cause them)."""
    return sum(run_lost_periods(run) for run in summary["runs"])


def run_lost_periods(run: dict) -> int:
    """lost_periods of one run of summary.json's "runs"."""
    return run["loop"]["answers_missing"] + run["loop"]["skipped"]


def _busy_cpu_share(seconds: float) -> float:
    """CPU time over wall time of this thread spinning for `seconds`: ~1 on a machine with a
    CPU to spare, 1/n with n runnable threads per CPU."""
    wall0, cpu0 = time.monotonic_ns(), time.thread_time_ns()
    end = wall0 + round(seconds * 1e9)
    while time.monotonic_ns() < end:
        pass
    return (time.thread_time_ns() - cpu0) / (time.monotonic_ns() - wall0)
