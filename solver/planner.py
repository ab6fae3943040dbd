"""Request → plan: mesh → bounds → program → solve → settle → checks (docs/model.md §1–5).

The service and the CLI both call `plan` and `minimum_running_time`; nothing here knows HTTP.
A `PlanContext` carries what every step needs: the request, the train, the mode boxes, the
backend and the clock whose time limit covers all of a plan's solves.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field, replace

import numpy as np

from schemas.line import RailCondition
from schemas.plan import Accuracy, ModelKind, PlanOptions, PlanRequest, PlanResponse
from schemas.plausibility import plausibility_warnings
from solver.adhesion import adhesion_coefficient_max, mode_masks
from solver.bounds import DEFAULT_CACHE, GRIP_SHARE, BoundsCache, LearnedWindows
from solver.conic import SolverReuse
from solver.errors import (
    InfeasibleKind,
    NumericalSolverError,
    ProgramInfeasible,
    SolverTimeLimitError,
)
from solver.feasibility import check_journey, highest_end_speed_mps, route_of
from solver.grading import Grading
from solver.mesh import Mesh, build_mesh
from solver.problem import (
    AdhesionSetup,
    Boundary,
    Halt,
    Horizon,
    ProgramData,
    Window,
    speed_cap_mps,
)
from solver.response import build_response, setup_windows
from solver.runstate import RunStart, StandingPlan
from solver.screening import loaded_segments, within_reach
from solver.solution import Solution
from solver.solve import DEFAULT_TIME_LIMIT_S, BackendChoice, Infeasible, build, solve
from solver.surrogates import (
    REFINE_MAX_SOLVES,
    Boxes,
    adhesion_setup,
    motor_share,
    refine,
)
from solver.terms.forces import NODE_ENVELOPE_TOL, node_cuts_settled, node_envelope_excess
from solver.terms.kinematics import WINDOW_TOL_S, early_s
from solver.train import G, TrainModel

GUIDE_SEGMENT_M = 400.0
"""Segment length (m) of the cheap conventional pre-solve placing ψ tangents and creep slopes."""
GRADE_BELOW_MPS = 15.0
"""End speed (m/s) below which the mesh grades the end segment (see `build_mesh`)."""
TIGHTNESS_TOL = 1e-4
"""max |u² − b| / max b above which a plan with time to spare is re-solved at its arrival time."""
SETTLE_MAX_SOLVES = 6
TANGENT_SETTLED_MPS = 0.05
"""Largest move (m/s) of the speed tangent between re-solves that counts as settled."""


@dataclass
class PlanOutcome:
    """The response plus what a later re-plan can start from."""

    response: PlanResponse
    mesh: Mesh
    solution: Solution
    windows: dict[str, list[float]] = field(default_factory=dict)


@dataclass
class Clock:
    """Counts a plan's solves and holds its deadline: the time limit covers all of them."""

    time_limit_s: float
    deadline: float = float("inf")
    """perf_counter() value by which every solve of the plan must end."""
    build_s: float = 0.0
    solve_s: float = 0.0
    solves: int = 0

    @classmethod
    def starting(cls, time_limit_s: float, started: float | None = None) -> Clock:
        return cls(time_limit_s, (started or time.perf_counter()) + time_limit_s)

    def left_s(self) -> float:
        """Time for the next solve (s); raises `SolverTimeLimitError` when none is left."""
        left = min(self.time_limit_s, self.deadline - time.perf_counter())
        if left <= 0:
            raise SolverTimeLimitError(
                f"the plan's solves used up the time limit of {self.time_limit_s:g} s: "
                "use fewer segments"
            )
        return left


@dataclass
class PlanContext:
    """What the planning steps share for one request."""

    request: PlanRequest
    train: TrainModel
    clock: Clock
    cache: BoundsCache = DEFAULT_CACHE
    boxes: Boxes = field(default_factory=dict)
    learned: dict[RailCondition, LearnedWindows] = field(default_factory=dict)
    reuse: SolverReuse = field(default_factory=SolverReuse)
    """The plan's last Clarabel solver, for re-solves of the same structure."""
    """Windows earlier refinements learned, for every rail mode of a refined plan (else none)."""
    start_s: float = 0.0
    """The program's start in seconds from the journey's departure (windows are given so)."""
    horizon: Horizon | None = None
    """A receding horizon: the program ends there instead of at the line end."""

    @property
    def end_m(self) -> float:
        """Where the program ends (m): the horizon, or the line end."""
        return self.horizon.end_m if self.horizon else self.request.line.length_m

    @property
    def options(self) -> PlanOptions:
        return self.request.options

    @property
    def adhesion(self) -> bool:
        return self.options.model == ModelKind.adhesion

    def fresh_clock(self) -> PlanContext:
        """The same context with a clock of its own (a diagnosis after a failed plan)."""
        return replace(self, clock=Clock.starting(self.clock.time_limit_s))

    def run(self, data: ProgramData, refine: bool = False) -> tuple[ProgramData, Solution]:
        """Build and solve one program on the request's backend, within the clock; `refine`:
        with Clarabel's iterative refinement from the start. A plan that crosses force-limit
        rows set aside is solved again with the rows of the segments it crossed, and of their
        reach, in the program (`solver.screening`); one that crosses others then, with every
        row. The program solved last and its plan."""
        o = self.options
        widened = False
        while True:
            built = build(data, BackendChoice(o.backend.value, o.cvxpy_solver))
            sol = solve(built, time_limit_s=self.clock.left_s(), reuse=self.reuse, refine=refine)
            self.clock.build_s += built.build_s
            self.clock.solve_s += sol.solve_s
            self.clock.solves += 1
            if data.loaded is None or not len(sol.crossed):
                return data, sol
            crossed = np.zeros(data.mesh.n, bool)
            crossed[sol.crossed] = True
            loaded = None if widened else data.loaded | within_reach(data.mesh, crossed)
            data, widened = replace(data, loaded=loaded), True

    def mesh(
        self,
        boundary: Boundary,
        start_m: float,
        coarse: bool = False,
        grading: Grading | None = None,
    ) -> Mesh:
        """The request's mesh from `start_m` (graded by `grading`, if given), or the coarse mesh
        of the guide solve."""
        o, tt = self.options, self.request.timetable
        end_m = self.end_m
        seg = max(o.segment_length_m, GUIDE_SEGMENT_M) if coarse else o.segment_length_m
        segments = o.segments
        if o.segments:
            # The request's segment count is for the whole rest of the line.
            share = (end_m - start_m) / (self.request.line.length_m - start_m)
            segments = max(2, round(o.segments * share))
            if coarse:
                segments = max(2, min(segments, int((end_m - start_m) / GUIDE_SEGMENT_M)))
        spec = self.train.spec
        return build_mesh(
            self.request.line,
            self.request.rail_conditions,
            self.train.max_speed_mps,
            segment_length_m=seg,
            segments=segments,
            start_m=start_m,
            end_m=end_m,
            grade_start=boundary.start_speed_mps < GRADE_BELOW_MPS,
            grade_end=boundary.end_speed_mps < GRADE_BELOW_MPS,
            train_length_m=spec.length_m,
            pantographs_m=tuple(spec.pantograph_positions_m),
            stops_m=tuple(s.position_m for s in tt.stops if start_m < s.position_m < end_m),
            points_m=tuple(
                p.position_m for p in tt.timing_points if start_m < p.position_m <= end_m
            ),
            grading=None if coarse else grading,
        )

    def timetable(
        self, mesh: Mesh, windows: bool = True
    ) -> tuple[tuple[Halt, ...], tuple[Window, ...]]:
        """The stops and timing points ahead on `mesh`, times from the program's start."""
        tt, start, end = self.request.timetable, mesh.nodes_m[0], mesh.nodes_m[-1]

        def rel(t: float | None) -> float | None:
            return None if t is None or not windows else t - self.start_s

        halts = tuple(
            Halt(
                mesh.node_at(s.position_m),
                s.dwell_s,
                rel(s.earliest_arrival_s),
                rel(s.latest_arrival_s),
                rel(s.earliest_departure_s),
                s.name,
            )
            for s in tt.stops
            if start < s.position_m < end
        )
        points = tuple(
            Window(mesh.node_at(p.position_m), rel(p.earliest_s), rel(p.latest_s))
            for p in tt.timing_points
            if start < p.position_m <= end and windows
        )
        return halts, points

    def program(
        self,
        mesh: Mesh,
        boundary: Boundary,
        setup: AdhesionSetup | None = None,
        node_speed_mps: np.ndarray | None = None,
        reference: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> ProgramData:
        """The program's data; node-envelope cuts at `node_speed_mps` where the option is on;
        the force-limit rows where a `reference` (speed, rail force per segment) loads a limit
        (a run to time), else everywhere."""
        node = node_speed_mps if self.options.node_envelope else None
        halts, windows = self.timetable(mesh)
        loaded = None
        # The fastest run pulls and brakes at its limits nearly everywhere: nothing to set aside
        # that a reference run to time would place well.
        to_time = boundary.running_time_s is not None or boundary.horizon is not None
        if reference is not None and to_time:
            k = setup.safety_factor if setup is not None else None
            loaded = loaded_segments(mesh, self.train, *reference, safety_factor=k)
        return ProgramData(
            mesh,
            self.train,
            boundary,
            setup,
            node_tangent_mps=node,
            halts=halts,
            windows=windows,
            loaded=loaded,
        )

    def setup(
        self,
        mesh: Mesh,
        speed_mps: np.ndarray,
        force_n: np.ndarray,
        share: np.ndarray | float = 1.0,
        soft: bool = False,
    ) -> AdhesionSetup:
        """The adhesion model's per-segment data placed at a guide's speeds and forces."""
        o = self.options
        return adhesion_setup(
            mesh,
            self.train,
            self.boxes,
            safety_factor=o.safety_factor,
            wheelset=o.wheelset.value,
            penalty_lambda=o.penalty_lambda,
            guide_speed_mps=speed_mps,
            guide_force_n=force_n,
            share=share,
            speed_cap_mps=speed_cap_mps(mesh, self.train, soft),
        )

    def learned_halves(self, mesh: Mesh, sol: Solution) -> tuple[np.ndarray, np.ndarray]:
        """The learned ψ and γ half-widths for each segment of a plan."""
        speed, grip = sol.rms_speed_mps, at_grip(mesh, self.train, sol, self.options.safety_factor)
        half_psi, half_gamma = np.empty(mesh.n), np.empty(mesh.n)
        for cond, m in mode_masks(mesh.conditions).items():
            half_psi[m], half_gamma[m] = self.learned[cond].at(speed[m], grip[m])
        return half_psi, half_gamma


def at_grip(mesh: Mesh, train: TrainModel, sol: Solution, k: float) -> np.ndarray:
    """Segments whose rail force reaches `GRIP_SHARE` of k·μ_max(v)·W·g (true law)."""
    grip_n = k * adhesion_coefficient_max(sol.rms_speed_mps, mesh.conditions)
    return np.abs(sol.adhesion_force_n) >= GRIP_SHARE * grip_n * train.powered_mass_kg * G


def _settle(ctx: PlanContext, data: ProgramData, sol: Solution) -> tuple[ProgramData, Solution]:
    """Re-solve until u = √b and the node-envelope cuts sit at the plan's own speeds.

    Time to spare (a run that starts or ends at speed), or time priced (a receding horizon):
    nothing holds u at √b, and a lower u lowers the B·v drag and loosens the falling envelope
    lines, so the plan is solved again with those at the tangent of √b at its own speeds — and a
    running time fixed to its own arrival, which makes the time cone bind (a horizon's price
    does that already). This comes first: until u = √b the node speeds √b mean little.
    Earliest times (timing points, stops) bound the cumulative τ, which a plan may lengthen
    with u < √b instead of running slower: one that reaches such a point early by its node
    speeds is solved again with the earliest times held by those speeds' own time, linearised
    at its speeds (this comes before the rest, whose arrival it corrupts).
    Node envelope: a plan solved without cuts that exceeds its envelope at a node speed gets
    cuts at its own speeds, with the running time asked for (a plan held to the envelope may
    need more time than one that was not); cuts far from a loaded node's speed are placed
    again. A re-solve that turns infeasible leaves the last plan to its checks, but for the
    first node cuts, which are then tried floored (`_floored`) and else leave no plan.
    """
    asked_s = data.boundary.running_time_s
    bind = True
    for _ in range(SETTLE_MAX_SOLVES):
        update: dict[str, object] = {}
        v = sol.speed_mps
        t = data.boundary.running_time_s
        if early_s(data, sol) > WINDOW_TOL_S:
            update["window_tangent_mps"] = v
        elif (t is not None or data.boundary.horizon is not None) and bind:
            tight = np.max(np.abs(sol.u**2 - sol.b)) / max(float(sol.b.max()), 1e-9)
            rms, tangent = sol.rms_speed_mps, data.speed_tangent_mps
            settled = tangent is None or np.max(np.abs(rms - tangent)) < TANGENT_SETTLED_MPS
            if not (tight < TIGHTNESS_TOL and settled):
                if t is not None:
                    arrival = float(sol.segment_time_s(data.mesh.segment_m).sum())
                    arrival += float(sol.dwell_s.sum())
                    update["boundary"] = replace(data.boundary, running_time_s=min(arrival, t))
                update["speed_tangent_mps"] = rms
        if not update and ctx.options.node_envelope:
            if data.node_tangent_mps is None:
                if node_envelope_excess(ctx.train, sol) > NODE_ENVELOPE_TOL:
                    update["node_tangent_mps"] = v
                    update["boundary"] = replace(data.boundary, running_time_s=asked_s)
            elif not node_cuts_settled(data, sol):
                update["node_tangent_mps"] = v
        if not update:
            break
        trial = replace(data, **update)  # type: ignore[arg-type]
        try:
            data, sol = ctx.run(trial)
            continue
        except Infeasible:
            pass
        if "window_tangent_mps" in update:
            # No run this close to the plan meets the earliest times it misses (a train too
            # fast, on low adhesion, to be later there): hold them as late as it can be there
            # instead, and say so (`_early_warnings`).
            try:
                data, sol = _latest_reachable(ctx, trial, sol)
                continue
            except Infeasible:
                pass
        if data.node_tangent_mps is None and "node_tangent_mps" in update:
            # A plan that exceeds its envelope at a node speed is no plan.
            data, sol = ctx.run(_floored(trial))
        elif "node_tangent_mps" in update or "window_tangent_mps" in update or not bind:
            break
        else:
            bind = False  # the node cuts may still bring u to √b: try them first
    return data, sol


EARLIEST_HALVINGS = 3
"""Steps of the search for the latest a run reaches the earliest times a plan misses."""


def _latest_reachable(
    ctx: PlanContext, data: ProgramData, sol: Solution
) -> tuple[ProgramData, Solution]:
    """The program with the earliest times that `sol` misses by its node speeds moved to about
    the latest a run near it still reaches them: at first to when `sol` does (which it meets),
    then `EARLIEST_HALVINGS` times a share of the way from when the last plan reaches them to
    the times asked (a half, then half again towards the share that failed or worked), held
    by that plan's speeds. Raises `Infeasible` if even the first has no plan."""
    asked = data
    data, sol = ctx.run(_earliest_at(asked, sol, 0.0))
    reached, lost = 0.0, 1.0
    for _ in range(EARLIEST_HALVINGS):
        share = 0.5 * (reached + lost)
        trial = replace(_earliest_at(asked, sol, share), window_tangent_mps=sol.speed_mps)
        try:
            data, sol = ctx.run(trial)
            reached = share
        except Infeasible:
            lost = share
    return data, sol


def _earliest_at(data: ProgramData, sol: Solution, share: float) -> ProgramData:
    """The program with each earliest time (stop arrival, timing point) that `sol` reaches
    early by its node speeds moved to when it does, plus `share` of the gap to the time asked."""
    times = sol.node_time_s(data.mesh.segment_m, tuple(h.node for h in data.halts))

    def moved(node: int, at_s: float | None) -> float | None:
        if at_s is None or times[node] >= at_s:
            return at_s
        return float(times[node] + share * (at_s - times[node]))

    return replace(
        data,
        halts=tuple(
            replace(h, earliest_arrival_s=moved(h.node, h.earliest_arrival_s)) for h in data.halts
        ),
        windows=tuple(replace(w, earliest_s=moved(w.node, w.earliest_s)) for w in data.windows),
    )


def _early_warnings(
    request: PlanRequest, data: ProgramData, sol: Solution, start_s: float
) -> list[str]:
    """A warning for each stop or timing point the plan reaches before its earliest time."""
    mesh = data.mesh
    times = start_s + sol.node_time_s(mesh.segment_m, tuple(h.node for h in data.halts))
    tt = request.timetable
    points = [(s.name, s.position_m, s.earliest_arrival_s) for s in tt.stops]
    points += [(p.name, p.position_m, p.earliest_s) for p in tt.timing_points]
    out = []
    for name, position_m, earliest_s in points:
        if earliest_s is None or not mesh.nodes_m[0] < position_m <= mesh.nodes_m[-1]:
            continue
        early = earliest_s - float(times[mesh.node_at(position_m)])
        if early > WINDOW_TOL_S:
            out.append(
                f"the plan reaches {name!r} {early:.1f} s before its earliest time "
                f"{earliest_s:g} s: the train is too fast to be later there"
            )
    return out


END_SPEED_TOL_MPS = 0.2
"""How far (m/s) an end speed may lie above the integrated fastest acceleration's."""
CUT_FLOOR_SHARE = 0.6
"""A fallback tangent point for the node cuts, as a share of the node's limit: above 1/√3, so
that the cut still leaves traction at the limit (0.19 a/v there)."""


def _floored(data: ProgramData) -> ProgramData:
    """The node cuts with their tangent points raised to CUT_FLOOR_SHARE of the node limits."""
    assert data.node_tangent_mps is not None
    floor = CUT_FLOOR_SHARE * data.mesh.node_limit_mps
    return replace(data, node_tangent_mps=np.maximum(data.node_tangent_mps, floor))


def _first_solve(ctx: PlanContext, data: ProgramData) -> tuple[ProgramData, Solution]:
    """Solve; node cuts placed at a guide's speeds may sit so far below the plan's that they
    leave no traction where it must run faster (a cut reaches zero at √3 v0): then solve with
    their points floored at a share of the limits, and `_settle` places them again at the
    plan's own speeds."""
    try:
        return ctx.run(data)
    except Infeasible:
        if data.node_tangent_mps is None:
            raise
    return ctx.run(_floored(data))


def _guide(
    ctx: PlanContext, mesh: Mesh, boundary: Boundary
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Speed and force per segment, and speed per node, from a coarse conventional solve."""
    coarse = ctx.mesh(boundary, mesh.nodes_m[0], coarse=True)
    # Near the minimum the coarse mesh may be just too slow (guide by its fastest run), and a
    # fine mesh with limits raised for hardest braking has no coarse twin (guide with soft limits).
    fastest = replace(boundary, running_time_s=None)
    for attempt in (boundary, fastest, replace(fastest, soft_speed_limits=True)):
        try:
            _, sol = ctx.run(ctx.program(coarse, attempt, node_speed_mps=None))
            break
        except Infeasible:
            if attempt.soft_speed_limits:
                raise
    guide = StandingPlan(
        segment_mid_m=0.5 * (coarse.nodes_m[:-1] + coarse.nodes_m[1:]),
        speed_mps=sol.rms_speed_mps,
        force_n=sol.adhesion_force_n,
    )
    return (*guide.on(mesh), guide.at_nodes(mesh))


def _adhesion_solve(
    ctx: PlanContext, mesh: Mesh, boundary: Boundary, standing: StandingPlan | None = None
) -> tuple[ProgramData, Solution]:
    """One adhesion solve with ψ tangents, creep slopes and node cuts from a coarse conventional
    solve (or from the standing plan a re-plan replaces), settled.

    When that is infeasible, the tangents are taken from the fastest adhesion run instead: at its
    own speeds the tangents are exact, so any running time it meets is then feasible, and the
    minimum reported to the user is one a plan can achieve. Raises `Infeasible` with no plan.
    """
    end_m = float(mesh.nodes_m[-1])
    if standing is None or not standing.covers(end_m) or not standing.limits_unchanged(mesh):
        # A restriction that arrived since moves the speeds far from the standing plan's: a
        # coarse solve under the new limits places the tangents better than that plan would.
        speed, force, node_speed = _guide(ctx, mesh, boundary)
        reference: tuple[np.ndarray, np.ndarray] | None = (speed, force)
    else:
        (speed, force), node_speed = standing.on(mesh), standing.at_nodes(mesh)
        # A train late or off the plan's speed pulls and brakes where that plan did not.
        on_clock = standing.on_clock(mesh.nodes_m[0], ctx.start_s, boundary.start_speed_mps)
        reference = (speed, force) if on_clock else None
    soft = boundary.soft_speed_limits
    setup = ctx.setup(mesh, speed, force, soft=soft)
    data = ctx.program(mesh, boundary, setup, node_speed, reference=reference)
    try:
        return _settle(ctx, *_first_solve(ctx, data))
    except Infeasible:
        if boundary.running_time_s is None:
            raise
    _, fastest = _adhesion_solve(ctx, mesh, replace(boundary, running_time_s=None))
    if fastest.total_time_s > boundary.running_time_s:
        raise Infeasible(f"minimum {fastest.total_time_s:.3f} s")
    setup = ctx.setup(
        mesh, fastest.rms_speed_mps, fastest.adhesion_force_n, motor_share(fastest), soft
    )
    reference = (fastest.rms_speed_mps, fastest.adhesion_force_n)
    data = ctx.program(mesh, boundary, setup, fastest.speed_mps, reference=reference)
    return _settle(ctx, *ctx.run(data))


def _solve(
    ctx: PlanContext, mesh: Mesh, boundary: Boundary, standing: StandingPlan | None = None
) -> tuple[ProgramData, Solution]:
    """Solve the request's model on a mesh: the program actually solved and its plan."""
    if not ctx.adhesion:
        # The guide's node speeds place the node cuts: one cheap coarse solve instead of a
        # fine solve without them.
        node_speed, reference = None, None
        if ctx.options.node_envelope:
            speed, force, node_speed = _guide(ctx, mesh, boundary)
            reference = (speed, force)
        data = ctx.program(mesh, boundary, None, node_speed, reference=reference)
        return _settle(ctx, *_first_solve(ctx, data))
    data, sol = _adhesion_solve(ctx, mesh, boundary, standing)
    if ctx.options.accuracy == Accuracy.refined:
        data, sol = _refined(ctx, mesh, data, sol)
    return data, sol


def _refined(
    ctx: PlanContext, mesh: Mesh, data: ProgramData, sol: Solution
) -> tuple[ProgramData, Solution]:
    """Refine the windows until the envelope matches the true law, starting from the learned
    widths where every mode has them, and learn the widths it ends with. A trial whose plan
    crossed force-limit rows set aside leaves them in the program for the trials after it."""
    setup = data.adhesion
    assert setup is not None
    halves = ctx.learned_halves(mesh, sol) if ctx.learned else None
    solved = data

    def solve_trial(trial: AdhesionSetup) -> Solution:
        nonlocal solved
        solved, trial_sol = ctx.run(replace(solved, adhesion=trial))
        return trial_sol

    refined = refine(
        mesh,
        ctx.train,
        setup,
        sol,
        solve=solve_trial,
        solves_left=lambda: ctx.clock.solves < REFINE_MAX_SOLVES,
        half_widths=halves,
    )
    if refined.converged and refined.setup is not setup:
        speed = refined.sol.rms_speed_mps
        grip = at_grip(mesh, ctx.train, refined.sol, setup.safety_factor)
        for cond, m in mode_masks(mesh.conditions).items():
            ctx.cache.learn(
                ctx.train,
                cond,
                setup.safety_factor,
                speed[m],
                grip[m],
                refined.half_psi[m],
                refined.half_gamma[m],
                ctx.clock.solves,
            )
    return replace(solved, adhesion=refined.setup), refined.sol


def _minimum_time_s(ctx: PlanContext, mesh: Mesh, boundary: Boundary) -> float:
    """The fastest run's time (s) under the request's model; raises `Infeasible` if none."""
    _, sol = _solve(ctx.fresh_clock(), mesh, replace(boundary, running_time_s=None))
    return sol.total_time_s


def _diagnose(ctx: PlanContext, mesh: Mesh, boundary: Boundary) -> ProgramInfeasible:
    """Say why no plan exists: the minimum running time, or what has none."""
    t_min: float | None
    try:
        t_min = float(np.ceil(_minimum_time_s(ctx, mesh, boundary) * 10) / 10)
    except Infeasible:
        t_min = None
    asked = boundary.running_time_s or 0.0
    if t_min is not None and asked < t_min:
        return ProgramInfeasible(
            f"running time {asked:.1f} s is below the minimum {t_min:.1f} s for this line and "
            "train: ask for at least the minimum",
            InfeasibleKind.running_time,
            t_min,
        )
    if boundary.end_speed_mps > 0:
        reason = _end_speed_reason(ctx, mesh, boundary, margin_mps=1.0)
        if reason is not None:
            return reason
    if t_min is not None:
        return ProgramInfeasible(
            f"no plan meets the running time {asked:.1f} s although the fastest run takes "
            f"{t_min:.1f} s: ask for a running time closer to the minimum, or an end speed "
            "further from the highest the train reaches",
            InfeasibleKind.running_time,
            t_min,
        )
    halts, windows = ctx.timetable(mesh)
    windowed = bool(windows) or any(
        h.earliest_arrival_s is not None
        or h.latest_arrival_s is not None
        or h.earliest_departure_s is not None
        for h in halts
    )
    if windowed:
        reason = _window_reason(ctx, mesh, boundary)
        if reason is not None:
            return reason
    setup = None
    if ctx.adhesion:
        setup = ctx.setup(mesh, 0.7 * mesh.speed_limit_mps, np.zeros(mesh.n))
    from_rest = Boundary(0.0, boundary.end_speed_mps, None)
    open_halts = ctx.timetable(mesh, windows=False)[0]
    if not _runs(ctx, ProgramData(mesh, ctx.train, from_rest, setup, halts=open_halts)):
        return ProgramInfeasible(
            "the train cannot run this line with its traction (a gradient too steep to climb "
            "or an end speed it cannot reach under the limits): no running time is long enough",
            InfeasibleKind.traction,
        )
    fastest = replace(boundary, running_time_s=None)
    if windowed and _runs(ctx, ProgramData(mesh, ctx.train, fastest, setup, halts=open_halts)):
        return ProgramInfeasible(
            "the windows of the stops and timing points cannot all be met by one run (an "
            "earliest time too late for a later latest one): widen a window",
            InfeasibleKind.timing_window,
            field="timetable.timing_points",
        )
    return ProgramInfeasible(
        f"the train cannot brake from its start speed {boundary.start_speed_mps * 3.6:.1f} km/h "
        f"{_braking_ahead(mesh, boundary.start_speed_mps, halts)}: no running time is long enough",
        InfeasibleKind.start_speed,
    )


def _braking_ahead(mesh: Mesh, start_mps: float, halts: tuple[Halt, ...]) -> str:
    """What a train too fast to brake in time has ahead: the first stop, and the first limit
    below its speed before that stop (the run restarts from rest there)."""
    x0 = mesh.nodes_m[0]
    stop = min(halts, key=lambda h: h.node) if halts else None
    end = stop.node if stop is not None else mesh.n
    lower = np.flatnonzero(mesh.node_limit_mps[1 : end + 1] < start_mps - 1e-6)
    parts = []
    if len(lower):
        j = int(lower[0]) + 1
        parts.append(
            f"for the {3.6 * mesh.node_limit_mps[j]:.0f} km/h limit "
            f"{(mesh.nodes_m[j] - x0) / 1e3:.1f} km ahead"
        )
    if stop is not None:
        parts.append(
            f"to stop at {stop.name!r} {(mesh.nodes_m[stop.node] - x0) / 1e3:.1f} km ahead"
        )
    return " or ".join(parts) or "in time for the line ahead"


def _runs(ctx: PlanContext, data: ProgramData) -> bool:
    """Whether `data` has a plan."""
    try:
        ctx.fresh_clock().run(data)
    except Infeasible:
        return False
    return True


def _window_reason(ctx: PlanContext, mesh: Mesh, boundary: Boundary) -> ProgramInfeasible | None:
    """The first stop or timing point whose window no run can meet, with the earliest time it
    can be reached (s from the journey's departure); None when the fastest run meets them all."""
    open_ctx = replace(ctx, request=without_windows(ctx.request))
    try:
        data, fastest = _solve(open_ctx.fresh_clock(), mesh, replace(boundary, running_time_s=None))
    except Infeasible:
        return None
    times = ctx.start_s + fastest.node_time_s(mesh.segment_m, tuple(h.node for h in data.halts))
    tt = ctx.request.timetable
    late = [
        (s.position_m, "timetable.stops", k, s.name, s.latest_arrival_s)
        for k, s in enumerate(tt.stops)
    ]
    late += [
        (p.position_m, "timetable.timing_points", k, p.name, p.latest_s)
        for k, p in enumerate(tt.timing_points)
    ]
    for position, field_name, k, name, latest in sorted(late):
        if latest is None or not mesh.nodes_m[0] < position <= mesh.nodes_m[-1]:
            continue
        reached = float(times[mesh.node_at(position)])
        if reached > latest + 0.5:
            what = "latest_arrival_s" if field_name == "timetable.stops" else "latest_s"
            return ProgramInfeasible(
                f"{field_name}[{k}] ({name!r}): no run reaches it by {what} = {latest:g} s; the "
                f"earliest it can be reached is {np.ceil(reached):.0f} s",
                InfeasibleKind.timing_window,
                field=f"{field_name}.{k}.{what}",
                earliest_s=float(np.ceil(reached)),
            )
    return None


def without_windows(request: PlanRequest) -> PlanRequest:
    """The request with every stop and timing-point window opened (dwell kept)."""
    tt = request.timetable
    stops = [
        s.model_copy(
            update={
                "earliest_arrival_s": None,
                "latest_arrival_s": None,
                "earliest_departure_s": None,
            }
        )
        for s in tt.stops
    ]
    points = [p.model_copy(update={"earliest_s": None, "latest_s": None}) for p in tt.timing_points]
    timetable = tt.model_copy(update={"stops": stops, "timing_points": points})
    return request.model_copy(update={"timetable": timetable})


def _end_speed_reason(
    ctx: PlanContext, mesh: Mesh, boundary: Boundary, margin_mps: float
) -> ProgramInfeasible | None:
    """An end speed above what the fastest acceleration reaches at the line end (less
    `margin_mps`), as a problem naming `timetable.end_speed_kmh` and the highest speed."""
    request, train = ctx.request, ctx.train
    start_m, start_v = mesh.nodes_m[0], boundary.start_speed_mps
    stops = [s.position_m for s in request.timetable.stops if start_m < s.position_m]
    if stops:
        start_m, start_v = stops[-1], 0.0
    route = route_of(request, train)
    grip = ctx.options.safety_factor * train.powered_mass_kg * G if ctx.adhesion else None
    reach = highest_end_speed_mps(train, route, start_m, start_v, grip)
    if boundary.end_speed_mps <= reach - margin_mps:
        return None
    return ProgramInfeasible(
        f"timetable.end_speed_kmh = {3.6 * boundary.end_speed_mps:.1f} km/h cannot be reached: "
        f"accelerating as hard as it can, the train reaches the line end at "
        f"{3.6 * reach:.1f} km/h; ask for at most that",
        InfeasibleKind.end_speed,
        field="timetable.end_speed_kmh",
    )


def _hardest_braking(
    ctx: PlanContext, mesh: Mesh, boundary: Boundary, warnings: list[str]
) -> tuple[ProgramData, Solution]:
    """A train too fast for a limit ahead: the hardest braking, then an ordinary plan.

    Soft limits (excess at a dominant cost) find how slow the braking can get; the plan then
    runs under limits raised to what that braking reaches, on time if it can within them, else
    as the fastest run within them.
    """
    soft = replace(boundary, running_time_s=None, soft_speed_limits=True)
    scratch = replace(ctx, clock=Clock(ctx.clock.time_limit_s, ctx.clock.deadline))
    _, braking = _solve(scratch, mesh, soft)
    warnings.append(_overspeed_warning(mesh, braking))
    # The raised limits stay soft: the second solve's tangents differ a little from the first's,
    # and a hard limit a hair below its braking would be met through u < √b instead.
    raised = _raise_limits(mesh, braking)
    soft_on_time = replace(boundary, soft_speed_limits=True)
    try:
        data, sol = _solve(ctx, raised, soft_on_time)
        # Soft limits yield to the running time: a plan on time only by running faster than
        # the braking lets it (on into the restriction) is none.
        if np.max(sol.speed_mps - raised.node_limit_mps) <= RAISED_LIMIT_TOL_MPS:
            return data, sol
    except Infeasible:
        pass
    warnings.append("the hardest braking costs time: the plan is the fastest run left")
    return _solve(ctx, raised, replace(soft_on_time, running_time_s=None))


RAISED_LIMIT_TOL_MPS = 0.05
"""How far (m/s) a plan after the hardest braking may run above the limits raised to that
braking's speeds (themselves 0.3 m/s above them) and still count as on time within them."""


def _raise_limits(mesh: Mesh, braking: Solution) -> Mesh:
    """The mesh with each segment's limit raised to what the hardest braking reaches there."""
    v = braking.speed_mps
    reach = np.maximum(v[:-1], v[1:])
    lim = mesh.speed_limit_mps
    return replace(mesh, speed_limit_mps=np.where(reach > lim * (1 + 1e-4), reach + 0.3, lim))


def _overspeed_warning(mesh: Mesh, sol: Solution) -> str:
    """Where and by how much a hardest-braking plan exceeds the limits."""
    excess = sol.speed_mps - mesh.node_limit_mps
    j = int(np.argmax(excess))
    return (
        f"the train cannot brake in time for the {3.6 * mesh.node_limit_mps[j]:.0f} km/h limit "
        f"at {mesh.nodes_m[j]:.0f} m: the plan brakes as hard as allowed and exceeds limits by "
        f"up to {3.6 * excess[j]:.1f} km/h"
    )


def plan(
    request: PlanRequest,
    *,
    start: RunStart | None = None,
    running_time_s: float | None = None,
    cache: BoundsCache = DEFAULT_CACHE,
    time_limit_s: float = DEFAULT_TIME_LIMIT_S,
    plan_id: str | None = None,
    minimum_time: bool = False,
    allow_overspeed: bool = False,
    standing: StandingPlan | None = None,
    grading: Grading | None = None,
    horizon: Horizon | None = None,
    started: float | None = None,
) -> PlanOutcome:
    """Plan the run (or the rest of it from `start`) energy-optimally within the running time.

    `running_time_s` overrides the timetable's (a re-plan passes the time left);
    `minimum_time` plans the fastest run instead (for a train that is already late).
    `allow_overspeed`: a train too fast to brake for a limit ahead gets the hardest braking the
    train allows instead of an error, with a warning (its speed-limit check fails).
    `standing`: the plan a re-plan replaces, whose speeds place the adhesion model's tangents.
    `grading`: segment lengths by position (a graded re-plan mesh) instead of uniform ones.
    `horizon`: plan only to its end, at its end speed, pricing the time instead of holding a
    running time.
    `started`: the `time.perf_counter()` the request began at (a re-plan's, before its grading
    and any plan it tried first): the time limit and `timings_ms.total` run from it.

    Raises `ProgramInfeasible` (with the minimum running time where one exists),
    `NumericalSolverError`, `SolverTimeLimitError` or `DataError`; never returns an unchecked
    plan.
    """
    started = time.perf_counter() if started is None else started
    start = start or RunStart()
    ctx = PlanContext(
        request,
        TrainModel.from_spec(request.train_spec),
        Clock.starting(time_limit_s, started),
        cache=cache,
    )
    t_run = request.timetable.running_time_s if running_time_s is None else running_time_s
    tt = request.timetable
    boundary = Boundary(
        start_speed_mps=tt.start_speed_kmh / 3.6 if start.speed_mps is None else start.speed_mps,
        end_speed_mps=tt.end_speed_kmh / 3.6,
        running_time_s=None if minimum_time else t_run,
        start_time_s=start.elapsed_s,
    )
    if horizon is not None:
        boundary = replace(
            boundary, end_speed_mps=horizon.end_speed_mps, running_time_s=None, horizon=horizon
        )
    ctx.start_s, ctx.horizon = start.elapsed_s, horizon
    check_journey(request, ctx.train)
    mesh = ctx.mesh(boundary, start.position_m, grading=grading)
    if boundary.end_speed_mps > 0 and horizon is None:
        # An end speed beyond the fastest acceleration is said at once, without solves.
        unreachable = _end_speed_reason(ctx, mesh, boundary, -END_SPEED_TOL_MPS)
        if unreachable is not None:
            raise unreachable
    if ctx.adhesion:
        k = ctx.options.safety_factor
        ctx.boxes = {c.value: cache.get(ctx.train, c, k) for c in mesh.modes}
        if ctx.options.accuracy == Accuracy.refined:
            learned = {c: cache.windows(ctx.train, c, k) for c in mesh.modes}
            ctx.learned = {c: w for c, w in learned.items() if w is not None}
            if len(ctx.learned) < len(learned):
                ctx.learned = {}
    warnings = plausibility_warnings(request)
    if ctx.train.spec.length_m == 0:
        warnings.append(
            "train.length_m is 0: the train is planned as a point, so limits end at its head; "
            "give the train length for limits to hold until the tail clears them"
        )
    try:
        data, sol = _solve(ctx, mesh, boundary, standing)
    except Infeasible:
        reason = _diagnose(ctx, mesh, boundary)
        if not (allow_overspeed and reason.kind is InfeasibleKind.start_speed):
            raise reason from None
        try:
            data, sol = _hardest_braking(ctx, mesh, boundary, warnings)
        except Infeasible:
            raise reason from None
    over = boundary.start_speed_mps - mesh.node_limit_mps[0]
    if allow_overspeed and over > 1e-6 * mesh.node_limit_mps[0] and not warnings:
        warnings.append(
            f"the train runs {3.6 * over:.2f} km/h above the "
            f"{3.6 * mesh.node_limit_mps[0]:.0f} km/h limit at {mesh.nodes_m[0]:.0f} m and "
            "cannot brake in time to be under it there: the plan brakes to the limit as soon "
            "as the train can"
        )
    warnings += _early_warnings(request, data, sol, start.elapsed_s)
    asked_s = boundary.running_time_s
    if asked_s is not None and asked_s - sol.total_time_s > max(1e-3 * asked_s, WINDOW_TOL_S):
        warnings.append(
            f"the plan arrives {asked_s - sol.total_time_s:.0f} s before the timetable: the run "
            "cannot use all the time left (more of it would save no energy)"
        )
    saved = 0
    if ctx.learned:
        saved = max(max(w.solves for w in ctx.learned.values()) - ctx.clock.solves, 0)
        cache.saved(saved)

    def respond(sol: Solution) -> PlanResponse:
        return build_response(
            data,
            sol,
            request=request,
            windows_from_cache=(
                bool(ctx.learned) if ctx.options.accuracy == Accuracy.refined else None
            ),
            solves_saved=saved,
            check_mesh=mesh,
            boxes=ctx.boxes,
            plan_id=plan_id,
            warnings=warnings,
            solves=ctx.clock.solves,
            build_s=ctx.clock.build_s,
            solve_s=ctx.clock.solve_s,
            started=started,
        )

    response = respond(sol)
    if not response.checks_passed and not sol.refined and not _overspeed(response):
        # Without iterative refinement the KKT solves are a little less exact: a failed check
        # may be theirs. The same program once more with it; kept if its checks pass.
        try:
            data, again = ctx.run(data, refine=True)
        except (Infeasible, NumericalSolverError):
            again = None
        if again is not None and (retried := respond(again)).checks_passed:
            response, sol = retried, again
    return PlanOutcome(response, mesh, sol, setup_windows(data.adhesion))


def _overspeed(response: PlanResponse) -> bool:
    """A hardest-braking plan: its speed-limit check fails by design, its warning says so."""
    return any("cannot brake in time" in w for w in response.warnings)


def minimum_running_time(
    request: PlanRequest,
    *,
    time_limit_s: float = DEFAULT_TIME_LIMIT_S,
    cache: BoundsCache = DEFAULT_CACHE,
) -> float:
    """The shortest running time (s) the line and train allow under the request's model.

    The adhesion model takes its ψ tangents from a conventional minimum-time solve, as `plan`.
    """
    out = plan(request, time_limit_s=time_limit_s, cache=cache, minimum_time=True)
    return out.response.running_time_s
