"""Driver advice: lines no shorter than the minimum, with times and reasons, that a driver
following them in closed loop keeps every limit with (the 100 km wet example and a journey)."""

from __future__ import annotations

import itertools
import json

import numpy as np
import pytest

from schemas.plan import AdviceOptions, AdviceReason, PlanRequest, PlanResponse, Regime
from service.examples import EXAMPLES_DIR
from solver.advice import (
    HOLD_BAND_KMH,
    STANDSTILL_MPS,
    advice_run_of,
    advice_segments,
    merge_lines,
)
from solver.planner import plan
from solver.simulate import simulate
from solver.view import route_view

OVERSPEED_MPS = 0.03
"""Overspeed the closed loop may show (0.1 km/h): the driver's PI lags the plan by millimetres
per second on the grades, following the plan itself as much as its advice."""


def _request(name: str, min_duration_s: float | None = None) -> PlanRequest:
    request = PlanRequest.model_validate_json((EXAMPLES_DIR / name).read_text())
    if min_duration_s is None:
        return request
    return request.model_copy(
        update={"advice_options": AdviceOptions(min_duration_s=min_duration_s)}
    )


@pytest.fixture(scope="module", params=["line_100km_wet.json", "journey_regional_60km.json"])
def example(request: pytest.FixtureRequest) -> tuple[PlanRequest, PlanResponse]:
    req = _request(request.param)
    return req, plan(req).response


def _durations(response: PlanResponse) -> np.ndarray:
    return np.array([a.end_time_s - a.start_time_s for a in response.advice])


def _to_rest(response: PlanResponse, k: int) -> bool:
    line = response.advice[k]
    nodes = response.profile.nodes
    end = int(np.argmin(np.abs(np.asarray(nodes.position_m) - line.end_m)))
    return line.regime is Regime.brake and nodes.speed_mps[end] < STANDSTILL_MPS


def test_no_line_under_the_minimum_but_the_braking_to_a_stop(example) -> None:
    request, response = example
    shortest = request.advice_options.min_duration_s
    for k, duration in enumerate(_durations(response)):
        assert duration >= shortest - 0.05 or _to_rest(response, k), response.advice[k]


def test_lines_tile_the_run_in_time_and_distance(example) -> None:
    _, response = example
    advice = response.advice
    nodes = response.profile.nodes
    assert advice[0].start_m == nodes.position_m[0] and advice[-1].end_m == nodes.position_m[-1]
    assert advice[0].start_time_s == 0.0
    assert advice[-1].end_time_s == pytest.approx(response.running_time_s, abs=0.05)
    departures = {round(s.departure_s, 1) for s in response.stops}
    for a, b in itertools.pairwise(advice):
        assert a.end_m == b.start_m and a.end_m > a.start_m
        # Contiguous in time but at a stop, where the next line starts at the departure.
        assert b.start_time_s == a.end_time_s or b.start_time_s in departures
        assert a.regime is not b.regime or b.start_time_s in departures
    for stop in response.stops:
        assert any(abs(a.start_m - stop.position_m) < 1 for a in advice), stop.name


def test_every_line_says_why_and_brakes_say_the_regen_share(example) -> None:
    _, response = example
    for line in response.advice:
        assert isinstance(line.reason, AdviceReason)
        if line.regime is Regime.brake:
            assert line.regen_share is not None and 0 <= line.regen_share <= 1
        if line.regime in (Regime.traction, Regime.coast):
            assert line.regen_share is None
    last = response.advice[-1]
    assert last.regime is Regime.brake and last.reason is AdviceReason.stop
    # The last metres to a standstill blend in the pneumatic brake.
    assert last.regen_share is not None and last.regen_share < 1


def test_holding_speed_is_cruise_not_traction(example) -> None:
    _, response = example
    nodes = response.profile.nodes
    x = np.asarray(nodes.position_m)
    kmh = 3.6 * np.asarray(nodes.speed_mps)
    for line in response.advice:
        if line.regime is Regime.traction:
            a, b = np.argmin(np.abs(x - line.start_m)), np.argmin(np.abs(x - line.end_m))
            assert abs(kmh[b] - kmh[a]) >= HOLD_BAND_KMH, line


def test_merging_never_hides_a_brake(example) -> None:
    _, response = example
    advised = advice_segments(response)
    planned = response.profile.segments.regime
    hidden = [i for i, r in enumerate(planned) if r is Regime.brake and advised[i] is not r]
    assert hidden == []


def test_fewer_lines_than_the_plan_has_regime_changes() -> None:
    request = _request("line_100km_wet.json")
    merged = plan(request).response
    raw = plan(_request("line_100km_wet.json", min_duration_s=0.0)).response
    assert len(merged.advice) < len(raw.advice)
    assert min(_durations(raw)) < 10.0  # the unmerged advice has the short lines of the issue
    longer = plan(_request("line_100km_wet.json", min_duration_s=30.0)).response
    assert len(longer.advice) < len(merged.advice)
    for k, duration in enumerate(_durations(longer)):
        assert duration >= 30.0 - 0.05 or _to_rest(longer, k)


def _merged(
    kmh: np.ndarray, regimes: list[Regime], min_duration_s: float, braking: np.ndarray | None = None
) -> tuple[list, np.ndarray, np.ndarray]:
    """`merge_lines` over 100 m segments at the node speeds `kmh`: the lines, and when each
    segment starts and ends (s)."""
    v = kmh / 3.6
    seg_s = 100.0 / ((v[:-1] + v[1:]) / 2)
    end_s = np.cumsum(seg_s)
    start_s = end_s - seg_s
    return merge_lines(regimes, start_s, end_s, v, min_duration_s, set(), braking), start_s, end_s


def test_a_short_hold_at_a_speed_peak_is_lengthened_not_merged_into_the_pulls() -> None:
    """Pull from 100 to 150 km/h, hold 150 for 100 m (2.4 s), pull lightly while slowing to
    120 km/h: merged into either pull, one traction line would pull only to 120 km/h."""
    kmh = np.r_[np.linspace(100, 150, 11), 150.0, np.linspace(150, 120, 11)[1:]]
    regimes = [Regime.traction] * 10 + [Regime.cruise] + [Regime.traction] * 10
    lines, start_s, end_s = _merged(kmh, regimes, 10.0)
    assert [ln.regime for ln in lines] == [Regime.traction, Regime.cruise, Regime.traction]
    hold = lines[1]
    assert hold.first == 10
    assert end_s[hold.last] - start_s[hold.first] >= 10.0
    assert kmh[lines[0].last + 1] == pytest.approx(150.0)  # the first pull reaches the peak


def test_a_short_hold_at_a_peak_before_a_short_pull_is_lengthened_backwards() -> None:
    """As above, but the pull after the hold is 12 s: lengthened into it, the hold would leave
    it 2.4 s, to be merged away; the hold takes the end of the pull before instead."""
    kmh = np.r_[np.linspace(100, 150, 11), 150.0, np.linspace(150, 140, 6)[1:]]
    regimes = [Regime.traction] * 10 + [Regime.cruise] + [Regime.traction] * 5
    lines, _, _ = _merged(kmh, regimes, 10.0)
    assert [ln.regime for ln in lines] == [Regime.traction, Regime.cruise, Regime.traction]
    hold, after = lines[1], lines[2]
    assert hold.last == 10 and hold.first < 10
    assert (after.first, after.last) == (11, 15)


def test_a_short_hold_by_braking_merges_into_the_brake_not_the_coast() -> None:
    """Coast down a descent from 130 to the 140 km/h limit, hold it one segment by braking,
    brake for a lower limit: merged into the coast, the hold would leave the train coasting
    over the limit; it merges into the brake."""
    kmh = np.r_[np.linspace(130, 140, 11), 140.0, np.linspace(140, 100, 11)[1:]]
    regimes = [Regime.coast] * 10 + [Regime.cruise] + [Regime.brake] * 10
    braking = np.r_[np.zeros(10, bool), np.ones(11, bool)]
    lines, _, _ = _merged(kmh, regimes, 10.0, braking)
    assert [(ln.regime, ln.first) for ln in lines] == [(Regime.coast, 0), (Regime.brake, 10)]


def test_a_short_pull_between_coasts_pulls_earlier_not_merged_away() -> None:
    """Coast at 80 km/h, pull to 112 km/h in 300 m (11 s), coast: merged into a coast, the pull
    would be lost and the train run late; lengthened over the coast before, it keeps its
    target and ends where the plan's pull ends."""
    kmh = np.r_[np.full(10, 80.0), np.linspace(80, 112, 4), np.linspace(112, 105, 11)[1:]]
    regimes = [Regime.coast] * 9 + [Regime.traction] * 3 + [Regime.coast] * 11
    lines, start_s, end_s = _merged(kmh, regimes, 20.0)
    assert [ln.regime for ln in lines] == [Regime.coast, Regime.traction, Regime.coast]
    pull = lines[1]
    assert pull.last == 11 and pull.first < 9
    assert end_s[pull.last] - start_s[pull.first] >= 20.0


def test_following_the_merged_advice_keeps_every_limit(example) -> None:
    _assert_advice_keeps_limits_and_time(*example)


def test_following_the_advice_on_low_adhesion_brakes_within_the_grip() -> None:
    """The regional journey in 2 173 s with low adhesion from km 12.3 to 50.6 and 20 s lines:
    before the 90 km/h limit at km 26.2 the plan brakes at 128 kN, 74 of them regenerated and
    the rest pneumatic; a driver regenerating all that the motor could (110 kN) would ask the
    powered axles for more than the rail gives, and overran the limit by 1.8 km/h."""
    data = json.loads((EXAMPLES_DIR / "journey_regional_60km.json").read_text())
    data["timetable"]["running_time_s"] = 2173.2
    data["rail_conditions"] = [{"start_m": 12_250, "end_m": 50_570, "condition": "low_adhesion"}]
    data["advice_options"] = {"min_duration_s": 20.0}
    request = PlanRequest.model_validate(data)
    _assert_advice_keeps_limits_and_time(request, plan(request).response)


def _assert_advice_keeps_limits_and_time(request: PlanRequest, response: PlanResponse) -> None:
    advised = advice_run_of(request, response)
    changed = np.abs(
        np.asarray(advised.profile.nodes.speed_mps) - np.asarray(response.profile.nodes.speed_mps)
    )
    assert changed.max() > 0.05  # merged lines are run by their regime, not as planned
    by_plan = simulate(request, response)
    by_advice = simulate(request, advised)
    assert by_advice.reached_end
    assert by_advice.max_overspeed_mps <= max(OVERSPEED_MPS, by_plan.max_overspeed_mps + 0.005)
    assert abs(by_advice.delay_s) < 5.0
    assert by_advice.end_stop_error_m is not None and abs(by_advice.end_stop_error_m) < 1.0
    assert [s.name for s in by_advice.stops] == [s.name for s in response.stops]
    for stop in by_advice.stops:
        assert abs(stop.stop_error_m) < 1.0


@pytest.mark.parametrize(
    "name", ["line_100km_wet.json", "journey_150km.json", "journey_regional_60km.json"]
)
def test_every_reason_is_borne_out_by_the_plan(name: str) -> None:
    request = _request(name)
    response = plan(request).response
    seg, nodes = response.profile.segments, response.profile.nodes
    starts, ends = np.asarray(seg.start_m), np.asarray(seg.end_m)
    v = np.asarray(nodes.speed_mps)
    limit = np.asarray(nodes.speed_limit_mps)
    route = route_view(request, response)
    for k, line in enumerate(response.advice):
        inside = (starts >= line.start_m - 1e-6) & (ends <= line.end_m + 1e-6)
        a, b = np.flatnonzero(inside)[[0, -1]]
        following = response.advice[k + 1] if k + 1 < len(response.advice) else None
        if line.reason is AdviceReason.neutral_section:
            assert any(s.start_m < line.end_m and s.end_m > line.start_m for s in route.motor_off)
        elif line.reason is AdviceReason.stop:
            to_rest = [v[b + 1]] + ([following.target_speed_kmh / 3.6] if following else [])
            assert min(to_rest) < STANDSTILL_MPS, line
        elif line.reason is AdviceReason.limit_ahead:
            assert line.regime in (Regime.coast, Regime.brake)
            assert limit[b + 1 :].size and limit[b + 1 :].min() < v[a], line
        elif line.reason is AdviceReason.wet_rail:
            rides = [
                seg.rail_condition[i] != "dry"
                and abs(seg.adhesion_force_n[i]) >= 0.97 * seg.adhesion_limit_n[i]
                for i in range(a, b + 1)
            ]
            assert any(rides), line
        elif line.reason is AdviceReason.speed_limit:
            assert abs(v[b + 1] - limit[b + 1]) < 2.0 / 3.6, line
        elif line.reason is AdviceReason.gradient:
            assert abs(np.mean(route.gradient_permille[a : b + 1])) >= 5.0, line
    reasons = {line.reason for line in response.advice}
    assert {AdviceReason.stop, AdviceReason.limit_ahead, AdviceReason.speed_limit} <= reasons
    expected = {
        "line_100km_wet.json": {AdviceReason.wet_rail, AdviceReason.gradient},
        "journey_150km.json": {AdviceReason.neutral_section},
        "journey_regional_60km.json": set(),
    }[name]
    assert expected <= reasons
