"""Closed-loop simulation jobs: a plan tracked in time on the actual rail (docs/model.md §6).

The simulation is CPU-bound (≈ 3 µs a step, 166 000 steps for 100 km at 10 ms), so it runs in
the solver processes like a solve; this module imports no web framework. The plan crosses the
process boundary as the JSON the store holds and is parsed where it is simulated.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

from schemas.line import RailConditionSpan
from schemas.plan import PlanRequest, PlanResponse
from schemas.simulate import AntiSlipOptions, Follow, SimulateRequest
from service.worker import Failed, FailureKind
from solver.advice import advice_run_of
from solver.errors import SolverTimeLimitError
from solver.simulate import TIMEOUT_FACTOR, simulate

MAX_SAMPLES = 100_000
"""Most samples a response may carry per series (a 100 km run at sample_s 0.1 has ≈ 25 000)."""
STEP_WALL_S = 4e-6
"""Wall time of one simulation step with a margin (≈ 2–3 µs measured): the rule by which a run
that could never finish within its time limit is refused before it starts."""


@dataclass(frozen=True)
class SimulateJob:
    """One closed-loop run of a plan (`plan_json`, made from `request`)."""

    request: PlanRequest
    plan_json: str
    rail_conditions: list[RailConditionSpan] | None
    anti_slip: bool
    options: AntiSlipOptions
    follow: Follow
    step_s: float
    sample_s: float
    time_limit_s: float

    @classmethod
    def of(
        cls, body: SimulateRequest, request: PlanRequest, plan_json: str, time_limit_s: float
    ) -> SimulateJob:
        """The job `body` asks for, on the plan `plan_json` made from `request`."""
        return cls(
            request=request,
            plan_json=plan_json,
            rail_conditions=body.rail_conditions,
            anti_slip=body.anti_slip,
            options=body.anti_slip_options,
            follow=body.follow,
            step_s=body.step_s,
            sample_s=body.sample_s,
            time_limit_s=time_limit_s,
        )


@dataclass(frozen=True)
class Simulated:
    """A closed-loop run, serialised where it was made."""

    response_json: str
    wall_time_ms: float


def check_request(body: SimulateRequest, request: PlanRequest, time_limit_s: float) -> None:
    """Check `body` against the plan's request (stored or inline) before anything runs.

    Raises ValueError whose message starts with the offending field and says the fix.
    """
    body.check_against(request)
    running_s = request.timetable.running_time_s
    steps = TIMEOUT_FACTOR * running_s / body.step_s
    if steps * STEP_WALL_S > time_limit_s:
        raise ValueError(
            f"timetable.running_time_s = {running_s:g} s is up to {steps:.3g} steps of "
            f"{body.step_s:g} s, about {steps * STEP_WALL_S:.3g} s to simulate, above the "
            f"{time_limit_s:g} s a simulation may run: simulate a shorter stretch"
            + (", or give a larger step_s (at most 0.01 s)" if body.step_s < 0.01 else "")
            + ", or raise EETC_SIMULATE_TIME_LIMIT_S"
        )
    samples = TIMEOUT_FACTOR * request.timetable.running_time_s / body.sample_s
    if samples > MAX_SAMPLES:
        least = math.ceil(10 * TIMEOUT_FACTOR * request.timetable.running_time_s / MAX_SAMPLES)
        raise ValueError(
            f"sample_s = {body.sample_s:g} s would give up to {samples:.0f} samples for a "
            f"{request.timetable.running_time_s:g} s run (at most {MAX_SAMPLES}): give sample_s "
            f">= {least / 10:g} s"
        )


def run(job: SimulateJob) -> Simulated | Failed:
    """Simulate a job (in a solver process); a run out of its time limit comes back as `Failed`."""
    plan = PlanResponse.model_validate_json(job.plan_json)
    if job.follow is Follow.advice:
        plan = advice_run_of(job.request, plan)
    try:
        response = simulate(
            job.request,
            plan,
            job.rail_conditions,
            anti_slip=job.anti_slip,
            options=job.options,
            step_s=job.step_s,
            sample_s=job.sample_s,
            time_limit_s=job.time_limit_s,
        )
    except SolverTimeLimitError as exc:
        return Failed(FailureKind.time_limit, str(exc))
    except ValueError as exc:  # the train cannot be simulated (no wheelset inertia)
        return Failed(FailureKind.data, str(exc), field="plan_request.train")
    return Simulated(response_json=response.model_dump_json(), wall_time_ms=response.wall_time_ms)
