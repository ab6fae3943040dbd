"""The conventional model (motor force = rail force, docs/model.md §2) on real solves.

Every figure is recomputed here from the response's own profiles and the request, so a wrong
constraint, sign or mass in the model shows up as a physics violation, not as a status code.
"""

from __future__ import annotations

import numpy as np
import pytest

from schemas import PlanRequest, PlanResponse, TrainSpec
from solver.errors import InfeasibleKind, ProgramInfeasible
from solver.planner import minimum_running_time, plan
from solver.train import G
from tests.conftest import (
    CRH380AL,
    RUNNING_TIME_S,
    failed_enforced_checks,
    height_gain_m,
    make_request,
    node_limits_mps,
)

M = CRH380AL.mass_kg
M_EFF = M * (1 + CRH380AL.rotating_mass_factor)


def conventional(**kw) -> PlanRequest:
    return make_request(model="conventional", **kw)


def _solve(request: PlanRequest) -> PlanResponse:
    return plan(request).response


def _arrays(response: PlanResponse) -> dict[str, np.ndarray]:
    n, s = response.profile.nodes, response.profile.segments
    x = np.array(n.position_m)
    v = np.array(n.speed_mps)
    return {
        "x": x,
        "v": v,
        "t": np.array(n.time_s),
        "d": np.diff(x),
        "fm": np.array(s.motor_force_n),
        "fel": np.array(s.adhesion_force_n),
        "fmec": np.array(s.mechanical_brake_force_n),
        "accel": np.diff(v**2) / (2 * np.diff(x)),
    }


SPEED_CASES = {
    "stop_to_stop": (0.0, 0.0),
    "running_start": (120.0, 0.0),
    "through_end": (0.0, 160.0),
}


@pytest.fixture(scope="module")
def base() -> PlanResponse:
    return _solve(conventional())


@pytest.fixture(scope="module", params=list(SPEED_CASES))
def speed_case(request: pytest.FixtureRequest) -> tuple[PlanRequest, PlanResponse]:
    v0, v1 = SPEED_CASES[request.param]
    req = conventional(
        start_speed_kmh=v0,
        end_speed_kmh=v1,
        curves=((0, None), (4_100, 1_500.0), (4_800, None)),
    )
    return req, _solve(req)


def test_enforced_checks_pass(base: PlanResponse) -> None:
    assert base.model.value == "conventional"
    names = {c.name for c in base.checks}
    for name in (
        "speed_limit",
        "end_speeds",
        "arrival_time",
        "dynamics",
        "relaxation_u2_b",
        "energy_split",
        "motor_envelope",
    ):
        assert name in names
    assert failed_enforced_checks(base) == []
    assert base.checks_passed


def test_enforced_checks_pass_with_speed_cases(speed_case) -> None:
    _, response = speed_case
    assert failed_enforced_checks(response) == []


def test_speed_below_the_limit_at_every_node(base: PlanResponse) -> None:
    request = conventional()
    a = _arrays(base)
    limit = node_limits_mps(request, a["x"])
    np.testing.assert_allclose(base.profile.nodes.speed_limit_mps, limit, rtol=1e-12)
    assert np.all(a["v"] <= limit * (1 + 1e-6))
    # The change points are nodes, and the limits there are the lower side's.
    for c in (3_000.0, 6_000.0, 7_000.0):
        j = int(np.argmin(np.abs(a["x"] - c)))
        assert a["x"][j] == pytest.approx(c, abs=1e-9)
        assert a["v"][j] <= limit[j] * (1 + 1e-6)
    # The limits bind on this timetable (so the check above is not vacuous).
    assert np.any(a["v"] >= limit * (1 - 1e-4))
    restriction = (a["x"] >= 6_000) & (a["x"] <= 7_000)
    assert np.all(a["v"][restriction] <= 140 / 3.6 * (1 + 1e-6))


def test_energy_does_not_rise_when_the_running_time_is_relaxed(base: PlanResponse) -> None:
    energies = [base.energy_kwh]
    for factor in (1.1, 1.2):
        response = _solve(conventional(running_time_s=factor * RUNNING_TIME_S))
        assert failed_enforced_checks(response) == []
        assert response.running_time_s == pytest.approx(factor * RUNNING_TIME_S, rel=1e-3)
        energies.append(response.energy_kwh)
    assert energies[1] <= energies[0] * (1 + 1e-6)
    assert energies[2] <= energies[1] * (1 + 1e-6)
    assert energies[2] < 0.9 * energies[0]  # more time buys a clearly cheaper run here


def test_infeasible_timetable_reports_the_minimum_running_time() -> None:
    request = conventional(running_time_s=200.0)
    with pytest.raises(ProgramInfeasible) as info:
        _solve(request)
    err = info.value
    assert err.kind is InfeasibleKind.running_time
    assert err.minimum_running_time_s is not None
    t_min = err.minimum_running_time_s
    assert 200.0 < t_min < RUNNING_TIME_S
    assert t_min == pytest.approx(minimum_running_time(request), rel=0.01)
    response = _solve(conventional(running_time_s=t_min + 1.0))
    assert failed_enforced_checks(response) == []
    assert response.running_time_s == pytest.approx(t_min + 1.0, rel=1e-3)


def test_start_speed_that_cannot_brake_to_a_lower_limit() -> None:
    request = conventional(
        length_m=5_000.0,
        limits=((0, 250), (400, 80)),
        gradients=((0, 0.0),),
        start_speed_kmh=250.0,
        running_time_s=300.0,
    )
    with pytest.raises(ProgramInfeasible) as info:
        _solve(request)
    assert info.value.kind is InfeasibleKind.start_speed
    assert info.value.minimum_running_time_s is None


def test_energy_balance(speed_case) -> None:
    """Work of the forces = kinetic (M_eff) + potential + running resistance, within 0.5 %."""
    request, response = speed_case
    a = _arrays(response)
    d, v = a["d"], a["v"]
    force_work = np.sum((a["fm"] + a["fmec"]) * d)
    kinetic = 0.5 * M_EFF * (v[-1] ** 2 - v[0] ** 2)
    potential = M * G * height_gain_m(request)
    v_mean = 0.5 * (v[:-1] + v[1:])
    v2_mean = 0.5 * (v[:-1] ** 2 + v[1:] ** 2)
    s = CRH380AL
    drag = np.sum((s.davis_a_n + s.davis_b_n_per_mps * v_mean + s.davis_c_n_per_mps2 * v2_mean) * d)
    traction_work = np.sum(np.maximum(a["fm"] + a["fmec"], 0) * d)
    assert potential != 0 and drag > 0
    assert force_work == pytest.approx(kinetic + potential + drag, abs=5e-3 * traction_work)


def test_electric_energy_from_the_forces(speed_case) -> None:
    _, response = speed_case
    a = _arrays(response)
    work = a["fm"] * a["d"]
    traction = np.sum(np.maximum(work, 0)) / CRH380AL.traction_efficiency / 3.6e6
    regen = CRH380AL.regen_efficiency * np.sum(np.maximum(-work, 0)) / 3.6e6
    assert response.traction_energy_kwh == pytest.approx(traction, rel=1e-6)
    assert response.regenerated_energy_kwh == pytest.approx(regen, rel=1e-6, abs=1e-9)
    assert response.energy_kwh == pytest.approx(
        traction - regen + response.auxiliary_energy_kwh, rel=1e-6
    )
    assert sum(response.profile.segments.energy_kwh) == pytest.approx(traction - regen, rel=1e-6)
    assert response.creep_loss_kwh == 0.0
    # The conventional model: the rail force is the motor force.
    np.testing.assert_array_equal(a["fel"], a["fm"])


def test_arrival_time_from_the_node_speeds(speed_case) -> None:
    request, response = speed_case
    a = _arrays(response)
    arrival = np.sum(2 * a["d"] / (a["v"][:-1] + a["v"][1:]))
    t_run = request.timetable.running_time_s
    assert arrival == pytest.approx(t_run, rel=1e-3)
    assert response.running_time_s == pytest.approx(t_run, rel=1e-3)
    t = a["t"]
    assert t[0] == 0.0
    assert np.all(np.diff(t) > 0)
    assert t[-1] == pytest.approx(t_run, rel=1e-3)


def test_start_and_end_speeds_are_honoured(speed_case) -> None:
    request, response = speed_case
    v = np.array(response.profile.nodes.speed_mps)
    assert v[0] == pytest.approx(request.timetable.start_speed_kmh / 3.6, abs=1e-3)
    assert v[-1] == pytest.approx(request.timetable.end_speed_kmh / 3.6, abs=1e-3)


def test_custom_train_max_deceleration() -> None:
    cap, t_run = 0.8, RUNNING_TIME_S
    preset = _solve(conventional(running_time_s=t_run))
    assert _arrays(preset)["accel"].min() < -1.2 * cap  # the preset brakes harder than the cap
    spec = TrainSpec(
        **{**CRH380AL.model_dump(), "name": "CRH380AL-soft", "max_deceleration_mps2": cap}
    )
    response = _solve(conventional(train=spec, running_time_s=t_run))
    assert failed_enforced_checks(response) == []
    accel = _arrays(response)["accel"]
    assert accel.min() >= -cap * (1 + 1e-4)
    assert accel.min() <= -cap * (1 - 1e-3)  # the cap binds
    assert response.energy_kwh >= preset.energy_kwh * (1 - 1e-6)  # a tighter train is not cheaper


def test_loose_timetable_keeps_the_plan_consistent() -> None:
    """A through run (150 → 100 km/h) given more time than its energy-optimal run needs (≈ 313 s).

    Arriving early is then optimal, but the plan must still be one train's run: u = √b (so drag
    and the motor envelope are evaluated at the real speed), and the running time it reports is
    the one its speeds give.
    """
    t_run = 330.0
    request = conventional(start_speed_kmh=150.0, end_speed_kmh=100.0, running_time_s=t_run)
    response = _solve(request)
    a = _arrays(response)
    arrival = np.sum(2 * a["d"] / (a["v"][:-1] + a["v"][1:]))
    checks = {c.name: c for c in response.checks}
    for name in ("speed_limit", "end_speeds", "dynamics", "energy_split"):
        assert checks[name].passed, f"{name}: {checks[name].value:.4g}"
    assert arrival <= t_run * (1 + 1e-3)
    assert checks["relaxation_u2_b"].passed, (
        f"max |u² − b| / max b = {checks['relaxation_u2_b'].value:.3f} with the timetable slack"
    )
    assert checks["motor_envelope"].passed, f"motor_envelope {checks['motor_envelope'].value:.4f}"
    assert response.running_time_s == pytest.approx(arrival, rel=1e-3), (
        f"reports {response.running_time_s:.1f} s, its speeds give {arrival:.1f} s"
    )
