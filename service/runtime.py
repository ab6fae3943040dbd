"""What a running service holds: its settings, the plan store, the solver pool and the metrics.

Started by the app's lifespan, stopped after it; the routes reach it through `RuntimeDep`.
"""

from __future__ import annotations

import logging
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, TypeVar

import anyio

from service import worker
from service.logs import annotate
from service.metrics import ServiceMetrics
from service.problems import (
    INFEASIBLE,
    NOT_FOUND,
    NOT_READY,
    OVERLOADED,
    SOLVER_FAILURE,
    STORE_UNAVAILABLE,
    FieldError,
    ProblemError,
    validation_problem,
)
from service.settings import Settings
from service.solving import Overloaded, SolverPool, SolverUnavailable
from service.store import PlanRecord, PlanStore, StoreError, open_store
from service.worker import Failed, FailureKind, PlanJob, Solved

if TYPE_CHECKING:
    from service.batch import BatchRunner

NOT_READY_RETRY_S = 5
log = logging.getLogger(__name__)
J = TypeVar("J")
R = TypeVar("R")


def failure_problem(failed: Failed) -> ProblemError:
    """The problem answering a job without a result."""
    if failed.kind is FailureKind.infeasible:
        return ProblemError(
            INFEASIBLE,
            failed.message,
            infeasible_kind=failed.infeasible_kind,
            minimum_running_time_s=failed.minimum_running_time_s,
            field=failed.field or None,
            earliest_s=failed.earliest_s,
        )
    if failed.kind is FailureKind.data:
        return validation_problem(
            [FieldError(field=failed.field or "body", message=failed.message)]
        )
    return ProblemError(SOLVER_FAILURE, failed.message)


def not_ready(detail: str) -> ProblemError:
    """503 `…/not-ready` with Retry-After."""
    return ProblemError(NOT_READY, detail, headers={"Retry-After": str(NOT_READY_RETRY_S)})


def store_unavailable(exc: StoreError, what: str) -> ProblemError:
    """503 `…/store-unavailable`: `what` failed on the plan store; no Retry-After, since only an
    operator can mend it (GET /ready names the fault too)."""
    return ProblemError(STORE_UNAVAILABLE, f"{what}: {exc}; an operator must mend the store")


@dataclass
class Runtime:
    """The settings it started with, the plan store, the solver pool, the metrics, the batches
    (on the distributed engine, started at the first batch)."""

    settings: Settings
    store: PlanStore
    pool: SolverPool
    metrics: ServiceMetrics
    batches: BatchRunner | None = field(default=None)

    @classmethod
    async def start(cls, settings: Settings, metrics: ServiceMetrics) -> Runtime:
        """Open the plan store and start the solver processes.

        A store that cannot be used does not stop the start: /ready and every solve answer 503
        `…/store-unavailable` naming the fault until it is mended.
        """
        runtime = cls(
            settings,
            open_store(
                settings.plan_store_url,
                settings.plan_store_max_plans,
                settings.plan_store_max_bytes,
                settings.batch_store_max_batches,
            ),
            SolverPool(
                settings.max_concurrent_solves,
                settings.solver_mode,
                settings.max_queued_solves,
                observe=metrics.in_flight.set,
            ),
            metrics,
        )
        from service.batch import BatchRunner

        runtime.batches = BatchRunner(runtime.store, settings.batch_cluster, settings.batch_workers)
        try:
            metrics.start()
            await runtime.pool.start()
        except BaseException:
            await runtime.stop()
            raise
        try:
            await runtime.probe_store()
        except ProblemError as problem:
            log.error("%s", problem.detail)
        return runtime

    async def probe_store(self) -> int:
        """The plans the store holds; 503 `…/store-unavailable` unless it writes, reads and
        deletes a probe."""
        try:
            await anyio.to_thread.run_sync(self.store.probe)
            return await anyio.to_thread.run_sync(self.store.count)
        except StoreError as exc:
            raise store_unavailable(exc, "the plan store fails its write probe") from None

    async def stop(self) -> None:
        """Stop the batches and the solver processes after their running solves, close the
        store and metrics."""
        if self.batches is not None:
            await anyio.to_thread.run_sync(self.batches.close)
        await anyio.to_thread.run_sync(self.pool.close)
        self.store.close()
        self.metrics.close()

    def retry_after_s(self) -> int:
        """A client's wait before it retries a refused solve: the median solve time (s)."""
        p50_ms = self.metrics.solve_times.percentile(50)
        return max(1, math.ceil((p50_ms or 1000) / 1000))

    async def submit(self, fn: Callable[[J], R], job: J) -> R:
        """`fn(job)` in a solver process; a full pool or one not running answers 503."""
        try:
            return await self.pool.submit(fn, job)
        except Overloaded:
            retry = self.retry_after_s()
            raise ProblemError(
                OVERLOADED,
                f"all {self.pool.slots.capacity} solve slots (running and queued) are busy: "
                f"retry after {retry} s",
                headers={"Retry-After": str(retry)},
            ) from None
        except SolverUnavailable:
            raise not_ready("the solver processes are starting: retry shortly") from None

    async def plan(self, job: PlanJob) -> Solved:
        """Solve in a solver process, count it and store the plan; no plan answers its problem."""
        result = await self.submit(worker.run, job)
        if isinstance(result, Failed):
            self.metrics.solver_outcomes.labels(status=result.kind.value).inc()
            raise failure_problem(result)
        self.metrics.observe_solve(result.model, result.status, result.timings_ms.total)
        self.metrics.observe_cache(
            result.bound_cache_hit, result.window_cache_hit, result.solves_saved
        )
        annotate(
            model=result.model,
            segments=result.segments,
            build_ms=round(result.timings_ms.build, 2),
            solve_ms=round(result.timings_ms.solve, 2),
            bound_cache_hit=result.bound_cache_hit,
        )
        record = PlanRecord(
            plan_id=result.plan_id,
            request_json=result.request_json,
            windows_json=result.windows_json,
            response_json=result.response_json,
            created_at=time.time(),
        )
        try:
            await anyio.to_thread.run_sync(self.store.put, record)
        except StoreError as exc:
            # Not answered: a plan whose plan_id cannot be re-planned from breaks the contract.
            raise store_unavailable(exc, "the plan was made but cannot be stored") from None
        return result

    async def stored(
        self,
        plan_id: str,
        fix: str = "send the plan inline as plan_request instead of plan_id",
    ) -> PlanRecord:
        """A stored plan (404 when the store does not hold it, saying `fix`)."""
        try:
            record = await anyio.to_thread.run_sync(self.store.get, plan_id)
        except StoreError as exc:
            raise store_unavailable(exc, f"plan {plan_id!r} cannot be read") from None
        if record is None:
            raise ProblemError(
                NOT_FOUND,
                f"no plan {plan_id!r} is stored (unknown or evicted): {fix}",
            )
        return record
