"""Where a re-plan needs fine segments, and how fast they may grow between (docs/model.md §1.2).

A re-plan's next kilometres are what the driver follows now, and a plan is only as good as its
mesh where the speed turns quickly: braking, the approach to a stop, the start from one, a change
of adhesion. Between, a train cruises or coasts for kilometres on one gradient, where a segment
of 2 km gives the same energy as twenty of 100 m. The graded mesh is fine (the request's segment
length h0) in zones placed from the standing plan and the route, 3 h0 in eased zones around grip
changes and brakings, and grows geometrically (×1.15 a segment, to 2 km) away from them: a
segment at distance d from the nearest zone of size h is h + 0.15 d long, the size a geometric
growth from h reaches there.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

NEAR_M = 10_000.0
"""Fine track ahead of the train (m): what the driver follows until the next re-plan."""
BEFORE_STOP_M = 5_000.0
"""Fine track before a stop or the line end at least (m): braking from speed to a standstill
(and as far back as the standing plan slows down to it, see `AFTER_STOP_M`; 100 km from km 20.5
on 260 instead of 286 segments with 8 km, the same energies to 0.0003 %)."""
AFTER_STOP_M = 2_000.0
"""Fine track after a stop at least (m): the start, where the speed changes fastest. Before and
after a stop the zone reaches as far as the standing plan slows down to it and accelerates from
it where there is one, or else as far as an acceleration at `PLANNING_ACCEL_MPS2` takes to the
limit."""
AROUND_CHANGE_M = 1_000.0
"""Fine track on both sides of a rail-condition change, a braking or a restriction (m)."""
GROWTH = 1.15
"""Length ratio of neighbouring segments outside the fine zones."""
ZONE_EASE = 3.0
"""Segment length in the zones around rail-condition changes and brakings, as a multiple of
the fine length: a grip change or a braking ahead is as exact on 300 m as on 100 m (100 km
re-plan from km 20.5: 286 instead of 312 segments, the remainder's energy within 0.0004 %), and
a zone of its own costs mostly the segments growing to and from it."""
COARSEST_M = 2_000.0
"""Longest segment (m)."""
BRAKING_MPS2 = 0.05
"""Deceleration (m/s²) of the standing plan with a braking force that marks a braking zone."""
BRAKING_FORCE_SHARE = 0.05
"""A braking force, as a share of the plan's largest force: less is coasting."""
GRIPPING_SHARE = 0.5
"""A rail force, as a share of the grip at a rail-condition change, that makes the change matter."""
PLANNING_BRAKE_MPS2 = 0.5
"""Deceleration (m/s²) that sizes the braking zone before a lower limit without a standing plan."""
ACCELERATING_MPS2 = 0.02
"""Acceleration (m/s²) of the standing plan that continues a start from a stop (and
deceleration that continues the approach to one)."""
STOP_ZONE_MAX_M = 12_000.0
"""The farthest a zone reaches from its stop (m): a long coast or a slow climb to speed beyond
is as exact on coarse segments."""
PLANNING_ACCEL_MPS2 = 0.3
"""Mean acceleration (m/s²) that sizes a start from a stop without a standing plan."""
MAX_SAMPLES = 50_000
"""Positions at most where the segment length is integrated (memory stays bounded for a fine
segment length on a long line)."""


@dataclass(frozen=True)
class Grading:
    """Segment length as a function of position: `fine_m` inside the fine zones and
    `ZONE_EASE` × `fine_m` inside the eased ones, growing by `GROWTH` per segment with the
    distance from them, at most `COARSEST_M` (m)."""

    fine_m: float
    zones_m: np.ndarray
    """Fine zones as (start, end) rows (m)."""
    eased_m: np.ndarray = field(default_factory=lambda: np.zeros((0, 2)))
    """Eased zones as (start, end) rows (m)."""

    def size_m(self, s_m: np.ndarray) -> np.ndarray:
        """The target segment length at positions `s_m` (m)."""
        longest = max(COARSEST_M, self.fine_m)
        out = np.full(len(s_m), longest)
        for zones, size in ((self.zones_m, self.fine_m), (self.eased_m, ZONE_EASE * self.fine_m)):
            if len(zones):
                out = np.minimum(out, _grown(zones, size, s_m))
        return out

    def nodes_m(self, cuts_m: np.ndarray) -> np.ndarray:
        """Nodes between and at the `cuts_m` (sorted, both ends included): each piece gets
        round(∫ ds / h) segments (at least one, none above `COARSEST_M`), placed where that
        integral grows evenly."""
        step = max(self.fine_m / 2, (cuts_m[-1] - cuts_m[0]) / MAX_SAMPLES)
        s = np.unique(np.r_[cuts_m, np.arange(cuts_m[0], cuts_m[-1], step)])
        inv = 1.0 / self.size_m(s)
        cum = np.r_[0.0, np.cumsum(0.5 * (inv[1:] + inv[:-1]) * np.diff(s))]
        at_cuts = np.interp(cuts_m, s, cum)
        longest = max(COARSEST_M, self.fine_m)
        span = np.diff(at_cuts)
        k = np.maximum(np.maximum(np.round(span), np.ceil(np.diff(cuts_m) / longest)), 1)
        k = k.astype(int)
        piece = np.repeat(np.arange(len(k)), k)
        first = np.cumsum(k) - k
        share = (np.arange(len(piece)) - first[piece]) / k[piece]
        inner = np.interp(at_cuts[piece] + span[piece] * share, cum, s)
        return np.concatenate([inner, cuts_m[-1:]])


def _grown(zones_m: np.ndarray, size_m: float, s_m: np.ndarray) -> np.ndarray:
    """`size_m` inside the zones, growing by `GROWTH` a segment with the distance from them."""
    a, b = _union(zones_m)
    k = np.searchsorted(a, s_m, side="right") - 1  # the last zone starting at or before s
    behind = np.where(k >= 0, s_m - b[np.maximum(k, 0)], np.inf)
    ahead = np.where(k + 1 < len(a), a[np.minimum(k + 1, len(a) - 1)] - s_m, np.inf)
    gap = np.maximum(np.minimum(behind, ahead), 0.0)
    return size_m + (GROWTH - 1.0) * gap


def _union(zones_m: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Overlapping (start, end) rows merged: the starts and ends of disjoint zones, sorted."""
    order = np.argsort(zones_m[:, 0])
    starts, ends = zones_m[order, 0], np.maximum.accumulate(zones_m[order, 1])
    first = np.r_[True, starts[1:] > ends[:-1]]
    last = np.r_[first[1:], True]
    return starts[first], ends[last]


def _spans(mask: np.ndarray, start_m: np.ndarray, end_m: np.ndarray) -> list[tuple[float, float]]:
    """The runs of True in `mask` as (start, end) of the segments they cover (m)."""
    edges = np.diff(np.r_[0, mask.astype(int), 0])
    first, last = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
    return [(float(start_m[i]), float(end_m[j])) for i, j in zip(first, last, strict=True)]


def braking_zones(
    mid_m: np.ndarray, speed_mps: np.ndarray, force_n: np.ndarray
) -> list[tuple[float, float]]:
    """Where a plan brakes (a braking force of `BRAKING_FORCE_SHARE` of its largest force or
    more, and a deceleration above `BRAKING_MPS2`), from its speeds and rail forces per segment
    midpoint (m, m/s, N)."""
    if len(mid_m) < 2:
        return []
    accel = np.diff(speed_mps**2) / (2 * np.maximum(np.diff(mid_m), 1e-9))
    brake_n = -BRAKING_FORCE_SHARE * float(np.max(np.abs(force_n)))
    braking = (accel < -BRAKING_MPS2) & (np.minimum(force_n[:-1], force_n[1:]) < brake_n)
    return _spans(braking, mid_m[:-1], mid_m[1:])


def stop_zones(
    mid_m: np.ndarray, speed_mps: np.ndarray, stops_m: tuple[float, ...]
) -> list[tuple[float, float]]:
    """Around each stop, as far back as a plan slows down to it and as far on as it accelerates
    from it (beyond `ACCELERATING_MPS2` both), from its speeds per segment midpoint (m, m/s)."""
    if len(mid_m) < 2:
        return []
    accel = np.diff(speed_mps**2) / (2 * np.maximum(np.diff(mid_m), 1e-9))
    zones = []
    for x in stops_m:
        # The first hundreds of metres either side are fine anyway, and the split segments at
        # the standstill give uneven mean speeds.
        j = int(np.searchsorted(mid_m, x + AFTER_STOP_M / 2))
        while j < len(accel) and accel[j] > ACCELERATING_MPS2:
            j += 1
        i = int(np.searchsorted(mid_m, x - AFTER_STOP_M / 2)) - 1
        while i > 0 and accel[i] < -ACCELERATING_MPS2:
            i -= 1
        before, after = float(mid_m[max(i, 0)]), float(mid_m[min(j, len(mid_m) - 1)])
        zones.append((max(before, x - STOP_ZONE_MAX_M), min(after, x + STOP_ZONE_MAX_M)))
    return zones


def planned_departure_zones(
    stops_m: tuple[float, ...], limit_after_mps: list[float]
) -> list[tuple[float, float]]:
    """From each stop, the track an acceleration at `PLANNING_ACCEL_MPS2` needs to reach the
    limit after it (m), without a standing plan."""
    return [
        (x, x + min(v**2 / (2 * PLANNING_ACCEL_MPS2), STOP_ZONE_MAX_M))
        for x, v in zip(stops_m, limit_after_mps, strict=True)
    ]


def gripping_changes(
    changes_m: tuple[float, ...],
    mid_m: np.ndarray,
    force_n: np.ndarray,
    grip_n: np.ndarray,
) -> tuple[float, ...]:
    """The rail-condition changes near which a plan asks the rail for `GRIPPING_SHARE` of the
    grip or more (its rail forces and the grip of the worse side per segment midpoint, N): where
    a plan cruises or coasts across a change, the adhesion there decides nothing."""
    kept = []
    for x in changes_m:
        near = np.abs(mid_m - x) <= AROUND_CHANGE_M
        if not near.any() or np.max(np.abs(force_n[near]) / grip_n[near]) >= GRIPPING_SHARE:
            kept.append(x)
    return tuple(kept)


def limit_braking_zones(
    node_m: np.ndarray, node_limit_mps: np.ndarray
) -> list[tuple[float, float]]:
    """Before every drop of the limit, the track a brake at `PLANNING_BRAKE_MPS2` needs (m)."""
    zones = []
    for j in np.flatnonzero(np.diff(node_limit_mps) < -1e-6):
        hi, lo = node_limit_mps[j], node_limit_mps[j + 1]
        zones.append((float(node_m[j] - (hi**2 - lo**2) / (2 * PLANNING_BRAKE_MPS2)), node_m[j]))
    return zones


def replan_grading(
    fine_m: float,
    start_m: float,
    end_m: float,
    *,
    stops_m: tuple[float, ...],
    end_stops: bool,
    condition_changes_m: tuple[float, ...],
    braking_m: list[tuple[float, float]],
    around_stops_m: list[tuple[float, float]],
) -> Grading:
    """The zones of a re-plan from `start_m` to `end_m`: fine over the next `NEAR_M`, before and
    after every stop (and before the line end when the train stops there) and over every
    approach to and start from a stop; eased around every rail-condition change and over every
    braking; approaches, starts, changes and brakings with `AROUND_CHANGE_M` on both sides (m)."""
    zones = [(start_m, start_m + NEAR_M)]
    zones += [(x - BEFORE_STOP_M, x + AFTER_STOP_M) for x in stops_m]
    zones += [(a - AROUND_CHANGE_M, b + AROUND_CHANGE_M) for a, b in around_stops_m]
    if end_stops:
        zones.append((end_m - BEFORE_STOP_M, end_m))
    eased = [(x - AROUND_CHANGE_M, x + AROUND_CHANGE_M) for x in condition_changes_m]
    eased += [(a - AROUND_CHANGE_M, b + AROUND_CHANGE_M) for a, b in braking_m]

    def clipped(rows: list[tuple[float, float]]) -> np.ndarray:
        c = np.clip(np.asarray(rows, float).reshape(-1, 2), start_m, end_m)
        return c[c[:, 1] > c[:, 0]]

    return Grading(fine_m, clipped(zones), clipped(eased))
