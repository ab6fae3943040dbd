"""Re-plan: the rest of the run from a measured state, on time or late."""

from __future__ import annotations

import dataclasses
import time
from typing import Any

import numpy as np

from schemas.plan import CoarseSpan, PlanRequest, PlanStatus, StopTime
from schemas.replan import ReplanMesh, ReplanOptions, RunState
from solver.adhesion import adhesion_coefficient_max
from solver.bounds import DEFAULT_CACHE, BoundsCache
from solver.errors import InfeasibleKind, ProgramInfeasible
from solver.feasibility import route_of
from solver.grading import (
    AROUND_CHANGE_M,
    Grading,
    braking_zones,
    gripping_changes,
    limit_braking_zones,
    planned_departure_zones,
    replan_grading,
    stop_zones,
)
from solver.horizon import horizon_of
from solver.mesh import Mesh
from solver.planner import GRADE_BELOW_MPS, PlanOutcome, plan, without_windows
from solver.runstate import RunStart, StandingPlan
from solver.terms.kinematics import WINDOW_TOL_S
from solver.train import G, TrainModel

COARSE_SHARE = 1.5
"""A segment longer than this many times the request's segment length is reported coarse."""


def replan(
    request: PlanRequest,
    state: RunState,
    *,
    plan_id: str,
    replanned_from: str | None,
    time_limit_s: float,
    cache: BoundsCache = DEFAULT_CACHE,
    standing: StandingPlan | None = None,
    options: ReplanOptions | None = None,
) -> PlanOutcome:
    """Plan from `state` to the line end in the time left (`running_time_s − elapsed_s`), through
    the stops ahead with their dwell and windows; a train standing at a stop departs after its
    `dwell_left_s`.

    `request` already carries what changed. When the time left is below the minimum, or a
    window ahead can no longer be met, the answer is the fastest run without the windows,
    `status: delayed`, with `predicted_delay_s` at the line end and per stop. A train too fast
    to brake for a limit ahead gets the hardest braking the train allows and a warning (and,
    where that braking costs more time than is left, the fastest run after it, or where its
    windows then leave no plan, the fastest run without them: `status: delayed` either way).
    `options.replan_mesh` graded (the default) meshes finely only where the speed turns
    (`solver.grading`); the response lists the coarse stretches. `options.horizon_m` plans only
    that far (`solver.horizon`), the time beyond priced at the reference plan's dual; a horizon
    plan that fails its checks gives way to the rest planned whole. `time_limit_s` covers all the
    plans a re-plan tries, and `timings_ms.total` the whole re-plan.
    Raises `ProgramInfeasible` when no run from the state exists (a grade it cannot climb).
    """
    started = time.perf_counter()
    options = options or ReplanOptions()
    fine_m = fine_segment_m(request, start_m=state.position_m)
    start = RunStart(
        position_m=state.position_m,
        speed_mps=state.speed_mps,
        elapsed_s=state.elapsed_s + state.dwell_left_s,
    )
    remaining_s = request.timetable.running_time_s - start.elapsed_s
    common: dict[str, Any] = {
        "start": start,
        "cache": cache,
        "time_limit_s": time_limit_s,
        "plan_id": plan_id,
        "allow_overspeed": True,
        "standing": standing,
        "grading": None,
        "started": started,
    }
    if options.replan_mesh is ReplanMesh.graded:
        common["grading"] = graded(request, start.position_m, standing)

    def answer(outcome: PlanOutcome, **update: Any) -> PlanOutcome:
        return _with(
            outcome,
            replanned_from=replanned_from,
            coarse_spans=coarse_spans(outcome.mesh, fine_m),
            **update,
        )

    if remaining_s > 0 and options.horizon_m is not None:
        try:
            horizon = horizon_of(
                request, start, remaining_s, options, standing, time_limit_s, started
            )
            if horizon is not None:
                ahead = plan(request, running_time_s=remaining_s, horizon=horizon, **common)
                if ahead.response.checks_passed:
                    return answer(ahead)
                # An end the train cannot reach as the reference does (a conventional
                # reference leaving a stop faster than the adhesion allows) leaves no exact
                # plan to it: the rest is planned whole.
        except ProgramInfeasible:
            pass  # the rest planned whole says how late the train runs, or why it cannot
    fastest: PlanOutcome | None = None
    if remaining_s > 0:
        try:
            planned = plan(request, running_time_s=remaining_s, **common)
            # The hardest braking may cost more time than is left: its plan is the fastest run.
            on_time_s = remaining_s + max(1e-3 * remaining_s, WINDOW_TOL_S)
            if planned.response.running_time_s <= on_time_s:
                return answer(planned)
            fastest = planned
        except ProgramInfeasible as exc:
            # A train too fast to brake in time whose windows are what leaves no plan (it runs
            # late already) gets the fastest run without them, with the hardest braking.
            too_fast = exc.kind is InfeasibleKind.start_speed and _has_windows(request)
            timetable = exc.kind in (InfeasibleKind.running_time, InfeasibleKind.timing_window)
            if not (timetable or too_fast):
                raise
    if fastest is None:
        fastest = plan(without_windows(request), minimum_time=True, **common)
    stops = [_delayed_stop(stop, request, standing) for stop in fastest.response.stops]
    # The minimum is rounded up by the planner, so a run just at it may come out a hair early.
    delay_s = max(fastest.response.running_time_s - remaining_s, 0.0)
    return answer(
        fastest,
        status=PlanStatus.delayed,
        predicted_delay_s=delay_s,
        stops=stops,
        warnings=[
            *fastest.response.warnings,
            f"{max(remaining_s, 0):.0f} s are left but the rest of the line takes at least "
            f"{fastest.response.running_time_s:.0f} s: this is the fastest run, arriving "
            f"{delay_s:.0f} s late",
        ],
    )


def _has_windows(request: PlanRequest) -> bool:
    """Whether a stop or timing point of the request has a window."""
    tt = request.timetable
    stop_bounds = (
        (s.earliest_arrival_s, s.latest_arrival_s, s.earliest_departure_s) for s in tt.stops
    )
    point_bounds = ((p.earliest_s, p.latest_s) for p in tt.timing_points)
    return any(b is not None for bounds in (*stop_bounds, *point_bounds) for b in bounds)


def _delayed_stop(stop: StopTime, request: PlanRequest, standing: StandingPlan | None) -> StopTime:
    """The stop of a delayed run with its predicted delay: against the stop's latest arrival,
    or, where it has none, against its arrival in the standing plan (s)."""
    asked = next(s for s in request.timetable.stops if s.name == stop.name)
    reference = asked.latest_arrival_s
    if reference is None and standing is not None:
        reference = standing.stop_arrival_s.get(stop.name)
    delay = None if reference is None else max(stop.arrival_s - reference, 0.0)
    return stop.model_copy(update={"predicted_delay_s": delay})


def fine_segment_m(request: PlanRequest, start_m: float) -> float:
    """The request's segment length from `start_m` (m): `segments` over the track, if given."""
    o = request.options
    return (request.line.length_m - start_m) / o.segments if o.segments else o.segment_length_m


def graded(request: PlanRequest, start_m: float, standing: StandingPlan | None) -> Grading:
    """The graded mesh of a re-plan from `start_m`: fine over the next kilometres, before and
    after the stops ahead, around rail-condition changes and over the brakings — the standing
    plan's where it was made under today's limits, else those the limits ask for."""
    train = TrainModel.from_spec(request.train_spec)
    route = route_of(request, train)
    end_m, fine_m = request.line.length_m, fine_segment_m(request, start_m)
    tt = request.timetable
    stops = tuple(s.position_m for s in tt.stops if start_m < s.position_m < end_m)
    every = {x for span in request.rail_conditions for x in (span.start_m, span.end_m)}
    changes = tuple(sorted(x for x in every if start_m < x < end_m))
    if standing is not None and standing.limits_unchanged_under(route):
        mid, speed = standing.segment_mid_m, standing.speed_mps
        braking = braking_zones(mid, speed, standing.force_n)
        ends = (*stops, end_m) if tt.end_speed_kmh / 3.6 < GRADE_BELOW_MPS else stops
        around_stops = stop_zones(mid, speed, ends)
        # The grip near the changes under the worse of the conditions around each midpoint, now.
        near = np.zeros(len(mid), bool)
        for x in changes:
            near |= np.abs(mid - x) <= AROUND_CHANGE_M
        m, v = mid[near], speed[near]
        worse = np.minimum(
            adhesion_coefficient_max(v, route.conditions(m - AROUND_CHANGE_M)),
            adhesion_coefficient_max(v, route.conditions(m + AROUND_CHANGE_M)),
        )
        grip = request.options.safety_factor * worse * train.powered_mass_kg * G
        changes = gripping_changes(changes, m, standing.force_n[near], grip)
    else:
        probe = np.arange(start_m, end_m, fine_m)
        braking = limit_braking_zones(probe, route.limit_mps(probe))
        around_stops = planned_departure_zones(stops, list(route.limit_mps(np.array(stops) + 1.0)))
    return replan_grading(
        fine_m,
        start_m,
        end_m,
        stops_m=stops,
        end_stops=tt.end_speed_kmh / 3.6 < GRADE_BELOW_MPS,
        condition_changes_m=changes,
        braking_m=braking,
        around_stops_m=around_stops,
    )


def coarse_spans(mesh: Mesh, fine_m: float) -> list[CoarseSpan]:
    """The runs of segments longer than `COARSE_SHARE` × `fine_m`."""
    seg = mesh.segment_m
    coarse = np.r_[0, (seg > COARSE_SHARE * fine_m).astype(int), 0]
    edges = np.diff(coarse)
    return [
        CoarseSpan(
            start_m=float(mesh.nodes_m[i]),
            end_m=float(mesh.nodes_m[j]),
            segments=int(j - i),
            longest_segment_m=float(seg[i:j].max()),
        )
        for i, j in zip(np.flatnonzero(edges == 1), np.flatnonzero(edges == -1), strict=True)
    ]


def _with(outcome: PlanOutcome, **update: Any) -> PlanOutcome:
    return dataclasses.replace(outcome, response=outcome.response.model_copy(update=update))
