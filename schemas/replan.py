"""Re-plan request: where the train is now, which plan it follows and the rail conditions ahead."""

from __future__ import annotations

from typing import Annotated

from pydantic import Field, model_validator

from schemas.base import MAX_LIST_LENGTH, NonNegativeFinite, RequestModel
from schemas.line import RailConditionSpan, check_rail_conditions
from schemas.plan import PlanRequest, check_plan_source

PlanId = Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[0-9A-Za-z_-]+$")]

MIN_TRACK_AHEAD_M = 50.0
"""Track a re-plan needs ahead of the train (m): closer to the stop the driver only stops."""
MAX_LATENESS_RUNNING_TIMES = 1.0
"""How many whole running times a state may be late before its clock counts as wrong."""


class RunState(RequestModel):
    """The train as the DAS measures it: line position, speed and time since departure."""

    position_m: NonNegativeFinite = Field(description="Position in line coordinates (m).")
    speed_mps: Annotated[float, Field(ge=0, le=600 / 3.6, allow_inf_nan=False)] = Field(
        description="Train speed (m/s)."
    )
    elapsed_s: NonNegativeFinite = Field(description="Time since departure (s).")
    wheel_speed_mps: Annotated[float | None, Field(ge=0, le=700 / 3.6, allow_inf_nan=False)] = (
        Field(
            default=None,
            description="Measured wheel rim speed (m/s); the planner does not use it yet.",
        )
    )


class ReplanRequest(RequestModel):
    """Re-plan the rest of the run from `state` under a new full set of `rail_conditions`.

    The plan is named by `plan_id` (a stored plan) or sent inline as `plan_request`: exactly one.
    """

    plan_id: PlanId | None = None
    plan_request: PlanRequest | None = None
    state: RunState
    rail_conditions: Annotated[list[RailConditionSpan], Field(max_length=MAX_LIST_LENGTH)] = Field(
        description="The rail conditions of the whole line as now known (they replace the plan's)."
    )

    @model_validator(mode="after")
    def _check_plan(self) -> ReplanRequest:
        check_plan_source(self.plan_id, self.plan_request)
        if self.plan_request is not None:
            self.check_against(self.plan_request)
        return self

    def check_against(self, request: PlanRequest) -> None:
        """Check the state and the rail conditions against the plan's line and timetable.

        Raises ValueError whose message starts with the offending field and says the fix.
        """
        length_m = request.line.length_m
        if self.state.position_m > length_m - MIN_TRACK_AHEAD_M:
            raise ValueError(
                f"state.position_m = {self.state.position_m:g} m is less than "
                f"{MIN_TRACK_AHEAD_M:g} m before the line end (line.length_m = {length_m:g} m): "
                "the train is stopping; re-plan only with more track ahead"
            )
        running_time_s = request.timetable.running_time_s
        late_limit_s = running_time_s * (1 + MAX_LATENESS_RUNNING_TIMES)
        if self.state.elapsed_s > late_limit_s:
            raise ValueError(
                f"state.elapsed_s = {self.state.elapsed_s:g} s is more than a whole running time "
                f"past the timetable ({running_time_s:g} s): send the time since departure"
            )
        check_rail_conditions(self.rail_conditions, length_m, "rail_conditions")

    def resolve(self, request: PlanRequest) -> PlanRequest:
        """The plan's request with the new rail conditions, after `check_against`."""
        self.check_against(request)
        resolved = request.model_copy(update={"rail_conditions": list(self.rail_conditions)})
        resolved.check_mesh()
        return resolved
