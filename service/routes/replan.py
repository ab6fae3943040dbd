"""`POST /replan`: the rest of a run from the train's state, under new rail conditions."""

from __future__ import annotations

import dataclasses
import json
from typing import Annotated

from fastapi import APIRouter, Body, Request
from fastapi.responses import Response
from pydantic import ValidationError

from schemas.plan import PlanResponse
from schemas.replan import ReplanRequest
from service.deadline import request_deadline
from service.deps import KeyFirstRoute, RuntimeDep, SettingsDep
from service.examples import replan_request_example
from service.problems import NOT_FOUND, error_field, problem_responses, validation_problem
from service.routes.plan import (
    SOLVE_PROBLEMS,
    SOLVING,
    check_segments,
    plan_answer,
    plan_job,
    request_of,
)
from service.store import PlanRecord
from solver.runstate import StandingPlan


def standing_plan(record: PlanRecord) -> StandingPlan | None:
    """The stored plan's speeds and forces, placing a re-plan's tangents: from its compact copy
    in the store, else (a plan stored by an earlier release) from its response; None if
    unreadable."""
    try:
        windows = json.loads(record.windows_json)
        if "standing" in windows:
            return StandingPlan.from_stored(windows["standing"])
        response = PlanResponse.model_validate_json(record.response_json)
        return StandingPlan.from_response(response, windows)
    except (ValidationError, ValueError, KeyError, TypeError):  # binascii.Error is a ValueError
        return None


router = APIRouter(route_class=KeyFirstRoute, tags=["replan"])


@router.post(
    "/replan",
    name="replan",
    summary="Re-plan the rest of the run from the train's state under new rail conditions",
    response_model=PlanResponse,
    responses=problem_responses(NOT_FOUND, *SOLVE_PROBLEMS),
    dependencies=SOLVING,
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
    with request_deadline(request, settings) as left_s:
        standing = None
        if body.plan_id is not None:
            record = await runtime.stored(body.plan_id)
            base = request_of(record)
            standing = standing_plan(record)
        else:
            assert body.plan_request is not None  # the model holds exactly one of the two
            base = body.plan_request
        try:
            resolved = body.resolve(base)
        except ValueError as exc:
            raise validation_problem([error_field((), str(exc))]) from None
        check_segments(resolved, settings, "" if body.plan_id else "plan_request.")
        job = dataclasses.replace(
            plan_job(resolved, settings, left_s),
            state=body.state,
            replanned_from=body.plan_id,
            standing=standing,
            replan_options=body.options,
        )
        return plan_answer(await runtime.plan(job))
