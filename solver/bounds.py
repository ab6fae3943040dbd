"""Tightened McCormick bounds for μ = ψ·γ per rail mode, and the windows refinement learned
(docs/model.md §3).

The per-mode box depends only on the train, the rail condition and the safety factor, so it is
computed once and cached (about 5 µs; deterministic, so a restarted service computes the same).
What costs solves is the refined windows: each refinement halves the ψ and γ windows around the
plan until the envelope matches the true law (err_max < 1 %). The widths it ended with depend on
the mode and the speed, not on the line, so they are kept per (train, condition, k) and speed
band: a later refined plan, on any line, starts with them and needs one or two solves.
"""

from __future__ import annotations

import hashlib
import threading
from dataclasses import dataclass

import numpy as np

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


GRIP_SHARE = 0.9
"""A segment whose rail force is at least this share of k·μ_max(v)·W·g is at the grip."""
SPEED_BAND_MPS = 10.0
"""Width of the speed bands the learned windows are kept in (m/s)."""
BANDS = 12
"""Speed bands 0–10, 10–20, … m/s; the last takes every speed above."""


def speed_band(speed_mps: np.ndarray) -> np.ndarray:
    """The band index of each speed."""
    return np.clip((np.asarray(speed_mps) // SPEED_BAND_MPS).astype(int), 0, BANDS - 1)


@dataclass(frozen=True)
class LearnedWindows:
    """Half-widths of the ψ and γ windows a converged refinement used, per class of segment
    (0: free, 1: at the grip, where the envelope's error is largest and the windows end
    narrowest) and speed band, shape (2, BANDS); and the solves that refinement took."""

    psi_half: np.ndarray
    gamma_half: np.ndarray
    solves: int

    def at(self, speed_mps: np.ndarray, at_grip: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """The half-widths for segments at these speeds, at the grip or not."""
        band, grip = speed_band(speed_mps), np.asarray(at_grip, int)
        return self.psi_half[grip, band], self.gamma_half[grip, band]

    @classmethod
    def from_segments(
        cls,
        speed_mps: np.ndarray,
        at_grip: np.ndarray,
        psi_half: np.ndarray,
        gamma_half: np.ndarray,
        solves: int,
        before: LearnedWindows | None = None,
    ) -> LearnedWindows:
        """Per class and band the median of the segments' half-widths (the narrowest would be
        too narrow for most lines: their windows bind and widen again). A band without segments
        keeps what was learned `before`, else takes its class's nearest band's; a class without
        any, the other class's."""
        band, grip = speed_band(speed_mps), np.asarray(at_grip, bool)
        every = np.arange(BANDS)
        out_psi, out_gamma = np.full((2, BANDS), np.nan), np.full((2, BANDS), np.nan)
        for cls_, mask in ((0, ~grip), (1, grip)):
            seen = np.unique(band[mask])
            if not len(seen):
                continue
            psi_b = np.array([np.median(psi_half[mask & (band == k)]) for k in seen])
            gamma_b = np.array([np.median(gamma_half[mask & (band == k)]) for k in seen])
            nearest = np.abs(every[:, None] - seen[None, :]).argmin(axis=1)
            out_psi[cls_], out_gamma[cls_] = psi_b[nearest], gamma_b[nearest]
            if before is not None:
                unseen = ~np.isin(every, seen)
                out_psi[cls_, unseen] = before.psi_half[cls_, unseen]
                out_gamma[cls_, unseen] = before.gamma_half[cls_, unseen]
        for cls_ in (0, 1):
            if np.isnan(out_psi[cls_]).all():
                out_psi[cls_], out_gamma[cls_] = out_psi[1 - cls_], out_gamma[1 - cls_]
        return cls(out_psi, out_gamma, solves)


@dataclass
class CacheCounts:
    """Hits and misses of the boxes and the learned windows, and the solves the windows saved."""

    box_hits: int = 0
    box_misses: int = 0
    window_hits: int = 0
    window_misses: int = 0
    solves_saved: int = 0


class BoundsCache:
    """Thread-safe cache of per-mode boxes and learned windows keyed by (train, condition,
    safety factor)."""

    def __init__(self) -> None:
        self._boxes: dict[tuple[str, RailCondition, float], ModeBox] = {}
        self._windows: dict[tuple[str, RailCondition, float], LearnedWindows] = {}
        self._lock = threading.Lock()
        self.counts = CacheCounts()

    @property
    def hits(self) -> int:
        return self.counts.box_hits

    @property
    def misses(self) -> int:
        return self.counts.box_misses

    def windows(
        self, train: TrainModel, condition: RailCondition, safety_factor: float
    ) -> LearnedWindows | None:
        """The windows learned for a mode, or None (counted as a hit or a miss)."""
        key = (train_key(train.spec), condition, round(safety_factor, 9))
        with self._lock:
            found = self._windows.get(key)
            if found is None:
                self.counts.window_misses += 1
            else:
                self.counts.window_hits += 1
            return found

    def learn(
        self,
        train: TrainModel,
        condition: RailCondition,
        safety_factor: float,
        speed_mps: np.ndarray,
        at_grip: np.ndarray,
        psi_half: np.ndarray,
        gamma_half: np.ndarray,
        solves: int,
    ) -> None:
        """Keep the half-widths a converged refinement used on a mode's segments (at their
        speeds, at the grip or not); the solves it took stay those of the first, cold
        refinement."""
        key = (train_key(train.spec), condition, round(safety_factor, 9))
        with self._lock:
            before = self._windows.get(key)
            cold = before.solves if before is not None else solves
            self._windows[key] = LearnedWindows.from_segments(
                speed_mps, at_grip, psi_half, gamma_half, cold, before
            )

    def saved(self, solves: int) -> None:
        """Count solves a warm refinement saved."""
        with self._lock:
            self.counts.solves_saved += solves

    def get(
        self, train: TrainModel, condition: RailCondition, safety_factor: float
    ) -> tuple[ModeBox, bool]:
        """The box for a mode and whether it came from the cache."""
        key = (train_key(train.spec), condition, round(safety_factor, 9))
        with self._lock:
            box = self._boxes.get(key)
            if box is not None:
                self.counts.box_hits += 1
                return box, True
            self.counts.box_misses += 1
        box = tightened_bounds(train, condition, safety_factor)
        with self._lock:
            self._boxes[key] = box
        return box, False

    def __len__(self) -> int:
        return len(self._boxes)


DEFAULT_CACHE = BoundsCache()
"""The process-wide cache the planner uses unless given another."""
