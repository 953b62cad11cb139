"""The Dask worker plugin (imported only with Dask installed): each worker process compiles or
loads the numba kernels once as it joins the cluster, also when its nanny restarts it."""
from __future__ import annotations

from collections.abc import Callable

from distributed.diagnostics.plugin import WorkerPlugin


class WarmKernels(WorkerPlugin):
    def __init__(self, warm: Callable[[bool], None]):
        self.warm = warm

    def setup(self, worker) -> None:
        self.warm(False)        # Dask workers run the kernel unthreaded (executors.py)
