"""The HTTP service: plan, re-plan, health, readiness, metrics and solve timing.

Routes stay thin: parse, hand the solve to a solver process, map the outcome to an answer.
"""

from __future__ import annotations

import hmac
import math
import time
import uuid
from collections.abc import AsyncIterator, Iterator
from contextlib import asynccontextmanager, contextmanager
from dataclasses import dataclass
from typing import Annotated, Literal, cast

import anyio
from fastapi import APIRouter, Body, Depends, FastAPI, Request, Security
from fastapi.middleware.cors import CORSMiddleware
from fastapi.responses import Response
from fastapi.routing import APIRoute
from fastapi.security import APIKeyHeader
from prometheus_client import CONTENT_TYPE_LATEST
from pydantic import BaseModel, Field

from schemas.plan import PlanRequest, PlanResponse, Timings
from schemas.replan import ReplanRequest
from service.examples import plan_request_example, replan_request_example
from service.limits import BodyLimitMiddleware
from service.metrics import RECEIVED_AT, MetricsMiddleware, ServiceMetrics, TimingReport
from service.problems import (
    BODY_TOO_LARGE,
    DEADLINE,
    INFEASIBLE,
    INTERNAL,
    NOT_FOUND,
    NOT_READY,
    OVERLOADED,
    SOLVER_FAILURE,
    UNAUTHORIZED,
    UNSUPPORTED_MEDIA_TYPE,
    VALIDATION,
    FieldError,
    ProblemError,
    error_field,
    install_problem_handlers,
    openapi_with_problems,
    problem_responses,
    validation_problem,
)
from service.settings import Settings, SettingsDep, get_settings
from service.solving import Overloaded, SolverPool, SolverUnavailable
from service.store import PlanRecord, PlanStore, SqlitePlanStore
from service.worker import Failed, FailureKind, PlanJob, Solved
from solver.planner import SERVICE_VERSION

NOT_READY_RETRY_S = 5


@dataclass
class Runtime:
    """What the lifespan starts: the settings it started with, the store, the solver pool."""

    settings: Settings
    store: PlanStore
    pool: SolverPool
    metrics: ServiceMetrics


def _startup_settings(app: FastAPI) -> Settings:
    """The settings, honouring a test's `dependency_overrides[get_settings]`."""
    return cast(Settings, app.dependency_overrides.get(get_settings, get_settings)())


@asynccontextmanager
async def lifespan(app: FastAPI) -> AsyncIterator[None]:
    """Open the plan store, start the solver processes (bound caches warm), close them after."""
    settings = _startup_settings(app)
    metrics: ServiceMetrics = app.state.metrics
    store = SqlitePlanStore(settings.plan_store_path, settings.plan_store_max_plans)
    pool = SolverPool(settings.max_concurrent_solves)
    try:
        await pool.start()
        metrics.track_in_flight(lambda: pool.slots.in_flight)
        app.state.runtime = Runtime(settings, store, pool, metrics)
        yield
    finally:
        await anyio.to_thread.run_sync(pool.close)
        store.close()


def get_runtime(request: Request) -> Runtime:
    return cast(Runtime, request.app.state.runtime)


RuntimeDep = Annotated[Runtime, Depends(get_runtime)]

api_key_header = APIKeyHeader(
    name="X-API-Key",
    auto_error=False,
    description="Required on plan and re-plan when the service runs with EETC_API_KEY set.",
)


def require_api_key(
    settings: SettingsDep, key: Annotated[str | None, Security(api_key_header)]
) -> None:
    """401 unless the request carries the configured API key (none configured: open)."""
    if settings.api_key is None:
        return
    if key is None or not hmac.compare_digest(key.encode(), settings.api_key.encode()):
        raise ProblemError(UNAUTHORIZED, "send the service's API key in the X-API-Key header")


def require_json(request: Request) -> None:
    """415 unless the body is declared JSON."""
    media = request.headers.get("content-type", "").split(";", 1)[0].strip().lower()
    if media != "application/json" and not (
        media.startswith("application/") and media.endswith("+json")
    ):
        raise ProblemError(
            UNSUPPORTED_MEDIA_TYPE,
            f"the body is declared as {media or 'nothing'}: send JSON with "
            "Content-Type: application/json",
        )


@contextmanager
def _deadline(request: Request, settings: Settings) -> Iterator[float]:
    """Run the block within the request deadline, counted from arrival; yields the time left (s)."""
    received = request.scope.get(RECEIVED_AT, time.perf_counter())
    left_s = received + settings.request_deadline_s - time.perf_counter()
    problem = ProblemError(
        DEADLINE,
        f"no plan within the request deadline of {settings.request_deadline_s:g} s: retry, "
        "or ask for fewer segments",
    )
    if left_s <= 0:
        raise problem
    try:
        with anyio.fail_after(left_s):
            yield left_s
    except TimeoutError:
        raise problem from None


def _retry_after_s(runtime: Runtime) -> int:
    p50_ms = runtime.metrics.solve_times.percentile(50)
    return max(1, math.ceil((p50_ms or 1000) / 1000))


def _failure_problem(failed: Failed) -> ProblemError:
    if failed.kind is FailureKind.infeasible:
        return ProblemError(
            INFEASIBLE,
            failed.message,
            infeasible_kind=failed.infeasible_kind,
            minimum_running_time_s=failed.minimum_running_time_s,
        )
    if failed.kind is FailureKind.data:
        return validation_problem(
            [FieldError(field=failed.field or "body", message=failed.message)]
        )
    return ProblemError(SOLVER_FAILURE, failed.message)


def server_timing(t: Timings) -> str:
    """The `Server-Timing` header value of a plan (ms)."""
    return f"build;dur={t.build:.1f}, solve;dur={t.solve:.1f}, total;dur={t.total:.1f}"


async def _solve(runtime: Runtime, job: PlanJob) -> Response:
    """Solve in a solver process, store the plan, answer it with its Server-Timing."""
    try:
        result = await runtime.pool.run(job)
    except Overloaded:
        retry = _retry_after_s(runtime)
        raise ProblemError(
            OVERLOADED,
            f"all {runtime.pool.slots.capacity} solve slots are busy: retry after {retry} s",
            headers={"Retry-After": str(retry)},
        ) from None
    except SolverUnavailable:
        raise ProblemError(
            NOT_READY,
            "the solver processes are starting: retry shortly",
            headers={"Retry-After": str(NOT_READY_RETRY_S)},
        ) from None
    if isinstance(result, Failed):
        runtime.metrics.solver_outcomes.labels(status=result.kind.value).inc()
        raise _failure_problem(result)
    runtime.metrics.observe_solve(result.model, result.status, result.timings_ms.total)
    runtime.metrics.worker_cache[result.pid] = result.cache_counts
    await anyio.to_thread.run_sync(runtime.store.put, _record(result))
    return Response(
        content=result.response_json,
        media_type="application/json",
        headers={"Server-Timing": server_timing(result.timings_ms)},
    )


def _record(result: Solved) -> PlanRecord:
    return PlanRecord(
        plan_id=result.plan_id,
        request_json=result.request_json,
        windows_json=result.windows_json,
        response_json=result.response_json,
        created_at=time.time(),
    )


async def _stored_request(runtime: Runtime, plan_id: str) -> PlanRequest:
    """The request a stored plan was made from (404 when the store does not hold it)."""
    record = await anyio.to_thread.run_sync(runtime.store.get, plan_id)
    if record is None:
        raise ProblemError(
            NOT_FOUND,
            f"no plan {plan_id!r} is stored (unknown or evicted): send the plan inline as "
            "plan_request instead of plan_id",
        )
    return PlanRequest.model_validate_json(record.request_json)


def _new_plan_id() -> str:
    return uuid.uuid4().hex


SOLVE_PROBLEMS = (
    UNAUTHORIZED,
    BODY_TOO_LARGE,
    UNSUPPORTED_MEDIA_TYPE,
    VALIDATION,
    INFEASIBLE,
    INTERNAL,
    OVERLOADED,
    NOT_READY,
    SOLVER_FAILURE,
    DEADLINE,
)

router = APIRouter()


@router.post(
    "/plan",
    name="plan",
    summary="Plan a run energy-optimally within its running time",
    response_model=PlanResponse,
    responses=problem_responses(*SOLVE_PROBLEMS),
    dependencies=[Depends(require_api_key), Depends(require_json)],
)
async def plan_run(
    body: Annotated[
        PlanRequest,
        Body(openapi_examples={"short_line": {"value": plan_request_example()}}),
    ],
    request: Request,
    settings: SettingsDep,
    runtime: RuntimeDep,
) -> Response:
    """A checked plan; `422 …/infeasible` carries the minimum running time where one exists."""
    with _deadline(request, settings) as left_s:
        job = PlanJob(
            request=body,
            plan_id=_new_plan_id(),
            time_limit_s=min(settings.solver_time_limit_s, left_s),
        )
        return await _solve(runtime, job)


@router.post(
    "/replan",
    name="replan",
    summary="Re-plan the rest of the run from the train's state under new rail conditions",
    response_model=PlanResponse,
    responses=problem_responses(NOT_FOUND, *SOLVE_PROBLEMS),
    dependencies=[Depends(require_api_key), Depends(require_json)],
)
async def replan_run(
    body: Annotated[
        ReplanRequest,
        Body(openapi_examples={"mid_line_wet": {"value": replan_request_example()}}),
    ],
    request: Request,
    settings: SettingsDep,
    runtime: RuntimeDep,
) -> Response:
    """The rest of the run (line positions, time from `elapsed_s`), with `replanned_from`.

    A train that cannot make the timetable any more gets the fastest run, `status: delayed`.
    """
    with _deadline(request, settings) as left_s:
        if body.plan_id is not None:
            base = await _stored_request(runtime, body.plan_id)
        else:
            assert body.plan_request is not None  # the model holds exactly one of the two
            base = body.plan_request
        try:
            resolved = body.resolve(base)
        except ValueError as exc:
            raise validation_problem([error_field((), str(exc))]) from None
        job = PlanJob(
            request=resolved,
            plan_id=_new_plan_id(),
            time_limit_s=min(settings.solver_time_limit_s, left_s),
            state=body.state,
            replanned_from=body.plan_id,
        )
        return await _solve(runtime, job)


class Health(BaseModel):
    status: Literal["ok"] = "ok"
    service_version: str


class Readiness(BaseModel):
    status: Literal["ready"] = "ready"
    warm_modes: list[str] = Field(
        description="Rail modes whose CRH380AL bounds every solver process holds."
    )
    solver_processes: int


@router.get("/health", name="health", summary="Liveness (no solver call)")
async def health() -> Health:
    return Health(service_version=SERVICE_VERSION)


@router.get(
    "/ready",
    name="ready",
    summary="Readiness: solver processes up, bound caches warm",
    responses=problem_responses(NOT_READY),
)
async def ready(runtime: RuntimeDep) -> Readiness:
    pool = runtime.pool
    if not pool.ready:
        raise ProblemError(
            NOT_READY,
            "no solver process is ready: they are starting, or EETC_MAX_CONCURRENT_SOLVES is 0",
            headers={"Retry-After": str(NOT_READY_RETRY_S)},
        )
    return Readiness(warm_modes=list(pool.warm_modes), solver_processes=pool.slots.capacity)


@router.get(
    "/metrics",
    name="metrics",
    summary="Prometheus metrics",
    response_class=Response,
    responses={200: {"content": {CONTENT_TYPE_LATEST.split(";")[0]: {}}}},
)
async def metrics(runtime: RuntimeDep) -> Response:
    return Response(content=runtime.metrics.render(), media_type=CONTENT_TYPE_LATEST)


@router.get("/timing", name="timing", summary="Recent solve-time percentiles (ms)")
async def timing(runtime: RuntimeDep) -> TimingReport:
    return runtime.metrics.solve_times.report()


def _operation_id(route: APIRoute) -> str:
    return route.name


def create_app() -> FastAPI:
    """The service app; CORS origins are read from the settings here, the rest at start-up."""
    app = FastAPI(
        title="EETC advisory",
        summary="Energy-optimal, adhesion-safe driving plans for a Driver Advisory System",
        version=SERVICE_VERSION,
        lifespan=lifespan,
        generate_unique_id_function=_operation_id,
    )
    app.state.metrics = ServiceMetrics()
    app.include_router(router)
    install_problem_handlers(app)
    app.add_middleware(
        BodyLimitMiddleware,
        max_body_bytes=lambda: cast(Runtime, app.state.runtime).settings.max_body_bytes,
    )
    origins = get_settings().cors_origins
    if origins:
        app.add_middleware(
            CORSMiddleware,
            allow_origins=origins,
            allow_methods=["GET", "POST"],
            allow_headers=["Content-Type", "X-API-Key"],
            expose_headers=["Server-Timing", "Retry-After"],
        )
    app.add_middleware(
        MetricsMiddleware,
        metrics=app.state.metrics,
        paths=[route.path for route in router.routes if isinstance(route, APIRoute)],
    )
    app.openapi = lambda: openapi_with_problems(app)  # type: ignore[method-assign]
    return app


app = create_app()
