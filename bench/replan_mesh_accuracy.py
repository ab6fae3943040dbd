"""How close graded and horizon re-plans come to the uniform one, over many train positions.

`replan_latency.py` times three positions; this sweeps more, on each example with one leg or
several: the example planned dry, the rail turning wet for 34.5 km from the train's position,
re-planned by plan id from the plan's own state there (uniform, graded, horizon 40 km). Per
position: the next 10 km's largest speed difference (km/h) and energy difference (% and kWh),
and the whole remainder's energy difference (%; the horizon's as priced), against the uniform
re-plan; then the worst of each mode over all positions.

    python bench/replan_mesh_accuracy.py
"""

from __future__ import annotations

import json
from typing import Any

from replan_latency import EXAMPLES, MODES, NEAR_M, WET_M, accuracy, cumulative_kwh, state_at

from schemas.plan import PlanRequest
from schemas.replan import ReplanOptions, RunState
from solver.planner import plan
from solver.replan import replan
from solver.runstate import StandingPlan

POSITIONS_M = {
    "line_100km_dry.json": (2e3, 5e3, 10e3, 20.5e3, 30e3, 40e3, 50e3, 60e3, 70e3),
    "journey_150km.json": (20e3, 45e3, 60e3, 90e3, 120e3),
    "journey_regional_60km.json": (3e3, 15e3, 30e3),
}


def replans(name: str, at_m: float) -> tuple[dict[str, dict[str, Any]], dict[str, Any], float]:
    """The uniform, graded and horizon re-plans (JSON) of example `name` turning wet at
    `at_m`, the standing plan (JSON) and the train's auxiliary power (W)."""
    data = json.loads((EXAMPLES / name).read_text())
    data["rail_conditions"] = []
    dry = PlanRequest.model_validate(data)
    planned = plan(dry)
    standing = planned.response.model_dump(mode="json")
    state = RunState(**state_at(standing, at_m))
    wet_data = dry.model_dump(mode="json")
    wet_data["rail_conditions"] = [
        {
            "start_m": state.position_m,
            "end_m": min(state.position_m + WET_M, dry.line.length_m),
            "condition": "wet",
        }
    ]
    wet = PlanRequest.model_validate(wet_data)
    from_standing = StandingPlan.from_response(planned.response, planned.windows)
    out = {
        mode: replan(
            wet,
            state,
            plan_id="sweep",
            replanned_from=planned.response.plan_id,
            time_limit_s=60.0,
            standing=from_standing,
            options=ReplanOptions.model_validate(options),
        ).response.model_dump(mode="json")
        for mode, options in MODES.items()
    }
    return out, standing, dry.train_spec.auxiliary_power_w


def main() -> None:
    header = (
        f"{'example, km':<32} {'mode':<8} {'segs':>5} {'near Δv km/h':>13} "
        f"{'near ΔE %':>10} {'near ΔE kWh':>12} {'rest ΔE %':>10}"
    )
    print(header)
    worst: dict[str, list[float]] = {m: [0.0, 0.0, 0.0] for m in MODES if m != "uniform"}
    for name, positions in POSITIONS_M.items():
        for at_m in positions:
            responses, standing, aux_w = replans(name, at_m)
            ref = responses["uniform"]
            x0 = ref["profile"]["nodes"]["position_m"][0]
            near_ref = cumulative_kwh(ref, x0 + NEAR_M)
            label = f"{name.removesuffix('.json')}, {at_m / 1e3:g}"
            print(f"{label:<32} {'uniform':<8} {ref['segments']:>5}")
            for mode in worst:
                r = responses[mode]
                dv, d_near, d_rest = accuracy(ref, r, standing, aux_w)
                d_kwh = cumulative_kwh(r, x0 + NEAR_M) - near_ref
                w = worst[mode]
                w[:] = [max(w[0], dv), max(w[1], abs(d_near)), max(w[2], abs(d_rest))]
                print(
                    f"{'':<32} {mode:<8} {r['segments']:>5} {dv:13.3f} {d_near:+10.4f} "
                    f"{d_kwh:+12.3f} {d_rest:+10.4f}"
                    + ("" if r["checks_passed"] else "  checks FAILED")
                )
    print("\nWorst over all positions: near |Δv| km/h, near |ΔE| %, rest |ΔE| %")
    for mode, (dv, d_near, d_rest) in worst.items():
        print(f"  {mode:<8} {dv:.3f}  {d_near:.4f}  {d_rest:.4f}")


if __name__ == "__main__":
    main()
