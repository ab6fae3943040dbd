"""The plan page in a real browser (headless Chromium driven by Playwright) against a live
server with the API key on: every panel drawn with the plan's numbers, the cab panel following
the slider, a simulated run, the wet re-plan, the key kept out of URLs, names shown as text.

Skipped where no Chromium or Playwright is installed; with CI=true their absence fails.
"""

from __future__ import annotations

import io
import json
import os
import shutil
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest

from service.examples import EXAMPLES_DIR
from tests.service.live import LiveServer

pytestmark = pytest.mark.slow

KEY = "cab-key-4711"
CHROMIUM_FLAGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
HOSTILE = '<img src=x onerror="window.__injected = 1">'
"""A stop and a timing point named like markup: the page must show it as text."""


def _unavailable(what: str) -> None:
    if os.environ.get("CI") == "true":
        pytest.fail(f"{what}: CI must run the browser tests (.ci/run installs chromium)")
    pytest.skip(what)


def chromium_path() -> str:
    """Debian's Chromium (EETC_CHROMIUM overrides), or skip / fail as the module says."""
    path = os.environ.get("EETC_CHROMIUM") or shutil.which("chromium") or "/usr/bin/chromium"
    if not Path(path).is_file():
        _unavailable(f"no Chromium at {path}")
    return path


@pytest.fixture(scope="module")
def browser(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Any]:
    try:
        from playwright.sync_api import sync_playwright
    except ImportError:
        _unavailable("Playwright for Python is not installed (the dev extra has it)")
    executable = chromium_path()
    with sync_playwright() as p:
        context = p.chromium.launch_persistent_context(
            str(tmp_path_factory.mktemp("chromium-profile")),
            executable_path=executable,
            headless=True,
            args=CHROMIUM_FLAGS,
            viewport={"width": 1500, "height": 1200},
        )
        yield context
        context.close()


@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    live = LiveServer(tmp_path_factory.mktemp("view"), env={"EETC_API_KEY": KEY})
    live.start()
    try:
        yield live
    finally:
        live.stop()
        live.kill_leftovers()


def _plan(server: LiveServer, body: dict[str, Any]) -> dict[str, Any]:
    response = httpx.post(f"{server.url}/plan", json=body, headers={"X-API-Key": KEY}, timeout=60)
    assert response.status_code == 200, response.text
    return dict(response.json())


def _example(name: str) -> dict[str, Any]:
    return dict(json.loads((EXAMPLES_DIR / name).read_text()))


@pytest.fixture(scope="module")
def wet_plan(server: LiveServer) -> dict[str, Any]:
    return _plan(server, _example("line_100km_wet.json"))


@pytest.fixture(scope="module")
def journey_plan(server: LiveServer) -> dict[str, Any]:
    body = _example("journey_regional_60km.json")
    body["timetable"]["stops"][0]["name"] = HOSTILE
    body["timetable"]["timing_points"][0]["name"] = HOSTILE + " loop"
    return _plan(server, body)


def _open(browser: Any, server: LiveServer, plan_id: str, requests: list[Any] | None = None) -> Any:
    """A new tab on the plan's page, the key entered once when the page asks for it."""
    page = browser.new_page()
    errors: list[str] = []
    page.on("pageerror", lambda e: errors.append(str(e)))
    if requests is not None:
        page.on("request", lambda r: requests.append(r))
    page.goto(f"{server.url}/view/{plan_id}")
    page.wait_for_selector("#key-form:not([hidden])", timeout=20_000)
    page.fill("#key-input", KEY)
    page.click("#key-form button")
    page.wait_for_selector("#status[data-state=ready]", timeout=30_000)
    assert errors == []
    return page


def _traces(page: Any) -> dict[str, dict[str, Any]]:
    data = page.evaluate(
        "() => document.getElementById('chart').data.map(t => ({name: t.name, x: t.x, y: t.y}))"
    )
    return {t["name"]: t for t in data}


def _move(page: Any, position_m: float) -> None:
    page.eval_on_selector(
        "#position",
        "(e, x) => { e.value = String(x); e.dispatchEvent(new Event('input')); }",
        position_m,
    )


def _line_at(plan: dict[str, Any], x: float) -> int:
    return next(k for k, a in enumerate(plan["advice"]) if a["start_m"] <= x < a["end_m"])


def test_every_panel_renders_the_plan(browser: Any, server: LiveServer, wet_plan: dict) -> None:
    requests: list[Any] = []
    page = _open(browser, server, wet_plan["plan_id"], requests)
    traces = _traces(page)
    nodes, seg = wet_plan["profile"]["nodes"], wet_plan["profile"]["segments"]
    n = len(nodes["position_m"])
    speed = np.asarray(traces["speed"]["y"])
    assert len(speed) == n and speed == pytest.approx(3.6 * np.asarray(nodes["speed_mps"]))
    limit = np.asarray(traces["limit (train length)"]["y"])
    assert limit == pytest.approx(3.6 * np.asarray(nodes["speed_limit_mps"]))
    assert np.asarray(traces["time"]["y"])[-1] == pytest.approx(wet_plan["running_time_s"] / 60)
    for name in ("line limit (head)", "gradient ‰", "motor force", "rail force", "adhesion limit"):
        assert len(traces[name]["y"]) == 2 * len(seg["start_m"]), name
    gradient = np.asarray(traces["gradient ‰"]["y"])
    assert gradient.min() == pytest.approx(-18, abs=0.5) and gradient.max() > 10
    assert len(traces["altitude m"]["y"]) == n and np.ptp(traces["altitude m"]["y"]) > 10
    motor = np.asarray(traces["motor force"]["y"])
    assert np.abs(motor).max() == pytest.approx(np.abs(seg["motor_force_n"]).max() / 1e3)
    energy = np.asarray(traces["energy"]["y"])
    assert energy[-1] == pytest.approx(sum(seg["energy_kwh"]), rel=1e-6)
    # The force axis is scaled to the motor, not to the dry adhesion limit (±1 300 kN).
    force_range = page.evaluate("() => document.getElementById('chart').layout.yaxis4.range")
    assert force_range[1] == pytest.approx(1.15 * np.abs(motor).max(), rel=1e-6)
    assert force_range[1] < 0.5 * max(seg["adhesion_limit_n"]) / 1e3
    shapes = page.evaluate("() => document.getElementById('chart').layout.shapes")
    rects = [s for s in shapes if s["type"] == "rect"]
    assert len(rects) == len(wet_plan["advice"]) + 1  # the regime bands and the wet stretch
    assert next(s for s in rects if s["yref"] == "paper")["x0"] == pytest.approx(20.5)
    assert page.locator("#advice-table tbody tr").count() == len(wet_plan["advice"])
    assert page.inner_text("#cab-regime").lower() == wet_plan["advice"][0]["regime"]
    # The key was entered once, is kept for the tab, and travels in a header, never in a URL.
    assert page.evaluate("() => sessionStorage.getItem('eetc.apiKey')") == KEY
    assert all(KEY not in r.url for r in requests)
    api = [r for r in requests if "/plans/" in r.url]
    assert api and all(r.headers.get("x-api-key") in (None, KEY) for r in api)
    assert any(r.headers.get("x-api-key") == KEY for r in api)
    _assert_not_blank(page.locator("#chart").screenshot())
    page.close()


def _assert_not_blank(png: bytes) -> None:
    from PIL import Image

    image = np.asarray(Image.open(io.BytesIO(png)).convert("RGB")).reshape(-1, 3)
    drawn = (image < 235).any(axis=1).mean()
    colours = len(np.unique(image // 16, axis=0))
    assert drawn > 0.08 and colours > 40, (drawn, colours)


def test_the_slider_moves_the_train_through_the_cab(
    browser: Any, server: LiveServer, wet_plan: dict
) -> None:
    page = _open(browser, server, wet_plan["plan_id"])
    seg = wet_plan["profile"]["segments"]
    energy = np.r_[0.0, np.cumsum(seg["energy_kwh"])]
    seen = set()
    for x in (5_000.0, 20_000.0, 27_800.0, 45_500.0, 99_000.0):
        _move(page, x)
        k = _line_at(wet_plan, x)
        line, following = wet_plan["advice"][k], wet_plan["advice"][k + 1]
        assert page.inner_text("#cab-regime").lower() == line["regime"]
        assert page.inner_text("#cab-target") == f"{line['target_speed_kmh']:.0f} km/h"
        assert page.inner_text("#cab-position") == f"km {x / 1000:.2f}"
        expected_next = (
            f"{following['regime']} to {following['target_speed_kmh']:.0f} km/h in "
            f"{(following['start_m'] - x) / 1000:.2f} km"
        )
        assert page.inner_text("#cab-next").replace("\n", " ") == expected_next
        so_far = np.interp(x, wet_plan["profile"]["nodes"]["position_m"], energy)
        assert page.inner_text("#cab-energy") == f"{so_far:.1f} kWh"
        row = page.locator("#advice-table tbody tr.current")
        assert row.count() == 1 and row.locator("td").nth(4).inner_text() == line["regime"]
        seen.add(line["regime"])
    assert seen == {"traction", "coast", "brake", "cruise"}
    train = page.evaluate(
        "() => { const s = document.getElementById('chart').layout.shapes; return s.at(-1).x0; }"
    )
    assert train == pytest.approx(99.0)
    page.close()


def test_a_simulated_run_drives_the_cab(browser: Any, server: LiveServer, wet_plan: dict) -> None:
    page = _open(browser, server, wet_plan["plan_id"])
    with page.expect_response(lambda r: r.url.endswith("/simulate")) as answer:
        page.click("#run")
    assert answer.value.status == 200
    page.wait_for_function(
        "() => document.getElementById('status').textContent.includes('s delay')"
    )
    page.wait_for_function(
        "() => Number(document.getElementById('position').value) > 99000", timeout=30_000
    )
    assert page.inner_text("#cab-punctuality") != "on the plan"
    page.close()


def test_rail_turning_wet_ahead_replans_and_draws_both(
    browser: Any, server: LiveServer, wet_plan: dict
) -> None:
    page = _open(browser, server, wet_plan["plan_id"])
    _move(page, 60_000.0)
    page.fill("#wet-from", "1")
    page.fill("#wet-length", "20")
    with page.expect_response(lambda r: r.url.endswith("/replan")) as answer:
        page.click("#wet")
    assert answer.value.status == 200
    replan = answer.value.json()
    page.wait_for_selector("#replan-id[data-plan-id]")
    assert page.get_attribute("#replan-id", "data-plan-id") == replan["plan_id"]
    stored = httpx.get(
        f"{server.url}/plans/{replan['plan_id']}", headers={"X-API-Key": KEY}, timeout=30
    ).json()
    assert stored["replanned_from"] == wet_plan["plan_id"]
    start = stored["profile"]["nodes"]["position_m"][0]
    assert 60_000 <= start < 60_300
    seg = stored["profile"]["segments"]
    mids = (np.asarray(seg["start_m"]) + np.asarray(seg["end_m"])) / 2
    conditions = np.asarray(seg["rail_condition"])
    assert (conditions[(mids > start + 1_000) & (mids < start + 21_000)] != "dry").all()
    assert (conditions[mids < start + 1_000] == "dry").all()
    traces = _traces(page)
    assert np.asarray(traces["speed (re-plan)"]["x"])[0] == pytest.approx(start / 1000)
    assert len(traces["speed (plan)"]["x"]) == len(wet_plan["profile"]["nodes"]["position_m"])
    new_wet = [
        s
        for s in page.evaluate("() => document.getElementById('chart').layout.shapes")
        if s["type"] == "rect" and s["yref"] == "paper"
    ]
    assert any(s["x0"] == pytest.approx(start / 1000 + 1, abs=0.01) for s in new_wet)
    assert page.locator("#advice-table tbody tr").count() == len(stored["advice"])
    assert float(page.inner_text("#cab-energy").split()[0]) > 1_000  # the run so far counts
    page.close()


def test_a_journey_shows_stops_and_windows_with_names_as_text(
    browser: Any, server: LiveServer, journey_plan: dict
) -> None:
    page = _open(browser, server, journey_plan["plan_id"])
    assert page.evaluate("() => window.__injected") is None
    assert page.locator("#chart img").count() == 0
    traces = _traces(page)
    stops = traces["stops"]
    assert stops["x"] == pytest.approx([s["position_m"] / 1000 for s in journey_plan["stops"]])
    assert stops["y"] == pytest.approx(
        [s["arrival_s"] / 60 for s in journey_plan["stops"]], abs=0.01
    )
    chart_text = page.inner_text("#chart")
    assert HOSTILE in chart_text  # drawn as its characters
    point = journey_plan["timing_points"][0]
    _move(page, point["position_m"] - 2_000.0)
    cab = page.inner_text("#cab-point")
    assert cab.startswith(HOSTILE + " loop in 2.00 km")
    assert "in its window" in cab
    page.close()


def test_the_start_page_plans_an_example(browser: Any, server: LiveServer) -> None:
    page = browser.new_page()
    page.goto(f"{server.url}/view")
    page.wait_for_selector("#start:not([hidden])", timeout=20_000)
    options = page.eval_on_selector_all("#example-select option", "os => os.map(o => o.value)")
    assert options == sorted(p.name for p in EXAMPLES_DIR.glob("*.json"))
    page.select_option("#example-select", "short_line.json")
    page.click("#example-plan")
    page.wait_for_selector("#key-form:not([hidden])")  # planning needs the key
    page.fill("#key-input", KEY)
    with page.expect_response(lambda r: r.url.endswith("/plan") and r.ok) as answer:
        page.click("#key-form button")
    plan = answer.value.json()
    page.wait_for_selector("#status[data-state=ready]", timeout=30_000)
    assert page.url == f"{server.url}/view/{plan['plan_id']}"
    assert page.inner_text("#plan-id") == plan["plan_id"]
    assert len(_traces(page)["speed"]["x"]) == len(plan["profile"]["nodes"]["speed_mps"])
    page.close()
