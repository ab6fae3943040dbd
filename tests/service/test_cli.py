"""The `eetc` command line: exit codes, summary, response file, plot and `serve` (short line)."""

from __future__ import annotations

import json
import re
import sys
from pathlib import Path
from typing import Any

import pytest

import solver.planner
from schemas.plan import PlanRequest, PlanResponse
from service import server
from service.cli import DEFAULT_REQUEST, EXAMPLES_DIR, main
from solver.errors import DataError, NumericalSolverError, SolverTimeLimitError

SHORT_LINE = EXAMPLES_DIR / "short_line.json"


def _short_request(**timetable: float) -> dict[str, Any]:
    request = json.loads(SHORT_LINE.read_text())
    request["options"] = {"segment_length_m": 250}
    request["timetable"].update(timetable)
    return request


def _write(path: Path, request: dict[str, Any]) -> Path:
    path.write_text(json.dumps(request))
    return path


@pytest.mark.parametrize("name", ["line_100km_dry.json", "line_100km_wet.json", "short_line.json"])
def test_bundled_examples_are_valid_requests(name: str) -> None:
    request = PlanRequest.model_validate_json((EXAMPLES_DIR / name).read_text())
    assert request.line.length_m > 0


def test_default_request_is_the_wet_100km_line() -> None:
    assert DEFAULT_REQUEST == EXAMPLES_DIR / "line_100km_wet.json"
    assert DEFAULT_REQUEST.is_file()


def test_plan_writes_a_checked_response(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    request = _write(tmp_path / "short.json", _short_request())
    out = tmp_path / "response.json"
    assert main(["plan", str(request), "-o", str(out)]) == 0
    response = PlanResponse.model_validate_json(out.read_text())
    assert response.checks_passed
    assert response.running_time_s == pytest.approx(360.0, abs=1.0)
    summary = capsys.readouterr().out
    assert "kWh net" in summary
    assert "min adhesion margin" in summary
    assert "all enforced passed" in summary


def test_invalid_request_names_the_field(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    request = _short_request()
    request["line"]["speed_limits"][1]["limit_kmh"] = -5
    request["timetable"]["running_time_s"] = -1
    assert main(["plan", str(_write(tmp_path / "bad.json", request))]) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1
    assert "line.speed_limits[1].limit_kmh" in err
    assert "(+1 more)" in err


@pytest.mark.parametrize("content", [None, "{not json"])
def test_unreadable_request_exits_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], content: str | None
) -> None:
    path = tmp_path / "request.json"
    if content is not None:
        path.write_text(content)
    assert main(["plan", str(path)]) == 2
    assert str(path) in capsys.readouterr().err


def test_usage_error_exits_2(capsys: pytest.CaptureFixture[str]) -> None:
    assert main(["plan", "--no-such-option"]) == 2
    assert main(["from-ttobench", "--track", "t.json"]) == 2


def test_too_short_running_time_states_the_minimum(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    request = _write(tmp_path / "short.json", _short_request(running_time_s=200))
    assert main(["plan", str(request)]) == 3
    err = capsys.readouterr().err
    found = re.search(r"minimum (\d+(?:\.\d+)?) s", err)
    assert found, err
    assert float(found.group(1)) > 200


@pytest.mark.parametrize(
    ("error", "code", "text"),
    [
        (DataError("no such stop", field="timetable"), 2, "timetable: no such stop"),
        (NumericalSolverError("diverged"), 4, "diverged"),
        (SolverTimeLimitError("out of time"), 4, "time limit"),
        (RuntimeError("unexpected"), 1, "unexpected"),
    ],
)
def test_errors_map_to_exit_codes(
    tmp_path: Path,
    capsys: pytest.CaptureFixture[str],
    monkeypatch: pytest.MonkeyPatch,
    error: Exception,
    code: int,
    text: str,
) -> None:
    def fail(*args: object, **kwargs: object) -> None:
        raise error

    monkeypatch.setattr(solver.planner, "plan", fail)
    request = _write(tmp_path / "short.json", _short_request())
    assert main(["plan", str(request)]) == code
    err = capsys.readouterr().err
    assert text in err
    assert len(err.strip().splitlines()) == 1


def test_min_time_prints_a_number(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    request = _write(tmp_path / "short.json", _short_request())
    assert main(["min-time", str(request)]) == 0
    minimum = float(capsys.readouterr().out.strip())
    assert 200 < minimum < 360


def test_from_ttobench_missing_file_exits_2(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    missing = str(tmp_path / "missing.json")
    args = ["from-ttobench", "--track", missing, "--train", missing, "--running-time-s", "600"]
    assert main(args) == 2
    assert "missing.json" in capsys.readouterr().err


def test_plot_writes_a_png(tmp_path: Path) -> None:
    pytest.importorskip("matplotlib")
    request = _write(tmp_path / "short.json", _short_request())
    png = tmp_path / "plan.png"
    assert main(["plan", str(request), "--plot", str(png)]) == 0
    assert png.read_bytes().startswith(b"\x89PNG\r\n\x1a\n")


def test_plot_without_matplotlib_says_how_to_install(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], monkeypatch: pytest.MonkeyPatch
) -> None:
    for name in ("matplotlib", "matplotlib.backends.backend_agg", "matplotlib.figure"):
        monkeypatch.setitem(sys.modules, name, None)
    request = _write(tmp_path / "short.json", _short_request())
    out = tmp_path / "response.json"
    assert main(["plan", str(request), "-o", str(out), "--plot", str(tmp_path / "p.png")]) == 1
    assert "pip install -e '.[plot]'" in capsys.readouterr().err
    assert out.is_file()


@pytest.mark.parametrize(("args", "workers"), [([], None), (["--workers", "2"], 2)])
def test_serve_takes_the_worker_count(
    monkeypatch: pytest.MonkeyPatch, args: list[str], workers: int | None
) -> None:
    seen: list[int | None] = []
    monkeypatch.setattr(server, "serve", seen.append)
    assert main(["serve", *args]) == 0
    assert seen == [workers]


@pytest.mark.parametrize("count", ["0", "-1", "two"])
def test_serve_refuses_a_bad_worker_count(
    monkeypatch: pytest.MonkeyPatch, capsys: pytest.CaptureFixture[str], count: str
) -> None:
    monkeypatch.setattr(server, "serve", lambda workers: pytest.fail("served"))
    assert main(["serve", "--workers", count]) == 2
    assert "positive whole number" in capsys.readouterr().err


def test_the_advice_minimum_from_the_command_line(
    tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    request = _write(tmp_path / "short.json", _short_request())
    counts = {}
    for shortest in ("0", "40"):
        out = tmp_path / f"plan-{shortest}.json"
        assert (
            main(["plan", str(request), "-o", str(out), "--advice-min-duration-s", shortest]) == 0
        )
        plan = PlanResponse.model_validate_json(out.read_text())
        counts[shortest] = len(plan.advice)
        durations = [a.end_time_s - a.start_time_s for a in plan.advice[:-1]]
        assert min(durations) >= float(shortest) - 0.05
        assert f"advice              {len(plan.advice)} lines" in capsys.readouterr().out
    assert counts["40"] < counts["0"]
    assert main(["plan", str(request), "--advice-min-duration-s", "-1"]) == 2
    assert "--advice-min-duration-s: min_duration_s" in capsys.readouterr().err


def test_plan_prints_the_advice_table(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    request = _write(tmp_path / "short.json", _short_request())
    out = tmp_path / "plan.json"
    assert main(["plan", str(request), "-o", str(out), "--advice"]) == 0
    plan = PlanResponse.model_validate_json(out.read_text())
    printed = capsys.readouterr().out.splitlines()
    start = next(k for k, line in enumerate(printed) if line.split()[:2] == ["from", "km"])
    rows = [line.split() for line in printed[start + 1 : start + 1 + len(plan.advice)]]
    assert len(rows) == len(plan.advice)
    for row, line in zip(rows, plan.advice, strict=True):
        assert float(row[0]) == pytest.approx(line.start_m / 1e3, abs=0.005)
        assert float(row[1]) == pytest.approx(line.end_m / 1e3, abs=0.005)
        assert float(row[4]) == pytest.approx(line.end_time_s - line.start_time_s, abs=0.05)
        assert row[5:8] == [line.regime.value, f"{line.target_speed_kmh:.0f}", line.reason.value]
