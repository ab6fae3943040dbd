"""Batches: a whole timetable of runs planned on the distributed engine (`service.engine`).

The input is JSON Lines of `PlanRequest`, one run a line, each with an optional `id` (or a JSON
array of them), checked whole before anything is planned: a run that is no valid request refuses
the batch, naming its line and field. A run that cannot be planned (an infeasible timetable with
its `minimum_running_time_s`, a solver failure) is a result with its problem; it never stops the
others. The CLI (`eetc batch`) and the service (`POST /batches`) read, run and summarise batches
with the same functions here.
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import socket
import threading
import time
import uuid
from collections import Counter
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass
from typing import Any, Literal

from pydantic import BaseModel, Field, ValidationError

from schemas.plan import PlanRequest, PlanStatus, check_segment_count
from service import worker
from service.engine import Engine, Outcome
from service.problems import SOLVER_FAILURE, FieldError, Problem, ProblemError, error_field
from service.runtime import failure_problem
from service.store import BatchRecord, PlanRecord, PlanStore, StoredBatch, StoreError
from service.worker import Failed, PlanJob, Solved

log = logging.getLogger(__name__)
MAX_ID_CHARS = 200
MAX_ERRORS = 100
"""Invalid runs a refusal lists (it counts them all)."""
HEARTBEAT_S = 5.0
"""How often a replica marks its running batches alive in the store (s)."""
STALE_AFTER_S = 30.0
"""A running batch unmarked for this long lost its replica (killed outright): `interrupted`."""
ENGINE_FAILURE = "engine"
"""Failure kind of a run the engine could not run (its worker lost, say)."""


class BatchRefused(ValueError):
    """The batch cannot be taken: no run, too many, not JSON Lines, or runs that are no valid
    request; `errors` names each (field `K.path`: run K, from 0), at most `MAX_ERRORS`."""

    def __init__(self, message: str, errors: Sequence[FieldError] = ()) -> None:
        super().__init__(message)
        self.errors = list(errors) or [FieldError(field="body", message=message)]


class BatchRunResult(BaseModel):
    """One run of a batch: its plan's figures, or why it has none."""

    index: int = Field(description="The run's position in the batch (0-based).")
    id: str = Field(description="The run's `id`, or its line number (from 1) when it gave none.")
    status: Literal["planned", "failed"]
    plan_id: str | None = Field(
        default=None, description="The stored plan (re-plan and GET /plans by it)."
    )
    plan_status: PlanStatus | None = None
    energy_kwh: float | None = Field(default=None, description="Net energy of the plan (kWh).")
    running_time_s: float | None = None
    segments: int | None = None
    solve_time_ms: float | None = Field(
        default=None, description="The plan's build and solve time in its worker (ms)."
    )
    failure: str | None = Field(
        default=None,
        description="Why no plan: infeasible, time_limit, numerical, checks_failed, data (the "
        "request cannot describe a run) or engine.",
    )
    problem: Problem | None = Field(
        default=None, description="The problem /plan would answer for this run."
    )


class BatchSummary(BaseModel):
    """What a batch gave so far."""

    runs: int
    ended: int = Field(description="Runs planned or failed so far.")
    planned: int
    failed: int
    failures_by_kind: dict[str, int]
    total_energy_kwh: float = Field(description="Sum over the planned runs (kWh).")
    mean_energy_kwh: float | None = Field(description="Per planned run (kWh).")
    wall_time_s: float = Field(description="From the batch's start to its end, or to now (s).")


class BatchState(BaseModel):
    """A batch as stored: its runs' ids, where it runs, how far it is."""

    runs: int
    ids: list[str]
    status: Literal["running", "done", "interrupted"]
    engine: str
    started_at: float
    """Unix time (s)."""
    finished_at: float | None = None
    heartbeat_at: float | None = None
    """When the replica running it last marked it alive (Unix time, s)."""
    replica: str = ""
    """The replica running it (host and pid)."""


class BatchAccepted(BaseModel):
    """A batch taken: poll `GET /batches/{batch_id}` for its progress and results."""

    batch_id: str
    runs: int
    status: Literal["running"] = "running"


class BatchReport(BaseModel):
    """A batch's progress and the results of its runs that have ended, by index."""

    batch_id: str
    status: Literal["running", "done", "interrupted"] = Field(
        description="`interrupted`: the replica running it stopped, or has not been heard of "
        "for 30 s; the ended runs are kept: submit the others again."
    )
    engine: str
    summary: BatchSummary
    results: list[BatchRunResult]


@dataclass(frozen=True)
class RunInput:
    """One run as read: its position, its id and its request."""

    index: int
    id: str
    request: PlanRequest


def problem_of(error: ProblemError) -> Problem:
    """A raised problem as the wire model."""
    return Problem(
        type=error.kind.type,
        title=error.kind.title,
        status=error.kind.status,
        detail=error.detail,
        **error.extensions,
    )


def _objects(text: str) -> list[tuple[int, Any]]:
    """(line number, parsed JSON or the JSON error) of every run in the text."""
    stripped = text.lstrip()
    if stripped.startswith("{"):
        # One request, perhaps spread over lines: a batch of one run.
        with contextlib.suppress(json.JSONDecodeError):
            return [(1, json.loads(text))]
    if stripped.startswith("["):
        try:
            items = json.loads(text)
        except json.JSONDecodeError as exc:
            raise BatchRefused(
                f"the batch is not a JSON array: {exc.msg} at line {exc.lineno} column "
                f"{exc.colno}; send JSON Lines (one PlanRequest a line) or a JSON array"
            ) from None
        if not isinstance(items, list):
            raise BatchRefused("the batch is no JSON array: send one PlanRequest a line")
        return [(k + 1, item) for k, item in enumerate(items)]
    out: list[tuple[int, Any]] = []
    for number, line in enumerate(text.splitlines(), start=1):
        if line.strip():
            try:
                out.append((number, json.loads(line)))
            except json.JSONDecodeError as exc:
                out.append((number, exc))
    return out


def _run_errors(
    index: int, number: int, item: Any, seen: dict[str, int], max_segments: int
) -> tuple[RunInput | None, list[FieldError]]:
    """The run of one line, or what is wrong with it (fields prefixed with the run's index)."""

    def error(loc: Sequence[int | str], message: str) -> list[FieldError]:
        found = error_field(loc, message)
        field = f"{index}.{found.field}" if found.field != "body" else str(index)
        return [FieldError(field=field, message=f"line {number}: {found.message}")]

    if isinstance(item, json.JSONDecodeError):
        return None, error((), f"not JSON ({item.msg} at column {item.colno})")
    if not isinstance(item, dict):
        return None, error((), "no JSON object: give one PlanRequest")
    item = dict(item)
    run_id = item.pop("id", str(number))
    if not isinstance(run_id, str) or not 0 < len(run_id) <= MAX_ID_CHARS:
        return None, error(("id",), f"give a string of 1 to {MAX_ID_CHARS} characters")
    if run_id in seen:
        return None, error(
            ("id",), f"id {run_id!r} is run {seen[run_id]}'s too: give every run its own id"
        )
    seen[run_id] = index
    try:
        request = PlanRequest.model_validate(item)
        check_segment_count(request, max_segments)
    except ValidationError as exc:
        return None, [
            e
            for err in exc.errors(include_url=False)
            for e in error(err.get("loc", ()), str(err.get("msg", "")))
        ]
    except ValueError as exc:
        return None, error((), str(exc))
    return RunInput(index, run_id, request), []


def read_runs(text: str, max_runs: int, max_segments: int) -> list[RunInput]:
    """The runs of a timetable (JSON Lines or a JSON array of `PlanRequest` with optional `id`).

    Raises `BatchRefused` when there is no run, more than `max_runs`, or any run that is no
    valid request (each named by its index, line and field): nothing is planned of a batch
    that cannot be planned whole.
    """
    objects = _objects(text)
    if not objects:
        raise BatchRefused("the batch holds no run: send one PlanRequest a line (JSON Lines)")
    if len(objects) > max_runs:
        raise BatchRefused(
            f"the batch holds {len(objects)} runs, above the limit of {max_runs} "
            "(EETC_BATCH_MAX_RUNS): split it into smaller batches"
        )
    runs: list[RunInput] = []
    errors: list[FieldError] = []
    invalid = 0
    seen: dict[str, int] = {}
    for index, (number, item) in enumerate(objects):
        run, wrong = _run_errors(index, number, item, seen, max_segments)
        if run is not None:
            runs.append(run)
        else:
            invalid += 1
            errors += wrong
    if errors:
        first = errors[0]
        more = f" (+{len(errors) - 1} more)" if len(errors) > 1 else ""
        raise BatchRefused(
            f"{invalid} of the batch's {len(objects)} runs are no valid requests, nothing was "
            f"planned: run {first.field}: {first.message}{more}; correct them and send it again",
            errors[:MAX_ERRORS],
        )
    return runs


def result_of(run: RunInput, outcome: Outcome) -> BatchRunResult:
    """The result of a run from what the engine gave back."""
    result = outcome.result
    if isinstance(result, Solved):
        plan = json.loads(result.response_json)
        return BatchRunResult(
            index=run.index,
            id=run.id,
            status="planned",
            plan_id=result.plan_id,
            plan_status=PlanStatus(result.status),
            energy_kwh=plan["energy_kwh"],
            running_time_s=plan["running_time_s"],
            segments=result.segments,
            solve_time_ms=result.timings_ms.total,
        )
    if isinstance(result, Failed):
        return BatchRunResult(
            index=run.index,
            id=run.id,
            status="failed",
            failure=result.kind.value,
            problem=problem_of(failure_problem(result)),
        )
    detail = f"the engine could not run this plan ({outcome.error}): submit it again"
    return BatchRunResult(
        index=run.index,
        id=run.id,
        status="failed",
        failure=ENGINE_FAILURE,
        problem=problem_of(ProblemError(SOLVER_FAILURE, detail)),
    )


def plan_runs(
    engine: Engine,
    runs: Sequence[RunInput],
    time_limit_s: float,
    on_result: Callable[[BatchRunResult, Solved | None], None],
    stop: threading.Event | None = None,
) -> None:
    """Plan every run on the engine; `on_result` sees each result as it ends (with the plan
    when there is one). Returns when all have ended or `stop` is set."""
    by_index = {run.index: run for run in runs}
    jobs = [
        (index, PlanJob(request=run.request, plan_id=uuid.uuid4().hex, time_limit_s=time_limit_s))
        for index, run in by_index.items()
    ]
    outcomes = engine.map(worker.run, jobs)
    try:
        for outcome in outcomes:
            if stop is not None and stop.is_set():
                return  # what ends now is the stop's doing, not the run's
            result = result_of(by_index[outcome.index], outcome)
            on_result(result, outcome.result if isinstance(outcome.result, Solved) else None)
    finally:
        outcomes.close()


def summarize(runs: int, results: Iterable[BatchRunResult], wall_time_s: float) -> BatchSummary:
    """Counts, failures by kind and energies of the results so far."""
    ended = list(results)
    energies = [r.energy_kwh for r in ended if r.status == "planned" and r.energy_kwh is not None]
    kinds = Counter(r.failure or "unknown" for r in ended if r.status == "failed")
    return BatchSummary(
        runs=runs,
        ended=len(ended),
        planned=len(energies),
        failed=sum(kinds.values()),
        failures_by_kind=dict(sorted(kinds.items())),
        total_energy_kwh=sum(energies),
        mean_energy_kwh=sum(energies) / len(energies) if energies else None,
        wall_time_s=wall_time_s,
    )


def plan_record(solved: Solved) -> PlanRecord:
    """A planned run as the plan store keeps it (re-planned by its `plan_id` like any plan)."""
    return PlanRecord(
        plan_id=solved.plan_id,
        request_json=solved.request_json,
        windows_json=solved.windows_json,
        response_json=solved.response_json,
        created_at=time.time(),
    )


def report(stored: StoredBatch) -> BatchReport:
    """A stored batch as GET /batches/{id} answers it."""
    state = BatchState.model_validate_json(stored.batch.state_json)
    results = [
        BatchRunResult.model_validate_json(stored.results[k]) for k in sorted(stored.results)
    ]
    now = time.time()
    end = state.finished_at if state.finished_at is not None else now
    status = state.status
    last_seen = state.heartbeat_at if state.heartbeat_at is not None else state.started_at
    if status == "running" and now - last_seen > STALE_AFTER_S:
        status, end = "interrupted", last_seen
    return BatchReport(
        batch_id=stored.batch.batch_id,
        status=status,
        engine=state.engine,
        summary=summarize(state.runs, results, end - state.started_at),
        results=results,
    )


class BatchRunner:
    """The service's batches: each runs in a thread of its own on one shared engine (started at
    the first batch), writing every plan and result to the store as it ends, so that any
    replica on the same store answers GET /batches/{id}; a heartbeat marks the running ones
    alive every `HEARTBEAT_S`."""

    def __init__(self, store: PlanStore, address: str | None, workers: int) -> None:
        self.store = store
        self.address = address
        self.workers = workers
        self.replica = f"{socket.gethostname()}:{os.getpid()}"
        self._engine: Engine | None = None
        self._lock = threading.Lock()
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._running: dict[str, BatchState] = {}
        self._state_lock = threading.Lock()
        """Held while a batch's state is written: a heartbeat never follows its last write."""
        self._heartbeat: threading.Thread | None = None

    def engine(self) -> Engine:
        """The engine, started or reached at the first call (`EngineUnavailable` if it cannot)."""
        with self._lock:
            if self._engine is None:
                self._engine = Engine(self.address, self.workers).start()
            if self._heartbeat is None:
                self._heartbeat = threading.Thread(
                    target=self._beat, name="batch-heartbeat", daemon=True
                )
                self._heartbeat.start()
            return self._engine

    def _write(self, batch_id: str, state: BatchState) -> None:
        self.store.put_batch(BatchRecord(batch_id, state.started_at, state.model_dump_json()))

    def _beat(self) -> None:
        while not self._stop.wait(HEARTBEAT_S):
            with self._state_lock:
                for batch_id, state in list(self._running.items()):
                    alive = state.model_copy(update={"heartbeat_at": time.time()})
                    try:
                        self._write(batch_id, alive)
                    except StoreError as exc:
                        log.error("batch %s: its heartbeat was not stored: %s", batch_id, exc)

    def submit(self, runs: Sequence[RunInput], time_limit_s: float) -> BatchAccepted:
        """Store a new batch and start planning it; `StoreError` when it cannot be stored."""
        engine = self.engine()
        batch_id = uuid.uuid4().hex
        now = time.time()
        state = BatchState(
            runs=len(runs),
            ids=[run.id for run in runs],
            status="running",
            engine=engine.description,
            started_at=now,
            heartbeat_at=now,
            replica=self.replica,
        )
        with self._state_lock:
            self._write(batch_id, state)
            self._running[batch_id] = state
        thread = threading.Thread(
            target=self._run,
            args=(engine, batch_id, state, runs, time_limit_s),
            name=f"batch-{batch_id[:8]}",
            daemon=True,
        )
        self._threads = [t for t in self._threads if t.is_alive()] + [thread]
        thread.start()
        return BatchAccepted(batch_id=batch_id, runs=len(runs))

    def _run(
        self,
        engine: Engine,
        batch_id: str,
        state: BatchState,
        runs: Sequence[RunInput],
        time_limit_s: float,
    ) -> None:
        def on_result(result: BatchRunResult, solved: Solved | None) -> None:
            try:
                if solved is not None:
                    self.store.put(plan_record(solved))
                self.store.put_batch_result(batch_id, result.index, result.model_dump_json())
            except StoreError as exc:
                log.error("batch %s: run %s was not stored: %s", batch_id, result.id, exc)

        status: Literal["done", "interrupted"] = "interrupted"
        try:
            plan_runs(engine, runs, time_limit_s, on_result, self._stop)
            status = "interrupted" if self._stop.is_set() else "done"
        except Exception:
            if not self._stop.is_set():
                log.exception("batch %s stopped", batch_id)
        now = time.time()
        finished = state.model_copy(
            update={"status": status, "finished_at": now, "heartbeat_at": now}
        )
        with self._state_lock:
            self._running.pop(batch_id, None)
            try:
                self._write(batch_id, finished)
            except StoreError as exc:
                log.error("batch %s: its end was not stored: %s", batch_id, exc)

    def close(self, timeout_s: float = 10.0) -> None:
        """Stop the running batches (their ended runs stay stored, their state `interrupted`)
        and the engine."""
        self._stop.set()
        with self._lock:
            engine, self._engine = self._engine, None
        if engine is not None:
            engine.close()  # the batches' waits for their next result end
        for thread in self._threads:
            thread.join(timeout_s)
