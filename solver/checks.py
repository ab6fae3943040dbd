"""A-posteriori physics checks of a returned plan (docs/model.md §5), from the plan's own numbers.

Everything here is recomputed from node speeds (√b), times and forces in SI units; nothing reads
solver internals except the relaxation-tightness check, whose whole point is to compare them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from schemas.plan import Check
from solver.adhesion import adhesion_coefficient_max
from solver.mesh import Mesh
from solver.models import Boundary, Solution
from solver.train import G, TrainModel


@dataclass(frozen=True)
class PlanPhysics:
    """Derived per-node and per-segment quantities of a solved plan (SI)."""

    speed_mps: np.ndarray
    """Node speeds √b (N + 1)."""
    segment_time_s: np.ndarray
    """Exact time per segment for uniform acceleration, 2 D / (v_{i-1} + v_i) (N)."""
    rms_speed_mps: np.ndarray
    """√b̄: the speed at which the model's adhesion limit holds (N)."""
    accel_mps2: np.ndarray
    """(v_i² − v_{i-1}²) / 2 D (N)."""


def plan_physics(mesh: Mesh, sol: Solution) -> PlanPhysics:
    """Node speeds and segment kinematics from b alone."""
    v = np.sqrt(np.maximum(sol.b, 0.0))
    d = mesh.segment_m
    return PlanPhysics(
        speed_mps=v,
        segment_time_s=2 * d / np.maximum(v[:-1] + v[1:], 1e-9),
        rms_speed_mps=sol.rms_speed_mps,
        accel_mps2=np.diff(sol.b) / (2 * d),
    )


def _check(name: str, value: float, limit: float, detail: str, enforced: bool = True) -> Check:
    return Check(
        name=name,
        value=float(value),
        limit=float(limit),
        passed=bool(value <= limit),
        enforced=enforced,
        detail=detail,
    )


def segment_energy_j(
    train: TrainModel, mesh: Mesh, sol: Solution, loss_j: np.ndarray
) -> np.ndarray:
    """Net electric energy per segment recomputed from the motor force and creep loss (J)."""
    s = train.spec
    work = sol.motor_force_n * mesh.segment_m
    return np.where(
        work >= 0, (work + loss_j) / s.traction_efficiency, s.regen_efficiency * (work + loss_j)
    )


def run_checks(
    mesh: Mesh,
    train: TrainModel,
    boundary: Boundary,
    sol: Solution,
    *,
    adhesion_model: bool,
    safety_factor: float,
    loss_j: np.ndarray,
) -> list[Check]:
    """All checks of docs/model.md §5; `enforced=False` marks figures the model does not bind."""
    ph = plan_physics(mesh, sol)
    v = ph.speed_mps
    lim = mesh.node_limit_mps
    d = mesh.segment_m
    checks: list[Check] = []

    checks.append(
        _check(
            "speed_limit",
            np.max((v - lim) / lim),
            1e-6,
            "max relative excess of node speed over the node's limit",
        )
    )
    end_err = max(abs(v[0] - boundary.start_speed_mps), abs(v[-1] - boundary.end_speed_mps))
    checks.append(_check("end_speeds", end_err, 1e-2, "max |v − requested| at both ends (m/s)"))

    if boundary.running_time_s is not None:
        arrival = ph.segment_time_s.sum()
        tol = max(1e-3 * boundary.running_time_s, 1.0)
        checks.append(
            _check(
                "arrival_time",
                abs(arrival - boundary.running_time_s),
                tol,
                f"|Σ 2D/(v_i-1 + v_i) − T| (s); arrival {arrival:.2f} s",
            )
        )

    mass = train.mass_kg if adhesion_model else train.effective_mass_kg
    vbar = (v[:-1] + v[1:]) / 2
    bbar = (sol.b[:-1] + sol.b[1:]) / 2
    net = (
        sol.adhesion_force_n
        + sol.mechanical_brake_force_n
        - train.davis_n(vbar, bbar)
        - train.gravity_n(mesh.gradient_permille)
    )
    b_re = sol.b[0] + np.concatenate([[0.0], np.cumsum(2 * d * net / mass)])
    # In v² (kinetic energy): near a standstill √ turns a joule into a large speed error.
    residual = np.max(np.abs(b_re - sol.b)) / max(float(sol.b.max()), 1e-9)
    checks.append(_check("dynamics", residual, 5e-3, "re-integrated v² vs returned, max / max v²"))

    wg = train.powered_mass_kg * G
    mu_max = adhesion_coefficient_max(ph.rms_speed_mps, mesh.conditions)
    limit_n = safety_factor * mu_max * wg
    over = np.abs(sol.adhesion_force_n) / np.maximum(limit_n, 1e-9) - 1
    checks.append(
        _check(
            "adhesion_limit",
            over.max(),
            1e-3,
            "max |f_ele| / (k μ_max(v) W g) − 1, true law, v = √b̄",
            enforced=adhesion_model,
        )
    )
    total = sol.adhesion_force_n + sol.mechanical_brake_force_n
    over_all = -total / np.maximum(safety_factor * mu_max * train.mass_kg * G, 1e-9) - 1
    checks.append(
        _check(
            "braking_adhesion_all_axles",
            over_all.max(),
            1e-3,
            "max −(f_ele + f_mec) / (k μ_max M g) − 1",
            enforced=adhesion_model,
        )
    )
    if adhesion_model:
        inertia = train.wheel_mass_equivalent_kg * np.maximum(0.0, -ph.accel_mps2)
        excess = sol.adhesion_force_n - sol.motor_force_n - inertia
        checks.append(
            _check(
                "wheelset",
                excess.max() / train.spec.max_traction_force_n,
                1e-3,
                "max (f_ele − F_m − J_w/R_w² max(0, −a)) / F_tr_max",
            )
        )

    tight = np.max(np.abs(sol.u**2 - sol.b)) / max(sol.b.max(), 1e-9)
    checks.append(_check("relaxation_u2_b", tight, 1e-3, "max |u² − b| / max b"))
    if "beta_omega" in sol.extras:
        om, beta = sol.extras["omega"], sol.extras["beta_omega"]
        checks.append(
            _check(
                "relaxation_omega2_beta",
                np.max(np.abs(om**2 - beta)) / max(beta.max(), 1e-9),
                1e-3,
                "max |ω² − βω| / max βω (rim-speed units)",
            )
        )

    seg_e = segment_energy_j(train, mesh, sol, loss_j)
    aux = train.spec.auxiliary_power_w * sol.tau.sum()
    recomputed = seg_e.sum()
    scale = max(float(np.abs(seg_e).sum()), 1.0)
    checks.append(
        _check(
            "energy_split",
            abs(sol.energy_j.sum() - recomputed) / scale,
            1e-3,
            f"|Σ e − Σ split from forces| / Σ|e|; auxiliaries {aux / 3.6e6:.2f} kWh on top",
        )
    )

    v_time = d / ph.segment_time_s
    tr_over = sol.motor_force_n / np.maximum(train.traction.limit(v_time), 1.0) - 1
    rb_over = -sol.motor_force_n / np.maximum(train.regen.limit(v_time), 1.0) - 1
    envelope_excess = max(tr_over.max(), rb_over.max(), -1.0)
    checks.append(
        _check(
            "motor_envelope",
            envelope_excess,
            2e-3,
            "max F_m / envelope(D/t) − 1 over traction and regen (t from the node speeds)",
        )
    )
    vmax_seg = np.maximum(v[:-1], v[1:])
    node_excess = max(
        (sol.motor_force_n / np.maximum(train.traction.limit(vmax_seg), 1.0) - 1).max(),
        (-sol.motor_force_n / np.maximum(train.regen.limit(vmax_seg), 1.0) - 1).max(),
        -1.0,
    )
    checks.append(
        _check(
            "motor_envelope_at_nodes",
            node_excess,
            0.05,
            "max F_m / envelope(faster node speed) − 1: discretisation, shrinks with D",
            enforced=False,
        )
    )
    return checks
