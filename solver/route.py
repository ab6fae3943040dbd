"""The line as a train of length L sees it at head position x (docs/model.md §1.1).

A limit applies from the moment the head reaches it until the tail clears it: the effective limit
at x is the lowest over [x − L, x] of the static limits, the temporary restrictions and the
train's maximum speed. Gradient and curvature are averaged over the train's length (uniform mass;
the curve formula is applied to the mean curvature, as ms-eetc does), the rail condition is the
worst under the train, the tunnel drag factor scales with the share of the train inside, and the
motor is off while a raised pantograph (without pantograph positions: any part of the train) is
in a neutral section. Before the line start the track is flat, straight and under the first
limit. Every profile changes only at a `cuts()` position, so a mesh that cuts there has constant
(or, for averages, linear) data on each segment and samples it exactly at the midpoint.

The mesh (`solver.mesh`) and the closed-loop simulator read the same functions.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from schemas.line import CurveResistance, Line, RailCondition, RailConditionSpan

TBT_PERMILLE_M = 600.0
"""`tbt_600`: curve resistance 600 / R ‰ (R in m)."""
SEVERITY = {c: k for k, c in enumerate(RailCondition)}
"""Rail conditions from best to worst adhesion (the enum's order)."""


def _range_extreme(values: np.ndarray, lo: np.ndarray, hi: np.ndarray, fn: np.ufunc) -> np.ndarray:
    """fn-reduce of values[lo..hi] (inclusive) per query, by a sparse table (O(1) a query)."""
    table = [values]
    while 2 ** len(table) <= len(values):
        step = 2 ** (len(table) - 1)
        prev = table[-1]
        table.append(fn(prev[:-step], prev[step:]))
    level = np.floor(np.log2(np.maximum(hi - lo + 1, 1))).astype(int)
    out = np.empty(len(lo), values.dtype)
    for j in np.unique(level):
        m = level == j
        out[m] = fn(table[j][lo[m]], table[j][hi[m] - 2**j + 1])
    return out


@dataclass(frozen=True)
class Piecewise:
    """f(s) = a_k + m_k (s − x_k) on [x_k, x_{k+1}), 0 before x_0; its integral F is exact."""

    starts: np.ndarray
    values: np.ndarray
    slopes: np.ndarray
    _cum: np.ndarray = field(init=False, repr=False)

    def __post_init__(self) -> None:
        widths = np.diff(self.starts)
        area = self.values[:-1] * widths + 0.5 * self.slopes[:-1] * widths**2
        object.__setattr__(self, "_cum", np.r_[0.0, np.cumsum(area)])

    def at(self, s: np.ndarray) -> np.ndarray:
        k = np.clip(np.searchsorted(self.starts, s, side="right") - 1, 0, len(self.starts) - 1)
        out = self.values[k] + self.slopes[k] * (s - self.starts[k])
        return np.where(s < self.starts[0], 0.0, out)

    def integral(self, s: np.ndarray) -> np.ndarray:
        """∫ f from −∞ to s."""
        k = np.clip(np.searchsorted(self.starts, s, side="right") - 1, 0, len(self.starts) - 1)
        d = np.maximum(s - self.starts[k], 0.0)
        out = self._cum[k] + self.values[k] * d + 0.5 * self.slopes[k] * d**2
        return np.where(s < self.starts[0], 0.0, out)

    def mean(self, x: np.ndarray, length_m: float) -> np.ndarray:
        """Mean of f over [x − L, x] (f(x) for a point train)."""
        if length_m <= 0:
            return self.at(x)
        return (self.integral(x) - self.integral(x - length_m)) / length_m


def _curvature(line: Line) -> Piecewise:
    """|1/R| per metre of line, linear along a transition (`end_radius_m`)."""
    if not line.curves:
        return Piecewise(np.array([0.0]), np.array([0.0]), np.array([0.0]))
    starts = np.array([c.start_m for c in line.curves])
    ends = np.r_[starts[1:], line.length_m]
    k0 = np.array([1 / abs(c.radius_m) if c.radius_m else 0.0 for c in line.curves])
    k1 = np.array(
        [
            (1 / abs(c.end_radius_m) if c.end_radius_m else 0.0) if c.transition else k0[i]
            for i, c in enumerate(line.curves)
        ]
    )
    return Piecewise(starts, k0, (k1 - k0) / np.maximum(ends - starts, 1e-9))


def curve_resistance_permille(curvature_per_m: np.ndarray, formula: CurveResistance) -> np.ndarray:
    """Curve resistance as an equivalent gradient (‰) at a mean curvature 1/R (1/m)."""
    if formula is CurveResistance.tbt_600:
        return TBT_PERMILLE_M * curvature_per_m
    r = 1 / np.maximum(curvature_per_m, 1e-12)
    roeckl = np.where(r >= 300, 500 / np.maximum(r - 30, 1e-9), 650 / np.maximum(r - 55, 1e-9))
    return np.where(curvature_per_m > 0, roeckl, 0.0)


@dataclass(frozen=True)
class Route:
    """A line, its rail conditions and a train's length, max speed and pantographs."""

    line: Line
    rail_conditions: list[RailConditionSpan]
    max_speed_mps: float
    length_m: float = 0.0
    pantographs_m: tuple[float, ...] = ()

    def _limit_steps(self) -> tuple[np.ndarray, np.ndarray]:
        """The point-train limit p(s) (m/s): static ∧ restrictions, as starts and values."""
        line = self.line
        static_starts = np.array([s.start_m for s in line.speed_limits])
        static = np.array([s.limit_kmh for s in line.speed_limits]) / 3.6
        tsr = line.speed_restrictions
        starts = np.unique(np.r_[static_starts, [r.start_m for r in tsr], [r.end_m for r in tsr]])
        starts = starts[starts < line.length_m]
        k = np.searchsorted(static_starts, starts, side="right") - 1
        values = np.minimum(static[k], self.max_speed_mps)
        for r in tsr:
            inside = (starts >= r.start_m) & (starts < r.end_m)
            values[inside] = np.minimum(values[inside], r.limit_kmh / 3.6)
        return starts, values

    def _window(self, starts: np.ndarray, x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Index range of the steps under the train [x − L, x] (a point train: the one at x)."""
        hi = np.clip(np.searchsorted(starts, x, side="right") - 1, 0, len(starts) - 1)
        if self.length_m <= 0:
            return hi, hi
        # A step that starts exactly at the tail is under it; one that ends there is not.
        tail = np.searchsorted(starts, x - self.length_m, side="right") - 1
        return np.clip(tail, 0, len(starts) - 1), hi

    def limit_mps(self, x: np.ndarray) -> np.ndarray:
        """The lowest limit under the train (m/s)."""
        starts, values = self._limit_steps()
        lo, hi = self._window(starts, np.asarray(x, float))
        return _range_extreme(values, lo, hi, np.minimum)

    def point_limit_mps(self, x: np.ndarray) -> np.ndarray:
        """The limit at position x itself, as a point train sees it (m/s)."""
        starts, values = self._limit_steps()
        k = np.clip(np.searchsorted(starts, x, side="right") - 1, 0, len(starts) - 1)
        return values[k]

    def gradient_permille(self, x: np.ndarray) -> np.ndarray:
        """Mean gradient under the train plus the curve resistance of its mean curvature (‰)."""
        x = np.asarray(x, float)
        g = self.line.gradients
        grade = Piecewise(
            np.array([e.start_m for e in g]),
            np.array([e.gradient_permille for e in g]),
            np.zeros(len(g)),
        )
        curvature = _curvature(self.line).mean(x, self.length_m)
        return grade.mean(x, self.length_m) + curve_resistance_permille(
            curvature, self.line.curve_resistance
        )

    def conditions(self, x: np.ndarray) -> tuple[RailCondition, ...]:
        """The worst rail condition under the train."""
        x = np.asarray(x, float)
        spans = self.rail_conditions
        if not spans:
            return (RailCondition.dry,) * len(x)
        starts = np.unique(np.r_[0.0, [s.start_m for s in spans], [s.end_m for s in spans]])
        severity = np.zeros(len(starts), int)
        for s in spans:
            severity[(starts >= s.start_m) & (starts < s.end_m)] = SEVERITY[s.condition]
        lo, hi = self._window(starts, x)
        worst = _range_extreme(severity, lo, hi, np.maximum)
        return tuple(map(list(RailCondition).__getitem__, worst.tolist()))

    def drag_factor(self, x: np.ndarray) -> np.ndarray:
        """1 + (drag_factor − 1)·(share of the train inside a tunnel) for the C·v² term."""
        x = np.asarray(x, float)
        out = np.ones_like(x)
        for t in self.line.tunnels:
            if self.length_m > 0:
                inside = np.clip(
                    np.minimum(x, t.end_m) - np.maximum(x - self.length_m, t.start_m), 0, None
                )
                share = inside / self.length_m
            else:
                share = ((x >= t.start_m) & (x < t.end_m)).astype(float)
            out += (t.drag_factor - 1) * share
        return out

    def motor_off_spans(self) -> list[tuple[float, float]]:
        """Head positions [from, to] where a neutral section cuts the motor."""
        out = []
        for ns in self.line.neutral_sections:
            if self.pantographs_m:
                out += [(ns.start_m + p, ns.end_m + p) for p in self.pantographs_m]
            else:
                out.append((ns.start_m, ns.end_m + self.length_m))
        return out

    def motor_off(self, lo_m: np.ndarray, hi_m: np.ndarray) -> np.ndarray:
        """Whether the head interval [lo, hi] overlaps a motor-off span (by more than 1 mm)."""
        out = np.zeros(len(lo_m), bool)
        for a, b in self.motor_off_spans():
            out |= (np.minimum(hi_m, b) - np.maximum(lo_m, a)) > 1e-3
        return out

    def cuts(self) -> np.ndarray:
        """Every head position where a profile above changes (sorted, within the line)."""
        line = self.line
        points = [s.start_m for s in line.speed_limits]
        points += [g.start_m for g in line.gradients]
        points += [c.start_m for c in line.curves]
        for spans in (line.speed_restrictions, line.tunnels, self.rail_conditions):
            for span in spans:
                points += [span.start_m, span.end_m]
        shifted = np.asarray(points, float)
        if self.length_m > 0:
            shifted = np.r_[shifted, shifted + self.length_m]
        ends = [e for span in self.motor_off_spans() for e in span]
        every = np.r_[shifted, ends]
        return np.unique(every[(every >= 0) & (every <= line.length_m)])
