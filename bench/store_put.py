"""Plan-store writes at their bound: a store filled to `--plans` plans, then a put that evicts
the oldest, as every /plan and /replan of a service that has run a while does.

For SQLite (a file in a temporary directory) and, where one answers, PostgreSQL (a schema of its
own in `EETC_TEST_POSTGRES_URL`, default postgresql://postgres@127.0.0.1:5432/test): the put's
p50 and p95 while the store is filling (the first 100) and at the bound (the last 100), records
of about 1 kB; `--record-kb 170` writes plans the size of a 100 km re-plan, `--gap-ms` waits
between puts as a service does while it solves, and the p99 and the slowest put are printed
too (a write that copies the WAL into the file stalls there). `--baseline DIR` times the store
of another checkout beside (a `git worktree`), each in a process of its own, one after the
other.

    python bench/store_put.py --plans 5000
    python bench/store_put.py --plans 5000 --baseline /tmp/base
    python bench/store_put.py --plans 300 --record-kb 170 --gap-ms 30 --baseline /tmp/base
"""

from __future__ import annotations

import argparse
import os
import statistics
import subprocess
import sys
import tempfile
import time
import uuid
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
POSTGRES_URL = os.environ.get("EETC_TEST_POSTGRES_URL", "postgresql://postgres@127.0.0.1:5432/test")
EXTRA_PUTS = 500


def worker(kind: str, plans: int, record_kb: float, gap_ms: float) -> None:
    """Fill a fresh store of this tree to `plans` plans of `record_kb` kB and past it, `gap_ms`
    apart; print the put times (ms)."""
    from service.store import PlanRecord, open_store

    schema = f"bench_store_{uuid.uuid4().hex[:12]}"
    with tempfile.TemporaryDirectory() as tmp:
        url = (
            f"sqlite:///{Path(tmp) / 'plans.sqlite3'}"
            if kind == "sqlite"
            else f"{POSTGRES_URL}?schema={schema}"
        )
        store = open_store(url, max_plans=plans, max_bytes=2**40)
        times = []
        try:
            for _ in range(plans + EXTRA_PUTS):
                record = PlanRecord(
                    plan_id=uuid.uuid4().hex,
                    request_json="{}",
                    windows_json="{}",
                    response_json="x" * int(1_000 * record_kb),
                    created_at=time.time(),
                )
                started = time.perf_counter()
                store.put(record)
                times.append(1e3 * (time.perf_counter() - started))
                time.sleep(gap_ms / 1e3)
            assert store.count() == plans
        finally:
            if kind == "postgresql":
                import psycopg

                store.close()  # type: ignore[attr-defined]
                with psycopg.connect(POSTGRES_URL, autocommit=True) as conn:
                    conn.execute(f'DROP SCHEMA "{schema}" CASCADE')
    print(" ".join(f"{t:.4f}" for t in times))


def postgres_answers() -> bool:
    try:
        import psycopg

        psycopg.connect(POSTGRES_URL, connect_timeout=2).close()
        return True
    except Exception:
        return False


def run(tree: Path, kind: str, args: argparse.Namespace) -> list[float] | None:
    """The put times of the store of `tree`; None when that tree has no such store."""
    sizes = ("--plans", str(args.plans), "--record-kb", str(args.record_kb))
    out = subprocess.run(
        [sys.executable, __file__, "--worker", kind, *sizes, "--gap-ms", str(args.gap_ms)],
        cwd=tree,
        env={**os.environ, "PYTHONPATH": str(tree)},
        capture_output=True,
        text=True,
    )
    if out.returncode:
        print(f"  {kind} in {tree}: {out.stderr.strip().splitlines()[-1]}")
        return None
    return [float(t) for t in out.stdout.split()]


def line(name: str, times: list[float], plans: int) -> str:
    def p(values: list[float], q: float) -> float:
        return statistics.quantiles(values, n=100)[q - 1]

    filling, full = times[:100], times[-100:]
    return (
        f"{name:<28} filling p50 {statistics.median(filling):6.2f} p95 {p(filling, 95):6.2f}"
        f"   at {plans} plans p50 {statistics.median(full):6.2f} p95 {p(full, 95):6.2f}"
        f"   all puts p99 {p(times, 99):6.2f} max {max(times):6.2f} ms"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--plans", type=int, default=5_000)
    parser.add_argument("--baseline", metavar="DIR", type=Path)
    parser.add_argument("--record-kb", type=float, default=1.0)
    parser.add_argument("--gap-ms", type=float, default=0.0)
    parser.add_argument("--worker", choices=("sqlite", "postgresql"), help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.worker:
        worker(args.worker, args.plans, args.record_kb, args.gap_ms)
        return
    kinds = ["sqlite"] + (["postgresql"] if postgres_answers() else [])
    trees = {"current": ROOT} | ({"baseline": args.baseline.resolve()} if args.baseline else {})
    print(
        f"Plan-store puts, {args.plans} plans kept, records of about {args.record_kb:g} kB, "
        f"{args.gap_ms:g} ms apart"
    )
    for kind in kinds:
        for name, tree in trees.items():
            times = run(tree, kind, args)
            if times is not None:
                print(line(f"{kind} | {name}", times, args.plans), flush=True)


if __name__ == "__main__":
    main()
