"""Two-level space discretisation of a line (docs/model.md §1).

First split at every position where the route's profiles change (`solver.route`: limits,
restrictions, gradients, curves, rail conditions, tunnels, each also shifted by the train length,
and the neutral sections) and at every stop and timing point, then subdivide each piece into
segments proportional to its length, so that no segment straddles a change: each segment has one
effective limit, one rail mode, and its gradient and tunnel factor are its midpoint's.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from schemas.line import Line, RailCondition, RailConditionSpan
from schemas.plan import segments_per_piece
from solver.grading import Grading
from solver.route import Route

MIN_PIECE_M = 1.0
"""Change points closer than this (m) to each other or to the mesh ends are merged."""
GRADING = np.array([0.125, 0.25, 0.5])
"""Where a graded end segment is split, as shares of its length from the standstill end."""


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
    """Rail condition per segment (the worst under the train), N values."""
    drag_factor: np.ndarray
    """Factor on the Davis C·v² term per segment (tunnels), N values."""
    motor_off: np.ndarray
    """Segments where a neutral section cuts the motor (no traction, no regeneration)."""

    def node_at(self, position_m: float) -> int:
        """Index of the node nearest a position (a stop or timing point is a node)."""
        return int(np.argmin(np.abs(self.nodes_m - position_m)))

    @cached_property
    def segment_m(self) -> np.ndarray:
        """Segment lengths D_i (m; read-only)."""
        return _read_only(np.diff(self.nodes_m))

    @property
    def n(self) -> int:
        """Number of segments N."""
        return len(self.speed_limit_mps)

    @cached_property
    def node_limit_mps(self) -> np.ndarray:
        """Node speed limit: the lower of the two neighbouring segments' limits (m/s;
        read-only)."""
        lim = self.speed_limit_mps
        return _read_only(np.minimum(np.r_[lim[0], lim], np.r_[lim, lim[-1]]))

    @property
    def modes(self) -> tuple[RailCondition, ...]:
        """The distinct rail conditions on the mesh, in the order of the enum."""
        present = set(self.conditions)
        return tuple(c for c in RailCondition if c in present)


def _read_only(a: np.ndarray) -> np.ndarray:
    a.flags.writeable = False
    return a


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


def build_mesh(
    line: Line,
    rail_conditions: list[RailConditionSpan],
    max_speed_mps: float,
    *,
    segment_length_m: float = 100.0,
    segments: int | None = None,
    start_m: float = 0.0,
    end_m: float | None = None,
    grade_start: bool = False,
    grade_end: bool = False,
    train_length_m: float = 0.0,
    pantographs_m: tuple[float, ...] = (),
    stops_m: tuple[float, ...] = (),
    points_m: tuple[float, ...] = (),
    grading: Grading | None = None,
) -> Mesh:
    """Mesh `[start_m, end_m]` (the line end unless given) with about `segments` segments (or
    `segment_length_m` each).

    `segments`, when given, wins over `segment_length_m`. Every change of the route's profiles
    (`Route.cuts`, which include the change points shifted by the train length) and every stop
    and timing point (`stops_m`, `points_m`) is a node. `grade_start` / `grade_end`, and every
    stop, split the segments next to the standstill at 1/8, 1/4 and 1/2 of their length: near a
    standstill the speed changes by a large share within one segment. `grading`, when given,
    sizes each piece's segments instead (`solver.grading`: fine in its zones, coarse between).
    """
    end_m = line.length_m if end_m is None else end_m
    span_m = end_m - start_m
    if span_m <= 0:
        raise ValueError(f"start_m = {start_m:g} m is not before the line end {end_m:g} m")
    target = span_m / segments if segments else segment_length_m
    route = Route(line, rail_conditions, max_speed_mps, train_length_m, pantographs_m)

    must = np.r_[start_m, end_m, route.cuts(), stops_m, points_m]
    cuts = _merge_close(np.unique(np.clip(must, start_m, end_m)), min(MIN_PIECE_M, span_m / 4))

    if grading is not None:
        nodes = grading.nodes_m(cuts)
    else:
        counts = np.array(segments_per_piece(cuts.tolist(), target))
        piece = np.repeat(np.arange(len(counts)), counts)
        step = np.arange(len(piece)) - (np.cumsum(counts) - counts)[piece]
        inner = cuts[piece] + np.diff(cuts)[piece] * step / counts[piece]
        nodes = np.concatenate([inner, np.array([end_m])])
    if len(nodes) < 3:  # one piece of one segment: a program needs two
        nodes = np.linspace(start_m, end_m, 3)
    standstill = [nodes[0]] if grade_start else []
    standstill += [nodes[np.argmin(np.abs(nodes - x))] for x in stops_m if start_m < x < end_m]
    standstill += [nodes[-1]] if grade_end else []
    nodes = _graded(nodes, np.asarray(standstill))
    mids = 0.5 * (nodes[:-1] + nodes[1:])
    return Mesh(
        nodes_m=nodes,
        speed_limit_mps=route.limit_mps(mids),
        gradient_permille=route.gradient_permille(mids),
        conditions=route.conditions(mids),
        drag_factor=route.drag_factor(mids),
        motor_off=route.motor_off(nodes[:-1], nodes[1:]),
    )


def _graded(nodes: np.ndarray, standstill_m: np.ndarray) -> np.ndarray:
    """Split the segments on both sides of each standstill node at GRADING shares."""
    extra = []
    for x in standstill_m:
        j = int(np.argmin(np.abs(nodes - x)))
        if j > 0:
            extra.append(nodes[j] - (nodes[j] - nodes[j - 1]) * GRADING)
        if j < len(nodes) - 1:
            extra.append(nodes[j] + (nodes[j + 1] - nodes[j]) * GRADING)
    return np.unique(np.r_[nodes, *extra]) if extra else nodes
