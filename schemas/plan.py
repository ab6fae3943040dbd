"""Plan request and response: the one vocabulary the solver, CLI and service share."""

from __future__ import annotations

from enum import StrEnum
from typing import Annotated, Any

from pydantic import Discriminator, Field, Tag, model_validator

from schemas.base import MAX_LIST_LENGTH, MAX_SEGMENTS, PositiveFinite, WireModel
from schemas.line import Line, RailCondition, RailConditionSpan, Timetable, check_rail_conditions
from schemas.train import TRAIN_PRESETS, TrainPreset, TrainSpec


class ModelKind(StrEnum):
    """`conventional`: motor force = rail force (paper Model 1); `adhesion`: wheelset and creep."""

    conventional = "conventional"
    adhesion = "adhesion"


class Accuracy(StrEnum):
    """`fast`: one adhesion solve on cached per-mode bounds; `refined`: iterated windows."""

    fast = "fast"
    refined = "refined"


class WheelsetForm(StrEnum):
    """`linearised`: wheelset balance linearised around the train; `paper`: ω, βω ≥ ω², penalty."""

    linearised = "linearised"
    paper = "paper"


class PlanOptions(WireModel):
    """How to discretise and which model to solve."""

    model: ModelKind = ModelKind.adhesion
    segment_length_m: Annotated[float, Field(ge=1, le=100_000, allow_inf_nan=False)] = 100.0
    segments: Annotated[int | None, Field(ge=2, le=MAX_SEGMENTS)] = None
    accuracy: Accuracy = Accuracy.fast
    wheelset: WheelsetForm = WheelsetForm.linearised
    safety_factor: Annotated[float, Field(gt=0, le=1, allow_inf_nan=False)] = 0.9
    penalty_lambda: Annotated[float, Field(ge=0, le=1e6, allow_inf_nan=False)] = 120.0


def _train_tag(value: Any) -> str:
    if isinstance(value, dict):
        return "preset" if "preset" in value else "spec"
    return "preset" if isinstance(value, TrainPreset) else "spec"


TrainField = Annotated[
    Annotated[TrainPreset, Tag("preset")] | Annotated[TrainSpec, Tag("spec")],
    Discriminator(_train_tag),
]


class PlanRequest(WireModel):
    """Everything needed to plan one run between two stops."""

    train: TrainField = TrainPreset(preset="CRH380AL")
    line: Line
    timetable: Timetable
    rail_conditions: Annotated[list[RailConditionSpan], Field(max_length=MAX_LIST_LENGTH)] = []
    options: PlanOptions = PlanOptions()

    @model_validator(mode="after")
    def _check_against_line(self) -> PlanRequest:
        check_rail_conditions(self.rail_conditions, self.line.length_m, "rail_conditions")
        spec = self.train_spec
        n = self.options.segments or self.line.length_m / self.options.segment_length_m
        if n > MAX_SEGMENTS:
            raise ValueError(
                f"options.segment_length_m = {self.options.segment_length_m:g} m gives about "
                f"{n:.0f} segments on {self.line.length_m:g} m, above the cap of {MAX_SEGMENTS}: "
                "use a longer segment_length_m or set options.segments"
            )
        first_limit = min(self.line.speed_limits[0].limit_kmh, spec.max_speed_kmh)
        if self.timetable.start_speed_kmh > first_limit:
            raise ValueError(
                f"timetable.start_speed_kmh = {self.timetable.start_speed_kmh:g} is above the "
                f"speed limit at 0 m ({first_limit:g} km/h): lower it to the limit"
            )
        last_limit = min(self.line.speed_limits[-1].limit_kmh, spec.max_speed_kmh)
        if self.timetable.end_speed_kmh > last_limit:
            raise ValueError(
                f"timetable.end_speed_kmh = {self.timetable.end_speed_kmh:g} is above the "
                f"speed limit at the line end ({last_limit:g} km/h): lower it to the limit"
            )
        return self

    @property
    def train_spec(self) -> TrainSpec:
        """The full train description, resolving a preset."""
        if isinstance(self.train, TrainPreset):
            return TRAIN_PRESETS[self.train.preset]
        return self.train


class PlanStatus(StrEnum):
    """`optimal`; `optimal_inaccurate` (solver's reduced tolerance, checks passed); `delayed`."""

    optimal = "optimal"
    optimal_inaccurate = "optimal_inaccurate"
    delayed = "delayed"


class Regime(StrEnum):
    """Driving regime of a segment as a DAS shows it."""

    traction = "traction"
    cruise = "cruise"
    coast = "coast"
    brake = "brake"


Floats = list[float]


class NodeProfile(WireModel):
    """Node values (N + 1 each), at the segment boundaries."""

    position_m: Floats
    time_s: Floats
    speed_mps: Floats
    speed_limit_mps: Floats


class SegmentProfile(WireModel):
    """Segment values (N each); forces are constant over a segment."""

    start_m: Floats
    end_m: Floats
    rail_condition: list[RailCondition]
    speed_mps: Floats = Field(description="Mean of the node speeds.")
    wheel_speed_mps: list[float | None] = Field(
        description="Wheel rim speed = speed + creep (true law); null where the law cannot grip."
    )
    creep_speed_mps: list[float | None] = Field(
        description="Creep the true law needs for the rail force (no k); null = beyond the peak."
    )
    creep_speed_model_mps: Floats = Field(description="Creep in the optimisation model.")
    motor_torque_nm: Floats = Field(description="All motors together, at the motor shafts.")
    motor_force_n: Floats = Field(description="Motor torque referred to the rail.")
    adhesion_force_n: Floats = Field(description="Rail force through the powered wheels.")
    mechanical_brake_force_n: Floats
    adhesion_limit_n: Floats = Field(description="k·μ_max(v)·W·g from the true law.")
    adhesion_coefficient: Floats = Field(description="adhesion_force_n / (W g).")
    energy_kwh: Floats = Field(description="Net electric energy of the segment.")
    regime: list[Regime]


class Profile(WireModel):
    nodes: NodeProfile
    segments: SegmentProfile


class Advice(WireModel):
    """One line of driver advice: a regime to hold over a stretch."""

    start_m: float
    end_m: float
    regime: Regime
    target_speed_kmh: float


class ModeBounds(WireModel):
    """The McCormick box used for one rail mode (ψ: speed decay, γ: creep curve)."""

    rail_condition: RailCondition
    psi_lower: float
    psi_upper: float
    gamma_lower: float
    gamma_upper: float
    from_cache: bool


class Check(WireModel):
    """One a-posteriori physics check (MODEL.md §5): the figure, its limit and the verdict."""

    name: str
    value: float
    limit: float
    passed: bool
    enforced: bool = Field(
        default=True, description="False for figures the model does not bind (reported only)."
    )
    detail: str = ""


class AdhesionAccuracy(WireModel):
    """How well the McCormick envelope matched the true law (paper eq. 41–42)."""

    err_ave: float
    err_max: float
    solves: int


class Timings(WireModel):
    build: float
    solve: float
    total: float


class PlanResponse(WireModel):
    """An energy-optimal plan with its profiles, advice and checks."""

    plan_id: str
    status: PlanStatus
    model: ModelKind
    accuracy: Accuracy
    wheelset: WheelsetForm
    service_version: str
    energy_kwh: float = Field(description="Net: traction minus regenerated (+ auxiliaries).")
    traction_energy_kwh: float
    regenerated_energy_kwh: float
    auxiliary_energy_kwh: float = 0.0
    creep_loss_kwh: float = 0.0
    running_time_s: float
    segments: int
    profile: Profile
    advice: list[Advice]
    bounds: list[ModeBounds]
    adhesion_accuracy: AdhesionAccuracy | None = None
    checks: list[Check]
    checks_passed: bool = Field(description="Every enforced check passed.")
    warnings: list[str] = []
    predicted_delay_s: float | None = None
    replanned_from: str | None = None
    timings_ms: Timings


class MinimumTimeResponse(WireModel):
    """The shortest running time the line and train allow."""

    minimum_running_time_s: PositiveFinite
    model: ModelKind
    segments: int


def check_plan_source(plan_id: str | None, plan_request: PlanRequest | None) -> None:
    """A re-plan or simulation names its plan exactly once: by `plan_id` or inline."""
    if (plan_id is None) == (plan_request is None):
        given = "both are set" if plan_id is not None else "neither is set"
        raise ValueError(
            f"plan_id: give exactly one of plan_id (a stored plan) or plan_request (the plan "
            f"inline): {given}"
        )
