"""A solved program's variables in SI units, read back the same way from either backend."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from solver.scales import E0, F0, T0, V0


@dataclass(frozen=True)
class Solution:
    """A solved plan in SI units, straight from the solver's variables."""

    b: np.ndarray
    u: np.ndarray
    tau: np.ndarray
    motor_force_n: np.ndarray
    adhesion_force_n: np.ndarray
    mechanical_brake_force_n: np.ndarray
    energy_j: np.ndarray
    creep_model_mps: np.ndarray
    status: str
    objective: float
    iterations: int
    solve_s: float
    compile_s: float
    extras: dict[str, np.ndarray] = field(default_factory=dict)
    dwell_s: np.ndarray = field(default_factory=lambda: np.zeros(0))
    """Time standing at each intermediate stop of the program (s)."""
    time_price_j_per_s: float | None = None
    """The running time's multiplier: energy one more second would save (J/s); None without
    a running-time row."""
    refined: bool = False
    """Solved with iterative refinement (no re-solve with it can do better)."""
    crossed: np.ndarray = field(default_factory=lambda: np.zeros(0, int))
    """Segments whose force-limit rows, set aside, the plan crosses (`solver.screening`)."""

    @property
    def total_time_s(self) -> float:
        """The program's time: running plus dwell (s)."""
        return float(self.tau.sum() + self.dwell_s.sum())

    @property
    def speed_mps(self) -> np.ndarray:
        """Node speeds √b (m/s)."""
        return np.sqrt(np.maximum(self.b, 0.0))

    def segment_time_s(self, segment_m: np.ndarray) -> np.ndarray:
        """Exact time per segment for uniform acceleration, 2 D / (v_{i-1} + v_i) (s)."""
        v = self.speed_mps
        return 2 * segment_m / np.maximum(v[:-1] + v[1:], 1e-9)

    def node_time_s(self, segment_m: np.ndarray, halts: tuple[int, ...] = ()) -> np.ndarray:
        """Time at each node from the program's start, dwell at the `halts` nodes included: the
        arrival time at a stop (s)."""
        dt = self.segment_time_s(segment_m)
        after = np.zeros(len(dt))
        for node, dwell in zip(halts, self.dwell_s, strict=True):
            after[node] += dwell
        return np.r_[0.0, np.cumsum(dt + after)]

    def accel_mps2(self, segment_m: np.ndarray) -> np.ndarray:
        """Uniform acceleration per segment, (v_i² − v_{i-1}²) / 2 D (m/s²)."""
        return np.diff(self.b) / (2 * segment_m)

    @property
    def rms_speed_mps(self) -> np.ndarray:
        """√b̄ per segment: the speed at which the adhesion limit holds (m/s)."""
        return np.sqrt(np.maximum((self.b[:-1] + self.b[1:]) / 2, 0.0))


EXTRAS = ("omega", "beta_omega", "loss")
"""Scaled variables kept as they are for the relaxation checks."""


def solution_from_values(
    values: dict[str, np.ndarray],
    *,
    status: str,
    objective: float,
    iterations: int,
    solve_s: float,
    compile_s: float,
    duals: dict[str, np.ndarray] | None = None,
    refined: bool = False,
    crossed: np.ndarray | None = None,
) -> Solution:
    """A `Solution` in SI units from the scaled variable values (and the named rows'
    multipliers) of either backend."""
    time_dual = (duals or {}).get("running_time")
    fm = values["fm"] * F0
    return Solution(
        b=values["b"] * V0**2,
        u=values["u"] * V0,
        tau=values["tau"] * T0,
        motor_force_n=fm,
        adhesion_force_n=values["rail"] * F0,
        mechanical_brake_force_n=values["fmec"] * F0,
        energy_j=values["e"] * E0,
        creep_model_mps=values["vs"] if "vs" in values else np.zeros_like(fm),
        status=status,
        objective=objective,
        iterations=iterations,
        solve_s=solve_s,
        compile_s=compile_s,
        extras={k: values[k] for k in EXTRAS if k in values},
        dwell_s=values["dwell"] * T0 if "dwell" in values else np.zeros(0),
        time_price_j_per_s=None if time_dual is None else float(time_dual[0]) * E0 / T0,
        refined=refined,
        crossed=np.zeros(0, int) if crossed is None else crossed,
    )
