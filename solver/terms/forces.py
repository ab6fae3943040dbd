"""The body balance, the mechanical brake and the motor envelope (docs/model.md §2.4–2.7)."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from dataclasses import dataclass
from typing import Any

import numpy as np

from schemas.plan import Check
from solver.mesh import Mesh
from solver.problem import ProgramData
from solver.scales import F0, L0, V0
from solver.solution import Solution
from solver.terms.base import Backend, CheckContext, Expr, Handles, Term, check, force_limit
from solver.train import Envelope, TrainModel


class BodyBalance(Term):
    """(f_rail + f_mec) D = κ Δb + (A + B v + C_t b̄ + M g i) D, exact for a constant force;
    C_t is the Davis C scaled by the tunnel factor of the segment.

    It defines the mechanical brake force f_mec from the rail force: no rows of its own. κ is
    M(1 + ρ)/2 in the conventional model, M/2 in the adhesion model (the rotating mass sits in
    the wheelset); the motor force F_m is the rail force unless a wheelset term says otherwise.
    """

    name = "body_balance"
    section = "§2.4"

    def rows(self, data: ProgramData, x: Handles, bk: Backend) -> None:
        train = data.train
        d = data.mesh.segment_m / L0
        v2 = bk.mul(V0**2 * data.mesh.drag_factor, x.bbar)
        resistance = (
            train.davis_n(V0 * x.v_lin, v2) + train.gravity_n(data.mesh.gradient_permille)
        ) / F0
        mass = train.effective_mass_kg if data.adhesion is None else train.mass_kg
        kappa = mass * V0**2 / (2 * F0 * L0)
        rail = bk.var(data.mesh.n, "rail")
        x.update(rail=rail, fm=rail, fmec=bk.mul(kappa / d, x.db) + resistance - rail)

    def checks(self, ctx: CheckContext) -> list[Check]:
        train, sol, v = ctx.data.train, ctx.sol, ctx.speed_mps
        mass = train.effective_mass_kg if ctx.data.adhesion is None else train.mass_kg
        net = (
            sol.adhesion_force_n
            + sol.mechanical_brake_force_n
            # The tunnel factor scales C·v² only: pass it in with the mean of v².
            - train.davis_n(
                (v[:-1] + v[1:]) / 2, (sol.b[:-1] + sol.b[1:]) / 2 * ctx.mesh.drag_factor
            )
            - train.gravity_n(ctx.mesh.gradient_permille)
        )
        b_re = sol.b[0] + np.concatenate([[0.0], np.cumsum(2 * ctx.mesh.segment_m * net / mass)])
        # In v² (kinetic energy): near a standstill √ turns a joule into a large speed error.
        residual = np.max(np.abs(b_re - sol.b)) / max(float(sol.b.max()), 1e-9)
        return [check("dynamics", residual, 5e-3, "re-integrated v² vs returned, max / max v²")]


class NeutralSections(Term):
    """F_m = 0 on every segment where a neutral section cuts the motor: the train coasts or
    brakes pneumatically."""

    name = "neutral_sections"
    section = "§2.11"

    def applies(self, data: ProgramData) -> bool:
        return bool(data.mesh.motor_off.any())

    def rows(self, data: ProgramData, x: Handles, bk: Backend) -> None:
        bk.eq(x.fm[np.flatnonzero(data.mesh.motor_off)])

    def checks(self, ctx: CheckContext) -> list[Check]:
        off = ctx.mesh.motor_off
        if not off.any():
            return []
        f = np.abs(ctx.sol.motor_force_n[off]).max()
        return [
            check(
                "neutral_sections",
                f / ctx.data.train.spec.max_traction_force_n,
                1e-6,
                "max |F_m| / F_tr_max where a neutral section cuts the motor",
            )
        ]


class MechanicalBrake(Term):
    """−F_mb ≤ f_mec ≤ 0: the pneumatic brake only brakes, up to its limit."""

    name = "mechanical_brake"
    section = "§2.7"

    def rows(self, data: ProgramData, x: Handles, bk: Backend) -> None:
        bk.le(x.fmec)
        limit = -x.fmec - data.train.spec.max_mechanical_brake_force_n / F0
        force_limit(bk, data, limit, np.arange(data.mesh.n))

    def checks(self, ctx: CheckContext) -> list[Check]:
        f_mb = ctx.data.train.spec.max_mechanical_brake_force_n
        f = ctx.sol.mechanical_brake_force_n
        over = max(float(f.max()), float(-f.min()) - f_mb) / max(f_mb, 1.0)
        return [
            check(
                "mechanical_brake",
                over,
                1e-3,
                "max(f_mec, −f_mec − F_mb) / F_mb: braking only, within the pneumatic limit",
            )
        ]


def _branches(env: Envelope, data: ProgramData) -> tuple[np.ndarray, np.ndarray]:
    """Which envelope lines and hyperbolas can bind on each segment (masks)."""
    return env.binding(data.speed_cap_mps)


def _envelopes(data: ProgramData) -> tuple[tuple[Envelope, float], ...]:
    """Traction (F_m ≤ envelope) and regeneration (−F_m ≤ envelope)."""
    return ((data.train.traction, 1.0), (data.train.regen, -1.0))


class MotorEnvelope(Term):
    """F_m within the traction and regeneration envelopes at the segment's mean speed: lines
    F ≤ k v + c, hyperbolas F ≤ a τ/D + c (1/v̄ = τ/D), or their tangent a(2v0 − v)/v0² at the
    speed tangent of a plan with time to spare. Branches that cannot bind are left out.

    With the node envelope (§2.6) only the flat lines stay here: the node rows of a sloped line
    or a hyperbola at both ends of a segment imply its mean-speed row (F ≤ k min(u) + c ≤ k ū + c
    rising; a decreasing branch at the faster node is below it at any slower mean speed).
    """

    name = "motor_envelope"
    section = "§2.5"

    def rows(self, data: ProgramData, x: Handles, bk: Backend) -> None:
        d = data.mesh.segment_m / L0
        fm, v = x.fm, x.v_lin
        at_nodes = data.node_tangent_mps is not None
        for env, sign in _envelopes(data):
            line_on, hyp_on = _branches(env, data)
            for k0, c0, on in zip(env.slopes, env.intercepts, line_on, strict=True):
                if on.any() and not (at_nodes and k0 != 0):
                    i = np.flatnonzero(on)
                    force_limit(bk, data, sign * fm[i] - (k0 * V0 / F0) * v[i] - c0 / F0, i)
            for a0, c0, on in zip(env.hyperbola_a, env.hyperbola_c, hyp_on, strict=True):
                if at_nodes or not on.any():
                    continue
                i = np.flatnonzero(on)
                a_s = a0 / (F0 * V0)
                if data.speed_tangent_mps is None:
                    bound = bk.mul(a_s / d[i], x.tau[i])
                else:
                    w = np.maximum(data.speed_tangent_mps[i], 1.0) / V0
                    bound = bk.mul(-a_s / w**2, v[i]) + 2 * a_s / w
                force_limit(bk, data, sign * fm[i] - bound - c0 / F0, i)

    def checks(self, ctx: CheckContext) -> list[Check]:
        return [
            check(
                "motor_envelope",
                mean_envelope_excess(ctx.data.train, ctx.mesh, ctx.sol),
                MOTOR_ENVELOPE_TOL,
                "max F_m / envelope(D/t) − 1 over traction and regen (t from the node speeds)",
            )
        ]


MOTOR_ENVELOPE_TOL = 2e-3
"""Largest share by which F_m may exceed the envelope at its segment's mean speed D/t."""


def mean_envelope_excess(train: TrainModel, mesh: Mesh, sol: Solution) -> float:
    """max F_m / envelope(D/t) − 1 over traction and regen, t from the node speeds."""
    f = sol.motor_force_n
    v_time = mesh.segment_m / sol.segment_time_s(mesh.segment_m)
    return max(
        float((f / np.maximum(train.traction.limit(v_time), 1.0) - 1).max()),
        float((-f / np.maximum(train.regen.limit(v_time), 1.0) - 1).max()),
        -1.0,
    )


NODE_ENVELOPE_TOL = 5e-3
"""Largest share by which F_m may exceed the envelope at a node speed of its segment."""


def node_envelope_excess(train: TrainModel, sol: Solution) -> float:
    """max F_m / envelope(v) − 1 over both node speeds of every segment."""
    f, v = sol.motor_force_n, sol.speed_mps
    return max(
        -1.0,
        *(
            float((sign * f / np.maximum(env.limit(node_v), 1.0)).max()) - 1
            for node_v in (v[:-1], v[1:])
            for env, sign in ((train.traction, 1.0), (train.regen, -1.0))
        ),
    )


NODE_CUT_GIVEAWAY = 2e-3
"""Share of the envelope a binding node cut may give away at the plan's own speed before the
planner places the cuts again there."""


@dataclass(frozen=True)
class NodeCuts:
    """An envelope's node cuts on one variable, a row each (scaled forces and speeds):
    sign·F_m[segment] ≤ slope·x[node] + offset, x = u (rising lines) or b (falling lines and
    hyperbolas, by their tangents in b)."""

    env: Envelope
    sign: float
    on_u: bool
    segment: np.ndarray
    node: np.ndarray
    slope: np.ndarray
    offset: np.ndarray

    def cut(self, b: Expr, u: Expr, mul: Callable[[Any, Expr], Expr]) -> Expr:
        """The cuts' force bound, for expressions or numbers."""
        return mul(self.slope, (u if self.on_u else b)[self.node]) + self.offset

    def rows(self, fm: Expr, b: Expr, u: Expr, mul: Callable[[Any, Expr], Expr]) -> Expr:
        """load − cut (≤ 0 where the cuts hold), for expressions or numbers."""
        return mul(self.sign, fm[self.segment]) - self.cut(b, u, mul)


CUT_WINDOW_SHARE = 0.3
CUT_WINDOW_MPS = 5.0
"""A node gets the cuts of the branches that are the envelope within ±30 % and ±5 m/s of its
tangent point (and under the segment's limit): the others lie above the envelope wherever the
plan can be near there. A plan that strays further exceeds its envelope at the node, and the
planner places the cuts again at its own speeds."""


def _near_tangent(env: Envelope, data: ProgramData, v0: np.ndarray) -> tuple[np.ndarray, ...]:
    """Per branch, per segment and side (left node, right node): whether the branch is the
    envelope near that node's tangent point."""
    lim = data.speed_cap_mps
    out = []
    for node_v in (v0[:-1], v0[1:]):
        lo = np.minimum(np.maximum(node_v * (1 - CUT_WINDOW_SHARE) - CUT_WINDOW_MPS, 0.0), lim)
        hi = np.minimum(node_v * (1 + CUT_WINDOW_SHARE) + CUT_WINDOW_MPS, lim)
        out.append(np.concatenate(env.binding_between(lo, hi)))
    return tuple(out)


def _node_cuts(data: ProgramData) -> list[NodeCuts]:
    """The node-envelope rows, written once for expressions (rows) and numbers (settling), and
    placed once a program."""
    cuts: list[NodeCuts] | None = data.derived.get("node_cuts")
    if cuts is None:
        cuts = data.derived["node_cuts"] = _placed_node_cuts(data)
    return cuts


def _placed_node_cuts(data: ProgramData) -> list[NodeCuts]:
    assert data.node_tangent_mps is not None
    v0 = np.maximum(data.node_tangent_mps, 1.0)
    v0[0] = max(data.boundary.start_speed_mps, 1.0)
    v0[-1] = max(data.boundary.end_speed_mps, 1.0)
    out = []
    for env, sign in _envelopes(data):
        line_on, hyp_on = _branches(env, data)
        near_left, near_right = _near_tangent(env, data, v0)
        n_lines = len(env.slopes)
        on_u: list[tuple[np.ndarray, ...]] = []
        on_b: list[tuple[np.ndarray, ...]] = []
        for k, (k0, c0, on) in enumerate(zip(env.slopes, env.intercepts, line_on, strict=True)):
            if k0 == 0 or not on.any():
                continue
            slope = k0 * V0 / F0
            for i, node in _sides(on, near_left[k], near_right[k], v0, rising=k0 > 0):
                if k0 > 0:
                    on_u.append((i, node, np.full(len(i), slope), np.full(len(i), c0 / F0)))
                else:
                    w = v0[node] / V0
                    on_b.append((i, node, slope / (2 * w), slope * w / 2 + c0 / F0))
        for j, (a0, c0) in enumerate(zip(env.hyperbola_a, env.hyperbola_c, strict=True)):
            if not hyp_on[j].any():
                continue
            a_s = a0 / (F0 * V0)
            onset = env.hyperbola_onset_mps[j]
            near = (near_left[n_lines + j], near_right[n_lines + j])
            for i, node in _sides(hyp_on[j], *near, v0, rising=False):
                w = np.maximum(v0[node], onset) / V0
                on_b.append((i, node, -a_s / (2 * w**3), 3 * a_s / (2 * w) + c0 / F0))
        for parts, u in ((on_u, True), (on_b, False)):
            if parts:
                cols = [np.concatenate(c) for c in zip(*parts, strict=True)]
                out.append(NodeCuts(env, sign, u, *cols))
    return out


def _sides(
    on: np.ndarray, near_left: np.ndarray, near_right: np.ndarray, v0: np.ndarray, rising: bool
) -> Iterator[tuple[np.ndarray, np.ndarray]]:
    """The segments and nodes of a branch's cuts: left nodes, then right nodes. A branch binds
    at one node of a segment, the slower for a rising one and the faster for a falling one, by
    the tangent speeds (both where they are equal): a plan that turns the order of its node
    speeds and exceeds the envelope at the other node fails `node_cuts_settled`, and the cuts
    are placed again at its own speeds."""
    left, right = v0[:-1], v0[1:]
    left_binds = np.where(rising, left <= right, left >= right)
    right_binds = np.where(rising, right <= left, right >= left)
    for near, shift, binds in ((near_left, 0, left_binds), (near_right, 1, right_binds)):
        i = np.flatnonzero(on & near & binds)
        if len(i):
            yield i, i + shift


def node_cuts_settled(data: ProgramData, sol: Solution) -> bool:
    """Whether no binding node cut gives away more than `NODE_CUT_GIVEAWAY` of the envelope at
    the plan's own node speed (a cut far from its tangent point holds the plan below an envelope
    it could use: the planner then places the cuts again at the plan's speeds), and the plan
    keeps within its envelope at every node speed and at every segment's mean speed (a branch
    left out may bind where the plan strayed from the tangent points, and a cut at one node of a
    segment holds the other and the mean speed only while the plan's node speeds keep the order
    of the tangent points)."""
    if (
        node_envelope_excess(data.train, sol) > NODE_ENVELOPE_TOL
        or mean_envelope_excess(data.train, data.mesh, sol) > MOTOR_ENVELOPE_TOL
    ):
        return False
    fm, b, u = sol.motor_force_n / F0, sol.b / V0**2, sol.u / V0
    v = sol.speed_mps
    for cuts in _node_cuts(data):
        node = cuts.node
        true = cuts.env.limit(v[node]) / F0
        cut = cuts.cut(b, u, np.multiply)
        binding = cuts.sign * fm[cuts.segment] > cut - 1e-4
        if (binding & (true - cut > NODE_CUT_GIVEAWAY * true))[
            (node > 0) & (node < len(v) - 1)
        ].any():
            return False
    return True


class NodeEnvelope(Term):
    """F_m within the envelope at both node speeds of its segment, not just at the mean.

    `F ≤ a/v + c` and a falling line `F ≤ k v + c` are not convex sets in (F, b): the rows are
    their conservative restrictions by a tangent in b (the tight variable; the relaxed u could be
    lowered to loosen them), exact at the node's tangent point v0:
    a/√b ≥ a(3v0² − b)/(2v0³) and √b ≤ (b + v0²)/2v0. A rising line F ≤ k u + c is convex as it
    is. A hyperbola's v0 is held at or above the speed where it starts to bind, below which its
    tangent would cut into the flat part of the envelope; the end nodes use their known speeds.
    Each branch gets its row at the node of a segment where it binds (`_sides`); the check holds
    the plan to the envelope at both.
    """

    name = "node_envelope"
    section = "§2.6"

    def applies(self, data: ProgramData) -> bool:
        return data.node_tangent_mps is not None

    def rows(self, data: ProgramData, x: Handles, bk: Backend) -> None:
        for cuts in _node_cuts(data):
            force_limit(bk, data, cuts.rows(x.fm, x.b, x.u, bk.mul), cuts.segment)

    def checks(self, ctx: CheckContext) -> list[Check]:
        enforced = self.applies(ctx.data)
        return [
            check(
                "motor_envelope_at_nodes",
                node_envelope_excess(ctx.data.train, ctx.sol),
                NODE_ENVELOPE_TOL if enforced else 0.05,
                "max F_m / envelope(v) − 1 at both node speeds of each segment"
                + ("" if enforced else " (node envelope off)"),
                enforced=enforced,
            )
        ]
