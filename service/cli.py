"""Command line: plan a run, simulate it in closed loop, its minimum running time, TTOBench
import, a batch of runs on the distributed engine, the HTTP service.

Exit codes: 0 ok; 1 any other error (also a plan that fails its checks, or a simulated run that
does not reach the line end); 2 invalid input; 3 infeasible (no plan exists; for a batch: a run
has no plan, each reported with its problem); 4 solver failure or time limit.
"""

from __future__ import annotations

import argparse
import json
import math
import os
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path
from typing import IO, TYPE_CHECKING, Any

from pydantic import ValidationError

from schemas.line import CurveResistance, RailConditionSpan
from schemas.plan import (
    AdviceOptions,
    Backend,
    ModelKind,
    PlanOptions,
    PlanRequest,
    PlanResponse,
)
from schemas.simulate import SimulateRequest, SimulateResponse
from service.examples import EXAMPLES_DIR
from solver.errors import DataError, NumericalSolverError, ProgramInfeasible, SolverTimeLimitError

if TYPE_CHECKING:
    from service.batch import BatchRunResult, BatchSummary

EXIT_OK = 0
EXIT_ERROR = 1
EXIT_INVALID = 2
EXIT_INFEASIBLE = 3
EXIT_SOLVER = 4

DEFAULT_REQUEST = EXAMPLES_DIR / "line_100km_wet.json"


class InputError(Exception):
    """A file the user named cannot be read or written."""


def _read_text(path: Path) -> str:
    try:
        return path.read_text(encoding="utf-8")
    except OSError as exc:
        raise InputError(f"cannot read {path}: {exc.strerror or exc}") from exc


def _write_text(path: Path, text: str) -> None:
    try:
        path.write_text(text, encoding="utf-8")
    except OSError as exc:
        raise InputError(f"cannot write {path}: {exc.strerror or exc}") from exc


def _read_json(path: Path) -> Any:
    text = _read_text(path)
    try:
        return json.loads(text)
    except json.JSONDecodeError as exc:
        raise InputError(
            f"invalid JSON in {path}: {exc.msg} at line {exc.lineno} column {exc.colno}"
        ) from exc


def _read_request(path: Path) -> PlanRequest:
    text = _read_text(path)
    try:
        return PlanRequest.model_validate_json(text)
    except ValidationError as exc:
        raise InputError(f"invalid request in {path}: {validation_summary(exc)}") from exc


def _loc(loc: tuple[int | str, ...]) -> str:
    out = ""
    for part in loc:
        out += f"[{part}]" if isinstance(part, int) else (f".{part}" if out else str(part))
    return out


def validation_summary(exc: ValidationError) -> str:
    """The first error as `field.path: message`, plus `(+N more)`."""
    errors = exc.errors(include_url=False)
    if not errors:
        return str(exc)
    first = errors[0]
    msg = str(first["msg"]).removeprefix("Value error, ")
    where = _loc(tuple(first["loc"]))
    more = f" (+{len(errors) - 1} more)" if len(errors) > 1 else ""
    return f"{where}: {msg}{more}" if where else f"{msg}{more}"


def _min_adhesion_margin(response: PlanResponse) -> tuple[float, float, str]:
    """min over segments of 1 − |adhesion force| / adhesion limit, with its position (m, mode)."""
    seg = response.profile.segments
    best = (math.inf, 0.0, "dry")
    for k, (force, limit) in enumerate(
        zip(seg.adhesion_force_n, seg.adhesion_limit_n, strict=True)
    ):
        margin = 1.0 - abs(force) / limit if limit > 0 else -math.inf
        if margin < best[0]:
            mid = 0.5 * (seg.start_m[k] + seg.end_m[k])
            best = (margin, mid, seg.rail_condition[k].value)
    return best


def _clock(t_s: float) -> str:
    m, s = divmod(round(t_s), 60)
    return f"{m}:{s:02d}"


def format_advice(response: PlanResponse) -> str:
    """The advice lines as a table: stretch (km), times (min:s), duration, regime, target, why,
    regenerative share of the braking."""
    head = (
        f"{'from km':>8} {'to km':>7} {'from':>6} {'to':>6} {'s':>6}  {'regime':<9}"
        f"{'target km/h':>11}  {'why':<16}{'regen':>6}"
    )
    rows = [head]
    for a in response.advice:
        regen = "" if a.regen_share is None else f"{100 * a.regen_share:.0f} %"
        rows.append(
            f"{a.start_m / 1e3:>8.2f} {a.end_m / 1e3:>7.2f} {_clock(a.start_time_s):>6} "
            f"{_clock(a.end_time_s):>6} {a.end_time_s - a.start_time_s:>6.1f}  "
            f"{a.regime.value:<9}{a.target_speed_kmh:>11.0f}  {a.reason.value:<16}{regen:>6}"
        )
    return "\n".join(row.rstrip() for row in rows)


def format_summary(response: PlanResponse) -> str:
    """A short human summary of a plan (kWh, s, m/s, ms)."""
    r = response
    seg = r.profile.segments
    rows: list[tuple[str, str]] = [
        (
            "energy",
            f"{r.energy_kwh:.1f} kWh net = {r.traction_energy_kwh:.1f} traction "
            f"- {r.regenerated_energy_kwh:.1f} regenerated + {r.auxiliary_energy_kwh:.1f} "
            f"auxiliary (creep loss {r.creep_loss_kwh:.2f} kWh)",
        ),
        ("running time", f"{r.running_time_s:.1f} s over {r.segments} segments"),
    ]
    if r.model is ModelKind.adhesion:
        true_creep = [abs(c) for c in seg.creep_speed_mps if c is not None]
        beyond = len(seg.creep_speed_mps) - len(true_creep)
        text = f"{max(true_creep, default=0.0):.3f} m/s true law, "
        text += f"{max((abs(c) for c in seg.creep_speed_model_mps), default=0.0):.3f} m/s model"
        if beyond:
            text += f"; {beyond} segments beyond the adhesion peak"
        rows.append(("max creep speed", text))
    else:
        rows.append(("max creep speed", "0 m/s (conventional model: no creep)"))
    margin, where_m, cond = _min_adhesion_margin(r)
    rows.append(("min adhesion margin", f"{margin:.3f} at km {where_m / 1e3:.2f} ({cond})"))
    if r.adhesion_accuracy is not None:
        a = r.adhesion_accuracy
        rows.append(
            (
                "envelope error",
                f"err_ave {a.err_ave:.2%}, err_max {a.err_max:.2%}, {a.solves} solves",
            )
        )
    rows.append(("checks", "all enforced passed" if r.checks_passed else "FAILED"))
    checks = []
    for c in r.checks:
        verdict = "pass" if c.passed else "FAIL"
        note = "" if c.enforced else " (reported only)"
        checks.append(f"  {verdict}  {c.name:<28} {c.value:11.3g} <= {c.limit:.3g}{note}")
    t = r.timings_ms
    tail = [
        ("advice", f"{len(r.advice)} lines"),
        ("timings", f"build {t.build:.0f} ms, solve {t.solve:.0f} ms, total {t.total:.0f} ms"),
        ("status", f"{r.status.value} (plan {r.plan_id})"),
        ("model", f"{r.model.value}, accuracy {r.accuracy.value}, wheelset {r.wheelset.value}"),
        *(("warning", w) for w in r.warnings),
    ]
    lines = [f"{k:<20}{v}" for k, v in rows] + checks + [f"{k:<20}{v}" for k, v in tail]
    return "\n".join(lines + _journey_table(r))


def _journey_table(r: PlanResponse) -> list[str]:
    """The stops (arrival, departure), timing points (time, slack) and legs of a journey."""
    if not (r.stops or r.timing_points):
        return []

    def clock(t_s: float, at: object) -> str:
        absolute = f"  {at:%H:%M:%S}" if at is not None else ""
        return f"{t_s:8.1f} s{absolute}"

    out = ["", f"{'stop / timing point':<24}{'km':>8}  {'arrival':<20}{'departure':<20}"]
    for s in r.stops:
        out.append(
            f"{s.name:<24}{s.position_m / 1e3:>8.2f}  {clock(s.arrival_s, s.arrival_time):<20}"
            f"{clock(s.departure_s, s.departure_time):<20}"
        )
    for p in r.timing_points:
        window = f"[{p.earliest_s if p.earliest_s is not None else '–'}, "
        window += f"{p.latest_s if p.latest_s is not None else '–'}] s"
        slack = "" if p.slack_s is None else f", slack {p.slack_s:.1f} s"
        out.append(
            f"{p.name:<24}{p.position_m / 1e3:>8.2f}  {clock(p.time_s, p.time)} {window}{slack}"
        )
    out.append("")
    for leg in r.legs:
        out.append(
            f"leg {leg.from_} → {leg.to}: {leg.energy_kwh:.1f} kWh in {leg.running_time_s:.1f} s"
        )
    return out


def _cmd_plan(args: argparse.Namespace) -> int:
    from solver.planner import plan

    path = Path(args.request) if args.request else DEFAULT_REQUEST
    request = _read_request(path)
    chosen = {"backend": args.backend, "cvxpy_solver": args.cvxpy_solver}
    chosen = {k: v for k, v in chosen.items() if v is not None}
    if chosen:
        options = request.options.model_dump() | chosen
        request = request.model_copy(update={"options": PlanOptions.model_validate(options)})
    if args.advice_min_duration_s is not None:
        try:
            advice = AdviceOptions(min_duration_s=args.advice_min_duration_s)
        except ValidationError as exc:
            raise InputError(f"--advice-min-duration-s: {validation_summary(exc)}") from exc
        request = request.model_copy(update={"advice_options": advice})
    response = plan(request).response
    print(format_summary(response))
    if args.advice:
        print(format_advice(response))
    if args.output:
        _write_text(Path(args.output), response.model_dump_json(indent=2) + "\n")
    if args.plot:
        from service.plot import plot_plan
        from solver.view import route_view

        plot_plan(response, Path(args.plot), route_view(request, response), creep=args.plot_creep)
    if not response.checks_passed:
        failed = [c.name for c in response.checks if c.enforced and not c.passed]
        _error(f"the plan fails its checks: {', '.join(failed)}")
        return EXIT_ERROR
    return EXIT_OK


def format_simulation_summary(response: SimulateResponse) -> str:
    """A short human summary of a closed-loop run (kWh, s, m/s, ms)."""
    r = response
    arrival = f"{r.arrival_time_s:.1f} s, delay {r.delay_s:+.1f} s, end speed "
    arrival += f"{3.6 * r.end_speed_mps:.1f} km/h"
    if r.end_stop_error_m is not None:
        arrival += f", stopped {r.end_stop_error_m:+.2f} m from the line end"
    if not r.reached_end:
        arrival += " (the line end was not reached)"
    anti_slip = f"on, torque cut {r.torque_cut_time_s:.1f} s" if r.anti_slip else "off"
    rows: list[tuple[str, str]] = [
        (
            "energy",
            f"{r.energy_kwh:.1f} kWh net = {r.traction_energy_kwh:.1f} traction "
            f"- {r.regenerated_energy_kwh:.1f} regenerated + {r.auxiliary_energy_kwh:.1f} "
            f"auxiliary (creep {r.creep_energy_kwh:.2f} kWh, pneumatic brake "
            f"{r.mechanical_brake_energy_kwh:.1f} kWh)",
        ),
        *(
            (
                f"stop {stop.name}",
                f"{stop.arrival_s:.1f}–{stop.departure_s:.1f} s (delay {stop.delay_s:+.1f} s, "
                f"departure {stop.departure_delay_s:+.1f} s), stopped {stop.stop_error_m:+.2f} m "
                "from the stop",
            )
            for stop in r.stops
        ),
        ("arrival", arrival),
        (
            "max overspeed",
            f"{3.6 * r.max_overspeed_mps:.1f} km/h"
            + (
                f" at {r.max_overspeed_position_m:.0f} m"
                if r.max_overspeed_position_m is not None
                else ""
            ),
        ),
        ("slip", f"{r.slip_time_s:.2f} s in {r.slip_events} events"),
        ("max creep speed", f"{r.max_creep_speed_mps:.3f} m/s"),
        ("anti-slip", anti_slip),
        ("wall time", f"{r.wall_time_ms:.0f} ms for {r.steps} steps of {1e3 * r.step_s:g} ms"),
        ("plan", str(r.plan_id)),
        *(("warning", w) for w in r.warnings),
    ]
    return "\n".join(f"{k:<20}{v}" for k, v in rows)


def _read_plan(path: Path) -> PlanResponse:
    text = _read_text(path)
    try:
        return PlanResponse.model_validate_json(text)
    except ValidationError as exc:
        raise InputError(f"invalid plan in {path}: {validation_summary(exc)}") from exc


def _read_rail_conditions(path: Path) -> Any:
    """A list of rail-condition spans, bare or as the `rail_conditions` member of an object."""
    data = _read_json(path)
    if isinstance(data, dict) and "rail_conditions" in data:
        return data["rail_conditions"]
    return data


def _cmd_simulate(args: argparse.Namespace) -> int:
    from solver.adhesion import creep_curve
    from solver.simulate import simulate

    request = _read_request(Path(args.request))
    rail: list[RailConditionSpan] | None = None
    if args.rail_conditions:
        path = Path(args.rail_conditions)
        try:
            body = SimulateRequest.model_validate(
                {
                    "plan_request": request,
                    "rail_conditions": _read_rail_conditions(path),
                    "sample_s": args.sample_s,
                }
            )
        except ValidationError as exc:
            raise InputError(
                f"invalid rail conditions in {path}: {validation_summary(exc)}"
            ) from exc
        rail = body.rail_conditions
    else:
        body = SimulateRequest(plan_request=request, sample_s=args.sample_s)
    if args.plan:
        planned = _read_plan(Path(args.plan))
        end_m = planned.profile.nodes.position_m[-1]
        if abs(end_m - request.line.length_m) > 1e-6 * request.line.length_m:
            raise InputError(
                f"the plan in {args.plan} ends at {end_m:g} m but the line of {args.request} at "
                f"{request.line.length_m:g} m: give the request the plan was made from"
            )
    else:
        from solver.planner import plan

        planned = plan(request).response
    if args.follow_advice:
        from solver.advice import advice_run_of

        planned = advice_run_of(request, planned)
    try:
        response = simulate(
            request, planned, rail, anti_slip=not args.no_anti_slip, sample_s=body.sample_s
        )
    except ValueError as exc:  # the train cannot be simulated (no wheelset inertia)
        raise InputError(f"cannot simulate {args.request}: {exc}") from exc
    print(format_simulation_summary(response))
    if args.output:
        _write_text(Path(args.output), response.model_dump_json(indent=2) + "\n")
    if args.plot:
        from service.plot import plot_simulation

        spans = request.rail_conditions if rail is None else rail
        peak = max(creep_curve(c).peak_creep_mps for c in {"dry", *(s.condition for s in spans)})
        plot_simulation(response, Path(args.plot), spans, peak)
    if not response.reached_end:
        _error(f"the simulated train did not reach the line end: {response.warnings[0]}")
        return EXIT_ERROR
    return EXIT_OK


def _cmd_min_time(args: argparse.Namespace) -> int:
    from solver.planner import minimum_running_time

    request = _read_request(Path(args.request))
    # Rounded up, so that asking for the printed time is feasible.
    print(f"{math.ceil(minimum_running_time(request) * 10) / 10:.1f}")
    return EXIT_OK


def _cmd_from_ttobench(args: argparse.Namespace) -> int:
    from solver.ttobench import request_from_ttobench

    track, train = _read_json(Path(args.track)), _read_json(Path(args.train))
    try:
        request = request_from_ttobench(
            track,
            train,
            args.running_time_s,
            from_stop=args.from_stop,
            to_stop=args.to_stop,
            dwell_s=args.dwell_s,
            curve_resistance=CurveResistance(args.curve_resistance),
            start_speed_kmh=args.start_speed_kmh,
            end_speed_kmh=args.end_speed_kmh,
        )
    except (ValidationError, DataError):
        raise
    except ValueError as exc:  # the converter names what is wrong with the files
        raise InputError(f"invalid TTOBench input: {exc}") from exc
    for note in request.warnings:
        print(f"eetc: warning: {note}", file=sys.stderr)
    print(request.model_dump_json(indent=2))
    return EXIT_OK


def _cmd_serve(args: argparse.Namespace) -> int:
    from service.server import serve

    serve(args.workers)
    return EXIT_OK


def _cmd_openapi(args: argparse.Namespace) -> int:
    from service.server import export_openapi

    if args.output:
        export_openapi(Path(args.output))
        return EXIT_OK
    with tempfile.TemporaryDirectory() as tmp:
        path = Path(tmp) / "openapi.json"
        export_openapi(path)
        sys.stdout.write(path.read_text(encoding="utf-8"))
    return EXIT_OK


class Progress:
    """A progress bar of a batch on `out`: redrawn in place on a terminal, else a line at every
    tenth of the runs."""

    WIDTH = 30

    def __init__(self, total: int, out: IO[str]) -> None:
        self.total = total
        self.out = out
        self.done = self.failed = 0
        self.started = time.perf_counter()
        self._tty = out.isatty()
        self._shown_tenths = -1

    def advance(self, failed: bool) -> None:
        self.done += 1
        self.failed += failed
        tenths = 10 * self.done // self.total
        if self._tty or tenths != self._shown_tenths:
            self._shown_tenths = tenths
            filled = self.WIDTH * self.done // self.total
            bar = "#" * filled + "." * (self.WIDTH - filled)
            line = (
                f"[{bar}] {self.done}/{self.total} runs, {self.failed} failed, "
                f"{time.perf_counter() - self.started:.1f} s"
            )
            self.out.write(("\r" + line) if self._tty else line + "\n")
            self.out.flush()

    def finish(self) -> None:
        if self._tty:
            self.out.write("\n")
            self.out.flush()


def format_batch_summary(
    summary: BatchSummary, results: list[BatchRunResult], engine: str, start_s: float | None
) -> str:
    """The summary table of a batch: runs, failures by kind (each failed run with its problem),
    total and per-run energy (kWh), time (s)."""
    s = summary
    kinds = ", ".join(f"{kind} {n}" for kind, n in s.failures_by_kind.items()) or "none"
    per_run = f"{s.mean_energy_kwh:.1f}" if s.mean_energy_kwh is not None else "–"
    rate = f", {s.ended / s.wall_time_s:.2f} runs/s" if s.wall_time_s > 0 else ""
    start = f", engine start {start_s:.1f} s not counted" if start_s is not None else ""
    rows = [
        ("runs", f"{s.runs} ({s.planned} planned, {s.failed} failed)"),
        ("failures", kinds),
        ("energy", f"{s.total_energy_kwh:.1f} kWh in all, {per_run} kWh a planned run"),
        ("time", f"{s.wall_time_s:.1f} s{rate}{start}"),
        ("engine", engine),
    ]
    lines = [f"{k:<20}{v}" for k, v in rows]
    for r in results:
        if r.status == "failed" and r.problem is not None:
            least = r.problem.minimum_running_time_s
            note = ""
            if least is not None and f"{least:.1f}" not in r.problem.detail:
                note = f" (minimum running time {least:.1f} s)"
            lines.append(f"  failed  {r.id:<16} {r.failure:<14} {r.problem.detail}{note}")
    return "\n".join(lines)


def _cmd_batch(args: argparse.Namespace) -> int:
    from service.batch import BatchRefused, plan_runs, read_runs, summarize
    from service.engine import Engine, EngineUnavailable
    from service.settings import Settings

    path = Path(args.timetable)
    settings = Settings()
    try:
        runs = read_runs(
            _read_text(path), args.max_runs or settings.batch_max_runs, settings.max_segments
        )
    except BatchRefused as exc:
        for error in exc.errors[1:]:
            print(f"eetc: run {error.field}: {error.message}", file=sys.stderr)
        raise InputError(f"{path}: {exc}") from exc
    plans_dir = Path(args.plans) if args.plans else None
    if plans_dir is not None:
        plans_dir.mkdir(parents=True, exist_ok=True)
    results: list[BatchRunResult] = []

    def on_result(result: BatchRunResult, solved: Any) -> None:
        results.append(result)
        if solved is not None and plans_dir is not None:
            _write_text(plans_dir / f"{solved.plan_id}.json", solved.response_json + "\n")
        progress.advance(result.status == "failed")

    address = args.cluster or settings.batch_cluster
    try:
        engine = Engine(address, args.workers or settings.batch_workers).start()
    except EngineUnavailable as exc:
        _error(str(exc))
        return EXIT_ERROR
    progress = Progress(len(runs), sys.stderr)
    try:
        started = time.perf_counter()
        plan_runs(engine, runs, args.time_limit_s or settings.solver_time_limit_s, on_result)
        wall_s = time.perf_counter() - started
    finally:
        progress.finish()
        engine.close()
    results.sort(key=lambda r: r.index)
    if args.output:
        _write_text(
            Path(args.output), "".join(r.model_dump_json(exclude_none=True) + "\n" for r in results)
        )
    summary = summarize(len(runs), results, wall_s)
    print(format_batch_summary(summary, results, engine.description, engine.start_s))
    return EXIT_OK if summary.failed == 0 else EXIT_INFEASIBLE


def _positive_int(text: str) -> int:
    if not text.isdigit() or int(text) < 1:
        raise argparse.ArgumentTypeError(f"{text!r} is not a positive whole number")
    return int(text)


def build_parser() -> argparse.ArgumentParser:
    """The `eetc` argument parser."""
    parser = argparse.ArgumentParser(
        prog="eetc",
        description="Energy-optimal, adhesion-aware train trajectories for a Driver Advisory "
        "System.",
        epilog="exit codes: 0 ok, 1 other error (or a plan failing its checks, or a simulated "
        "run not reaching the line end), 2 invalid input, 3 infeasible, 4 solver failure or time "
        "limit",
    )
    sub = parser.add_subparsers(dest="command", required=True, metavar="COMMAND")

    p = sub.add_parser("plan", help="plan a run and print a summary")
    p.add_argument(
        "request",
        nargs="?",
        metavar="REQUEST.json",
        help=f"PlanRequest JSON (default: the bundled {DEFAULT_REQUEST.name})",
    )
    p.add_argument("-o", "--output", metavar="RESPONSE.json", help="write the PlanResponse JSON")
    p.add_argument("--plot", metavar="PLOT.png", help="write a figure (needs the plot extra)")
    p.add_argument(
        "--plot-creep", action="store_true", help="add the creep speed panel to the figure"
    )
    p.add_argument("--advice", action="store_true", help="print the advice lines as a table")
    p.add_argument(
        "--advice-min-duration-s",
        type=float,
        metavar="S",
        help="override advice_options.min_duration_s: the shortest advice line (s, 10)",
    )
    p.add_argument(
        "--backend",
        choices=[b.value for b in Backend],
        help="override options.backend: direct (default) or cvxpy",
    )
    p.add_argument(
        "--cvxpy-solver", metavar="NAME", help="override options.cvxpy_solver (e.g. CLARABEL, SCS)"
    )
    p.set_defaults(handler=_cmd_plan)

    p = sub.add_parser(
        "simulate",
        help="plan a run (or read a saved plan), track it in closed loop, print a summary",
    )
    p.add_argument("request", metavar="REQUEST.json", help="PlanRequest JSON")
    p.add_argument(
        "--plan", metavar="PLAN.json", help="a saved PlanResponse of REQUEST.json (default: plan)"
    )
    p.add_argument(
        "--rail-conditions",
        metavar="RC.json",
        help="the actual rail conditions: a list of {start_m, end_m, condition}, or an object "
        "with rail_conditions (default: the request's)",
    )
    p.add_argument(
        "--no-anti-slip", action="store_true", help="run without the anti-slip controller"
    )
    p.add_argument(
        "--follow-advice",
        action="store_true",
        help="the driver holds each advice line's regime instead of the plan's forces",
    )
    p.add_argument(
        "--sample-s", type=float, default=1.0, metavar="S", help="series sample period (s, 1)"
    )
    p.add_argument("-o", "--output", metavar="OUT.json", help="write the SimulateResponse JSON")
    p.add_argument("--plot", metavar="OUT.png", help="write a figure (needs the plot extra)")
    p.set_defaults(handler=_cmd_simulate)

    p = sub.add_parser("min-time", help="print the minimum running time (s)")
    p.add_argument("request", metavar="REQUEST.json", help="PlanRequest JSON")
    p.set_defaults(handler=_cmd_min_time)

    p = sub.add_parser(
        "from-ttobench",
        help="print a PlanRequest JSON for a journey from stop I to stop J of TTOBench files "
        "(running time: the arrival at J, dwell included); what it assumes goes to stderr",
    )
    p.add_argument("--track", required=True, metavar="T.json", help="TTOBench track JSON")
    p.add_argument("--train", required=True, metavar="TRAIN.json", help="TTOBench train JSON")
    p.add_argument(
        "--running-time-s",
        required=True,
        type=float,
        metavar="S",
        help="arrival at stop J, dwell included (s)",
    )
    p.add_argument("--from-stop", type=int, default=0, metavar="I", help="stop index (default 0)")
    p.add_argument("--to-stop", type=int, default=-1, metavar="J", help="stop index (default -1)")
    p.add_argument(
        "--dwell-s",
        type=float,
        default=30.0,
        metavar="S",
        help="dwell at each stop between I and J (s, default 30)",
    )
    p.add_argument(
        "--curve-resistance",
        choices=[c.value for c in CurveResistance],
        default=CurveResistance.roeckl.value,
        help="curve resistance formula (default roeckl)",
    )
    p.add_argument("--start-speed-kmh", type=float, default=0.0, metavar="V")
    p.add_argument("--end-speed-kmh", type=float, default=0.0, metavar="V")
    p.set_defaults(handler=_cmd_from_ttobench)

    p = sub.add_parser(
        "batch",
        help="plan every run of a timetable on the distributed engine (Dask), print a summary",
    )
    p.add_argument(
        "timetable",
        metavar="TIMETABLE.json|.jsonl",
        help="JSON Lines of PlanRequest, one run a line with an optional id (or a JSON array)",
    )
    p.add_argument(
        "-o", "--output", metavar="RESULTS.jsonl", help="write one result a line, by run index"
    )
    p.add_argument("--plans", metavar="DIR", help="write each plan as DIR/PLAN_ID.json")
    p.add_argument(
        "--cluster",
        metavar="ADDRESS",
        help="a Dask scheduler (tcp://host:8786; default EETC_BATCH_CLUSTER, else a local cluster)",
    )
    p.add_argument(
        "--workers",
        type=_positive_int,
        metavar="N",
        help=f"local cluster worker processes (default EETC_BATCH_WORKERS, {os.cpu_count()})",
    )
    p.add_argument(
        "--time-limit-s",
        type=float,
        metavar="S",
        help="solver time limit of a run (default EETC_SOLVER_TIME_LIMIT_S, 20)",
    )
    p.add_argument(
        "--max-runs", type=_positive_int, metavar="N", help="runs allowed (EETC_BATCH_MAX_RUNS)"
    )
    p.set_defaults(handler=_cmd_batch)

    p = sub.add_parser("serve", help="run the HTTP service (settings from the environment)")
    p.add_argument(
        "--workers",
        type=_positive_int,
        metavar="N",
        help="uvicorn worker processes (default: EETC_WORKERS, 1)",
    )
    p.set_defaults(handler=_cmd_serve)

    p = sub.add_parser("openapi", help="write the OpenAPI spec (stdout without -o)")
    p.add_argument("-o", "--output", metavar="PATH", help="file to write")
    p.set_defaults(handler=_cmd_openapi)
    return parser


def _error(message: str) -> None:
    print(f"eetc: error: {' '.join(message.split())}", file=sys.stderr)


def _run(handler: Callable[[argparse.Namespace], int], args: argparse.Namespace) -> int:
    try:
        return handler(args)
    except InputError as exc:
        _error(str(exc))
        return EXIT_INVALID
    except ValidationError as exc:
        _error(f"invalid input: {validation_summary(exc)}")
        return EXIT_INVALID
    except DataError as exc:
        _error(f"invalid input: {exc.field}: {exc}" if exc.field else f"invalid input: {exc}")
        return EXIT_INVALID
    except ProgramInfeasible as exc:
        _error(f"infeasible: {exc}")
        return EXIT_INFEASIBLE
    except SolverTimeLimitError as exc:
        _error(f"solver time limit: {exc}")
        return EXIT_SOLVER
    except NumericalSolverError as exc:
        _error(f"solver failure: {exc}")
        return EXIT_SOLVER
    except Exception as exc:
        _error(f"{type(exc).__name__}: {exc}")
        return EXIT_ERROR


def main(argv: list[str] | None = None) -> int:
    """Run `eetc` with `argv` (default: the process arguments); returns the exit code."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
    except SystemExit as exc:  # argparse exits on --help (0) and on usage errors (2)
        if exc.code is None:
            return EXIT_OK
        return exc.code if isinstance(exc.code, int) else EXIT_INVALID
    return _run(args.handler, args)


if __name__ == "__main__":
    sys.exit(main())
