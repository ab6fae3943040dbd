"""What a plan's page draws besides the plan itself: the line under the train and its timetable."""

from __future__ import annotations

from pydantic import AwareDatetime, Field

from schemas.base import WireModel
from schemas.journey import Stop, TimingPoint
from schemas.line import RailConditionSpan

Floats = list[float]


class SpanView(WireModel):
    """A stretch [start_m, end_m) of the line (m)."""

    start_m: float
    end_m: float


class RouteView(WireModel):
    """The line and timetable of a stored plan, on the plan's mesh (line coordinates, m)."""

    plan_id: str
    line_length_m: float
    train_length_m: float
    altitude_m: Floats = Field(
        description="Height of the track at each of the plan's nodes above the line start (m), "
        "from the line's gradients."
    )
    line_limit_kmh: Floats = Field(
        description="Per segment: the line's limit at the head (restrictions included), before "
        "the train's length holds it until the tail clears; the plan's speed_limit_mps is that."
    )
    gradient_permille: Floats = Field(
        description="Per segment: the mean gradient under the train plus the curve equivalent (‰)."
    )
    rail_conditions: list[RailConditionSpan]
    neutral_sections: list[SpanView]
    motor_off: list[SpanView] = Field(
        description="Head positions where a neutral section cuts the motor."
    )
    tunnels: list[SpanView]
    stops: list[Stop]
    timing_points: list[TimingPoint]
    departure_time: AwareDatetime | None = None
