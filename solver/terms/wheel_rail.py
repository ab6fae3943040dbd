"""Wheelset, adhesion, all-axle braking and creep loss: the adhesion model (docs/model.md §3)."""

from __future__ import annotations

import numpy as np

from schemas.plan import Check
from solver.adhesion import adhesion_coefficient_max
from solver.problem import AdhesionSetup, ProgramData
from solver.scales import E0, F0, L0, V0
from solver.terms.base import Backend, CheckContext, Handles, Term, check, force_limit, square_le
from solver.train import G


def _setup(data: ProgramData) -> AdhesionSetup:
    assert data.adhesion is not None
    return data.adhesion


class AdhesionLaw(Term):
    """f_ele = k W g μ with the McCormick envelope of μ = ψ·γ on [Ψ_L, Ψ_U] × [Γ_L, Γ_U].

    Surrogates γ = p0 vs (the true curve's secant) and ψ = q0 + q1 b̄ (a tangent of the convex
    ψ(√b): a lower bound, so the relaxation cannot loosen the limit). The four planes imply
    Γ_L ≤ γ ≤ Γ_U wherever Ψ_U > Ψ_L; ψ's own box adds rows only where it is tighter than
    0 ≤ b̄ ≤ limit² already makes it — but on every segment for a refinement's windows, whose
    programs then share one structure. With Ψ_L ≥ 0 the planes also imply |μ| ≤ ψ Γ; a tangent
    placed at a low speed, steep and running below zero before the segment's limit, gives
    Ψ_L < 0, and there the planes reach above ψ γ_peak (2.2 % at 4.6 m/s leaving a stop on very
    low adhesion): such segments get the limit itself, |μ| ≤ γ_peak ψ.
    """

    name = "adhesion_law"
    section = "§3.2"

    def applies(self, data: ProgramData) -> bool:
        return data.adhesion is not None

    def rows(self, data: ProgramData, x: Handles, bk: Backend) -> None:
        a, mesh = _setup(data), data.mesh
        vs = bk.var(mesh.n, "vs")
        mu = x.rail * (F0 / (a.safety_factor * data.train.powered_mass_kg * G))
        gam = bk.mul(a.creep_slope, vs)
        psi_ = bk.mul(a.psi_q1 * V0**2, x.bbar) + a.psi_q0
        every = np.ones(mesh.n, bool) if a.windowed else np.zeros(mesh.n, bool)
        flat = np.flatnonzero(every | (a.psi_upper - a.psi_lower < 1e-9))
        if len(flat):
            bk.le(a.gamma_lower[flat] - gam[flat])
            bk.le(gam[flat] - a.gamma_upper[flat])
        floor = np.minimum(a.psi_q0 + a.psi_q1 * data.speed_cap_mps**2, a.psi_q0)
        low = np.flatnonzero(every | (a.psi_lower > floor + 1e-12))
        high = np.flatnonzero(every | (a.psi_upper < a.psi_q0 - 1e-12))
        if len(low):
            bk.le(a.psi_lower[low] - psi_[low])
        if len(high):
            bk.le(psi_[high] - a.psi_upper[high])
        pl, pu, gl, gu = a.psi_lower, a.psi_upper, a.gamma_lower, a.gamma_upper
        bk.le(bk.mul(pl, gam) + bk.mul(gl, psi_) - pl * gl - mu)
        bk.le(bk.mul(pu, gam) + bk.mul(gu, psi_) - pu * gu - mu)
        bk.le(mu - bk.mul(pu, gam) - bk.mul(gl, psi_) + pu * gl)
        bk.le(mu - bk.mul(pl, gam) - bk.mul(gu, psi_) + pl * gu)
        below = np.flatnonzero(pl < 0)
        if len(below):
            peak_psi = bk.mul(a.gamma_peak[below], psi_[below])
            bk.le(mu[below] - peak_psi)
            bk.le(-mu[below] - peak_psi)
        x.update(vs=vs, mu=mu, psi=psi_)

    def checks(self, ctx: CheckContext) -> list[Check]:
        train, sol = ctx.data.train, ctx.sol
        mu_max = adhesion_coefficient_max(sol.rms_speed_mps, ctx.mesh.conditions)
        limit_n = ctx.safety_factor * mu_max * train.powered_mass_kg * G
        over = np.abs(sol.adhesion_force_n) / np.maximum(limit_n, 1e-9) - 1
        return [
            check(
                "adhesion_limit",
                over.max(),
                1e-3,
                "max |f_ele| / (k μ_max(v) W g) − 1, true law, v = √b̄",
                enforced=self.applies(ctx.data),
            )
        ]


class Wheelset(Term):
    """The motor force from the wheelset balance.

    Linearised around the train (default): (F_m − f_ele) D = (J_w/2R_w²) Δb, no rows. The
    paper's form keeps the rim speed ω with βω ≥ ω², pinned to the train's speed at both ends,
    vs = ω̄ − ū, (F_m − f_ele) D = (J_w/2R_w²) Δβω, and the penalty λ Σ (D_i/D) βω_i.
    """

    name = "wheelset"
    section = "§3.1"

    def applies(self, data: ProgramData) -> bool:
        return data.adhesion is not None

    def rows(self, data: ProgramData, x: Handles, bk: Backend) -> None:
        a, mesh = _setup(data), data.mesh
        n, d = mesh.n, mesh.segment_m / L0
        inertia = data.train.wheel_mass_equivalent_kg * V0**2 / (2 * F0 * L0)
        if a.wheelset != "paper":
            x["fm"] = x.rail + bk.mul(inertia / d, x.db)
            return
        # ω̃ = ω R_w / V0: rim speed on the speed scale; βω̃ ≥ ω̃² relaxes βω = ω².
        fm, omega, beta = bk.var(n, "fm"), bk.var(n + 1, "omega"), bk.var(n + 1, "beta_omega")
        square_le(bk, omega, beta)
        ends = np.array([0, n])
        bk.eq(omega[ends] - x.u[ends])
        bk.eq(beta[ends] - x.b[ends])
        bk.eq(x.vs - ((omega[:-1] + omega[1:]) * 0.5 - x.ubar) * V0)
        bk.eq(bk.mul(d, fm - x.rail) - (beta[1:] - beta[:-1]) * inertia)
        weights = mesh.segment_m / mesh.segment_m.sum()
        bk.add_objective(bk.sum(bk.mul(weights * a.penalty_lambda * 3.6e6 / E0, beta[1:])))
        x.update(fm=fm, omega=omega, beta_omega=beta)

    def checks(self, ctx: CheckContext) -> list[Check]:
        if not self.applies(ctx.data):
            return []
        train, sol = ctx.data.train, ctx.sol
        inertia = train.wheel_mass_equivalent_kg * np.maximum(0.0, -ctx.accel_mps2)
        excess = sol.adhesion_force_n - sol.motor_force_n - inertia
        out = [
            check(
                "wheelset",
                excess.max() / train.spec.max_traction_force_n,
                1e-3,
                "max (f_ele − F_m − J_w/R_w² max(0, −a)) / F_tr_max",
            )
        ]
        if "beta_omega" in sol.extras:
            om, beta = sol.extras["omega"], sol.extras["beta_omega"]
            out.append(
                check(
                    "relaxation_omega2_beta",
                    np.max(np.abs(om**2 - beta)) / max(float(beta.max()), 1e-9),
                    1e-3,
                    "max |ω² − βω| / max βω (rim-speed units)",
                )
            )
        return out


class AllAxleBraking(Term):
    """−(f_ele + f_mec) ≤ k γ_peak ψ M g: braking through all axles stays within their adhesion
    (the paper bounds f_ele only)."""

    name = "all_axle_braking"
    section = "§3.3"

    def applies(self, data: ProgramData) -> bool:
        return data.adhesion is not None

    def rows(self, data: ProgramData, x: Handles, bk: Backend) -> None:
        a = _setup(data)
        all_axles = a.safety_factor * data.train.mass_kg * G / F0 * a.gamma_peak
        braking = -(x.rail + x.fmec) - bk.mul(all_axles, x.psi)
        force_limit(bk, data, braking, np.arange(data.mesh.n))

    def checks(self, ctx: CheckContext) -> list[Check]:
        train, sol = ctx.data.train, ctx.sol
        mu_max = adhesion_coefficient_max(sol.rms_speed_mps, ctx.mesh.conditions)
        total = sol.adhesion_force_n + sol.mechanical_brake_force_n
        grip = np.maximum(ctx.safety_factor * mu_max * train.mass_kg * G, 1e-9)
        return [
            check(
                "braking_adhesion_all_axles",
                (-total / grip - 1).max(),
                1e-3,
                "max −(f_ele + f_mec) / (k μ_max M g) − 1",
                enforced=self.applies(ctx.data),
            )
        ]


class CreepLoss(Term):
    """loss_i ≥ w_i D_i vs_i² (rotated cone): the motor turns the wheel at v + vs."""

    name = "creep_loss"
    section = "§3.4"

    def applies(self, data: ProgramData) -> bool:
        return data.adhesion is not None

    def rows(self, data: ProgramData, x: Handles, bk: Backend) -> None:
        weight = _setup(data).loss_weight * data.mesh.segment_m / E0
        loss = bk.var(data.mesh.n, "loss")
        square_le(bk, bk.mul(np.sqrt(weight), x.vs), loss)
        x["loss"] = loss

    def checks(self, ctx: CheckContext) -> list[Check]:
        if not self.applies(ctx.data) or "loss" not in ctx.sol.extras:
            return []
        charged = ctx.sol.extras["loss"] * E0
        scale = max(float(np.abs(ctx.sol.energy_j).sum()), 1.0)
        return [
            check(
                "relaxation_creep_loss",
                float(np.abs(charged - ctx.loss_j).max()) / scale,
                1e-3,
                "max |loss − w D vs²| / Σ|e|",
            )
        ]
