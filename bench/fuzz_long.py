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
import secrets
import subprocess
import sys
import tempfile
import time
from pathlib import Path

from live_server import live_server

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


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--max-examples", type=int, default=300, help="per operation and phase")
    parser.add_argument("--max-minutes", type=float, default=30.0, help="bound on the whole run")
    parser.add_argument("--minutes", type=float, help="fuzz until this time is spent")
    parser.add_argument("--seed", type=int, default=20_251_213)
    args = parser.parse_args()

    key = secrets.token_urlsafe(24)
    env = {"EETC_PROFILE": "test", "EETC_API_KEY": key, "EETC_METRICS_REQUIRE_KEY": "true"}
    with tempfile.TemporaryDirectory() as tmp, live_server(env=env) as live:
        config = Path(tmp) / "schemathesis.toml"
        config.write_text(CONFIG.format(seed=args.seed, max_examples=args.max_examples, key=key))
        run = [str(SCHEMATHESIS), "--config-file", str(config), "run", f"{live.url}/openapi.json"]
        run += ["--phases", "examples,coverage,fuzzing,stateful", "--checks", "all"]
        run += ["--workers", "2", "--request-timeout", "60", "--no-color"]
        if args.minutes:
            run += ["--max-time", str(int(60 * min(args.minutes, args.max_minutes)))]
        started = time.perf_counter()
        code = subprocess.run(run, cwd=tmp, timeout=60 * args.max_minutes).returncode
        print(f"\nschemathesis exited {code} after {time.perf_counter() - started:.0f} s")
        errors = [
            line
            for line in live.log_path.read_text(errors="replace").splitlines()
            if '"level": "error"' in line
        ]
        print(f"server errors logged: {len(errors)}")
        for line in errors[:5]:
            print("  " + line[:400])
    return code


if __name__ == "__main__":
    raise SystemExit(main())
