"""The two EETC second-order cone programs (docs/model.md §2–3), vectorised over segments.

Variables are non-dimensional (km, 100 m/s, 100 kN, 10 s): in raw SI units Clarabel needs about
three times the iterations. Node variables: b ≈ v², u ≈ v. Segment variables: time τ, motor force
F_m at the rail, mechanical brake force, net electric energy e; the adhesion model adds the rail
(creep) force f_ele, creep speed vs and the bilinear μ = ψ·γ.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import cvxpy as cp
import numpy as np

from solver.mesh import Mesh
from solver.train import G, TrainModel

L0 = 1_000.0
"""Length scale (m)."""
V0 = 100.0
"""Speed scale (m/s)."""
F0 = 1e5
"""Force scale (N)."""
T0 = L0 / V0
"""Time scale (s)."""
E0 = F0 * L0
"""Energy scale (J)."""
MIN_TIME_ENERGY_WEIGHT = 1e-3
"""Weight of the energy in the minimum-time objective (scaled units)."""


@dataclass(frozen=True)
class Boundary:
    """Speeds at both ends (m/s) and the running time (s); no time means minimum time."""

    start_speed_mps: float
    end_speed_mps: float
    running_time_s: float | None
    start_time_s: float = 0.0
    soft_speed_limits: bool = False
    """Allow speeds above the limits at a dominant cost (a train too fast to brake in time)."""


@dataclass(frozen=True)
class AdhesionSetup:
    """Per-segment data of the adhesion model: McCormick box, ψ tangent, creep slope, loss."""

    psi_lower: np.ndarray
    psi_upper: np.ndarray
    gamma_lower: np.ndarray
    gamma_upper: np.ndarray
    psi_q0: np.ndarray
    psi_q1: np.ndarray
    """ψ ≈ q0 + q1·b̄ (b in (m/s)²), a tangent, i.e. a lower bound."""
    creep_slope: np.ndarray
    """p0: γ ≈ p0·vs (s/m)."""
    loss_weight: np.ndarray
    """Creep-loss weight k W g ψ̂ p0 / ū (N·s²/m³): loss_i ≈ weight_i · D_i · vs_i² (J)."""
    gamma_peak: np.ndarray
    """Peak of the creep curve per segment (its mode's)."""
    safety_factor: float
    wheelset: str = "linearised"
    penalty_lambda: float = 0.0


@dataclass
class Built:
    """A compiled-once cvxpy problem and the handles needed to read its solution."""

    problem: cp.Problem
    vars: dict[str, cp.Expression]
    mesh: Mesh
    build_s: float = 0.0
    extras: dict[str, np.ndarray] = field(default_factory=dict)


def _soc_square(x: cp.Expression, y: cp.Expression) -> cp.Constraint:
    """x² ≤ y elementwise, as ||(2x, y − 1)|| ≤ y + 1."""
    return cp.SOC(y + 1, cp.vstack([2 * x, y - 1]), axis=0)


def build_problem(
    mesh: Mesh,
    train: TrainModel,
    boundary: Boundary,
    adhesion: AdhesionSetup | None = None,
) -> Built:
    """Build the conventional SOCP (adhesion None) or the adhesion-aware one.

    The objective is the net electric energy, or the running time when `boundary.running_time_s`
    is None (the minimum-time problem).
    """
    n = mesh.n
    d = mesh.segment_m / L0
    spec = train.spec

    # The end speeds are data: fixing them outside the cones keeps the interior-point method off
    # the cone boundary at a standstill (27 instead of 43 Clarabel iterations at N = 1 000).
    v_start, v_end = boundary.start_speed_mps / V0, boundary.end_speed_mps / V0
    b_in = cp.Variable(n - 1, name="b")
    u_in = cp.Variable(n - 1, name="u", nonneg=True)
    b = cp.hstack([v_start**2, b_in, v_end**2])
    u = cp.hstack([v_start, u_in, v_end])
    tau = cp.Variable(n, name="tau", nonneg=True)
    fm = cp.Variable(n, name="motor_force")
    fmec = cp.Variable(n, name="mech_brake", nonpos=True)
    e = cp.Variable(n, name="energy")
    ubar = (u[:-1] + u[1:]) / 2
    bbar = (b[:-1] + b[1:]) / 2
    db = b[1:] - b[:-1]

    lim = mesh.node_limit_mps[1:-1] / V0
    cons: list[cp.Constraint] = [
        b_in <= lim**2,
        _soc_square(u_in, b_in),
        # τ (u_{i-1} + u_i) >= 2 D_i: rotated cone, exact for uniform acceleration.
        cp.SOC(tau + 2 * ubar, cp.vstack([2 * np.sqrt(2 * d), tau - 2 * ubar]), axis=0),
        fmec >= -spec.max_mechanical_brake_force_n / F0,
    ]
    if boundary.running_time_s is not None:
        cons.append(cp.sum(tau) <= boundary.running_time_s / T0)

    for env, sign in ((train.traction, 1.0), (train.regen, -1.0)):
        line_on, hyp_on = env.binding(mesh.speed_limit_mps)
        for k0, c0, on in zip(env.slopes, env.intercepts, line_on, strict=True):
            if on.any():
                idx = np.flatnonzero(on)
                cons.append(sign * fm[idx] <= (k0 * V0 / F0) * ubar[idx] + c0 / F0)
        for a0, c0, on in zip(env.hyperbola_a, env.hyperbola_c, hyp_on, strict=True):
            if on.any():
                # F <= a / v̄ + c with 1 / v̄ = τ / D.
                idx = np.flatnonzero(on)
                coef = a0 / (F0 * V0) / d[idx]
                cons.append(sign * fm[idx] <= cp.multiply(coef, tau[idx]) + c0 / F0)
    if spec.max_acceleration_mps2 is not None:
        cons.append(db <= 2 * spec.max_acceleration_mps2 * L0 / V0**2 * d)
    if spec.max_deceleration_mps2 is not None:
        cons.append(db >= -2 * spec.max_deceleration_mps2 * L0 / V0**2 * d)

    resistance = (
        spec.davis_a_n / F0
        + (spec.davis_b_n_per_mps * V0 / F0) * ubar
        + (spec.davis_c_n_per_mps2 * V0**2 / F0) * bbar
        + train.gravity_n(mesh.gradient_permille) / F0
    )
    resistance_work = cp.multiply(resistance, d)

    variables = {"b": b, "u": u, "tau": tau, "fm": fm, "fmec": fmec, "e": e}
    loss: cp.Expression | float = 0.0
    penalty: cp.Expression | float = 0.0
    if adhesion is None:
        kappa = train.effective_mass_kg * V0**2 / (2 * F0 * L0)
        cons.append(cp.multiply(fm + fmec, d) == kappa * db + resistance_work)
    else:
        extra, loss, penalty = _adhesion_part(
            cons, mesh, train, adhesion, b, u, bbar, ubar, fm, fmec
        )
        variables.update(extra)
        kappa = train.mass_kg * V0**2 / (2 * F0 * L0)
        cons.append(cp.multiply(extra["fel"] + fmec, d) == kappa * db + resistance_work)

    motor_work = cp.multiply(fm, d)
    cons += [
        e >= (motor_work + loss) / spec.traction_efficiency,
        e >= spec.regen_efficiency * (motor_work + loss),
    ]
    if boundary.running_time_s is None:
        # Among the fastest runs, the cheapest: keeps e tight at a cost of < 0.01 s per 28 kWh.
        objective = cp.Minimize(cp.sum(tau) + MIN_TIME_ENERGY_WEIGHT * cp.sum(e))
    else:
        aux = spec.auxiliary_power_w * T0 / E0
        objective = cp.Minimize(cp.sum(e) + aux * cp.sum(tau) + penalty)
    return Built(cp.Problem(objective, cons), variables, mesh)


def _adhesion_part(
    cons: list[cp.Constraint],
    mesh: Mesh,
    train: TrainModel,
    a: AdhesionSetup,
    b: cp.Expression,
    u: cp.Expression,
    bbar: cp.Expression,
    ubar: cp.Expression,
    fm: cp.Variable,
    fmec: cp.Variable,
) -> tuple[dict[str, cp.Expression], cp.Expression, cp.Expression | float]:
    """Wheelset, creep and the McCormick envelope of μ = ψ·γ (docs/model.md §3).

    Returns the new variables, the creep loss (scaled energy per segment) and the objective penalty.
    """
    n = mesh.n
    d = mesh.segment_m / L0
    wg = train.powered_mass_kg * G
    fel = cp.Variable(n, name="fel")
    vs = cp.Variable(n, name="vs")
    mu = cp.Variable(n, name="mu")
    gam = cp.multiply(a.creep_slope, vs)
    psi_ = a.psi_q0 + cp.multiply(a.psi_q1 * V0**2, bbar)
    inertia = train.wheel_mass_equivalent_kg * V0**2 / (2 * F0 * L0)
    peaks = a.gamma_peak
    cons += [
        fel == (a.safety_factor * wg / F0) * mu,
        gam >= a.gamma_lower,
        gam <= a.gamma_upper,
        psi_ >= a.psi_lower,
        psi_ <= a.psi_upper,
        # McCormick envelope of the bilinear μ = ψ γ on [Ψ_L, Ψ_U] × [Γ_L, Γ_U].
        mu
        >= cp.multiply(a.psi_lower, gam)
        + cp.multiply(a.gamma_lower, psi_)
        - a.psi_lower * a.gamma_lower,
        mu
        >= cp.multiply(a.psi_upper, gam)
        + cp.multiply(a.gamma_upper, psi_)
        - a.psi_upper * a.gamma_upper,
        mu
        <= cp.multiply(a.psi_upper, gam)
        + cp.multiply(a.gamma_lower, psi_)
        - a.psi_upper * a.gamma_lower,
        mu
        <= cp.multiply(a.psi_lower, gam)
        + cp.multiply(a.gamma_upper, psi_)
        - a.psi_lower * a.gamma_upper,
        # Braking through all axles stays within their adhesion (the paper bounds f_ele only).
        fel + fmec >= -(a.safety_factor * train.mass_kg * G / F0) * cp.multiply(peaks, psi_),
    ]
    extra: dict[str, cp.Expression] = {"fel": fel, "vs": vs, "mu": mu}
    penalty: cp.Expression | float = 0.0
    if a.wheelset == "paper":
        # ω̃ = ω R_w / V0: rim speed on the speed scale; βω̃ >= ω̃² relaxes βω = ω².
        omega = cp.Variable(n + 1, name="omega")
        beta = cp.Variable(n + 1, name="beta_omega")
        cons += [
            _soc_square(omega, beta),
            omega[0] == u[0],
            omega[n] == u[n],
            beta[0] == b[0],
            beta[n] == b[n],
            vs == V0 * ((omega[:-1] + omega[1:]) / 2 - ubar),
            cp.multiply(fm - fel, d) == inertia * (beta[1:] - beta[:-1]),
        ]
        extra.update(omega=omega, beta_omega=beta)
        weights = mesh.segment_m / mesh.segment_m.sum()
        penalty = (a.penalty_lambda * 3.6e6 / E0) * cp.sum(cp.multiply(weights, beta[1:]))
    else:
        cons.append(cp.multiply(fm - fel, d) == inertia * (b[1:] - b[:-1]))
    loss = cp.multiply(a.loss_weight * mesh.segment_m / E0, cp.square(vs))
    return extra, loss, penalty


@dataclass(frozen=True)
class Solution:
    """A solved plan in SI units, straight from the solver's variables."""

    b: np.ndarray
    u: np.ndarray
    tau: np.ndarray
    motor_force_n: np.ndarray
    adhesion_force_n: np.ndarray
    mechanical_brake_force_n: np.ndarray
    energy_j: np.ndarray
    creep_model_mps: np.ndarray
    status: str
    objective: float
    iterations: int
    solve_s: float
    compile_s: float
    extras: dict[str, np.ndarray] = field(default_factory=dict)

    @property
    def rms_speed_mps(self) -> np.ndarray:
        """√b̄ per segment: the speed at which the adhesion limit holds (m/s)."""
        return np.sqrt(np.maximum((self.b[:-1] + self.b[1:]) / 2, 0.0))


def solution_from_values(
    values: dict[str, np.ndarray],
    *,
    status: str,
    objective: float,
    iterations: int,
    solve_s: float,
    compile_s: float,
) -> Solution:
    """A `Solution` in SI units from the scaled variable values of either formulation."""
    fm = values["fm"] * F0
    return Solution(
        b=values["b"] * V0**2,
        u=values["u"] * V0,
        tau=values["tau"] * T0,
        motor_force_n=fm,
        adhesion_force_n=values["fel"] * F0 if "fel" in values else fm,
        mechanical_brake_force_n=values["fmec"] * F0,
        energy_j=values["e"] * E0,
        creep_model_mps=values["vs"] if "vs" in values else np.zeros_like(fm),
        status=status,
        objective=objective,
        iterations=iterations,
        solve_s=solve_s,
        compile_s=compile_s,
        extras={k: values[k] for k in ("omega", "beta_omega") if k in values},
    )


def extract(built: Built, status: str) -> Solution:
    """Read the variables of a solved cvxpy problem back into SI units."""
    stats = built.problem.solver_stats
    return solution_from_values(
        {k: np.asarray(x.value, float) for k, x in built.vars.items()},
        status=status,
        objective=float(built.problem.value),
        iterations=int(stats.num_iters or 0),
        solve_s=float(stats.solve_time or 0.0),
        compile_s=float(built.problem.compilation_time or 0.0),
    )
