"""Run the service (uvicorn) and export its OpenAPI spec."""

from __future__ import annotations

import json
import os
import signal
import tempfile
from pathlib import Path

import uvicorn

from service.logs import uvicorn_log_config
from service.settings import get_settings

DEFAULT_OPENAPI_PATH = Path("openapi/openapi.json")
MULTIPROC_DIR_ENV = "PROMETHEUS_MULTIPROC_DIR"
"""`service.metrics.MULTIPROC_DIR_ENV`, named here so that the launcher imports no
prometheus_client: that reads the variable when it is imported, which must be after it is set."""


def serve(workers: int | None = None) -> None:
    """Serve `service.app:app` with the settings' host, port and workers.

    `workers` overrides EETC_WORKERS. The app enforces EETC_LIMIT_CONCURRENCY itself (a 503
    problem, /health exempt), so uvicorn is given no limit: its own answers a bare 503 and counts
    stalled connections, /health's included. The workers share a fresh Prometheus multiprocess
    directory, so that /metrics sums all of them; it is removed when the server stops. The
    service writes its own JSON access log, so uvicorn's is off; uvicorn's own lines are JSON too.
    """
    settings = get_settings()
    # uvicorn raises the SIGTERM it shut down on again once it is done: by default that would end
    # the process before the metrics directory is removed.
    previous = signal.signal(signal.SIGTERM, _exit_on_signal)
    with tempfile.TemporaryDirectory(prefix="eetc-metrics-") as metrics_dir:
        # Set before any worker imports prometheus_client, which reads it at import.
        os.environ[MULTIPROC_DIR_ENV] = metrics_dir
        try:
            uvicorn.run(
                "service.app:app",
                host=settings.host,
                port=settings.port,
                workers=workers or settings.workers,
                limit_concurrency=None,  # the app's own limit answers a problem
                access_log=False,
                log_config=uvicorn_log_config(),
            )
        finally:
            del os.environ[MULTIPROC_DIR_ENV]
            signal.signal(signal.SIGTERM, previous)


def _exit_on_signal(signum: int, _frame: object) -> None:
    """Leave by SystemExit (cleaning up on the way), with the shell's status for the signal."""
    raise SystemExit(128 + signum)


def export_openapi(path: str | Path = DEFAULT_OPENAPI_PATH) -> Path:
    """Write the app's OpenAPI spec as sorted, indented JSON; the path written."""
    from service.app import app

    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(
        json.dumps(app.openapi(), indent=2, sort_keys=True, ensure_ascii=False) + "\n",
        encoding="utf-8",
    )
    return out
