"""Train physics derived from a `TrainSpec`: masses, resistance and the motor force envelopes."""

from __future__ import annotations

import threading
from collections.abc import Callable
from dataclasses import dataclass
from functools import cached_property
from typing import TYPE_CHECKING, Any, TypeVar

import numpy as np

from schemas.train import CurvePoint, TrainSpec

if TYPE_CHECKING:
    from casadi import SX

G = 9.81
"""Gravitational acceleration (m/s²)."""

Number = TypeVar("Number", float, np.ndarray, "SX")
"""The number type of a law written in plain arithmetic: a float, a numpy array or a casadi
expression."""
Vector = TypeVar("Vector", np.ndarray, "SX")
"""Per-segment values: a numpy array or a casadi column vector."""


ON_GRID_STEP_MPS = 0.01
ON_GRID_MAX_MPS = 200.0
"""Where the envelope's branches are sorted out once a train (m/s): speeds above do not occur."""


@dataclass(frozen=True)
class Envelope:
    """`F <= min_k(slope_k v + intercept_k, a_j / v + c_j)` (N, v in m/s), concave lines."""

    slopes: np.ndarray
    intercepts: np.ndarray
    hyperbola_a: np.ndarray
    hyperbola_c: np.ndarray

    def limit(self, v_mps: np.ndarray | float) -> np.ndarray:
        """Largest force (N) at speed v (m/s)."""
        v = np.atleast_1d(np.asarray(v_mps, float))
        lines = self.slopes[:, None] * v[None, :] + self.intercepts[:, None]
        out = lines.min(axis=0)
        if len(self.hyperbola_a):
            with np.errstate(divide="ignore"):
                hyp = self.hyperbola_a[:, None] / np.maximum(v[None, :], 1e-9)
            out = np.minimum(out, (hyp + self.hyperbola_c[:, None]).min(axis=0))
        return np.maximum(out, 0.0)

    @cached_property
    def hyperbola_onset_mps(self) -> np.ndarray:
        """Per hyperbola, the lowest speed (m/s) at which it is the envelope (inf where it never
        is, or where an earlier branch is the same)."""
        runs = self._on_runs[len(self.slopes) :]
        return np.array([r[0, 0] + ON_GRID_STEP_MPS if len(r) else np.inf for r in runs])

    @cached_property
    def _on_runs(self) -> list[np.ndarray]:
        """Per branch (lines, then hyperbolas), the speed ranges (m/s) where it is the envelope,
        as (start, end) rows, on a 0.01 m/s grid to `ON_GRID_MAX_MPS` and widened by a step; none
        for a branch identical to an earlier one."""
        v = np.maximum(np.arange(0.0, ON_GRID_MAX_MPS + ON_GRID_STEP_MPS, ON_GRID_STEP_MPS), 1e-3)
        lines = self.slopes[:, None] * v[None, :] + self.intercepts[:, None]
        hyp = self.hyperbola_a[:, None] / v[None, :] + self.hyperbola_c[:, None]
        branches = np.concatenate([lines, hyp])
        on = branches <= branches.min(axis=0)[None, :] * (1 + 1e-9) + 1e-6
        _, first = np.unique(
            np.c_[np.r_[self.slopes, -self.hyperbola_a], np.r_[self.intercepts, self.hyperbola_c]],
            axis=0,
            return_index=True,
        )
        runs = []
        for k, row in enumerate(on):
            edges = np.diff(np.r_[0, row.astype(int), 0]) if k in first else np.zeros(1)
            start, end = np.flatnonzero(edges == 1), np.flatnonzero(edges == -1) - 1
            runs.append(np.c_[v[start] - ON_GRID_STEP_MPS, v[end] + ON_GRID_STEP_MPS])
        return runs

    def binding_between(
        self, lo_mps: np.ndarray, hi_mps: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """Which branches are the envelope somewhere in [lo, hi] (per entry): (line, hyperbola)
        masks of shape (branches, entries)."""
        lo, hi = np.asarray(lo_mps, float), np.asarray(hi_mps, float)
        binds = np.array(
            [
                ((runs[:, :1] <= hi[None, :]) & (runs[:, 1:] >= lo[None, :])).any(axis=0)
                for runs in self._on_runs
            ]
        ).reshape(len(self._on_runs), len(lo))
        n_lines = len(self.slopes)
        return binds[:n_lines], binds[n_lines:]

    def binding(self, v_max_mps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Which branches can bind on a segment whose speed stays in [0, v_max] (line, hyperbola).

        Returns boolean masks of shape (branches, segments); a branch that lies above the others
        everywhere on the segment's speed range adds only rows to the problem.
        """
        v_max = np.asarray(v_max_mps, float)
        return self.binding_between(np.zeros_like(v_max), v_max)


def _envelope(
    max_force_n: float,
    max_power_w: float,
    curve: list[CurvePoint] | None,
    hyperbolas: list[tuple[float, float]],
) -> Envelope:
    slopes, intercepts = [0.0], [max_force_n]
    if curve:
        v = np.array([p.speed_mps for p in curve])
        f = np.array([p.force_n for p in curve])
        k = np.diff(f) / np.diff(v)
        slopes += list(k)
        intercepts += list(f[:-1] - k * v[:-1])
    a = [max_power_w] + [h[0] for h in hyperbolas]
    c = [0.0] + [h[1] for h in hyperbolas]
    return Envelope(np.array(slopes), np.array(intercepts), np.array(a), np.array(c))


MODELS_KEPT = 32
"""Train models a process keeps, by spec (the oldest goes first)."""
_MODELS: dict[str, TrainModel] = {}
_MODELS_LOCK = threading.Lock()


@dataclass(frozen=True)
class TrainModel:
    """The numbers the models need, SI units."""

    spec: TrainSpec
    mass_kg: float
    effective_mass_kg: float
    """M (1 + ρ): mass plus rotating mass, for the conventional model (kg)."""
    powered_mass_kg: float
    """W: mass on the powered axles (kg)."""
    wheel_inertia_kg_m2: float
    wheel_radius_m: float
    gear_ratio: float
    max_speed_mps: float
    traction: Envelope
    regen: Envelope

    @classmethod
    def from_spec(cls, spec: TrainSpec) -> TrainModel:
        """The model numbers of a wire `TrainSpec`: one model per distinct spec in a process
        (its envelopes keep what they derived, such as branch onsets and masks, across plans)."""
        key = spec.model_dump_json()
        with _MODELS_LOCK:  # the service's thread-mode solvers share it
            model = _MODELS.get(key)
            if model is None:
                if len(_MODELS) >= MODELS_KEPT:
                    _MODELS.pop(next(iter(_MODELS)))
                model = _MODELS[key] = cls._derive(spec)
        return model

    @classmethod
    def _derive(cls, spec: TrainSpec) -> TrainModel:
        return cls(
            spec=spec,
            mass_kg=spec.mass_kg,
            effective_mass_kg=spec.mass_kg * (1 + spec.rotating_mass_factor),
            powered_mass_kg=spec.mass_kg * spec.powered_axle_share,
            wheel_inertia_kg_m2=spec.effective_wheel_inertia_kg_m2,
            wheel_radius_m=spec.wheel_radius_m,
            gear_ratio=spec.gear_ratio,
            max_speed_mps=spec.max_speed_kmh / 3.6,
            traction=_envelope(
                spec.max_traction_force_n,
                spec.max_traction_power_w,
                spec.traction_curve,
                [(h.power_w, h.offset_n) for h in spec.traction_hyperbolas],
            ),
            regen=_envelope(
                spec.max_regen_force_n,
                spec.max_regen_power_w,
                spec.regen_curve,
                [(h.power_w, h.offset_n) for h in spec.regen_hyperbolas],
            ),
        )

    @property
    def wheel_mass_equivalent_kg(self) -> float:
        """J_w / R_w²: the wheelset inertia as a mass at the rim (kg)."""
        return self.wheel_inertia_kg_m2 / self.wheel_radius_m**2

    def davis_law(self) -> Callable[..., Any]:
        """Davis running resistance (v, v² = None) ↦ A + B v + C v² (N; v in m/s, v² in m²/s²).

        Written once in plain arithmetic over floats, numpy arrays or casadi expressions; a closure
        over plain floats, cheap enough for a time step. v² defaults to v·v; a caller may pass the
        mean of v² over a segment instead.
        """
        s = self.spec
        a, b, c = s.davis_a_n, s.davis_b_n_per_mps, s.davis_c_n_per_mps2

        def davis(v: Any, v2: Any = None) -> Any:
            return a + b * v + c * (v * v if v2 is None else v2)

        return davis

    def davis_n(self, v_mps: Number, v2_mps2: Number | None = None) -> Number:
        """Davis running resistance A + B v + C v² (N), see `davis_law`; `v2`: the mean of v²."""
        return self.davis_law()(v_mps, v2_mps2)

    def gravity_n(self, gradient_permille: np.ndarray) -> np.ndarray:
        """Gradient resistance M g i / 1000 (N, + uphill)."""
        return self.mass_kg * G * gradient_permille / 1000.0

    def electric_energy_j(self, shaft_work_j: np.ndarray | float) -> np.ndarray:
        """Net electric energy of motor shaft work W (J): W/η_tr drawn, or η_rb W (< 0) fed back."""
        s = self.spec
        work = np.asarray(shaft_work_j, float)
        return np.maximum(work / s.traction_efficiency, s.regen_efficiency * work)
