"""Line profile, timetable and rail conditions as a request carries them."""

from __future__ import annotations

from enum import StrEnum
from typing import Annotated

from pydantic import BeforeValidator, Field, WithJsonSchema, model_validator

from schemas.base import (
    MAX_LIST_LENGTH,
    NonNegativeFinite,
    PositiveFinite,
    RequestModel,
    check_change_points,
)

MIN_LINE_LENGTH_M = 100.0
"""Shortest run between two stops the planner accepts (m)."""
MIN_SPEED_LIMIT_KMH = 5.0
"""Lowest speed limit the planner accepts (km/h)."""


class SpeedLimit(RequestModel):
    """A speed limit that holds from `start_m` to the next entry's start (or the line end)."""

    start_m: NonNegativeFinite
    limit_kmh: Annotated[float, Field(ge=MIN_SPEED_LIMIT_KMH, le=600, allow_inf_nan=False)]


class Gradient(RequestModel):
    """A gradient in per mille, positive uphill, from `start_m` to the next entry's start."""

    start_m: NonNegativeFinite
    gradient_permille: Annotated[float, Field(ge=-100, le=100, allow_inf_nan=False)]


class Curve(RequestModel):
    """A curve radius from `start_m` to the next start; `radius_m` null is straight track."""

    start_m: NonNegativeFinite
    radius_m: Annotated[float | None, Field(ge=100, allow_inf_nan=False)] = None


class Line(RequestModel):
    """The track between two stops: length, speed limits, gradients and curves."""

    length_m: Annotated[float, Field(ge=MIN_LINE_LENGTH_M, le=2_000_000, allow_inf_nan=False)]
    speed_limits: Annotated[list[SpeedLimit], Field(min_length=1, max_length=MAX_LIST_LENGTH)]
    gradients: Annotated[list[Gradient], Field(max_length=MAX_LIST_LENGTH)] = [
        Gradient(start_m=0, gradient_permille=0)
    ]
    curves: Annotated[list[Curve], Field(max_length=MAX_LIST_LENGTH)] = []

    @model_validator(mode="after")
    def _check_positions(self) -> Line:
        for what, items in (
            ("speed_limits", self.speed_limits),
            ("gradients", self.gradients),
            ("curves", self.curves),
        ):
            if what == "curves" and not items:
                continue
            starts = [item.start_m for item in items]
            check_change_points(starts, what)
            if starts[-1] >= self.length_m:
                raise ValueError(
                    f"{what}[{len(starts) - 1}].start_m = {starts[-1]:g} m is not inside the line "
                    f"(length_m = {self.length_m:g} m): every start must be below length_m"
                )
        return self


class Timetable(RequestModel):
    """The running time between the stops and the speeds at both ends."""

    running_time_s: Annotated[float, Field(ge=1, le=86_400, allow_inf_nan=False)]
    start_speed_kmh: Annotated[float, Field(ge=0, le=600, allow_inf_nan=False)] = 0.0
    end_speed_kmh: Annotated[float, Field(ge=0, le=600, allow_inf_nan=False)] = 0.0


class RailCondition(StrEnum):
    """Low-adhesion categories as SFERA carries them for a DAS (after EN 15595)."""

    dry = "dry"
    dry_medium = "dry_medium"
    dry_low = "dry_low"
    low_adhesion = "low_adhesion"
    very_low_adhesion = "very_low_adhesion"
    extremely_low_adhesion = "extremely_low_adhesion"


CONDITION_ALIASES = {"wet": RailCondition.low_adhesion}


def _resolve_alias(value: object) -> object:
    if isinstance(value, str):
        return CONDITION_ALIASES.get(value, value)
    return value


ConditionInput = Annotated[
    RailCondition,
    Field(strict=False),
    BeforeValidator(_resolve_alias),
    WithJsonSchema(
        {
            "type": "string",
            "enum": [*RailCondition, *CONDITION_ALIASES],
            "description": "A rail condition; `wet` is an alias of `low_adhesion`.",
        }
    ),
]


class RailConditionSpan(RequestModel):
    """A stretch `[start_m, end_m)` of the line with one rail condition (`wet` = `low_adhesion`)."""

    start_m: NonNegativeFinite
    end_m: PositiveFinite
    condition: ConditionInput

    @model_validator(mode="after")
    def _check_order(self) -> RailConditionSpan:
        if self.end_m <= self.start_m:
            raise ValueError(
                f"end_m = {self.end_m:g} m must be greater than start_m = {self.start_m:g} m"
            )
        return self


def check_rail_conditions(spans: list[RailConditionSpan], length_m: float, where: str) -> None:
    """Check that the spans are sorted, do not overlap and lie inside the line."""
    for k, span in enumerate(spans):
        if span.end_m > length_m:
            raise ValueError(
                f"{where}[{k}].end_m = {span.end_m:g} m is beyond the line end "
                f"(line.length_m = {length_m:g} m): clip the span to the line"
            )
        if k and span.start_m < spans[k - 1].end_m:
            raise ValueError(
                f"{where}[{k}] starts at {span.start_m:g} m, before {where}[{k - 1}] ends at "
                f"{spans[k - 1].end_m:g} m: sort the spans by start_m and remove overlaps"
            )
