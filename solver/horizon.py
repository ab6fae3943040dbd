"""Receding horizon: how far a re-plan plans, and what the time beyond it costs.

A re-plan that plans only the next `horizon_m` prices the time it uses at the energy one more
second saves beyond it (the running time's dual, λ in J/s): it minimises E_horizon + λ·t_horizon
and ends at the speed the reference plan has there. Fixing the time at the horizon instead would
force the whole delay into it. The reference is the standing plan where it still holds (same
limits, on its time, reaching the line end), else a coarse conventional plan of the remainder.
"""

from __future__ import annotations

import numpy as np

from schemas.plan import ModelKind, PlanRequest
from schemas.replan import ReplanOptions
from solver.feasibility import route_of
from solver.grading import ACCELERATING_MPS2, AFTER_STOP_M, STOP_ZONE_MAX_M
from solver.planner import GUIDE_SEGMENT_M, plan
from solver.problem import Horizon
from solver.runstate import ON_CLOCK_S, RunStart, StandingPlan
from solver.train import TrainModel

END_ZONE_M = 8_000.0
"""A horizon that would end this close to the line end (m) plans to the end."""
PAST_CHANGE_M = 5_000.0
"""How far past the last changed rail a horizon reaches (m): room to settle to the reference."""
FULL_POWER_SHARE = 0.9
"""A rail force, as a share of the traction envelope, that makes an acceleration full power."""


def horizon_end_m(
    request: PlanRequest, start_m: float, horizon_m: float, standing: StandingPlan | None
) -> float | None:
    """Where the horizon ends (m), or None when it would reach the approach to the line end.

    It reaches `PAST_CHANGE_M` past the last segment whose rail condition differs from the
    standing plan's (past every wet or icy span without one), and never ends on the approach to
    a stop: an end up to `STOP_ZONE_MAX_M` before one (as far as an approach reaches) moves
    `AFTER_STOP_M` past the stop; an end within `END_ZONE_M` of the line end plans to it."""
    end = start_m + horizon_m
    changed = _changed_rail_end_m(request, start_m, standing)
    if changed is not None:
        end = max(end, changed + PAST_CHANGE_M)
    return _clear_of_stops(request, start_m, end)


def _clear_of_stops(request: PlanRequest, start_m: float, end_m: float) -> float | None:
    """`end_m` moved past the stop whose approach it is on, or None within `END_ZONE_M` of
    the line end."""
    for stop in sorted(s.position_m for s in request.timetable.stops if s.position_m > start_m):
        if stop - STOP_ZONE_MAX_M <= end_m <= stop + AFTER_STOP_M:
            end_m = stop + AFTER_STOP_M
    return None if end_m >= request.line.length_m - END_ZONE_M else end_m


def past_acceleration_m(ref: StandingPlan, end_m: float, train: TrainModel) -> float:
    """`end_m`, or where the reference plan ends the full-power acceleration `end_m` is on (m):
    a re-plan that reaches the end a little slower than the reference could not catch up with
    it there, and would have to take traction it does not have. Full power: an acceleration
    beyond `ACCELERATING_MPS2` with a rail force of `FULL_POWER_SHARE` of the traction envelope
    or more (a coasting or part-power reference can be caught up with)."""
    x, v = ref.node_m, ref.node_speed_mps
    if len(ref.force_n) != len(x) - 1:
        return end_m
    accel = np.diff(v**2) / (2 * np.maximum(np.diff(x), 1e-9))
    envelope = train.traction.limit((v[:-1] + v[1:]) / 2)
    full = (accel > ACCELERATING_MPS2) & (ref.force_n >= FULL_POWER_SHARE * envelope)
    k = int(np.searchsorted(x, end_m, side="right")) - 1
    if not (0 <= k < len(full) and full[k]):
        return end_m
    while k < len(full) and full[k]:
        k += 1
    return float(x[k])


def _changed_rail_end_m(
    request: PlanRequest, start_m: float, standing: StandingPlan | None
) -> float | None:
    """The end of the last stretch ahead whose rail differs from the standing plan's (m)."""
    if standing is None or len(standing.conditions) != len(standing.segment_mid_m):
        ends = [s.end_m for s in request.rail_conditions if s.end_m > start_m]
        return max(ends) if ends else None
    route = route_of(request, TrainModel.from_spec(request.train_spec))
    now = route.conditions(standing.segment_mid_m)
    changed = [
        k
        for k, (a, b) in enumerate(zip(now, standing.conditions, strict=True))
        if a != b and standing.segment_mid_m[k] > start_m
    ]
    if not changed:
        return None
    return float(standing.node_m[changed[-1] + 1]) if len(standing.node_m) else None


def reference_plan(
    request: PlanRequest,
    start: RunStart,
    running_time_s: float,
    standing: StandingPlan | None,
    time_limit_s: float,
    started: float | None = None,
) -> StandingPlan:
    """The plan whose time price and speeds a horizon takes: the standing one where the train is
    on its time under its limits to the line end, else a coarse conventional plan of the rest
    (within the time limit from `started`, the re-plan's start)."""
    length_m = request.line.length_m
    if standing is not None and standing.time_price_j_per_s is not None:
        route = route_of(request, TrainModel.from_spec(request.train_spec))
        arrival = float(standing.node_time_s[-1]) if len(standing.node_time_s) else np.nan
        if (
            standing.covers(length_m)
            and standing.limits_unchanged_under(route)
            and standing.on_clock(start.position_m, start.elapsed_s)
            and abs(arrival - request.timetable.running_time_s) < ON_CLOCK_S
        ):
            return standing
    options = request.options.model_copy(
        update={
            "model": ModelKind.conventional,
            "segment_length_m": max(request.options.segment_length_m, GUIDE_SEGMENT_M),
            "segments": None,
            "node_envelope": False,
        }
    )
    coarse = plan(
        request.model_copy(update={"options": options}),
        start=start,
        running_time_s=running_time_s,
        time_limit_s=time_limit_s,
        started=started,
    )
    return StandingPlan.from_response(coarse.response)


def _at(values: np.ndarray, ref: StandingPlan, position_m: float) -> float:
    return float(np.interp(position_m, ref.node_m, values))


def horizon_of(
    request: PlanRequest,
    start: RunStart,
    running_time_s: float,
    options: ReplanOptions,
    standing: StandingPlan | None,
    time_limit_s: float,
    started: float | None = None,
) -> Horizon | None:
    """The horizon of a re-plan, or None for no horizon (its reference plan within the time
    limit from `started`, the re-plan's start).

    Raises `ProgramInfeasible` when the coarse plan of the rest finds the time too short (the
    caller then plans the whole rest, which says how late the train will be)."""
    if options.horizon_m is None:
        return None
    end_m = horizon_end_m(request, start.position_m, options.horizon_m, standing)
    if end_m is None:
        return None
    ref = reference_plan(request, start, running_time_s, standing, time_limit_s, started)
    assert ref.time_price_j_per_s is not None  # a plan held to a running time has its dual
    train = TrainModel.from_spec(request.train_spec)
    end_m = _clear_of_stops(request, start.position_m, past_acceleration_m(ref, end_m, train))
    if end_m is None:
        return None
    route = route_of(request, train)
    speed = min(_at(ref.node_speed_mps, ref, end_m), float(route.limit_mps(np.array([end_m]))[0]))
    beyond = float(ref.node_time_s[-1]) - _at(ref.node_time_s, ref, end_m)
    return Horizon(
        end_m=end_m,
        end_speed_mps=speed,
        price_j_per_s=max(ref.time_price_j_per_s, 0.0),
        time_left_s=running_time_s,
        beyond_s=beyond,
    )
