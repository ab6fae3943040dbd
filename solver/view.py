"""The line under a stored plan as its page draws it (`schemas.view.RouteView`)."""

from __future__ import annotations

import numpy as np

from schemas.plan import PlanRequest, PlanResponse
from schemas.view import RouteView, SpanView
from solver.route import Route


def route_view(request: PlanRequest, plan: PlanResponse) -> RouteView:
    """Altitude per node, the head's limit and the effective gradient per segment, the spans
    and the timetable of `request`, on the mesh of `plan`."""
    spec = request.train_spec
    line = request.line
    route = Route(
        line,
        list(request.rail_conditions),
        spec.max_speed_kmh / 3.6,
        spec.length_m,
        tuple(spec.pantograph_positions_m),
    )
    x = np.asarray(plan.profile.nodes.position_m)
    mids = (x[:-1] + x[1:]) / 2
    starts = np.array([g.start_m for g in line.gradients])
    grades = np.array([g.gradient_permille for g in line.gradients])
    head_grade = grades[np.clip(np.searchsorted(starts, mids, side="right") - 1, 0, None)]
    # Mesh cuts lie on every gradient change, so a segment has one gradient at the head.
    climb = np.r_[0.0, np.cumsum(np.diff(x) * head_grade / 1000.0)]
    below = 0.0
    if x[0] > 0:  # a re-plan's mesh starts mid-line
        before = np.linspace(0.0, x[0], 2001)
        g = grades[np.clip(np.searchsorted(starts, before[:-1], side="right") - 1, 0, None)]
        below = float(np.sum(np.diff(before) * g / 1000.0))
    return RouteView(
        plan_id=plan.plan_id,
        line_length_m=line.length_m,
        train_length_m=spec.length_m,
        altitude_m=(below + climb).tolist(),
        line_limit_kmh=(3.6 * route.point_limit_mps(mids)).tolist(),
        gradient_permille=route.gradient_permille(mids).tolist(),
        rail_conditions=list(request.rail_conditions),
        neutral_sections=[
            SpanView(start_m=s.start_m, end_m=s.end_m) for s in line.neutral_sections
        ],
        motor_off=[SpanView(start_m=a, end_m=b) for a, b in route.motor_off_spans()],
        tunnels=[SpanView(start_m=s.start_m, end_m=s.end_m) for s in line.tunnels],
        stops=list(request.timetable.stops),
        timing_points=list(request.timetable.timing_points),
        departure_time=request.timetable.departure_time,
    )
