"""The distributed engine batches run on: Dask distributed, on a local cluster started in this
process (worker processes, one thread each) or on a running scheduler given its address.

Chosen over Ray by measurement on this project's 2-core machine (docs/batch.md): installed, Dask
distributed takes 44 MB and Ray 266 MB; a 2-process local cluster starts in 0.4–1.3 s against
Ray's 2.3–3.9 s. Ray's tasks are lighter (a no-op's round trip 3 against 11 ms; 1.0–1.2 against
2.2–2.9 ms a task when many are in flight), but a batch keeps many in flight, and 2–3 ms is about
5 % of a 10 km plan (≈ 50 ms) and below 1 % of a 100 km one (≈ 400 ms).

Runs the same job function as the service's solver processes (`service.worker.run`), so a
batch's plans are the ones /plan answers. Imports no web framework: its workers import only
`service.worker` and the solver.
"""

from __future__ import annotations

import os
import time
from collections.abc import Callable, Generator, Sequence
from dataclasses import dataclass
from typing import Any, TypeVar

from service import worker

J = TypeVar("J")
SINGLE_THREADED = {
    "OMP_NUM_THREADS": "1",
    "OPENBLAS_NUM_THREADS": "1",
    "MKL_NUM_THREADS": "1",
    "VECLIB_MAXIMUM_THREADS": "1",
}
"""Each worker is one process solving one plan at a time: BLAS threads would share its core."""
CONNECT_TIMEOUT_S = 10.0


class EngineUnavailable(Exception):
    """The engine cannot be used: not installed, or its scheduler not reachable."""


def warm_worker() -> int:
    """A worker's start: the planner imported and the bounds of the warm modes cached; its pid."""
    worker.warm_bounds()
    return os.getpid()


@dataclass(frozen=True)
class Outcome:
    """What one task gave: its index in the batch, the job's result, or the engine's error."""

    index: int
    result: Any
    error: str | None = None


class Engine:
    """A Dask client on `address` (a scheduler, `tcp://host:8786`) or, with None, on a local
    cluster of `workers` single-threaded processes that it starts and stops."""

    def __init__(self, address: str | None = None, workers: int = os.cpu_count() or 1) -> None:
        self.address = address
        self.workers = workers
        self._cluster: Any = None
        self._client: Any = None
        self.start_s: float | None = None
        """Time it took to start (or reach) the cluster and warm its workers (s)."""

    @property
    def description(self) -> str:
        """Where the batch runs, for reports."""
        if self.address is not None:
            return f"Dask scheduler {self.address}"
        plural = "es" if self.workers > 1 else ""
        return f"local Dask cluster, {self.workers} worker process{plural}"

    def start(self) -> Engine:
        """Start the local cluster or connect to the scheduler, and warm every worker."""
        try:
            from distributed import Client, LocalCluster
        except ImportError as exc:
            raise EngineUnavailable(
                f"Dask distributed is not installed ({exc}): install the cluster extra, "
                "pip install 'eetc-advisory[cluster]'"
            ) from exc
        started = time.perf_counter()
        try:
            if self.address is None:
                import dask

                # A worker's statistical profiler takes the GIL every 10 ms to sample the task's
                # stack: time taken from the plan, for a dashboard no batch shows.
                with dask.config.set({"distributed.worker.profile.enabled": False}):
                    self._cluster = LocalCluster(
                        n_workers=self.workers,
                        threads_per_worker=1,
                        processes=True,
                        dashboard_address=None,
                        host="127.0.0.1",
                        env=SINGLE_THREADED,
                    )
                self._client = Client(self._cluster)
            else:
                self._client = Client(self.address, timeout=CONNECT_TIMEOUT_S)
            self._client.run(warm_worker)
        except Exception as exc:  # unreachable, refused, or no scheduler address at all
            self.close()
            where = self.address or "the local cluster"
            raise EngineUnavailable(f"the Dask engine at {where} cannot be used ({exc})") from exc
        self.start_s = time.perf_counter() - started
        return self

    def worker_count(self) -> int:
        """Workers the scheduler has now."""
        return len(self._client.scheduler_info(n_workers=-1)["workers"])

    def map(
        self, fn: Callable[[J], Any], jobs: Sequence[tuple[int, J]]
    ) -> Generator[Outcome, None, None]:
        """`fn(job)` of every (index, job) on the workers; outcomes as they end, not in order.

        A task the engine could not run (its worker died twice, say) comes back with `error`.
        Closing the generator early cancels the tasks not yet ended.
        """
        from distributed import as_completed

        tag = os.urandom(4).hex()
        futures = {
            self._client.submit(fn, job, pure=False, key=f"eetc-run-{tag}-{index}"): index
            for index, job in jobs
        }
        try:
            for future in as_completed(futures):
                index = futures[future]
                try:
                    outcome = Outcome(index, future.result())
                except Exception as exc:
                    outcome = Outcome(index, None, f"{type(exc).__name__}: {exc}")
                yield outcome
        finally:
            if self._client is not None:  # not closed meanwhile
                self._client.cancel([f for f in futures if not f.done()])

    def close(self) -> None:
        """Disconnect; a local cluster is stopped."""
        if self._client is not None:
            self._client.close()
            self._client = None
        if self._cluster is not None:
            self._cluster.close()
            self._cluster = None

    def __enter__(self) -> Engine:
        return self.start()

    def __exit__(self, *exc: object) -> None:
        self.close()
