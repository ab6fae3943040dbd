"""Driver advice from a solved plan: regime lines a driver can follow, with times and reasons.

The plan's segment regimes are grouped into lines; a traction line that holds its speed is a
cruise; a line shorter than the minimum duration merges into the neighbour nearest in caution
among those at least as cautious (traction < cruise < coast < brake), and into the longer one only
when both are less cautious (a short coast between two traction lines). Three kinds of short line
are lengthened instead: a brake, backwards (braking earlier and gentler), so no brake the plan
asks for is ever hidden; a pull that gains speed after a coast or a hold, backwards too (pulling
earlier, up to its target), since merged away the train would run late by it; and a hold or
coast at a speed peak between two pulls, into the pull after it (or before it, where the pull
after would be left too short), since merged into either pull, one traction line would pull only
to the lower speed after the peak. A short cruise the plan holds by braking alone (on a descent)
merges as a brake would. Only the braking to a standstill may stay shorter.

`advice_run` turns the advice back into a profile (speeds and forces) a driver following it
would run, for the closed-loop simulation to check that the advice keeps every limit.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from schemas.line import RailCondition
from schemas.plan import Advice, AdviceReason, PlanRequest, PlanResponse, Profile, Regime
from solver.route import Route
from solver.train import Envelope, TrainModel

CAUTION = {Regime.traction: 0, Regime.cruise: 1, Regime.coast: 2, Regime.brake: 3}
"""How cautious a regime is: a merged stretch never becomes less cautious than it was."""
HOLD_BAND_KMH = 1.5
"""A traction line whose end speed is within this of its start speed holds speed: a cruise."""
LIMIT_BAND_KMH = 2.0
"""A speed this close to the limit is at the limit (km/h)."""
GRADIENT_PERMILLE = 5.0
"""A mean gradient steeper than this sets the force of a cruise or a coast (‰)."""
RIDES_LIMIT_SHARE = 0.97
"""A rail force above this share of the adhesion limit rides it."""
TIMING_POINT_BAND_S = 5.0
"""A timing point passed within this much of its window's edge binds the line ending there (s)."""
STANDSTILL_MPS = 0.1


@dataclass
class _Line:
    first: int
    """First segment."""
    last: int
    """Last segment (inclusive)."""
    regime: Regime


@dataclass(frozen=True)
class AdviceContext:
    """What the reasons are read from, per segment (N) or node (N + 1), SI units."""

    motor_off: np.ndarray
    """Segments where a neutral section cuts the motor."""
    gradient_permille: np.ndarray
    dwell_after_s: np.ndarray
    """Per node: the dwell at a stop there (s), 0 elsewhere."""
    timing_nodes: tuple[int, ...] = ()
    """Nodes of timing points whose window binds the plan (passed near its edge)."""


def segment_times_s(profile: Profile, dwell_after_s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """When each segment is entered and left (s): a segment after a stop starts at departure."""
    t = np.asarray(profile.nodes.time_s)
    start = t[:-1] + dwell_after_s[:-1]
    return start, t[1:]


def _group(regimes: list[Regime]) -> list[_Line]:
    out: list[_Line] = []
    for i, r in enumerate(regimes):
        if out and out[-1].regime is r:
            out[-1].last = i
        else:
            out.append(_Line(i, i, r))
    return out


def _coalesce(lines: list[_Line], breaks: set[int]) -> list[_Line]:
    out: list[_Line] = []
    for line in lines:
        prev = out[-1] if out else None
        if prev is not None and prev.regime is line.regime and line.first not in breaks:
            prev.last = line.last
        else:
            out.append(line)
    return out


def merge_lines(
    regimes: list[Regime],
    seg_start_s: np.ndarray,
    seg_end_s: np.ndarray,
    speed_mps: np.ndarray,
    min_duration_s: float,
    breaks: set[int],
    braking: np.ndarray | None = None,
) -> list[_Line]:
    """Lines of one regime each, none shorter than `min_duration_s` but the braking to a
    standstill; no line crosses a segment index in `breaks` (the segment after a stop).
    `braking` (per segment): where the plan brakes; a short cruise it holds by braking alone
    (on a descent) merges as a brake would: a coast there would run over the limit held."""
    lines = _coalesce(_group(regimes), breaks)
    kmh = 3.6 * speed_mps

    def caution(line: _Line) -> int:
        held_by_braking = (
            line.regime is Regime.cruise
            and braking is not None
            and bool(braking[line.first : line.last + 1].all())
        )
        return CAUTION[Regime.brake] if held_by_braking else CAUTION[line.regime]

    for line in lines:
        if line.regime is Regime.traction and abs(kmh[line.last + 1] - kmh[line.first]) < (
            HOLD_BAND_KMH
        ):
            line.regime = Regime.cruise
    lines = _coalesce(lines, breaks)

    def duration(line: _Line) -> float:
        return float(seg_end_s[line.last] - seg_start_s[line.first])

    def exempt(line: _Line) -> bool:
        return line.regime is Regime.brake and speed_mps[line.last + 1] < STANDSTILL_MPS

    def take_from_before(line: _Line, prev: _Line) -> None:
        """Lengthen `line` over the end of `prev` up to the minimum (`prev` gone if used up)."""
        while duration(line) < min_duration_s and prev.last >= prev.first:
            line.first -= 1
            prev.last -= 1
        if prev.last < prev.first:
            lines.remove(prev)

    def take_from_after(line: _Line, nxt: _Line) -> None:
        """Lengthen `line` over the start of `nxt` up to the minimum (`nxt` gone if used up)."""
        while duration(line) < min_duration_s and nxt.first <= nxt.last:
            line.last += 1
            nxt.first += 1
        if nxt.first > nxt.last:
            lines.remove(nxt)

    def left_short(line: _Line, nxt: _Line) -> bool:
        """Whether `take_from_after(line, nxt)` would leave a part of `nxt` shorter than the
        minimum (to be merged away), rather than all of it or enough."""
        last = line.last
        while seg_end_s[last] - seg_start_s[line.first] < min_duration_s and last < nxt.last:
            last += 1
        return last < nxt.last and seg_end_s[nxt.last] - seg_start_s[last + 1] < min_duration_s

    alone: set[int] = set()  # first segments of short lines with nothing to merge into
    while True:
        short = [
            k
            for k, ln in enumerate(lines)
            if duration(ln) < min_duration_s and not exempt(ln) and ln.first not in alone
        ]
        if not short:
            return lines
        k = min(short, key=lambda k: duration(lines[k]))
        line = lines[k]
        prev = lines[k - 1] if k > 0 and line.first not in breaks else None
        nxt = lines[k + 1] if k + 1 < len(lines) and lines[k + 1].first not in breaks else None
        if line.regime is Regime.brake and prev is not None:
            # Brake earlier, and so more gently, over the end of the line before.
            take_from_before(line, prev)
        elif line.regime is Regime.brake and nxt is not None:
            # At the start of a leg: brake for longer.
            take_from_after(line, nxt)
        elif prev is None and nxt is None:
            alone.add(line.first)
        elif (
            line.regime is Regime.traction
            and kmh[line.last + 1] - kmh[line.first] > HOLD_BAND_KMH
            and prev is not None
            and prev.regime in (Regime.coast, Regime.cruise)
        ):
            # Merged into a coast or a hold, the pull would be lost and the train run late by
            # it: pull earlier instead, over the end of the line before (up to its target).
            take_from_before(line, prev)
        elif _between_pulls_at_a_peak(prev, nxt, kmh):
            assert prev is not None and nxt is not None
            # Into either, one traction line would pull only to the lower speed after the peak
            # (its target is its end speed): hold or coast at the peak for longer instead, into
            # the pull after it, or before it where the pull after would be left too short.
            if left_short(line, nxt):
                take_from_before(line, prev)
            else:
                take_from_after(line, nxt)
        else:
            neighbours = [n for n in (prev, nxt) if n is not None]
            cautious = [n for n in neighbours if CAUTION[n.regime] >= caution(line)]
            into = min(
                cautious or neighbours,
                key=lambda n: (CAUTION[n.regime] - caution(line), -duration(n)),
            )
            into.first, into.last = min(into.first, line.first), max(into.last, line.last)
            lines.remove(line)
        lines = _coalesce(lines, breaks)


def _between_pulls_at_a_peak(prev: _Line | None, nxt: _Line | None, kmh: np.ndarray) -> bool:
    """Whether a line lies between two traction lines, the first ending faster than the second
    (km/h, per node, beyond the hold band)."""
    return (
        prev is not None
        and nxt is not None
        and prev.regime is nxt.regime is Regime.traction
        and kmh[prev.last + 1] > kmh[nxt.last + 1] + HOLD_BAND_KMH
    )


@dataclass(frozen=True)
class _Columns:
    """The profile's columns the reasons read, as arrays (SI): node speeds and limits, and per
    segment |rail force|, its adhesion limit and whether the rail is other than dry."""

    v: np.ndarray
    lim: np.ndarray
    force: np.ndarray
    limit: np.ndarray
    wet: np.ndarray

    @staticmethod
    def of(profile: Profile) -> _Columns:
        seg, nodes = profile.segments, profile.nodes
        return _Columns(
            v=np.asarray(nodes.speed_mps),
            lim=np.asarray(nodes.speed_limit_mps),
            force=np.abs(np.asarray(seg.adhesion_force_n)),
            limit=np.asarray(seg.adhesion_limit_n),
            wet=np.array([c is not RailCondition.dry for c in seg.rail_condition], bool),
        )


def _reason(
    line: _Line,
    following: _Line | None,
    cols: _Columns,
    ctx: AdviceContext,
) -> AdviceReason:
    a, b = line.first, line.last
    v, lim = cols.v, cols.lim
    band = LIMIT_BAND_KMH / 3.6
    r = line.regime
    if r in (Regime.coast, Regime.brake) and ctx.motor_off[a : b + 1].any():
        return AdviceReason.neutral_section
    force, limit = cols.force[a : b + 1], cols.limit[a : b + 1]
    rides = cols.wet[a : b + 1] & (force >= RIDES_LIMIT_SHARE * limit) & (force > 0)
    if r is Regime.traction and rides.any():
        return AdviceReason.wet_rail
    if r in (Regime.coast, Regime.brake):
        to_rest = v[b + 1] < STANDSTILL_MPS or (
            following is not None
            and following.regime is Regime.brake
            and v[following.last + 1] < STANDSTILL_MPS
        )
        if to_rest:
            return AdviceReason.stop
        # Braking or coasting down to a limit at or after the line's end that is below the
        # speed the line started at.
        ahead = lim[b + 1 :] if following is None else lim[b + 1 : following.last + 2]
        if (
            len(ahead)
            and ahead.min() < v[a] - band
            and (r is Regime.brake or (following is not None and following.regime is Regime.brake))
        ):
            return AdviceReason.wet_rail if rides.any() else AdviceReason.limit_ahead
    if b + 1 in ctx.timing_nodes:
        return AdviceReason.timing_point
    grade = float(np.mean(ctx.gradient_permille[a : b + 1]))
    if r is Regime.cruise and abs(v[a : b + 2] - lim[a : b + 2]).max() < band:
        return AdviceReason.speed_limit
    if r is Regime.traction and abs(v[b + 1] - lim[b + 1]) < band:
        return AdviceReason.speed_limit
    if (r is Regime.cruise and abs(grade) >= GRADIENT_PERMILLE) or (
        r in (Regime.coast, Regime.brake) and grade <= -GRADIENT_PERMILLE
    ):
        return AdviceReason.gradient
    return AdviceReason.timetable


def _regen_share(profile: Profile, line: _Line) -> float | None:
    """Regenerative share of the braking force × distance of a brake line, or of a cruise that
    holds its speed by braking (downhill); None for the others."""
    if line.regime in (Regime.traction, Regime.coast):
        return None
    seg = profile.segments
    a, b = line.first, line.last + 1
    length = np.asarray(seg.end_m[a:b]) - np.asarray(seg.start_m[a:b])
    motor = np.asarray(seg.motor_force_n[a:b])
    regen = np.maximum(-motor, 0.0) @ length
    mech = np.abs(np.asarray(seg.mechanical_brake_force_n[a:b])) @ length
    total = regen + mech
    if total <= 0 or (line.regime is Regime.cruise and total <= np.maximum(motor, 0.0) @ length):
        return None
    return round(float(regen / total), 3)


def build_advice(profile: Profile, ctx: AdviceContext, min_duration_s: float) -> list[Advice]:
    """The plan's advice lines (see the module docstring)."""
    seg, nodes = profile.segments, profile.nodes
    start_s, end_s = segment_times_s(profile, ctx.dwell_after_s)
    v = np.asarray(nodes.speed_mps)
    breaks = {int(j) for j in np.flatnonzero(ctx.dwell_after_s[:-1] > 0) if j > 0}
    breaks |= {j for j in range(1, len(v) - 1) if v[j] < STANDSTILL_MPS}
    braking = (np.asarray(seg.motor_force_n) < 0) | (np.asarray(seg.mechanical_brake_force_n) < 0)
    lines = merge_lines(list(seg.regime), start_s, end_s, v, min_duration_s, breaks, braking)
    cols = _Columns.of(profile)
    out = []
    for k, line in enumerate(lines):
        following = lines[k + 1] if k + 1 < len(lines) else None
        a, b = line.first, line.last
        if line.regime is Regime.cruise:
            target = float(np.mean(seg.speed_mps[a : b + 1]))
        else:
            target = float(v[b + 1])
        out.append(
            Advice(
                start_m=seg.start_m[a],
                end_m=seg.end_m[b],
                start_time_s=round(float(start_s[a]), 1),
                end_time_s=round(float(end_s[b]), 1),
                regime=line.regime,
                target_speed_kmh=round(3.6 * target, 1),
                reason=_reason(line, following, cols, ctx),
                regen_share=_regen_share(profile, line),
            )
        )
    return out


def advice_segments(plan: PlanResponse) -> list[Regime]:
    """The advised regime of every segment of `plan` (its advice lines laid on the mesh)."""
    seg = plan.profile.segments
    mids = (np.asarray(seg.start_m) + np.asarray(seg.end_m)) / 2
    out = [Regime.coast] * len(mids)
    for line in plan.advice:
        for i in np.flatnonzero((mids > line.start_m) & (mids < line.end_m)):
            out[int(i)] = line.regime
    return out


def advice_run(plan: PlanResponse, route: Route, train: TrainModel) -> PlanResponse:
    """`plan` with the speeds and forces of a driver who follows its advice lines.

    Where a line's regime is the plan's on every segment, and the train is on the plan's speed,
    the plan's own speeds and forces stand. Elsewhere the line is run by its regime from the
    speed the train has: a brake line follows the plan's braking, and brakes at a constant rate
    over the stretches the plan did not brake (down to the plan's speed after them);
    a coast line coasts (no force); a cruise line holds its entry speed (within the limits); a
    traction line accelerates at the traction envelope up to its target and holds it there. The
    motor pulls and brakes within the grip the plan allows on each segment (k μ_max W g), the
    pneumatic brake taking the rest of a braking, as the plan's own split does on slippery rail.
    """
    seg, nodes = plan.profile.segments, plan.profile.nodes
    x = np.asarray(nodes.position_m)
    d = np.diff(x)
    mids = (x[:-1] + x[1:]) / 2
    grav = train.gravity_n(route.gradient_permille(mids))
    drag = route.drag_factor(mids)
    motor_off = route.motor_off(x[:-1], x[1:])
    v_plan = np.asarray(nodes.speed_mps)
    lim = np.asarray(nodes.speed_limit_mps)
    f_m = np.asarray(seg.motor_force_n, float).copy()
    f_b = np.asarray(seg.mechanical_brake_force_n, float).copy()
    grip = np.asarray(seg.adhesion_limit_n, float)
    v = v_plan.copy()
    m_eff = train.effective_mass_kg
    spec = train.spec
    planned = list(seg.regime)
    advised = advice_segments(plan)
    davis = train.davis_law()

    def resistance(i: int, speed: float) -> float:
        return float(davis(speed, drag[i] * speed * speed)) + float(grav[i])

    def motor_limit(envelope: Envelope, i: int) -> float:
        """The motor's reach at the advised speed on segment i: its envelope, within the grip
        the plan allows there (N)."""
        return 0.0 if motor_off[i] else min(float(envelope.limit(v[i])[0]), grip[i])

    def set_force(i: int, total_n: float) -> None:
        top, regen = motor_limit(train.traction, i), motor_limit(train.regen, i)
        if total_n >= 0:
            f_m[i], f_b[i] = min(total_n, top), 0.0
        else:
            f_m[i] = max(total_n, -regen)
            f_b[i] = max(total_n - f_m[i], -spec.max_mechanical_brake_force_n)

    for line in _group(advised):
        a, b = line.first, line.last
        same = all(planned[i] in (line.regime, *_held(line.regime)) for i in range(a, b + 1))
        if same and abs(v[a] - v_plan[a]) < 0.05:
            continue
        r = line.regime
        if r is Regime.brake:
            # The plan's speed where it brakes; over a stretch it did not brake, a constant rate
            # down to the plan's speed after it; never faster than before (a brake line slows).
            i = a
            while i <= b:
                if planned[i] is Regime.brake:
                    v[i + 1] = min(v_plan[i + 1], v[i])
                    i += 1
                    continue
                j = i
                while j + 1 <= b and planned[j + 1] is not Regime.brake:
                    j += 1
                start_b, end_b = v[i] ** 2, min(v_plan[j + 1], v[i]) ** 2
                for k in range(i, j + 1):
                    share = (x[k + 1] - x[i]) / (x[j + 1] - x[i])
                    v[k + 1] = np.sqrt(max(start_b + share * (end_b - start_b), 0.0))
                i = j + 1
        else:
            target = v[a] if r is Regime.cruise else _target_mps(plan, mids[b])
            for i in range(a, b + 1):
                if r is Regime.coast:
                    accel = -resistance(i, v[i]) / m_eff
                    nxt = np.sqrt(max(v[i] ** 2 + 2 * d[i] * accel, 0.0))
                elif r is Regime.cruise:
                    nxt = min(target, lim[i + 1])
                else:
                    push = motor_limit(train.traction, i)
                    accel = (push - resistance(i, v[i])) / m_eff
                    nxt = np.sqrt(max(v[i] ** 2 + 2 * d[i] * accel, 0.0))
                    nxt = min(nxt, max(target, v[i]), lim[i + 1])
                v[i + 1] = nxt
        for i in range(a, b + 1):
            accel = (v[i + 1] ** 2 - v[i] ** 2) / (2 * d[i])
            total = m_eff * accel + resistance(i, 0.5 * (v[i] + v[i + 1]))
            if r is Regime.coast:
                total = 0.0
            elif r is Regime.brake:
                total = min(total, 0.0)
            set_force(i, total)
    profile = plan.profile.model_copy(
        update={
            "nodes": nodes.model_copy(update={"speed_mps": v.tolist()}),
            "segments": seg.model_copy(
                update={
                    "motor_force_n": f_m.tolist(),
                    "mechanical_brake_force_n": f_b.tolist(),
                    "regime": advised,
                    "speed_mps": ((v[:-1] + v[1:]) / 2).tolist(),
                }
            ),
        }
    )
    return plan.model_copy(update={"profile": profile})


def _held(advised: Regime) -> tuple[Regime, ...]:
    """Planned regimes a line of `advised` runs as planned: a traction that holds its speed."""
    return (Regime.traction,) if advised is Regime.cruise else ()


def _target_mps(plan: PlanResponse, position_m: float) -> float:
    """The target speed of the advice line at a position (m/s)."""
    for line in plan.advice:
        if line.start_m <= position_m <= line.end_m:
            return line.target_speed_kmh / 3.6
    return plan.advice[-1].target_speed_kmh / 3.6


def advice_run_of(request: PlanRequest, plan: PlanResponse) -> PlanResponse:
    """`advice_run` on the line and train of `request`."""
    spec = request.train_spec
    train = TrainModel.from_spec(spec)
    route = Route(
        request.line,
        list(request.rail_conditions),
        train.max_speed_mps,
        spec.length_m,
        tuple(spec.pantograph_positions_m),
    )
    return advice_run(plan, route, train)
