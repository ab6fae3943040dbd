"""Run Clarabel on a built problem and map every solver status to an outcome."""

from __future__ import annotations

import time
import warnings

import cvxpy as cp

from solver.errors import NumericalSolverError, SolverTimeLimitError
from solver.models import Built, Solution, extract
from solver.socp import DirectProblem, read_solution, settings

PLAN_STATUSES = {cp.OPTIMAL: "optimal", cp.OPTIMAL_INACCURATE: "optimal_inaccurate"}
"""cvxpy statuses that yield a plan (the inaccurate one is flagged and still checked)."""
INFEASIBLE_STATUSES = {cp.INFEASIBLE, cp.INFEASIBLE_INACCURATE}

DEFAULT_TIME_LIMIT_S = 30.0


class Infeasible(Exception):
    """The problem has no feasible point (the caller says why, for the user)."""


def solve(built: Built, *, time_limit_s: float = DEFAULT_TIME_LIMIT_S) -> Solution:
    """Solve with Clarabel; a plan only for optimal / optimal_inaccurate.

    Raises `Infeasible`, `SolverTimeLimitError` or `NumericalSolverError` otherwise.
    """
    started = time.perf_counter()
    try:
        with warnings.catch_warnings():
            # cvxpy warns when a solution is inaccurate; the status carries that already.
            warnings.simplefilter("ignore", UserWarning)
            built.problem.solve(
                solver=cp.CLARABEL,
                ignore_dpp=True,
                time_limit=time_limit_s,
                max_iter=200,
                # Energies to 1e-6 relative are far below what the model's physics can claim.
                tol_gap_abs=1e-6,
                tol_gap_rel=1e-6,
                tol_feas=1e-7,
            )
    except cp.SolverError as exc:
        raise NumericalSolverError(f"Clarabel failed: {exc}") from exc
    status = built.problem.status
    if status in PLAN_STATUSES:
        return extract(built, PLAN_STATUSES[status])
    if status in INFEASIBLE_STATUSES:
        raise Infeasible(status)
    if status == cp.USER_LIMIT:
        elapsed = time.perf_counter() - started
        if elapsed >= 0.9 * time_limit_s:
            raise SolverTimeLimitError(
                f"the solver hit its time limit of {time_limit_s:g} s: use fewer segments"
            )
        raise NumericalSolverError("the solver hit its iteration limit without converging")
    raise NumericalSolverError(f"the solver returned status {status!r}")


CLARABEL_PLAN = {"Solved": "optimal", "AlmostSolved": "optimal_inaccurate"}
"""Clarabel statuses that yield a plan; every other status has its own outcome below."""
CLARABEL_INFEASIBLE = {"PrimalInfeasible", "AlmostPrimalInfeasible"}


def solve_direct(problem: DirectProblem, *, time_limit_s: float = DEFAULT_TIME_LIMIT_S) -> Solution:
    """Solve a directly assembled program with Clarabel; same outcomes as `solve`."""
    result = problem.program.solve(settings(time_limit_s))
    if result.status in CLARABEL_PLAN:
        return read_solution(problem, result, CLARABEL_PLAN[result.status])
    if result.status in CLARABEL_INFEASIBLE:
        raise Infeasible(result.status)
    if result.status == "MaxTime":
        raise SolverTimeLimitError(
            f"the solver hit its time limit of {time_limit_s:g} s: use fewer segments"
        )
    if result.status == "MaxIterations":
        raise NumericalSolverError("the solver hit its iteration limit without converging")
    raise NumericalSolverError(f"the solver stopped with status {result.status}")
