"""The HTTP service: `create_app(settings)`, and `app`, made from the environment's settings.

The routes live in `service.routes`, their dependencies in `service.deps`, what the lifespan
starts in `service.runtime`.
"""

from __future__ import annotations

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI
from fastapi.middleware.cors import CORSMiddleware
from fastapi.routing import APIRoute

from service.limits import BodyLimitMiddleware, ConcurrencyLimitMiddleware
from service.logs import REQUEST_ID_HEADER, AccessLogMiddleware, configure_logging
from service.metrics import MetricsMiddleware, ServiceMetrics
from service.openapi import service_openapi
from service.problems import install_problem_handlers
from service.routes import batches, ops, plan, replan, simulate, view
from service.runtime import Runtime
from service.settings import Settings, get_settings
from solver.response import SERVICE_VERSION


def _operation_id(route: APIRoute) -> str:
    return route.name


def create_app(settings: Settings | None = None) -> FastAPI:
    """The service app with `settings` (default: the environment's, `get_settings()`)."""
    settings = settings if settings is not None else get_settings()
    metrics = ServiceMetrics()

    @asynccontextmanager
    async def lifespan(app: FastAPI) -> AsyncIterator[None]:
        """Open the plan store and start the solver processes; stop them after."""
        configure_logging(settings.access_log)
        runtime = await Runtime.start(settings, metrics)
        app.state.runtime = runtime
        try:
            yield
        finally:
            await runtime.stop()

    app = FastAPI(
        title="EETC advisory",
        summary="Energy-optimal, adhesion-safe driving plans for a Driver Advisory System",
        version=SERVICE_VERSION,
        lifespan=lifespan,
        generate_unique_id_function=_operation_id,
    )
    app.state.settings = settings
    for module in (plan, view, replan, simulate, batches, ops):
        app.include_router(module.router)
    app.include_router(view.pages)
    install_problem_handlers(app)
    app.add_middleware(
        BodyLimitMiddleware,
        max_body_bytes=settings.max_body_bytes,
        body_timeout_s=settings.body_timeout_s,
        path_limits={
            "/batches": (
                settings.batch_max_body_bytes,
                "fewer runs a batch, EETC_BATCH_MAX_BODY_BYTES",
            )
        },
    )
    app.add_middleware(ConcurrencyLimitMiddleware, limit=settings.limit_concurrency)
    if settings.cors_origins:
        app.add_middleware(
            CORSMiddleware,
            allow_origins=settings.cors_origins,
            allow_methods=["GET", "POST"],
            allow_headers=["Content-Type", "Authorization", "X-API-Key", REQUEST_ID_HEADER],
            expose_headers=["Server-Timing", "Retry-After", REQUEST_ID_HEADER],
        )
    app.add_middleware(
        MetricsMiddleware,
        metrics=metrics,
        paths=[route.path for route in app.routes if isinstance(route, APIRoute)],
    )
    app.add_middleware(AccessLogMiddleware)
    app.openapi = lambda: service_openapi(app)  # type: ignore[method-assign]
    return app


app = create_app()
