"""A solved program → the `PlanResponse`: energies, profiles, advice, bounds and checks."""

from __future__ import annotations

import time
import uuid
from datetime import datetime, timedelta
from importlib import metadata

import numpy as np

from schemas.plan import (
    Accuracy,
    AdhesionAccuracy,
    Advice,
    Leg,
    ModeBounds,
    PlanRequest,
    PlanResponse,
    PlanStatus,
    Profile,
    StopTime,
    TimingPointTime,
    Timings,
    WheelsetForm,
)
from solver.advice import TIMING_POINT_BAND_S, AdviceContext, build_advice
from solver.mesh import Mesh
from solver.problem import AdhesionSetup, ProgramData
from solver.profiles import build_profile
from solver.program import check_plan
from solver.solution import Solution
from solver.surrogates import Boxes, creep_loss_j, mccormick_error
from solver.terms.base import CheckContext
from solver.terms.energy import segment_energy_j

try:
    SERVICE_VERSION = metadata.version("eetc-advisory")
except metadata.PackageNotFoundError:  # running from a source tree
    SERVICE_VERSION = "0.0.0"


def build_response(
    data: ProgramData,
    sol: Solution,
    *,
    request: PlanRequest,
    check_mesh: Mesh,
    boxes: Boxes,
    plan_id: str | None,
    warnings: list[str],
    solves: int,
    build_s: float,
    solve_s: float,
    started: float,
    windows_from_cache: bool | None = None,
    solves_saved: int = 0,
) -> PlanResponse:
    """The answer for a solved program; `check_mesh` carries the limits the plan is held to.
    `windows_from_cache`: whether a refined plan started from learned windows (None: fast)."""
    o = request.options
    setup = data.adhesion
    loss = creep_loss_j(data.mesh, setup, sol)
    ctx = CheckContext(data, check_mesh, sol, loss, o.safety_factor)
    checks = check_plan(ctx)
    seg_e = segment_energy_j(ctx)
    aux_j = data.train.spec.auxiliary_power_w * sol.total_time_s
    err = mccormick_error(data.mesh, data.train, setup, sol) if setup is not None else None
    halts = tuple(h.node for h in data.halts)
    profile = build_profile(
        data.mesh,
        data.train,
        sol,
        seg_e,
        o.safety_factor,
        data.boundary.start_time_s,
        adhesion_model=setup is not None,
        halts=halts,
        node_limit_mps=check_mesh.node_limit_mps,
    )
    node_time = np.asarray(profile.nodes.time_s)
    horizon = data.boundary.horizon
    return PlanResponse(
        plan_id=plan_id or uuid.uuid4().hex,
        status=PlanStatus(sol.status),
        model=o.model,
        accuracy=o.accuracy if setup is not None else Accuracy.fast,
        wheelset=o.wheelset if setup is not None else WheelsetForm.linearised,
        service_version=SERVICE_VERSION,
        energy_kwh=(seg_e.sum() + aux_j) / 3.6e6,
        traction_energy_kwh=np.maximum(seg_e, 0).sum() / 3.6e6,
        regenerated_energy_kwh=np.maximum(-seg_e, 0).sum() / 3.6e6,
        auxiliary_energy_kwh=aux_j / 3.6e6,
        creep_loss_kwh=loss.sum() / 3.6e6,
        running_time_s=sol.total_time_s,
        segments=data.mesh.n,
        profile=profile,
        stops=_stop_times(request, data, sol, node_time),
        timing_points=_timing_point_times(request, data.mesh, node_time),
        legs=_legs(data, sol, seg_e),
        advice=_advice(request, data, sol, profile),
        bounds=[
            ModeBounds(
                rail_condition=box.condition,
                psi_lower=box.psi_lower,
                psi_upper=box.psi_upper,
                gamma_lower=box.gamma_lower,
                gamma_upper=box.gamma_upper,
                from_cache=hit,
                windows_from_cache=windows_from_cache,
            )
            for box, hit in boxes.values()
        ],
        adhesion_accuracy=(
            AdhesionAccuracy(
                err_ave=err[0], err_max=err[1], solves=solves, solves_saved=solves_saved
            )
            if err is not None
            else None
        ),
        checks=checks,
        checks_passed=all(c.passed for c in checks if c.enforced),
        warnings=[*request.warnings, *warnings],
        time_price_kwh_per_s=_time_price_kwh_per_s(data, sol),
        horizon_end_m=horizon.end_m if horizon else None,
        horizon_time_left_s=horizon.time_left_s - sol.total_time_s if horizon else None,
        timings_ms=Timings(
            build=1e3 * build_s,
            solve=1e3 * solve_s,
            total=1e3 * (time.perf_counter() - started),
        ),
    )


def _advice(
    request: PlanRequest, data: ProgramData, sol: Solution, profile: Profile
) -> list[Advice]:
    """The plan's advice lines, merged to `request.advice_options` (solver.advice)."""
    mesh = data.mesh
    dwell_after = np.zeros(mesh.n + 1)
    for halt, dwell in zip(data.halts, sol.dwell_s, strict=True):
        dwell_after[halt.node] += dwell
    node_time = np.asarray(profile.nodes.time_s)
    binding = [
        mesh.node_at(p.position_m)
        for p in _timing_point_times(request, mesh, node_time)
        if p.slack_s is not None and p.slack_s < TIMING_POINT_BAND_S
    ]
    context = AdviceContext(
        motor_off=mesh.motor_off,
        gradient_permille=mesh.gradient_permille,
        dwell_after_s=dwell_after,
        timing_nodes=tuple(binding),
    )
    return build_advice(profile, context, request.advice_options.min_duration_s)


def _absolute(request: PlanRequest, t_s: float) -> datetime | None:
    departure = request.timetable.departure_time
    return None if departure is None else departure + timedelta(seconds=t_s)


def _stop_times(
    request: PlanRequest, data: ProgramData, sol: Solution, node_time: np.ndarray
) -> list[StopTime]:
    """Arrival and departure at each stop ahead (s from the journey's departure)."""
    by_node = dict(zip((h.node for h in data.halts), sol.dwell_s, strict=True))
    out = []
    for stop in request.timetable.stops:
        node = data.mesh.node_at(stop.position_m)
        if node not in by_node or abs(data.mesh.nodes_m[node] - stop.position_m) > 1.0:
            continue
        arrival = float(node_time[node])
        departure = arrival + float(by_node[node])
        latest = stop.latest_arrival_s
        out.append(
            StopTime(
                name=stop.name,
                position_m=stop.position_m,
                arrival_s=arrival,
                departure_s=departure,
                arrival_time=_absolute(request, arrival),
                departure_time=_absolute(request, departure),
                predicted_delay_s=None if latest is None else max(arrival - latest, 0.0),
            )
        )
    return out


def _timing_point_times(
    request: PlanRequest, mesh: Mesh, node_time: np.ndarray
) -> list[TimingPointTime]:
    """When the plan passes each timing point ahead, and its margin to the window."""
    out = []
    for point in request.timetable.timing_points:
        if not mesh.nodes_m[0] < point.position_m <= mesh.nodes_m[-1]:
            continue
        t = float(node_time[mesh.node_at(point.position_m)])
        margins = [t - e for e in (point.earliest_s,) if e is not None]
        margins += [e - t for e in (point.latest_s,) if e is not None]
        out.append(
            TimingPointTime(
                name=point.name,
                position_m=point.position_m,
                time_s=t,
                earliest_s=point.earliest_s,
                latest_s=point.latest_s,
                slack_s=min(margins) if margins else None,
                time=_absolute(request, t),
            )
        )
    return out


def _legs(data: ProgramData, sol: Solution, seg_e: np.ndarray) -> list[Leg]:
    """Energy (auxiliaries while running included) and running time stop to stop."""
    mesh = data.mesh
    bounds = [0, *(h.node for h in data.halts), mesh.n]
    names = [f"{mesh.nodes_m[0]:.0f} m", *(h.name for h in data.halts), f"{mesh.nodes_m[-1]:.0f} m"]
    seg_t = sol.segment_time_s(mesh.segment_m)
    aux_w = data.train.spec.auxiliary_power_w
    out = []
    for k in range(len(bounds) - 1):
        a, b = bounds[k], bounds[k + 1]
        run = float(seg_t[a:b].sum())
        energy = (float(seg_e[a:b].sum()) + aux_w * run) / 3.6e6
        leg = {"from": names[k], "to": names[k + 1], "energy_kwh": energy, "running_time_s": run}
        out.append(Leg.model_validate(leg))
    return out


def setup_windows(setup: AdhesionSetup | None) -> dict[str, list[float]]:
    """The adhesion windows a plan was solved with, for the plan store."""
    if setup is None:
        return {}
    return {
        "psi_lower": setup.psi_lower.tolist(),
        "psi_upper": setup.psi_upper.tolist(),
        "gamma_lower": setup.gamma_lower.tolist(),
        "gamma_upper": setup.gamma_upper.tolist(),
        "creep_slope": setup.creep_slope.tolist(),
        **(
            {
                "tangent_speed_mps": setup.tangent_speed_mps.tolist(),
                "tangent_force_n": setup.tangent_force_n.tolist(),
            }
            if setup.tangent_speed_mps is not None and setup.tangent_force_n is not None
            else {}
        ),
    }


def _time_price_kwh_per_s(data: ProgramData, sol: Solution) -> float | None:
    """The running time's dual (kWh/s), or the price a horizon program was given."""
    if sol.time_price_j_per_s is not None:
        return sol.time_price_j_per_s / 3.6e6
    horizon = data.boundary.horizon
    return horizon.price_j_per_s / 3.6e6 if horizon else None
