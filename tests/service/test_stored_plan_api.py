"""`GET /plans/{plan_id}`: the stored plan, the API-key rule of /plan, 404 when unknown."""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from schemas.plan import PlanRequest, PlanResponse
from service.app import create_app
from service.settings import Settings
from tests.service.conftest import assert_problem


@pytest.fixture(scope="module")
def app(tmp_path_factory: pytest.TempPathFactory) -> FastAPI:
    store = tmp_path_factory.mktemp("store") / "plans.sqlite3"
    return create_app(Settings(plan_store_path=str(store), plan_store_max_plans=2))


@pytest.fixture(scope="module")
def short_request(request_factory: Callable[..., PlanRequest]) -> PlanRequest:
    return request_factory(segment_length_m=200.0)


def _plan(client: TestClient, request: PlanRequest, **headers: str) -> dict[str, Any]:
    response = client.post("/plan", json=request.model_dump(mode="json"), headers=headers)
    assert response.status_code == 200, response.text
    return dict(response.json())


def test_the_stored_plan_is_the_answered_one(
    client: TestClient, short_request: PlanRequest
) -> None:
    answered = _plan(client, short_request)
    stored = client.get(f"/plans/{answered['plan_id']}")
    assert stored.status_code == 200, stored.text
    assert stored.json() == answered
    plan = PlanResponse.model_validate(stored.json())
    assert plan.profile.nodes.speed_mps == answered["profile"]["nodes"]["speed_mps"]


def test_unknown_and_evicted_plans_are_404(client: TestClient, short_request: PlanRequest) -> None:
    problem = assert_problem(client.get("/plans/" + "f" * 32), 404, "not-found")
    assert "f" * 32 in problem["detail"] and "POST /plan" in problem["detail"]
    first = _plan(client, short_request)["plan_id"]
    for _ in range(2):  # the store keeps two plans: the first is evicted
        _plan(client, short_request)
    assert_problem(client.get(f"/plans/{first}"), 404, "not-found")


def test_a_malformed_plan_id_names_the_field(client: TestClient) -> None:
    problem = assert_problem(client.get("/plans/not%20an%20id"), 422, "validation")
    assert any("plan_id" in str(e) for e in problem["errors"]), problem


def test_the_api_key_rule_of_plan(
    client: TestClient, short_request: PlanRequest, route_settings: Callable[..., None]
) -> None:
    plan_id = _plan(client, short_request)["plan_id"]
    route_settings(api_key="s3cret")
    assert_problem(client.get(f"/plans/{plan_id}"), 401, "unauthorized")
    wrong = client.get(f"/plans/{plan_id}", headers={"X-API-Key": "guess"})
    assert_problem(wrong, 401, "unauthorized")
    assert client.get(f"/plans/{plan_id}", headers={"X-API-Key": "s3cret"}).status_code == 200
    bearer = client.get(f"/plans/{plan_id}", headers={"Authorization": "Bearer s3cret"})
    assert bearer.status_code == 200


def test_the_spec_documents_the_route(client: TestClient) -> None:
    op = client.get("/openapi.json").json()["paths"]["/plans/{plan_id}"]["get"]
    assert op["operationId"] == "stored_plan"
    assert {"401", "404", "422"} <= set(op["responses"])
    assert op["responses"]["200"]["content"]["application/json"]["schema"]["$ref"].endswith(
        "PlanResponse"
    )
