"""Build a program on a backend, solve it, and map the outcome: a plan or an error."""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

from solver.backends.base import Outcome
from solver.backends.direct import DirectBackend
from solver.conic import SolverReuse
from solver.errors import NumericalSolverError, SolverTimeLimitError
from solver.problem import ProgramData
from solver.program import assemble
from solver.solution import Solution, solution_from_values
from solver.terms.base import Handles

DEFAULT_TIME_LIMIT_S = 30.0


class Infeasible(Exception):
    """The problem has no feasible point (the caller says why, for the user)."""


@dataclass(frozen=True)
class BackendChoice:
    """`direct` (production) or `cvxpy` with one of its conic solvers."""

    name: str = "direct"
    cvxpy_solver: str = "CLARABEL"

    def make(self) -> Any:
        """A fresh backend; cvxpy is imported only here, only when asked for."""
        if self.name == "cvxpy":
            from solver.backends.cvxpy_backend import CvxpyBackend

            return CvxpyBackend(self.cvxpy_solver)
        return DirectBackend()


DIRECT = BackendChoice()


@dataclass
class Built:
    """A program assembled on a backend, with its named expressions and its build time (s)."""

    data: ProgramData
    backend: Any
    handles: Handles
    build_s: float


def build(data: ProgramData, choice: BackendChoice = DIRECT) -> Built:
    """Assemble every term that applies to `data` on a new backend."""
    started = time.perf_counter()
    backend = choice.make()
    handles = assemble(data, backend)
    return Built(data, backend, handles, time.perf_counter() - started)


def solve(
    built: Built,
    *,
    time_limit_s: float = DEFAULT_TIME_LIMIT_S,
    reuse: SolverReuse | None = None,
    refine: bool = False,
) -> Solution:
    """Solve (with `reuse`, the direct backend keeps its solver for programs of the same
    structure; `refine`: with iterative refinement from the start); a plan only for the `plan`
    and `plan_inaccurate` outcomes (flagged, still checked).

    Raises `Infeasible`, `SolverTimeLimitError` or `NumericalSolverError` otherwise.
    """
    raw = built.backend.solve(built.handles, time_limit_s, reuse, refine)
    if raw.outcome in (Outcome.plan, Outcome.plan_inaccurate):
        return solution_from_values(
            raw.values,
            status=raw.outcome.value,
            objective=raw.objective,
            iterations=raw.iterations,
            solve_s=raw.solve_s,
            compile_s=raw.compile_s,
            duals=raw.duals,
            refined=raw.refined,
            crossed=raw.crossed,
        )
    if raw.outcome is Outcome.infeasible:
        raise Infeasible(raw.status)
    if raw.outcome is Outcome.time_limit:
        raise SolverTimeLimitError(
            f"the solver hit its time limit of {time_limit_s:g} s: use fewer segments"
        )
    if raw.outcome is Outcome.iteration_limit:
        raise NumericalSolverError("the solver hit its iteration limit without converging")
    raise NumericalSolverError(f"the solver stopped with status {raw.status}")
