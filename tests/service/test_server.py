"""`eetc serve`: what it hands uvicorn, and two live workers on 127.0.0.1 behind it: /metrics
sums both, a killed worker's live gauge goes with it, every line on stderr is JSON."""

from __future__ import annotations

import json
import os
import signal
import time
from collections.abc import Iterable, Iterator
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path
from typing import Any

import httpx
import pytest

from service import server
from service.examples import SHORT_LINE
from service.logs import uvicorn_log_config
from service.settings import Settings
from tests.service.conftest import metric_samples
from tests.service.live import LiveServer, alive

WORKERS = 2
BATCH = 10
"""/health requests sent at once, each on its own connection, so that either worker may answer."""
CLIENTS = 5
PLANS = 3
SCRAPES = 4
"""/metrics answers checked at least, and until each worker has given one."""
WAIT_S = 60.0
PLAN_BODY: dict[str, Any] = json.loads(SHORT_LINE.read_text())


# --- the launcher ------------------------------------------------------------------------------


def test_serve_hands_uvicorn_the_settings_and_a_metrics_dir(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    runs: list[dict[str, Any]] = []

    def run(app: str, **kwargs: Any) -> None:
        metrics_dir = Path(os.environ[server.MULTIPROC_DIR_ENV])
        runs.append({"app": app, "dir": metrics_dir, "empty": not any(metrics_dir.iterdir())})
        runs[-1].update(kwargs)

    monkeypatch.setattr(server.uvicorn, "run", run)
    monkeypatch.setattr(server, "get_settings", lambda: Settings(limit_concurrency=7, workers=2))
    monkeypatch.delenv(server.MULTIPROC_DIR_ENV, raising=False)
    server.serve()
    server.serve(workers=3)
    first, second = runs
    assert first["app"] == "service.app:app"
    assert first["limit_concurrency"] is None  # the app enforces EETC_LIMIT_CONCURRENCY itself
    assert (first["workers"], second["workers"]) == (2, 3)
    assert first["access_log"] is False
    assert first["log_config"] == uvicorn_log_config()
    # A fresh, empty directory per run, removed with its server.
    assert first["empty"] and second["empty"] and first["dir"] != second["dir"]
    assert not first["dir"].exists() and not second["dir"].exists()
    assert server.MULTIPROC_DIR_ENV not in os.environ


# --- two live workers --------------------------------------------------------------------------


@pytest.fixture(scope="module")
def workers(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    """`eetc serve --workers 2`, solving in one thread per worker (the metrics are the web
    processes' own); TMPDIR puts the metrics directory where a test can see it."""
    tmp = tmp_path_factory.mktemp("workers")
    env = {"EETC_SOLVER_MODE": "thread", "EETC_MAX_CONCURRENT_SOLVES": "1", "TMPDIR": str(tmp)}
    live = LiveServer(tmp, serve_args=["--workers", str(WORKERS)], env=env)
    live.start()
    try:
        yield live
    finally:
        live.stop()
        live.kill_leftovers()


def _answered_by(live: LiveServer, request_ids: Iterable[str]) -> dict[str, int]:
    """The pid of the worker that answered each request, from the access log."""
    wanted = set(request_ids)
    deadline = time.monotonic() + WAIT_S
    while time.monotonic() < deadline:
        found = {
            line["request_id"]: line["pid"]
            for line in live.log_lines()
            if line.get("request_id") in wanted
        }
        if len(found) == len(wanted):
            return found
        time.sleep(0.05)
    pytest.fail(f"no access line for {sorted(wanted - set(found))}")


def _get(live: LiveServer, path: str, request_id: str) -> httpx.Response:
    """A GET on a connection of its own."""
    return httpx.get(f"{live.url}{path}", headers={"X-Request-ID": request_id}, timeout=30)


def _metrics_dir(live: LiveServer) -> Path:
    (found,) = live.tmp.glob("eetc-metrics-*")
    return found


def _live_gauge_pids(metrics_dir: Path) -> set[int]:
    return {int(p.stem.rsplit("_", 1)[1]) for p in metrics_dir.glob("gauge_livesum_*.db")}


def _health_from_every_worker(live: LiveServer) -> tuple[int, dict[str, int]]:
    """/health in batches until every worker has answered: the count sent, who answered each."""
    answered: dict[str, int] = {}
    deadline = time.monotonic() + WAIT_S
    with ThreadPoolExecutor(CLIENTS) as pool:
        while len(set(answered.values())) < WORKERS and time.monotonic() < deadline:
            ids = [f"health-{len(answered) + k}" for k in range(BATCH)]
            responses = list(pool.map(lambda rid: _get(live, "/health", rid), ids))
            assert [r.status_code for r in responses] == [200] * BATCH
            answered |= _answered_by(live, ids)
    assert len(set(answered.values())) == WORKERS, "one worker answered every request"
    return len(answered), answered


HEALTH_200 = ("eetc_http_requests_total", 'route="/health"', 'status="200"')


@pytest.mark.slow
def test_metrics_sum_every_worker(workers: LiveServer) -> None:
    sent, _ = _health_from_every_worker(workers)
    for k in range(PLANS):
        plan = httpx.post(f"{workers.url}/plan", json=PLAN_BODY, timeout=60)
        assert plan.status_code == 200, (k, plan.text)

    scraped_by: set[int] = set()
    for k in range(10 * SCRAPES):
        if k >= SCRAPES and len(scraped_by) == WORKERS:
            break
        response = _get(workers, "/metrics", f"scrape-{k}")
        assert response.status_code == 200
        samples = metric_samples(response.text)
        assert samples[HEALTH_200] == sent, f"scrape {k}: {samples[HEALTH_200]:g} of {sent}"
        assert samples[("eetc_http_requests_total", 'route="/plan"', 'status="200"')] == PLANS
        assert samples[("eetc_solve_duration_seconds_count",)] == PLANS
        assert samples[("eetc_solves_in_flight",)] == 0
        scraped_by.add(_answered_by(workers, [f"scrape-{k}"])[f"scrape-{k}"])
    assert len(scraped_by) == WORKERS, "every scrape reached the same worker"


@pytest.mark.slow
def test_a_killed_workers_live_gauge_goes_and_its_counts_stay(workers: LiveServer) -> None:
    _health_from_every_worker(workers)
    sent = metric_samples(_get(workers, "/metrics", "before-kill").text)[HEALTH_200]
    metrics_dir = _metrics_dir(workers)
    before = _live_gauge_pids(metrics_dir)
    assert len(before) == WORKERS and all(alive(pid) for pid in before)
    victim = min(before)
    os.kill(victim, signal.SIGKILL)
    # uvicorn starts a new worker; its start drops the dead one's live gauge.
    deadline = time.monotonic() + WAIT_S
    while victim in (pids := _live_gauge_pids(metrics_dir)) or len(pids) != WORKERS:
        assert time.monotonic() < deadline, f"live gauges {pids} after {victim} was killed"
        time.sleep(0.1)
    assert not alive(victim)
    for k in range(SCRAPES):
        samples = metric_samples(_get(workers, "/metrics", f"after-kill-{k}").text)
        assert samples[HEALTH_200] == sent
        assert samples[("eetc_solves_in_flight",)] == 0


@pytest.mark.slow
def test_every_line_on_stderr_is_json(workers: LiveServer) -> None:
    assert _get(workers, "/health", "last").status_code == 200
    _answered_by(workers, ["last"])
    workers.stop()
    lines = workers.log_lines()  # fails on a line that is not JSON
    assert all({"ts", "level", "logger", "pid", "message"} <= set(line) for line in lines)
    by_logger = {line["logger"] for line in lines}
    assert {"uvicorn.error", "service.access"} <= by_logger
    messages = [line["message"] for line in lines if line["logger"] == "uvicorn.error"]
    assert "Application startup complete." in messages
    assert any(m.startswith("Finished server process") for m in messages)
    # The launcher removed the metrics directory with the server.
    assert not list(workers.tmp.glob("eetc-metrics-*"))


def test_one_worker_stopped_by_sigterm_removes_its_metrics_dir(tmp_path: Path) -> None:
    """uvicorn raises the SIGTERM it shut down on again; the launcher still cleans up and
    exits with the signal's shell status."""
    live = LiveServer(tmp_path, serve_args=["--workers", "1"], env={"TMPDIR": str(tmp_path)})
    live.start()
    try:
        assert _metrics_dir(live).is_dir()
        live.stop()
    finally:
        live.kill_leftovers()
    assert live.proc is not None and live.proc.returncode == 128 + signal.SIGTERM
    assert not list(tmp_path.glob("eetc-metrics-*"))
