"""Advice lines before and after merging, and a driver following them in closed loop.

For each example: the plan's advice with no minimum (every change of regime its own line) and with
the default minimum, the shortest line of each (the braking to a standstill apart), and the
closed-loop run of a driver who follows the plan's forces and of one who holds each merged advice
line's regime (`solver.advice.advice_run`): highest overspeed, delay and stop error.

Usage: python bench/advice_lines.py
"""

from __future__ import annotations

from pathlib import Path

from schemas.plan import AdviceOptions, PlanRequest, PlanResponse, Regime
from solver.advice import advice_run_of
from solver.planner import plan
from solver.simulate import simulate

EXAMPLES = Path(__file__).resolve().parents[1] / "service" / "examples"
NAMES = ("line_100km_wet.json", "journey_150km.json", "journey_regional_60km.json")


def _shortest(response: PlanResponse) -> float:
    """The shortest line but the braking to a standstill (s)."""
    nodes = response.profile.nodes
    ends = {round(x, 3): v for x, v in zip(nodes.position_m, nodes.speed_mps, strict=True)}
    return min(
        a.end_time_s - a.start_time_s
        for a in response.advice
        if not (a.regime is Regime.brake and ends.get(round(a.end_m, 3), 1.0) < 0.1)
    )


def main() -> None:
    print(
        f"{'example':<28} {'lines raw':>9} {'shortest s':>10} {'merged':>7} {'shortest s':>10} "
        f"{'follows':>8} {'overspeed km/h':>14} {'delay s':>8} {'stop error m':>12}"
    )
    for name in NAMES:
        request = PlanRequest.model_validate_json((EXAMPLES / name).read_text())
        raw_request = request.model_copy(
            update={"advice_options": AdviceOptions(min_duration_s=0.0)}
        )
        raw = plan(raw_request).response
        merged = plan(request).response
        for who, followed in (("plan", merged), ("advice", advice_run_of(request, merged))):
            run = simulate(request, followed)
            errors = [abs(s.stop_error_m) for s in run.stops] + [abs(run.end_stop_error_m or 0)]
            head = (
                f"{name:<28} {len(raw.advice):>9} {_shortest(raw):>10.1f} "
                f"{len(merged.advice):>7} {_shortest(merged):>10.1f}"
                if who == "plan"
                else " " * 69
            )
            print(
                f"{head} {who:>8} {3.6 * run.max_overspeed_mps:>14.3f} {run.delay_s:>+8.2f} "
                f"{max(errors):>12.2f}"
            )


if __name__ == "__main__":
    main()
