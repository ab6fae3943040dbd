"""Two-level space discretisation of a line (docs/model.md §1).

First split at every change of speed limit, gradient, curve and rail condition, then subdivide each
piece into segments proportional to its length, so that no segment straddles a change point: each
segment has one speed limit, one gradient and one rail mode.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from schemas.line import Line, RailCondition, RailConditionSpan

MIN_PIECE_M = 1.0
"""Change points closer than this (m) to each other or to the mesh ends are merged."""
GRADING = np.array([0.125, 0.25, 0.5])
"""Where a graded end segment is split, as shares of its length from the standstill end."""
CURVE_RESISTANCE_PERMILLE_M = 600.0
"""Curve resistance as an equivalent gradient: 600 / R ‰ for a radius R in m."""


@dataclass(frozen=True)
class Mesh:
    """Nodes s_0 < … < s_N (m) and per-segment data, SI units."""

    nodes_m: np.ndarray
    """Node positions, N + 1 values, in line coordinates (m)."""
    speed_limit_mps: np.ndarray
    """Segment speed limit (m/s), N values, already capped by the train's maximum speed."""
    gradient_permille: np.ndarray
    """Segment gradient including the curve equivalent (‰, + uphill), N values."""
    conditions: tuple[RailCondition, ...]
    """Rail condition per segment, N values."""

    @property
    def segment_m(self) -> np.ndarray:
        """Segment lengths D_i (m)."""
        return np.diff(self.nodes_m)

    @property
    def n(self) -> int:
        """Number of segments N."""
        return len(self.speed_limit_mps)

    @property
    def node_limit_mps(self) -> np.ndarray:
        """Node speed limit: the lower of the two neighbouring segments' limits (m/s)."""
        lim = self.speed_limit_mps
        return np.minimum(np.r_[lim[0], lim], np.r_[lim, lim[-1]])

    @property
    def modes(self) -> tuple[RailCondition, ...]:
        """The distinct rail conditions on the mesh, in the order of the enum."""
        present = set(self.conditions)
        return tuple(c for c in RailCondition if c in present)


def _step_values(starts: np.ndarray, values: np.ndarray, at: np.ndarray) -> np.ndarray:
    """Value of a "start + changes" profile at positions `at` (each value holds until the next)."""
    idx = np.searchsorted(starts, at, side="right") - 1
    return values[np.clip(idx, 0, len(values) - 1)]


def _merge_close(cuts: np.ndarray, min_gap_m: float) -> np.ndarray:
    """Drop cut points closer than `min_gap_m` to the previous kept one (the ends always stay).

    A measured train position a few millimetres before a change point would otherwise make a
    segment of almost no length, which the interior-point method cannot scale.
    """
    kept = [cuts[0]]
    for c in cuts[1:-1]:
        if c - kept[-1] >= min_gap_m and cuts[-1] - c >= min_gap_m:
            kept.append(c)
    kept.append(cuts[-1])
    return np.asarray(kept)


def condition_at(
    spans: list[RailConditionSpan], positions_m: np.ndarray
) -> tuple[RailCondition, ...]:
    """Rail condition at each position: the span that holds it, dry elsewhere."""
    out = [RailCondition.dry] * len(positions_m)
    for span in spans:
        inside = np.nonzero((positions_m >= span.start_m) & (positions_m < span.end_m))[0]
        for k in inside:
            out[k] = span.condition
    return tuple(out)


def build_mesh(
    line: Line,
    rail_conditions: list[RailConditionSpan],
    max_speed_mps: float,
    *,
    segment_length_m: float = 100.0,
    segments: int | None = None,
    start_m: float = 0.0,
    grade_start: bool = False,
    grade_end: bool = False,
) -> Mesh:
    """Mesh `[start_m, line.length_m]` with about `segments` segments (or `segment_length_m` each).

    `segments`, when given, wins over `segment_length_m`. `grade_start` / `grade_end` split the
    first / last segment at 1/8, 1/4 and 1/2 of its length: near a standstill the speed changes by
    a large share within one segment, and the power limit holds only at the segment's mean speed.
    """
    end_m = line.length_m
    span_m = end_m - start_m
    if span_m <= 0:
        raise ValueError(f"start_m = {start_m:g} m is not before the line end {end_m:g} m")
    target = span_m / segments if segments else segment_length_m

    change_points = [s.start_m for s in line.speed_limits]
    change_points += [g.start_m for g in line.gradients]
    change_points += [c.start_m for c in line.curves]
    for span in rail_conditions:
        change_points += [span.start_m, span.end_m]
    cuts = _merge_close(
        np.unique(np.clip(np.asarray([start_m, end_m, *change_points], float), start_m, end_m)),
        min(MIN_PIECE_M, span_m / 4),
    )

    pieces = np.diff(cuts)
    counts = np.maximum(1, np.rint(pieces / target)).astype(int)
    if counts.sum() < 2:
        counts[np.argmax(pieces)] += 1
    nodes = np.concatenate(
        [
            np.linspace(a, b, k, endpoint=False)
            for a, b, k in zip(cuts[:-1], cuts[1:], counts, strict=True)
        ]
        + [np.array([end_m])]
    )
    if grade_start:
        nodes = np.r_[nodes[0], nodes[0] + (nodes[1] - nodes[0]) * GRADING, nodes[1:]]
    if grade_end:
        nodes = np.r_[nodes[:-1], nodes[-1] - (nodes[-1] - nodes[-2]) * GRADING[::-1], nodes[-1]]
    mids = 0.5 * (nodes[:-1] + nodes[1:])

    limit_kmh = _step_values(
        np.array([s.start_m for s in line.speed_limits]),
        np.array([s.limit_kmh for s in line.speed_limits]),
        mids,
    )
    gradient = _step_values(
        np.array([g.start_m for g in line.gradients]),
        np.array([g.gradient_permille for g in line.gradients]),
        mids,
    )
    if line.curves:
        radius = _step_values(
            np.array([c.start_m for c in line.curves]),
            np.array([c.radius_m if c.radius_m else np.inf for c in line.curves]),
            mids,
        )
        gradient = gradient + CURVE_RESISTANCE_PERMILLE_M / radius

    return Mesh(
        nodes_m=nodes,
        speed_limit_mps=np.minimum(limit_kmh / 3.6, max_speed_mps),
        gradient_permille=gradient,
        conditions=condition_at(rail_conditions, mids),
    )
