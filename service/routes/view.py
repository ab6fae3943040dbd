"""The plan page: `GET /view` and `GET /view/{plan_id}` (one static page, no build step), its
files, the chart library from the installed `plotly` package (nothing from a CDN: a cab is often
offline), the bundled examples; and `GET /plans/{plan_id}/route`, the line the page draws."""

from __future__ import annotations

import json
from importlib import resources
from pathlib import Path
from typing import Annotated

from fastapi import APIRouter
from fastapi import Path as PathParam
from fastapi.responses import FileResponse, HTMLResponse, JSONResponse, Response
from pydantic import ValidationError

from schemas.plan import PlanResponse
from schemas.simulate import PLAN_ID_PATTERN
from schemas.view import RouteView
from service.deps import API_KEY_SCHEMES, KeyFirstRoute, RuntimeDep
from service.examples import EXAMPLES_DIR
from service.problems import (
    BUSY,
    INTERNAL,
    NOT_FOUND,
    STORE_UNAVAILABLE,
    UNAUTHORIZED,
    VALIDATION,
    ProblemError,
    error_field,
    problem_responses,
    validation_problem,
)
from service.routes.plan import request_of
from service.view import ASSETS, VIEW_DIR
from solver.view import route_view

PlanIdParam = Annotated[str, PathParam(min_length=1, max_length=64, pattern=PLAN_ID_PATTERN)]
PAGE_HEADERS = {
    # The page runs only its own scripts; Plotly sets inline styles on what it draws.
    "Content-Security-Policy": "default-src 'self'; script-src 'self'; "
    "style-src 'self' 'unsafe-inline'; img-src 'self' data: blob:; object-src 'none'; "
    "base-uri 'none'; frame-ancestors 'none'",
    "X-Content-Type-Options": "nosniff",
    "Referrer-Policy": "no-referrer",
}
ASSET_CACHE = "max-age=3600"


def plotly_js() -> Path | None:
    """`plotly.min.js` of the installed `plotly` package (the `view` extra), or None."""
    try:
        path = Path(str(resources.files("plotly") / "package_data" / "plotly.min.js"))
    except ModuleNotFoundError:
        return None
    return path if path.is_file() else None


router = APIRouter(route_class=KeyFirstRoute, tags=["plan"])
pages = APIRouter(include_in_schema=False)


@router.get(
    "/plans/{plan_id}/route",
    name="plan_route",
    summary="The line under a stored plan as its page draws it: altitude, gradient, the head's "
    "limit, wet stretches, neutral sections, stops and timing points",
    response_model=RouteView,
    responses=problem_responses(
        UNAUTHORIZED, VALIDATION, NOT_FOUND, STORE_UNAVAILABLE, INTERNAL, BUSY
    ),
    dependencies=API_KEY_SCHEMES,
)
async def plan_route(plan_id: PlanIdParam, runtime: RuntimeDep) -> Response:
    """The stored plan's line on its mesh; `404 …/not-found` when unknown or evicted."""
    record = await runtime.stored(plan_id, fix="plan again with POST /plan")
    request = request_of(record)
    try:
        plan = PlanResponse.model_validate_json(record.response_json)
    except ValidationError:
        raise validation_problem(
            [
                error_field(
                    ("plan_id",),
                    f"the stored plan {plan_id!r} was answered by an earlier version of the "
                    "service and cannot be drawn: plan it again with POST /plan",
                )
            ]
        ) from None
    view = route_view(request, plan)
    return Response(content=view.model_dump_json(), media_type="application/json")


def _page() -> HTMLResponse:
    html = (VIEW_DIR / "page.html").read_text(encoding="utf-8")
    return HTMLResponse(html, headers=PAGE_HEADERS)


@pages.get("/view")
async def view_start() -> HTMLResponse:
    """The page without a plan: plan a bundled example or open a stored plan."""
    return _page()


@pages.get("/view/assets/plotly.min.js")
async def view_plotly() -> FileResponse:
    """The chart library, from the installed `plotly` package."""
    path = plotly_js()
    if path is None:
        raise ProblemError(
            NOT_FOUND,
            "the plan page's chart library comes from the plotly package, which is not "
            "installed: install the view extra (pip install 'eetc-advisory[view]')",
        )
    return FileResponse(
        path, media_type="text/javascript", headers={**PAGE_HEADERS, "Cache-Control": ASSET_CACHE}
    )


@pages.get("/view/assets/{name}")
async def view_asset(name: str) -> FileResponse:
    """The page's own script and style sheet."""
    if name not in ASSETS:
        raise ProblemError(
            NOT_FOUND, f"no page file {name!r}: the page has {', '.join(sorted(ASSETS))}"
        )
    return FileResponse(
        VIEW_DIR / name,
        media_type=ASSETS[name],
        headers={**PAGE_HEADERS, "Cache-Control": ASSET_CACHE},
    )


def _examples() -> list[str]:
    return sorted(p.name for p in EXAMPLES_DIR.glob("*.json"))


@pages.get("/view/examples")
async def view_examples() -> JSONResponse:
    """The bundled example requests' names."""
    return JSONResponse(_examples())


@pages.get("/view/examples/{name}")
async def view_example(name: str) -> JSONResponse:
    """One bundled example request."""
    if name not in _examples():
        raise ProblemError(
            NOT_FOUND, f"no example {name!r}: the bundled ones are {', '.join(_examples())}"
        )
    return JSONResponse(json.loads((EXAMPLES_DIR / name).read_text(encoding="utf-8")))


@pages.get("/view/{plan_id}")
async def view_plan(plan_id: PlanIdParam) -> HTMLResponse:
    """The page drawing the stored plan `plan_id` (its data comes through the API, with the key)."""
    return _page()
