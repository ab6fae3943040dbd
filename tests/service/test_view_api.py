"""The plan page's routes in-process: the page and its files, the chart library from the plotly
package, the bundled examples, and `GET /plans/{plan_id}/route` computed from the request."""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Callable
from importlib import resources
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient

import service.routes.view
from service.app import create_app
from service.examples import EXAMPLES_DIR
from service.settings import Settings
from tests.service.conftest import assert_problem


@pytest.fixture(scope="module")
def app(tmp_path_factory: pytest.TempPathFactory) -> FastAPI:
    store = tmp_path_factory.mktemp("store") / "plans.sqlite3"
    return create_app(Settings(plan_store_path=str(store)))


@pytest.fixture(scope="module")
def journey(client: TestClient) -> tuple[dict[str, Any], dict[str, Any]]:
    """The regional journey planned, and its route."""
    body = (EXAMPLES_DIR / "journey_regional_60km.json").read_text()
    planned = client.post("/plan", content=body, headers={"Content-Type": "application/json"})
    assert planned.status_code == 200, planned.text
    plan = planned.json()
    route = client.get(f"/plans/{plan['plan_id']}/route")
    assert route.status_code == 200, route.text
    return plan, route.json()


def test_the_page_is_one_static_file_with_a_strict_policy(client: TestClient) -> None:
    for path in ("/view", "/view/0123abcd"):
        page = client.get(path)
        assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
        policy = page.headers["content-security-policy"]
        assert "script-src 'self'" in policy and "unsafe-eval" not in policy
        assert '<script src="/view/assets/plotly.min.js">' in page.text
        assert "http" not in page.text  # nothing from elsewhere: a cab is often offline
    assert_problem(client.get("/view/not%20an%20id"), 422, "validation")


def test_the_chart_library_is_the_installed_plotly_package(client: TestClient) -> None:
    served = client.get("/view/assets/plotly.min.js")
    assert served.status_code == 200
    shipped = resources.files("plotly") / "package_data" / "plotly.min.js"
    assert served.content == shipped.read_bytes()
    assert served.headers["content-type"].startswith("text/javascript")
    for name in ("view.js", "view.css"):
        asset = client.get(f"/view/assets/{name}")
        assert (
            asset.status_code == 200
            and asset.content == (Path(service.routes.view.VIEW_DIR) / name).read_bytes()
        )
    problem = assert_problem(client.get("/view/assets/secret.py"), 404, "not-found")
    assert "view.css" in problem["detail"]


def test_without_plotly_the_page_names_the_extra(
    client: TestClient, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(service.routes.view, "plotly_js", lambda: None)
    problem = assert_problem(client.get("/view/assets/plotly.min.js"), 404, "not-found")
    assert "eetc-advisory[view]" in problem["detail"]


def test_the_examples_are_the_bundled_requests(client: TestClient) -> None:
    names = client.get("/view/examples").json()
    assert names == sorted(p.name for p in EXAMPLES_DIR.glob("*.json"))
    short = client.get("/view/examples/short_line.json").json()
    assert short["line"]["length_m"] == 10_000
    assert_problem(client.get("/view/examples/..%2Fsettings.py"), 404, "not-found")


def test_the_route_of_a_journey(journey: tuple[dict[str, Any], dict[str, Any]]) -> None:
    plan, route = journey
    nodes, seg = plan["profile"]["nodes"], plan["profile"]["segments"]
    request = json.loads((EXAMPLES_DIR / "journey_regional_60km.json").read_text())
    assert route["plan_id"] == plan["plan_id"]
    assert [s["name"] for s in route["stops"]] == [s["name"] for s in request["timetable"]["stops"]]
    assert [p["name"] for p in route["timing_points"]] == [
        p["name"] for p in request["timetable"]["timing_points"]
    ]
    assert len(route["altitude_m"]) == len(nodes["position_m"])
    assert len(route["gradient_permille"]) == len(route["line_limit_kmh"]) == len(seg["start_m"])
    # Altitude is the line's gradients integrated at the head.
    grades = request["line"]["gradients"]
    ends = [g["start_m"] for g in grades[1:]] + [request["line"]["length_m"]]
    pieces = zip(grades, ends, strict=True)
    rise = sum((e - g["start_m"]) * g["gradient_permille"] / 1000 for g, e in pieces)
    assert route["altitude_m"][0] == 0 and route["altitude_m"][-1] == pytest.approx(rise)
    # The train-length limit holds a lower limit until the tail clears it: never above the
    # head's, below it somewhere after each rise.
    effective = 3.6 * np.minimum(nodes["speed_limit_mps"][:-1], nodes["speed_limit_mps"][1:])
    head = np.asarray(route["line_limit_kmh"])
    assert (effective <= head + 1e-6).all()
    assert (effective < head - 1).sum() > 0
    assert route["train_length_m"] > 0


def test_the_route_follows_the_api_key_rule(
    client: TestClient,
    journey: tuple[dict[str, Any], dict[str, Any]],
    route_settings: Callable[..., None],
) -> None:
    plan_id = journey[0]["plan_id"]
    assert_problem(client.get("/plans/" + "e" * 32 + "/route"), 404, "not-found")
    route_settings(api_key="s3cret")
    assert_problem(client.get(f"/plans/{plan_id}/route"), 401, "unauthorized")
    ok = client.get(f"/plans/{plan_id}/route", headers={"Authorization": "Bearer s3cret"})
    assert ok.status_code == 200
    assert client.get("/view").status_code == 200  # the page holds no data: it stays open


def test_a_plan_stored_by_an_earlier_version_is_a_422(
    app: FastAPI, client: TestClient, journey: tuple[dict[str, Any], dict[str, Any]]
) -> None:
    plan, _ = journey
    store = app.state.runtime.store
    record = store.get(plan["plan_id"])
    old = json.loads(record.response_json)
    for line in old["advice"]:  # advice lines before they carried times and reasons
        for key in ("start_time_s", "end_time_s", "reason", "regen_share"):
            del line[key]
    store.put(
        dataclasses.replace(record, plan_id="old" + record.plan_id, response_json=json.dumps(old))
    )
    problem = assert_problem(client.get(f"/plans/old{plan['plan_id']}/route"), 422, "validation")
    assert "POST /plan" in problem["detail"] or "POST /plan" in str(problem["errors"])
