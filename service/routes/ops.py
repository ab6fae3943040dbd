"""Operations: liveness, readiness, Prometheus metrics and the recent solve times."""

from __future__ import annotations

from typing import Literal

from fastapi import APIRouter, Depends
from fastapi.responses import Response
from prometheus_client import CONTENT_TYPE_LATEST
from pydantic import BaseModel, Field

from service.deps import RuntimeDep, require_metrics_key
from service.metrics import TimingReport
from service.problems import BUSY, NOT_READY, STORE_UNAVAILABLE, UNAUTHORIZED, problem_responses
from service.runtime import not_ready
from service.worker import warm_bounds
from solver.response import SERVICE_VERSION


class Health(BaseModel):
    status: Literal["ok"] = "ok"
    service_version: str


class StoreReport(BaseModel):
    kind: Literal["sqlite", "postgresql"] = Field(description="The plan store's backing.")
    location: str = Field(description="Its file, or its server, database and schema (no password).")
    plans: int = Field(description="Plans it holds now.")


class Readiness(BaseModel):
    status: Literal["ready"] = "ready"
    warm_modes: list[str] = Field(
        description="Rail modes whose CRH380AL bounds every solver process holds."
    )
    solver_processes: int
    store: StoreReport = Field(description="The plan store, which passed its write probe.")


router = APIRouter(tags=["operations"])


@router.get("/health", name="health", summary="Liveness (no solver call)")
async def health() -> Health:
    return Health(service_version=SERVICE_VERSION)


@router.get(
    "/ready",
    name="ready",
    summary="Readiness: solver processes up, bound caches warm, the plan store writes",
    responses=problem_responses(NOT_READY, BUSY, STORE_UNAVAILABLE),
)
async def ready(runtime: RuntimeDep) -> Readiness:
    if not runtime.pool.ready:
        raise not_ready(
            "no solver process is ready: they are starting, or EETC_MAX_CONCURRENT_SOLVES is 0"
        )
    plans = await runtime.probe_store()
    # The cache answers in microseconds; every solver process filled its own when it started.
    modes = [mode.value for mode in warm_bounds()]
    store = StoreReport(
        kind=runtime.store.kind,  # type: ignore[arg-type]
        location=runtime.store.location,
        plans=plans,
    )
    return Readiness(warm_modes=modes, solver_processes=runtime.pool.processes, store=store)


@router.get(
    "/metrics",
    name="metrics",
    summary="Prometheus metrics",
    response_class=Response,
    responses={
        200: {"content": {CONTENT_TYPE_LATEST.split(";")[0]: {}}},
        **problem_responses(UNAUTHORIZED, BUSY),
    },
    dependencies=[Depends(require_metrics_key)],
)
async def metrics(runtime: RuntimeDep) -> Response:
    return Response(content=runtime.metrics.render(), media_type=CONTENT_TYPE_LATEST)


@router.get(
    "/timing",
    name="timing",
    summary="Recent solve-time percentiles (ms)",
    responses=problem_responses(UNAUTHORIZED, BUSY),
    dependencies=[Depends(require_metrics_key)],
)
async def timing(runtime: RuntimeDep) -> TimingReport:
    return runtime.metrics.solve_times.report()
