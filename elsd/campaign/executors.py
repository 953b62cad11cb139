"""Where batches run: `local` (this process, the numba kernel threaded over this machine's
cores) or `dask` (a Dask distributed cluster: `pip install "elsd[dask]"`).

One interface: `executor.map(fn, items)` yields (item, fn(item, parallel)) as results come, keeping
only a bounded number of items in flight (the items may be a lazy iterator of millions), and
`executor.parallel` tells fn whether to thread inside itself. Results do not depend on the
executor: fn is a pure function of its item.

On Dask each worker compiles or loads the numba kernels once, when it joins (a worker plugin,
also on a worker the nanny restarts), never per task. A worker that dies loses its tasks to the
scheduler, which runs them again elsewhere; an item's result is yielded once.
"""
from __future__ import annotations

import os
from collections.abc import Callable, Iterable, Iterator

from elsd.schema import ConfigError

LOOPBACK = "127.0.0.1"
IN_FLIGHT_PER_WORKER = 3        # a worker always has its next batch queued, memory stays bounded


class LocalExecutor:
    name = "local"
    parallel = True

    def __init__(self):
        import numba
        self.workers = numba.get_num_threads()

    def describe(self) -> str:
        return f"local ({self.workers} threads)"

    def map(self, fn: Callable, items: Iterable) -> Iterator:
        for item in items:
            yield item, fn(item, self.parallel)

    def close(self) -> None:
        pass


class DaskExecutor:
    """scheduler: "tcp://HOST:8786" of a running cluster, or local_workers: start a LocalCluster
    of that many single-threaded worker processes on the loopback interface only."""
    name = "dask"
    parallel = False

    def __init__(self, scheduler: str | None = None, local_workers: int | None = None, warm: Callable | None = None):
        try:
            from distributed import Client, LocalCluster
        except ImportError:
            raise ConfigError("the dask executor needs Dask: pip install \"elsd[dask]\"") from None
        self.cluster = None
        if local_workers is not None:
            # scheduler, workers, nannies and the HTTP endpoint all on the loopback interface, free ports
            self.cluster = LocalCluster(n_workers=local_workers, threads_per_worker=1, processes=True,
                                        host=LOOPBACK, scheduler_port=0, dashboard_address=None,
                                        scheduler_kwargs={"dashboard_address": f"{LOOPBACK}:0"})
            self.client = Client(self.cluster)
        else:
            try:
                self.client = Client(scheduler, timeout="10s")
            except OSError as exc:
                raise ConfigError(f"--scheduler {scheduler}: cannot connect: {exc}") from None
        if warm is not None:
            from elsd.campaign.dask_plugin import WarmKernels
            self.client.register_plugin(WarmKernels(warm), name="elsd-warm")
        self.workers = max(1, len(self.client.scheduler_info()["workers"]))
        self.address = self.client.scheduler.address

    def describe(self) -> str:
        where = "LocalCluster" if self.cluster is not None else self.address
        return f"dask ({where}, {self.workers} workers)"

    def map(self, fn: Callable, items: Iterable) -> Iterator:
        from distributed import as_completed

        items = iter(items)
        pending = {}
        done = as_completed()

        def submit() -> bool:
            item = next(items, None)
            if item is None:
                return False
            future = self.client.submit(fn, item, self.parallel, pure=False)
            pending[future.key] = item
            done.add(future)
            return True

        for _ in range(IN_FLIGHT_PER_WORKER * self.workers):
            if not submit():
                break
        try:
            for future in done:
                item = pending.pop(future.key)
                result = future.result()
                future.release()
                submit()
                yield item, result
        finally:
            for future in list(done.futures):
                future.cancel()

    def close(self) -> None:
        self.client.close()
        if self.cluster is not None:
            self.cluster.close()


def make_executor(name: str, scheduler: str | None = None, local_workers: int | None = None,
                  warm: Callable | None = None):
    """The executor a command line names; ConfigError for a contradictory choice."""
    if name == "local":
        if scheduler is not None or local_workers is not None:
            raise ConfigError("--scheduler and --dask-local need --executor dask")
        return LocalExecutor()
    if (scheduler is None) == (local_workers is None):
        raise ConfigError("--executor dask needs one of --scheduler tcp://HOST:8786 or --dask-local N")
    if scheduler is not None and "://" not in scheduler:
        raise ConfigError(f"--scheduler {scheduler}: expected an address like tcp://HOST:8786")
    return DaskExecutor(scheduler, local_workers, warm)


def worker_pids(executor: DaskExecutor) -> dict[str, int]:
    """{worker address: process id} (the fault tests kill one)."""
    return executor.client.run(os.getpid)
