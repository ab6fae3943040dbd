"""`eetc plan --plot`: the plan page's panels in a figure, the force axis scaled to the motor."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from schemas.plan import PlanRequest, PlanResponse
from service.examples import EXAMPLES_DIR
from solver.planner import plan
from solver.view import route_view

pytest.importorskip("matplotlib")

from matplotlib.figure import Figure

from service.plot import MOTOR_HEADROOM, plot_plan


@pytest.fixture(scope="module")
def journey() -> tuple[PlanRequest, PlanResponse]:
    request = PlanRequest.model_validate_json(
        (EXAMPLES_DIR / "journey_regional_60km.json").read_text()
    )
    return request, plan(request).response


def _figure(monkeypatch: pytest.MonkeyPatch, draw: Any) -> Figure:
    """The figure `draw()` saves, kept instead of written."""
    saved: list[Figure] = []
    monkeypatch.setattr(Figure, "savefig", lambda self, *a, **k: saved.append(self))
    draw()
    assert len(saved) == 1
    return saved[0]


def test_the_panels_of_the_page(
    journey: tuple[PlanRequest, PlanResponse], monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    request, response = journey
    route = route_view(request, response)
    fig = _figure(monkeypatch, lambda: plot_plan(response, tmp_path / "p.png", route))
    labels = [ax.get_ylabel() for ax in fig.axes]
    assert {"speed (km/h)", "gradient (‰)", "altitude (m)", "force at the rail (kN)"} <= set(labels)
    assert "creep speed (m/s)" not in labels
    speed = fig.axes[labels.index("speed (km/h)")]
    # One full-height band and one strip per advice line, the wet stretch, the neutral section.
    assert len(route.neutral_sections) == 1
    assert len(speed.patches) == 2 * len(response.advice) + 1 + 1
    texts = [t.get_text() for t in speed.texts]
    for stop in response.stops:
        assert any(t.startswith(stop.name) for t in texts)
    assert any(t.startswith(response.timing_points[0].name) for t in texts)
    clock = next(ax for ax in fig.axes if ax.get_xlabel() == "planned time (min:s)")
    ticks = [t.get_text() for t in clock.get_xticklabels()]
    assert ticks[0] == "0:00" and len(ticks) >= 5
    force = fig.axes[labels.index("force at the rail (kN)")]
    motor_kn = max(abs(f) for f in response.profile.segments.motor_force_n) / 1e3
    assert force.get_ylim() == pytest.approx(
        (-MOTOR_HEADROOM * motor_kn, MOTOR_HEADROOM * motor_kn)
    )
    limit_kn = max(response.profile.segments.adhesion_limit_n) / 1e3
    assert limit_kn > force.get_ylim()[1]  # the dry limit leaves the axis, the motor fills it


def test_creep_is_an_optional_panel(
    journey: tuple[PlanRequest, PlanResponse], monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    _, response = journey
    fig = _figure(monkeypatch, lambda: plot_plan(response, tmp_path / "p.png", creep=True))
    labels = [ax.get_ylabel() for ax in fig.axes]
    assert "creep speed (m/s)" in labels and "gradient (‰)" not in labels
