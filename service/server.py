"""Run the service (uvicorn) and export its OpenAPI spec."""

from __future__ import annotations

import json
from pathlib import Path

import uvicorn

from service.settings import get_settings

DEFAULT_OPENAPI_PATH = Path("openapi/openapi.json")


def serve() -> None:
    """Serve `service.app:app` with the settings' host, port, workers and concurrency limit.

    The service writes its own JSON access log, so uvicorn's is off.
    """
    settings = get_settings()
    uvicorn.run(
        "service.app:app",
        host=settings.host,
        port=settings.port,
        workers=settings.workers,
        limit_concurrency=settings.limit_concurrency,
        access_log=False,
    )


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
