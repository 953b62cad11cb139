"""Behaviour of the real-time shell (elsd.rt). None of these assert on wall-clock latency, so
they hold on a loaded shared machine; latency is measured by tests/bench/bench_rt.py."""

import errno
import gc
import os
import random
import sys
import time

import numpy as np
import pytest

from elsd import rt


class FakeTime:
    """Stands in for the `time` module inside elsd.rt: monotonic_ns advances a little on
    every read (so the spin loop ends) and sleep advances by the request plus a seeded
    random oversleep, like a kernel wake-up that is late."""

    def __init__(self, read_cost_ns=1_000, max_oversleep_ns=100_000, seed=1):
        self.now_ns = 10**12
        self.read_cost_ns = read_cost_ns
        self.max_oversleep_ns = max_oversleep_ns
        self.rng = random.Random(seed)

    def monotonic_ns(self):
        self.now_ns += self.read_cost_ns
        return self.now_ns

    def sleep(self, seconds):
        self.now_ns += round(seconds * 1e9) + self.rng.randrange(self.max_oversleep_ns + 1)

    def advance(self, ns):
        self.now_ns += ns


@pytest.fixture
def fake_time(monkeypatch):
    fake = FakeTime()
    monkeypatch.setattr(rt, "time", fake)
    return fake


# --- PeriodicClock -------------------------------------------------------------------------


def test_deadlines_stay_exact_multiples_of_the_period_from_the_anchor(fake_time):
    clock = rt.PeriodicClock(200e-6)
    for _ in range(5_000):
        late_ns = clock.wait_next()
        assert 0 <= late_ns < clock.period_ns
        assert clock.next_deadline_ns == clock.anchor_ns + clock.cycle * clock.period_ns
    # Oversleeps of up to 100 µs every cycle never exceed the spin margin of 150 µs, so no
    # cycle was skipped and the grid is exactly where 5,001 periods put it.
    assert clock.misses == 0
    assert clock.next_deadline_ns == clock.anchor_ns + 5_001 * clock.period_ns


def test_spinning_wakes_at_the_deadline_despite_a_late_sleep(fake_time):
    clock = rt.PeriodicClock(1e-3, spin_s=150e-6)
    lateness = [clock.wait_next() for _ in range(1000)]
    # Each wake is late by less than one monotonic_ns read, whatever the oversleep was.
    assert max(lateness) < fake_time.read_cost_ns


def test_plain_sleep_wakes_as_late_as_the_sleep_overshoots(fake_time):
    clock = rt.PeriodicClock(1e-3, spin_s=0)
    lateness = [clock.wait_next() for _ in range(1000)]
    assert max(lateness) > 50_000


def test_a_cycle_late_by_less_than_a_period_runs_at_once_without_skipping(fake_time):
    clock = rt.PeriodicClock(1e-3)
    clock.wait_next()
    fake_time.advance(1_500_000)  # compute ran 1.5 periods: the next deadline is 0.5 P ago
    late_ns = clock.wait_next()
    assert 400_000 < late_ns < 600_000
    assert clock.skipped_last == 0 and clock.misses == 0


def test_an_overrun_of_several_periods_skips_the_missed_cycles_onto_the_same_grid(fake_time):
    clock = rt.PeriodicClock(1e-3)
    clock.wait_next()
    cycle_before = clock.cycle
    fake_time.advance(3_000_000 + 10_000)  # compute ran 3 periods and a bit
    decided_at_ns = fake_time.now_ns
    clock.wait_next()
    assert clock.misses == 1
    assert clock.skipped_last == clock.skipped == 3
    woke_for_ns = clock.next_deadline_ns - clock.period_ns
    assert woke_for_ns > decided_at_ns
    assert (woke_for_ns - clock.anchor_ns) % clock.period_ns == 0
    assert clock.cycle == cycle_before + 3 + 1


def test_a_real_overrun_counts_a_miss_and_the_next_deadline_is_on_the_grid_in_the_future():
    clock = rt.PeriodicClock(5e-3)
    clock.wait_next()
    time.sleep(3 * 5e-3)  # a compute that took three periods
    slept_until_ns = time.monotonic_ns()
    clock.wait_next()
    assert clock.misses == 1
    assert clock.skipped_last >= 3  # more only if the machine delayed this test further
    woke_for_ns = clock.next_deadline_ns - clock.period_ns
    assert woke_for_ns > slept_until_ns
    assert clock.next_deadline_ns == clock.anchor_ns + clock.cycle * clock.period_ns


def test_a_real_clock_keeps_its_deadlines_on_the_grid():
    clock = rt.PeriodicClock(1e-3)
    for _ in range(20):
        clock.wait_next()
        assert (clock.next_deadline_ns - clock.anchor_ns) % clock.period_ns == 0
    assert clock.cycle == 21 + clock.skipped


@pytest.mark.parametrize("period_s", [100e-6, 0.2])
def test_a_period_outside_5khz_to_10hz_is_rejected_naming_the_range(period_s):
    """The clock's range is wall clock: the daemon's 200 Hz in slow motion x20 ticks at 10 Hz."""
    with pytest.raises(ValueError, match=r"period_s=.*0\.0002\.\.0\.1"):
        rt.PeriodicClock(period_s)


def test_a_spin_as_long_as_the_period_is_rejected():
    with pytest.raises(ValueError, match="spin_s"):
        rt.PeriodicClock(200e-6, spin_s=200e-6)


# --- LoopStats -----------------------------------------------------------------------------


def test_percentiles_match_numpy_nearest_rank_within_one_bin():
    rng = np.random.default_rng(7)
    late = rng.integers(0, 3_000_000, 12_345)
    compute = rng.integers(1_000, 400_000, 12_345)
    stats = rt.LoopStats(5e-3)
    for a, b in zip(late.tolist(), compute.tolist()):
        stats.record(a, b)
    summary = stats.summary()
    for key, data in (("late_us", late), ("compute_us", compute)):
        for name, q in (("p50", 50), ("p99", 99), ("p99.9", 99.9)):
            exact_us = np.percentile(data, q, method="inverted_cdf") / 1e3
            assert 0 <= summary[key][name] - exact_us <= 0.1, (key, name)
        assert summary[key]["max"] == data.max() / 1e3
    assert summary["count"] == 12_345


def test_percentiles_stay_valid_far_beyond_any_buffer_size():
    stats = rt.LoopStats(1e-3)
    for i in range(200_000):
        stats.record(1_000 if i % 1000 else 50_000, 2_000)  # 0.1 % of wakes are 50 µs late
    summary = stats.summary()
    assert summary["late_us"]["p99"] == pytest.approx(1.1)
    assert summary["late_us"]["p99.9"] == pytest.approx(1.1)
    assert summary["late_us"]["max"] == 50.0
    assert summary["count"] == 200_000


def test_a_slow_motion_period_widens_the_bins_and_keeps_its_percentiles():
    """40 ms of wall clock per period (250 Hz in slow motion x10): 80 ms in 800 ns bins."""
    stats = rt.LoopStats(40e-3)
    for i in range(1000):
        stats.record(1_000_000, 30_000_000 if i % 2 else 20_000_000)
    summary = stats.summary()
    assert 20_000 <= summary["compute_us"]["p50"] <= 20_000.8
    assert summary["compute_us"]["p99"] == summary["compute_us"]["max"] == 30_000.0
    assert 1_000 <= summary["late_us"]["p50"] <= 1_000.8


def test_a_percentile_beyond_the_histogram_range_is_reported_as_the_exact_max():
    stats = rt.LoopStats(5e-3)
    for _ in range(10):
        stats.record(100, 25_000_000)  # 25 ms compute, beyond the 10 ms range
    assert stats.summary()["compute_us"]["p50"] == 25_000.0


def test_misses_count_cycles_ending_after_the_next_deadline_and_skipped_cycles():
    stats = rt.LoopStats(1e-3)
    stats.record(10_000, 900_000)  # ends at 0.91 ms: in time
    stats.record(200_000, 900_000)  # ends at 1.1 ms: after the next deadline
    stats.record(100, 5_000, skipped=3)
    summary = stats.summary()
    assert (summary["overruns"], summary["skipped"], summary["misses"]) == (1, 3, 4)


def test_an_empty_summary_has_no_numbers():
    summary = rt.LoopStats(1e-3).summary()
    assert summary["count"] == 0 and np.isnan(summary["late_us"]["p99"])


# --- prepare_realtime ----------------------------------------------------------------------


def test_nothing_requested_does_nothing_and_warns_nothing():
    assert rt.prepare_realtime(priority=None, cpu=None, lock_memory=False) == []


def test_sched_fifo_permission_denied_is_a_warning_not_an_error(monkeypatch):
    def refuse(*_):
        raise PermissionError(errno.EPERM, "Operation not permitted")

    monkeypatch.setattr(os, "sched_setscheduler", refuse)
    warnings = rt.prepare_realtime(priority=50, cpu=None, lock_memory=False)
    assert len(warnings) == 1
    assert "SCHED_FIFO priority 50" in warnings[0] and "EPERM" in warnings[0]


def test_a_cpu_that_does_not_exist_is_a_warning_naming_the_cpus_there_are():
    before = os.sched_getaffinity(0)
    warnings = rt.prepare_realtime(priority=None, cpu=4095, lock_memory=False)
    assert len(warnings) == 1
    assert "CPU affinity {4095}" in warnings[0] and "EINVAL" in warnings[0]
    assert os.sched_getaffinity(0) == before


def test_mlockall_failure_is_a_warning_not_an_error(monkeypatch):
    def refuse(_flags):
        raise OSError(errno.ENOMEM, os.strerror(errno.ENOMEM))

    monkeypatch.setattr(rt, "_mlockall", refuse)
    warnings = rt.prepare_realtime(priority=None, cpu=None, lock_memory=True)
    assert len(warnings) == 1 and "mlockall" in warnings[0] and "ENOMEM" in warnings[0]


# --- gc_suspended --------------------------------------------------------------------------


def test_gc_is_frozen_and_off_inside_and_back_on_after():
    assert gc.isenabled()
    with rt.gc_suspended():
        assert not gc.isenabled()
        assert gc.get_freeze_count() > 0
    assert gc.isenabled()
    assert gc.get_freeze_count() == 0


def test_gc_is_restored_when_the_loop_raises():
    with pytest.raises(RuntimeError), rt.gc_suspended():
        raise RuntimeError("loop fault")
    assert gc.isenabled() and gc.get_freeze_count() == 0


def test_gc_left_off_by_the_caller_stays_off_after():
    gc.disable()
    try:
        with rt.gc_suspended():
            pass
        assert not gc.isenabled()
    finally:
        gc.enable()


# --- CpuLatencyRequest ---------------------------------------------------------------------


def test_a_cpu_latency_request_writes_the_s32_and_holds_it_until_released(tmp_path):
    target = tmp_path / "cpu_dma_latency"
    target.write_bytes(b"")
    request = rt.CpuLatencyRequest(25, path=str(target))
    assert request.held and request.warning is None
    assert int.from_bytes(target.read_bytes(), sys.byteorder, signed=True) == 25
    request.release()
    assert not request.held
    request.release()                     # twice is harmless


def test_a_cpu_latency_request_that_cannot_open_is_a_warning_naming_the_file(tmp_path):
    missing = tmp_path / "no" / "cpu_dma_latency"
    request = rt.CpuLatencyRequest(0, path=str(missing))
    assert not request.held
    assert str(missing) in request.warning and "ENOENT" in request.warning


def test_no_cpu_latency_request_opens_nothing(tmp_path):
    request = rt.CpuLatencyRequest(None, path=str(tmp_path / "absent"))
    assert not request.held and request.warning is None
