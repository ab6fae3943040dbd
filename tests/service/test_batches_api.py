"""`POST /batches` and `GET /batches/{id}` in-process, on a local Dask cluster of one worker: the
batch's plans are the ones /plan answers, an infeasible run reports its minimum running time, an
invalid run names its field, and none of them stops the others."""

from __future__ import annotations

import json
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

from schemas.plan import PlanRequest
from service.app import create_app
from service.settings import Settings
from tests.service.conftest import assert_problem

POLL_TIMEOUT_S = 120.0
INFEASIBLE_RUNNING_TIME_S = 200.0
"""Below the reference line's minimum (≈ 280 s)."""
JSONL = {"Content-Type": "application/jsonl"}


@pytest.fixture(scope="module")
def app(tmp_path_factory: pytest.TempPathFactory) -> FastAPI:
    store = tmp_path_factory.mktemp("batches") / "plans.sqlite3"
    return create_app(
        Settings(
            plan_store_path=str(store),
            max_concurrent_solves=1,
            batch_workers=1,
            access_log=False,
        )
    )


@pytest.fixture(scope="module")
def client(app: FastAPI) -> Iterator[TestClient]:
    with TestClient(app, raise_server_exceptions=False) as client:
        yield client


def _jsonl(runs: list[dict[str, Any]]) -> str:
    return "".join(json.dumps(run) + "\n" for run in runs)


def wait_for(client: TestClient, batch_id: str) -> dict[str, Any]:
    """The batch's report once every run has ended (fails after `POLL_TIMEOUT_S`)."""
    deadline = time.monotonic() + POLL_TIMEOUT_S
    while time.monotonic() < deadline:
        response = client.get(f"/batches/{batch_id}")
        assert response.status_code == 200, response.text
        report = dict(response.json())
        if report["status"] != "running":
            return report
        time.sleep(0.2)
    pytest.fail(f"batch {batch_id} did not end within {POLL_TIMEOUT_S:g} s")


@pytest.fixture(scope="module")
def requests(request_factory: Callable[..., PlanRequest]) -> dict[str, PlanRequest]:
    return {
        "dry": request_factory(),
        "wet": request_factory(rail_conditions=[(1_000.0, 4_000.0, "wet")]),
        "late": request_factory(running_time_s=INFEASIBLE_RUNNING_TIME_S),
        "conventional": request_factory(model="conventional"),
    }


@pytest.fixture(scope="module")
def batch(client: TestClient, requests: dict[str, PlanRequest]) -> dict[str, Any]:
    runs = [{"id": name, **r.model_dump(mode="json")} for name, r in requests.items()]
    runs.append(requests["dry"].model_dump(mode="json"))  # no id: its line number
    response = client.post("/batches", content=_jsonl(runs), headers=JSONL)
    assert response.status_code == 202, response.text
    accepted = response.json()
    assert accepted["runs"] == len(runs) == 5 and accepted["status"] == "running"
    assert response.headers["location"] == f"/batches/{accepted['batch_id']}"
    return wait_for(client, accepted["batch_id"])


def _by_id(report: dict[str, Any]) -> dict[str, dict[str, Any]]:
    return {r["id"]: r for r in report["results"]}


def test_every_run_ends_and_the_summary_counts_them(batch: dict[str, Any]) -> None:
    assert batch["status"] == "done"
    assert [r["index"] for r in batch["results"]] == list(range(5))
    assert list(_by_id(batch)) == ["dry", "wet", "late", "conventional", "5"]
    summary = batch["summary"]
    counts = (summary["runs"], summary["ended"], summary["planned"], summary["failed"])
    assert counts == (5, 5, 4, 1)
    assert summary["failures_by_kind"] == {"infeasible": 1}
    planned = [r["energy_kwh"] for r in batch["results"] if r["status"] == "planned"]
    assert summary["total_energy_kwh"] == pytest.approx(sum(planned))
    assert summary["mean_energy_kwh"] == pytest.approx(sum(planned) / 4)
    assert "local Dask cluster, 1 worker" in batch["engine"]


def test_batch_energies_are_the_plan_answers(
    client: TestClient, batch: dict[str, Any], requests: dict[str, PlanRequest]
) -> None:
    results = _by_id(batch)
    for name in ("dry", "wet", "conventional"):
        single = client.post("/plan", json=requests[name].model_dump(mode="json"))
        assert single.status_code == 200, single.text
        assert results[name]["status"] == "planned"
        assert results[name]["energy_kwh"] == pytest.approx(single.json()["energy_kwh"], rel=1e-9)
        assert results[name]["running_time_s"] == pytest.approx(single.json()["running_time_s"])
        assert results[name]["segments"] == single.json()["segments"]
    assert results["5"]["energy_kwh"] == pytest.approx(results["dry"]["energy_kwh"], rel=1e-9)
    assert results["wet"]["energy_kwh"] > results["dry"]["energy_kwh"]


def test_an_infeasible_run_reports_its_minimum_running_time(
    client: TestClient, batch: dict[str, Any], requests: dict[str, PlanRequest]
) -> None:
    late = _by_id(batch)["late"]
    assert late["status"] == "failed" and late["failure"] == "infeasible"
    single = assert_problem(
        client.post("/plan", json=requests["late"].model_dump(mode="json")), 422, "infeasible"
    )
    problem = late["problem"]
    assert problem["type"] == single["type"] and problem["status"] == 422
    assert problem["minimum_running_time_s"] == pytest.approx(single["minimum_running_time_s"])
    assert problem["minimum_running_time_s"] > INFEASIBLE_RUNNING_TIME_S
    assert problem["detail"] == single["detail"]


def test_a_batch_with_an_invalid_run_is_refused_naming_each(
    client: TestClient, requests: dict[str, PlanRequest]
) -> None:
    dry = requests["dry"].model_dump(mode="json")
    runs = [dry, {**dry, "timetable": {}}, dry, {**dry, "id": 7}]
    problem = assert_problem(
        client.post("/batches", content=_jsonl(runs) + "{not json\n", headers=JSONL),
        422,
        "validation",
    )
    fields = [e["field"] for e in problem["errors"]]
    assert fields == ["1.timetable.running_time_s", "3.id", "4"]
    assert problem["errors"][0]["message"].startswith("line 2: ")
    assert problem["errors"][2]["message"].startswith("line 5: not JSON")
    assert problem["detail"].startswith("3 of the batch's 5 runs are no valid requests")
    assert "run 1.timetable.running_time_s: line 2: " in problem["detail"]


def test_a_batch_plan_is_stored_and_replans(client: TestClient, batch: dict[str, Any]) -> None:
    dry = _by_id(batch)["dry"]
    stored = client.get(f"/plans/{dry['plan_id']}")
    assert stored.status_code == 200, stored.text
    assert stored.json()["energy_kwh"] == dry["energy_kwh"]
    nodes = stored.json()["profile"]["nodes"]
    k = len(nodes["position_m"]) // 2
    state = {
        key: nodes[col][k]
        for key, col in [
            ("position_m", "position_m"),
            ("speed_mps", "speed_mps"),
            ("elapsed_s", "time_s"),
        ]
    }
    replan = client.post("/replan", json={"plan_id": dry["plan_id"], "state": state})
    assert replan.status_code == 200, replan.text
    assert replan.json()["replanned_from"] == dry["plan_id"]


def test_a_json_array_is_a_batch_too(client: TestClient, requests: dict[str, PlanRequest]) -> None:
    runs = [requests["dry"].model_dump(mode="json")]
    response = client.post(
        "/batches", content=json.dumps(runs), headers={"Content-Type": "application/json"}
    )
    assert response.status_code == 202, response.text
    report = wait_for(client, response.json()["batch_id"])
    assert [r["id"] for r in report["results"]] == ["1"]
    assert report["results"][0]["status"] == "planned"


def test_duplicate_ids_refuse_the_batch(
    client: TestClient, requests: dict[str, PlanRequest]
) -> None:
    run = {"id": "a", **requests["dry"].model_dump(mode="json")}
    problem = assert_problem(
        client.post("/batches", content=_jsonl([run, run]), headers=JSONL), 422, "validation"
    )
    assert problem["errors"][0]["field"] == "1.id"
    assert "give every run its own id" in problem["errors"][0]["message"]


@pytest.mark.parametrize(
    ("body", "detail"),
    [
        ("", "holds no run"),
        ("\n\n", "holds no run"),
        ("[1, 2", "not a JSON array"),
    ],
)
def test_a_batch_that_cannot_be_read_is_refused_whole(
    client: TestClient, body: str, detail: str
) -> None:
    problem = assert_problem(
        client.post("/batches", content=body, headers=JSONL), 422, "validation"
    )
    assert detail in problem["detail"] and problem["errors"][0]["field"] == "body"


def test_too_many_runs_name_the_setting(
    client: TestClient, requests: dict[str, PlanRequest], route_settings: Callable[..., None]
) -> None:
    route_settings(batch_max_runs=2)
    runs = [requests["dry"].model_dump(mode="json")] * 3
    problem = assert_problem(
        client.post("/batches", content=_jsonl(runs), headers=JSONL), 422, "validation"
    )
    assert "3 runs, above the limit of 2 (EETC_BATCH_MAX_RUNS)" in problem["detail"]


def test_a_batch_needs_json_lines(client: TestClient) -> None:
    problem = assert_problem(
        client.post("/batches", content="a,b", headers={"Content-Type": "text/csv"}),
        415,
        "unsupported-media-type",
    )
    assert "application/jsonl" in problem["detail"]


def test_a_batch_needs_the_api_key(
    client: TestClient, route_settings: Callable[..., None], requests: dict[str, PlanRequest]
) -> None:
    route_settings(api_key="s3cret-key")
    body = _jsonl([requests["dry"].model_dump(mode="json")])
    assert_problem(client.post("/batches", content=body, headers=JSONL), 401, "unauthorized")
    assert_problem(client.get("/batches/whatever"), 401, "unauthorized")
    keyed = client.post("/batches", content=body, headers={**JSONL, "X-API-Key": "s3cret-key"})
    assert keyed.status_code == 202, keyed.text


def test_unknown_batch_and_plan_are_404(client: TestClient) -> None:
    assert (
        "submit it again" in assert_problem(client.get("/batches/nope"), 404, "not-found")["detail"]
    )
    assert_problem(client.get("/plans/nope"), 404, "not-found")


def test_the_batch_body_has_its_own_size_limit(tmp_path: Path) -> None:
    settings = Settings(
        plan_store_path=str(tmp_path / "plans.sqlite3"),
        max_concurrent_solves=0,
        max_body_bytes=1_000,
        batch_max_body_bytes=5_000,
        access_log=False,
    )
    with TestClient(create_app(settings), raise_server_exceptions=False) as client:
        problem = assert_problem(
            client.post("/batches", content="x" * 6_000, headers=JSONL), 413, "body-too-large"
        )
        assert (
            "5000 bytes" in problem["detail"] and "EETC_BATCH_MAX_BODY_BYTES" in problem["detail"]
        )
        # Below its limit a batch body is read (and refused only for what it holds).
        small = assert_problem(
            client.post("/batches", content="[" + "x" * 2_000, headers=JSONL), 422, "validation"
        )
        assert small["errors"][0]["field"] == "body"


@pytest.mark.slow
def test_the_service_runs_batches_on_a_cluster_address(
    scheduler: str, tmp_path: Path, requests: dict[str, PlanRequest]
) -> None:
    settings = Settings(
        plan_store_path=str(tmp_path / "plans.sqlite3"),
        max_concurrent_solves=1,
        batch_cluster=scheduler,
        access_log=False,
    )
    runs = [{"id": name, **requests[name].model_dump(mode="json")} for name in ("dry", "late")]
    with TestClient(create_app(settings), raise_server_exceptions=False) as client:
        response = client.post("/batches", content=_jsonl(runs), headers=JSONL)
        assert response.status_code == 202, response.text
        report = wait_for(client, response.json()["batch_id"])
        single = client.post("/plan", json=requests["dry"].model_dump(mode="json"))
    assert report["engine"] == f"Dask scheduler {scheduler}"
    results = _by_id(report)
    assert results["dry"]["energy_kwh"] == pytest.approx(single.json()["energy_kwh"], rel=1e-9)
    assert results["late"]["problem"]["minimum_running_time_s"] > INFEASIBLE_RUNNING_TIME_S


def test_a_service_stopped_mid_batch_leaves_it_interrupted(tmp_path: Path) -> None:
    from service.examples import EXAMPLES_DIR

    store = tmp_path / "plans.sqlite3"
    settings = Settings(plan_store_path=str(store), max_concurrent_solves=1, batch_workers=1)
    long_run = json.loads((EXAMPLES_DIR / "line_100km_wet.json").read_text())
    body = _jsonl([long_run] * 8)
    with TestClient(create_app(settings), raise_server_exceptions=False) as client:
        batch_id = client.post("/batches", content=body, headers=JSONL).json()["batch_id"]
        deadline = time.monotonic() + POLL_TIMEOUT_S
        while not client.get(f"/batches/{batch_id}").json()["results"]:
            assert time.monotonic() < deadline, "no run ended"
            time.sleep(0.1)
    # The service stopped with runs left; another on the same store reads what it kept.
    with TestClient(create_app(settings), raise_server_exceptions=False) as client:
        report = client.get(f"/batches/{batch_id}").json()
    assert report["status"] == "interrupted"
    assert 1 <= report["summary"]["ended"] < 8
    assert all(r["status"] == "planned" for r in report["results"])


def test_a_batch_not_heard_of_for_a_while_is_interrupted(app: FastAPI, client: TestClient) -> None:
    from service.batch import STALE_AFTER_S, BatchState
    from service.store import BatchRecord
    from tests.service.conftest import runtime_of

    store = runtime_of(app).store
    now = time.time()
    for batch_id, seen in [("lost", now - STALE_AFTER_S - 60), ("alive", now - 1)]:
        state = BatchState(
            runs=3,
            ids=["a", "b", "c"],
            status="running",
            engine="local Dask cluster",
            started_at=now - 3_600,
            heartbeat_at=seen,
            replica="elsewhere:1",
        )
        store.put_batch(BatchRecord(batch_id, state.started_at, state.model_dump_json()))
    lost = client.get("/batches/lost").json()
    assert lost["status"] == "interrupted"
    assert lost["summary"]["wall_time_s"] == pytest.approx(3_600 - STALE_AFTER_S - 60, abs=5)
    assert client.get("/batches/alive").json()["status"] == "running"
