"""Re-plan latency and accuracy: uniform vs graded mesh vs receding horizon, in-process and HTTP.

Cases: the 100 km example planned dry, the rail turning wet for 34.5 km from the train's
position at km 2, 20.5 and 60 (re-planned by plan id from the plan's own state there), and the
150 km journey (two stops, a timing point) turning wet from km 60. Modes: `uniform` (the plan's
100 m throughout), `graded` (the default) and `horizon` (graded, `horizon_m` 40 000).

Accuracy against the uniform re-plan: over the next 10 km the largest speed difference (km/h)
and the energy difference (%); over the whole remainder the energy difference (%), for the
horizon as priced: its own energy, plus the standing plan's beyond the horizon, less the time
price times the time it leaves beyond that plan's.

Timing: in-process wall time of `replan()` (a worker process per tree, rounds alternating
trees), and HTTP latency against live services (`eetc serve`, one per tree, requests
interleaved so that load hits all alike): p50/p95/p99 (ms). `--baseline DIR` is a checkout of
another commit (`git worktree add /tmp/base REV`), timed with uniform re-plans only (a tree
without the mesh options meshes uniformly). Also: `/plan` on the 100 km wet example in-process,
and Clarabel's own time in each re-plan (`timings_ms.solve`: setup and iterations), whose
uniform / graded ratio no trimming of the rest can take a whole re-plan past.

    python bench/replan_latency.py --baseline /tmp/base --rounds 3 --repeat 5 --requests 30
"""

from __future__ import annotations

import argparse
import functools
import json
import os
import statistics
import subprocess
import sys
import time
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import httpx
import numpy as np
from live_server import live_server, percentile

ROOT = Path(__file__).resolve().parents[1]
EXAMPLES = ROOT / "service" / "examples"
WET_M = 34_500.0
NEAR_M = 10_000.0
HORIZON_M = 40_000.0
CASES = {
    "100 km, km 2": ("line_100km_dry.json", 2_000.0),
    "100 km, km 20.5": ("line_100km_dry.json", 20_500.0),
    "100 km, km 60": ("line_100km_dry.json", 60_000.0),
    "journey 150 km, km 60": ("journey_150km.json", 60_000.0),
}
MODES = {
    "uniform": {"replan_mesh": "uniform"},
    "graded": {"replan_mesh": "graded"},
    "horizon": {"replan_mesh": "graded", "horizon_m": HORIZON_M},
}


def case_request(name: str) -> dict[str, Any]:
    """The case's plan request (JSON), dry."""
    data = json.loads((EXAMPLES / CASES[name][0]).read_text())
    data["rail_conditions"] = []
    return data


def state_at(response: dict[str, Any], position_m: float) -> dict[str, float]:
    """The planned state at the node nearest `position_m`, as a re-plan's `state`."""
    nodes = response["profile"]["nodes"]
    k = int(np.argmin(np.abs(np.asarray(nodes["position_m"]) - position_m)))
    return {
        "position_m": nodes["position_m"][k],
        "speed_mps": nodes["speed_mps"][k],
        "elapsed_s": nodes["time_s"][k],
    }


def wet_from(position_m: float, length_m: float) -> list[dict[str, Any]]:
    return [
        {
            "start_m": position_m,
            "end_m": min(position_m + WET_M, length_m),
            "condition": "wet",
        }
    ]


def turned_wet(dry: Any, position_m: float) -> Any:
    """The plan request `dry` (a `PlanRequest`) with the rail wet from `position_m`."""
    data = dry.model_dump(mode="json")
    data["rail_conditions"] = wet_from(position_m, dry.line.length_m)
    return type(dry).model_validate(data)


def worker(repeat: int, modes: list[str]) -> None:
    """Time re-plans of every case in `modes` with whichever tree is on the path; print JSON
    (with the responses of the current tree for the accuracy figures)."""
    from schemas.plan import PlanRequest
    from schemas.replan import RunState
    from solver.planner import plan
    from solver.replan import replan
    from solver.runstate import StandingPlan

    with_options = "options" in __import__("schemas.replan").replan.ReplanRequest.model_fields
    out: dict[str, Any] = {"times": {}, "solves": {}, "responses": {}, "standing": {}}
    wet_plan = PlanRequest.model_validate_json((EXAMPLES / "line_100km_wet.json").read_text())
    plan(wet_plan)
    out["times"]["plan"] = []
    for _ in range(repeat):
        started = time.perf_counter()
        plan(wet_plan)
        out["times"]["plan"].append(1e3 * (time.perf_counter() - started))
    for case, (_, at_m) in CASES.items():
        dry = PlanRequest.model_validate_json(json.dumps(case_request(case)))
        planned = plan(dry)
        standing = planned.response
        state = RunState(**state_at(standing.model_dump(mode="json"), at_m))
        wet = turned_wet(dry, state.position_m)
        from_standing = StandingPlan.from_response(standing, planned.windows)
        out["standing"][case] = standing.model_dump(mode="json")
        for mode in modes:
            kwargs: dict[str, Any] = {}
            if with_options:
                from schemas.replan import ReplanOptions

                kwargs["options"] = ReplanOptions.model_validate(MODES[mode])

            call = functools.partial(
                replan,
                wet,
                state,
                plan_id="bench",
                replanned_from=standing.plan_id,
                time_limit_s=30.0,
                standing=from_standing,
                **kwargs,
            )
            response = call().response
            times, solves = [], []
            for _ in range(repeat):
                started = time.perf_counter()
                timings = call().response.timings_ms
                times.append(1e3 * (time.perf_counter() - started))
                solves.append(timings.solve)
            out["times"][f"{case}|{mode}"] = times
            out["solves"][f"{case}|{mode}"] = solves
            out["responses"][f"{case}|{mode}"] = response.model_dump(
                mode="json",
                include={
                    "energy_kwh",
                    "segments",
                    "running_time_s",
                    "profile",
                    "horizon_end_m",
                    "horizon_time_left_s",
                    "time_price_kwh_per_s",
                    "checks_passed",
                    "status",
                },
            )
    print(json.dumps(out))


def refined_cold_vs_warm() -> None:
    """A refined re-plan (100 km, dry plan, wet from km 20.5) with a cold bounds cache and with
    one warmed by a refined plan of another line (the 150 km journey, wet from km 90 to 135,
    braking for its second stop on the wet rail): solves and err_max."""
    from schemas.plan import PlanRequest
    from schemas.replan import RunState
    from solver.bounds import BoundsCache
    from solver.planner import plan
    from solver.replan import replan
    from solver.runstate import StandingPlan

    def refined(name: str) -> PlanRequest:
        data = case_request(name)
        data.setdefault("options", {})["accuracy"] = "refined"
        return PlanRequest.model_validate_json(json.dumps(data))

    warm = BoundsCache()
    journey = json.loads((EXAMPLES / "journey_150km.json").read_text())
    journey["rail_conditions"] = [{"start_m": 90_000, "end_m": 135_000, "condition": "wet"}]
    journey.setdefault("options", {})["accuracy"] = "refined"
    teacher = PlanRequest.model_validate_json(json.dumps(journey))
    taught = plan(teacher, cache=warm).response.adhesion_accuracy
    dry = refined("100 km, km 20.5")
    planned = plan(dry, cache=BoundsCache())
    state = RunState(**state_at(planned.response.model_dump(mode="json"), 20_500.0))
    wet = turned_wet(dry, state.position_m)
    standing = StandingPlan.from_response(planned.response, planned.windows)
    print(
        "\nRefined re-plan, 100 km from km 20.5 (bounds cache warmed on the 150 km journey wet "
        f"from km 90, which took {taught.solves if taught else '?'} solves)"
    )
    for name, cache in (("cold", BoundsCache()), ("warm", warm)):
        started = time.perf_counter()
        r = replan(
            wet,
            state,
            plan_id=name,
            replanned_from="dry",
            time_limit_s=60.0,
            standing=standing,
            cache=cache,
        ).response
        ms = 1e3 * (time.perf_counter() - started)
        acc = r.adhesion_accuracy
        assert acc is not None
        print(
            f"  {name}: {acc.solves} solves, err_max {100 * acc.err_max:.2f} %, "
            f"{r.energy_kwh:.2f} kWh, {ms:.0f} ms, windows from cache "
            f"{[b.windows_from_cache for b in r.bounds]}, solves saved {acc.solves_saved}"
        )
    print(f"  cache: {warm.counts}")


def cumulative_kwh(response: dict[str, Any], x_m: float) -> float:
    """Net energy (kWh, without auxiliaries) from the response's start to `x_m`."""
    seg = response["profile"]["segments"]
    start, end = np.asarray(seg["start_m"]), np.asarray(seg["end_m"])
    e = np.asarray(seg["energy_kwh"])
    share = np.clip((x_m - start) / (end - start), 0.0, 1.0)
    return float((e * share).sum())


def speed_kmh(response: dict[str, Any], x_m: np.ndarray) -> np.ndarray:
    nodes = response["profile"]["nodes"]
    return 3.6 * np.interp(x_m, nodes["position_m"], nodes["speed_mps"])


def accuracy(
    reference: dict[str, Any], other: dict[str, Any], standing: dict[str, Any], aux_w: float
) -> tuple[float, float, float]:
    """Next-10-km max |Δv| (km/h) and energy difference (%), remainder energy difference (%)."""
    x0 = reference["profile"]["nodes"]["position_m"][0]
    x = np.linspace(x0, x0 + NEAR_M, 401)
    dv = float(np.max(np.abs(speed_kmh(reference, x) - speed_kmh(other, x))))
    near_ref = cumulative_kwh(reference, x0 + NEAR_M)
    near = cumulative_kwh(other, x0 + NEAR_M)
    d_near = 100 * (near - near_ref) / abs(near_ref) if near_ref else 0.0
    total = other["energy_kwh"]
    if other.get("horizon_end_m") is not None:
        end = other["horizon_end_m"]
        nodes = standing["profile"]["nodes"]
        beyond_s = nodes["time_s"][-1] - float(np.interp(end, nodes["position_m"], nodes["time_s"]))
        beyond_kwh = cumulative_kwh(standing, 1e12) - cumulative_kwh(standing, end)
        beyond_kwh += aux_w * beyond_s / 3.6e6
        left_s = other["horizon_time_left_s"]
        total += beyond_kwh - other["time_price_kwh_per_s"] * (left_s - beyond_s)
    d_rest = 100 * (total - reference["energy_kwh"]) / reference["energy_kwh"]
    return dv, d_near, d_rest


def run_worker(tree: Path, repeat: int, modes: list[str]) -> dict[str, Any]:
    cmd = [sys.executable, __file__, "--worker", "--repeat", str(repeat), "--modes", *modes]
    env = {**os.environ, "PYTHONPATH": f"{tree}:{ROOT / 'bench'}"}
    out = subprocess.run(cmd, env=env, cwd=tree, check=True, capture_output=True, text=True)
    return json.loads(out.stdout.strip().splitlines()[-1])


def stats_line(name: str, values: list[float]) -> str:
    return (
        f"{name:<34} {min(values):7.1f} {percentile(values, 50):7.1f} "
        f"{percentile(values, 95):7.1f} {percentile(values, 99):7.1f}"
    )


def http_part(baseline: Path | None, requests: int) -> None:
    """Interleaved /replan requests against a live service per tree."""
    with ExitStack() as stack:
        servers = {"current": stack.enter_context(live_server())}
        if baseline is not None:
            servers["baseline"] = stack.enter_context(live_server(root=baseline))
        calls: dict[str, tuple[str, dict[str, Any]]] = {}
        with httpx.Client(timeout=120) as client:
            for case, (_, at_m) in CASES.items():
                for tree, server in servers.items():
                    planned = client.post(f"{server.url}/plan", json=case_request(case))
                    planned.raise_for_status()
                    body = planned.json()
                    replan_body = {
                        "plan_id": body["plan_id"],
                        "state": state_at(body, at_m),
                        "rail_conditions": wet_from(
                            at_m, body["profile"]["nodes"]["position_m"][-1]
                        ),
                    }
                    modes = MODES if tree == "current" else {"uniform": {}}
                    for mode, options in modes.items():
                        payload = {**replan_body, **({"options": options} if options else {})}
                        calls[f"{case}|{tree} {mode}"] = (server.url, payload)
            times: dict[str, list[float]] = {k: [] for k in calls}
            for url, payload in calls.values():  # warm-up
                client.post(f"{url}/replan", json=payload).raise_for_status()
            for _ in range(requests):
                for key, (url, payload) in calls.items():
                    started = time.perf_counter()
                    r = client.post(f"{url}/replan", json=payload)
                    times[key].append(1e3 * (time.perf_counter() - started))
                    r.raise_for_status()
    print(f"\nHTTP /replan, {requests} interleaved requests each (ms)")
    print(f"{'case | tree mode':<34} {'min':>7} {'p50':>7} {'p95':>7} {'p99':>7}")
    for key, values in times.items():
        print(stats_line(key, values))

    def p50(key: str) -> float:
        return percentile(times[key], 50)

    for case in CASES:
        graded = p50(f"{case}|current graded")
        uni = p50(f"{case}|current uniform")
        line = f"{case}: uniform/graded p50 {uni / graded:.2f}×"
        line += f", uniform/horizon p50 {uni / p50(f'{case}|current horizon'):.2f}×"
        if baseline is not None:
            line += f", baseline/graded p50 {p50(f'{case}|baseline uniform') / graded:.2f}×"
        print(line)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--baseline", metavar="DIR", type=Path)
    parser.add_argument("--rounds", type=int, default=3)
    parser.add_argument("--repeat", type=int, default=5)
    parser.add_argument("--requests", type=int, default=30)
    parser.add_argument("--worker", action="store_true", help=argparse.SUPPRESS)
    parser.add_argument("--modes", nargs="*", default=list(MODES), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        worker(args.repeat, args.modes)
        return
    trees = {"current": (ROOT, list(MODES))}
    if args.baseline:
        trees["baseline"] = (args.baseline.resolve(), ["uniform"])
    samples: dict[str, list[float]] = {}
    medians: dict[str, list[float]] = {}
    solves: dict[str, list[float]] = {}
    last: dict[str, Any] = {}
    for _ in range(args.rounds):
        for tree, (path, modes) in trees.items():
            result = run_worker(path, args.repeat, modes)
            for key, values in result["times"].items():
                samples.setdefault(f"{key}|{tree}", []).extend(values)
                medians.setdefault(f"{key}|{tree}", []).append(statistics.median(values))
            if tree == "current":
                for key, values in result["solves"].items():
                    solves.setdefault(key, []).extend(values)
                last = result
    print(f"In-process, {args.rounds} rounds × {args.repeat} runs (ms)")
    print(f"{'case | mode | tree':<34} {'min':>7} {'p50':>7} {'p95':>7} {'p99':>7}")
    for key, values in samples.items():
        print(stats_line(key.replace("|", " | "), values))
    from schemas.plan import PlanRequest

    print("\nAccuracy against the uniform re-plan; segments")
    print(
        f"{'case | mode':<34} {'segs':>5} {'near Δv km/h':>13} {'near ΔE %':>10} {'rest ΔE %':>10}"
    )
    for case in CASES:
        request = PlanRequest.model_validate_json(json.dumps(case_request(case)))
        aux_w = request.train_spec.auxiliary_power_w
        ref = last["responses"][f"{case}|uniform"]
        for mode in MODES:
            r = last["responses"][f"{case}|{mode}"]
            dv, d_near, d_rest = accuracy(ref, r, last["standing"][case], aux_w)
            print(
                f"{case + ' | ' + mode:<34} {r['segments']:>5} {dv:13.3f} {d_near:10.4f} "
                f"{d_rest:10.4f}  checks {'ok' if r['checks_passed'] else 'FAILED'}"
            )
    print("\nPaired ratios of round medians (min, median)")
    for case in CASES:
        uni = medians[f"{case}|uniform|current"]
        for mode in ("graded", "horizon"):
            pairs = [a / b for a, b in zip(uni, medians[f"{case}|{mode}|current"], strict=True)]
            print(f"{case}: uniform / {mode}: {min(pairs):.2f}, {statistics.median(pairs):.2f}")
        if args.baseline:
            base = medians[f"{case}|uniform|baseline"]
            pairs = [a / b for a, b in zip(base, medians[f"{case}|graded|current"], strict=True)]
            print(f"{case}: baseline / graded: {min(pairs):.2f}, {statistics.median(pairs):.2f}")
    if args.baseline:
        pairs = [
            a / b for a, b in zip(medians["plan|baseline"], medians["plan|current"], strict=True)
        ]
        print(
            f"/plan 100 km wet: baseline / current: {min(pairs):.2f}, "
            f"{statistics.median(pairs):.2f}"
        )
    print(
        "\nClarabel alone (setup + solve, p50 ms) and its share of the in-process p50; "
        "uniform / graded of Clarabel alone bounds that of the whole re-plan"
    )
    for case in CASES:
        cells = []
        for mode in MODES:
            solve = percentile(solves[f"{case}|{mode}"], 50)
            whole = percentile(samples[f"{case}|{mode}|current"], 50)
            cells.append(f"{mode} {solve:.1f} ({100 * solve / whole:.0f} %)")
        bound = percentile(solves[f"{case}|uniform"], 50) / percentile(solves[f"{case}|graded"], 50)
        print(f"{case}: {', '.join(cells)}; uniform / graded {bound:.2f}")
    refined_cold_vs_warm()
    http_part(args.baseline.resolve() if args.baseline else None, args.requests)


if __name__ == "__main__":
    main()
