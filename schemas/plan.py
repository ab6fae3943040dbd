"""Plan request and response: the one vocabulary the solver, CLI and service share."""

from __future__ import annotations

import itertools
from collections.abc import Sequence
from enum import StrEnum
from typing import Annotated, Any

from pydantic import AwareDatetime, ConfigDict, Discriminator, Field, Tag, model_validator

from schemas.base import MAX_LIST_LENGTH, MAX_SEGMENTS, PositiveFinite, RequestModel, WireModel
from schemas.line import (
    MIN_LINE_LENGTH_M,
    Line,
    RailCondition,
    RailConditionSpan,
    Timetable,
    check_rail_conditions,
)
from schemas.train import TRAIN_PRESETS, TrainPreset, TrainSpec

MIN_CHANGE_SPACING_M = 0.01
"""Closest two distinct change points may lie (m): each starts a mesh segment."""
MIN_MEAN_SPEED_KMH = 5.0
"""Slowest mean speed a timetable may ask for (km/h)."""
MAX_REQUEST_WARNINGS = 100
MAX_WARNING_CHARS = 500
"""Caps on a request's `warnings`: entries, characters each."""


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


class Backend(StrEnum):
    """`direct`: the program assembled straight into Clarabel (production); `cvxpy`: the same
    terms as cvxpy expressions, solved by `cvxpy_solver`."""

    direct = "direct"
    cvxpy = "cvxpy"


class PlanOptions(RequestModel):
    """How to discretise, which model to solve and with which backend."""

    model: Annotated[ModelKind, Field(strict=False)] = ModelKind.adhesion
    segment_length_m: Annotated[float, Field(ge=1, le=100_000, allow_inf_nan=False)] = 100.0
    segments: Annotated[int | None, Field(ge=2, le=MAX_SEGMENTS)] = None
    accuracy: Annotated[Accuracy, Field(strict=False)] = Accuracy.fast
    wheelset: Annotated[WheelsetForm, Field(strict=False)] = WheelsetForm.linearised
    safety_factor: Annotated[float, Field(ge=0.1, le=1, allow_inf_nan=False)] = 0.9
    penalty_lambda: Annotated[float, Field(ge=0, le=1e6, allow_inf_nan=False)] = 120.0
    node_envelope: Annotated[
        bool,
        Field(
            description="Hold the motor force within its envelope at both node speeds of every "
            "segment (within 0.5 %), not only at the segment's mean speed."
        ),
    ] = True
    backend: Annotated[Backend, Field(strict=False)] = Backend.direct
    cvxpy_solver: Annotated[
        str,
        Field(
            pattern=r"^[A-Z][A-Z0-9_]{0,31}$",
            description="With `backend: cvxpy`: an installed cvxpy solver that takes "
            "second-order cones (CLARABEL, ECOS, SCS, MOSEK, GUROBI …).",
        ),
    ] = "CLARABEL"


def _train_tag(value: Any) -> str:
    if isinstance(value, dict):
        return "preset" if "preset" in value else "spec"
    return "preset" if isinstance(value, TrainPreset) else "spec"


TrainField = Annotated[
    Annotated[TrainPreset, Tag("preset")] | Annotated[TrainSpec, Tag("spec")],
    Discriminator(_train_tag),
]


def _check_spacing(points: list[tuple[float, str]]) -> None:
    """Raise ValueError when two distinct change points are closer than `MIN_CHANGE_SPACING_M`."""
    for (a, field_a), (b, field_b) in itertools.pairwise(points):
        if 0 < b - a < MIN_CHANGE_SPACING_M:
            raise ValueError(
                f"{field_b} = {b:g} m is {b - a:.3g} m from {field_a} ({a:g} m): change points "
                f"must coincide or lie at least {MIN_CHANGE_SPACING_M:g} m apart"
            )


def segments_per_piece(edges_m: Sequence[float], target_m: float) -> list[int]:
    """Segments of each piece between successive mesh cuts: its length over the target segment
    length, rounded, at least one. The mesh and the segment cap count with this one rule."""
    return [max(1, round((b - a) / target_m)) for a, b in itertools.pairwise(edges_m)]


def check_segment_count(request: PlanRequest, cap: int) -> None:
    """Raise ValueError naming the option to change when the request meshes above `cap`."""
    n = request.segment_count()
    if n <= cap:
        return
    o = request.options
    change_points = n > (o.segments or request.line.length_m / o.segment_length_m) + 1
    if o.segments:
        asked = f"options.segments = {o.segments}"
    else:
        asked = f"options.segment_length_m = {o.segment_length_m:g} m"
    why = " (every change point starts a segment)" if change_points else ""
    raise ValueError(
        f"{asked} gives {n} segments on {request.line.length_m:g} m{why}, above the cap of "
        f"{cap}: use fewer segments, a longer segment_length_m or fewer change points"
    )


class AdviceOptions(RequestModel):
    """How the plan's regimes are merged into advice lines a driver can follow."""

    min_duration_s: Annotated[float, Field(ge=0, le=600, allow_inf_nan=False)] = Field(
        default=10.0,
        description="Shortest advice line (s); shorter ones merge into their neighbours (a brake "
        "is lengthened, never dropped), but for the braking to a standstill.",
    )


class PlanRequest(RequestModel):
    """Everything needed to plan one run between two stops."""

    train: TrainField = TrainPreset(preset="CRH380AL")
    line: Line
    timetable: Timetable
    rail_conditions: Annotated[list[RailConditionSpan], Field(max_length=MAX_LIST_LENGTH)] = []
    options: PlanOptions = PlanOptions()
    advice_options: AdviceOptions = AdviceOptions()
    warnings: Annotated[
        list[Annotated[str, Field(max_length=MAX_WARNING_CHARS)]],
        Field(
            max_length=MAX_REQUEST_WARNINGS,
            description="Notes on how the request was made (e.g. assumed train data); echoed in "
            "the answer's warnings",
        ),
    ] = []

    @model_validator(mode="after")
    def _check_against_line(self) -> PlanRequest:
        check_rail_conditions(self.rail_conditions, self.line.length_m, "rail_conditions")
        spec = self.train_spec
        self.check_mesh()
        self._check_journey()
        length_m, running_time_s = self.line.length_m, self.timetable.running_time_s
        running_time_s -= sum(stop.dwell_s for stop in self.timetable.stops)
        mean_kmh = 3.6 * length_m / running_time_s
        if mean_kmh < MIN_MEAN_SPEED_KMH:
            raise ValueError(
                f"timetable.running_time_s = {running_time_s:g} s is a mean speed of "
                f"{mean_kmh:.2g} km/h over {length_m:g} m, below {MIN_MEAN_SPEED_KMH:g} km/h: "
                f"give at most {3.6 * length_m / MIN_MEAN_SPEED_KMH:.0f} s"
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

    def check_mesh(self) -> None:
        """Check the change points' spacing and the segment cap (ValueError naming the field).

        Call it on a copy with new rail conditions: `model_copy` does not validate.
        """
        _check_spacing(self.change_points())
        check_segment_count(self, MAX_SEGMENTS)

    def _check_journey(self) -> None:
        """Stops and timing points on the line, dwell within the running time, train on the line."""
        tt, length_m = self.timetable, self.line.length_m
        for k, stop in enumerate(tt.stops):
            if stop.position_m > length_m - MIN_LINE_LENGTH_M:
                raise ValueError(
                    f"timetable.stops[{k}].position_m = {stop.position_m:g} m is not "
                    f"{MIN_LINE_LENGTH_M:g} m before the line end (line.length_m = {length_m:g} "
                    "m): a run between two stops is at least that long"
                )
        for k, point in enumerate(tt.timing_points):
            if point.position_m > length_m:
                raise ValueError(
                    f"timetable.timing_points[{k}].position_m = {point.position_m:g} m is beyond "
                    f"the line end ({length_m:g} m): give a position on the line"
                )
        dwell = sum(stop.dwell_s for stop in tt.stops)
        if dwell >= tt.running_time_s:
            raise ValueError(
                f"timetable.running_time_s = {tt.running_time_s:g} s does not exceed the dwell at "
                f"the stops ({dwell:g} s): the running time is the arrival at the line end, dwell "
                "included"
            )
        train_m = self.train_spec.length_m
        if train_m >= length_m:
            raise ValueError(
                f"train.length_m = {train_m:g} m is not shorter than the line ({length_m:g} m): "
                "plan a longer line or check the train length"
            )

    def change_points(self) -> list[tuple[float, str]]:
        """Every position where the mesh must cut, with the field that puts it there, sorted."""
        line = self.line
        out = [(0.0, "the line start"), (line.length_m, "line.length_m")]
        starts: dict[str, list[float]] = {
            "speed_limits": [s.start_m for s in line.speed_limits],
            "gradients": [g.start_m for g in line.gradients],
            "curves": [c.start_m for c in line.curves],
        }
        for what, positions in starts.items():
            out += [(x, f"line.{what}[{k}].start_m") for k, x in enumerate(positions)]
        for k, span in enumerate(self.rail_conditions):
            out += [
                (span.start_m, f"rail_conditions[{k}].start_m"),
                (span.end_m, f"rail_conditions[{k}].end_m"),
            ]
        return sorted(out)

    def segment_count(self) -> int:
        """Mesh segments of the whole line as the planner splits it (grading adds up to 6).

        Every change of limit, gradient, curve or rail condition starts a segment, so many list
        entries give many segments whatever `segment_length_m` says.
        """
        o, length_m = self.options, self.line.length_m
        points = [position for position, _ in self.change_points()]
        train_m = self.train_spec.length_m
        if train_m > 0:
            points += [p + train_m for p in points if p + train_m < length_m]
        tt, line = self.timetable, self.line
        points += [s.position_m for s in tt.stops] + [p.position_m for p in tt.timing_points]
        for span in [*line.speed_restrictions, *line.tunnels, *line.neutral_sections]:
            points += [span.start_m, span.end_m]
        target = length_m / o.segments if o.segments else o.segment_length_m
        return sum(segments_per_piece(sorted(set(points)), target))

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


class AdviceReason(StrEnum):
    """Why an advice line asks for its regime, as the cab shows it.

    `limit_ahead`: braking or coasting for a lower limit; `speed_limit`: reaching or holding the
    limit; `stop`: braking or coasting to a standstill; `timing_point`: the line ends at a timing
    point with a window; `wet_rail`: the force rides the adhesion limit of a rail that is not dry;
    `neutral_section`: the motor is off; `gradient`: the gradient sets the force (holding speed
    or coasting on a grade); `timetable`: running to the timetable (anything else).
    """

    limit_ahead = "limit_ahead"
    speed_limit = "speed_limit"
    stop = "stop"
    timing_point = "timing_point"
    wet_rail = "wet_rail"
    neutral_section = "neutral_section"
    gradient = "gradient"
    timetable = "timetable"


class Advice(WireModel):
    """One line of driver advice: a regime to hold over a stretch, when, and why."""

    start_m: float
    end_m: float
    start_time_s: float = Field(description="When the train enters the stretch (s, plan clock).")
    end_time_s: float = Field(description="When it leaves it, or comes to rest there (s).")
    regime: Regime
    target_speed_kmh: float = Field(
        description="Speed at the end of the stretch (the mean speed when cruising)."
    )
    reason: AdviceReason
    regen_share: float | None = Field(
        default=None,
        description="Regenerative share of the braking force over the stretch (0–1, by "
        "force × distance); null where the stretch does not brake.",
    )


class ModeBounds(WireModel):
    """The McCormick box used for one rail mode (ψ: speed decay, γ: creep curve)."""

    rail_condition: RailCondition
    psi_lower: float
    psi_upper: float
    gamma_lower: float
    gamma_upper: float
    from_cache: bool
    windows_from_cache: bool | None = Field(
        default=None,
        description="A refined plan started from the windows earlier refinements learned for "
        "this train, mode and safety factor (None: a fast plan, no windows).",
    )


class Check(WireModel):
    """One a-posteriori physics check (docs/model.md §5): the figure, its limit and the verdict."""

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
    solves_saved: int = Field(
        default=0,
        description="Solves the learned windows saved: those of the refinement that learned "
        "them, less this plan's.",
    )


class Timings(WireModel):
    """Wall times (ms): `build` the programs' assembly and `solve` Clarabel's setup and iterations,
    of the plan answered; `total` the whole plan or re-plan, from the request's start (a
    re-plan's grading and any plan it tried first included) to its answer."""

    build: float
    solve: float
    total: float


class StopTime(WireModel):
    """When the plan stands at an intermediate stop (s from the journey's departure)."""

    name: str
    position_m: float
    arrival_s: float
    departure_s: float
    arrival_time: AwareDatetime | None = None
    departure_time: AwareDatetime | None = None
    predicted_delay_s: float | None = Field(
        default=None, description="A delayed re-plan: arrival after the window's latest (s)."
    )


class TimingPointTime(WireModel):
    """When the plan passes a timing point, and its margin to the window (s)."""

    name: str
    position_m: float
    time_s: float
    earliest_s: float | None = None
    latest_s: float | None = None
    slack_s: float | None = Field(
        default=None, description="Distance to the nearer edge of the window (s); none if open."
    )
    time: AwareDatetime | None = None


class Leg(WireModel):
    """One leg of the journey, stop to stop (the line's start and end count as stops)."""

    model_config = ConfigDict(
        serialize_by_alias=True, validate_by_name=True, validate_by_alias=True
    )

    from_: str = Field(alias="from")
    to: str
    energy_kwh: float
    running_time_s: float


class CoarseSpan(WireModel):
    """A stretch meshed coarser than the request's segment length (a graded re-plan): the plan
    cruises or coasts there, as exact in energy but with fewer profile points."""

    start_m: float
    end_m: float
    segments: int
    longest_segment_m: float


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
    stops: list[StopTime] = []
    timing_points: list[TimingPointTime] = []
    legs: list[Leg] = []
    advice: list[Advice]
    bounds: list[ModeBounds]
    adhesion_accuracy: AdhesionAccuracy | None = None
    checks: list[Check]
    checks_passed: bool = Field(description="Every enforced check passed.")
    warnings: list[str] = []
    predicted_delay_s: float | None = None
    replanned_from: str | None = None
    time_price_kwh_per_s: float | None = Field(
        default=None,
        description="Energy one more second of running time would save (kWh/s): the running "
        "time's dual, what a receding-horizon re-plan prices the time beyond its horizon at.",
    )
    coarse_spans: list[CoarseSpan] = []
    horizon_end_m: float | None = Field(
        default=None, description="Where a receding-horizon re-plan ends (m); None: the line end."
    )
    horizon_time_left_s: float | None = Field(
        default=None,
        description="The running time a horizon re-plan leaves to the track beyond it (s).",
    )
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
