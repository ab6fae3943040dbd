"""Solver jobs as the solver processes run them: a request in, JSON out, known errors as values.

Runs in child processes, so it imports no web framework; results are plain picklable data
(the solver's exceptions carry constructor arguments that do not survive pickling).
"""

from __future__ import annotations

import json
import os
import threading
import time
from dataclasses import dataclass
from enum import StrEnum

from schemas.line import RailCondition
from schemas.plan import PlanRequest, PlanResponse, Timings, WheelsetForm
from schemas.replan import ReplanOptions, RunState
from schemas.train import CRH380AL
from solver.bounds import DEFAULT_CACHE
from solver.errors import DataError, NumericalSolverError, ProgramInfeasible, SolverTimeLimitError
from solver.planner import plan
from solver.replan import replan
from solver.runstate import StandingPlan
from solver.train import TrainModel

WARM_MODES = (RailCondition.dry, RailCondition.low_adhesion)
"""Rail modes whose CRH380AL bounds every solver process puts in its cache when it starts."""
WARM_SAFETY_FACTOR = 0.9
PARENT_CHECK_S = 1.0
"""How often a solver process checks that the service that started it still runs (s)."""
OVERSPEED_WARNING = "cannot brake in time"
"""In the warning of a plan from a state too fast to brake for a limit ahead."""


@dataclass(frozen=True)
class PlanJob:
    """One plan (`state` None) or re-plan (from `state`) to solve."""

    request: PlanRequest
    plan_id: str
    time_limit_s: float
    state: RunState | None = None
    replanned_from: str | None = None
    standing: StandingPlan | None = None
    """The plan a re-plan replaces (its speeds place the adhesion model's tangents)."""
    replan_options: ReplanOptions | None = None


@dataclass(frozen=True)
class Solved:
    """A checked plan, serialised where it was made."""

    plan_id: str
    status: str
    model: str
    timings_ms: Timings
    response_json: str
    request_json: str
    windows_json: str
    segments: int
    bound_cache_hit: bool | None
    """Every rail mode's bounds came from the cache (None: no bounds, conventional model)."""
    window_cache_hit: bool | None = None
    """A refined plan started from learned windows (None: no refinement)."""
    solves_saved: int = 0
    """Solves the learned windows saved (see `AdhesionAccuracy.solves_saved`)."""


class FailureKind(StrEnum):
    """Why a job has no plan (the solver's error classes, or a plan that fails its checks)."""

    infeasible = "infeasible"
    time_limit = "time_limit"
    numerical = "numerical"
    data = "data"
    checks_failed = "checks_failed"


@dataclass(frozen=True)
class Failed:
    """No plan, and why."""

    kind: FailureKind
    message: str
    infeasible_kind: str | None = None
    minimum_running_time_s: float | None = None
    field: str = ""
    earliest_s: float | None = None


def warm_bounds() -> tuple[RailCondition, ...]:
    """`WARM_MODES`, their CRH380AL bounds now in this process's cache (≈ 5 µs each if absent)."""
    train = TrainModel.from_spec(CRH380AL)
    for condition in WARM_MODES:
        DEFAULT_CACHE.get(train, condition, WARM_SAFETY_FACTOR)
    return WARM_MODES


def start_solver_process() -> None:
    """Initializer of a solver process: `warm_bounds`, and exit when the service is gone.

    A service killed outright (SIGKILL, OOM) cannot stop its pool: without this its solver
    processes would live on as orphans.
    """
    parent = os.getppid()

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(PARENT_CHECK_S)
        os._exit(1)

    threading.Thread(target=watch, name="parent-watch", daemon=True).start()
    warm_bounds()


def unexplained_failures(response: PlanResponse) -> list[str]:
    """The enforced checks a plan fails that nothing in it explains.

    The paper's wheelset form fails checks by design (it is kept to compare against); a train
    too fast to brake for a limit ahead exceeds it, and the plan's warning says so.
    """
    if response.wheelset is WheelsetForm.paper:
        return []
    failed = [c.name for c in response.checks if c.enforced and not c.passed]
    if any(OVERSPEED_WARNING in w for w in response.warnings):
        failed = [name for name in failed if name != "speed_limit"]
    return failed


def run(job: PlanJob) -> Solved | Failed:
    """Solve a job; solver errors come back as `Failed`."""
    try:
        if job.state is None:
            outcome = plan(job.request, plan_id=job.plan_id, time_limit_s=job.time_limit_s)
        else:
            outcome = replan(
                job.request,
                job.state,
                plan_id=job.plan_id,
                replanned_from=job.replanned_from,
                time_limit_s=job.time_limit_s,
                standing=job.standing,
                options=job.replan_options,
            )
    except ProgramInfeasible as exc:
        return Failed(
            FailureKind.infeasible,
            str(exc),
            infeasible_kind=exc.kind.value,
            minimum_running_time_s=exc.minimum_running_time_s,
            field=exc.field,
            earliest_s=exc.earliest_s,
        )
    except SolverTimeLimitError as exc:
        return Failed(FailureKind.time_limit, str(exc))
    except NumericalSolverError as exc:
        return Failed(FailureKind.numerical, str(exc))
    except DataError as exc:
        return Failed(FailureKind.data, str(exc), field=exc.field)
    response = outcome.response
    failed = unexplained_failures(response)
    if failed:
        return Failed(
            FailureKind.checks_failed,
            f"the plan fails its enforced checks {', '.join(failed)}: no plan is answered; retry "
            "with other options (a shorter running time, accuracy refined)",
        )
    return Solved(
        plan_id=response.plan_id,
        status=response.status.value,
        model=response.model.value,
        timings_ms=response.timings_ms,
        response_json=response.model_dump_json(),
        request_json=job.request.model_dump_json(),
        # What a re-plan takes from the plan: its tangent points, speeds and limits, compact.
        windows_json=json.dumps(
            {"standing": StandingPlan.from_response(response, outcome.windows).stored()}
        ),
        segments=response.segments,
        bound_cache_hit=all(b.from_cache for b in response.bounds) if response.bounds else None,
        window_cache_hit=response.bounds[0].windows_from_cache if response.bounds else None,
        solves_saved=response.adhesion_accuracy.solves_saved if response.adhesion_accuracy else 0,
    )
