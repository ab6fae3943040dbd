"""A live service on 127.0.0.1 for the benches: start it, wait until it is ready, stop it."""

from __future__ import annotations

import math
import os
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx

ROOT = Path(__file__).resolve().parents[1]
HOST = "127.0.0.1"
STARTUP_TIMEOUT_S = 120.0


@dataclass(frozen=True)
class LiveServer:
    """A running `eetc serve`: its URL, process id and log file."""

    url: str
    pid: int
    log_path: Path


def free_port() -> int:
    with socket.socket() as s:
        s.bind((HOST, 0))
        return int(s.getsockname()[1])


def percentile(values: list[float], p: float) -> float:
    """Nearest-rank percentile (NaN when empty)."""
    if not values:
        return math.nan
    ordered = sorted(values)
    return ordered[max(math.ceil(p / 100 * len(ordered)) - 1, 0)]


def mid_line_state(response: dict[str, Any]) -> dict[str, float]:
    """The planned state at the node nearest mid-line, as a re-plan's `state`."""
    nodes = response["profile"]["nodes"]
    k = len(nodes["position_m"]) // 2
    return {
        "position_m": nodes["position_m"][k],
        "speed_mps": nodes["speed_mps"][k],
        "elapsed_s": nodes["time_s"][k],
    }


def wait_ready(url: str, proc: subprocess.Popen[bytes] | None = None, probes: int = 1) -> None:
    """Until `probes` /ready answers in a row are 200 (with several workers, each probe reaches
    one of them)."""
    deadline = time.monotonic() + STARTUP_TIMEOUT_S
    ready = 0
    while time.monotonic() < deadline:
        if proc is not None and proc.poll() is not None:
            raise RuntimeError(f"the server exited with {proc.returncode}")
        try:
            ready = ready + 1 if httpx.get(f"{url}/ready", timeout=2).status_code == 200 else 0
        except httpx.TransportError:
            ready = 0
        if ready >= probes:
            return
        time.sleep(0.25)
    raise RuntimeError(f"{url} was not ready within {STARTUP_TIMEOUT_S:g} s")


@contextmanager
def live_server(
    *,
    workers: int = 1,
    solves: int | None = None,
    env: dict[str, str] | None = None,
    root: Path = ROOT,
) -> Iterator[LiveServer]:
    """`eetc serve` of the tree at `root` with its own plan store and no access log; stopped on
    exit."""
    port = free_port()
    with tempfile.TemporaryDirectory() as tmp:
        full_env = {
            **os.environ,
            "EETC_HOST": HOST,
            "EETC_PORT": str(port),
            "EETC_WORKERS": str(workers),
            "EETC_PLAN_STORE_PATH": str(Path(tmp) / "plans.sqlite3"),
            "EETC_ACCESS_LOG": "false",
            "PYTHONPATH": str(root),
            **({"EETC_MAX_CONCURRENT_SOLVES": str(solves)} if solves is not None else {}),
            **(env or {}),
        }
        log_path = Path(tmp) / "server.log"
        cmd = [sys.executable, "-c", "from service.server import serve; serve()"]
        with log_path.open("wb") as log:
            proc = subprocess.Popen(cmd, cwd=root, env=full_env, stdout=log, stderr=log)
            url = f"http://{HOST}:{port}"
            try:
                wait_ready(url, proc, probes=4 * workers)
                yield LiveServer(url, proc.pid, log_path)
            finally:
                proc.terminate()
                try:
                    proc.wait(timeout=60)
                except subprocess.TimeoutExpired:
                    proc.kill()
                    proc.wait(timeout=30)
