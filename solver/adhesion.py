"""Wheel–rail adhesion: the true law μ = ψ(v)·γ(vs) per rail condition and its convex surrogates.

Creep curve (paper eq. 6): γ(vs) = Cc e^(−Ca vs) − Cd e^(−Cb vs) for vs ≥ 0, odd in vs.
Speed decay (paper eq. 8): ψ(v) = (C1 + C2/(C3 + v_kmh)) / (C1 + C2/C3), so ψ(0) = 1.
Rail modes follow the SFERA / EN 15595 categories with Cc = Cd = s (docs/model.md §4).

Each law is written once, in plain arithmetic over a number type chosen by the caller: numpy
arrays for the convex models and their checks, floats for the simulator's Newton iteration and
casadi expressions for the non-convex model.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from functools import cache, cached_property, lru_cache
from types import ModuleType
from typing import Any

import numpy as np

from schemas.line import RailCondition
from solver.train import Number, Vector

PSI_C1, PSI_C2, PSI_C3 = 0.0624, 45.6, 260.0
"""Chinese EMU adhesion–speed law, v in km/h."""
_PSI_NORM = PSI_C1 + PSI_C2 / PSI_C3

CREEP_CA, CREEP_CB = 0.54, 1.2
"""Creep curve decay rates (s/m), shared by all modes."""

PEAK_TOLERANCE = 1e-4
"""Relative excess over the peak γ still read as the peak (the solver's feasibility tolerance on
the scaled rows, well inside the 1e-3 of the adhesion-limit check)."""

CONDITION_SCALE: dict[RailCondition, float] = {
    RailCondition.dry: 1.0,
    RailCondition.dry_medium: 0.75,
    RailCondition.dry_low: 0.55,
    RailCondition.low_adhesion: 0.3,
    RailCondition.very_low_adhesion: 0.18,
    RailCondition.extremely_low_adhesion: 0.1,
}
"""Cc = Cd = s per category."""


@dataclass(frozen=True)
class CreepCurve:
    """γ(vs) = Cc e^(−Ca|vs|) − Cd e^(−Cb|vs|), odd in vs (vs in m/s)."""

    ca: float
    cb: float
    cc: float
    cd: float

    @cached_property
    def peak_creep_mps(self) -> float:
        """vs* where γ peaks: the edge of the stable region (m/s)."""
        return float(np.log(self.cb * self.cd / (self.ca * self.cc)) / (self.cb - self.ca))

    @cached_property
    def peak(self) -> float:
        """γ at its peak (dimensionless)."""
        return float(self.gamma(self.peak_creep_mps))

    @property
    def slope_at_zero(self) -> float:
        """dγ/dvs at vs = 0 (s/m)."""
        return float(self.magnitude_law()(0.0)[1])

    def magnitude_law(self, exp: Callable[[Any], Any] = np.exp) -> Callable[[Any], tuple[Any, Any]]:
        """The law on the creep magnitude: a ↦ (γ(a), dγ/da) for a = |vs| ≥ 0 (m/s; s/m).

        `exp` fixes the number type: numpy.exp for arrays, math.exp for floats (a closure over
        plain floats, cheap enough for a Newton step), casadi.exp for symbolic expressions.
        """
        ca, cb, cc, cd = self.ca, self.cb, self.cc, self.cd

        def law(a: Any) -> tuple[Any, Any]:
            e1 = cc * exp(-ca * a)
            e2 = cd * exp(-cb * a)
            return e1 - e2, cb * e2 - ca * e1

        return law

    def gamma(self, vs_mps: Number, xp: ModuleType = np) -> Number:
        """Creep coefficient γ at creep speed vs (m/s), odd in vs.

        `xp` is the namespace of the number type, with exp, fabs and sign: numpy (the default)
        or casadi, for a symbolic vs.
        """
        vs = np.asarray(vs_mps, float) if xp is np else vs_mps
        return xp.sign(vs) * self.magnitude_law(xp.exp)(xp.fabs(vs))[0]

    def secant_slope(self, vs_mps: np.ndarray | float) -> np.ndarray:
        """γ(vs)/vs, the slope of the chord from the origin (s/m); the tangent slope at vs = 0."""
        vs = np.abs(np.asarray(vs_mps, float))
        safe = np.maximum(vs, 1e-6)
        return np.where(vs > 1e-6, self.gamma(safe) / safe, self.slope_at_zero)

    def fit_slope(self, window_mps: float) -> float:
        """Least-squares p0 of γ ≈ p0·vs over the window [0, window_mps] (s/m)."""
        vs = np.linspace(0.0, window_mps, 201)
        return float(np.dot(vs, self.gamma(vs)) / np.dot(vs, vs))

    @cached_property
    def _branch_table(self) -> tuple[np.ndarray, np.ndarray]:
        """The stable branch sampled at 2¹⁶ + 1 creep speeds: (vs, γ(vs)), γ increasing."""
        vs = np.linspace(0.0, self.peak_creep_mps, 2**16 + 1)
        return vs, self.magnitude_law()(vs)[0]

    def inverse(self, gamma: np.ndarray | float) -> np.ndarray:
        """Creep speed on the stable branch with γ(vs) = gamma (m/s); nan where |gamma| > peak."""
        g = np.asarray(gamma, float)
        target = np.abs(g)
        table_vs, table_gamma = self._branch_table
        # The bracket from the sampled branch (2⁻¹⁶ of it), then Newton steps kept inside it: the
        # curve is increasing and concave there, so they converge to machine precision.
        k = np.clip(np.searchsorted(table_gamma, target), 1, len(table_vs) - 1)
        lo, hi = table_vs[k - 1], table_vs[k]
        vs = np.clip(np.interp(target, table_gamma, table_vs), lo, hi)
        law = self.magnitude_law()
        for _ in range(4):
            value, slope = law(vs)
            vs = np.clip(vs + (target - value) / np.maximum(slope, 1e-12), lo, hi)
        # Within the solver's tolerance of the peak counts as at the peak.
        return np.where(target <= self.peak * (1 + PEAK_TOLERANCE), np.sign(g) * vs, np.nan)


@cache
def creep_curve(condition: RailCondition) -> CreepCurve:
    """The creep curve of a rail condition."""
    s = CONDITION_SCALE[condition]
    return CreepCurve(ca=CREEP_CA, cb=CREEP_CB, cc=s, cd=s)


def psi(v_mps: Number) -> Number:
    """Speed decay ψ(v) of the adhesion coefficient, ψ(0) = 1 (v in m/s).

    Plain arithmetic: a float, a numpy array or a casadi expression, returned as the same type.
    """
    return (PSI_C1 + PSI_C2 / (PSI_C3 + 3.6 * v_mps)) / _PSI_NORM


def psi_tangent_in_b(v0_mps: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Tangent of ψ(√b) in b at b0 = v0²: returns (q0, q1) with ψ ≈ q0 + q1·b.

    ψ(√b) is convex in b, so the tangent is a lower bound everywhere: a conservative limit.
    """
    v0 = np.maximum(np.asarray(v0_mps, float), 1.0)
    dpsi_dv = -3.6 * PSI_C2 / (PSI_C3 + 3.6 * v0) ** 2 / _PSI_NORM
    q1 = dpsi_dv / (2 * v0)
    q0 = psi(v0) - q1 * v0**2
    return q0, q1


def adhesion_coefficient(
    v_mps: Vector,
    vs_mps: Vector,
    conditions: tuple[RailCondition, ...],
    xp: ModuleType = np,
) -> Vector:
    """μ = ψ(v)·γ(vs) per segment, each on its own rail condition (true law, no safety factor).

    `xp` as in `CreepCurve.gamma`: numpy, or casadi for symbolic v and vs (column vectors).
    """
    vs: Any = np.asarray(vs_mps, float) if xp is np else vs_mps
    gamma = 0 * vs
    for cond, mask in mode_masks(conditions).items():
        rows = np.flatnonzero(mask).tolist()
        gamma[rows] = creep_curve(cond).gamma(vs[rows], xp)
    return psi(v_mps) * gamma


def adhesion_coefficient_max(v_mps: Vector, conditions: tuple[RailCondition, ...]) -> Vector:
    """μ_max(v, mode) = ψ(v)·γ_peak per segment (true law, no safety factor).

    Plain arithmetic in v: a numpy array or a casadi column vector.
    """
    peaks = np.empty(len(conditions))
    for cond, mask in mode_masks(conditions).items():
        peaks[mask] = creep_curve(cond).peak
    return psi(v_mps) * peaks


def creep_for_force(
    force_n: np.ndarray,
    v_mps: np.ndarray,
    conditions: tuple[RailCondition, ...],
    axle_weight_n: float,
) -> np.ndarray:
    """Creep speed (m/s) the true law needs to carry `force_n` at `v_mps` (no k); nan = slip."""
    out = np.empty(len(force_n))
    gamma = force_n / (axle_weight_n * psi(v_mps))
    for cond, mask in mode_masks(conditions).items():
        out[mask] = creep_curve(cond).inverse(gamma[mask])
    return out


@lru_cache(maxsize=64)
def mode_masks(conditions: tuple[RailCondition, ...]) -> dict[RailCondition, np.ndarray]:
    """A boolean mask over the segments for each rail condition present (read-only arrays:
    a mesh asks for its masks many times)."""
    index = {c: k for k, c in enumerate(RailCondition)}
    codes = np.fromiter((index[c] for c in conditions), int, len(conditions))
    out = {}
    for c in RailCondition:
        mask = codes == index[c]
        if mask.any():
            mask.flags.writeable = False
            out[c] = mask
    return out
