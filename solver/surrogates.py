"""The adhesion model's per-segment data: McCormick windows, ψ tangents, creep secants and the
creep-loss weight (docs/model.md §3.2–3.5), placed from a guide plan and refined from the plan's
own speeds and forces."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, replace

import numpy as np

from solver.adhesion import (
    adhesion_coefficient,
    creep_curve,
    mode_masks,
    psi,
    psi_tangent_in_b,
)
from solver.bounds import ModeBox
from solver.mesh import Mesh
from solver.problem import AdhesionSetup
from solver.solution import Solution
from solver.solve import Infeasible
from solver.train import G, TrainModel

MIN_LOSS_SPEED_MPS = 2.0
"""Speed floor in the creep-loss weight f·vs/v, for robustness near standstill."""
REFINE_TARGET_ERR = 0.01
REFINE_MAX_SOLVES = 12
WINDOW_SHRINK = 0.5

Boxes = dict[str, tuple[ModeBox, bool]]
"""Per rail mode: its McCormick box and whether it came from the cache."""


def adhesion_setup(
    mesh: Mesh,
    train: TrainModel,
    boxes: Boxes,
    *,
    safety_factor: float,
    wheelset: str,
    penalty_lambda: float,
    guide_speed_mps: np.ndarray,
    guide_force_n: np.ndarray,
    share: np.ndarray | float = 1.0,
    speed_cap_mps: np.ndarray | None = None,
) -> AdhesionSetup:
    """Per-segment McCormick data: mode boxes, ψ tangents at the guide speed, creep secants.

    The ψ box of a segment is the tangent's own range over [0, limit²], so it never cuts off a
    feasible speed (`speed_cap_mps` widens it where limits are soft); the creep slope is the true
    curve's secant at the creep the guide force needs.
    """
    k = safety_factor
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
        loss_weight=loss_weight(train, k, psi_hat, slope, guide_speed_mps, share),
        gamma_peak=peak,
        safety_factor=k,
        wheelset=wheelset,
        penalty_lambda=penalty_lambda,
        tangent_speed_mps=guide_speed_mps,
        tangent_force_n=guide_force_n,
    )


def loss_weight(
    train: TrainModel,
    k: float,
    psi_hat: np.ndarray,
    slope: np.ndarray,
    speed_mps: np.ndarray,
    share: np.ndarray | float = 1.0,
) -> np.ndarray:
    """Creep-loss weight: loss ≈ weight · D · vs² (J), docs/model.md §3.4.

    The motor turns the wheel at v + vs, so its work exceeds F_m·D by F_m·vs·D/v; with
    f_ele = k W g ψ̂ p0 vs and F_m = share · f_ele that is (share k W g ψ̂ p0 / v) · D · vs².
    """
    wg = train.powered_mass_kg * G
    return share * k * wg * psi_hat * slope / np.maximum(speed_mps, MIN_LOSS_SPEED_MPS)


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


def mccormick_error(
    mesh: Mesh, train: TrainModel, setup: AdhesionSetup, sol: Solution
) -> tuple[float, float]:
    """err_ave and err_max of paper eq. 41–42: μ_model vs ψ(v)·γ(vs_model)."""
    mu = sol.adhesion_force_n / (setup.safety_factor * train.powered_mass_kg * G)
    real = adhesion_coefficient(sol.rms_speed_mps, sol.creep_model_mps, mesh.conditions)
    scale = max(float(np.abs(mu).max()), 1e-12)
    err = np.abs(mu - real) / scale
    return float(err.mean()), float(err.max())


def touched(outer: AdhesionSetup, inner: AdhesionSetup, sol: Solution) -> np.ndarray:
    """Segments whose plan sits on an edge of the `inner` windows that lies inside `outer`: a
    window there may cut off the optimum."""
    eps = 1e-6
    psi_sol = inner.psi_q0 + inner.psi_q1 * (sol.b[:-1] + sol.b[1:]) / 2
    gam_sol = inner.creep_slope * sol.creep_model_mps
    return (
        ((psi_sol <= inner.psi_lower + eps) & (inner.psi_lower > outer.psi_lower + eps))
        | ((psi_sol >= inner.psi_upper - eps) & (inner.psi_upper < outer.psi_upper - eps))
        | ((gam_sol <= inner.gamma_lower + eps) & (inner.gamma_lower > outer.gamma_lower + eps))
        | ((gam_sol >= inner.gamma_upper - eps) & (inner.gamma_upper < outer.gamma_upper - eps))
    )


@dataclass(frozen=True)
class Refined:
    """A refinement's last setup and plan, the window half-widths it used (per segment) and
    whether it reached `REFINE_TARGET_ERR`."""

    setup: AdhesionSetup
    sol: Solution
    half_psi: np.ndarray
    half_gamma: np.ndarray
    converged: bool


def refine(
    mesh: Mesh,
    train: TrainModel,
    setup: AdhesionSetup,
    sol: Solution,
    solve: Callable[[AdhesionSetup], Solution],
    solves_left: Callable[[], bool],
    half_widths: tuple[np.ndarray, np.ndarray] | None = None,
) -> Refined:
    """Per-segment creep secants and shrinking ψ/γ windows until err_max < 1 % (§3.5).

    `solve` solves the program with a trial setup; a window edge that binds inside the valid box
    may cut off the optimum, so a touched window widens, the others shrink ×0.5. The windows
    start at `half_widths` (learned ones), else at ±0.05 in ψ and an eighth of the γ box.
    """
    k = setup.safety_factor
    if half_widths is None:
        half_psi = np.full(mesh.n, 0.05)
        half_gamma = 0.125 * (setup.gamma_upper - setup.gamma_lower)
    else:
        half_psi, half_gamma = (np.array(h, float) for h in half_widths)
    used_psi, used_gamma = half_psi.copy(), half_gamma.copy()
    converged = False
    while True:
        _, err_max = mccormick_error(mesh, train, setup, sol)
        if err_max < REFINE_TARGET_ERR:
            converged = True
            break
        if not solves_left():
            break
        v = sol.rms_speed_mps
        q0, q1 = psi_tangent_in_b(v)
        psi_now, gamma_now = q0 + q1 * v**2, sol.adhesion_force_n / (k * train.powered_mass_kg * G)
        gamma_now = gamma_now / np.maximum(psi_now, 1e-9)
        slope = setup.creep_slope.copy()
        for cond, m in mode_masks(mesh.conditions).items():
            curve = creep_curve(cond)
            vs = curve.inverse(gamma_now[m])
            slope[m] = np.where(np.isnan(vs), slope[m], curve.secant_slope(vs))
        psi_floor = np.minimum(q0 + q1 * mesh.speed_limit_mps**2, q0)
        psi_ceil = np.minimum(q0, 1.0)
        # γ windows nest inside the previous ones (the lower edge never above zero creep).
        outer = replace(
            setup,
            psi_lower=psi_floor,
            psi_upper=psi_ceil,
            gamma_lower=np.minimum(setup.gamma_lower, 0.0),
        )
        trial = AdhesionSetup(
            psi_lower=np.maximum(psi_now - half_psi, psi_floor),
            psi_upper=np.minimum(psi_now + half_psi, psi_ceil),
            gamma_lower=np.maximum(gamma_now - half_gamma, outer.gamma_lower),
            gamma_upper=np.minimum(gamma_now + half_gamma, outer.gamma_upper),
            psi_q0=q0,
            psi_q1=q1,
            creep_slope=slope,
            loss_weight=loss_weight(train, k, psi(v), slope, v, motor_share(sol)),
            gamma_peak=setup.gamma_peak,
            safety_factor=k,
            wheelset=setup.wheelset,
            penalty_lambda=setup.penalty_lambda,
            tangent_speed_mps=v,
            tangent_force_n=sol.adhesion_force_n,
            windowed=True,
        )
        try:
            new = solve(trial)
        except Infeasible:
            half_psi *= 2
            half_gamma *= 2
            continue
        hit = touched(outer, trial, new)
        setup, sol = trial, new
        used_psi, used_gamma = half_psi.copy(), half_gamma.copy()
        half_psi = np.where(hit, half_psi * 2, half_psi * WINDOW_SHRINK)
        half_gamma = np.where(hit, half_gamma * 2, half_gamma * WINDOW_SHRINK)
    return Refined(setup, sol, used_psi, used_gamma, converged)
