"""Random plans of the bundled examples, their advice followed in closed loop.

Each case takes one of the examples with its running time stretched by up to 12 %, often a
wet or low-adhesion span, and a minimum advice line of 5, 10, 20 or 30 s; it plans it, turns
the merged advice into the run of a driver who follows it (`solver.advice.advice_run_of`) and
simulates that run and the plan itself (`solver.simulate`, true adhesion law). A case is
off when the advised run arrives more than 5 s from the timetable, does not reach the end, or
overruns a limit by more than both the plan's own run does plus 0.005 m/s and 0.1 km/h: the
bounds tests/solver/test_advice.py holds the examples to. It prints every case, marking those
off, then their count.

    python bench/advice_fuzz.py --seed 1 --cases 30
"""

from __future__ import annotations

import argparse
import json
import random

from replan_latency import EXAMPLES

from schemas.plan import PlanRequest
from solver.advice import advice_run_of
from solver.errors import ProgramInfeasible
from solver.planner import plan
from solver.simulate import simulate

NAMES = (
    "line_100km_dry.json",
    "journey_150km.json",
    "journey_regional_60km.json",
    "short_line.json",
)
CONDITIONS = ("wet", "low_adhesion")
MIN_DURATIONS_S = (5.0, 10.0, 20.0, 30.0)
DELAY_S = 5.0
OVERSPEED_MPS = 0.03
"""As the advice tests: the closed loop's own lag (0.1 km/h)."""


def case(rng: random.Random) -> tuple[str, PlanRequest]:
    """A random plan request and its description."""
    name = rng.choice(NAMES)
    data = json.loads((EXAMPLES / name).read_text())
    tt = data["timetable"]
    tt["running_time_s"] = round(tt["running_time_s"] * rng.uniform(1.0, 1.12), 1)
    what = f"{name}, {tt['running_time_s']:.0f} s"
    length_m = data["line"]["length_m"]
    data["rail_conditions"] = []
    if rng.random() < 0.6:
        start_m = rng.uniform(0, 0.8 * length_m)
        end_m = min(length_m, start_m + rng.uniform(5_000, 40_000))
        condition = rng.choice(CONDITIONS)
        data["rail_conditions"] = [{"start_m": start_m, "end_m": end_m, "condition": condition}]
        what += f", {condition} km {start_m / 1e3:.1f}–{end_m / 1e3:.1f}"
    minimum_s = rng.choice(MIN_DURATIONS_S)
    data["advice_options"] = {"min_duration_s": minimum_s}
    return f"{what}, {minimum_s:.0f} s lines", PlanRequest.model_validate(data)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--cases", type=int, default=30)
    args = parser.parse_args()
    rng = random.Random(args.seed)
    off = 0
    for _ in range(args.cases):
        what, request = case(rng)
        try:
            response = plan(request).response
        except ProgramInfeasible as exc:
            print(f"no plan  {what}: {exc}")
            continue
        by_plan = simulate(request, response)
        by_advice = simulate(request, advice_run_of(request, response))
        over = max(OVERSPEED_MPS, by_plan.max_overspeed_mps + 0.005)
        bad = (
            abs(by_advice.delay_s) > DELAY_S
            or not by_advice.reached_end
            or by_advice.max_overspeed_mps > over
        )
        off += bad
        print(
            f"{'OFF' if bad else 'ok ':<4} {what}: advice {by_advice.delay_s:+.1f} s, overspeed "
            f"{3.6 * by_advice.max_overspeed_mps:.2f} km/h (plan {by_plan.delay_s:+.1f} s, "
            f"{3.6 * by_plan.max_overspeed_mps:.2f} km/h)",
            flush=True,
        )
    print(f"\n{off} of {args.cases} advised runs off time or over the plan's overspeed")


if __name__ == "__main__":
    main()
