"""What one program is built from: the mesh, the train, the boundary and the adhesion setup."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Any

import numpy as np

from solver.mesh import Mesh
from solver.train import TrainModel


@dataclass(frozen=True)
class Horizon:
    """A receding horizon: the program ends at `end_m`, short of the line end, at
    `end_speed_mps`, and prices its running time at `price_j_per_s` instead of holding it to a
    running time."""

    end_m: float
    end_speed_mps: float
    """The reference plan's speed at `end_m`: where this plan must leave the train."""
    price_j_per_s: float
    """Energy one more second would save beyond the horizon (J/s): the standing plan's dual."""
    time_left_s: float
    """The running time left from the program's start to the line end (s)."""
    beyond_s: float
    """The standing plan's time from `end_m` to the line end (s)."""


@dataclass(frozen=True)
class Boundary:
    """Speeds at both ends (m/s) and the running time (s); no time (and no horizon) means
    minimum time."""

    start_speed_mps: float
    end_speed_mps: float
    running_time_s: float | None
    start_time_s: float = 0.0
    soft_speed_limits: bool = False
    """Allow speeds above the limits at a dominant cost (a train too fast to brake in time)."""
    horizon: Horizon | None = None


@dataclass(frozen=True)
class AdhesionSetup:
    """Per-segment data of the adhesion model: McCormick box, ψ tangent, creep slope, loss."""

    psi_lower: np.ndarray
    psi_upper: np.ndarray
    gamma_lower: np.ndarray
    gamma_upper: np.ndarray
    psi_q0: np.ndarray
    psi_q1: np.ndarray
    """ψ ≈ q0 + q1·b̄ (b in (m/s)²), a tangent, i.e. a lower bound."""
    creep_slope: np.ndarray
    """p0: γ ≈ p0·vs (s/m)."""
    loss_weight: np.ndarray
    """Creep-loss weight k W g ψ̂ p0 / ū (N·s²/m³): loss_i ≈ weight_i · D_i · vs_i² (J)."""
    gamma_peak: np.ndarray
    """Peak of the creep curve per segment (its mode's)."""
    safety_factor: float
    wheelset: str = "linearised"
    penalty_lambda: float = 0.0
    tangent_speed_mps: np.ndarray | None = None
    """The speed per segment the ψ tangents and creep secants were placed at (m/s)."""
    tangent_force_n: np.ndarray | None = None
    """The rail force per segment the creep secants were placed at (N)."""
    windowed: bool = False
    """A refinement's windows: every segment gets its window rows, tight or not, so that the
    refinement's programs share one structure (and re-solve without Clarabel's setup)."""


@dataclass(frozen=True)
class Halt:
    """An intermediate stop in program terms: its node, the least dwell (s) and its windows in
    seconds from the program's start (None: open)."""

    node: int
    dwell_s: float
    earliest_arrival_s: float | None = None
    latest_arrival_s: float | None = None
    earliest_departure_s: float | None = None
    name: str = ""


@dataclass(frozen=True)
class Window:
    """A timing point in program terms: its node and passing window (s from the start)."""

    node: int
    earliest_s: float | None = None
    latest_s: float | None = None


def speed_cap_mps(mesh: Mesh, train: TrainModel, soft_limits: bool) -> np.ndarray:
    """The highest speed (m/s) a program lets each segment reach: its limit, or with soft limits
    the train's top speed (what a train too fast to brake in time may still run)."""
    return np.full(mesh.n, train.max_speed_mps) if soft_limits else mesh.speed_limit_mps


@dataclass(frozen=True)
class ProgramData:
    """Everything one SOCP is built from (SI units).

    `speed_tangent_mps` (per segment): evaluate the B·v drag and the motor envelope at
    (b̄ + v0²)/2v0 ≥ √b̄, the tangent of √b at v0, instead of at ū (a plan with time to spare).
    `node_tangent_mps` (per node): place the envelope-at-node-speed cuts there; None leaves
    them out. `window_tangent_mps` (per node): hold every earliest time at a timing point or a
    stop by the node speeds' own time, linearised there (§2.2); None holds it by τ alone.
    `loaded` (per segment): the segments that carry the force-limit rows (`solver.screening`);
    None: every segment.
    """

    mesh: Mesh
    train: TrainModel
    boundary: Boundary
    adhesion: AdhesionSetup | None = None
    speed_tangent_mps: np.ndarray | None = None
    node_tangent_mps: np.ndarray | None = None
    window_tangent_mps: np.ndarray | None = None
    halts: tuple[Halt, ...] = ()
    windows: tuple[Window, ...] = ()
    loaded: np.ndarray | None = None

    @cached_property
    def derived(self) -> dict[str, Any]:
        """What a term derives from this data for its rows and reads again after the solve (its
        settling test), kept so that it is derived once; a replaced copy starts empty."""
        return {}

    @property
    def fixed_speeds_mps(self) -> dict[int, float]:
        """Nodes whose speed is data: both ends and every stop (at rest)."""
        fixed = {0: self.boundary.start_speed_mps, self.mesh.n: self.boundary.end_speed_mps}
        fixed.update({h.node: 0.0 for h in self.halts})
        return fixed

    @property
    def free_nodes(self) -> np.ndarray:
        """Nodes whose speed the program chooses, in order."""
        fixed = self.fixed_speeds_mps
        return np.array([j for j in range(self.mesh.n + 1) if j not in fixed], int)

    @property
    def speed_cap_mps(self) -> np.ndarray:
        """`speed_cap_mps` of this program's mesh, train and limits."""
        return speed_cap_mps(self.mesh, self.train, self.boundary.soft_speed_limits)

    @property
    def minimum_time(self) -> bool:
        """The program minimises the running time instead of the energy."""
        return self.boundary.running_time_s is None and self.boundary.horizon is None
