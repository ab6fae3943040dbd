"""The adhesion-aware model (wheelset, creep, McCormick envelope; docs/model.md §3) on real solves.

Limits are recomputed here from the true law (`solver.adhesion`) at the plan's own speeds, so the
tests hold the plan to the physics rather than to the solver's report of itself.
"""

from __future__ import annotations

import json

import numpy as np
import pytest

from schemas import PlanRequest, PlanResponse, RailCondition
from solver.adhesion import creep_curve, psi
from solver.bounds import BoundsCache
from solver.errors import InfeasibleKind, ProgramInfeasible
from solver.planner import minimum_running_time, plan
from solver.train import G
from tests.conftest import (
    CRH380AL,
    MIXED_LINE_WET,
    MIXED_WET_SPAN_M,
    RUNNING_TIME_S,
    WET_RUNNING_TIME_S,
    WHOLE_LINE_WET,
    failed_enforced_checks,
    height_gain_m,
    make_request,
    node_limits_mps,
)

K = 0.9
W_G = CRH380AL.mass_kg * CRH380AL.powered_axle_share * G
M_G = CRH380AL.mass_kg * G
J_OVER_R2 = CRH380AL.effective_wheel_inertia_kg_m2 / CRH380AL.wheel_radius_m**2
DRY_PEAK = creep_curve(RailCondition.dry).peak
WET_PEAK = creep_curve(RailCondition.low_adhesion).peak

LINES = {
    "dry": {"rail_conditions": (), "running_time_s": RUNNING_TIME_S},
    "wet": {"rail_conditions": WHOLE_LINE_WET, "running_time_s": WET_RUNNING_TIME_S},
    "mixed": {"rail_conditions": MIXED_LINE_WET, "running_time_s": RUNNING_TIME_S},
}


def line_request(line: str, **kw) -> PlanRequest:
    return make_request(**{**LINES[line], **kw})


@pytest.fixture(scope="module")
def plans() -> dict[tuple[str, str], PlanResponse]:
    """Every line solved once under both models (keys: (line, model))."""
    out = {}
    for line in LINES:
        for model in ("adhesion", "conventional"):
            out[line, model] = plan(line_request(line, model=model)).response
    return out


def _seg(response: PlanResponse) -> dict[str, np.ndarray]:
    n, s = response.profile.nodes, response.profile.segments
    x = np.array(n.position_m)
    v = np.array(n.speed_mps)
    return {
        "start": np.array(s.start_m),
        "end": np.array(s.end_m),
        "d": np.diff(x),
        "v_rms": np.sqrt((v[:-1] ** 2 + v[1:] ** 2) / 2),
        "accel": np.diff(v**2) / (2 * np.diff(x)),
        "fm": np.array(s.motor_force_n),
        "fel": np.array(s.adhesion_force_n),
        "fmec": np.array(s.mechanical_brake_force_n),
        "limit": np.array(s.adhesion_limit_n),
        "wet": np.array([c is RailCondition.low_adhesion for c in s.rail_condition]),
        "peak": np.array([creep_curve(c).peak for c in s.rail_condition]),
    }


@pytest.mark.parametrize("line", list(LINES))
def test_enforced_checks_pass(plans, line: str) -> None:
    response = plans[line, "adhesion"]
    assert response.model.value == "adhesion"
    enforced = {c.name for c in response.checks if c.enforced}
    assert {"adhesion_limit", "braking_adhesion_all_axles", "wheelset"} <= enforced
    assert {"speed_limit", "end_speeds", "arrival_time", "dynamics", "energy_split"} <= enforced
    assert failed_enforced_checks(response) == []
    assert response.checks_passed


@pytest.mark.parametrize("line", list(LINES))
def test_speed_limits_end_speeds_and_arrival(plans, line: str) -> None:
    request = line_request(line)
    response = plans[line, "adhesion"]
    x = np.array(response.profile.nodes.position_m)
    v = np.array(response.profile.nodes.speed_mps)
    assert np.all(v <= node_limits_mps(request, x) * (1 + 1e-6))
    assert v[0] == pytest.approx(0.0, abs=1e-3) and v[-1] == pytest.approx(0.0, abs=1e-3)
    arrival = np.sum(2 * np.diff(x) / (v[:-1] + v[1:]))
    assert arrival == pytest.approx(request.timetable.running_time_s, rel=1e-3)


@pytest.mark.parametrize("line", ["wet", "mixed"])
def test_wet_stretch_within_the_true_limit_where_conventional_is_not(plans, line: str) -> None:
    adh = _seg(plans[line, "adhesion"])
    wet = adh["wet"]
    assert wet.any()
    # The reported limit is k ψ(v) γ_peak W g from the true law at v = √b̄ ...
    own_limit = K * psi(adh["v_rms"]) * adh["peak"] * W_G
    np.testing.assert_allclose(adh["limit"], own_limit, rtol=1e-9)
    # ... and the plan keeps to it on the wet stretch (and everywhere).
    assert np.all(np.abs(adh["fel"][wet]) <= own_limit[wet] * (1 + 1e-3))
    assert np.all(np.abs(adh["fel"]) <= own_limit * (1 + 1e-3))
    # Braking through all axles stays within their adhesion too.
    all_axles = K * psi(adh["v_rms"]) * adh["peak"] * M_G
    assert np.all(-(adh["fel"] + adh["fmec"]) <= all_axles * (1 + 1e-3))
    # The plan works close to the wet limit (the fast surrogate is conservative by a few %).
    assert np.max(np.abs(adh["fel"][wet]) / own_limit[wet]) > 0.95

    conv = _seg(plans[line, "conventional"])
    np.testing.assert_array_equal(conv["wet"], wet)
    wet_limit = K * psi(conv["v_rms"]) * WET_PEAK * W_G
    excess = np.abs(conv["fel"][wet]) / wet_limit[wet] - 1
    assert excess.max() > 0.01, "the conventional plan should ask more of the wet rail than it has"


@pytest.mark.parametrize("line", list(LINES))
def test_adhesion_energy_not_below_conventional(plans, line: str) -> None:
    adh, conv = plans[line, "adhesion"], plans[line, "conventional"]
    assert adh.segments == conv.segments
    assert adh.energy_kwh >= conv.energy_kwh * (1 - 1e-6)
    assert adh.creep_loss_kwh >= 0


def test_wet_costs_more_under_the_adhesion_model_only(plans) -> None:
    """Same running time: the wet stretch costs the adhesion plan energy, not the conventional."""
    mixed, dry = plans["mixed", "adhesion"], plans["dry", "adhesion"]
    assert mixed.energy_kwh > dry.energy_kwh * (1 + 1e-4)
    conv_mixed, conv_dry = plans["mixed", "conventional"], plans["dry", "conventional"]
    assert conv_mixed.energy_kwh == pytest.approx(conv_dry.energy_kwh, rel=1e-5)


@pytest.mark.parametrize("model", ["adhesion", "conventional"])
def test_mixed_line_switches_exactly_at_the_condition_boundaries(plans, model: str) -> None:
    response = plans["mixed", model]
    s = _seg(response)
    conditions = response.profile.segments.rail_condition
    # The rail condition is the worst under the train: wet from the head reaching the wet
    # stretch until the tail leaves it.
    a, b = MIXED_WET_SPAN_M
    b += CRH380AL.length_m
    inside = (s["start"] >= a - 1e-9) & (s["end"] <= b + 1e-9)
    for k, cond in enumerate(conditions):
        assert cond is (RailCondition.low_adhesion if inside[k] else RailCondition.dry)
    for boundary, (before, after) in (
        (a, (RailCondition.dry, RailCondition.low_adhesion)),
        (b, (RailCondition.low_adhesion, RailCondition.dry)),
    ):
        left = int(np.nonzero(np.isclose(s["end"], boundary, rtol=0, atol=1e-9))[0][0])
        right = int(np.nonzero(np.isclose(s["start"], boundary, rtol=0, atol=1e-9))[0][0])
        assert right == left + 1
        assert conditions[left] is before
        assert conditions[right] is after
        # At equal speed the limits are in the ratio of the peaks (ψ divided out).
        per_psi = s["limit"] / psi(s["v_rms"])
        ratio = per_psi[right] / per_psi[left]
        peaks = creep_curve(after).peak / creep_curve(before).peak
        assert ratio == pytest.approx(peaks, rel=1e-9)
    np.testing.assert_allclose(s["limit"] / psi(s["v_rms"]), K * s["peak"] * W_G, rtol=1e-9)


def test_bounds_cache_is_hit_on_the_second_solve() -> None:
    cache = BoundsCache()
    request = line_request("mixed")
    first = plan(request, cache=cache).response
    second = plan(request, cache=cache).response
    assert {b.rail_condition for b in first.bounds} == {
        RailCondition.dry,
        RailCondition.low_adhesion,
    }
    assert not any(b.from_cache for b in first.bounds)
    assert all(b.from_cache for b in second.bounds)
    assert (cache.hits, cache.misses) == (2, 2)
    strip = [b.model_dump(exclude={"from_cache"}) for b in first.bounds]
    assert strip == [b.model_dump(exclude={"from_cache"}) for b in second.bounds]
    assert second.energy_kwh == pytest.approx(first.energy_kwh, rel=1e-9)
    # Another line in a cached mode hits too.
    wet = plan(line_request("wet"), cache=cache).response
    assert [b.from_cache for b in wet.bounds] == [True]
    for box in first.bounds:
        peak = creep_curve(box.rail_condition).peak
        assert -peak <= box.gamma_lower < 0 < box.gamma_upper <= peak
        assert box.psi_lower == pytest.approx(float(psi(CRH380AL.max_speed_kmh / 3.6)))
        assert box.psi_upper == 1.0


@pytest.mark.parametrize("line", ["dry", "mixed"])
def test_energy_converges_with_the_mesh(plans, line: str) -> None:
    coarse = plans[line, "adhesion"]
    fine = plan(line_request(line, segment_length_m=100.0)).response
    assert fine.segments >= 1.8 * coarse.segments
    assert failed_enforced_checks(fine) == []
    assert fine.energy_kwh == pytest.approx(coarse.energy_kwh, rel=5e-3)


@pytest.fixture(scope="module")
def refined() -> PlanResponse:
    return plan(line_request("mixed", accuracy="refined")).response


def test_refined_accuracy_beats_fast(plans, refined: PlanResponse, record_property) -> None:
    fast = plans["mixed", "adhesion"]
    assert fast.accuracy.value == "fast" and refined.accuracy.value == "refined"
    assert fast.adhesion_accuracy is not None and refined.adhesion_accuracy is not None
    record_property("fast_err_max", fast.adhesion_accuracy.err_max)
    record_property("refined_err_max", refined.adhesion_accuracy.err_max)
    record_property("refined_err_ave", refined.adhesion_accuracy.err_ave)
    record_property("refined_solves", refined.adhesion_accuracy.solves)
    assert failed_enforced_checks(refined) == []
    assert refined.adhesion_accuracy.solves > fast.adhesion_accuracy.solves
    assert refined.adhesion_accuracy.err_max < fast.adhesion_accuracy.err_max
    assert refined.adhesion_accuracy.err_ave < fast.adhesion_accuracy.err_ave


def test_refined_accuracy_reaches_one_percent(refined: PlanResponse) -> None:
    assert refined.adhesion_accuracy is not None
    err_max = refined.adhesion_accuracy.err_max
    assert err_max < 0.01, f"refined err_max = {err_max:.4f}"


@pytest.mark.parametrize("line", list(LINES))
def test_wheelset_rail_force_within_motor_plus_inertia(plans, line: str) -> None:
    """f_ele − F_m ≤ (J_w/R_w²)·max(0, −a): the rail never gives more than motor plus wheels."""
    s = _seg(plans[line, "adhesion"])
    excess = s["fel"] - s["fm"] - J_OVER_R2 * np.maximum(0.0, -s["accel"])
    assert excess.max() <= 1e-3 * CRH380AL.max_traction_force_n
    # Linearised wheelset: (F_m − f_ele) = (J_w/R_w²)·a exactly, so the total is M_eff's.
    np.testing.assert_allclose(
        s["fm"] - s["fel"], J_OVER_R2 * s["accel"], atol=1e-3 * CRH380AL.max_traction_force_n
    )


@pytest.mark.parametrize("line", ["dry", "wet"])
def test_energy_balance_with_the_wheelset(plans, line: str) -> None:
    """Body plus wheelset: motor and brake work = ½ M_eff Δv² + M g ΔH + drag (0.5 %)."""
    s = _seg(plans[line, "adhesion"])
    response = plans[line, "adhesion"]
    v = np.array(response.profile.nodes.speed_mps)
    d = s["d"]
    work = np.sum((s["fm"] + s["fmec"]) * d)
    m_eff = CRH380AL.mass_kg * (1 + CRH380AL.rotating_mass_factor)
    kinetic = 0.5 * m_eff * (v[-1] ** 2 - v[0] ** 2)
    potential = M_G * height_gain_m(line_request(line))
    c = CRH380AL
    vm, v2m = 0.5 * (v[:-1] + v[1:]), 0.5 * (v[:-1] ** 2 + v[1:] ** 2)
    drag = np.sum((c.davis_a_n + c.davis_b_n_per_mps * vm + c.davis_c_n_per_mps2 * v2m) * d)
    traction_work = np.sum(np.maximum(s["fm"] + s["fmec"], 0) * d)
    assert work == pytest.approx(kinetic + potential + drag, abs=5e-3 * traction_work)


def test_paper_wheelset_reports_the_omega_relaxation(record_property) -> None:
    response = plan(line_request("dry", wheelset="paper")).response
    assert response.wheelset.value == "paper"
    checks = {c.name: c for c in response.checks}
    assert "relaxation_omega2_beta" in checks
    record_property("relaxation_omega2_beta", checks["relaxation_omega2_beta"].value)
    record_property("paper_energy_kwh", response.energy_kwh)


def test_minimum_running_time_agrees_with_the_infeasibility_report() -> None:
    """The minimum a too-short timetable reports, `minimum_running_time` and a feasible plan agree.

    On the all-wet line the adhesion limit sets the minimum, so this exercises the adhesion model.
    """
    request = line_request("wet", running_time_s=290.0)
    with pytest.raises(ProgramInfeasible) as info:
        plan(request)
    assert info.value.kind is InfeasibleKind.running_time
    reported = info.value.minimum_running_time_s
    assert reported is not None and reported > 290.0
    feasible = plan(line_request("wet", running_time_s=reported + 1.0)).response
    assert failed_enforced_checks(feasible) == []
    t_min = minimum_running_time(request)
    assert t_min <= feasible.running_time_s * (1 + 1e-3), (
        f"minimum_running_time gives {t_min:.2f} s, yet a {feasible.running_time_s:.2f} s plan "
        "passes every check"
    )
    assert t_min == pytest.approx(reported, rel=0.01)


def test_leaving_a_stop_on_very_low_adhesion_keeps_to_the_true_law() -> None:
    """Leaving Eastfield (km 49 of the 150 km journey) on very low adhesion: the ψ tangents at
    4–6 m/s are steep and run below zero before the limit, so the McCormick box's Ψ_L < 0 and
    its planes alone would allow 2.2 % more than k ψ(v) γ_peak W g there."""
    from service.examples import EXAMPLES_DIR

    data = json.loads((EXAMPLES_DIR / "journey_150km.json").read_text())
    data["rail_conditions"] = [
        {"start_m": 31_032.0, "end_m": 70_983.0, "condition": "very_low_adhesion"}
    ]
    response = plan(PlanRequest.model_validate(data)).response
    assert not failed_enforced_checks(response)
    seg = response.profile.segments
    mid = (np.asarray(seg.start_m) + np.asarray(seg.end_m)) / 2
    nodes = response.profile.nodes
    b = np.asarray(nodes.speed_mps) ** 2
    v_rms = np.sqrt((b[:-1] + b[1:]) / 2)
    peak = creep_curve(RailCondition.very_low_adhesion).peak
    limit = K * psi(v_rms) * peak * W_G
    leaving = (mid > 49_000.0) & (mid < 49_200.0)
    assert leaving.sum() >= 3 and v_rms[leaving].max() < 12.0
    fel = np.abs(np.asarray(seg.adhesion_force_n))
    assert np.all(fel[leaving] <= limit[leaving] * (1 + 1e-3))
    assert np.max(fel[leaving] / limit[leaving]) > 0.97  # it leaves at the limit
