"""`POST /simulate` and `eetc simulate`: a plan tracked in closed loop on the short example line."""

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

import solver.simulate
from schemas import TRAIN_PRESETS
from schemas.plan import PlanRequest, PlanResponse
from schemas.simulate import SimulateResponse
from service import simulation
from service.app import create_app
from service.cli import EXAMPLES_DIR, main
from service.settings import Settings
from solver.adhesion import creep_curve
from tests.service.conftest import assert_problem, runtime_of

SHORT_LINE = EXAMPLES_DIR / "short_line.json"
STEP_S = 0.01
ENERGY_TOLERANCE_KWH = 1e-6
PEAK_CREEP_MPS = creep_curve("dry").peak_creep_mps
ALL_VERY_LOW = [{"start_m": 0, "end_m": 10_000, "condition": "very_low_adhesion"}]
"""The whole short line on very low adhesion: a dry plan asks it for more than it can give."""
STOP_TOLERANCE_M = 0.5
"""How far from a stop (the line end included) the head may come to rest (m)."""
JOURNEY = {
    "stops": [{"position_m": 5_000, "name": "Midway", "dwell_s": 30}],
    "neutral_sections": [{"start_m": 6_500, "end_m": 6_600}],
    "tunnels": [{"start_m": 2_000, "end_m": 3_000, "drag_factor": 1.5}],
    "running_time_s": 460.0,
}
"""A stop on the short line's 120 km/h stretch, a neutral section and a tunnel; 460 s is 9 %
above the minimum (dwell included)."""


def _short_line(**changes: Any) -> dict[str, Any]:
    body: dict[str, Any] = json.loads(SHORT_LINE.read_text())
    body.update(changes)
    return body


def _journey() -> dict[str, Any]:
    """The short line as a journey (JOURNEY), dry."""
    body = _short_line(rail_conditions=[])
    for key in ("neutral_sections", "tunnels"):
        body["line"][key] = JOURNEY[key]
    body["timetable"].update(stops=JOURNEY["stops"], running_time_s=JOURNEY["running_time_s"])
    return body


@pytest.fixture(scope="module")
def app(tmp_path_factory: pytest.TempPathFactory) -> FastAPI:
    store = tmp_path_factory.mktemp("store") / "plans.sqlite3"
    return create_app(Settings(plan_store_path=str(store), max_concurrent_solves=2))


@pytest.fixture(scope="module")
def dry_request() -> dict[str, Any]:
    """The short example line, dry throughout."""
    return _short_line(rail_conditions=[])


@pytest.fixture(scope="module")
def dry_plan(client: TestClient, dry_request: dict[str, Any]) -> dict[str, Any]:
    response = client.post("/plan", json=dry_request)
    assert response.status_code == 200, response.text
    return dict(response.json())


def _simulate(client: TestClient, body: dict[str, Any]) -> SimulateResponse:
    response = client.post("/simulate", json={"step_s": STEP_S, **body})
    assert response.status_code == 200, response.text
    assert response.headers["server-timing"].startswith("simulate;dur=")
    return SimulateResponse.model_validate_json(response.content)


def _assert_energy_balance(run: SimulateResponse) -> None:
    net = run.traction_energy_kwh - run.regenerated_energy_kwh + run.auxiliary_energy_kwh
    assert run.energy_kwh == pytest.approx(net, abs=ENERGY_TOLERANCE_KWH)
    assert run.traction_energy_kwh > 0 and run.regenerated_energy_kwh >= 0


def _assert_series(run: SimulateResponse, length_m: float) -> None:
    ser = run.series
    n = len(ser.t_s)
    assert n > 2
    for name in type(ser).model_fields:
        assert len(getattr(ser, name)) == n, name
    assert ser.t_s[0] == 0 and ser.t_s[-1] == pytest.approx(run.arrival_time_s)
    # The plans end at a standstill: the train stands at the line end.
    assert run.end_stop_error_m is not None and abs(run.end_stop_error_m) < STOP_TOLERANCE_M
    assert ser.position_m[-1] == pytest.approx(length_m + run.end_stop_error_m)
    assert ser.speed_mps[-1] == 0 and run.end_speed_mps == 0
    assert all(b > a for a, b in zip(ser.t_s, ser.t_s[1:], strict=False))


# --- by plan_id and inline -------------------------------------------------------------------


def test_dry_plan_on_dry_rail_arrives_on_time_without_slip(
    client: TestClient, dry_request: dict[str, Any], dry_plan: dict[str, Any]
) -> None:
    run = _simulate(client, {"plan_id": dry_plan["plan_id"], "rail_conditions": []})
    running_time_s = dry_plan["running_time_s"]
    assert run.plan_id == dry_plan["plan_id"]
    assert run.reached_end and not run.warnings
    assert abs(run.arrival_time_s - running_time_s) <= 0.01 * running_time_s
    assert run.delay_s == pytest.approx(run.arrival_time_s - running_time_s)
    assert run.slip_time_s == 0 and run.slip_events == 0
    assert run.torque_cut_time_s == 0
    assert run.max_creep_speed_mps < PEAK_CREEP_MPS
    assert run.step_s == STEP_S
    assert run.steps == pytest.approx(run.arrival_time_s / STEP_S, abs=1)
    _assert_energy_balance(run)
    # Tracking the plan costs about what the plan said it would.
    assert run.energy_kwh == pytest.approx(dry_plan["energy_kwh"], rel=0.03)
    _assert_series(run, dry_request["line"]["length_m"])


def test_inline_plan_is_planned_stored_and_simulated(client: TestClient, app: FastAPI) -> None:
    request = _short_line()
    run = _simulate(client, {"plan_request": request})
    assert run.plan_id is not None
    record = runtime_of(app).store.get(run.plan_id)
    assert record is not None
    plan = PlanResponse.model_validate_json(record.response_json)
    assert PlanRequest.model_validate_json(record.request_json) == PlanRequest.model_validate(
        request
    )
    # The plan's own (partly wet) conditions: the adhesion-aware plan holds on them.
    assert run.reached_end
    assert abs(run.delay_s) <= 0.01 * plan.running_time_s
    assert run.slip_time_s == 0 and run.slip_events == 0
    _assert_energy_balance(run)
    _assert_series(run, request["line"]["length_m"])
    # The stored plan simulates to the same run.
    again = _simulate(client, {"plan_id": run.plan_id})
    assert again.energy_kwh == pytest.approx(run.energy_kwh, rel=1e-9)
    assert again.arrival_time_s == pytest.approx(run.arrival_time_s, rel=1e-9)


def test_dry_plan_slips_on_very_low_adhesion_and_anti_slip_limits_it(
    client: TestClient, dry_plan: dict[str, Any]
) -> None:
    body = {"plan_id": dry_plan["plan_id"], "rail_conditions": ALL_VERY_LOW}
    free = _simulate(client, {**body, "anti_slip": False})
    guarded = _simulate(client, {**body, "anti_slip": True})
    assert not free.anti_slip and guarded.anti_slip
    assert free.slip_time_s > 10 and free.slip_events >= 1
    assert free.max_creep_speed_mps > 5 * PEAK_CREEP_MPS  # the wheel runs away
    assert free.torque_cut_time_s == 0
    assert guarded.torque_cut_time_s > 0
    assert guarded.slip_time_s < 0.1 * free.slip_time_s
    assert guarded.max_creep_speed_mps < 1.5 * PEAK_CREEP_MPS
    assert guarded.creep_energy_kwh < 0.1 * free.creep_energy_kwh
    for run in (free, guarded):
        _assert_energy_balance(run)
        assert run.delay_s > 0  # the rail cannot give the plan's traction: late


def test_journey_stops_dwells_and_coasts_through_the_neutral_section(client: TestClient) -> None:
    request = _journey()
    run = _simulate(client, {"plan_request": request, "sample_s": 0.1})
    assert run.reached_end and not run.warnings
    (stop,) = run.stops
    dwell_s = JOURNEY["stops"][0]["dwell_s"]
    assert stop.name == "Midway" and abs(stop.stop_error_m) < STOP_TOLERANCE_M
    assert abs(stop.delay_s) < 1.0
    assert stop.departure_s - stop.arrival_s >= dwell_s
    assert stop.departure_s == pytest.approx(
        max(stop.planned_departure_s, stop.arrival_s + dwell_s), abs=STEP_S
    )
    ser = run.series
    t, x, v = (np.array(a) for a in (ser.t_s, ser.position_m, ser.speed_mps))
    standing = (t >= stop.arrival_s) & (t <= stop.departure_s)
    assert np.all(v[standing] < 0.05) and np.ptp(x[standing]) == 0
    assert t[standing][-1] - t[standing][0] >= dwell_s - 0.1
    # The motor is off from the head reaching the neutral section until the tail leaves it.
    off = (x > 6_550) & (x < 6_600 + TRAIN_PRESETS["CRH380AL"].length_m)
    assert off.sum() > 50 and np.all(np.array(ser.motor_force_n)[off] == 0)
    assert run.max_overspeed_mps < 0.05
    _assert_energy_balance(run)
    _assert_series(run, request["line"]["length_m"])


# --- problems --------------------------------------------------------------------------------


def test_unknown_plan_id_is_404(client: TestClient) -> None:
    problem = assert_problem(client.post("/simulate", json={"plan_id": "f" * 32}), 404, "not-found")
    assert "plan_request" in problem["detail"]
    assert problem["instance"] == "/simulate"


@pytest.mark.parametrize(
    ("change", "field"),
    [
        (lambda b: b.update(step_s=0.05), "step_s"),
        (lambda b: b.update(sample_s=0), "sample_s"),
        (
            lambda b: b.update(rail_conditions=[{"start_m": 0, "condition": "wet"}]),
            "rail_conditions.0.end_m",
        ),
        (
            lambda b: b.update(rail_conditions=[{**ALL_VERY_LOW[0], "end_m": 12_000}]),
            "rail_conditions.0.end_m",
        ),
        (lambda b: b.update(anti_slip_options={"torque_fraction": 2}), "torque_fraction"),
        (
            lambda b: b.update(
                anti_slip_options={"detect_creep_mps": 0.5, "restore_creep_mps": 1.0}
            ),
            "anti_slip_options.restore_creep_mps",
        ),
        (lambda b: b.update(colour="red"), "colour"),
    ],
)
@pytest.mark.parametrize("inline", [False, True], ids=["by-id", "inline"])
def test_invalid_simulation_names_the_field(
    client: TestClient,
    dry_request: dict[str, Any],
    dry_plan: dict[str, Any],
    change: Callable[[dict[str, Any]], None],
    field: str,
    inline: bool,
) -> None:
    body: dict[str, Any] = (
        {"plan_request": dry_request} if inline else {"plan_id": dry_plan["plan_id"]}
    )
    change(body)
    problem = assert_problem(client.post("/simulate", json=body), 422, "validation")
    assert problem["errors"][0]["field"].endswith(field)
    assert problem["detail"].startswith(problem["errors"][0]["field"])


@pytest.mark.parametrize("given", [(), ("plan_id", "plan_request")], ids=["neither", "both"])
def test_simulation_needs_exactly_one_plan(
    client: TestClient,
    dry_request: dict[str, Any],
    dry_plan: dict[str, Any],
    given: tuple[str, ...],
) -> None:
    plans = {"plan_id": dry_plan["plan_id"], "plan_request": dry_request}
    body = {key: plans[key] for key in given}
    problem = assert_problem(client.post("/simulate", json=body), 422, "validation")
    assert problem["errors"][0]["field"] == "plan_id"
    assert "exactly one" in problem["detail"]


def test_too_many_samples_is_422_before_any_solve(client: TestClient, app: FastAPI) -> None:
    # Nearly 2 h for 10 km sampled every 0.1 s: 105 000 samples. Refused before planning.
    body = {
        "plan_request": _short_line(timetable={"running_time_s": 7_000.0}),
        "sample_s": 0.1,
    }
    before = runtime_of(app).store.count()
    problem = assert_problem(client.post("/simulate", json=body), 422, "validation")
    assert problem["errors"][0]["field"] == "sample_s"
    assert "sample_s >=" in problem["detail"]
    assert runtime_of(app).store.count() == before


def test_infeasible_inline_plan_gives_the_minimum(client: TestClient) -> None:
    body = {"plan_request": _short_line(timetable={"running_time_s": 150.0})}
    problem = assert_problem(client.post("/simulate", json=body), 422, "infeasible")
    assert problem["infeasible_kind"] == "running_time"
    assert problem["minimum_running_time_s"] > 150


def test_full_solve_slots_answer_503(
    client: TestClient, app: FastAPI, dry_plan: dict[str, Any]
) -> None:
    slots = runtime_of(app).pool.slots
    held = 0
    while slots.try_acquire():
        held += 1
    try:
        response = client.post("/simulate", json={"plan_id": dry_plan["plan_id"]})
    finally:
        for _ in range(held):
            slots.release()
    assert_problem(response, 503, "overloaded")
    assert int(response.headers["retry-after"]) >= 1


def test_request_deadline_answers_504_and_frees_the_slot(
    client: TestClient,
    app: FastAPI,
    route_settings: Callable[..., None],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # A deadline of 2 ms (request + simulation) passes while the inline plan is being made.
    monkeypatch.setattr(simulation, "STEP_WALL_S", 0.0)
    route_settings(request_deadline_s=0.001, simulate_time_limit_s=0.001)
    body = {"plan_request": json.loads(SHORT_LINE.read_text())}
    problem = assert_problem(client.post("/simulate", json=body), 504, "deadline")
    assert "simulation" in problem["detail"]
    # The job's time limit is the time left, so the slot frees soon after.
    slots = runtime_of(app).pool.slots
    deadline = time.monotonic() + 30
    while slots.in_flight and time.monotonic() < deadline:
        time.sleep(0.05)
    assert slots.in_flight == 0


def test_simulation_time_limit_is_a_solver_failure(
    client: TestClient,
    dry_plan: dict[str, Any],
    route_settings: Callable[..., None],
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # No up-front refusal (its rule would refuse this run), so the run meets its time limit.
    monkeypatch.setattr(simulation, "STEP_WALL_S", 0.0)
    route_settings(simulate_time_limit_s=0.05)
    body = {"plan_id": dry_plan["plan_id"], "step_s": 0.001}
    problem = assert_problem(client.post("/simulate", json=body), 503, "solver-failure")
    assert "time limit" in problem["detail"] and "step_s" in problem["detail"]


def test_openapi_documents_simulate(app: FastAPI) -> None:
    op = app.openapi()["paths"]["/simulate"]["post"]
    assert op["operationId"] == "simulate"
    assert {"401", "404", "413", "415", "422", "503", "504"} <= set(op["responses"])
    ok = op["responses"]["200"]["content"]["application/json"]["schema"]
    assert ok["$ref"].endswith("/SimulateResponse")


# --- eetc simulate ---------------------------------------------------------------------------


def _write(path: Path, data: Any) -> Path:
    path.write_text(json.dumps(data))
    return path


def test_cli_simulate_plans_and_writes_the_run(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    request = _write(tmp_path / "dry.json", _short_line(rail_conditions=[]))
    out = tmp_path / "run.json"
    assert main(["simulate", str(request), "-o", str(out)]) == 0
    run = SimulateResponse.model_validate_json(out.read_text())
    assert run.reached_end and run.anti_slip
    assert run.slip_time_s == 0
    assert abs(run.delay_s) <= 0.01 * 360.0
    _assert_energy_balance(run)
    summary = capsys.readouterr().out
    for text in ("kWh net", "traction", "regenerated", "creep", "arrival", "delay", "slip"):
        assert text in summary
    assert "max creep speed" in summary and "wall time" in summary


def test_cli_simulate_a_journey(tmp_path: Path) -> None:
    request = _write(tmp_path / "journey.json", _journey())
    out = tmp_path / "run.json"
    assert main(["simulate", str(request), "-o", str(out)]) == 0
    run = SimulateResponse.model_validate_json(out.read_text())
    (stop,) = run.stops
    assert abs(stop.stop_error_m) < STOP_TOLERANCE_M
    assert stop.departure_s - stop.arrival_s >= JOURNEY["stops"][0]["dwell_s"]
    assert run.reached_end and abs(run.delay_s) < 1.0


def test_cli_simulate_a_saved_plan_on_other_rail(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    request = _write(tmp_path / "dry.json", _short_line(rail_conditions=[]))
    plan = tmp_path / "plan.json"
    assert main(["plan", str(request), "-o", str(plan)]) == 0
    rail = _write(tmp_path / "rc.json", ALL_VERY_LOW)
    out = tmp_path / "run.json"
    args = ["simulate", str(request), "--plan", str(plan), "--rail-conditions", str(rail)]
    assert main([*args, "--no-anti-slip", "-o", str(out)]) == 0
    run = SimulateResponse.model_validate_json(out.read_text())
    assert run.plan_id == PlanResponse.model_validate_json(plan.read_text()).plan_id
    assert not run.anti_slip
    assert run.slip_time_s > 10 and run.slip_events >= 1
    assert "anti-slip           off" in capsys.readouterr().out


@pytest.mark.parametrize(
    ("rail", "text"),
    [
        ([{"start_m": 0, "end_m": 12_000, "condition": "wet"}], "rail_conditions[0].end_m"),
        ({"rail_conditions": [{"start_m": 0, "end_m": 1, "condition": "icy"}]}, "condition"),
    ],
)
def test_cli_simulate_invalid_rail_conditions_exit_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], rail: Any, text: str
) -> None:
    request = _write(tmp_path / "dry.json", _short_line(rail_conditions=[]))
    path = _write(tmp_path / "rc.json", rail)
    assert main(["simulate", str(request), "--rail-conditions", str(path)]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "rc.json" in err and text in err


def test_cli_simulate_a_plan_of_another_line_exits_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    request = _short_line(rail_conditions=[])
    plan = tmp_path / "plan.json"
    assert main(["plan", str(_write(tmp_path / "a.json", request)), "-o", str(plan)]) == 0
    request["line"]["length_m"] = 9_000
    other = _write(tmp_path / "b.json", request)
    assert main(["simulate", str(other), "--plan", str(plan)]) == 2
    assert "ends at 10000 m" in capsys.readouterr().err


def test_cli_simulate_a_run_short_of_the_line_end_exits_1(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    real = solver.simulate.simulate

    def stalled(*args: Any, **kwargs: Any) -> SimulateResponse:
        run = real(*args, **kwargs)
        return run.model_copy(update={"reached_end": False, "warnings": ["timed out: stalled"]})

    monkeypatch.setattr(solver.simulate, "simulate", stalled)
    request = _write(tmp_path / "dry.json", _short_line(rail_conditions=[]))
    out = tmp_path / "run.json"
    assert main(["simulate", str(request), "-o", str(out)]) == 1
    assert "did not reach the line end" in capsys.readouterr().err
    assert out.is_file()


def test_cli_simulate_plot_writes_a_png(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    request = _write(tmp_path / "short.json", _short_line())
    png = tmp_path / "run.png"
    assert main(["simulate", str(request), "--plot", str(png)]) == 0
    assert png.read_bytes().startswith(b"\x89PNG\r\n\x1a\n")


def test_follow_the_advice_of_a_journey(client: TestClient) -> None:
    """A driver holding each merged advice line's regime stops at the stop and keeps the limits."""
    body = _journey()
    body["advice_options"] = {"min_duration_s": 20.0}
    planned = client.post("/plan", json=body)
    assert planned.status_code == 200, planned.text
    plan = PlanResponse.model_validate_json(planned.content)
    durations = [a.end_time_s - a.start_time_s for a in plan.advice]
    assert sorted(durations)[1] >= 20.0 - 0.05  # the final braking to rest alone may be shorter
    by_plan = _simulate(client, {"plan_id": plan.plan_id})
    by_advice = _simulate(client, {"plan_id": plan.plan_id, "follow": "advice"})
    assert by_advice.series.speed_mps != by_plan.series.speed_mps
    assert by_advice.reached_end and abs(by_advice.delay_s) < 5.0
    assert by_advice.max_overspeed_mps <= max(0.03, by_plan.max_overspeed_mps + 0.005)
    assert [s.name for s in by_advice.stops] == [s.name for s in plan.stops]
    assert all(abs(s.stop_error_m) < STOP_TOLERANCE_M for s in by_advice.stops)
