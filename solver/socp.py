"""The EETC SOCPs assembled straight into Clarabel's matrices (the production path).

Row for row the same program as the cvxpy formulation in `solver.models` (the reference, which a
test holds this one to), built with `solver.conic` in a few milliseconds instead of cvxpy's
compile. Scales, setup and solution types are shared with `solver.models`.
"""

from __future__ import annotations

import time

import clarabel
import numpy as np

from solver.conic import Affine, ConicProgram, ConicResult, hstack
from solver.mesh import Mesh
from solver.models import (
    E0,
    F0,
    L0,
    MIN_TIME_ENERGY_WEIGHT,
    T0,
    V0,
    AdhesionSetup,
    Boundary,
    Solution,
    solution_from_values,
)
from solver.train import G, TrainModel


class DirectProblem:
    """A built program and the handles to read its variables back."""

    def __init__(self, program: ConicProgram, handles: dict[str, Affine], mesh: Mesh) -> None:
        self.program = program
        self.handles = handles
        self.mesh = mesh
        self.build_s = 0.0


def _square_le(prog: ConicProgram, x: Affine, y: Affine) -> None:
    """x² <= y rowwise, as ‖(2x, y − 1)‖ <= y + 1."""
    prog.soc(y + 1.0, 2.0 * x, y - 1.0)


OVERSPEED_WEIGHT = 1e3
"""Objective weight of speed-limit excess (scaled b) when the limits are soft: dominates time."""


def build_direct(
    mesh: Mesh,
    train: TrainModel,
    boundary: Boundary,
    adhesion: AdhesionSetup | None = None,
    speed_tangent_mps: np.ndarray | None = None,
) -> DirectProblem:
    """The conventional SOCP (adhesion None) or the adhesion-aware one; see `solver.models`.

    `speed_tangent_mps` (per segment) evaluates the motor envelope and the B·v drag at
    (b̄ + v0²) / 2v0 >= √b̄, the tangent of √b at v0, and the hyperbolas by their tangent at v0:
    conservative and exact at v = v0. With time to spare nothing else holds u at √b, and a lower
    u would lower the drag and loosen the falling envelope lines (see the planner).

    `boundary.soft_speed_limits` lets node speeds exceed their limits at a dominant cost: the
    plan then brakes as hard as the train allows for a limit it can no longer meet.
    """
    started = time.perf_counter()
    n = mesh.n
    d = mesh.segment_m / L0
    spec = train.spec
    p = ConicProgram()

    v_start, v_end = boundary.start_speed_mps / V0, boundary.end_speed_mps / V0
    b_in, u_in = p.var(n - 1), p.var(n - 1)
    b = hstack([Affine.constant(v_start**2, 1), b_in, Affine.constant(v_end**2, 1)])
    u = hstack([Affine.constant(v_start, 1), u_in, Affine.constant(v_end, 1)])
    tau, e = p.var(n), p.var(n)
    ubar = (u[:-1] + u[1:]) * 0.5
    bbar = (b[:-1] + b[1:]) * 0.5
    db = b[1:] - b[:-1]

    if speed_tangent_mps is None:
        v_env = ubar
    else:
        v0 = np.maximum(speed_tangent_mps, 1.0) / V0
        v_env = (bbar + v0**2) / (2 * v0)

    lim = mesh.node_limit_mps[1:-1] / V0
    overspeed = Affine.constant(0.0, 1)
    if boundary.soft_speed_limits:
        excess = p.var(n - 1)
        p.le(-excess)
        p.le(b_in - lim**2 - excess)
        overspeed = (excess * mesh.segment_m[1:] / mesh.segment_m.mean()).sum() * OVERSPEED_WEIGHT
    else:
        p.le(b_in - lim**2)
    p.le(-u_in)
    _square_le(p, u_in, b_in)
    # τ (u_{i-1} + u_i) >= 2 D_i: rotated cone (which also keeps τ >= 0), exact for uniform
    # acceleration.
    p.soc(tau + 2.0 * ubar, Affine.constant(2 * np.sqrt(2 * d)), tau - 2.0 * ubar)
    if boundary.running_time_s is not None:
        p.le(tau.sum() - boundary.running_time_s / T0)

    resistance = (
        v_env * (spec.davis_b_n_per_mps * V0 / F0)
        + bbar * (spec.davis_c_n_per_mps2 * V0**2 / F0)
        + (spec.davis_a_n + train.gravity_n(mesh.gradient_permille)) / F0
    )
    # The body balance (f_rail + f_mec) D = κ Δb + resistance·D defines the mechanical brake,
    # and the linearised wheelset (F_m − f_ele) D = κ_w Δb the motor force: no rows for either.
    handles: dict[str, Affine] = {"b": b, "u": u, "tau": tau, "e": e}
    loss = Affine.constant(0.0, n)
    penalty = Affine.constant(0.0, 1)
    rail = p.var(n)
    if adhesion is None:
        fm = rail
        kappa = train.effective_mass_kg * V0**2 / (2 * F0 * L0)
    else:
        kappa = train.mass_kg * V0**2 / (2 * F0 * L0)
        inertia = train.wheel_mass_equivalent_kg * V0**2 / (2 * F0 * L0)
        fm = p.var(n) if adhesion.wheelset == "paper" else rail + db * (inertia / d)
        extra, loss, penalty = _adhesion_part(p, mesh, train, adhesion, b, u, bbar, ubar, rail, fm)
        handles.update(extra)
    fmec = db * (kappa / d) + resistance - rail
    handles.update(fm=fm, fmec=fmec)
    p.le(fmec)
    p.le(-fmec - spec.max_mechanical_brake_force_n / F0)
    if adhesion is not None:
        # Braking through all axles stays within their adhesion (the paper bounds f_ele only).
        all_axles = adhesion.safety_factor * train.mass_kg * G / F0 * adhesion.gamma_peak
        p.le(-(rail + fmec) - handles["psi"] * all_axles)

    for env, sign in ((train.traction, 1.0), (train.regen, -1.0)):
        line_on, hyp_on = env.binding(mesh.speed_limit_mps)
        for k0, c0, on in zip(env.slopes, env.intercepts, line_on, strict=True):
            if on.any():
                idx = np.flatnonzero(on)
                p.le(sign * fm[idx] - (k0 * V0 / F0) * v_env[idx] - c0 / F0)
        for a0, c0, on in zip(env.hyperbola_a, env.hyperbola_c, hyp_on, strict=True):
            if on.any():
                idx = np.flatnonzero(on)
                a_s = a0 / (F0 * V0)
                if speed_tangent_mps is None:
                    # F <= a / v̄ + c with 1 / v̄ = τ / D.
                    p.le(sign * fm[idx] - tau[idx] * (a_s / d[idx]) - c0 / F0)
                else:
                    # a / v >= a (2 v0 − v) / v0², the tangent of the convex a / v.
                    w = v0[idx]
                    p.le(sign * fm[idx] - (2.0 - v_env[idx] / w) * (a_s / w) - c0 / F0)
    if spec.max_acceleration_mps2 is not None:
        p.le(db - 2 * spec.max_acceleration_mps2 * L0 / V0**2 * d)
    if spec.max_deceleration_mps2 is not None:
        p.le(-db - 2 * spec.max_deceleration_mps2 * L0 / V0**2 * d)

    motor_work = fm * d
    p.le((motor_work + loss) / spec.traction_efficiency - e)
    # Braking, the generator gets F_m (v + vs) with vs < 0: the creep loss cuts what it recovers.
    p.le((motor_work + loss) * spec.regen_efficiency - e)
    if boundary.running_time_s is None:
        p.minimize(tau.sum() + e.sum() * MIN_TIME_ENERGY_WEIGHT + overspeed)
    else:
        aux = spec.auxiliary_power_w * T0 / E0
        p.minimize(e.sum() + tau.sum() * aux + penalty + overspeed)
    problem = DirectProblem(p, handles, mesh)
    problem.build_s = time.perf_counter() - started
    return problem


def _adhesion_part(
    p: ConicProgram,
    mesh: Mesh,
    train: TrainModel,
    a: AdhesionSetup,
    b: Affine,
    u: Affine,
    bbar: Affine,
    ubar: Affine,
    fel: Affine,
    fm: Affine,
) -> tuple[dict[str, Affine], Affine, Affine]:
    """Creep, the McCormick envelope of μ = ψ·γ and the paper's wheelset (docs/model.md §3).

    `fel` is the rail force through the powered wheels, `fm` the motor force at the rail.
    """
    n = mesh.n
    d = mesh.segment_m / L0
    wg = train.powered_mass_kg * G
    vs = p.var(n)
    mu = fel * (F0 / (a.safety_factor * wg))
    gam = vs * a.creep_slope
    psi_ = bbar * (a.psi_q1 * V0**2) + a.psi_q0
    # γ ∈ [Γ_L, Γ_U] needs no rows of its own: the envelope's two lower (or two upper) planes
    # together imply it wherever Ψ_U > Ψ_L.
    flat = np.flatnonzero(a.psi_upper - a.psi_lower < 1e-9)
    if len(flat):
        p.le(a.gamma_lower[flat] - gam[flat])
        p.le(gam[flat] - a.gamma_upper[flat])
    # 0 <= b̄ <= limit² already keeps the tangent in [q0 + q1 limit², q0]: only tighter
    # (refined) windows add rows.
    floor = np.minimum(a.psi_q0 + a.psi_q1 * mesh.speed_limit_mps**2, a.psi_q0)
    low = np.flatnonzero(a.psi_lower > floor + 1e-12)
    high = np.flatnonzero(a.psi_upper < a.psi_q0 - 1e-12)
    if len(low):
        p.le(a.psi_lower[low] - psi_[low])
    if len(high):
        p.le(psi_[high] - a.psi_upper[high])
    # McCormick envelope of the bilinear μ = ψ γ on [Ψ_L, Ψ_U] × [Γ_L, Γ_U].
    p.le(gam * a.psi_lower + psi_ * a.gamma_lower - a.psi_lower * a.gamma_lower - mu)
    p.le(gam * a.psi_upper + psi_ * a.gamma_upper - a.psi_upper * a.gamma_upper - mu)
    p.le(mu - gam * a.psi_upper - psi_ * a.gamma_lower + a.psi_upper * a.gamma_lower)
    p.le(mu - gam * a.psi_lower - psi_ * a.gamma_upper + a.psi_lower * a.gamma_upper)
    handles = {"fel": fel, "vs": vs, "mu": mu, "psi": psi_}
    penalty = Affine.constant(0.0, 1)
    if a.wheelset == "paper":
        # ω̃ = ω R_w / V0: rim speed on the speed scale; βω̃ >= ω̃² relaxes βω = ω².
        omega, beta = p.var(n + 1), p.var(n + 1)
        _square_le(p, omega, beta)
        ends = np.array([0, n])
        p.eq(omega[ends] - u[ends])
        p.eq(beta[ends] - b[ends])
        p.eq(vs - ((omega[:-1] + omega[1:]) * 0.5 - ubar) * V0)
        inertia = train.wheel_mass_equivalent_kg * V0**2 / (2 * F0 * L0)
        p.eq((fm - fel) * d - (beta[1:] - beta[:-1]) * inertia)
        handles.update(omega=omega, beta_omega=beta)
        weights = mesh.segment_m / mesh.segment_m.sum()
        penalty = (beta[1:] * (weights * a.penalty_lambda * 3.6e6 / E0)).sum()
    # loss_i >= w_i vs_i² as a rotated cone on a new variable.
    loss = p.var(n)
    weight = a.loss_weight * mesh.segment_m / E0
    _square_le(p, vs * np.sqrt(weight), loss)
    return handles, loss, penalty


def settings(time_limit_s: float) -> clarabel.DefaultSettings:
    """Clarabel settings: energies to 1e-6 relative, far below what the physics can claim."""
    s = clarabel.DefaultSettings()
    s.verbose = False
    s.time_limit = time_limit_s
    s.max_iter = 200
    s.tol_gap_abs = 1e-6
    s.tol_gap_rel = 1e-6
    s.tol_feas = 1e-7
    return s


def read_solution(problem: DirectProblem, result: ConicResult, status: str) -> Solution:
    """The variables of a solved program in SI units."""
    return solution_from_values(
        {k: h.value(result.x) for k, h in problem.handles.items()},
        status=status,
        objective=result.objective,
        iterations=result.iterations,
        solve_s=result.solve_s,
        compile_s=0.0,
    )
