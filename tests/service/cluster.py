"""A real Dask cluster for the batch tests: a scheduler on 127.0.0.1 and two single-threaded
workers, each its own process, as `dask scheduler` and `dask worker` start them."""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Iterator

import pytest

from service import engine
from tests.service.live import ROOT

CLUSTER_START_TIMEOUT_S = 60.0


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@pytest.fixture(scope="module")
def scheduler(tmp_path_factory: pytest.TempPathFactory) -> Iterator[str]:
    """A Dask scheduler on 127.0.0.1 and two single-threaded workers, as separate processes."""
    from distributed import Client

    log = (tmp_path_factory.mktemp("cluster") / "cluster.log").open("ab")
    address = f"tcp://127.0.0.1:{_free_port()}"
    env = {**os.environ, "PYTHONPATH": str(ROOT), **engine.SINGLE_THREADED}
    commands = [
        [sys.executable, "-m", "distributed.cli.dask_scheduler", "--host", "127.0.0.1"],
        [sys.executable, "-m", "distributed.cli.dask_worker", address, "--nworkers", "2"],
    ]
    commands[0] += ["--port", address.rsplit(":", 1)[1], "--no-dashboard"]
    commands[1] += ["--nthreads", "1", "--host", "127.0.0.1", "--no-dashboard"]
    procs = []
    try:
        for command in commands:
            procs.append(
                subprocess.Popen(command, env=env, stdout=log, stderr=log, start_new_session=True)
            )
            time.sleep(0.5)
        with Client(address, timeout=CLUSTER_START_TIMEOUT_S) as client:
            client.wait_for_workers(2, timeout=CLUSTER_START_TIMEOUT_S)
        yield address
    finally:
        for proc in reversed(procs):
            with contextlib.suppress(ProcessLookupError):
                os.killpg(proc.pid, signal.SIGTERM)
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait(timeout=20)
        log.close()
