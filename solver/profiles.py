"""Profiles from a solved plan (node and segment arrays, SI units); advice: solver.advice."""

from __future__ import annotations

import numpy as np

from schemas.plan import NodeProfile, Profile, Regime, SegmentProfile
from solver.adhesion import adhesion_coefficient_max, creep_for_force
from solver.mesh import Mesh
from solver.solution import Solution
from solver.train import G, TrainModel

FORCE_EPS_SHARE = 0.005
"""A force below 0.5 % of the maximum traction force counts as none (coasting)."""
CRUISE_ACCEL_MPS2 = 0.003
"""|acceleration| below which a powered or braked segment counts as cruising (holding speed)."""


def regimes(train: TrainModel, sol: Solution, accel_mps2: np.ndarray) -> list[Regime]:
    """Traction, cruise (holding speed with force), coast or brake per segment."""
    eps = FORCE_EPS_SHARE * train.spec.max_traction_force_n
    total = sol.motor_force_n + sol.mechanical_brake_force_n
    out = []
    for f, a in zip(total, accel_mps2, strict=True):
        if abs(f) <= eps:
            out.append(Regime.coast)
        elif abs(a) < CRUISE_ACCEL_MPS2:
            out.append(Regime.cruise)
        else:
            out.append(Regime.traction if f > 0 else Regime.brake)
    return out


def build_profile(
    mesh: Mesh,
    train: TrainModel,
    sol: Solution,
    segment_energy_j: np.ndarray,
    safety_factor: float,
    start_time_s: float,
    *,
    adhesion_model: bool,
    node_limit_mps: np.ndarray,
    halts: tuple[int, ...] = (),
) -> Profile:
    """Node and segment profiles; for the conventional model the creep fields are 0.
    `node_limit_mps`: the limits the plan is held to (a hardest braking's program runs under
    limits raised to its speeds, which no driver is to read as the line's)."""
    v = sol.speed_mps
    v_seg = (v[:-1] + v[1:]) / 2
    wg = train.powered_mass_kg * G
    if adhesion_model:
        creep = creep_for_force(sol.adhesion_force_n, sol.rms_speed_mps, mesh.conditions, wg)
        creep_model = sol.creep_model_mps
    else:
        creep = np.zeros(mesh.n)
        creep_model = np.zeros(mesh.n)
    limit = safety_factor * adhesion_coefficient_max(sol.rms_speed_mps, mesh.conditions) * wg
    nodes = NodeProfile(
        position_m=mesh.nodes_m.tolist(),
        time_s=(start_time_s + sol.node_time_s(mesh.segment_m, halts)).tolist(),
        speed_mps=v.tolist(),
        speed_limit_mps=node_limit_mps.tolist(),
    )
    segments = SegmentProfile(
        start_m=mesh.nodes_m[:-1].tolist(),
        end_m=mesh.nodes_m[1:].tolist(),
        rail_condition=list(mesh.conditions),
        speed_mps=v_seg.tolist(),
        # nan (the true law cannot carry the force: slip) travels as null in JSON.
        wheel_speed_mps=_nullable(v_seg + creep),
        creep_speed_mps=_nullable(creep),
        creep_speed_model_mps=creep_model.tolist(),
        motor_torque_nm=(sol.motor_force_n * train.wheel_radius_m / train.gear_ratio).tolist(),
        motor_force_n=sol.motor_force_n.tolist(),
        adhesion_force_n=sol.adhesion_force_n.tolist(),
        mechanical_brake_force_n=sol.mechanical_brake_force_n.tolist(),
        adhesion_limit_n=limit.tolist(),
        adhesion_coefficient=(sol.adhesion_force_n / wg).tolist(),
        energy_kwh=(segment_energy_j / 3.6e6).tolist(),
        regime=regimes(train, sol, sol.accel_mps2(mesh.segment_m)),
    )
    return Profile(nodes=nodes, segments=segments)


def _nullable(x: np.ndarray) -> list[float | None]:
    values: list[float | None] = x.tolist()
    for k in np.flatnonzero(np.isnan(x)):
        values[k] = None
    return values
