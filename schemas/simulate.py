"""Closed-loop simulation request and response (docs/model.md §6): a plan on the actual rail."""

from __future__ import annotations

from enum import StrEnum
from typing import Annotated

from pydantic import Field, model_validator

from schemas.base import MAX_LIST_LENGTH, NonNegativeFinite, RequestModel, WireModel
from schemas.line import RailConditionSpan, check_rail_conditions
from schemas.plan import PlanRequest, check_plan_source

PLAN_ID_PATTERN = r"^[0-9A-Za-z_-]+$"
PlanId = Annotated[str, Field(min_length=1, max_length=64, pattern=PLAN_ID_PATTERN)]
CreepSpeed = Annotated[float | None, Field(gt=0, le=20, allow_inf_nan=False)]


class AntiSlipOptions(RequestModel):
    """Anti-slip / anti-slide controller: cut the powered-axle force while the creep is too high.

    The controller sees the creep `detection_delay_s` late; it cuts the force to `torque_fraction`
    of the demand when |vs| passes `detect_creep_mps` and restores it below `restore_creep_mps`.
    """

    torque_fraction: Annotated[float, Field(ge=0, le=1, allow_inf_nan=False)] = 0.2
    detect_creep_mps: CreepSpeed = Field(
        default=None, description="Detection threshold (m/s); null = the creep curve's peak."
    )
    restore_creep_mps: CreepSpeed = Field(
        default=None, description="Release threshold (m/s); null = half the detection threshold."
    )
    detection_delay_s: Annotated[float, Field(ge=0, le=5, allow_inf_nan=False)] = 0.0

    @model_validator(mode="after")
    def _check_thresholds(self) -> AntiSlipOptions:
        d, r = self.detect_creep_mps, self.restore_creep_mps
        if d is not None and r is not None and r > d:
            raise ValueError(
                f"restore_creep_mps = {r:g} m/s is above detect_creep_mps = {d:g} m/s: the "
                "controller would never release; give a restore threshold at or below detection"
            )
        return self


class Follow(StrEnum):
    """What the simulated driver follows: the plan's speeds and forces, or its advice lines (a
    driver holding each line's regime: `solver.advice.advice_run`)."""

    plan = "plan"
    advice = "advice"


class SimulateRequest(RequestModel):
    """Track a plan in time on the actual rail conditions (which may differ from the plan's).

    The plan is named by `plan_id` (a stored plan) or planned from `plan_request`: exactly one.
    `rail_conditions` null means the plan's own conditions.
    """

    plan_id: PlanId | None = None
    plan_request: PlanRequest | None = None
    rail_conditions: (
        Annotated[list[RailConditionSpan], Field(max_length=MAX_LIST_LENGTH)] | None
    ) = Field(default=None, description="Actual conditions of the whole line; dry elsewhere.")
    follow: Annotated[Follow, Field(strict=False)] = Follow.plan
    anti_slip: bool = True
    anti_slip_options: AntiSlipOptions = AntiSlipOptions()
    sample_s: Annotated[float, Field(ge=0.1, le=60, allow_inf_nan=False)] = 1.0
    step_s: Annotated[float, Field(ge=0.001, le=0.01, allow_inf_nan=False)] = 0.01

    @model_validator(mode="after")
    def _check_plan(self) -> SimulateRequest:
        check_plan_source(self.plan_id, self.plan_request)
        if self.plan_request is not None:
            self.check_against(self.plan_request)
        return self

    def check_against(self, request: PlanRequest) -> None:
        """Check the rail conditions against the plan's line (call it for a stored plan too).

        Raises ValueError whose message starts with the offending field and says the fix.
        """
        if self.rail_conditions is not None:
            check_rail_conditions(self.rail_conditions, request.line.length_m, "rail_conditions")


Floats = list[float]


class SimulationSeries(WireModel):
    """Sampled time series (every `sample_s`, plus the final state), SI units."""

    t_s: Floats
    position_m: Floats
    speed_mps: Floats
    reference_speed_mps: Floats = Field(description="The plan's speed at the train's position.")
    wheel_speed_mps: Floats = Field(description="Powered wheelset rim speed w = v + vs.")
    creep_speed_mps: Floats
    motor_force_n: Floats = Field(description="Motor force referred to the rail (after anti-slip).")
    adhesion_force_n: Floats = Field(description="Rail force through the powered wheels.")
    mechanical_brake_force_n: Floats = Field(description="Pneumatic brake, all axles (≤ 0).")


class SimulatedStop(WireModel):
    """An intermediate stop as the simulated train made it. Times are on the plan's clock (s from
    the journey's departure, like the plan's `stops`); the run starts at the plan's first node."""

    name: str
    position_m: float
    arrival_s: float = Field(description="When the train came to a standstill.")
    departure_s: float = Field(
        description="The plan's departure, or arrival_s + dwell_s if the train came in late."
    )
    planned_arrival_s: float
    planned_departure_s: float
    stop_error_m: float = Field(
        description="Where the head stood minus the stop position (m); positive: overrun."
    )
    delay_s: float = Field(description="arrival_s − planned_arrival_s.")
    departure_delay_s: float = Field(description="departure_s − planned_departure_s.")


class SimulateResponse(WireModel):
    """Energy, punctuality and slip of a plan tracked in closed loop."""

    plan_id: str | None = None
    energy_kwh: float = Field(description="Net: traction − regenerated + auxiliaries.")
    traction_energy_kwh: float = Field(description="∫ max(F_m w, 0) / η_tr dt.")
    regenerated_energy_kwh: float = Field(description="∫ η_rb max(−F_m w, 0) dt.")
    auxiliary_energy_kwh: float = 0.0
    creep_energy_kwh: float = Field(description="∫ f_ele vs dt: dissipated in the contact (wear).")
    mechanical_brake_energy_kwh: float = Field(description="∫ −f_mec v dt, lost in the brakes.")
    arrival_time_s: float = Field(description="Time at the line end (or when the run was cut).")
    delay_s: float = Field(description="arrival_time_s − the plan's running time.")
    reached_end: bool = Field(description="False: cut at 1.5 × the running time (timed out).")
    end_speed_mps: float
    slip_time_s: float = Field(description="Time with |vs| above the curve's peak creep.")
    slip_events: int = Field(description="Rising edges of |vs| > peak creep.")
    max_creep_speed_mps: float
    anti_slip: bool
    torque_cut_time_s: float = Field(description="Time the anti-slip controller cut the force.")
    stops: list[SimulatedStop] = Field(
        default=[], description="The intermediate stops the train reached, in order."
    )
    end_stop_error_m: float | None = Field(
        default=None,
        description="A plan that ends at a standstill: where the head stood minus the line end "
        "(m; positive: overrun); null when the plan ends at speed or the run was cut.",
    )
    max_overspeed_mps: float = Field(
        default=0.0,
        description="Highest speed above the limit under the whole train (the lowest over its "
        "length, restrictions and the train's maximum included), ≥ 0.",
    )
    max_overspeed_position_m: float | None = Field(
        default=None, description="Head position of max_overspeed_mps; null without overspeed."
    )
    step_s: NonNegativeFinite
    steps: int
    series: SimulationSeries
    warnings: list[str] = []
    wall_time_ms: float
