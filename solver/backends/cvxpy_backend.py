"""The cvxpy backend: the same terms written as cvxpy expressions, for any installed conic solver
that takes second-order cones (Clarabel by default; ECOS, SCS, MOSEK, GUROBI … where installed).

Imported only when a request asks for it: cvxpy takes about a second to import.
"""

from __future__ import annotations

import time
import warnings
from typing import Any

import cvxpy as cp
import numpy as np
from cvxpy.constraints import SOC
from cvxpy.reductions.solvers.defines import SOLVER_MAP_CONIC

from solver.backends.base import Outcome, RawResult, TermLedger, crossed_segments
from solver.errors import DataError
from solver.terms.base import Handles

CVXPY_OUTCOMES = {
    cp.OPTIMAL: Outcome.plan,
    cp.OPTIMAL_INACCURATE: Outcome.plan_inaccurate,
    cp.INFEASIBLE: Outcome.infeasible,
    cp.INFEASIBLE_INACCURATE: Outcome.infeasible,
}
CLARABEL_OPTIONS = {"max_iter": 200, "tol_gap_abs": 1e-6, "tol_gap_rel": 1e-6, "tol_feas": 1e-7}
"""The direct backend's Clarabel settings; other solvers run with their own defaults."""


def socp_solvers() -> list[str]:
    """Installed solvers that cvxpy can hand a second-order cone program."""
    return sorted(
        s
        for s in cp.installed_solvers()
        if s in SOLVER_MAP_CONIC and SOC in SOLVER_MAP_CONIC[s].SUPPORTED_CONSTRAINTS
    )


class CvxpyBackend(TermLedger):
    """Terms' rows as cvxpy constraints; `solver` is a cvxpy solver name."""

    name = "cvxpy"

    def __init__(self, solver: str = "CLARABEL") -> None:
        available = socp_solvers()
        if solver not in available:
            raise DataError(
                f"cvxpy solver {solver!r} is not installed or takes no second-order cones: "
                f"use one of {', '.join(available)}",
                field="options.cvxpy_solver",
            )
        self.solver = solver
        super().__init__()
        self.constraints: list[cp.Constraint] = []
        self._named: dict[str, cp.Constraint] = {}
        self._objective: Any = 0.0
        self._aside: list[tuple[Any, np.ndarray]] = []

    def var(self, m: int, name: str) -> cp.Variable:
        return cp.Variable(m, name=name)

    def const(self, values: np.ndarray | float, m: int | None = None) -> np.ndarray:
        return np.broadcast_to(np.asarray(values, float), (m,) if m else np.shape(values)).copy()

    def hstack(self, parts: list[Any]) -> Any:
        return cp.hstack(parts)

    def mul(self, coef: np.ndarray | float, x: Any) -> Any:
        return cp.multiply(coef, x)

    def sum(self, x: Any) -> Any:
        return cp.sum(x)

    def le(self, expr: Any, dual: str | None = None) -> None:
        self.constraints.append(expr <= 0)
        if dual is not None:
            self._named[dual] = self.constraints[-1]
        self.count(expr.size)

    def set_aside(self, expr: Any, segment: np.ndarray) -> None:
        self._aside.append((expr, segment))
        self.count_aside(expr.size)

    def eq(self, expr: Any) -> None:
        self.constraints.append(expr == 0)
        self.count(expr.size)

    def soc(self, t: Any, x: Any, y: Any) -> None:
        self.constraints.append(cp.SOC(t, cp.vstack([x, y]), axis=0))
        self.count(t.size)

    def add_objective(self, expr: Any) -> None:
        self._objective = self._objective + expr

    def solve(
        self, handles: Handles, time_limit_s: float, reuse: object = None, refine: bool = False
    ) -> RawResult:
        """Compile (without DPP: tens of ms instead of seconds) and solve (`reuse` and `refine`
        are the direct backend's: cvxpy compiles anew, its solver keeps its own settings)."""
        problem = cp.Problem(cp.Minimize(self._objective), self.constraints)
        options: dict[str, Any] = {}
        if self.solver == "CLARABEL":
            options = {**CLARABEL_OPTIONS, "time_limit": time_limit_s}
        started = time.perf_counter()
        try:
            with warnings.catch_warnings():
                # cvxpy warns when a solution is inaccurate; the status carries that already.
                warnings.simplefilter("ignore", UserWarning)
                problem.solve(solver=self.solver, ignore_dpp=True, **options)
        except cp.SolverError as exc:
            return RawResult(Outcome.failed, f"{self.solver}: {exc}", {}, np.nan, 0, 0.0)
        elapsed = time.perf_counter() - started
        outcome = CVXPY_OUTCOMES.get(problem.status, Outcome.failed)
        if problem.status == cp.USER_LIMIT:
            timed_out = elapsed >= 0.9 * time_limit_s
            outcome = Outcome.time_limit if timed_out else Outcome.iteration_limit
        values, duals, crossed = {}, {}, np.zeros(0, int)
        if outcome in (Outcome.plan, Outcome.plan_inaccurate):
            crossed = crossed_segments(
                [(np.asarray(e.value, float), seg) for e, seg in self._aside]
            )
            values = {
                k: np.asarray(h.value if hasattr(h, "value") else h, float)
                for k, h in handles.items()
            }
            duals = {
                k: np.atleast_1d(np.asarray(c.dual_value, float)) for k, c in self._named.items()
            }
        stats = problem.solver_stats
        return RawResult(
            outcome=outcome,
            status=str(problem.status),
            values=values,
            duals=duals,
            objective=float(problem.value) if values else np.nan,
            iterations=int(stats.num_iters or 0) if stats else 0,
            solve_s=float(stats.solve_time or 0.0) if stats else 0.0,
            compile_s=float(problem.compilation_time or 0.0),
            refined=True,
            crossed=crossed,
        )
