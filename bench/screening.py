"""Force-limit rows set aside (`solver/screening.py`) against the program with every row.

Cases: `/plan` of the bundled examples, and re-plans of the 100 km example planned dry with the
rail wet for 34.5 km from km 20.5 (graded and 40 km horizon) and of the 150 km journey from
km 60. Each case is solved with the planner's screening and with every segment marked loaded
(every row in the program), alternately, `--repeat` times: CPU time (min and median, ms), the
solves, the rows in the last program and those set aside, and the energy difference. Then
random re-plans (`replan_fuzz.py`'s cases, `--seed`, `--cases`) both ways: how often a plan
crossed a row set aside (and was solved again), and the solver CPU of all their solves.

    python bench/screening.py --repeat 7 --seed 1 --cases 40
"""

from __future__ import annotations

import argparse
import json
import statistics
import time
from collections import Counter
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from typing import Any

import numpy as np
from replan_fuzz import case as fuzz_case
from replan_fuzz import dry_plans
from replan_latency import CASES, EXAMPLES, case_request, state_at, turned_wet

import solver.planner as planner_module
import solver.solve as solve_module
from schemas.plan import PlanRequest
from schemas.replan import ReplanOptions, RunState
from service.worker import unexplained_failures
from solver.errors import ProgramInfeasible
from solver.planner import plan
from solver.replan import replan
from solver.runstate import StandingPlan

REPLAN: dict[str, Any] = {"plan_id": "bench", "replanned_from": None, "time_limit_s": 60.0}
SOLVES: Counter[str] = Counter()
"""Solves, screened solves, solves whose plan crossed a row set aside, their CPU (ms), and the
rows of the last program: in it and set aside."""


@contextmanager
def every_row(on: bool) -> Iterator[None]:
    """With `on`, every segment marked loaded: the program carries every force-limit row."""
    real = planner_module.loaded_segments
    if on:
        planner_module.loaded_segments = lambda mesh, *a, **k: np.ones(mesh.n, bool)
    try:
        yield
    finally:
        planner_module.loaded_segments = real


def _counting(solve: Callable[..., Any]) -> Callable[..., Any]:
    def counted(built: Any, **kwargs: Any) -> Any:
        started = time.process_time()
        sol = solve(built, **kwargs)
        SOLVES["cpu_ms"] += 1e3 * (time.process_time() - started)
        SOLVES["solves"] += 1
        loaded = built.data.loaded
        if loaded is not None and not loaded.all():
            SOLVES["screened"] += 1
            SOLVES["crossed"] += bool(len(sol.crossed))
        SOLVES["rows"] = sum(built.backend.rows.values())
        SOLVES["aside"] = sum(built.backend.aside.values())
        return sol

    return counted


def cases() -> dict[str, Callable[[], Any]]:
    """Each case as a call that returns its response."""
    out: dict[str, Callable[[], Any]] = {}
    for name in ("line_100km_wet.json", "journey_150km.json", "journey_regional_60km.json"):
        request = PlanRequest.model_validate_json((EXAMPLES / name).read_text())
        out[f"/plan {name}"] = lambda r=request: plan(r).response
    for case in ("100 km, km 20.5", "journey 150 km, km 60"):
        dry = PlanRequest.model_validate_json(json.dumps(case_request(case)))
        planned = plan(dry)
        state = RunState(**state_at(planned.response.model_dump(mode="json"), CASES[case][1]))
        standing = StandingPlan.from_response(planned.response, planned.windows)
        wet = turned_wet(dry, state.position_m)
        for mode, options in (("graded", {}), ("horizon", {"horizon_m": 40_000.0})):
            opts = ReplanOptions.model_validate(options)
            out[f"re-plan {case}, {mode}"] = lambda w=wet, s=state, st=standing, o=opts: (
                replan(w, s, **REPLAN, standing=st, options=o).response
            )
    return out


def timed(calls: dict[str, Callable[[], Any]], repeat: int) -> None:
    print(
        f"{'case':<40} {'rows':>12} {'set aside':>10} {'solves':>7} "
        f"{'CPU min':>8} {'median':>8}  {'ΔE %':>9}"
    )
    for name, call in calls.items():
        runs: dict[bool, list[tuple[float, Any, Counter[str]]]] = {False: [], True: []}
        for _ in range(repeat):
            for full in (True, False):
                SOLVES.clear()
                with every_row(full):
                    started = time.process_time()
                    response = call()
                    runs[full].append(
                        (1e3 * (time.process_time() - started), response, SOLVES.copy())
                    )
        energy = {full: r[0][1].energy_kwh for full, r in runs.items()}
        for full in (True, False):
            cpu = [t for t, _, _ in runs[full]]
            counts = runs[full][0][2]
            label = f"{name}, {'every row' if full else 'screened'}"
            delta = 100 * (energy[full] / energy[True] - 1)
            print(
                f"{label:<40} {counts['rows']:>12} {counts['aside']:>10} {counts['solves']:>7} "
                f"{min(cpu):8.1f} {statistics.median(cpu):8.1f}  {delta:+9.6f}"
            )
        ratio = statistics.median(t for t, _, _ in runs[True]) / statistics.median(
            t for t, _, _ in runs[False]
        )
        print(f"{'':<40} every row ÷ screened, median CPU: {ratio:.2f}")


def fuzzed(seed: int, count: int) -> None:
    import random

    plans = dry_plans()
    for full in (True, False):
        rng = random.Random(seed)
        SOLVES.clear()
        outcomes: Counter[str] = Counter()
        energy = 0.0
        with every_row(full):
            for _ in range(count):
                name, _, request, state, options, inline = fuzz_case(rng, plans)
                planned = plans[name][1]
                standing = None
                if not inline:
                    standing = StandingPlan.from_response(planned.response, planned.windows)
                try:
                    response = replan(
                        request,
                        state,
                        **REPLAN,
                        standing=standing,
                        options=ReplanOptions.model_validate(options),
                    ).response
                except ProgramInfeasible:
                    outcomes["no plan"] += 1
                    continue
                failed = bool(unexplained_failures(response))
                outcomes["checks failed" if failed else response.status.value] += 1
                energy += response.energy_kwh
        label = "every row" if full else "screened"
        print(
            f"fuzz seed {seed}, {count} re-plans, {label}: {SOLVES['solves']} solves, "
            f"{SOLVES['screened']} screened, {SOLVES['crossed']} crossed a row set aside, solver "
            f"CPU {SOLVES['cpu_ms'] / 1e3:.2f} s, {energy:.3f} kWh in all; "
            f"{dict(sorted(outcomes.items()))}"
        )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--repeat", type=int, default=7)
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--cases", type=int, default=40)
    args = parser.parse_args()
    planner_solve = planner_module.solve
    planner_module.solve = _counting(solve_module.solve)
    try:
        timed(cases(), args.repeat)
        fuzzed(args.seed, args.cases)
    finally:
        planner_module.solve = planner_solve


if __name__ == "__main__":
    main()
