"""A long schemathesis run against a live local service: every phase, every check.

Starts uvicorn on 127.0.0.1 with the test settings profile and an API key, runs the schemathesis
CLI over its OpenAPI spec (examples, coverage, fuzzing and stateful phases, a fixed seed), prints
the CLI's summary and stops the server. Bounded: `--max-examples` per operation and phase, and
`--max-minutes` for the whole run (the CLI is stopped then). `--minutes` instead keeps fuzzing
until that time is spent.

    python bench/fuzz_long.py --max-examples 300
"""

from __future__ import annotations

import argparse
import os
import secrets
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import httpx

ROOT = Path(__file__).resolve().parents[1]
HOST = "127.0.0.1"
STARTUP_TIMEOUT_S = 120.0
SCHEMATHESIS = Path(sys.executable).with_name("schemathesis")

CONFIG = """\
seed = {seed}
suppress-health-check = ["too_slow", "filter_too_much"]

[generation]
max-examples = {max_examples}

[auth.openapi.APIKeyHeader]
api_key = "{key}"

[checks.not_a_server_error]
expected-statuses = ["2xx", "3xx", "4xx", "503", "504"]

# Valid JSON may still break a cross-field rule (sorted positions, a span beyond the line) or be
# infeasible: the JSON Schema cannot say so, the service answers 422 naming the field.
[checks.positive_data_acceptance]
expected-statuses = ["2xx", "401", "404", "422", "503", "504"]

[checks.negative_data_rejection]
expected-statuses = ["400", "401", "404", "405", "413", "415", "422"]
"""


def free_port() -> int:
    with socket.socket() as s:
        s.bind((HOST, 0))
        return int(s.getsockname()[1])


def wait_ready(url: str, proc: subprocess.Popen[bytes]) -> None:
    deadline = time.monotonic() + STARTUP_TIMEOUT_S
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            raise RuntimeError(f"the server exited with {proc.returncode}")
        try:
            if httpx.get(f"{url}/ready", timeout=2).status_code == 200:
                return
        except httpx.TransportError:
            pass
        time.sleep(0.25)
    raise RuntimeError(f"{url} was not ready within {STARTUP_TIMEOUT_S:g} s")


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--max-examples", type=int, default=300, help="per operation and phase")
    parser.add_argument("--max-minutes", type=float, default=30.0, help="bound on the whole run")
    parser.add_argument("--minutes", type=float, help="fuzz until this time is spent")
    parser.add_argument("--seed", type=int, default=20_251_213)
    args = parser.parse_args()

    key = secrets.token_urlsafe(24)
    port = free_port()
    url = f"http://{HOST}:{port}"
    with tempfile.TemporaryDirectory() as tmp:
        config = Path(tmp) / "schemathesis.toml"
        config.write_text(CONFIG.format(seed=args.seed, max_examples=args.max_examples, key=key))
        env = {
            **os.environ,
            "EETC_PROFILE": "test",
            "EETC_API_KEY": key,
            "EETC_METRICS_REQUIRE_KEY": "true",
            "EETC_ACCESS_LOG": "false",
            "EETC_PLAN_STORE_PATH": str(Path(tmp) / "plans.sqlite3"),
        }
        cmd = [sys.executable, "-m", "uvicorn", "service.app:app", "--host", HOST]
        cmd += ["--port", str(port), "--log-level", "warning"]
        log = (Path(tmp) / "server.log").open("wb")
        server = subprocess.Popen(cmd, cwd=ROOT, env=env, stdout=log, stderr=log)
        try:
            wait_ready(url, server)
            run = [str(SCHEMATHESIS), "--config-file", str(config), "run", f"{url}/openapi.json"]
            run += ["--phases", "examples,coverage,fuzzing,stateful", "--checks", "all"]
            run += ["--workers", "2", "--request-timeout", "60", "--no-color"]
            if args.minutes:
                run += ["--max-time", str(int(60 * min(args.minutes, args.max_minutes)))]
            started = time.perf_counter()
            code = subprocess.run(run, cwd=tmp, timeout=60 * args.max_minutes).returncode
            print(f"\nschemathesis exited {code} after {time.perf_counter() - started:.0f} s")
        finally:
            server.terminate()
            server.wait(timeout=60)
        errors = [
            line
            for line in (Path(tmp) / "server.log").read_text(errors="replace").splitlines()
            if '"level": "error"' in line
        ]
        print(f"server errors logged: {len(errors)}")
        for line in errors[:5]:
            print("  " + line[:400])
    return code


if __name__ == "__main__":
    raise SystemExit(main())
