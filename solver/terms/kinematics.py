"""Speeds, running time, speed limits and comfort limits (docs/model.md §2.1–2.3, §2.8)."""

from __future__ import annotations

import numpy as np

from schemas.plan import Check
from solver.problem import ProgramData
from solver.scales import E0, L0, OVERSPEED_WEIGHT, T0, V0
from solver.solution import Solution
from solver.terms.base import Backend, CheckContext, Handles, Term, check, square_le


class Kinematics(Term):
    """Node speeds b ≈ v², u ≈ v with u² ≤ b; the speeds at both ends and at every stop (zero)
    are data, fixed outside the cones (a standstill on the cone boundary costs 43 instead of 27
    Clarabel iterations at N = 1 000).

    Defines ū, b̄, Δb per segment and `v_lin`, the speed at which linear speed terms (B·v drag,
    envelope lines) are evaluated: ū, or the tangent (b̄ + v0²)/2v0 ≥ √b̄ of a plan with time
    to spare.
    """

    name = "kinematics"
    section = "§2.1"

    def rows(self, data: ProgramData, x: Handles, bk: Backend) -> None:
        fixed, free = data.fixed_speeds_mps, data.free_nodes
        b_free, u_free = bk.var(len(free), "b"), bk.var(len(free), "u")
        bk.le(-u_free)
        square_le(bk, u_free, b_free)
        b_parts, u_parts, k = [], [], 0
        for j in sorted(fixed):
            run = int(np.searchsorted(free, j)) - k
            if run:
                b_parts.append(b_free[k : k + run])
                u_parts.append(u_free[k : k + run])
                k += run
            b_parts.append(bk.const((fixed[j] / V0) ** 2, 1))
            u_parts.append(bk.const(fixed[j] / V0, 1))
        b, u = bk.hstack(b_parts), bk.hstack(u_parts)
        x.update(b=b, u=u, b_free=b_free)
        x.update(ubar=(u[:-1] + u[1:]) * 0.5, bbar=(b[:-1] + b[1:]) * 0.5, db=b[1:] - b[:-1])
        if data.speed_tangent_mps is None:
            x["v_lin"] = x.ubar
        else:
            v0 = np.maximum(data.speed_tangent_mps, 1.0) / V0
            x["v_lin"] = bk.mul(1.0 / (2 * v0), x.bbar) + v0 / 2

    def checks(self, ctx: CheckContext) -> list[Check]:
        v, sol = ctx.speed_mps, ctx.sol
        fixed = ctx.data.fixed_speeds_mps
        end_err = max(abs(v[j] - speed) for j, speed in fixed.items())
        tight = np.max(np.abs(sol.u**2 - sol.b)) / max(float(sol.b.max()), 1e-9)
        return [
            check(
                "end_speeds",
                end_err,
                1e-2,
                "max |v − requested| at both ends and at every stop (at rest) (m/s)",
            ),
            check("relaxation_u2_b", tight, 1e-3, "max |u² − b| / max b"),
        ]


WINDOW_TOL_S = 1.0
"""How far (s) a returned time may sit outside its window or short of its dwell."""
SLACK_TIME_PRICE_J_PER_S = 1e3
"""A running time priced below this (J/s, its dual) is slack: the run cannot use all of it (a
train close to the end with time to spare, whose every second more costs auxiliary energy)
and arrives early by its optimum; a binding one is priced at MJ/s."""
WINDOW_TANGENT_FLOOR_MPS = 0.5
"""Least speed at which the earliest-time rows place their tangent (a stop's node is at rest)."""


def earliest_times(data: ProgramData) -> list[tuple[int, float]]:
    """(node, earliest time in s from the start) of every stop and timing point that has one."""
    out = [(h.node, h.earliest_arrival_s) for h in data.halts]
    out += [(w.node, w.earliest_s) for w in data.windows]
    return [(node, at_s) for node, at_s in out if at_s is not None]


def early_s(data: ProgramData, sol: Solution) -> float:
    """How much earlier (s) than its earliest time the plan reaches a timing point or a stop by
    its node speeds (−inf without earliest times)."""
    times = sol.node_time_s(data.mesh.segment_m, tuple(h.node for h in data.halts))
    return max((at_s - times[node] for node, at_s in earliest_times(data)), default=-np.inf)


class RunningTime(Term):
    """τ_i (u_{i−1} + u_i) ≥ 2 D_i as a rotated cone (exact for uniform acceleration; it also
    keeps τ ≥ 0); a dwell w_k ≥ dwell_k at every stop; Σ τ + Σ w ≤ T — or Σ τ + Σ w minimised
    when no running time is given.

    Stops and timing points are checkpoints with a time variable each, chained
    t_k = t_{k−1} + Σ τ between them (+ the dwell of a stop at t_{k−1}), so that every window is
    one linear row on the cumulative time: earliest ≤ t_k ≤ latest, and for a stop
    t_k + w_k ≥ earliest departure.
    """

    name = "running_time"
    section = "§2.2"

    def rows(self, data: ProgramData, x: Handles, bk: Backend) -> None:
        d = data.mesh.segment_m / L0
        tau = bk.var(data.mesh.n, "tau")
        bk.soc(tau + 2.0 * x.ubar, bk.const(2 * np.sqrt(2 * d)), tau - 2.0 * x.ubar)
        x["tau"] = tau
        total = bk.sum(tau)
        if data.halts:
            dwell = bk.var(len(data.halts), "dwell")
            bk.le(np.array([h.dwell_s for h in data.halts]) / T0 - dwell)
            x["dwell"] = dwell
            total = total + bk.sum(dwell)
            self._windows(data, x, bk)
        elif data.windows:
            self._windows(data, x, bk)
        if data.window_tangent_mps is not None:
            self._earliest_by_speeds(data, x, bk)
        t, horizon = data.boundary.running_time_s, data.boundary.horizon
        if t is not None:
            bk.le(total - t / T0, dual="running_time")
        elif horizon is not None:
            bk.add_objective(total * (horizon.price_j_per_s * T0 / E0))
        else:
            bk.add_objective(total)

    @staticmethod
    def _windows(data: ProgramData, x: Handles, bk: Backend) -> None:
        halt_at = {h.node: k for k, h in enumerate(data.halts)}
        bounds: dict[int, list[tuple[float | None, float | None]]] = {}
        for h in data.halts:
            bounds.setdefault(h.node, []).append((h.earliest_arrival_s, h.latest_arrival_s))
        for w in data.windows:
            bounds.setdefault(w.node, []).append((w.earliest_s, w.latest_s))
        nodes = sorted(bounds)
        t = bk.var(len(nodes), "checkpoint_time")
        prev, prev_t = 0, None
        for k, node in enumerate(nodes):
            step = bk.sum(x.tau[prev:node]) if node > prev else bk.const(0.0, 1)
            if prev_t is None:
                bk.eq(t[k : k + 1] - step)
            else:
                link = t[k : k + 1] - prev_t - step
                if prev in halt_at:
                    link = link - x.dwell[halt_at[prev] : halt_at[prev] + 1]
                bk.eq(link)
            for earliest, latest in bounds[node]:
                if earliest is not None:
                    bk.le(earliest / T0 - t[k : k + 1])
                if latest is not None:
                    bk.le(t[k : k + 1] - latest / T0)
            if node in halt_at:
                h = data.halts[halt_at[node]]
                if h.earliest_departure_s is not None:
                    j = halt_at[node]
                    bk.le(h.earliest_departure_s / T0 - t[k : k + 1] - x.dwell[j : j + 1])
            prev, prev_t = node, t[k : k + 1]

    @staticmethod
    def _earliest_by_speeds(data: ProgramData, x: Handles, bk: Backend) -> None:
        """Each earliest time held by the node speeds' own time, Σ 2D/(√b_{i−1} + √b_i) plus the
        dwell before: τ only bounds the time from below, so a window that wants time can take it
        from τ without the train being slower (u < √b). The time is convex in b, so its tangent
        at the window tangent speeds lies below it and the row is conservative."""
        assert data.window_tangent_mps is not None
        d = data.mesh.segment_m / L0
        s = np.maximum(data.window_tangent_mps, WINDOW_TANGENT_FLOOR_MPS) / V0
        sl, sr = s[:-1], s[1:]
        t0 = 2 * d / (sl + sr)
        gl, gr = -d / ((sl + sr) ** 2 * sl), -d / ((sl + sr) ** 2 * sr)
        tangent = bk.mul(gl, x.b[:-1]) + bk.mul(gr, x.b[1:]) + (t0 - gl * sl**2 - gr * sr**2)
        for node, at_s in earliest_times(data):
            time = bk.sum(tangent[:node])
            before = [k for k, h in enumerate(data.halts) if h.node < node]
            if before:
                time = time + bk.sum(x.dwell[np.array(before)])
            bk.le(at_s / T0 - time)

    def checks(self, ctx: CheckContext) -> list[Check]:
        data, sol = ctx.data, ctx.sol
        halts = tuple(h.node for h in data.halts)
        times = sol.node_time_s(ctx.mesh.segment_m, halts)
        out = []
        t, horizon = data.boundary.running_time_s, data.boundary.horizon
        if horizon is not None:
            short = horizon.beyond_s - (horizon.time_left_s - float(times[-1]))
            out.append(
                check(
                    "arrival_time",
                    short,
                    max(1e-3 * horizon.beyond_s, WINDOW_TOL_S),
                    f"receding horizon to {horizon.end_m:.0f} m: it leaves "
                    f"{horizon.time_left_s - times[-1]:.1f} s to later re-plans for the rest, "
                    f"which the standing plan runs in {horizon.beyond_s:.1f} s (s short)",
                    enforced=False,
                )
            )
        if t is not None:
            arrival = float(times[-1])
            price = sol.time_price_j_per_s
            slack = price is not None and price < SLACK_TIME_PRICE_J_PER_S
            out.append(
                check(
                    "arrival_time",
                    max(arrival - t, 0.0) if slack else abs(arrival - t),
                    max(1e-3 * t, WINDOW_TOL_S),
                    f"|Σ 2D/(v_i-1 + v_i) + Σ dwell − T| (s), only the lateness where the "
                    f"running time is slack (priced below {SLACK_TIME_PRICE_J_PER_S:g} J/s); "
                    f"arrival {arrival:.2f} s",
                )
            )
        if data.halts:
            short = max(h.dwell_s - w for h, w in zip(data.halts, sol.dwell_s, strict=True))
            out.append(check("dwell", short, WINDOW_TOL_S, "max (dwell asked − dwell planned) (s)"))
        late = -np.inf
        for h, w in zip(data.halts, sol.dwell_s, strict=True):
            at = times[h.node]
            for bound, excess in (
                (h.earliest_arrival_s, lambda b, at=at: b - at),
                (h.latest_arrival_s, lambda b, at=at: at - b),
                (h.earliest_departure_s, lambda b, at=at, w=w: b - at - w),
            ):
                if bound is not None:
                    late = max(late, excess(bound))
        for win in data.windows:
            at = times[win.node]
            if win.earliest_s is not None:
                late = max(late, win.earliest_s - at)
            if win.latest_s is not None:
                late = max(late, at - win.latest_s)
        if np.isfinite(late):
            out.append(
                check(
                    "timing_windows",
                    late,
                    WINDOW_TOL_S,
                    "max time outside a stop's or timing point's window, from the node speeds (s)",
                )
            )
        return out


class SpeedLimits(Term):
    """b_j ≤ limit_j² at every inner node (the lower of its two segments' limits).

    Soft limits let b exceed them at a dominant cost: the plan of a train too fast to brake in
    time for a limit ahead brakes as hard as the train allows.
    """

    name = "speed_limits"
    section = "§2.3"

    def rows(self, data: ProgramData, x: Handles, bk: Backend) -> None:
        mesh, free = data.mesh, data.free_nodes
        lim = mesh.node_limit_mps[free] / V0
        if not data.boundary.soft_speed_limits:
            bk.le(x.b_free - lim**2)
            return
        excess = bk.var(len(free), "overspeed")
        bk.le(-excess)
        bk.le(x.b_free - lim**2 - excess)
        weight = OVERSPEED_WEIGHT * mesh.segment_m[free] / mesh.segment_m.mean()
        bk.add_objective(bk.sum(bk.mul(weight, excess)))

    def checks(self, ctx: CheckContext) -> list[Check]:
        lim = ctx.mesh.node_limit_mps
        return [
            check(
                "speed_limit",
                np.max((ctx.speed_mps - lim) / lim),
                1e-6,
                "max relative excess of node speed over the node's limit",
            )
        ]


class ComfortLimits(Term):
    """Optional comfort limits on the acceleration Δb / 2D and the deceleration."""

    name = "comfort_limits"
    section = "§2.8"

    def applies(self, data: ProgramData) -> bool:
        s = data.train.spec
        return s.max_acceleration_mps2 is not None or s.max_deceleration_mps2 is not None

    def rows(self, data: ProgramData, x: Handles, bk: Backend) -> None:
        s = data.train.spec
        d = data.mesh.segment_m / L0
        if s.max_acceleration_mps2 is not None:
            bk.le(x.db - 2 * s.max_acceleration_mps2 * L0 / V0**2 * d)
        if s.max_deceleration_mps2 is not None:
            bk.le(-x.db - 2 * s.max_deceleration_mps2 * L0 / V0**2 * d)

    def checks(self, ctx: CheckContext) -> list[Check]:
        s = ctx.data.train.spec
        a = ctx.accel_mps2
        over = [-1.0]
        if s.max_acceleration_mps2 is not None:
            over.append(float(a.max()) / s.max_acceleration_mps2 - 1)
        if s.max_deceleration_mps2 is not None:
            over.append(float(-a.min()) / s.max_deceleration_mps2 - 1)
        if len(over) == 1:
            return []
        return [
            check(
                "comfort_limits",
                max(over),
                1e-3,
                "max (v_i² − v_i-1²)/2D over the acceleration limit (and of its negative over "
                "the deceleration limit) − 1",
            )
        ]
