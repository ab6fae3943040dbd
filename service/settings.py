"""Service settings, read once from `EETC_*` environment variables."""

from __future__ import annotations

import os
from functools import lru_cache
from typing import Annotated

from fastapi import Depends
from pydantic import Field
from pydantic_settings import BaseSettings, SettingsConfigDict


class Settings(BaseSettings):
    """Everything the service reads from its environment (`EETC_PORT=9000`, …)."""

    model_config = SettingsConfigDict(env_prefix="EETC_", frozen=True)

    host: str = "127.0.0.1"
    port: Annotated[int, Field(ge=0, le=65_535)] = 8000
    workers: Annotated[int, Field(ge=1)] = 1
    """uvicorn worker processes; each starts its own `max_concurrent_solves` solver processes."""
    solver_time_limit_s: Annotated[float, Field(gt=0)] = 20.0
    """Time limit of one solver call (s)."""
    request_deadline_s: Annotated[float, Field(gt=0)] = 30.0
    """Deadline over a whole plan or re-plan request, queueing included (s)."""
    max_concurrent_solves: Annotated[int, Field(ge=0)] = os.cpu_count() or 1
    """Solver processes, and solves in flight before the service answers 503."""
    max_body_bytes: Annotated[int, Field(ge=1)] = 2 * 1024 * 1024
    plan_store_path: str = "eetc-plans.sqlite3"
    plan_store_max_plans: Annotated[int, Field(ge=1)] = 10_000
    api_key: str | None = None
    """When set, plan and re-plan requests must carry it in the `X-API-Key` header."""
    cors_origins: list[str] = []
    """Browser origins allowed to call the service, as JSON: `EETC_CORS_ORIGINS='["https://…"]'`."""


@lru_cache
def get_settings() -> Settings:
    """The process-wide settings (tests override them through `app.dependency_overrides`)."""
    return Settings()


SettingsDep = Annotated[Settings, Depends(get_settings)]
