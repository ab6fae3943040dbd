"""Batch throughput: a timetable of runs planned sequentially in one process, then on the Dask
engine with one worker and with two; the ratio, and the engine's own overhead per run.

The timetable mixes the bundled 10 km line (`short_line.json`, 100 segments) and the 100 km
line (`line_100km_dry.json` / `line_100km_wet.json`, about 1 000 segments), dry and wet, with
running times 0–15 % above the examples'; `--infeasible` more runs ask for less than the
minimum running time and are planned apart, after the timed batches: each is reported with
its minimum running time. Throughput counts the planned runs only; the engine's start-up
(cluster, worker imports, bound caches) is excluded and printed.

The engine's overhead per run is what a worker's wall time does not spend in the job:
(workers × batch wall time − Σ job time in the workers) / runs (with several workers it takes in
the idle tail while the last runs end); a no-op task's round trip, one at a time and in bulk, is
printed beside it.

    python bench/batch.py                      # 200 runs, 1 and 2 workers
    python bench/batch.py --runs 20 --infeasible 2 --noops 20   # a quick check
    python bench/batch.py --cluster tcp://127.0.0.1:8786        # a running scheduler

Target on a 2-core machine: two workers >= 1.7 x one worker's throughput.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import statistics
import time
from typing import Any

# One thread each for the numerics, here and in the workers (they inherit the environment).
os.environ.update({"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"})

from schemas.plan import PlanRequest
from service import worker
from service.engine import Engine
from service.examples import EXAMPLES_DIR

LINES = {
    "short dry": ("short_line.json", False),
    "short wet": ("short_line.json", True),
    "100km dry": ("line_100km_dry.json", False),
    "100km wet": ("line_100km_wet.json", True),
}
"""Name → (bundled request, keeps its wet stretch)."""
SHARE_100KM = 0.3
"""Share of the 100 km runs in the timetable; the rest are 10 km runs."""
INFEASIBLE_FACTOR = 0.85
"""Running time of an infeasible run, as a share of the example's (below its minimum)."""
TIME_LIMIT_S = 60.0


def _request(name: str, factor: float) -> PlanRequest:
    file, wet = LINES[name]
    body: dict[str, Any] = json.loads((EXAMPLES_DIR / file).read_text())
    if not wet:
        body["rail_conditions"] = []
    body["timetable"]["running_time_s"] = round(body["timetable"]["running_time_s"] * factor, 1)
    return PlanRequest.model_validate(body)


def timetable(runs: int, infeasible: int, seed: int) -> tuple[list[tuple[str, PlanRequest]], ...]:
    """(feasible runs, infeasible runs) as (line name, request)."""
    rng = random.Random(seed)
    feasible = []
    for _ in range(runs):
        length = "100km" if rng.random() < SHARE_100KM else "short"
        name = f"{length} {rng.choice(['dry', 'wet'])}"
        feasible.append((name, _request(name, rng.uniform(1.0, 1.15))))
    names = list(LINES)
    late = [(names[k % 4], _request(names[k % 4], INFEASIBLE_FACTOR)) for k in range(infeasible)]
    return feasible, late


def _jobs(requests: list[tuple[str, PlanRequest]]) -> list[tuple[int, worker.PlanJob]]:
    return [
        (k, worker.PlanJob(request=r, plan_id=f"{k:032x}", time_limit_s=TIME_LIMIT_S))
        for k, (_, r) in enumerate(requests)
    ]


def timed_run(job: worker.PlanJob) -> tuple[worker.Solved | worker.Failed, float]:
    """`service.worker.run` and its wall time in the worker (s)."""
    started = time.perf_counter()
    result = worker.run(job)
    return result, time.perf_counter() - started


def noop(x: int) -> int:
    return x


def sequential(requests: list[tuple[str, PlanRequest]]) -> dict[str, Any]:
    """Every run in this process, one after another."""
    worker.warm_bounds()
    timed_run(_jobs(requests[:1])[0][1])  # imports and first-solve caches, as a warm worker has
    started = time.perf_counter()
    results = [timed_run(job) for _, job in _jobs(requests)]
    wall = time.perf_counter() - started
    return {"wall_s": wall, "results": [r for r, _ in results], "job_s": sum(t for _, t in results)}


def on_engine(
    requests: list[tuple[str, PlanRequest]], workers: int, address: str | None, noops: int
) -> dict[str, Any]:
    """Every run on the engine; its start-up, the no-op round trip and bulk time."""
    with Engine(address, workers) as engine:
        n = engine.worker_count()
        # A first run on each worker: the same warm state as the sequential run's.
        list(engine.map(timed_run, _jobs(requests[:1] * n)))
        round_trips = []
        for k in range(noops):
            started = time.perf_counter()
            list(engine.map(noop, [(k, k)]))
            round_trips.append(time.perf_counter() - started)
        started = time.perf_counter()
        list(engine.map(noop, [(k, k) for k in range(noops * 5)]))
        bulk_s = (time.perf_counter() - started) / max(noops * 5, 1)
        started = time.perf_counter()
        outcomes = list(engine.map(timed_run, _jobs(requests)))
        wall = time.perf_counter() - started
        errors = [o.error for o in outcomes if o.error is not None]
        if errors:
            raise RuntimeError(f"{len(errors)} runs failed on the engine: {errors[0]}")
        by_index = sorted(outcomes, key=lambda o: o.index)
        return {
            "workers": n,
            "start_s": engine.start_s,
            "wall_s": wall,
            "results": [o.result[0] for o in by_index],
            "job_s": sum(o.result[1] for o in by_index),
            "noop_ms": 1e3 * statistics.median(round_trips) if round_trips else float("nan"),
            "bulk_ms": 1e3 * bulk_s,
            "description": engine.description,
        }


def _energy(result: worker.Solved | worker.Failed) -> float:
    assert isinstance(result, worker.Solved), result
    return float(json.loads(result.response_json)["energy_kwh"])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--runs", type=int, default=200, help="planned runs (200)")
    parser.add_argument("--infeasible", type=int, default=8, help="runs below the minimum (8)")
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2], help="(1 2)")
    parser.add_argument("--noops", type=int, default=100, help="no-op round trips timed (100)")
    parser.add_argument("--cluster", help="a Dask scheduler's address instead of local clusters")
    parser.add_argument("--seed", type=int, default=14)
    args = parser.parse_args()

    feasible, late = timetable(args.runs, args.infeasible, args.seed)
    mix = {name: sum(n == name for n, _ in feasible) for name in LINES}
    print(
        f"timetable: {args.runs} runs ({', '.join(f'{k} {v}' for k, v in mix.items())}), "
        f"{args.infeasible} infeasible apart; {os.cpu_count()} cores"
    )

    seq = sequential(feasible)
    reference = [_energy(r) for r in seq["results"]]
    rows = [("sequential, 1 process", seq["wall_s"], None, None, None, None)]
    throughput = {0: args.runs / seq["wall_s"]}
    for workers in [] if args.cluster else args.workers:
        run = on_engine(feasible, workers, None, args.noops)
        assert [_energy(r) for r in run["results"]] == reference, "engine plans differ"
        overhead_ms = 1e3 * (run["workers"] * run["wall_s"] - run["job_s"]) / args.runs
        throughput[workers] = args.runs / run["wall_s"]
        rows.append(
            (
                run["description"],
                run["wall_s"],
                run["start_s"],
                overhead_ms,
                run["noop_ms"],
                run["bulk_ms"],
            )
        )
    if args.cluster:
        run = on_engine(feasible, 0, args.cluster, args.noops)
        assert [_energy(r) for r in run["results"]] == reference, "engine plans differ"
        overhead_ms = 1e3 * (run["workers"] * run["wall_s"] - run["job_s"]) / args.runs
        rows.append(
            (
                f"{run['description']} ({run['workers']} workers)",
                run["wall_s"],
                run["start_s"],
                overhead_ms,
                run["noop_ms"],
                run["bulk_ms"],
            )
        )

    print(
        f"\n{'where':<52}{'wall s':>8}{'runs/s':>8}{'start s':>9}{'overhead ms/run':>17}"
        f"{'no-op ms':>10}{'bulk ms':>9}"
    )
    for where, wall, start, overhead, noop_ms, bulk in rows:

        def cell(v: float | None, width: int, fmt: str) -> str:
            return f"{'–':>{width}}" if v is None else f"{v:>{width}{fmt}}"

        print(
            f"{where:<52}{wall:>8.2f}{args.runs / wall:>8.2f}{cell(start, 9, '.2f')}"
            f"{cell(overhead, 17, '.1f')}{cell(noop_ms, 10, '.2f')}{cell(bulk, 9, '.2f')}"
        )
    print(
        f"sequential job time {seq['job_s']:.2f} s: {1e3 * seq['job_s'] / args.runs:.0f} ms a run"
    )
    if 1 in throughput and 2 in throughput:
        ratio = throughput[2] / throughput[1]
        verdict = "meets" if ratio >= 1.7 else "below"
        print(f"two workers / one worker: {ratio:.2f} x ({verdict} the 1.7 x target)")
    if 1 in throughput:
        print(f"one worker / sequential: {throughput[1] / throughput[0]:.2f} x")
    print("every engine plan's energy equals the sequential plan's")

    if late:
        print(f"\ninfeasible runs ({len(late)}), planned apart on the engine:")
        with Engine(args.cluster, max(args.workers)) as engine:
            for outcome in sorted(engine.map(timed_run, _jobs(late)), key=lambda o: o.index):
                result, job_s = outcome.result
                name, request = late[outcome.index]
                assert isinstance(result, worker.Failed), (name, result)
                print(
                    f"  {name:<10} {request.timetable.running_time_s:>7.1f} s asked: "
                    f"{result.kind.value}, minimum running time "
                    f"{result.minimum_running_time_s:.1f} s ({1e3 * job_s:.0f} ms)"
                )


if __name__ == "__main__":
    main()
