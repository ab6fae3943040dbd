"""Service settings, read once from `EETC_*` environment variables."""

from __future__ import annotations

import os
from functools import lru_cache
from typing import Annotated, Any, Literal

from pydantic import Field, model_validator
from pydantic_settings import BaseSettings, SettingsConfigDict

from schemas.base import MAX_SEGMENTS

TEST_PROFILE: dict[str, Any] = {
    "max_segments": 200,
    "request_deadline_s": 10.0,
    "solver_time_limit_s": 5.0,
    "simulate_time_limit_s": 10.0,
    "max_concurrent_solves": 2,
}
"""What `EETC_PROFILE=test` changes: small plans and short deadlines, so fuzzed requests stay fast
(any setting given explicitly still wins)."""


CLUSTER_SCHEMES = ("tcp", "tls", "ws", "wss")
"""What a Dask scheduler's address starts with."""


class Settings(BaseSettings):
    """Everything the service reads from its environment (`EETC_PORT=9000`, …)."""

    model_config = SettingsConfigDict(env_prefix="EETC_", frozen=True)

    profile: Literal["production", "test"] = "production"
    """`test` applies `TEST_PROFILE` under the settings given."""
    host: str = "127.0.0.1"
    port: Annotated[int, Field(ge=0, le=65_535)] = 8000
    workers: Annotated[int, Field(ge=1)] = 1
    """uvicorn worker processes; each starts its own `max_concurrent_solves` solver processes."""
    limit_concurrency: Annotated[int | None, Field(ge=1)] = 128
    """Requests in progress per worker, body reads included, before one more is answered 503
    `…/busy` (null: no limit); /health is always answered."""
    solver_time_limit_s: Annotated[float, Field(gt=0)] = 20.0
    """Time limit of one solver call (s)."""
    request_deadline_s: Annotated[float, Field(gt=0)] = 30.0
    """Deadline over a whole plan or re-plan request, queueing included (s)."""
    simulate_time_limit_s: Annotated[float, Field(gt=0)] = 60.0
    """Time limit of one closed-loop run (s); a simulation request's deadline is the request
    deadline plus this (a day-long run takes about 25 s of 10 ms steps)."""
    max_concurrent_solves: Annotated[int, Field(ge=0)] = os.cpu_count() or 1
    """Solver processes (0: the service cannot solve)."""
    max_queued_solves: Annotated[int, Field(ge=0)] = 2
    """Solves that may wait for a solver process; one more is answered 503 with Retry-After."""
    solver_mode: Literal["process", "thread"] = "process"
    """`process`: solver processes (the event loop stays responsive); `thread`: in-process."""
    max_segments: Annotated[int, Field(ge=2, le=MAX_SEGMENTS)] = MAX_SEGMENTS
    """Mesh segments a request may ask for (at most the schema's cap)."""
    max_body_bytes: Annotated[int, Field(ge=1)] = 2 * 1024 * 1024
    body_timeout_s: Annotated[float, Field(gt=0)] = 10.0
    """Time from a request's headers to the end of its body (s); a slower body is answered 408
    and its connection closed."""
    store_url: str | None = None
    """Where plans and batches are kept: `sqlite:///PATH` (one process, the default: the file
    `plan_store_path`) or `postgresql://USER@HOST:PORT/DATABASE[?schema=NAME]`, one store that
    replicas share (needs the `postgres` extra)."""
    plan_store_path: str = "eetc-plans.sqlite3"
    plan_store_max_plans: Annotated[int, Field(ge=1)] = 10_000
    plan_store_max_bytes: Annotated[int, Field(ge=1)] = 1024**3
    """The stored plans' JSON bytes at most (the oldest go first; the newest plan always stays)."""
    batch_store_max_batches: Annotated[int, Field(ge=1)] = 1_000
    """Batches kept with their results (the oldest go first); their plans count as plans."""
    batch_max_runs: Annotated[int, Field(ge=1)] = 1_000
    """Runs one batch may hold."""
    batch_max_body_bytes: Annotated[int, Field(ge=1)] = 64 * 1024 * 1024
    """Body size of POST /batches (the other routes keep `max_body_bytes`)."""
    batch_cluster: str | None = None
    """Address of the Dask scheduler batches run on (`tcp://host:8786`); none: a local cluster
    of `batch_workers` processes, started at the first batch."""
    batch_workers: Annotated[int, Field(ge=1)] = os.cpu_count() or 1
    """Worker processes of the local batch cluster (one thread each)."""
    api_key: Annotated[str | None, Field(min_length=1)] = None
    """When set, solving requests must carry it (`Authorization: Bearer …` or `X-API-Key`)."""
    metrics_require_key: bool = False
    """With an API key set, /metrics and /timing require it too."""
    access_log: bool = True
    """One JSON line per request on stderr."""
    cors_origins: list[str] = []
    """Browser origins allowed to call the service, as JSON: `EETC_CORS_ORIGINS='["https://…"]'`."""

    @model_validator(mode="after")
    def _check_store_url(self) -> Settings:
        if self.store_url is not None and not self.store_url.startswith(
            ("sqlite:///", "postgresql://", "postgres://")
        ):
            raise ValueError(
                "EETC_STORE_URL must start with sqlite:/// (a file) or postgresql:// (a server)"
            )
        return self

    @model_validator(mode="after")
    def _check_batch_cluster(self) -> Settings:
        scheme, sep, rest = (self.batch_cluster or "tcp://h").partition("://")
        if not sep or scheme not in CLUSTER_SCHEMES or not rest:
            raise ValueError(
                f"EETC_BATCH_CLUSTER = {self.batch_cluster!r}: give a Dask scheduler's address, "
                "tcp://HOST:PORT (or tls://, ws://, wss://)"
            )
        return self

    @property
    def plan_store_url(self) -> str:
        """`store_url`, else the SQLite file `plan_store_path`."""
        return self.store_url or f"sqlite:///{self.plan_store_path}"

    @model_validator(mode="before")
    @classmethod
    def _apply_profile(cls, data: Any) -> Any:
        if isinstance(data, dict) and data.get("profile") == "test":
            return {**TEST_PROFILE, **data}
        return data

    @classmethod
    def for_tests(cls, **overrides: Any) -> Settings:
        """The test profile with `overrides` (environment variables still apply beneath them)."""
        return cls(profile="test", **overrides)


@lru_cache
def get_settings() -> Settings:
    """The settings of this process's environment, read once (`eetc serve`, `service.app:app`)."""
    return Settings()
