"""Random re-plans of the bundled examples: each one a plan that passes its enforced checks, or a
reason why none exists.

Each case takes one of the examples planned dry, the train at a random node of that plan (on
the journeys sometimes standing at a stop, part of its dwell served), a wet, low or very low
adhesion span from near the train, sometimes a temporary restriction ahead (60–200 km/h), a
train running late (up to 150 s), a running time changed by −60 to +120 s, or a stop's or
timing point's window moved by up to a minute, and re-plans it graded, uniform or with a 20 or
40 km horizon, by plan id or inline. It prints every case whose plan fails an
enforced check or whose solve raises anything but `ProgramInfeasible`, the infeasible ones with
their reasons, and the plans of a train too fast to brake for a limit (over it, with the
warning the service answers with), then the counts.

    python bench/replan_fuzz.py --seed 1 --cases 60
"""

from __future__ import annotations

import argparse
import json
import random
from collections import Counter

from replan_latency import EXAMPLES, state_at

from schemas.plan import PlanRequest
from schemas.replan import ReplanOptions, RunState
from service.worker import unexplained_failures
from solver.errors import ProgramInfeasible
from solver.planner import PlanOutcome, plan
from solver.replan import replan
from solver.runstate import StandingPlan

NAMES = ("line_100km_dry.json", "journey_150km.json", "journey_regional_60km.json")
CONDITIONS = ("wet", "low_adhesion", "very_low_adhesion")
WINDOW_KEYS = (
    "earliest_arrival_s",
    "latest_arrival_s",
    "earliest_departure_s",
    "earliest_s",
    "latest_s",
)
"""The windows of stops and timing points a case may move."""
OPTIONS: tuple[dict[str, float | str], ...] = (
    {},
    {"replan_mesh": "uniform"},
    {"horizon_m": 20_000.0},
    {"horizon_m": 40_000.0},
)


def dry_plans() -> dict[str, tuple[PlanRequest, PlanOutcome]]:
    out = {}
    for name in NAMES:
        data = json.loads((EXAMPLES / name).read_text())
        data["rail_conditions"] = []
        request = PlanRequest.model_validate(data)
        out[name] = (request, plan(request))
    return out


def case(
    rng: random.Random, plans: dict[str, tuple[PlanRequest, PlanOutcome]]
) -> tuple[str, str, PlanRequest, RunState, dict[str, float | str], bool]:
    """A random re-plan: its example, description, request, state, options and whether
    inline."""
    name = rng.choice(NAMES)
    dry, planned = plans[name]
    length_m = dry.line.length_m
    stops = planned.response.stops
    if stops and rng.random() < 0.2:
        stop = rng.choice(stops)
        served = rng.uniform(0, stop.departure_s - stop.arrival_s)
        state = RunState(
            position_m=stop.position_m,
            speed_mps=0.0,
            elapsed_s=stop.arrival_s + served,
            dwell_left_s=stop.departure_s - stop.arrival_s - served,
        )
    else:
        at_m = rng.uniform(500, length_m - 3_000)
        state = RunState(**state_at(planned.response.model_dump(mode="json"), at_m))
    start_m = min(state.position_m + rng.choice([0.0, rng.uniform(0, 10_000)]), length_m - 1_000)
    condition = rng.choice(CONDITIONS)
    data = dry.model_dump(mode="json")
    data["rail_conditions"] = [
        {
            "start_m": start_m,
            "end_m": min(start_m + rng.uniform(3_000, 40_000), length_m),
            "condition": condition,
        }
    ]
    what = f"{name}, km {state.position_m / 1e3:.2f} at {state.speed_mps * 3.6:.0f} km/h, "
    if state.dwell_left_s:
        what += f"{state.dwell_left_s:.0f} s of dwell left, "
    what += f"{condition} km {start_m / 1e3:.1f}–{data['rail_conditions'][0]['end_m'] / 1e3:.1f}"
    at_m = state.position_m + rng.uniform(1_500, 30_000)
    if rng.random() < 0.4 and at_m < length_m - 2_000:
        limit = rng.choice([60, 80, 120, 160, 200])
        end_m = min(at_m + rng.uniform(800, 5_000), length_m - 500)
        data["line"]["speed_restrictions"] = [{"start_m": at_m, "end_m": end_m, "limit_kmh": limit}]
        what += f", {limit} km/h km {at_m / 1e3:.1f}–{end_m / 1e3:.1f}"
    if rng.random() < 0.3:
        late = rng.uniform(0, 150)
        state = state.model_copy(update={"elapsed_s": state.elapsed_s + late})
        what += f", {late:.0f} s late"
    tt = data["timetable"]
    if rng.random() < 0.2:
        change = rng.uniform(-60, 120)
        tt["running_time_s"] += change
        what += f", running time {change:+.0f} s"
    windows = [
        (w, key)
        for w in (*tt.get("stops", []), *tt.get("timing_points", []))
        for key in WINDOW_KEYS
        if w.get(key) is not None
    ]
    if windows and rng.random() < 0.2:
        window, key = rng.choice(windows)
        shift = rng.uniform(-60, 60)
        window[key] += shift
        what += f", {window['name']} {key} {shift:+.0f} s"
    options = dict(rng.choice(OPTIONS))
    inline = rng.random() < 0.25
    what += f", {options or 'graded'}{', inline' if inline else ''}"
    return name, what, PlanRequest.model_validate(data), state, options, inline


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--cases", type=int, default=60)
    args = parser.parse_args()
    rng = random.Random(args.seed)
    plans = dry_plans()
    counts: Counter[str] = Counter()
    for _ in range(args.cases):
        name, what, request, state, options, inline = case(rng, plans)
        planned = plans[name][1]
        standing = None if inline else StandingPlan.from_response(planned.response, planned.windows)
        try:
            response = replan(
                request,
                state,
                plan_id="fuzz",
                replanned_from=None if inline else planned.response.plan_id,
                time_limit_s=60.0,
                standing=standing,
                options=ReplanOptions.model_validate(options),
            ).response
        except ProgramInfeasible as exc:
            counts["no plan, with a reason"] += 1
            print(f"no plan  {what}: {exc}")
            continue
        except Exception as exc:  # what the bench is for: any other failure is a defect
            counts["FAILED: raised"] += 1
            print(f"RAISED   {what}: {type(exc).__name__}: {exc}")
            continue
        unexplained = set(unexplained_failures(response))
        failed = [
            f"{c.name} {c.value:.4g} > {c.limit:g}"
            for c in response.checks
            if c.name in unexplained
        ]
        if not failed and not response.checks_passed:
            counts["plan over a limit it cannot brake for, with a warning"] += 1
            print(f"overspeed {what}: {response.warnings[0]}")
            continue
        if failed:
            counts["FAILED: checks"] += 1
            print(f"CHECKS   {what}: {response.status.value}, {'; '.join(failed)}")
        else:
            counts[f"plan, {response.status.value}"] += 1
    print("\n" + ", ".join(f"{k}: {v}" for k, v in sorted(counts.items())))


if __name__ == "__main__":
    main()
