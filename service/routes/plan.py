"""`POST /plan`, and the steps every solving route shares: the segment cap, the plan job, the
stored plan's request, the answer with its Server-Timing."""

from __future__ import annotations

import uuid
from typing import Annotated

from fastapi import APIRouter, Body, Depends, Path, Request
from fastapi.responses import Response
from pydantic import ValidationError

from schemas.plan import PlanRequest, PlanResponse, Timings, check_segment_count
from schemas.simulate import PLAN_ID_PATTERN
from service.deadline import request_deadline
from service.deps import API_KEY_SCHEMES, KeyFirstRoute, RuntimeDep, SettingsDep, require_json
from service.examples import journey_request_example, plan_request_example
from service.problems import (
    BAD_REQUEST,
    BODY_TIMEOUT,
    BODY_TOO_LARGE,
    BUSY,
    DEADLINE,
    INFEASIBLE,
    INTERNAL,
    NOT_FOUND,
    NOT_READY,
    OVERLOADED,
    SOLVER_FAILURE,
    STORE_UNAVAILABLE,
    UNAUTHORIZED,
    UNSUPPORTED_MEDIA_TYPE,
    VALIDATION,
    error_field,
    problem_responses,
    validation_problem,
)
from service.settings import Settings
from service.store import PlanRecord
from service.worker import PlanJob, Solved

SOLVE_PROBLEMS = (
    BAD_REQUEST,
    UNAUTHORIZED,
    BODY_TIMEOUT,
    BODY_TOO_LARGE,
    UNSUPPORTED_MEDIA_TYPE,
    VALIDATION,
    INFEASIBLE,
    INTERNAL,
    OVERLOADED,
    NOT_READY,
    BUSY,
    STORE_UNAVAILABLE,
    SOLVER_FAILURE,
    DEADLINE,
)
"""What every solving route may answer besides its result."""
SOLVING = [*API_KEY_SCHEMES, Depends(require_json)]
"""The dependencies of every solving route (its router's `KeyFirstRoute` checks the key)."""


def check_segments(request: PlanRequest, settings: Settings, where: str = "") -> None:
    """422 when the request meshes above the service's segment cap."""
    try:
        check_segment_count(request, settings.max_segments)
    except ValueError as exc:
        raise validation_problem([error_field((), where + str(exc))]) from None


def plan_job(request: PlanRequest, settings: Settings, left_s: float) -> PlanJob:
    """A job for a new plan of `request`, its time limit within the `left_s` (s) the request has."""
    return PlanJob(
        request=request,
        plan_id=uuid.uuid4().hex,
        time_limit_s=min(settings.solver_time_limit_s, left_s),
    )


def request_of(record: PlanRecord) -> PlanRequest:
    """A stored plan's request; 422 when it no longer passes this version's validation."""
    try:
        return PlanRequest.model_validate_json(record.request_json)
    except ValidationError as exc:
        first = exc.errors(include_url=False)[0]
        where = ".".join(str(p) for p in first["loc"])
        raise validation_problem(
            [
                error_field(
                    ("plan_id",),
                    f"the stored plan {record.plan_id!r} is not valid any more ({where}: "
                    f"{first['msg']}): send it as plan_request, corrected",
                )
            ]
        ) from None


def server_timing(t: Timings) -> str:
    """The `Server-Timing` header value of a plan (ms)."""
    return f"build;dur={t.build:.1f}, solve;dur={t.solve:.1f}, total;dur={t.total:.1f}"


def plan_answer(result: Solved) -> Response:
    """A plan as the answer, with its Server-Timing."""
    return Response(
        content=result.response_json,
        media_type="application/json",
        headers={"Server-Timing": server_timing(result.timings_ms)},
    )


router = APIRouter(route_class=KeyFirstRoute, tags=["plan"])


@router.post(
    "/plan",
    name="plan",
    summary="Plan a run energy-optimally within its running time",
    response_model=PlanResponse,
    responses=problem_responses(*SOLVE_PROBLEMS),
    dependencies=SOLVING,
)
async def plan_run(
    body: Annotated[
        PlanRequest,
        Body(
            openapi_examples={
                "short_line": {"value": plan_request_example()},
                "journey": {"value": journey_request_example()},
            }
        ),
    ],
    request: Request,
    settings: SettingsDep,
    runtime: RuntimeDep,
) -> Response:
    """A checked plan; `422 …/infeasible` carries the minimum running time where one exists."""
    check_segments(body, settings)
    with request_deadline(request, settings) as left_s:
        return plan_answer(await runtime.plan(plan_job(body, settings, left_s)))


@router.get(
    "/plans/{plan_id}",
    name="stored_plan",
    summary="A stored plan by its plan_id, as /plan, /replan or a batch answered it",
    response_model=PlanResponse,
    responses=problem_responses(
        UNAUTHORIZED, VALIDATION, NOT_FOUND, STORE_UNAVAILABLE, INTERNAL, BUSY
    ),
    dependencies=API_KEY_SCHEMES,
)
async def stored_plan(
    plan_id: Annotated[str, Path(min_length=1, max_length=64, pattern=PLAN_ID_PATTERN)],
    runtime: RuntimeDep,
) -> Response:
    """The `PlanResponse` the store holds; `404 …/not-found` when unknown or evicted."""
    record = await runtime.stored(plan_id, fix="plan again with POST /plan")
    return Response(content=record.response_json, media_type="application/json")
