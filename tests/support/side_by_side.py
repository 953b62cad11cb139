"""Independent lock-step runs side by side, for the host's slow tests (issue 19, CI time).

A lock-step run on the loopback bus is paced by the daemon's slow motion (x5 .. x10 of a 1 kHz
period: 5-10 ms of wall clock per period; a 4 s run at x5 took ~5 s of CPU for 20 s of wall
clock, the daemon, the emulator, the hub and the recorders together), not by the CPU: runs whose
results do not depend on one another can share the wall clock. Each runs on a private hub (its
own abstract unix socket name), in its own folder and processes, in a thread of the test
process; the lock-step timing contract (the emulator steps once per SYNC, the daemon's answer
window, the stale-sample re-runs of tests/support/rig.py lock_step_run) is each run's own, as
when they ran one after another.

Two at a time (AT_ONCE): measured here at load ~5 (other jobs on the 2 cores), two 4 s runs at
x5 side by side stepped on no stale sample, two 8 s runs on 3 and 1, three 4 s runs on 8, 7 and
4 (answer latency max 3.2-6.5 ms against a 3.5 ms window); each stale run is run again
(lock_step_run), so more at once costs time instead of saving it.

On vcan0 (the QEMU guest) the runs would share one bus and its node ids: there each runs alone.
"""
from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable, Hashable
from concurrent.futures import ThreadPoolExecutor
from typing import TypeVar

from tests.support.buses import BusUnderTest

T = TypeVar("T")
AT_ONCE = 2


def private_hub(bus: BusUnderTest, key: Hashable) -> BusUnderTest:
    """The unix bus on a hub of its own for run `key` (vcan0 is vcan0)."""
    if bus.interface != "unix":
        return bus
    return dataclasses.replace(bus, config={**bus.config, "channel": f"{bus.config['channel']}-{key}"})


def together(runs: dict[Hashable, Callable[[], T]]) -> dict[Hashable, T | BaseException]:
    """Each call of `runs` in a thread, AT_ONCE at a time, in order; {key: its result or what
    it raised} (pytest's skip and fail included: BaseException)."""
    with ThreadPoolExecutor(max_workers=AT_ONCE, thread_name_prefix="side-by-side") as pool:
        futures = {key: pool.submit(run) for key, run in runs.items()}
    return {key: future.exception() or future.result() for key, future in futures.items()}


def outcome(value: T | BaseException) -> T:
    """A result of together(), or what its run raised, raised here."""
    if isinstance(value, BaseException):
        raise value
    return value


def shared_run(cache: dict, keys: Iterable[Hashable], start: Callable[[Hashable, BusUnderTest], T],
               bus: BusUnderTest, key: Hashable) -> T:
    """Run `key`'s result for one of several parametrised tests: the first of them on the unix
    bus starts the runs of every key in `keys` not yet in `cache` (a module-scoped dict)
    together, each on its private hub (start(key, bus)); each test then gets its own run's
    result, or its skip or failure. On any other bus only `key`'s run, alone."""
    if bus.interface != "unix":
        return start(key, bus)
    if key not in cache:
        pending = [k for k in dict.fromkeys([key, *keys]) if k not in cache]
        cache.update(together({k: (lambda k=k: start(k, private_hub(bus, k))) for k in pending}))
    return outcome(cache.pop(key))
