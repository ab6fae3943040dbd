"""Two real service processes (uvicorn on 127.0.0.1) on one PostgreSQL plan store, as replicas
behind a load balancer: a plan made on one is re-planned by `plan_id` on the other, with the same
answer, and a replica killed in the middle of a burst loses no acknowledged plan.

Skips where no PostgreSQL is reachable (fails under CI=true: `.ci/run` starts one).
"""

from __future__ import annotations

import itertools
import json
import threading
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from schemas.plan import PlanRequest
from tests.postgres import fresh_schema
from tests.service.live import ROOT, LiveServer, alive

pytestmark = pytest.mark.slow

STATE_AT_M = 5_000.0
"""Mid-line on the 10 km reference line."""
WET_SPAN = {"start_m": 1_000.0, "end_m": 8_000.0, "condition": "wet"}
KILL_AFTER_ACKNOWLEDGED = 10
"""Plans answered 200 (on either replica) before one replica is killed; the clients go on."""
CLIENTS = 2
BURST_TIMEOUT_S = 90.0
ORPHAN_TIMEOUT_S = 10.0


@pytest.fixture(scope="module")
def store_url() -> Iterator[str]:
    with fresh_schema() as url:
        yield url


def _replica(tmp: Path, store_url: str) -> LiveServer:
    return LiveServer(
        tmp,
        env={
            "EETC_STORE_URL": store_url,
            "EETC_MAX_CONCURRENT_SOLVES": "1",
            "EETC_BATCH_WORKERS": "1",
            "EETC_ACCESS_LOG": "false",
            "PYTHONPATH": str(ROOT),
        },
    )


@pytest.fixture(scope="module")
def replicas(
    tmp_path_factory: pytest.TempPathFactory, store_url: str
) -> Iterator[tuple[LiveServer, LiveServer]]:
    a = _replica(tmp_path_factory.mktemp("replica-a"), store_url)
    b = _replica(tmp_path_factory.mktemp("replica-b"), store_url)
    a.start()
    try:
        b.start()
        try:
            yield a, b
        finally:
            b.stop()
    finally:
        a.stop()
        if a.proc is not None:
            a.kill_leftovers()


def _post(url: str, body: dict[str, Any]) -> dict[str, Any]:
    response = httpx.post(url, json=body, timeout=60)
    assert response.status_code == 200, response.text
    return dict(response.json())


def _replan_body(plan: dict[str, Any]) -> dict[str, Any]:
    nodes = plan["profile"]["nodes"]
    k = int(np.argmin(np.abs(np.asarray(nodes["position_m"]) - STATE_AT_M)))
    state = {
        "position_m": nodes["position_m"][k],
        "speed_mps": nodes["speed_mps"][k],
        "elapsed_s": nodes["time_s"][k],
    }
    return {"plan_id": plan["plan_id"], "state": state, "rail_conditions": [WET_SPAN]}


def test_both_replicas_report_the_shared_store(replicas: tuple[LiveServer, LiveServer]) -> None:
    reports = [httpx.get(f"{r.url}/ready", timeout=10).json()["store"] for r in replicas]
    assert reports[0]["kind"] == reports[1]["kind"] == "postgresql"
    assert reports[0]["location"] == reports[1]["location"]
    assert "schema eetc_test_" in reports[0]["location"]


def test_a_replan_on_the_other_replica_gives_the_same_answer(
    replicas: tuple[LiveServer, LiveServer], request_factory: Callable[..., PlanRequest]
) -> None:
    a, b = replicas
    body = request_factory(rail_conditions=[(1_000.0, 4_000.0, "wet")]).model_dump(mode="json")
    planned = _post(f"{a.url}/plan", body)
    replan = _replan_body(planned)
    on_b = _post(f"{b.url}/replan", replan)
    on_a = _post(f"{a.url}/replan", replan)
    assert on_a["replanned_from"] == on_b["replanned_from"] == planned["plan_id"]
    assert on_b["plan_id"] != on_a["plan_id"]
    assert on_b["status"] == on_a["status"] == "optimal"
    assert on_b["energy_kwh"] == pytest.approx(on_a["energy_kwh"], rel=1e-9)
    assert on_b["profile"] == on_a["profile"]
    assert on_b["advice"] == on_a["advice"]
    # The re-plan made on B is stored too: A re-plans from it.
    again = _post(f"{a.url}/replan", {**replan, "plan_id": on_b["plan_id"]})
    assert again["replanned_from"] == on_b["plan_id"]


def test_unknown_plan_is_404_on_both(replicas: tuple[LiveServer, LiveServer]) -> None:
    body = {"plan_id": "0" * 32, "state": {"position_m": 10.0, "speed_mps": 1.0, "elapsed_s": 1.0}}
    for replica in replicas:
        response = httpx.post(f"{replica.url}/replan", json=body, timeout=30)
        assert response.status_code == 404, response.text


def test_a_batch_posted_to_one_replica_is_followed_on_the_other(
    replicas: tuple[LiveServer, LiveServer], request_factory: Callable[..., PlanRequest]
) -> None:
    a, b = replicas
    dry = request_factory().model_dump(mode="json")
    late = request_factory(running_time_s=200.0).model_dump(mode="json")
    body = "".join(json.dumps(run) + "\n" for run in [{"id": "dry", **dry}, {"id": "late", **late}])
    accepted = httpx.post(
        f"{a.url}/batches", content=body, headers={"Content-Type": "application/jsonl"}, timeout=60
    )
    assert accepted.status_code == 202, accepted.text
    batch_id = accepted.json()["batch_id"]
    deadline = time.monotonic() + BURST_TIMEOUT_S
    while time.monotonic() < deadline:
        report = httpx.get(f"{b.url}/batches/{batch_id}", timeout=10)
        assert report.status_code == 200, report.text
        if report.json()["status"] != "running":
            break
        time.sleep(0.2)
    results = {r["id"]: r for r in report.json()["results"]}
    assert report.json()["status"] == "done"
    single = _post(f"{b.url}/plan", dry)
    assert results["dry"]["energy_kwh"] == pytest.approx(single["energy_kwh"], rel=1e-9)
    refused = httpx.post(f"{b.url}/plan", json=late, timeout=60).json()
    assert results["late"]["problem"]["minimum_running_time_s"] == pytest.approx(
        refused["minimum_running_time_s"]
    )
    # The batch's plan is in the shared store: B re-plans it.
    stored = httpx.get(f"{b.url}/plans/{results['dry']['plan_id']}", timeout=10)
    assert stored.status_code == 200
    replanned = _post(f"{b.url}/replan", _replan_body(stored.json()))
    assert replanned["replanned_from"] == results["dry"]["plan_id"]


def test_a_replica_killed_mid_burst_loses_no_acknowledged_plan(
    replicas: tuple[LiveServer, LiveServer], request_factory: Callable[..., PlanRequest]
) -> None:
    a, b = replicas
    body = request_factory().model_dump(mode="json")
    acknowledged: list[tuple[str, str]] = []  # (replica, plan_id)
    sample: list[dict[str, Any]] = []
    lock = threading.Lock()
    killed = threading.Event()
    stop = threading.Event()

    def client(first: int) -> None:
        # Round robin over both replicas, as a load balancer would; after the kill, B alone.
        targets = itertools.cycle([a, b] if first == 0 else [b, a])
        with httpx.Client(timeout=30) as c:
            while not stop.is_set():
                target = next(targets)
                if killed.is_set() and target is a:
                    continue
                try:
                    response = c.post(f"{target.url}/plan", json=body)
                except httpx.TransportError:
                    continue
                if response.status_code == 200:
                    with lock:
                        sample[:] = sample or [response.json()]
                        acknowledged.append((target.url, response.json()["plan_id"]))

    clients = [threading.Thread(target=client, args=(k,)) for k in range(CLIENTS)]
    for t in clients:
        t.start()
    try:
        deadline = time.monotonic() + BURST_TIMEOUT_S
        while len(acknowledged) < KILL_AFTER_ACKNOWLEDGED and time.monotonic() < deadline:
            time.sleep(0.01)
        children = a.kill()
        killed.set()
        before_kill = len(acknowledged)
        # The burst goes on against B for a few more plans.
        while len(acknowledged) < before_kill + 4 and time.monotonic() < deadline:
            time.sleep(0.01)
    finally:
        stop.set()
        for t in clients:
            t.join()
    try:
        deadline = time.monotonic() + ORPHAN_TIMEOUT_S
        while any(alive(pid) for pid in children) and time.monotonic() < deadline:
            time.sleep(0.1)
        assert not any(alive(pid) for pid in children)
    finally:
        a.kill_leftovers()

    assert before_kill >= KILL_AFTER_ACKNOWLEDGED
    assert {url for url, _ in acknowledged[:before_kill]} == {a.url, b.url}
    assert len(acknowledged) >= before_kill + 4
    # Every plan is of the same request, so one mid-line state fits them all.
    replan = _replan_body(sample[0])
    with httpx.Client(timeout=60) as c:
        for _, plan_id in acknowledged:
            planned = c.post(f"{b.url}/replan", json={**replan, "plan_id": plan_id})
            assert planned.status_code == 200, (plan_id, planned.text)
            assert planned.json()["replanned_from"] == plan_id
