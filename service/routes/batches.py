"""`POST /batches` (a timetable of runs, planned asynchronously on the distributed engine) and
`GET /batches/{batch_id}` (its progress and results, from the store: any replica answers)."""

from __future__ import annotations

import anyio
from fastapi import APIRouter, Request
from fastapi.responses import JSONResponse

from service.batch import BatchAccepted, BatchRefused, BatchReport, read_runs, report
from service.deps import API_KEY_SCHEMES, KeyFirstRoute, RuntimeDep, SettingsDep
from service.engine import EngineUnavailable
from service.problems import (
    BAD_REQUEST,
    BATCHES_UNAVAILABLE,
    BODY_TIMEOUT,
    BODY_TOO_LARGE,
    BUSY,
    NOT_FOUND,
    STORE_UNAVAILABLE,
    UNAUTHORIZED,
    UNSUPPORTED_MEDIA_TYPE,
    VALIDATION,
    ProblemError,
    problem_responses,
)
from service.runtime import store_unavailable
from service.store import StoreError

BATCH_MEDIA_TYPES = ("application/jsonl", "application/x-ndjson", "application/json")
"""JSON Lines (either name), or a JSON array of runs."""

router = APIRouter(route_class=KeyFirstRoute, tags=["batches"])


def _check_media_type(request: Request) -> None:
    media = request.headers.get("content-type", "").split(";", 1)[0].strip().lower()
    if media not in BATCH_MEDIA_TYPES:
        raise ProblemError(
            UNSUPPORTED_MEDIA_TYPE,
            f"the body is declared as {media or 'nothing'}: send JSON Lines of PlanRequest with "
            "Content-Type: application/jsonl (or a JSON array as application/json)",
        )


BATCH_RUN_SCHEMA = {
    "title": "BatchRun",
    "description": "One run of a batch: a PlanRequest with an optional `id`.",
    "allOf": [
        {"$ref": "#/components/schemas/PlanRequest"},
        {
            "type": "object",
            "properties": {
                "id": {
                    "type": "string",
                    "minLength": 1,
                    "maxLength": 200,
                    "description": "The run's name in the results (default: its line number, "
                    "from 1).",
                }
            },
        },
    ],
}
"""The spec's `BatchRun` component (`service.openapi` adds it)."""


@router.post(
    "/batches",
    name="submit_batch",
    summary="Plan a timetable of runs on the distributed engine (asynchronously)",
    status_code=202,
    responses=problem_responses(
        BAD_REQUEST,
        UNAUTHORIZED,
        BODY_TIMEOUT,
        BODY_TOO_LARGE,
        UNSUPPORTED_MEDIA_TYPE,
        VALIDATION,
        BUSY,
        STORE_UNAVAILABLE,
        BATCHES_UNAVAILABLE,
    ),
    dependencies=API_KEY_SCHEMES,
    openapi_extra={
        "requestBody": {
            "required": True,
            "description": "The runs: a JSON array of BatchRun, or the same as JSON Lines (one "
            "BatchRun a line, sent as application/jsonl or application/x-ndjson). At most "
            "EETC_BATCH_MAX_RUNS runs (1 000).",
            "content": {
                "application/json": {
                    "schema": {
                        "type": "array",
                        "items": {"$ref": "#/components/schemas/BatchRun"},
                    }
                },
            },
        }
    },
)
async def submit_batch(
    request: Request, settings: SettingsDep, runtime: RuntimeDep
) -> JSONResponse:
    """202 with the batch's id: its runs are planned on the engine, each stored as a plan as it
    ends; a run without a plan is a failed result with its problem. A batch with no run, too
    many, or any run that is no valid request is refused whole (422, each invalid run's field
    as `K.path`, K its index from 0)."""
    _check_media_type(request)
    body = await request.body()
    try:
        text = body.decode("utf-8")
    except UnicodeDecodeError:
        raise ProblemError(BAD_REQUEST, "the body cannot be decoded: send UTF-8") from None
    try:
        runs = read_runs(text, settings.batch_max_runs, settings.max_segments)
    except BatchRefused as exc:
        raise ProblemError(
            VALIDATION, str(exc), errors=[e.model_dump() for e in exc.errors]
        ) from None
    batches = runtime.batches
    assert batches is not None  # the runtime made it at start
    try:
        accepted: BatchAccepted = await anyio.to_thread.run_sync(
            batches.submit, runs, settings.solver_time_limit_s
        )
    except EngineUnavailable as exc:
        raise ProblemError(
            BATCHES_UNAVAILABLE, f"{exc}; an operator must mend the batch engine"
        ) from None
    except StoreError as exc:
        raise store_unavailable(exc, "the batch cannot be stored") from None
    return JSONResponse(
        accepted.model_dump(mode="json"),
        status_code=202,
        headers={"Location": f"/batches/{accepted.batch_id}"},
    )


@router.get(
    "/batches/{batch_id}",
    name="get_batch",
    summary="A batch's progress and the results of its runs so far",
    responses=problem_responses(UNAUTHORIZED, NOT_FOUND, BUSY, STORE_UNAVAILABLE),
    dependencies=API_KEY_SCHEMES,
)
async def get_batch(batch_id: str, runtime: RuntimeDep) -> BatchReport:
    try:
        stored = await anyio.to_thread.run_sync(runtime.store.get_batch, batch_id)
    except StoreError as exc:
        raise store_unavailable(exc, f"batch {batch_id!r} cannot be read") from None
    if stored is None:
        raise ProblemError(
            NOT_FOUND,
            f"no batch {batch_id!r} is stored (unknown or evicted): submit it again to "
            "POST /batches",
        )
    return report(stored)
