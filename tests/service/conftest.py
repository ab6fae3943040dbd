"""Fixtures and checks shared by the service tests; each in-process module defines its `app`."""

from __future__ import annotations

from collections.abc import Callable, Iterator
from typing import Any

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from service.problems import PROBLEM_MEDIA_TYPE
from service.runtime import Runtime
from tests.service.cluster import scheduler  # noqa: F401  (the real Dask cluster fixture)

PROBLEMS = "https://eetc.example/problems/"
"""Prefix of every problem `type` URI."""


@pytest.fixture(scope="module")
def client(app: FastAPI) -> Iterator[TestClient]:
    with TestClient(app, raise_server_exceptions=False) as client:
        yield client


@pytest.fixture
def route_settings(app: FastAPI) -> Iterator[Callable[..., None]]:
    """Change the settings the routes see (deadline, API key, …) for one test.

    The app's settings are swapped; the runtime and the middleware keep those they started with.
    """
    started = app.state.settings

    def override(**changes: Any) -> None:
        app.state.settings = started.model_copy(update=changes)

    yield override
    app.state.settings = started


def runtime_of(app: FastAPI) -> Runtime:
    """The app's running state (store, solver pool)."""
    runtime: Runtime = app.state.runtime
    return runtime


def assert_problem(response: Any, status: int, slug: str) -> dict[str, Any]:
    """An RFC 9457 problem of the given status and `type` slug, with title and detail."""
    assert response.status_code == status, response.text
    assert response.headers["content-type"].startswith(PROBLEM_MEDIA_TYPE)
    problem = dict(response.json())
    assert problem["type"] == PROBLEMS + slug
    assert problem["status"] == status
    assert problem["title"] and problem["detail"]
    return problem


class MetricSamples(dict[tuple[str, ...], float]):
    """Prometheus samples by (name, 'label="value"', ...); a partial key sums what it matches."""

    def __missing__(self, key: tuple[str, ...]) -> float:
        name, *labels = key
        found = [v for (n, *ls), v in self.items() if n == name and set(labels) <= set(ls)]
        if not found:
            raise KeyError(key)
        return sum(found)


def metric_samples(text: str) -> MetricSamples:
    """The samples of a Prometheus text exposition."""
    out = MetricSamples()
    for line in text.splitlines():
        if line and not line.startswith("#"):
            series, value = line.rsplit(" ", 1)
            name, _, labels = series.partition("{")
            pairs = labels.rstrip("}").split(",") if labels else []
            out[(name, *pairs)] = float(value)
    return out
