"""Request → plan: mesh → bounds → model → solve → checks → response (docs/model.md §1–5).

The service and the CLI both call `plan` and `minimum_running_time`; nothing here knows HTTP.
"""

from __future__ import annotations

import time
import uuid
from dataclasses import dataclass, field, replace
from importlib import metadata

import numpy as np

from schemas.plan import (
    Accuracy,
    AdhesionAccuracy,
    ModeBounds,
    ModelKind,
    PlanRequest,
    PlanResponse,
    PlanStatus,
    Timings,
    WheelsetForm,
)
from solver.adhesion import creep_curve, mode_masks, psi, psi_tangent_in_b
from solver.bounds import DEFAULT_CACHE, BoundsCache, ModeBox
from solver.checks import run_checks, segment_energy_j
from solver.errors import InfeasibleKind, ProgramInfeasible, SolverTimeLimitError
from solver.mesh import Mesh, build_mesh
from solver.models import AdhesionSetup, Boundary, Solution
from solver.profiles import advice_from_profile, build_profile
from solver.socp import DirectProblem, build_direct
from solver.solve import DEFAULT_TIME_LIMIT_S, Infeasible, solve_direct
from solver.train import G, TrainModel

try:
    SERVICE_VERSION = metadata.version("eetc-advisory")
except metadata.PackageNotFoundError:  # running from a source tree
    SERVICE_VERSION = "0.0.0"

GUIDE_SEGMENT_M = 400.0
"""Segment length (m) of the cheap conventional pre-solve placing ψ tangents and creep slopes."""
GRADE_BELOW_MPS = 15.0
"""End speed (m/s) below which the mesh grades the end segment (see `build_mesh`)."""
MIN_LOSS_SPEED_MPS = 2.0
"""Speed floor in the creep-loss weight f·vs/v, for robustness near standstill."""
TIGHTNESS_TOL = 1e-4
"""max |u² − b| / max b above which a plan with time to spare is re-solved at its arrival time."""
BIND_MAX_SOLVES = 4
TANGENT_SETTLED_MPS = 0.05
"""Largest move (m/s) of the speed tangent between re-solves that counts as settled."""
REFINE_TARGET_ERR = 0.01
REFINE_MAX_SOLVES = 12
WINDOW_SHRINK = 0.5


@dataclass(frozen=True)
class RunStart:
    """Where a (re-)plan starts: line position, speed, elapsed time."""

    position_m: float = 0.0
    speed_mps: float | None = None
    elapsed_s: float = 0.0


@dataclass(frozen=True)
class StandingPlan:
    """The plan a re-plan replaces: its speeds and forces place the ψ tangents and creep slopes,
    so a re-plan in cached rail modes is a single adhesion solve."""

    segment_mid_m: np.ndarray
    speed_mps: np.ndarray
    force_n: np.ndarray

    @classmethod
    def from_response(cls, response: PlanResponse) -> StandingPlan:
        seg = response.profile.segments
        return cls(
            segment_mid_m=(np.asarray(seg.start_m) + np.asarray(seg.end_m)) / 2,
            speed_mps=np.asarray(seg.speed_mps),
            force_n=np.asarray(seg.adhesion_force_n),
        )

    def on(self, mesh: Mesh) -> tuple[np.ndarray, np.ndarray]:
        """Speed and force at the segments of another mesh of the same line."""
        mids = 0.5 * (mesh.nodes_m[:-1] + mesh.nodes_m[1:])
        return (
            np.interp(mids, self.segment_mid_m, self.speed_mps),
            np.interp(mids, self.segment_mid_m, self.force_n),
        )


@dataclass
class PlanOutcome:
    """The response plus what a later re-plan can start from."""

    response: PlanResponse
    mesh: Mesh
    solution: Solution
    windows: dict[str, list[float]] = field(default_factory=dict)


@dataclass
class _Clock:
    """Counts a plan's solves and holds its deadline: the time limit covers all of them."""

    deadline: float = float("inf")
    """perf_counter() value by which every solve of the plan must end."""
    build_s: float = 0.0
    solve_s: float = 0.0
    solves: int = 0

    def left_s(self, time_limit_s: float) -> float:
        """Time for the next solve (s); raises `SolverTimeLimitError` when none is left."""
        left = min(time_limit_s, self.deadline - time.perf_counter())
        if left <= 0:
            raise SolverTimeLimitError(
                f"the plan's solves used up the time limit of {time_limit_s:g} s: "
                "use fewer segments"
            )
        return left

    def run(self, problem: DirectProblem, time_limit_s: float) -> Solution:
        sol = solve_direct(problem, time_limit_s=self.left_s(time_limit_s))
        self.build_s += problem.build_s
        self.solve_s += sol.solve_s
        self.solves += 1
        return sol


def _boundary(request: PlanRequest, start: RunStart, running_time_s: float | None) -> Boundary:
    v0 = request.timetable.start_speed_kmh / 3.6 if start.speed_mps is None else start.speed_mps
    return Boundary(
        start_speed_mps=v0,
        end_speed_mps=request.timetable.end_speed_kmh / 3.6,
        running_time_s=running_time_s,
        start_time_s=start.elapsed_s,
    )


def _mesh(
    request: PlanRequest,
    train: TrainModel,
    boundary: Boundary,
    start_m: float,
    coarse: bool = False,
) -> Mesh:
    o = request.options
    seg = max(o.segment_length_m, GUIDE_SEGMENT_M) if coarse else o.segment_length_m
    segments = None
    if o.segments and not coarse:
        segments = o.segments
    elif o.segments:
        span = request.line.length_m - start_m
        segments = max(2, min(o.segments, int(span / GUIDE_SEGMENT_M)))
    return build_mesh(
        request.line,
        request.rail_conditions,
        train.max_speed_mps,
        segment_length_m=seg,
        segments=segments,
        start_m=start_m,
        grade_start=boundary.start_speed_mps < GRADE_BELOW_MPS,
        grade_end=boundary.end_speed_mps < GRADE_BELOW_MPS,
    )


def _build(
    mesh: Mesh,
    train: TrainModel,
    boundary: Boundary,
    setup: AdhesionSetup | None,
    speed_tangent_mps: np.ndarray | None = None,
) -> DirectProblem:
    return build_direct(mesh, train, boundary, setup, speed_tangent_mps)


def _mode_boxes(
    mesh: Mesh, train: TrainModel, k: float, cache: BoundsCache
) -> dict[str, tuple[ModeBox, bool]]:
    return {c.value: cache.get(train, c, k) for c in mesh.modes}


def _adhesion_setup(
    mesh: Mesh,
    train: TrainModel,
    boxes: dict[str, tuple[ModeBox, bool]],
    request: PlanRequest,
    guide_speed_mps: np.ndarray,
    guide_force_n: np.ndarray,
    motor_share: np.ndarray | float = 1.0,
    speed_cap_mps: np.ndarray | None = None,
) -> AdhesionSetup:
    """Per-segment McCormick data: mode boxes, ψ tangents at the guide speed, creep secants.

    The ψ box of a segment is the tangent's own range over [0, limit²], so it never cuts off a
    feasible speed (`speed_cap_mps` widens it where limits are soft); the creep slope is the true
    curve's secant at the creep the guide force needs.
    """
    o = request.options
    k = o.safety_factor
    cap = mesh.speed_limit_mps if speed_cap_mps is None else speed_cap_mps
    box = [boxes[c.value][0] for c in mesh.conditions]
    peak = np.array([b.gamma_peak for b in box])
    peak_creep = np.array([b.peak_creep_mps for b in box])
    q0, q1 = psi_tangent_in_b(guide_speed_mps)
    psi_hat = psi(guide_speed_mps)
    gamma_need = guide_force_n / (k * train.powered_mass_kg * G * psi_hat)
    slope = np.empty(mesh.n)
    for cond, m in mode_masks(mesh.conditions).items():
        curve = creep_curve(cond)
        vs = curve.inverse(gamma_need[m])
        vs = np.where(np.isnan(vs), curve.peak_creep_mps, vs)
        slope[m] = curve.secant_slope(vs)
    slope = np.minimum(slope, peak / np.maximum(peak_creep, 1e-9) * 10)
    return AdhesionSetup(
        psi_lower=np.minimum(q0 + q1 * cap**2, q0),
        psi_upper=np.minimum(q0, 1.0),
        gamma_lower=np.array([b.gamma_lower for b in box]),
        gamma_upper=np.array([b.gamma_upper for b in box]),
        psi_q0=q0,
        psi_q1=q1,
        creep_slope=slope,
        loss_weight=loss_weight(train, k, psi_hat, slope, guide_speed_mps, motor_share),
        gamma_peak=peak,
        safety_factor=k,
        wheelset=o.wheelset.value,
        penalty_lambda=o.penalty_lambda,
    )


def loss_weight(
    train: TrainModel,
    k: float,
    psi_hat: np.ndarray,
    slope: np.ndarray,
    speed_mps: np.ndarray,
    motor_share: np.ndarray | float = 1.0,
) -> np.ndarray:
    """Creep-loss weight: loss ≈ weight · D · vs² (J), docs/model.md §3.

    The motor turns the wheel at v + vs, so its work exceeds F_m·D by F_m·vs·D/v; with
    f_ele = k W g ψ̂ p0 vs and F_m = share · f_ele that is (share k W g ψ̂ p0 / v) · D · vs².
    """
    wg = train.powered_mass_kg * G
    return motor_share * k * wg * psi_hat * slope / np.maximum(speed_mps, MIN_LOSS_SPEED_MPS)


def motor_share(sol: Solution) -> np.ndarray:
    """F_m / f_ele per segment of a solved plan (1 where the rail force is small), in [0.5, 2]."""
    fel = sol.adhesion_force_n
    small = np.abs(fel) < 1e-3 * max(float(np.abs(fel).max()), 1.0)
    share = np.where(small, 1.0, sol.motor_force_n / np.where(small, 1.0, fel))
    return np.clip(share, 0.5, 2.0)


def creep_loss_j(mesh: Mesh, setup: AdhesionSetup | None, sol: Solution) -> np.ndarray:
    """The creep loss per segment the model charged (J)."""
    if setup is None:
        return np.zeros(mesh.n)
    return setup.loss_weight * mesh.segment_m * sol.creep_model_mps**2


def _guide(
    request: PlanRequest,
    train: TrainModel,
    mesh: Mesh,
    boundary: Boundary,
    clock: _Clock,
    time_limit_s: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Speed and force per fine segment from a coarse conventional solve (tangent points)."""
    coarse = _mesh(request, train, boundary, mesh.nodes_m[0], coarse=True)
    # Near the minimum the coarse mesh may be just too slow (guide by its fastest run), and a
    # fine mesh with limits raised for hardest braking has no coarse twin (guide with soft limits).
    fastest = replace(boundary, running_time_s=None)
    for attempt in (boundary, fastest, replace(fastest, soft_speed_limits=True)):
        try:
            sol = clock.run(_build(coarse, train, attempt, None), time_limit_s)
            break
        except Infeasible:
            if attempt.soft_speed_limits:
                raise
    guide = StandingPlan(
        segment_mid_m=0.5 * (coarse.nodes_m[:-1] + coarse.nodes_m[1:]),
        speed_mps=sol.rms_speed_mps,
        force_n=sol.adhesion_force_n,
    )
    return guide.on(mesh)


def _adhesion_solve(
    request: PlanRequest,
    train: TrainModel,
    mesh: Mesh,
    boundary: Boundary,
    boxes: dict[str, tuple[ModeBox, bool]],
    clock: _Clock,
    time_limit_s: float,
    standing: StandingPlan | None = None,
) -> tuple[AdhesionSetup, Solution]:
    """One adhesion solve with ψ tangents and creep slopes from a coarse conventional solve
    (or from the standing plan a re-plan replaces).

    When that is infeasible, the tangents are taken from the fastest adhesion run instead: at its
    own speeds the tangents are exact, so any running time it meets is then feasible, and the
    minimum reported to the user is one a plan can achieve. Raises `Infeasible` with no plan.
    """
    if standing is None:
        speed, force = _guide(request, train, mesh, boundary, clock, time_limit_s)
    else:
        speed, force = standing.on(mesh)
    cap = np.full(mesh.n, train.max_speed_mps) if boundary.soft_speed_limits else None
    setup = _adhesion_setup(mesh, train, boxes, request, speed, force, speed_cap_mps=cap)
    try:
        return setup, clock.run(_build(mesh, train, boundary, setup), time_limit_s)
    except Infeasible:
        if boundary.running_time_s is None:
            raise
    _, fastest = _adhesion_solve(
        request, train, mesh, replace(boundary, running_time_s=None), boxes, clock, time_limit_s
    )
    if fastest.tau.sum() > boundary.running_time_s:
        raise Infeasible(f"minimum {fastest.tau.sum():.3f} s")
    v = fastest.rms_speed_mps
    setup = _adhesion_setup(
        mesh, train, boxes, request, v, fastest.adhesion_force_n, motor_share(fastest), cap
    )
    return setup, clock.run(_build(mesh, train, boundary, setup), time_limit_s)


def _minimum_time_s(
    request: PlanRequest,
    train: TrainModel,
    mesh: Mesh,
    boundary: Boundary,
    boxes: dict[str, tuple[ModeBox, bool]],
    time_limit_s: float,
) -> float:
    """The fastest run's time (s) under the request's model; raises `Infeasible` if none."""
    fastest = replace(boundary, running_time_s=None)
    clock = _Clock(deadline=time.perf_counter() + time_limit_s)
    if request.options.model == ModelKind.conventional:
        return float(clock.run(_build(mesh, train, fastest, None), time_limit_s).tau.sum())
    _, sol = _adhesion_solve(request, train, mesh, fastest, boxes, clock, time_limit_s)
    return float(sol.tau.sum())


def _diagnose(
    request: PlanRequest,
    train: TrainModel,
    mesh: Mesh,
    boundary: Boundary,
    boxes: dict[str, tuple[ModeBox, bool]],
    time_limit_s: float,
) -> ProgramInfeasible:
    """Say why no plan exists: the minimum running time, or what has none."""
    try:
        t_min = _minimum_time_s(request, train, mesh, boundary, boxes, time_limit_s)
    except Infeasible:
        pass
    else:
        t_min = float(np.ceil(t_min * 10) / 10)
        asked = boundary.running_time_s or 0.0
        return ProgramInfeasible(
            f"running time {asked:.1f} s is below the minimum {t_min:.1f} s for this line and "
            "train: ask for at least the minimum",
            InfeasibleKind.running_time,
            t_min,
        )
    setup = None
    if request.options.model == ModelKind.adhesion:
        guide = 0.7 * mesh.speed_limit_mps
        setup = _adhesion_setup(mesh, train, boxes, request, guide, np.zeros(mesh.n))
    from_rest = Boundary(0.0, boundary.end_speed_mps, None)
    try:
        solve_direct(_build(mesh, train, from_rest, setup), time_limit_s=time_limit_s)
    except Infeasible:
        return ProgramInfeasible(
            "the train cannot run this line with its traction (a gradient too steep to climb "
            "or an end speed it cannot reach under the limits): no running time is long enough",
            InfeasibleKind.traction,
        )
    return ProgramInfeasible(
        f"the train cannot brake from its start speed {boundary.start_speed_mps * 3.6:.1f} km/h "
        "to a lower speed limit ahead: no running time is long enough",
        InfeasibleKind.start_speed,
    )


def _mccormick_error(
    mesh: Mesh, train: TrainModel, setup: AdhesionSetup, sol: Solution
) -> tuple[float, float]:
    """err_ave and err_max of paper eq. 41–42: μ_model vs ψ(v)·γ(vs_model)."""
    mu = sol.adhesion_force_n / (setup.safety_factor * train.powered_mass_kg * G)
    v = sol.rms_speed_mps
    real = np.empty(mesh.n)
    for cond, m in mode_masks(mesh.conditions).items():
        real[m] = psi(v[m]) * creep_curve(cond).gamma(sol.creep_model_mps[m])
    scale = max(float(np.abs(mu).max()), 1e-12)
    err = np.abs(mu - real) / scale
    return float(err.mean()), float(err.max())


def _refine(
    mesh: Mesh,
    train: TrainModel,
    boundary: Boundary,
    setup: AdhesionSetup,
    sol: Solution,
    clock: _Clock,
    time_limit_s: float,
) -> tuple[AdhesionSetup, Solution]:
    """Per-segment creep secants and shrinking ψ/γ windows until err_max < 1% (docs/model.md §3)."""
    k = setup.safety_factor
    wg = train.powered_mass_kg * G
    half_psi = np.full(mesh.n, 0.05)
    half_gamma = 0.125 * (setup.gamma_upper - setup.gamma_lower)
    while clock.solves < REFINE_MAX_SOLVES:
        _, err_max = _mccormick_error(mesh, train, setup, sol)
        if err_max < REFINE_TARGET_ERR:
            break
        v = sol.rms_speed_mps
        q0, q1 = psi_tangent_in_b(v)
        psi_now = q0 + q1 * v**2
        mu = sol.adhesion_force_n / (k * wg)
        slope = setup.creep_slope.copy()
        gamma_now = mu / np.maximum(psi_now, 1e-9)
        for cond, m in mode_masks(mesh.conditions).items():
            curve = creep_curve(cond)
            vs = curve.inverse(gamma_now[m])
            slope[m] = np.where(np.isnan(vs), slope[m], curve.secant_slope(vs))
        psi_floor = np.minimum(q0 + q1 * mesh.speed_limit_mps**2, q0)
        psi_ceil = np.minimum(q0, 1.0)
        lo_psi = np.maximum(psi_now - half_psi, psi_floor)
        hi_psi = np.minimum(psi_now + half_psi, psi_ceil)
        # γ windows nest inside the previous ones (the lower edge never above zero creep).
        outer_lo, outer_hi = np.minimum(setup.gamma_lower, 0.0), setup.gamma_upper
        lo_g = np.maximum(gamma_now - half_gamma, outer_lo)
        hi_g = np.minimum(gamma_now + half_gamma, outer_hi)
        trial = AdhesionSetup(
            psi_lower=lo_psi,
            psi_upper=hi_psi,
            gamma_lower=lo_g,
            gamma_upper=hi_g,
            psi_q0=q0,
            psi_q1=q1,
            creep_slope=slope,
            loss_weight=loss_weight(train, k, psi(v), slope, v, motor_share(sol)),
            gamma_peak=setup.gamma_peak,
            safety_factor=k,
            wheelset=setup.wheelset,
            penalty_lambda=setup.penalty_lambda,
        )
        try:
            new = clock.run(_build(mesh, train, boundary, trial), time_limit_s)
        except Infeasible:
            half_psi *= 2
            half_gamma *= 2
            continue
        # A window edge that binds inside the valid box may cut off the optimum: widen it.
        psi_sol = q0 + q1 * (new.b[:-1] + new.b[1:]) / 2
        gam_sol = slope * new.creep_model_mps
        eps = 1e-6
        touched = (
            ((psi_sol <= lo_psi + eps) & (lo_psi > psi_floor + eps))
            | ((psi_sol >= hi_psi - eps) & (hi_psi < psi_ceil - eps))
            | ((gam_sol <= lo_g + eps) & (lo_g > outer_lo + eps))
            | ((gam_sol >= hi_g - eps) & (hi_g < outer_hi - eps))
        )
        setup, sol = trial, new
        half_psi = np.where(touched, half_psi * 2, half_psi * WINDOW_SHRINK)
        half_gamma = np.where(touched, half_gamma * 2, half_gamma * WINDOW_SHRINK)
    return setup, sol


def _bind_timetable(
    mesh: Mesh,
    train: TrainModel,
    boundary: Boundary,
    setup: AdhesionSetup | None,
    sol: Solution,
    clock: _Clock,
    time_limit_s: float,
) -> tuple[Boundary, Solution]:
    """Re-solve a plan with time to spare until u = √b.

    With slack in the timetable (a run that starts or ends at speed), nothing holds u at √b: a
    lower u lowers the B·v drag and loosens the falling envelope lines. The re-solve evaluates
    those at the tangent of √b at the plan's own speeds (conservative, exact there) and fixes the
    running time to the plan's own arrival, so the time cone binds again.
    """
    tangent: np.ndarray | None = None
    for _ in range(BIND_MAX_SOLVES):
        if boundary.running_time_s is None:
            break
        tight = np.max(np.abs(sol.u**2 - sol.b)) / max(float(sol.b.max()), 1e-9)
        rms = sol.rms_speed_mps
        # Until the tangent sits at the plan's own speeds, drag and envelope are slightly off.
        settled = tangent is None or np.max(np.abs(rms - tangent)) < TANGENT_SETTLED_MPS
        if tight < TIGHTNESS_TOL and settled:
            break
        v = np.sqrt(np.maximum(sol.b, 0))
        arrival = float(np.sum(2 * mesh.segment_m / np.maximum(v[:-1] + v[1:], 1e-9)))
        boundary = replace(boundary, running_time_s=min(arrival, boundary.running_time_s))
        tangent = rms
        sol = clock.run(_build(mesh, train, boundary, setup, tangent), time_limit_s)
    return boundary, sol


def _solve(
    request: PlanRequest,
    train: TrainModel,
    mesh: Mesh,
    boundary: Boundary,
    boxes: dict[str, tuple[ModeBox, bool]],
    clock: _Clock,
    time_limit_s: float,
    standing: StandingPlan | None = None,
) -> tuple[Boundary, AdhesionSetup | None, Solution]:
    """Solve the request's model on a mesh: the boundary actually used, the setup, the plan."""
    o = request.options
    if o.model == ModelKind.conventional:
        sol = clock.run(_build(mesh, train, boundary, None), time_limit_s)
        boundary, sol = _bind_timetable(mesh, train, boundary, None, sol, clock, time_limit_s)
        return boundary, None, sol
    setup, sol = _adhesion_solve(
        request, train, mesh, boundary, boxes, clock, time_limit_s, standing
    )
    boundary, sol = _bind_timetable(mesh, train, boundary, setup, sol, clock, time_limit_s)
    if o.accuracy == Accuracy.refined:
        setup, sol = _refine(mesh, train, boundary, setup, sol, clock, time_limit_s)
    return boundary, setup, sol


def _hardest_braking(
    request: PlanRequest,
    train: TrainModel,
    mesh: Mesh,
    boundary: Boundary,
    boxes: dict[str, tuple[ModeBox, bool]],
    clock: _Clock,
    time_limit_s: float,
    warnings: list[str],
) -> tuple[Boundary, AdhesionSetup | None, Solution]:
    """A train too fast for a limit ahead: the hardest braking, then an ordinary plan.

    Soft limits (excess at a dominant cost) find how slow the braking can get; the plan then
    runs under limits raised to what that braking reaches, on time if it still can.
    """
    soft = replace(boundary, running_time_s=None, soft_speed_limits=True)
    scratch = _Clock(deadline=clock.deadline)
    _, _, braking = _solve(request, train, mesh, soft, boxes, scratch, time_limit_s)
    warnings.append(_overspeed_warning(mesh, braking))
    # The raised limits stay soft: the second solve's tangents differ a little from the first's,
    # and a hard limit a hair below its braking would be met through u < √b instead.
    raised = _raise_limits(mesh, braking)
    soft_on_time = replace(boundary, soft_speed_limits=True)
    try:
        return _solve(request, train, raised, soft_on_time, boxes, clock, time_limit_s)
    except Infeasible:
        warnings.append("the hardest braking costs time: the plan is the fastest run left")
        fastest = replace(soft_on_time, running_time_s=None)
        return _solve(request, train, raised, fastest, boxes, clock, time_limit_s)


def _raise_limits(mesh: Mesh, braking: Solution) -> Mesh:
    """The mesh with each segment's limit raised to what the hardest braking reaches there."""
    v = np.sqrt(np.maximum(braking.b, 0))
    reach = np.maximum(v[:-1], v[1:])
    lim = mesh.speed_limit_mps
    return replace(mesh, speed_limit_mps=np.where(reach > lim * (1 + 1e-4), reach + 0.3, lim))


def _overspeed_warning(mesh: Mesh, sol: Solution) -> str:
    """Where and by how much a hardest-braking plan exceeds the limits."""
    excess = np.sqrt(np.maximum(sol.b, 0)) - mesh.node_limit_mps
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
) -> PlanOutcome:
    """Plan the run (or the rest of it from `start`) energy-optimally within the running time.

    `running_time_s` overrides the timetable's (a re-plan passes the time left);
    `minimum_time` plans the fastest run instead (for a train that is already late).
    `allow_overspeed`: a train too fast to brake for a limit ahead gets the hardest braking the
    train allows instead of an error, with a warning (its speed-limit check fails).
    `standing`: the plan a re-plan replaces, whose speeds place the adhesion model's tangents.

    Raises `ProgramInfeasible` (with the minimum running time where one exists),
    `NumericalSolverError` or `SolverTimeLimitError`; never returns an unchecked plan.
    """
    started = time.perf_counter()
    start = start or RunStart()
    train = TrainModel.from_spec(request.train_spec)
    o = request.options
    t_run: float | None = (
        request.timetable.running_time_s if running_time_s is None else running_time_s
    )
    if minimum_time:
        t_run = None
    boundary = _boundary(request, start, t_run)
    mesh = _mesh(request, train, boundary, start.position_m)
    clock = _Clock(deadline=started + time_limit_s)
    boxes: dict[str, tuple[ModeBox, bool]] = {}
    if o.model == ModelKind.adhesion:
        boxes = _mode_boxes(mesh, train, o.safety_factor, cache)
    warnings: list[str] = []
    try:
        boundary, setup, sol = _solve(
            request, train, mesh, boundary, boxes, clock, time_limit_s, standing
        )
    except Infeasible:
        reason = _diagnose(request, train, mesh, boundary, boxes, clock.left_s(time_limit_s))
        if not (allow_overspeed and reason.kind is InfeasibleKind.start_speed):
            raise reason from None
        try:
            boundary, setup, sol = _hardest_braking(
                request, train, mesh, boundary, boxes, clock, time_limit_s, warnings
            )
        except Infeasible:
            raise reason from None
    err = _mccormick_error(mesh, train, setup, sol) if setup is not None else None

    loss = creep_loss_j(mesh, setup, sol)
    checks = run_checks(
        mesh,
        train,
        boundary,
        sol,
        adhesion_model=setup is not None,
        safety_factor=o.safety_factor,
        loss_j=loss,
    )
    seg_e = segment_energy_j(train, mesh, sol, loss)
    aux_j = train.spec.auxiliary_power_w * sol.tau.sum()
    response = PlanResponse(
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
        running_time_s=float(sol.tau.sum()),
        segments=mesh.n,
        profile=build_profile(
            mesh,
            train,
            sol,
            seg_e,
            o.safety_factor,
            boundary.start_time_s,
            adhesion_model=setup is not None,
        ),
        advice=[],
        bounds=[
            ModeBounds(
                rail_condition=box.condition,
                psi_lower=box.psi_lower,
                psi_upper=box.psi_upper,
                gamma_lower=box.gamma_lower,
                gamma_upper=box.gamma_upper,
                from_cache=hit,
            )
            for box, hit in boxes.values()
        ],
        adhesion_accuracy=(
            AdhesionAccuracy(err_ave=err[0], err_max=err[1], solves=clock.solves)
            if err is not None
            else None
        ),
        checks=checks,
        checks_passed=all(c.passed for c in checks if c.enforced),
        warnings=warnings,
        timings_ms=Timings(
            build=1e3 * clock.build_s,
            solve=1e3 * clock.solve_s,
            total=1e3 * (time.perf_counter() - started),
        ),
    )
    response = response.model_copy(update={"advice": advice_from_profile(response.profile)})
    windows = {}
    if setup is not None:
        windows = {
            "psi_lower": setup.psi_lower.tolist(),
            "psi_upper": setup.psi_upper.tolist(),
            "gamma_lower": setup.gamma_lower.tolist(),
            "gamma_upper": setup.gamma_upper.tolist(),
            "creep_slope": setup.creep_slope.tolist(),
        }
    return PlanOutcome(response=response, mesh=mesh, solution=sol, windows=windows)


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
