"""Where a (re-)plan starts, and the standing plan a re-plan replaces."""

from __future__ import annotations

import base64
from dataclasses import dataclass, field
from typing import Any, ClassVar

import numpy as np

from schemas.line import RailCondition
from schemas.plan import PlanResponse
from solver.mesh import Mesh
from solver.route import Route

ON_CLOCK_S = 5.0
ON_CLOCK_MPS = 2.0
"""A train less than this time (s) off the standing plan at its position, and where asked within
this speed (m/s) of it, runs as that plan: its time price (`solver.horizon`) and its forces
(`solver.screening`) hold for the re-plan."""
_CONDITIONS = {c.value: c for c in RailCondition}
"""Rail conditions by their stored values (a dict lookup: an Enum call per segment is slow)."""


@dataclass(frozen=True)
class RunStart:
    """Where a (re-)plan starts: line position (m), speed (m/s, None = the timetable's), elapsed
    time (s)."""

    position_m: float = 0.0
    speed_mps: float | None = None
    elapsed_s: float = 0.0


@dataclass(frozen=True)
class StandingPlan:
    """Speed and rail force per segment of a plan (m, m/s, N): its speeds place the ψ tangents,
    the creep slopes and the node-envelope cuts of another solve on the same line, so a re-plan
    in cached rail modes is a single adhesion solve."""

    segment_mid_m: np.ndarray
    speed_mps: np.ndarray
    force_n: np.ndarray
    stop_arrival_s: dict[str, float] = field(default_factory=dict)
    """Arrival at each stop by name (s from departure): what a delay is counted against."""
    node_m: np.ndarray = field(default_factory=lambda: np.zeros(0))
    node_limit_mps: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """The limits the plan was made under, at its nodes."""
    node_speed_mps: np.ndarray = field(default_factory=lambda: np.zeros(0))
    node_time_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """The plan's speed and time (s from departure) at its nodes."""
    conditions: tuple[RailCondition, ...] = ()
    """The rail condition per segment the plan was made under."""
    time_price_j_per_s: float | None = None
    """Energy one more second of running time would have saved the plan (J/s)."""

    @classmethod
    def from_response(
        cls, response: PlanResponse, windows: dict[str, list[float]] | None = None
    ) -> StandingPlan:
        """From a stored plan; with its adhesion windows, the speeds and forces its tangents were
        placed at (so a re-plan with nothing changed solves the same relaxation and returns the
        plan's own remainder), else its own speeds and forces."""
        seg = response.profile.segments
        windows = windows or {}
        n = len(seg.start_m)
        placed = len(windows.get("tangent_speed_mps", ())) == n
        speed = windows["tangent_speed_mps"] if placed else seg.speed_mps
        force = windows["tangent_force_n"] if placed else seg.adhesion_force_n
        return cls(
            segment_mid_m=(np.asarray(seg.start_m) + np.asarray(seg.end_m)) / 2,
            speed_mps=np.asarray(speed),
            force_n=np.asarray(force),
            stop_arrival_s={s.name: s.arrival_s for s in response.stops},
            node_m=np.asarray(response.profile.nodes.position_m),
            node_limit_mps=np.asarray(response.profile.nodes.speed_limit_mps),
            node_speed_mps=np.asarray(response.profile.nodes.speed_mps),
            node_time_s=np.asarray(response.profile.nodes.time_s),
            conditions=tuple(seg.rail_condition),
            time_price_j_per_s=(
                None
                if response.time_price_kwh_per_s is None
                else 3.6e6 * response.time_price_kwh_per_s
            ),
        )

    ARRAYS: ClassVar[tuple[str, ...]] = (
        "segment_mid_m",
        "speed_mps",
        "force_n",
        "node_m",
        "node_limit_mps",
        "node_speed_mps",
        "node_time_s",
    )

    def stored(self) -> dict[str, Any]:
        """What the plan store keeps of it: the arrays as base64 float64 (a re-plan decodes
        them in microseconds instead of parsing the stored response)."""
        out: dict[str, Any] = {
            k: base64.b64encode(np.asarray(getattr(self, k), "<f8").tobytes()).decode()
            for k in self.ARRAYS
        }
        out.update(
            stop_arrival_s=self.stop_arrival_s,
            conditions=[c.value for c in self.conditions],
            time_price_j_per_s=self.time_price_j_per_s,
        )
        return out

    @classmethod
    def from_stored(cls, data: dict[str, Any]) -> StandingPlan:
        """The inverse of `stored`; raises KeyError or ValueError on anything else."""
        arrays = {
            k: np.frombuffer(base64.b64decode(data[k], validate=True), "<f8").copy()
            for k in cls.ARRAYS
        }
        return cls(
            **arrays,
            stop_arrival_s={str(k): float(v) for k, v in data["stop_arrival_s"].items()},
            conditions=tuple(map(_CONDITIONS.__getitem__, data["conditions"])),
            time_price_j_per_s=(
                None if data["time_price_j_per_s"] is None else float(data["time_price_j_per_s"])
            ),
        )

    def limits_unchanged(self, mesh: Mesh) -> bool:
        """Whether the plan was made under the limits of `mesh` (no restriction arrived since):
        only then do its speeds place the tangents of a solve on `mesh` well."""
        if not len(self.node_m):
            return True
        before = np.interp(mesh.nodes_m, self.node_m, self.node_limit_mps)
        return bool(np.all(np.abs(before - mesh.node_limit_mps) < 0.5))

    def limits_unchanged_under(self, route: Route) -> bool:
        """Whether the plan was made under the limits of `route` at its own nodes."""
        if not len(self.node_m):
            return True
        lim = route.limit_mps(0.5 * (self.node_m[:-1] + self.node_m[1:]))
        node = np.minimum(np.r_[lim[0], lim], np.r_[lim, lim[-1]])
        return bool(np.all(np.abs(node - self.node_limit_mps) < 0.5))

    def on_clock(self, position_m: float, time_s: float, speed_mps: float | None = None) -> bool:
        """Whether a train at `position_m` at `time_s` (s from departure), and `speed_mps` if
        given, runs as this plan: less than `ON_CLOCK_S` off its time there, within
        `ON_CLOCK_MPS` of its speed (a plan without node times: no)."""
        if not len(self.node_time_s):
            return False
        time = float(np.interp(position_m, self.node_m, self.node_time_s))
        if abs(time_s - time) >= ON_CLOCK_S:
            return False
        speed = float(np.interp(position_m, self.node_m, self.node_speed_mps))
        return speed_mps is None or abs(speed_mps - speed) <= ON_CLOCK_MPS

    def covers(self, end_m: float) -> bool:
        """Whether the plan reaches `end_m` (m): a horizon plan ends short of the line end."""
        return not len(self.node_m) or bool(self.node_m[-1] >= end_m - 1.0)

    def on(self, mesh: Mesh) -> tuple[np.ndarray, np.ndarray]:
        """Speed and force at the segments of another mesh of the same line; the speed held
        under that mesh's limits (a restriction that arrived since lowers it there)."""
        mids = 0.5 * (mesh.nodes_m[:-1] + mesh.nodes_m[1:])
        return (
            np.minimum(np.interp(mids, self.segment_mid_m, self.speed_mps), mesh.speed_limit_mps),
            np.interp(mids, self.segment_mid_m, self.force_n),
        )

    def at_nodes(self, mesh: Mesh) -> np.ndarray:
        """Speed at the nodes of another mesh of the same line, under its limits (m/s)."""
        speed = np.interp(mesh.nodes_m, self.segment_mid_m, self.speed_mps)
        return np.minimum(speed, mesh.node_limit_mps)
