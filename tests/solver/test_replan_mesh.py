"""Graded re-plan meshes and the receding horizon against the uniform re-plan they replace.

The 100 km example is planned dry and re-planned from its own state at km 20.5 with the rail wet
to km 55, as a DAS would when the rail turns wet ahead.
"""

from __future__ import annotations

import json
import time
from typing import Any

import numpy as np
import pytest

import solver.replan
from schemas.plan import PlanRequest, PlanResponse
from schemas.replan import ReplanOptions, RunState
from service.examples import EXAMPLES_DIR
from solver.errors import InfeasibleKind, ProgramInfeasible, SolverTimeLimitError
from solver.grading import (
    BEFORE_STOP_M,
    COARSEST_M,
    GROWTH,
    MAX_SAMPLES,
    ZONE_EASE,
    Grading,
)
from solver.planner import PlanOutcome, plan
from solver.replan import replan
from solver.runstate import StandingPlan
from solver.train import TrainModel

AT_M = 20_500.0
WET_TO_M = 55_000.0
NEAR_M = 10_000.0


def _request(name: str, **options: Any) -> PlanRequest:
    data = json.loads((EXAMPLES_DIR / name).read_text())
    data["rail_conditions"] = []
    data.setdefault("options", {}).update(options)
    return PlanRequest.model_validate_json(json.dumps(data))


def _state(response: PlanResponse, position_m: float) -> RunState:
    nodes = response.profile.nodes
    k = int(np.argmin(np.abs(np.asarray(nodes.position_m) - position_m)))
    return RunState(
        position_m=nodes.position_m[k], speed_mps=nodes.speed_mps[k], elapsed_s=nodes.time_s[k]
    )


def _wet(request: PlanRequest, start_m: float, end_m: float) -> PlanRequest:
    return _changed(request, (start_m, end_m, "wet"))


def _changed(
    request: PlanRequest,
    rail: tuple[float, float, str],
    restriction: tuple[float, float, float] | None = None,
) -> PlanRequest:
    """`request` with one rail-condition span (start, end m, condition) and, if given, one
    temporary restriction (start, end m, km/h)."""
    data = request.model_dump(mode="json")
    start_m, end_m, condition = rail
    data["rail_conditions"] = [{"start_m": start_m, "end_m": end_m, "condition": condition}]
    if restriction is not None:
        start_m, end_m, limit_kmh = restriction
        data["line"]["speed_restrictions"] = [
            {"start_m": start_m, "end_m": end_m, "limit_kmh": limit_kmh}
        ]
    return PlanRequest.model_validate_json(json.dumps(data))


def _running_time(request: PlanRequest, running_time_s: float) -> PlanRequest:
    data = request.model_dump(mode="json")
    data["timetable"]["running_time_s"] = running_time_s
    return PlanRequest.model_validate(data)


@pytest.fixture(scope="module")
def standing() -> tuple[PlanRequest, PlanOutcome]:
    request = _request("line_100km_dry.json")
    return request, plan(request)


def _replan(
    standing: tuple[PlanRequest, PlanOutcome], inline: bool = False, **options: Any
) -> tuple[PlanResponse, RunState]:
    """Re-plan from km 20.5 with the rail wet to km 55: by plan id (from the standing plan's
    tangents), or `inline` (the request alone)."""
    request, planned = standing
    state = _state(planned.response, AT_M)
    wet = _wet(request, state.position_m, WET_TO_M)
    return _replan_from(planned, wet, state, inline, **options), state


def _replan_from(
    planned: PlanOutcome,
    request: PlanRequest,
    state: RunState,
    inline: bool = False,
    **options: Any,
) -> PlanResponse:
    """Re-plan `request` from `state`: by plan id from `planned`, or `inline`."""
    return replan(
        request,
        state,
        plan_id="re",
        replanned_from=None if inline else planned.response.plan_id,
        time_limit_s=60.0,
        standing=None if inline else StandingPlan.from_response(planned.response, planned.windows),
        options=ReplanOptions.model_validate(options),
    ).response


@pytest.fixture(scope="module")
def uniform(standing: tuple[PlanRequest, PlanOutcome]) -> PlanResponse:
    return _replan(standing, replan_mesh="uniform")[0]


@pytest.fixture(scope="module")
def graded(standing: tuple[PlanRequest, PlanOutcome]) -> PlanResponse:
    return _replan(standing)[0]


def _speed_kmh(response: PlanResponse, x_m: np.ndarray) -> np.ndarray:
    nodes = response.profile.nodes
    return 3.6 * np.interp(x_m, nodes.position_m, nodes.speed_mps)


def _energy_to_kwh(response: PlanResponse, x_m: float) -> float:
    """Net segment energy from the response's start to `x_m` (kWh, auxiliaries apart)."""
    seg = response.profile.segments
    start, end = np.asarray(seg.start_m), np.asarray(seg.end_m)
    share = np.clip((x_m - start) / (end - start), 0.0, 1.0)
    return float((np.asarray(seg.energy_kwh) * share).sum())


def test_grading_grows_geometrically_from_its_zones() -> None:
    g = Grading(100.0, np.array([[1_000.0, 2_000.0]]))
    s = np.array([1_500.0, 2_000.0, 3_000.0, 50_000.0])
    assert g.size_m(s) == pytest.approx([100.0, 100.0, 100.0 + (GROWTH - 1) * 1_000.0, COARSEST_M])
    nodes = g.nodes_m(np.array([0.0, 1_000.0, 2_000.0, 30_000.0]))
    seg = np.diff(nodes)
    inside = (nodes[:-1] >= 1_000.0) & (nodes[1:] <= 2_000.0)
    assert seg[inside] == pytest.approx(100.0, rel=0.05)
    assert seg.max() <= COARSEST_M + 1e-6
    ratio = seg[1:] / seg[:-1]
    after = nodes[1:-1] > 2_000.0
    assert ratio[after].max() < GROWTH * 1.1  # no jump above the growth, but where a cut falls
    assert {0.0, 1_000.0, 2_000.0, 30_000.0} <= set(nodes.tolist())


def test_eased_zones_are_coarser_and_the_finer_zone_wins_where_they_meet() -> None:
    """An eased zone holds ZONE_EASE × the fine length and grows from there; near a fine zone
    the finer size of the two applies."""
    g = Grading(100.0, np.array([[0.0, 1_000.0]]), np.array([[5_000.0, 6_000.0]]))
    eased = ZONE_EASE * 100.0
    s = np.array([500.0, 1_400.0, 5_500.0, 6_500.0, 3_000.0])
    expected = [
        100.0,
        100.0 + (GROWTH - 1) * 400.0,
        eased,
        eased + (GROWTH - 1) * 500.0,
        min(100.0 + (GROWTH - 1) * 2_000.0, eased + (GROWTH - 1) * 2_000.0),
    ]
    assert g.size_m(s) == pytest.approx(expected)
    nodes = g.nodes_m(np.array([0.0, 10_000.0]))
    seg, mid = np.diff(nodes), 0.5 * (nodes[1:] + nodes[:-1])
    assert seg[(mid > 5_200.0) & (mid < 5_800.0)] == pytest.approx(eased, rel=0.1)


def test_grading_of_many_zones_on_a_long_line_stays_bounded() -> None:
    """Overlapping zones merge, and on 2 000 km with a 1 m segment the integral is sampled at
    most `MAX_SAMPLES` times (memory stays small): 500 short zones 4 km apart."""
    starts = np.arange(0.0, 2_000_000.0, 4_000.0)
    zones = np.r_[np.c_[starts, starts + 100.0], np.c_[starts + 50.0, starts + 100.0]]
    g = Grading(1.0, zones)
    assert g.size_m(np.array([50.0, 2_100.0])) == pytest.approx([1.0, 1.0 + 0.15 * 1_900.0])
    cuts = np.array([0.0, 1_000_000.0, 2_000_000.0])
    nodes = g.nodes_m(cuts)
    assert set(cuts.tolist()) <= set(nodes.tolist()) and np.all(np.diff(nodes) > 0)
    assert np.diff(nodes).max() <= COARSEST_M + 1e-6
    # About 100 fine segments a zone and about 2 × (1/0.15) ln(1 + 0.15 · 1 950) growing ones.
    per_zone = 100 + 2 * np.log(1 + 0.15 * 1_950) / 0.15
    assert len(nodes) == pytest.approx(500 * per_zone, rel=0.25)
    assert len(nodes) > MAX_SAMPLES  # finer than the sampling, as asked


def test_graded_replan_matches_the_uniform_one_near_the_train_and_over_the_rest(
    uniform: PlanResponse, graded: PlanResponse
) -> None:
    assert graded.checks_passed and uniform.checks_passed
    assert graded.segments < 0.5 * uniform.segments
    x0 = graded.profile.nodes.position_m[0]
    near = np.linspace(x0, x0 + NEAR_M, 401)
    assert np.max(np.abs(_speed_kmh(graded, near) - _speed_kmh(uniform, near))) < 0.5
    e_uniform = _energy_to_kwh(uniform, x0 + NEAR_M)
    assert _energy_to_kwh(graded, x0 + NEAR_M) == pytest.approx(e_uniform, rel=5e-4)
    assert graded.energy_kwh == pytest.approx(uniform.energy_kwh, rel=1e-3)
    assert graded.running_time_s == pytest.approx(uniform.running_time_s, abs=1.0)


def test_graded_replan_says_which_stretches_are_coarse(graded: PlanResponse) -> None:
    seg = graded.profile.segments
    start, end = np.asarray(seg.start_m), np.asarray(seg.end_m)
    long = (end - start) > 150.0
    assert graded.coarse_spans
    covered = np.zeros(len(start), bool)
    for span in graded.coarse_spans:
        inside = (start >= span.start_m - 1e-6) & (end <= span.end_m + 1e-6)
        assert inside.sum() == span.segments
        assert (end - start)[inside].max() == pytest.approx(span.longest_segment_m)
        covered |= inside
    assert np.array_equal(covered, long)
    # Fine where the driver follows the plan now and before the terminus.
    x0 = start[0]
    assert not long[end <= x0 + NEAR_M].any()
    assert not long[start >= 100_000.0 - BEFORE_STOP_M].any()


def test_uniform_replan_has_no_coarse_stretch(uniform: PlanResponse) -> None:
    assert uniform.coarse_spans == []


def test_the_time_limit_and_the_timings_cover_the_grading_before_the_plan(
    standing: tuple[PlanRequest, PlanOutcome], monkeypatch: pytest.MonkeyPatch
) -> None:
    """A re-plan's grading taking 0.3 s of a 0.2 s limit leaves its plan no time; with a 5 s
    limit, the plan's `timings_ms.total` counts the 0.3 s."""
    request, planned = standing
    state = _state(planned.response, AT_M)
    wet = _wet(request, state.position_m, WET_TO_M)
    graded = solver.replan.graded

    def slow(*args: Any) -> Any:
        time.sleep(0.3)
        return graded(*args)

    monkeypatch.setattr(solver.replan, "graded", slow)
    from_standing = StandingPlan.from_response(planned.response, planned.windows)

    def again(limit_s: float) -> PlanResponse:
        return replan(
            wet,
            state,
            plan_id="re",
            replanned_from="a",
            time_limit_s=limit_s,
            standing=from_standing,
        ).response

    with pytest.raises(SolverTimeLimitError):
        again(0.2)
    assert again(5.0).timings_ms.total >= 300.0


def test_every_plan_carries_the_running_times_dual() -> None:
    """The price a horizon uses is the energy one more second saves (finite difference)."""
    request = _request("short_line.json")
    a = plan(request).response
    longer = request.timetable.model_copy(
        update={"running_time_s": request.timetable.running_time_s + 2.0}
    )
    b = plan(request.model_copy(update={"timetable": longer})).response
    assert a.time_price_kwh_per_s is not None and a.time_price_kwh_per_s > 0
    finite = (a.energy_kwh - b.energy_kwh) / 2.0
    assert a.time_price_kwh_per_s == pytest.approx(finite, rel=0.05)


def test_horizon_replan_plans_to_its_end_and_prices_the_rest(
    standing: tuple[PlanRequest, PlanOutcome], uniform: PlanResponse
) -> None:
    horizon, state = _replan(standing, horizon_m=40_000.0)
    _, planned = standing
    nodes = horizon.profile.nodes
    assert horizon.horizon_end_m is not None
    assert horizon.horizon_end_m >= max(state.position_m + 40_000.0, WET_TO_M)
    assert nodes.position_m[-1] == pytest.approx(horizon.horizon_end_m)
    # It ends at the standing plan's speed there, and leaves the rest the time it is given.
    ref = planned.response.profile.nodes
    at_end = np.interp(horizon.horizon_end_m, ref.position_m, ref.speed_mps)
    assert nodes.speed_mps[-1] == pytest.approx(at_end, abs=0.05)
    left = planned.response.running_time_s - state.elapsed_s - horizon.running_time_s
    assert horizon.horizon_time_left_s == pytest.approx(left, abs=0.01)
    assert horizon.time_price_kwh_per_s == pytest.approx(planned.response.time_price_kwh_per_s)
    arrival = next(c for c in horizon.checks if c.name == "arrival_time")
    assert not arrival.enforced and "horizon" in arrival.detail
    assert horizon.checks_passed
    # Priced: the standing plan beyond the horizon, less the price of the time left beyond it.
    ref_t = np.interp(horizon.horizon_end_m, ref.position_m, ref.time_s)
    beyond_s = ref.time_s[-1] - ref_t
    beyond_kwh = _energy_to_kwh(planned.response, 1e9) - _energy_to_kwh(
        planned.response, horizon.horizon_end_m
    )
    aux_kw = _request("line_100km_dry.json").train_spec.auxiliary_power_w / 1e3
    beyond_kwh += aux_kw * beyond_s / 3600
    priced = (
        horizon.energy_kwh
        + beyond_kwh
        - horizon.time_price_kwh_per_s * (horizon.horizon_time_left_s - beyond_s)
    )
    assert priced == pytest.approx(uniform.energy_kwh, rel=1e-3)


def test_horizon_does_not_end_on_a_full_power_acceleration(
    standing: tuple[PlanRequest, PlanOutcome],
) -> None:
    """From km 10, 40 km ends at km 50, where the standing plan accelerates at full power from
    the limit rise at km 49: a re-plan a little slower there could only meet the standing
    plan's speed with traction the train does not have (a loose u² ≤ b). The horizon ends where
    that acceleration does, and the plan is exact (its relaxation tight, every check passed)."""
    request, planned = standing
    state = _state(planned.response, 10_000.0)
    wet = _wet(request, state.position_m, state.position_m + 34_500.0)
    out = _replan_from(planned, wet, state, horizon_m=40_000.0)
    ref = planned.response.profile.nodes
    x, v = np.asarray(ref.position_m), np.asarray(ref.speed_mps)
    accel = np.diff(v**2) / (2 * np.diff(x))
    assert out.horizon_end_m is not None
    k = int(np.searchsorted(x, 50_000.0, side="right")) - 1
    assert accel[k] > 0.1  # the standing plan accelerates hard at km 50 ...
    j = int(np.searchsorted(x, out.horizon_end_m)) - 1
    assert out.horizon_end_m > 50_000.0 and accel[j + 1] < 0.1  # ... and not where it ends
    tight = next(c for c in out.checks if c.name == "relaxation_u2_b")
    assert tight.passed and out.checks_passed


def test_node_cuts_follow_a_plan_that_turns_its_node_speeds(
    standing: tuple[PlanRequest, PlanOutcome],
) -> None:
    """At km 63.2 the standing plan cruises: its tangent speeds at both ends of the first
    segment nearly agree, the faster (by a mm/s) gets the hyperbola's cut, and the re-plan,
    which accelerates there, would exceed its envelope at the mean speed by 0.23 %. The cuts
    are placed again at the plan's own speeds, and the plan keeps to its envelope."""
    request, planned = standing
    state = _state(planned.response, 63_200.0)
    changed = _changed(request, (63_292.0, 91_692.0, "low_adhesion"))
    out = _replan_from(planned, changed, state)
    assert out.checks_passed
    train = TrainModel.from_spec(request.train_spec)
    seg, nodes = out.profile.segments, out.profile.nodes
    v = np.asarray(nodes.speed_mps)
    mean_v = (v[:-1] + v[1:]) / 2  # D / t with t = 2D / (v_left + v_right)
    f = np.asarray(seg.motor_force_n)
    assert np.all(f <= train.traction.limit(mean_v) * (1 + 2e-3))


def test_horizon_the_train_cannot_reach_as_its_reference_does_plans_the_whole_rest(
    journey: tuple[PlanRequest, PlanOutcome],
) -> None:
    """An inline re-plan of the 150 km journey at km 58 (wet km 62.6–80.2): its reference, a
    coarse conventional plan, leaves Norbridge (km 99) faster than the adhesion lets the train,
    so no exact plan meets the reference's speed where the horizon would end (only a loose
    u² ≤ b does). The rest is planned whole instead, to the line end, every check passed."""
    request, planned = journey
    state = _state(planned.response, 57_951.0)
    wet = _wet(request, 62_583.0, 80_199.0)
    out = _replan_from(planned, wet, state, inline=True, horizon_m=40_000.0)
    assert out.horizon_end_m is None
    assert out.profile.nodes.position_m[-1] == pytest.approx(request.line.length_m)
    assert out.checks_passed


@pytest.mark.parametrize("mesh", ["graded", "uniform"])
def test_delayed_replan_on_very_low_adhesion_is_exact(
    regional: tuple[PlanRequest, PlanOutcome], mesh: str
) -> None:
    """The regional journey from km 8.1 with very low adhesion over km 9.7–49.4 cannot keep its
    time: the fastest run, whose energy rows stay tight (Σ e is the forces' energy) and whose
    solve converges on both meshes."""
    request, planned = regional
    state = _state(planned.response, 8_105.0)
    changed = _changed(request, (9_731.0, 49_446.0, "very_low_adhesion"))
    out = _replan_from(planned, changed, state, replan_mesh=mesh)
    assert out.status.value == "delayed" and out.predicted_delay_s > 100
    split = next(c for c in out.checks if c.name == "energy_split")
    assert split.value < 1e-3 and out.checks_passed


def test_a_train_too_fast_to_stop_at_the_next_station_is_told_so(
    journey: tuple[PlanRequest, PlanOutcome],
) -> None:
    """1.7 km before Norbridge at 165 km/h, the rail turning wet: no braking stops it there."""
    request, planned = journey
    state = _state(planned.response, 97_319.0)
    wet = _wet(request, state.position_m, 128_448.0)
    with pytest.raises(ProgramInfeasible, match=r"to stop at 'Norbridge' 1\.7 km ahead") as exc:
        _replan_from(planned, wet, state)
    assert exc.value.kind is InfeasibleKind.start_speed


def test_a_timing_point_s_earliest_time_holds_by_the_node_speeds(
    regional: tuple[PlanRequest, PlanOutcome],
) -> None:
    """The regional journey from km 14.5 (a restriction ahead, very low adhesion before Ashford
    Cross): coasting, the train would pass the Fenwick loop (km 20) 6.6 s before its earliest
    time. The time variables bound the time only from below, so the first solve met the window
    with u < √b instead of running slower; the plan passes the loop no earlier than asked by
    its own node speeds, every check passed."""
    request, planned = regional
    state = _state(planned.response, 14_500.0)
    changed = _changed(
        request, (24_200.0, 27_900.0, "very_low_adhesion"), (36_600.0, 40_600.0, 160.0)
    )
    out = _replan_from(planned, changed, state)
    assert out.checks_passed
    nodes = out.profile.nodes
    x, v = np.asarray(nodes.position_m), np.asarray(nodes.speed_mps)
    k = int(np.argmin(np.abs(x - 20_000.0)))
    passing_s = state.elapsed_s + float(np.sum(2 * np.diff(x)[:k] / (v[:-1] + v[1:])[:k]))
    earliest = request.timetable.timing_points[0].earliest_s
    assert earliest is not None and passing_s >= earliest - 1.0


def test_a_late_train_too_fast_to_brake_for_a_restriction_gets_the_hardest_braking(
    journey: tuple[PlanRequest, PlanOutcome],
) -> None:
    """The 150 km journey at km 64.3 and 273 km/h, 102 s late, a 60 km/h restriction 1.7 km
    ahead on low adhesion: no braking makes it, and the windows cannot be met either. The
    answer is the fastest run without them, braking as hard as allowed, over the restriction
    by what it cannot shed, and says both."""
    request, planned = journey
    state = _state(planned.response, 64_270.0)
    state = state.model_copy(update={"elapsed_s": state.elapsed_s + 102.0})
    changed = _changed(request, (64_300.0, 72_400.0, "low_adhesion"), (66_000.0, 68_800.0, 60.0))
    out = _replan_from(planned, changed, state, inline=True)
    assert out.status.value == "delayed" and out.predicted_delay_s > 0
    assert any("cannot brake in time for the 60 km/h limit" in w for w in out.warnings)
    failed = [c.name for c in out.checks if c.enforced and not c.passed]
    assert failed == ["speed_limit"]


def test_a_train_too_fast_for_a_restriction_never_runs_faster_to_keep_time(
    journey: tuple[PlanRequest, PlanOutcome],
) -> None:
    """The 150 km journey at km 118.9 and about 290 km/h, an 80 km/h restriction 1.8 km ahead
    (to km 125) and wet rail after it: the hardest braking reaches the restriction 100 km/h
    over, and runs the rest more than a minute later than the timetable. Soft limits would let
    the running time buy speed back inside the restriction (up to 213 km/h there, on more
    traction than the motors have): the answer is the fastest run within the braking's own
    speeds instead, `delayed`, within its motor envelope, showing the line's limits."""
    request, planned = journey
    state = _state(planned.response, 118_850.0)
    assert state.speed_mps * 3.6 > 280.0
    changed = _changed(request, (125_600.0, 139_100.0, "wet"), (120_600.0, 125_000.0, 80.0))
    out = _replan_from(planned, changed, state, inline=True)
    assert out.status.value == "delayed" and out.predicted_delay_s is not None
    assert out.predicted_delay_s > 60.0
    assert out.running_time_s == pytest.approx(
        request.timetable.running_time_s - state.elapsed_s + out.predicted_delay_s, abs=1.0
    )
    failed = [c.name for c in out.checks if c.enforced and not c.passed]
    assert failed == ["speed_limit"]
    warning = next(w for w in out.warnings if "cannot brake in time for the 80 km/h" in w)
    braking_over_kmh = float(warning.split("up to ")[1].split(" km/h")[0])
    nodes = out.profile.nodes
    x = np.asarray(nodes.position_m)
    v_kmh = 3.6 * np.asarray(nodes.speed_mps)
    limit_kmh = 3.6 * np.asarray(nodes.speed_limit_mps)
    inside = (x >= 120_600.0) & (x <= 125_000.0)
    assert np.all(limit_kmh[inside] == pytest.approx(80.0))
    # Over the limits by what the braking cannot shed (its limits are raised 0.3 m/s above its
    # speeds), never more; inside the restriction the speed only falls.
    assert np.max(v_kmh - limit_kmh) <= braking_over_kmh + 3.6 * 0.3 + 0.2
    assert np.all(np.diff(v_kmh[inside]) <= 1e-6)


def test_more_time_than_the_run_can_use_arrives_early_and_says_so(
    regional: tuple[PlanRequest, PlanOutcome],
) -> None:
    """The regional journey at km 53.4 and about 128 km/h, 6.6 km from its end, given 112 s
    more: braking to the limit ahead, coasting and braking to the stop takes 14 s less than is
    left, and every second more would cost auxiliary energy. The plan arrives early, its
    running time priced at nothing, and says so; held to the time it takes, it costs the same."""
    request, planned = regional
    state = _state(planned.response, 53_400.0)
    changed = _changed(request, (59_000.0, 60_000.0, "very_low_adhesion"))
    longer = _running_time(changed, changed.timetable.running_time_s + 112.0)
    out = _replan_from(planned, longer, state, inline=True)
    assert out.checks_passed and out.status.value == "optimal"
    left_s = longer.timetable.running_time_s - state.elapsed_s
    early_s = left_s - out.running_time_s
    assert early_s > 5.0
    assert out.time_price_kwh_per_s is not None and abs(out.time_price_kwh_per_s) < 1e-6
    assert any(f"arrives {early_s:.0f} s before the timetable" in w for w in out.warnings)
    held = _running_time(changed, longer.timetable.running_time_s - early_s)
    exact = _replan_from(planned, held, state, inline=True)
    assert exact.checks_passed and not any("before the timetable" in w for w in exact.warnings)
    assert exact.energy_kwh == pytest.approx(out.energy_kwh, abs=0.01)


def test_a_train_fast_before_a_timing_point_brakes_on_low_adhesion_to_be_late_enough(
    regional: tuple[PlanRequest, PlanOutcome],
) -> None:
    """The regional journey at km 19.3 and 122 km/h, 700 m before the Fenwick loop (earliest
    700 s, 24 s ahead), on very low adhesion from there: it has to brake at about what the
    rail allows to pass no earlier. Holding the earliest time by the node speeds at the first
    plan's speeds, which pass 3.5 s early, has no plan; held at the times the plans on the way
    reach, it is met within the window's tolerance, braking to it. An earliest time of 710 s
    no braking reaches: the plan passes about as late as the first could, and says so."""
    request, planned = regional
    state = _state(planned.response, 19_300.0)
    assert state.speed_mps * 3.6 > 115.0
    changed = _changed(
        request, (19_300.0, 26_600.0, "very_low_adhesion"), (40_900.0, 44_600.0, 80.0)
    )
    out = _replan_from(planned, _running_time(changed, 2_098.0), state, replan_mesh="uniform")
    assert out.checks_passed
    loop = next(p for p in out.timing_points if p.name == "Fenwick loop")
    assert loop.earliest_s == 700.0 and loop.time_s >= loop.earliest_s - 1.0
    seg = out.profile.segments
    before = np.asarray(seg.end_m) <= loop.position_m
    braking = np.asarray(seg.adhesion_force_n) + np.asarray(seg.mechanical_brake_force_n)
    assert braking[before].min() < -0.5 * np.asarray(seg.adhesion_limit_n)[before].min()

    data = changed.model_dump(mode="json")
    data["timetable"]["timing_points"][0]["earliest_s"] = 710.0
    later = _replan_from(planned, PlanRequest.model_validate(data), state, replan_mesh="uniform")
    assert later.checks_passed
    passed = next(p for p in later.timing_points if p.name == "Fenwick loop").time_s
    assert loop.time_s - 1.5 <= passed < 709.0
    assert any(
        f"reaches 'Fenwick loop' {710.0 - passed:.1f} s before its earliest time 710" in w
        for w in later.warnings
    )


def test_horizon_reaching_the_approach_to_the_terminus_plans_the_whole_rest(
    standing: tuple[PlanRequest, PlanOutcome], graded: PlanResponse
) -> None:
    whole, _ = _replan(standing, horizon_m=75_000.0)
    assert whole.horizon_end_m is None and whole.horizon_time_left_s is None
    assert whole.profile.nodes.position_m[-1] == pytest.approx(100_000.0)
    assert whole.energy_kwh == pytest.approx(graded.energy_kwh, rel=1e-9)


def test_inline_horizon_replan_takes_its_price_from_a_coarse_plan_of_the_rest(
    standing: tuple[PlanRequest, PlanOutcome], uniform: PlanResponse
) -> None:
    out, _ = _replan(standing, inline=True, horizon_m=40_000.0)
    assert out.horizon_end_m is not None and out.checks_passed
    # Without a standing plan the horizon reaches past the wet stretch it is told of.
    assert out.horizon_end_m >= WET_TO_M
    assert out.time_price_kwh_per_s is not None
    assert out.time_price_kwh_per_s == pytest.approx(uniform.time_price_kwh_per_s, rel=0.05)
    x0 = out.profile.nodes.position_m[0]
    near = np.linspace(x0, x0 + NEAR_M, 201)
    assert np.max(np.abs(_speed_kmh(out, near) - _speed_kmh(uniform, near))) < 2.0


def test_both_backends_read_the_same_time_price() -> None:
    direct = plan(_request("short_line.json")).response
    cvxpy = plan(_request("short_line.json", backend="cvxpy")).response
    assert direct.time_price_kwh_per_s is not None and cvxpy.time_price_kwh_per_s is not None
    assert cvxpy.time_price_kwh_per_s == pytest.approx(direct.time_price_kwh_per_s, rel=0.02)


def test_the_standing_plan_survives_the_store_unchanged(
    standing: tuple[PlanRequest, PlanOutcome],
) -> None:
    _, planned = standing
    before = StandingPlan.from_response(planned.response, planned.windows)
    after = StandingPlan.from_stored(json.loads(json.dumps(before.stored())))
    for name in StandingPlan.ARRAYS:
        assert np.array_equal(getattr(before, name), getattr(after, name))
    assert after.conditions == before.conditions
    assert after.stop_arrival_s == before.stop_arrival_s
    assert after.time_price_j_per_s == before.time_price_j_per_s


@pytest.fixture(scope="module")
def journey() -> tuple[PlanRequest, PlanOutcome]:
    request = _request("journey_150km.json")
    return request, plan(request)


@pytest.fixture(scope="module")
def regional() -> tuple[PlanRequest, PlanOutcome]:
    request = _request("journey_regional_60km.json")
    return request, plan(request)


def test_a_horizon_never_ends_on_the_approach_to_a_stop(
    journey: tuple[PlanRequest, PlanOutcome],
) -> None:
    """From km 60 a 30 km horizon would end 9 km before Norbridge (99 km): it reaches past the
    stop instead, and the stop inside it is served with its dwell."""
    request, planned = journey
    state = _state(planned.response, 60_000.0)
    out = _replan_from(planned, request, state, horizon_m=30_000.0)
    stop = next(s for s in request.timetable.stops if s.name == "Norbridge")
    assert out.horizon_end_m is not None and out.horizon_end_m > stop.position_m
    served = next(s for s in out.stops if s.name == "Norbridge")
    assert served.departure_s - served.arrival_s >= stop.dwell_s - 0.5
    assert served.arrival_s <= stop.latest_arrival_s + 0.5  # type: ignore[operator]
    assert out.checks_passed


def test_a_late_train_with_a_horizon_gets_the_fastest_rest(
    journey: tuple[PlanRequest, PlanOutcome],
) -> None:
    """Ten minutes late at km 60: no horizon can make the timetable, so the whole rest is planned
    as the fastest run, delayed, as without a horizon."""
    request, planned = journey
    on_time = _state(planned.response, 60_000.0)
    late = on_time.model_copy(update={"elapsed_s": on_time.elapsed_s + 600.0})
    out = _replan_from(planned, request, late, horizon_m=40_000.0)
    assert out.status.value == "delayed" and out.horizon_end_m is None
    assert out.predicted_delay_s is not None and out.predicted_delay_s > 0
    assert out.profile.nodes.position_m[-1] == pytest.approx(request.line.length_m)
