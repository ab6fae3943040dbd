"""Tightened McCormick bounds for μ = ψ·γ from the train and rail mode alone (docs/model.md §3).

The per-mode box depends only on the train, the rail condition and the safety factor, so it is
computed once and cached: a plan or re-plan in a cached mode needs no pre-optimisation. The cache
is deterministic (a restarted service computes the same box) and counts its hits and misses.
"""

from __future__ import annotations

import hashlib
import threading
from dataclasses import dataclass

from schemas.line import RailCondition
from schemas.train import TrainSpec
from solver.adhesion import creep_curve, psi
from solver.train import G, TrainModel

STEEPEST_GRADIENT_PERMILLE = 100.0
"""The steepest gradient a request may carry: bounds the wheelset's inertial margin."""


@dataclass(frozen=True)
class ModeBox:
    """McCormick box of a rail mode: ψ ∈ [psi_lower, psi_upper], γ ∈ [gamma_lower, gamma_upper]."""

    condition: RailCondition
    psi_lower: float
    psi_upper: float
    gamma_lower: float
    gamma_upper: float
    gamma_peak: float
    peak_creep_mps: float


def tightened_bounds(train: TrainModel, condition: RailCondition, safety_factor: float) -> ModeBox:
    """The per-mode box: |γ| within the peak and within what the motors can ask of the rail.

    A decelerating wheelset adds its inertia to the rail force, f_ele = F_m + (J_w/R_w²)|a|, so the
    margin uses the hardest deceleration (and, for braking, acceleration) the train can reach.
    """
    s = train.spec
    curve = creep_curve(condition)
    v_max = train.max_speed_mps
    psi_lower = float(psi(v_max))
    steep = G * STEEPEST_GRADIENT_PERMILLE / 1000
    drag_max = float(train.davis_n(v_max))
    decel = (s.max_regen_force_n + s.max_mechanical_brake_force_n + drag_max) / s.mass_kg + steep
    accel = s.max_traction_force_n / s.mass_kg + steep
    if s.max_deceleration_mps2 is not None:
        decel = min(decel, s.max_deceleration_mps2)
    if s.max_acceleration_mps2 is not None:
        accel = min(accel, s.max_acceleration_mps2)
    inertia = train.wheel_mass_equivalent_kg
    grip = safety_factor * psi_lower * train.powered_mass_kg * G
    upper = (s.max_traction_force_n + inertia * decel) / grip
    lower = (s.max_regen_force_n + inertia * accel) / grip
    return ModeBox(
        condition=condition,
        psi_lower=psi_lower,
        psi_upper=1.0,
        gamma_lower=-min(curve.peak, lower),
        gamma_upper=min(curve.peak, upper),
        gamma_peak=curve.peak,
        peak_creep_mps=curve.peak_creep_mps,
    )


def train_key(spec: TrainSpec) -> str:
    """A stable key for a train description (sha256 of its canonical JSON)."""
    return hashlib.sha256(spec.model_dump_json().encode()).hexdigest()[:16]


class BoundsCache:
    """Thread-safe cache of per-mode boxes keyed by (train, condition, safety factor)."""

    def __init__(self) -> None:
        self._boxes: dict[tuple[str, RailCondition, float], ModeBox] = {}
        self._lock = threading.Lock()
        self.hits = 0
        self.misses = 0

    def get(
        self, train: TrainModel, condition: RailCondition, safety_factor: float
    ) -> tuple[ModeBox, bool]:
        """The box for a mode and whether it came from the cache."""
        key = (train_key(train.spec), condition, round(safety_factor, 9))
        with self._lock:
            box = self._boxes.get(key)
            if box is not None:
                self.hits += 1
                return box, True
            self.misses += 1
        box = tightened_bounds(train, condition, safety_factor)
        with self._lock:
            self._boxes[key] = box
        return box, False

    def __len__(self) -> int:
        return len(self._boxes)


DEFAULT_CACHE = BoundsCache()
"""The process-wide cache the planner uses unless given another."""
