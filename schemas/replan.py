"""Re-plan request: where the train is now, which plan it follows and the rail conditions ahead."""

from __future__ import annotations

import json
from enum import StrEnum
from typing import Annotated

from pydantic import Field, model_validator

from schemas.base import MAX_LIST_LENGTH, NonNegativeFinite, RequestModel
from schemas.journey import MAX_JOURNEY_ITEMS, Name, SpeedRestriction, Time
from schemas.line import RailConditionSpan, check_rail_conditions
from schemas.plan import PlanRequest, check_plan_source

PlanId = Annotated[str, Field(min_length=1, max_length=64, pattern=r"^[0-9A-Za-z_-]+$")]

MIN_TRACK_AHEAD_M = 50.0
"""Track a re-plan needs ahead of the train (m): closer to the stop the driver only stops."""
MAX_LATENESS_RUNNING_TIMES = 1.0
"""How many whole running times a state may be late before its clock counts as wrong."""
MIN_HORIZON_M = 5_000.0
"""The shortest receding horizon (m): shorter, the time price decides more than the track."""


class ReplanMesh(StrEnum):
    """`graded`: the plan's segment length near the train, before stops, over brakings and
    around rail-condition changes, up to 2 km between; `uniform`: the plan's segment length
    throughout."""

    graded = "graded"
    uniform = "uniform"


class ReplanOptions(RequestModel):
    """How a re-plan meshes the rest of the line, and how far it plans."""

    replan_mesh: Annotated[ReplanMesh, Field(strict=False)] = ReplanMesh.graded
    horizon_m: Annotated[
        float | None, Field(ge=MIN_HORIZON_M, le=10_000_000, allow_inf_nan=False)
    ] = Field(
        default=None,
        description="Plan only this far ahead of the train (m), pricing the time beyond at the "
        "standing plan's energy per second of running time; it reaches past every rail-condition "
        "change. Omitted: plan to the line end.",
    )


class RunState(RequestModel):
    """The train as the DAS measures it: line position, speed and time since departure."""

    position_m: NonNegativeFinite = Field(description="Position in line coordinates (m).")
    speed_mps: Annotated[float, Field(ge=0, le=600 / 3.6, allow_inf_nan=False)] = Field(
        description="Train speed (m/s)."
    )
    elapsed_s: NonNegativeFinite = Field(description="Time since departure (s).")
    dwell_left_s: Annotated[float, Field(ge=0, le=86_400, allow_inf_nan=False)] = Field(
        default=0.0,
        description="Standing at a stop: the dwell still to serve before departing (s).",
    )
    wheel_speed_mps: Annotated[float | None, Field(ge=0, le=700 / 3.6, allow_inf_nan=False)] = (
        Field(
            default=None,
            description="Measured wheel rim speed (m/s); the planner does not use it yet.",
        )
    )


class StopWindow(RequestModel):
    """New windows for a stop of the plan, named as in its timetable (s from departure)."""

    name: Name
    earliest_arrival_s: Time | None = None
    latest_arrival_s: Time | None = None
    earliest_departure_s: Time | None = None


class TimingPointWindow(RequestModel):
    """A new passing window for a timing point of the plan, named as in its timetable."""

    name: Name
    earliest_s: Time | None = None
    latest_s: Time | None = None


class ReplanRequest(RequestModel):
    """Re-plan the rest of the run from `state` under what changed: the rail conditions, the
    temporary speed restrictions, windows of stops or timing points, the running time. Whatever
    is omitted stays as the plan had it.

    The plan is named by `plan_id` (a stored plan) or sent inline as `plan_request`: exactly one.
    """

    plan_id: PlanId | None = None
    plan_request: PlanRequest | None = None
    state: RunState
    rail_conditions: Annotated[
        list[RailConditionSpan] | None, Field(max_length=MAX_LIST_LENGTH)
    ] = Field(
        default=None,
        description="The rail conditions of the whole line as now known (they replace the "
        "plan's); omitted: unchanged.",
    )
    speed_restrictions: Annotated[
        list[SpeedRestriction] | None, Field(max_length=MAX_JOURNEY_ITEMS)
    ] = Field(
        default=None,
        description="The full new set of temporary speed restrictions; omitted: unchanged.",
    )
    stop_windows: Annotated[list[StopWindow], Field(max_length=MAX_JOURNEY_ITEMS)] = Field(
        default=[], description="New windows for stops, by name (they replace the stop's)."
    )
    timing_point_windows: Annotated[
        list[TimingPointWindow], Field(max_length=MAX_JOURNEY_ITEMS)
    ] = Field(default=[], description="New windows for timing points, by name.")
    running_time_s: Annotated[float | None, Field(ge=1, le=7 * 86_400, allow_inf_nan=False)] = (
        Field(default=None, description="A new arrival time at the line end (s from departure).")
    )
    options: ReplanOptions = ReplanOptions()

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
        if self.rail_conditions is not None:
            check_rail_conditions(self.rail_conditions, length_m, "rail_conditions")
        tt = request.timetable
        for where, asked, what, names in (
            (
                "stop_windows",
                [w.name for w in self.stop_windows],
                "stop",
                [s.name for s in tt.stops],
            ),
            (
                "timing_point_windows",
                [w.name for w in self.timing_point_windows],
                "timing point",
                [p.name for p in tt.timing_points],
            ),
        ):
            for k, name in enumerate(asked):
                if name not in names:
                    raise ValueError(
                        f"{where}[{k}].name = {name!r} is not a {what} of the plan: use one of "
                        f"{sorted(names)}"
                    )

    def resolve(self, request: PlanRequest) -> PlanRequest:
        """The plan's request with what changed, validated again as a whole."""
        self.check_against(request)
        data = request.model_dump(mode="json", by_alias=True)
        if self.rail_conditions is not None:
            data["rail_conditions"] = [s.model_dump(mode="json") for s in self.rail_conditions]
        if self.speed_restrictions is not None:
            data["line"]["speed_restrictions"] = [
                r.model_dump(mode="json") for r in self.speed_restrictions
            ]
        tt = data["timetable"]
        for w in self.stop_windows:
            stop = next(s for s in tt["stops"] if s["name"] == w.name)
            stop.update(w.model_dump(mode="json", exclude={"name"}))
        for tw in self.timing_point_windows:
            point = next(p for p in tt["timing_points"] if p["name"] == tw.name)
            point.update(tw.model_dump(mode="json", exclude={"name"}))
        if self.running_time_s is not None:
            tt["running_time_s"] = self.running_time_s
        return PlanRequest.model_validate_json(json.dumps(data))
