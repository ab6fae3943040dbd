"""The HTTP service in-process: every endpoint, every documented problem, the plans' physics."""

from __future__ import annotations

import json
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from schemas.plan import PlanRequest
from service.app import create_app
from service.deps import get_runtime
from service.problems import PROBLEM_MEDIA_TYPE
from service.runtime import Runtime
from service.settings import Settings
from tests.service.conftest import assert_problem, metric_samples, runtime_of

OPENAPI_FILE = Path(__file__).resolve().parents[2] / "openapi" / "openapi.json"
STATE_AT_M = 5_000.0
NEW_WET_SPAN_M = (3_000.0, 8_000.0)
"""The wet stretch a re-plan learns of: it covers the 140 km/h restriction's braking."""
FORCE_TOLERANCE = 1e-6


def _settings(tmp: Path, **overrides: Any) -> Settings:
    return Settings(plan_store_path=str(tmp / "plans.sqlite3"), **overrides)


@pytest.fixture(scope="module")
def app(tmp_path_factory: pytest.TempPathFactory) -> FastAPI:
    return create_app(_settings(tmp_path_factory.mktemp("store"), max_concurrent_solves=2))


def _body(request: PlanRequest) -> dict[str, Any]:
    return request.model_dump(mode="json")


@pytest.fixture(scope="module")
def dry_request(request_factory: Callable[..., PlanRequest]) -> PlanRequest:
    return request_factory()


@pytest.fixture(scope="module")
def dry_plan(client: TestClient, dry_request: PlanRequest) -> dict[str, Any]:
    response = client.post("/plan", json=_body(dry_request))
    assert response.status_code == 200, response.text
    return dict(response.json())


def _state_at(plan: dict[str, Any], position_m: float, late_s: float = 0.0) -> dict[str, float]:
    """The planned state at the node nearest `position_m`, `late_s` behind the plan."""
    nodes = plan["profile"]["nodes"]
    k = int(np.argmin(np.abs(np.asarray(nodes["position_m"]) - position_m)))
    return {
        "position_m": nodes["position_m"][k],
        "speed_mps": nodes["speed_mps"][k],
        "elapsed_s": nodes["time_s"][k] + late_s,
    }


def _wet(start_m: float, end_m: float) -> list[dict[str, Any]]:
    return [{"start_m": start_m, "end_m": end_m, "condition": "wet"}]


def _assert_physics(plan: dict[str, Any]) -> None:
    assert plan["checks_passed"], [c for c in plan["checks"] if c["enforced"] and not c["passed"]]
    nodes = plan["profile"]["nodes"]
    speed = np.asarray(nodes["speed_mps"])
    assert np.all(speed <= np.asarray(nodes["speed_limit_mps"]) + 1e-6)
    assert np.all(np.diff(nodes["time_s"]) > 0)


# --- liveness, readiness, timing, metrics ---------------------------------------------------


def test_health_answers_without_a_solve(client: TestClient, app: FastAPI) -> None:
    response = client.get("/health")
    assert response.status_code == 200
    assert response.json()["status"] == "ok"
    assert runtime_of(app).pool.slots.in_flight == 0


def test_ready_once_the_bound_caches_are_warm(client: TestClient) -> None:
    response = client.get("/ready")
    assert response.status_code == 200
    body = response.json()
    assert {"dry", "low_adhesion"} <= set(body["warm_modes"])
    assert body["solver_processes"] == 2
    store = body["store"]
    assert store["kind"] == "sqlite"
    assert store["location"].endswith("plans.sqlite3")
    assert store["plans"] == runtime_of(client.app).store.count()  # type: ignore[arg-type]


def test_timing_reports_recent_solve_percentiles(
    client: TestClient, dry_plan: dict[str, Any]
) -> None:
    timing = client.get("/timing").json()
    assert timing["count"] >= 1
    assert 0 < timing["p50_ms"] <= timing["p95_ms"] <= timing["p99_ms"]


def test_metrics_expose_requests_and_solves(client: TestClient, dry_plan: dict[str, Any]) -> None:
    client.get("/health")
    response = client.get("/metrics")
    assert response.status_code == 200
    assert response.headers["content-type"].startswith("text/plain")
    samples = metric_samples(response.text)
    assert samples[("eetc_http_requests_total", 'route="/plan"', 'status="200"')] >= 1
    assert samples[("eetc_http_request_duration_seconds_count", 'route="/health"')] >= 1
    assert samples[("eetc_solve_duration_seconds_count", 'model="adhesion"')] >= 1
    assert samples[("eetc_solver_outcomes_total", 'status="optimal"')] >= 1
    assert samples[("eetc_solves_in_flight",)] == 0


def test_metrics_count_the_bounds_cache(
    client: TestClient, request_factory: Callable[..., PlanRequest]
) -> None:
    def windows(samples: dict[tuple[str, ...], float], result: str) -> float:
        key = ("eetc_bounds_cache_lookups_total", 'kind="windows"', f'result="{result}"')
        return samples.get(key, 0.0)

    before = metric_samples(client.get("/metrics").text)
    refined = request_factory(rail_conditions=((1_000.0, 4_000.0, "wet"),), accuracy="refined")
    response = client.post("/plan", json=_body(refined))
    assert response.status_code == 200, response.text
    plan = response.json()
    after = metric_samples(client.get("/metrics").text)
    counted = sum(windows(after, r) - windows(before, r) for r in ("hit", "miss"))
    assert counted == 1
    hit = [b["windows_from_cache"] for b in plan["bounds"]]
    assert len(set(hit)) == 1 and windows(after, "hit" if hit[0] else "miss") > 0
    assert plan["adhesion_accuracy"]["err_max"] < 0.01
    box = ("eetc_bounds_cache_lookups_total", 'kind="box"', 'result="hit"')
    assert after[box] >= 1  # the solver processes start with the CRH380AL boxes


def test_replan_mesh_option_is_kept_apart_from_the_plan(
    client: TestClient, dry_plan: dict[str, Any]
) -> None:
    state = _state_at(dry_plan, STATE_AT_M)
    answers = {}
    for mesh in ("uniform", "graded"):
        body = {
            "plan_id": dry_plan["plan_id"],
            "state": state,
            "rail_conditions": _wet(*NEW_WET_SPAN_M),
            "options": {"replan_mesh": mesh},
        }
        response = client.post("/replan", json=body)
        assert response.status_code == 200, response.text
        answers[mesh] = response.json()
        _assert_physics(answers[mesh])
    # On 5 km ahead the graded mesh is fine throughout: the same plan.
    assert answers["graded"]["segments"] == answers["uniform"]["segments"]
    assert answers["graded"]["coarse_spans"] == answers["uniform"]["coarse_spans"] == []
    assert answers["graded"]["energy_kwh"] == pytest.approx(answers["uniform"]["energy_kwh"])


# --- plan ------------------------------------------------------------------------------------


def test_plan_is_checked_and_within_the_limits(
    client: TestClient, app: FastAPI, dry_request: PlanRequest, dry_plan: dict[str, Any]
) -> None:
    _assert_physics(dry_plan)
    assert dry_plan["running_time_s"] == pytest.approx(dry_request.timetable.running_time_s, abs=1)
    assert dry_plan["profile"]["nodes"]["time_s"][0] == 0
    assert runtime_of(app).store.get(dry_plan["plan_id"]) is not None


def test_plan_carries_server_timing(client: TestClient, dry_request: PlanRequest) -> None:
    response = client.post("/plan", json=_body(dry_request))
    assert response.status_code == 200
    timing = response.headers["server-timing"]
    parts = dict(p.strip().split(";dur=") for p in timing.split(","))
    assert set(parts) == {"build", "solve", "total"}
    t = response.json()["timings_ms"]
    assert float(parts["total"]) == pytest.approx(t["total"], abs=0.1)


@pytest.mark.parametrize(
    ("change", "field"),
    [
        (lambda b: b["line"]["speed_limits"][0].update(start_m=-5), "line.speed_limits.0.start_m"),
        (lambda b: b["line"]["speed_limits"][0].update(start_m=5), "line.speed_limits.0.start_m"),
        (
            lambda b: b["line"]["speed_limits"][1].update(limit_kmh=-5),
            "line.speed_limits.1.limit_kmh",
        ),
        (lambda b: b["timetable"].update(start_speed_kmh=300), "timetable.start_speed_kmh"),
        (lambda b: b.update(rail_conditions=_wet(9_000, 12_000)), "rail_conditions.0.end_m"),
        (lambda b: b.update(colour="red"), "colour"),
    ],
)
def test_invalid_plan_names_the_field(
    client: TestClient,
    dry_request: PlanRequest,
    change: Callable[[dict[str, Any]], None],
    field: str,
) -> None:
    body = _body(dry_request)
    change(body)
    problem = assert_problem(client.post("/plan", json=body), 422, "validation")
    assert problem["errors"][0]["field"] == field
    assert problem["detail"].startswith(field)


def test_invalid_json_is_a_validation_problem(client: TestClient) -> None:
    response = client.post("/plan", content=b"{", headers={"content-type": "application/json"})
    problem = assert_problem(response, 422, "validation")
    assert problem["errors"][0]["field"] == "body"


def test_too_short_running_time_gives_the_minimum(
    client: TestClient, request_factory: Callable[..., PlanRequest]
) -> None:
    body = _body(request_factory(running_time_s=150))
    problem = assert_problem(client.post("/plan", json=body), 422, "infeasible")
    assert problem["infeasible_kind"] == "running_time"
    assert problem["minimum_running_time_s"] > 150
    assert "minimum" in problem["detail"]


def test_wrong_content_type_is_415(client: TestClient, dry_request: PlanRequest) -> None:
    response = client.post(
        "/plan", content=json.dumps(_body(dry_request)), headers={"content-type": "text/plain"}
    )
    assert_problem(response, 415, "unsupported-media-type")


@pytest.mark.parametrize("streamed", [False, True], ids=["content-length", "streamed"])
def test_body_above_the_limit_is_413(client: TestClient, streamed: bool) -> None:
    chunk = b" " * (1024 * 1024)
    content: Any = iter([chunk] * 3) if streamed else chunk * 3
    response = client.post("/plan", content=content, headers={"content-type": "application/json"})
    assert_problem(response, 413, "body-too-large")


def test_full_solve_slots_answer_503_with_retry_after(
    client: TestClient, app: FastAPI, dry_request: PlanRequest
) -> None:
    slots = runtime_of(app).pool.slots
    held = 0
    while slots.try_acquire():
        held += 1
    try:
        response = client.post("/plan", json=_body(dry_request))
        in_flight = metric_samples(client.get("/metrics").text)[("eetc_solves_in_flight",)]
    finally:
        for _ in range(held):
            slots.release()
    assert in_flight == held == slots.capacity
    assert_problem(response, 503, "overloaded")
    assert int(response.headers["retry-after"]) >= 1


def test_no_solve_slots_at_all(tmp_path: Path, dry_request: PlanRequest) -> None:
    app = create_app(_settings(tmp_path, max_concurrent_solves=0))
    with TestClient(app, raise_server_exceptions=False) as client:
        assert_problem(client.post("/plan", json=_body(dry_request)), 503, "overloaded")
        assert_problem(client.get("/ready"), 503, "not-ready")
        assert client.get("/health").status_code == 200


def test_request_deadline_answers_504(
    client: TestClient,
    app: FastAPI,
    request_factory: Callable[..., PlanRequest],
    route_settings: Callable[..., None],
) -> None:
    route_settings(request_deadline_s=0.1)
    long_solve = _body(request_factory(segment_length_m=10))
    assert_problem(client.post("/plan", json=long_solve), 504, "deadline")
    # The solver's time limit is capped at the time left, so the slot frees soon after.
    slots = runtime_of(app).pool.slots
    deadline = time.monotonic() + 30
    while slots.in_flight and time.monotonic() < deadline:
        time.sleep(0.05)
    assert slots.in_flight == 0


def test_api_key_when_configured(
    client: TestClient, dry_request: PlanRequest, route_settings: Callable[..., None]
) -> None:
    route_settings(api_key="s3cret")
    assert_problem(client.post("/plan", json=_body(dry_request)), 401, "unauthorized")
    wrong = client.post("/plan", json=_body(dry_request), headers={"X-API-Key": "guess"})
    assert_problem(wrong, 401, "unauthorized")
    right = client.post("/plan", json=_body(dry_request), headers={"X-API-Key": "s3cret"})
    assert right.status_code == 200
    assert client.get("/health").status_code == 200


def test_unknown_route_and_method_are_problems(client: TestClient) -> None:
    assert_problem(client.get("/nowhere"), 404, "not-found")
    assert_problem(client.get("/plan"), 405, "method-not-allowed")


def test_internal_error_hides_the_trace(client: TestClient, app: FastAPI) -> None:
    def broken() -> Runtime:
        raise RuntimeError("secret internals")

    app.dependency_overrides[get_runtime] = broken
    try:
        response = client.get("/timing")
    finally:
        del app.dependency_overrides[get_runtime]
    problem = assert_problem(response, 500, "internal")
    assert "secret" not in response.text
    assert "Traceback" not in problem["detail"]


# --- replan ----------------------------------------------------------------------------------


def test_replan_on_a_new_wet_stretch_keeps_within_adhesion(
    client: TestClient, app: FastAPI, dry_request: PlanRequest, dry_plan: dict[str, Any]
) -> None:
    state = _state_at(dry_plan, STATE_AT_M)
    body = {
        "plan_id": dry_plan["plan_id"],
        "state": state,
        "rail_conditions": _wet(*NEW_WET_SPAN_M),
    }
    response = client.post("/replan", json=body)
    assert response.status_code == 200, response.text
    assert "server-timing" in response.headers
    plan = response.json()
    _assert_physics(plan)
    assert plan["status"] == "optimal"
    assert plan["replanned_from"] == dry_plan["plan_id"]
    assert plan["plan_id"] != dry_plan["plan_id"]
    assert runtime_of(app).store.get(plan["plan_id"]) is not None

    nodes, segs = plan["profile"]["nodes"], plan["profile"]["segments"]
    assert nodes["position_m"][0] == pytest.approx(state["position_m"])
    assert nodes["position_m"][-1] == pytest.approx(dry_request.line.length_m)
    assert nodes["time_s"][0] == pytest.approx(state["elapsed_s"])
    assert nodes["speed_mps"][0] == pytest.approx(state["speed_mps"], abs=1e-4)
    assert nodes["time_s"][-1] == pytest.approx(dry_request.timetable.running_time_s, abs=1)

    starts = np.asarray(segs["start_m"])
    force = np.abs(np.asarray(segs["adhesion_force_n"]))
    limit = np.asarray(segs["adhesion_limit_n"])
    wet = (starts >= NEW_WET_SPAN_M[0]) & (starts < NEW_WET_SPAN_M[1])
    assert wet.any()
    assert {segs["rail_condition"][k] for k in np.flatnonzero(wet)} == {"low_adhesion"}
    assert np.all(force[wet] <= limit[wet] * (1 + FORCE_TOLERANCE))
    # The dry plan would have asked more of the wet rail than it can give.
    old = dry_plan["profile"]["segments"]
    old_starts = np.asarray(old["start_m"])
    ahead = (old_starts >= state["position_m"]) & (old_starts < NEW_WET_SPAN_M[1])
    wet_limit = np.interp(old_starts[ahead], starts, limit)
    assert np.max(np.abs(np.asarray(old["adhesion_force_n"])[ahead]) / wet_limit) > 1


def test_replan_with_the_plan_inline(
    client: TestClient, dry_request: PlanRequest, dry_plan: dict[str, Any]
) -> None:
    body = {
        "plan_request": _body(dry_request),
        "state": _state_at(dry_plan, STATE_AT_M),
        "rail_conditions": [],
    }
    response = client.post("/replan", json=body)
    assert response.status_code == 200, response.text
    plan = response.json()
    _assert_physics(plan)
    assert plan["replanned_from"] is None


@pytest.mark.parametrize("late_s", [60.0, 200.0], ids=["late", "past-arrival"])
def test_late_train_gets_the_fastest_run_delayed(
    client: TestClient, dry_request: PlanRequest, dry_plan: dict[str, Any], late_s: float
) -> None:
    state = _state_at(dry_plan, STATE_AT_M, late_s=late_s)
    body = {"plan_id": dry_plan["plan_id"], "state": state, "rail_conditions": []}
    response = client.post("/replan", json=body)
    assert response.status_code == 200, response.text
    plan = response.json()
    _assert_physics(plan)
    remaining_s = dry_request.timetable.running_time_s - state["elapsed_s"]
    assert plan["status"] == "delayed"
    assert plan["predicted_delay_s"] > 0
    assert plan["predicted_delay_s"] == pytest.approx(plan["running_time_s"] - remaining_s)
    assert plan["profile"]["nodes"]["time_s"][0] == pytest.approx(state["elapsed_s"])


def test_replan_too_fast_to_brake_gets_the_hardest_braking(
    client: TestClient, dry_plan: dict[str, Any]
) -> None:
    # 250 km/h at 5.9 km, 100 m before the 140 km/h restriction: no error, the hardest braking.
    state = {"position_m": 5_900.0, "speed_mps": 69.0, "elapsed_s": 170.0}
    body = {"plan_id": dry_plan["plan_id"], "state": state, "rail_conditions": []}
    response = client.post("/replan", json=body)
    assert response.status_code == 200, response.text
    plan = response.json()
    assert any("cannot brake in time" in w for w in plan["warnings"])
    failed = {c["name"] for c in plan["checks"] if c["enforced"] and not c["passed"]}
    assert failed == {"speed_limit"}
    speeds = plan["profile"]["nodes"]["speed_mps"]
    assert speeds[0] == pytest.approx(69.0)
    assert speeds[1] < speeds[0]


def test_unknown_plan_id_is_404(client: TestClient, dry_plan: dict[str, Any]) -> None:
    body = {"plan_id": "f" * 32, "state": _state_at(dry_plan, STATE_AT_M), "rail_conditions": []}
    problem = assert_problem(client.post("/replan", json=body), 404, "not-found")
    assert "plan_request" in problem["detail"]


@pytest.mark.parametrize(
    ("change", "field"),
    [
        (lambda b: b["state"].update(position_m=10_000.0), "state.position_m"),
        (lambda b: b["state"].update(position_m=12_000.0), "state.position_m"),
        (lambda b: b["state"].update(elapsed_s=700.0), "state.elapsed_s"),
        (lambda b: b["state"].update(speed_mps=-1.0), "state.speed_mps"),
        (lambda b: b.update(rail_conditions=_wet(9_000, 11_000)), "rail_conditions.0.end_m"),
        (lambda b: b.update(options={"horizon_m": 100.0}), "options.horizon_m"),
        (lambda b: b.update(options={"replan_mesh": "coarse"}), "options.replan_mesh"),
    ],
)
@pytest.mark.parametrize("inline", [False, True], ids=["by-id", "inline"])
def test_invalid_replan_names_the_field(
    client: TestClient,
    dry_request: PlanRequest,
    dry_plan: dict[str, Any],
    change: Callable[[dict[str, Any]], None],
    field: str,
    inline: bool,
) -> None:
    body: dict[str, Any] = {
        "plan_id": dry_plan["plan_id"],
        "state": _state_at(dry_plan, STATE_AT_M),
        "rail_conditions": [],
    }
    if inline:
        body["plan_request"] = _body(dry_request)
        del body["plan_id"]
    change(body)
    problem = assert_problem(client.post("/replan", json=body), 422, "validation")
    assert problem["errors"][0]["field"] == field
    assert problem["detail"].startswith(field)


@pytest.mark.parametrize("given", [(), ("plan_id", "plan_request")], ids=["neither", "both"])
def test_replan_needs_exactly_one_plan(
    client: TestClient,
    dry_request: PlanRequest,
    dry_plan: dict[str, Any],
    given: tuple[str, ...],
) -> None:
    body: dict[str, Any] = {"state": _state_at(dry_plan, STATE_AT_M), "rail_conditions": []}
    plans = {"plan_id": dry_plan["plan_id"], "plan_request": _body(dry_request)}
    body.update({key: plans[key] for key in given})
    problem = assert_problem(client.post("/replan", json=body), 422, "validation")
    assert problem["errors"][0]["field"] == "plan_id"
    assert "exactly one" in problem["detail"]


# --- OpenAPI ---------------------------------------------------------------------------------


def test_openapi_file_is_the_apps_spec(app: FastAPI) -> None:
    assert json.loads(OPENAPI_FILE.read_text()) == json.loads(json.dumps(app.openapi()))


def test_openapi_documents_every_problem(app: FastAPI) -> None:
    spec = app.openapi()
    ids = {op["operationId"] for path in spec["paths"].values() for op in path.values()}
    assert ids == {
        "plan",
        "replan",
        "simulate",
        "stored_plan",
        "plan_route",
        "submit_batch",
        "get_batch",
        "health",
        "ready",
        "metrics",
        "timing",
    }
    plan_op = spec["paths"]["/plan"]["post"]
    assert {"401", "413", "415", "422", "500", "503", "504"} <= set(plan_op["responses"])
    assert "404" in spec["paths"]["/replan"]["post"]["responses"]
    for path in spec["paths"].values():
        for op in path.values():
            for status, response in op["responses"].items():
                if int(status) >= 400:
                    assert list(response["content"]) == [PROBLEM_MEDIA_TYPE]
