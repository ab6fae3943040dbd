"""Force-limit rows set aside where a reference plan loads no limit: the plan is still the optimum
of the program with every row, and one that crosses a row set aside is solved again with it."""

from __future__ import annotations

from dataclasses import replace
from typing import Any

import numpy as np
import pytest

import solver.planner as planner_module
from solver.adhesion import adhesion_coefficient_max
from solver.mesh import Mesh, build_mesh
from solver.planner import plan
from solver.screening import REACH_M, loaded_segments, within_reach
from solver.solution import Solution
from solver.solve import Built, build, solve
from solver.train import G, TrainModel
from tests.conftest import CRH380AL, make_request
from tests.solver.test_backends import CVXPY, MIXED, Case, _program

SCREENED = ("motor_envelope", "node_envelope", "mechanical_brake", "all_axle_braking")
"""The terms whose rows a program may set aside."""


def _train() -> TrainModel:
    return TrainModel.from_spec(CRH380AL)


def _mesh(length_m: float = 10_000.0, rail: tuple[tuple[float, float, str], ...] = ()) -> Mesh:
    request = make_request(length_m=length_m, rail_conditions=rail, segment_length_m=100.0)
    return build_mesh(
        request.line, request.rail_conditions, _train().max_speed_mps, segment_length_m=100.0
    )


def test_a_segment_is_loaded_near_a_limit_at_the_start_and_within_reach_of_those() -> None:
    mesh, train = _mesh(), _train()
    speed = np.full(mesh.n, 50.0)
    force = np.zeros(mesh.n)
    force[60:70] = train.traction.limit(speed[60:70])  # full power
    force[90:92] = -0.6 * train.regen.limit(speed[90:92])  # braking, 60 % of regeneration
    force[35:45] = 0.3 * train.traction.limit(speed[35:45])  # part power: no limit near
    loaded = loaded_segments(mesh, train, speed, force)
    mid = 0.5 * (mesh.nodes_m[:-1] + mesh.nodes_m[1:])
    near = mid <= 2 * REACH_M  # the start, and its reach
    for lo, hi in ((60, 70), (90, 92)):
        near |= (mid >= mid[lo] - REACH_M - 1e-6) & (mid <= mid[hi - 1] + REACH_M + 1e-6)
    np.testing.assert_array_equal(loaded, near)
    assert not loaded[25:45].any(), "part power and coasting carry no force-limit rows"


def test_braking_at_the_grip_of_wet_rail_is_loaded_in_the_adhesion_model() -> None:
    mesh, train = _mesh(rail=((0.0, 10_000.0, "very_low_adhesion"),)), _train()
    speed = np.full(mesh.n, 40.0)
    force = np.zeros(mesh.n)
    grip_n = 0.9 * adhesion_coefficient_max(speed, mesh.conditions) * train.powered_mass_kg * G
    force[50] = -0.8 * grip_n[50]  # near the grip of the powered axles
    assert -force[50] < 0.5 * train.regen.limit(speed)[50], "far below regeneration"
    assert not loaded_segments(mesh, train, speed, force)[50]
    assert loaded_segments(mesh, train, speed, force, safety_factor=0.9)[50]
    force[50] = -0.3 * grip_n[50]  # a gentle brake, far from the grip
    assert not loaded_segments(mesh, train, speed, force, safety_factor=0.9)[50]


def test_within_reach_of_nothing_is_nothing() -> None:
    mesh = _mesh()
    assert not within_reach(mesh, np.zeros(mesh.n, bool)).any()


@pytest.mark.parametrize(
    "case",
    [
        Case(model="linearised", node_envelope=True, rail=MIXED),
        Case(model="linearised", journey=True, running_time_s=500.0, node_envelope=True),
        Case(model="conventional", node_envelope=True, start_speed_mps=30.0, tangent=True),
    ],
    ids=lambda c: c.id,
)
def test_rows_set_aside_where_the_plan_loads_no_limit_leave_the_optimum(case: Case) -> None:
    """Screened at the full program's own plan: fewer rows, none crossed, the same optimum."""
    full = _program(case)
    whole = solve(build(full))
    loaded = loaded_segments(
        full.mesh,
        full.train,
        whole.rms_speed_mps,
        whole.adhesion_force_n,
        safety_factor=full.adhesion.safety_factor if full.adhesion else None,
    )
    assert 0 < loaded.sum() < full.mesh.n
    built = build(replace(full, loaded=loaded))
    aside = sum(built.backend.aside.values())
    assert aside > 0 and set(built.backend.aside) <= set(SCREENED)
    assert sum(built.backend.rows.values()) + aside == sum(build(full).backend.rows.values())
    screened = solve(built)
    assert len(screened.crossed) == 0
    assert screened.objective == pytest.approx(whole.objective, rel=1e-5, abs=1e-7)
    np.testing.assert_allclose(
        screened.speed_mps, whole.speed_mps, atol=2e-3 * whole.speed_mps.max()
    )


def test_both_backends_report_the_rows_a_plan_crosses() -> None:
    """Every force-limit row set aside: the plan pulls and brakes past its limits, and both
    backends name the same segments."""
    full = _program(Case(model="linearised", rail=MIXED))
    data = replace(full, loaded=np.zeros(full.mesh.n, bool))
    direct, reference = build(data), build(data, CVXPY)
    assert direct.backend.aside == reference.backend.aside
    a, b = solve(direct), solve(reference)
    assert len(a.crossed) > 0
    overlap = len(np.intersect1d(a.crossed, b.crossed)) / len(np.union1d(a.crossed, b.crossed))
    assert overlap > 0.9


def _noting_kinds(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """Every solve's force-limit rows from now on: all in the program, none or some."""
    real = planner_module.solve
    kinds: list[str] = []

    def solve_noting(built: Built, **kwargs: Any) -> Solution:
        loaded = built.data.loaded
        kinds.append(
            "all" if loaded is None or loaded.all() else "some" if loaded.any() else "none"
        )
        return real(built, **kwargs)

    monkeypatch.setattr(planner_module, "solve", solve_noting)
    return kinds


def _marking(monkeypatch: pytest.MonkeyPatch, every: bool) -> None:
    """The planner's reference marks every segment loaded, or none."""

    def marked(mesh: Mesh, *_: Any, **__: Any) -> np.ndarray:
        return np.full(mesh.n, every)

    monkeypatch.setattr(planner_module, "loaded_segments", marked)


WET_RUN = make_request(rail_conditions=((2_000.0, 6_000.0, "wet"),), running_time_s=330.0)


@pytest.mark.parametrize("every", [True, False], ids=["every segment", "no segment"])
def test_the_plan_does_not_depend_on_the_segments_the_reference_marks(
    monkeypatch: pytest.MonkeyPatch, every: bool
) -> None:
    """A reference that marks every segment (no row set aside) or none (every row set aside,
    crossed, and solved again with the crossed segments' rows): the same plan as the planner's
    own screening, which costs no solve more than the program with every row."""
    usual = plan(WET_RUN).response
    _marking(monkeypatch, every)
    kinds = _noting_kinds(monkeypatch)
    other = plan(WET_RUN).response
    assert other.checks_passed and usual.checks_passed
    assert other.energy_kwh == pytest.approx(usual.energy_kwh, rel=1e-5)
    np.testing.assert_allclose(
        other.profile.nodes.speed_mps, usual.profile.nodes.speed_mps, atol=0.02
    )
    assert other.adhesion_accuracy is not None and usual.adhesion_accuracy is not None
    if every:
        assert other.adhesion_accuracy.solves == usual.adhesion_accuracy.solves
        assert set(kinds) == {"all"}
    else:
        assert other.adhesion_accuracy.solves > usual.adhesion_accuracy.solves
        assert kinds == ["all", "none", "some"], "the guide, the plan, the plan widened"


def test_a_plan_that_crosses_again_once_widened_is_solved_with_every_row(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    """Widening by the crossed segments alone (no reach): the widened plan crosses the rows of
    their neighbours, and the third solve carries every row — the planner's own plan."""
    usual = plan(WET_RUN).response
    _marking(monkeypatch, every=False)
    monkeypatch.setattr(planner_module, "within_reach", lambda mesh, marked: marked)
    kinds = _noting_kinds(monkeypatch)
    other = plan(WET_RUN).response
    assert kinds == ["all", "none", "some", "all"]
    assert other.checks_passed
    assert other.energy_kwh == pytest.approx(usual.energy_kwh, rel=1e-5)
