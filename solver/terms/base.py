"""What a term is: its rows written once against a backend's algebra, and its check.

A term's `rows` use only the operations of `Backend` (sums and differences of expressions and
arrays, scalar products, `bk.mul` for elementwise coefficients, row selection), so the direct
Clarabel assembly and the cvxpy backend read the same code. A term's `checks` recompute what the
rows promise from the returned speeds, times and forces (SI), never from the rows' own formula.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property
from typing import Any, ClassVar, Protocol

import numpy as np

from schemas.plan import Check
from solver.mesh import Mesh
from solver.problem import ProgramData
from solver.solution import Solution

Expr = Any
"""A backend's vector expression: `solver.conic.Affine` or a cvxpy expression."""


class Backend(Protocol):
    """The algebra a term writes its rows in; the backend counts rows per term."""

    term: str
    """Name of the term whose rows are being added."""

    def var(self, m: int, name: str) -> Expr:
        """m new variables."""

    def const(self, values: np.ndarray | float, m: int | None = None) -> Expr:
        """A constant vector."""

    def hstack(self, parts: list[Expr]) -> Expr:
        """Concatenate expressions."""

    def mul(self, coef: np.ndarray | float, x: Expr) -> Expr:
        """Elementwise coef · x."""

    def sum(self, x: Expr) -> Expr:
        """The sum of all entries, as one entry."""

    def le(self, expr: Expr, dual: str | None = None) -> None:
        """expr ≤ 0, every entry; `dual` names the rows whose multipliers are read back (≥ 0:
        the objective's decrease per unit the rows are relaxed)."""

    def set_aside(self, expr: Expr, segment: np.ndarray) -> None:
        """expr ≤ 0, every entry, left out of the program: after the solve the backend reports
        the segments (`segment`, one per entry) whose rows the plan crosses."""

    def eq(self, expr: Expr) -> None:
        """expr = 0, every entry."""

    def soc(self, t: Expr, x: Expr, y: Expr) -> None:
        """‖(x_r, y_r)‖ ≤ t_r for every entry r."""

    def add_objective(self, expr: Expr) -> None:
        """Add a one-entry expression to the minimised objective."""


def force_limit(bk: Backend, data: ProgramData, expr: Expr, segment: np.ndarray) -> None:
    """expr ≤ 0, one row per entry on its `segment`: in the program on the segments that carry
    the force-limit rows (`ProgramData.loaded`), set aside on the others."""
    keep = None if data.loaded is None else data.loaded[segment]
    if keep is None or keep.all():
        bk.le(expr)
        return
    if keep.any():
        bk.le(expr[np.flatnonzero(keep)])
    aside = np.flatnonzero(~keep)
    bk.set_aside(expr[aside], segment[aside])


def square_le(bk: Backend, x: Expr, y: Expr) -> None:
    """x² ≤ y entrywise, as ‖(2x, y − 1)‖ ≤ y + 1."""
    bk.soc(y + 1.0, 2.0 * x, y - 1.0)


class Handles(dict[str, Expr]):
    """The program's named expressions, shared between terms and read back after the solve."""

    def __getattr__(self, name: str) -> Expr:
        try:
            return self[name]
        except KeyError:
            raise AttributeError(name) from None


def check(name: str, value: float, limit: float, detail: str, enforced: bool = True) -> Check:
    """A check result: passed when value ≤ limit."""
    return Check(
        name=name,
        value=float(value),
        limit=float(limit),
        passed=bool(value <= limit),
        enforced=enforced,
        detail=detail,
    )


@dataclass(frozen=True)
class CheckContext:
    """A returned plan and what it was asked to satisfy; derived kinematics from √b alone.

    `mesh` carries the limits the plan is held to: the request's, even where a hardest-braking
    plan was solved under raised ones.
    """

    data: ProgramData
    mesh: Mesh
    sol: Solution
    loss_j: np.ndarray
    """The creep loss per segment the model charged (J)."""
    safety_factor: float
    """k of the adhesion limit the plan is held to (reported for conventional plans too)."""

    @cached_property
    def speed_mps(self) -> np.ndarray:
        """Node speeds √b (N + 1)."""
        return self.sol.speed_mps

    @cached_property
    def segment_time_s(self) -> np.ndarray:
        """Time per segment from the node speeds (N)."""
        return self.sol.segment_time_s(self.mesh.segment_m)

    @cached_property
    def accel_mps2(self) -> np.ndarray:
        """Uniform acceleration per segment (N)."""
        return self.sol.accel_mps2(self.mesh.segment_m)


class Term:
    """One constraint family of docs/model.md: its rows and the check of what they promise."""

    name: ClassVar[str]
    section: ClassVar[str]
    """Where docs/model.md states it."""

    def applies(self, data: ProgramData) -> bool:
        """Whether this program has the term at all."""
        return True

    def rows(self, data: ProgramData, x: Handles, bk: Backend) -> None:
        """Add the term's variables (to `x`), rows and objective part."""
        raise NotImplementedError

    def checks(self, ctx: CheckContext) -> list[Check]:
        """The a-posteriori checks, from the returned numbers."""
        return []
