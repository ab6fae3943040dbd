"""Prometheus metrics, the recent solve-time window and the request clock middleware."""

from __future__ import annotations

import math
import os
import time
from collections import deque
from collections.abc import Iterable
from pathlib import Path

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest
from prometheus_client.multiprocess import MultiProcessCollector, mark_process_dead
from pydantic import BaseModel
from starlette.types import ASGIApp, Message, Receive, Scope, Send

MULTIPROC_DIR_ENV = "PROMETHEUS_MULTIPROC_DIR"
"""Where prometheus_client keeps the samples of every process (its multiprocess mode)."""
RECEIVED_AT = "eetc.received_at"
"""Scope key: `time.perf_counter()` when the request arrived (the deadline counts from it)."""

LATENCY_BUCKETS_S = (0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10, 20, 30, 60)
TIMING_WINDOW = 1_000
"""Solves kept for the `/timing` percentiles."""


class TimingReport(BaseModel):
    """Percentiles of the recent solve times (ms); null while no solve has run."""

    count: int
    window: int
    p50_ms: float | None
    p95_ms: float | None
    p99_ms: float | None


class SolveTimes:
    """The last `window` solve times (ms) and their nearest-rank percentiles."""

    def __init__(self, window: int = TIMING_WINDOW) -> None:
        self._times: deque[float] = deque(maxlen=window)

    def add(self, ms: float) -> None:
        self._times.append(ms)

    def percentile(self, p: float) -> float | None:
        """The p-th percentile (ms), nearest rank; None when empty."""
        if not self._times:
            return None
        ordered = sorted(self._times)
        return ordered[max(math.ceil(p / 100 * len(ordered)) - 1, 0)]

    def report(self) -> TimingReport:
        return TimingReport(
            count=len(self._times),
            window=self._times.maxlen or 0,
            p50_ms=self.percentile(50),
            p95_ms=self.percentile(95),
            p99_ms=self.percentile(99),
        )


class ServiceMetrics:
    """The service's metrics in their own registry (so that every app instance has its own).

    Under `PROMETHEUS_MULTIPROC_DIR` (several uvicorn workers, set by `eetc serve`) every process
    writes its samples there and the exposition sums those of all workers.
    """

    def __init__(self) -> None:
        # prometheus_client chose its mode from the environment when it was imported.
        self.multiprocess = MULTIPROC_DIR_ENV in os.environ
        self.registry = CollectorRegistry()
        self.requests = Counter(
            "eetc_http_requests",
            "HTTP requests by route, method and status.",
            ["route", "method", "status"],
            registry=self.registry,
        )
        self.latency = Histogram(
            "eetc_http_request_duration_seconds",
            "HTTP request latency by route and method (s).",
            ["route", "method"],
            buckets=LATENCY_BUCKETS_S,
            registry=self.registry,
        )
        self.solve_seconds = Histogram(
            "eetc_solve_duration_seconds",
            "Planner time per solved plan by model (s).",
            ["model"],
            buckets=LATENCY_BUCKETS_S,
            registry=self.registry,
        )
        self.solver_outcomes = Counter(
            "eetc_solver_outcomes",
            "Solver outcomes: plan statuses and failure kinds.",
            ["status"],
            registry=self.registry,
        )
        self.bounds_cache = Counter(
            "eetc_bounds_cache_lookups",
            "Plans by what the bounds cache held for them: kind box (every mode's McCormick "
            "box) or windows (a refined plan's learned windows), result hit or miss.",
            ["kind", "result"],
            registry=self.registry,
        )
        self.solves_saved = Counter(
            "eetc_refine_solves_saved",
            "Solves learned windows saved refined plans.",
            registry=self.registry,
        )
        self.in_flight = Gauge(
            "eetc_solves_in_flight",
            "Solves running or queued now.",
            registry=self.registry,
            multiprocess_mode="livesum",
        )
        self.solve_times = SolveTimes()
        """This process's recent solves (with several workers, each has its own window)."""

    def observe_solve(self, model: str, status: str, total_ms: float) -> None:
        """Count a plan and record its planner time."""
        self.solver_outcomes.labels(status=status).inc()
        self.solve_seconds.labels(model=model).observe(total_ms / 1e3)
        self.solve_times.add(total_ms)

    def observe_cache(self, box_hit: bool | None, window_hit: bool | None, saved: int) -> None:
        """Count what the bounds cache held for a plan (None: nothing asked of it)."""
        for kind, hit in (("box", box_hit), ("windows", window_hit)):
            if hit is not None:
                self.bounds_cache.labels(kind=kind, result="hit" if hit else "miss").inc()
        if saved:
            self.solves_saved.inc(saved)

    def render(self) -> bytes:
        """The Prometheus text exposition (of every worker, in multiprocess mode)."""
        if not self.multiprocess:
            return generate_latest(self.registry)
        workers = CollectorRegistry()
        MultiProcessCollector(workers)
        return generate_latest(workers)

    def start(self) -> None:
        """In multiprocess mode, drop the live gauges of workers that died unannounced (killed)."""
        if not self.multiprocess:
            return
        for path in Path(os.environ[MULTIPROC_DIR_ENV]).glob("gauge_live*_*.db"):
            pid = int(path.stem.rsplit("_", 1)[1])
            if not _running(pid):
                mark_process_dead(pid)

    def close(self) -> None:
        """At process exit: in multiprocess mode, drop this process's live gauges."""
        if self.multiprocess:
            mark_process_dead(os.getpid())


def _running(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        pass  # another user's process
    return True


class MetricsMiddleware:
    """Pure ASGI: stamps the arrival time, counts every request and its latency per route path.

    `paths` are the service's route paths, for requests answered before routing (413).
    """

    def __init__(self, app: ASGIApp, metrics: ServiceMetrics, paths: Iterable[str]) -> None:
        self.app = app
        self.metrics = metrics
        self.paths = frozenset(paths)

    def _route(self, scope: Scope) -> str:
        route = scope.get("route")
        if route is not None:
            return str(route.path)
        # Unknown paths share one label, so that scanners cannot blow up the series count.
        return scope["path"] if scope["path"] in self.paths else "unmatched"

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        started = time.perf_counter()
        scope[RECEIVED_AT] = started
        status = 500

        async def recording_send(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
            await send(message)

        try:
            await self.app(scope, receive, recording_send)
        finally:
            route, method = self._route(scope), scope["method"]
            self.metrics.requests.labels(route=route, method=method, status=str(status)).inc()
            self.metrics.latency.labels(route=route, method=method).observe(
                time.perf_counter() - started
            )
