"""`eetc batch`: a timetable planned on a local Dask cluster and on a real one (a scheduler and
workers started on 127.0.0.1); the results are the plans /plan makes, every failure is reported
with its problem, and the summary counts them."""

from __future__ import annotations

import json
import socket
from pathlib import Path
from typing import Any

import pytest

from schemas.plan import PlanRequest
from service import engine
from service.cli import EXIT_ERROR, EXIT_INFEASIBLE, EXIT_INVALID, EXIT_OK, main
from service.examples import SHORT_LINE
from service.worker import PlanJob, Solved, run

INFEASIBLE_S = 200.0
"""Below the short line's minimum running time (324.7 s)."""


def _runs() -> list[dict[str, Any]]:
    """Dry, wet (all the line), too short, and one without id."""
    base = json.loads(SHORT_LINE.read_text())
    base["options"] = {"segment_length_m": 250}
    wet = {**base, "rail_conditions": [{"start_m": 0, "end_m": 10_000, "condition": "wet"}]}
    wet["timetable"] = {**base["timetable"], "running_time_s": 420.0}
    late = {**base, "timetable": {**base["timetable"], "running_time_s": INFEASIBLE_S}}
    return [{"id": "dry", **base}, {"id": "wet", **wet}, {"id": "late", **late}, base]


def _expected_energy_kwh(run_body: dict[str, Any]) -> float:
    """The energy of the run as /plan makes it: the same job function, in this process."""
    body = {k: v for k, v in run_body.items() if k != "id"}
    job = PlanJob(request=PlanRequest.model_validate(body), plan_id="x" * 32, time_limit_s=20)
    solved = run(job)
    assert isinstance(solved, Solved)
    return float(json.loads(solved.response_json)["energy_kwh"])


@pytest.fixture(scope="module")
def timetable(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("timetable") / "day.jsonl"
    path.write_text("".join(json.dumps(r) + "\n" for r in _runs()))
    return path


def _results(path: Path) -> dict[str, dict[str, Any]]:
    lines = [json.loads(line) for line in path.read_text().splitlines()]
    assert [r["index"] for r in lines] == list(range(len(lines)))
    return {r["id"]: r for r in lines}


def _assert_results(results: dict[str, dict[str, Any]]) -> None:
    runs = _runs()
    assert list(results) == ["dry", "wet", "late", "4"]
    for name, body in [("dry", runs[0]), ("wet", runs[1])]:
        assert results[name]["status"] == "planned"
        assert results[name]["energy_kwh"] == pytest.approx(_expected_energy_kwh(body), rel=1e-9)
    assert results["4"]["energy_kwh"] == pytest.approx(results["dry"]["energy_kwh"], rel=1e-9)
    late = results["late"]
    assert late["status"] == "failed" and late["failure"] == "infeasible"
    assert late["problem"]["type"].endswith("/infeasible")
    assert late["problem"]["minimum_running_time_s"] > INFEASIBLE_S


def test_a_batch_on_a_local_cluster(
    timetable: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out, plans = tmp_path / "results.jsonl", tmp_path / "plans"
    code = main(["batch", str(timetable), "-o", str(out), "--plans", str(plans), "--workers", "1"])
    assert code == EXIT_INFEASIBLE  # one run has no plan
    results = _results(out)
    _assert_results(results)
    stored = json.loads((plans / f"{results['wet']['plan_id']}.json").read_text())
    assert stored["energy_kwh"] == results["wet"]["energy_kwh"]
    assert len(list(plans.iterdir())) == 3
    captured = capsys.readouterr()
    lines = captured.out.splitlines()
    assert lines[0].split() == ["runs", "4", "(3", "planned,", "1", "failed)"]
    assert lines[1].split() == ["failures", "infeasible", "1"]
    total = sum(r["energy_kwh"] for r in results.values() if r["status"] == "planned")
    assert f"{total:.1f} kWh in all, {total / 3:.1f} kWh a planned run" in lines[2]
    assert "local Dask cluster, 1 worker process\n" in captured.out
    minimum = results["late"]["problem"]["minimum_running_time_s"]
    assert any("late" in line and f"{minimum:.1f} s" in line for line in lines[5:])
    assert "4/4 runs, 1 failed" in captured.err  # the progress bar


def test_a_batch_where_every_run_plans_exits_0(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    path = tmp_path / "two.json"
    path.write_text(json.dumps(_runs()[:2]))  # a JSON array
    assert main(["batch", str(path), "--workers", "1"]) == EXIT_OK
    assert capsys.readouterr().out.startswith("runs                2 (2 planned, 0 failed)")


@pytest.mark.parametrize(
    ("content", "args", "message"),
    [
        ("", [], "holds no run"),
        ("[{", [], "not a JSON array"),
        ("{}\n{}\n", ["--max-runs", "1"], "2 runs, above the limit of 1"),
        ("{}\n", [], "run 0.line: line 1: Field required"),
    ],
)
def test_a_timetable_that_cannot_be_read_is_invalid_input(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], content: str, args: list[str], message: str
) -> None:
    path = tmp_path / "bad.jsonl"
    path.write_text(content)
    assert main(["batch", str(path), *args]) == EXIT_INVALID
    assert message in capsys.readouterr().err


def test_a_missing_timetable_is_invalid_input(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["batch", str(tmp_path / "none.jsonl")]) == EXIT_INVALID
    assert "cannot read" in capsys.readouterr().err


def test_an_unreachable_cluster_is_named(
    timetable: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(engine, "CONNECT_TIMEOUT_S", 1.0)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]  # nothing listens there once closed
    assert main(["batch", str(timetable), "--cluster", f"tcp://127.0.0.1:{port}"]) == EXIT_ERROR
    assert f"tcp://127.0.0.1:{port}" in capsys.readouterr().err


@pytest.mark.slow
def test_a_batch_on_a_cluster_address(
    scheduler: str, timetable: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    out = tmp_path / "results.jsonl"
    assert main(["batch", str(timetable), "-o", str(out), "--cluster", scheduler]) == 3
    _assert_results(_results(out))
    assert f"Dask scheduler {scheduler}" in capsys.readouterr().out


def test_a_single_request_file_is_a_batch_of_one(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["batch", str(SHORT_LINE), "--workers", "1"]) == EXIT_OK  # pretty-printed JSON
    assert capsys.readouterr().out.startswith("runs                1 (1 planned, 0 failed)")


@pytest.mark.parametrize("address", ["scheduler:8786", "http://scheduler:8786", "tcp://"])
def test_a_cluster_address_is_checked(address: str) -> None:
    from pydantic import ValidationError

    from service.settings import Settings

    with pytest.raises(ValidationError, match="EETC_BATCH_CLUSTER"):
        Settings(batch_cluster=address)
    assert Settings(batch_cluster="tcp://127.0.0.1:8786").batch_cluster == "tcp://127.0.0.1:8786"


def test_a_cluster_option_that_is_no_address_is_named(
    timetable: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["batch", str(timetable), "--cluster", "no-such-scheme://x"]) == EXIT_ERROR
    assert "no-such-scheme://x" in capsys.readouterr().err
