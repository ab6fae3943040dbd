"""The production backend: the terms assembled straight into Clarabel's matrices.

`solver.conic` builds a program at N ≈ 1 000 in a few milliseconds, where cvxpy's compile costs
about a third of Clarabel's own solve time.
"""

from __future__ import annotations

import time
from dataclasses import replace

import clarabel
import numpy as np

from solver.backends.base import Outcome, RawResult, TermLedger, crossed_segments
from solver.conic import Affine, ConicProgram, SolverReuse, hstack
from solver.terms.base import Handles

CLARABEL_OUTCOMES = {
    "Solved": Outcome.plan,
    "AlmostSolved": Outcome.plan_inaccurate,
    "PrimalInfeasible": Outcome.infeasible,
    "AlmostPrimalInfeasible": Outcome.infeasible,
    "MaxTime": Outcome.time_limit,
    "MaxIterations": Outcome.iteration_limit,
}
"""Clarabel statuses with an outcome of their own; any other is `failed`."""


def clarabel_settings(time_limit_s: float, refine: bool = False) -> clarabel.DefaultSettings:
    """Clarabel settings: energies to 1e-6 relative, far below what the physics can claim.

    Iterative refinement of the KKT solves is off unless `refine`: on these programs it is
    about a third of each iteration and changes neither the iterations nor the optimum. Presolve
    is off: it only drops infinite bounds, which these programs do not have.
    """
    s = clarabel.DefaultSettings()
    s.iterative_refinement_enable = refine
    s.presolve_enable = False  # its reductions depend on the data: no structure reuse with it
    s.input_sparse_dropzeros = False
    s.verbose = False
    s.time_limit = time_limit_s
    s.max_iter = 200
    s.tol_gap_abs = 1e-6
    s.tol_gap_rel = 1e-6
    s.tol_feas = 1e-7
    return s


class DirectBackend(TermLedger):
    """Terms' rows as sparse affine expressions of a `ConicProgram`."""

    name = "direct"

    def __init__(self) -> None:
        self.program = ConicProgram()
        super().__init__()
        self._objective = Affine.constant(0.0, 1)
        self._aside: list[tuple[Affine, np.ndarray]] = []

    def var(self, m: int, name: str) -> Affine:
        return self.program.var(m)

    def const(self, values: np.ndarray | float, m: int | None = None) -> Affine:
        return Affine.constant(values, m)

    def hstack(self, parts: list[Affine]) -> Affine:
        return hstack(parts)

    def mul(self, coef: np.ndarray | float, x: Affine) -> Affine:
        return x * coef

    def sum(self, x: Affine) -> Affine:
        return x.sum()

    def le(self, expr: Affine, dual: str | None = None) -> None:
        self.program.le(expr, dual)
        self.count(expr.m)

    def set_aside(self, expr: Affine, segment: np.ndarray) -> None:
        self._aside.append((expr, segment))
        self.count_aside(expr.m)

    def eq(self, expr: Affine) -> None:
        self.program.eq(expr)
        self.count(expr.m)

    def soc(self, t: Affine, x: Affine, y: Affine) -> None:
        self.program.soc(t, x, y)
        self.count(t.m)

    def add_objective(self, expr: Affine) -> None:
        self._objective = self._objective + expr

    def solve(
        self,
        handles: Handles,
        time_limit_s: float,
        reuse: SolverReuse | None = None,
        refine: bool = False,
    ) -> RawResult:
        """Solve with Clarabel (reusing `reuse`'s solver where the structure repeats), again
        with iterative refinement if the first answer is not `Solved` (or with it from the
        start, `refine`), keeping the first where the second has no outcome of its own; the
        wall time covers setup and solve (both, if two)."""
        self.program.minimize(self._objective)
        started = time.perf_counter()
        result = self.program.solve(
            clarabel_settings(time_limit_s, refine), None if refine else reuse
        )
        refined = refine
        if result.status != "Solved" and not refine:
            left = time_limit_s - (time.perf_counter() - started)
            if left > 0:
                again = self.program.solve(clarabel_settings(left, refine=True))
                refined = True
                # A retry that stops short (insufficient progress) says less than a first
                # answer with a meaning of its own, such as an infeasibility certificate.
                if again.status in CLARABEL_OUTCOMES or result.status not in CLARABEL_OUTCOMES:
                    result = again
            result = replace(result, solve_s=time.perf_counter() - started)
        outcome = CLARABEL_OUTCOMES.get(result.status, Outcome.failed)
        values, duals, crossed = {}, {}, np.zeros(0, int)
        if outcome in (Outcome.plan, Outcome.plan_inaccurate):
            values = {k: h.value(result.x) for k, h in handles.items()}
            duals = result.duals
            crossed = crossed_segments([(e.value(result.x), seg) for e, seg in self._aside])
        return RawResult(
            outcome=outcome,
            status=result.status,
            values=values,
            duals=duals,
            refined=refined,
            objective=result.objective,
            iterations=result.iterations,
            solve_s=result.solve_s,
            crossed=crossed,
        )
