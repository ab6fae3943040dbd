"""The PostgreSQL server the store tests talk to: 127.0.0.1:5432, database `test` (`.ci/run`
starts one where none answers), or `EETC_TEST_POSTGRES_URL`.

Where none is reachable the tests that need it skip, and fail under `CI=true`: CI must not pass
by skipping them. Each test works in a schema of its own, dropped after it.
"""

from __future__ import annotations

import contextlib
import functools
import os
import uuid
from collections.abc import Iterator

import pytest

POSTGRES_URL = os.environ.get("EETC_TEST_POSTGRES_URL", "postgresql://postgres@127.0.0.1:5432/test")
SCHEMA_PREFIX = "eetc_test_"


@functools.cache
def _unreachable() -> str | None:
    """Why the test server cannot be used, or None."""
    try:
        import psycopg
    except ImportError as exc:
        return f"psycopg is not installed ({exc}): pip install -e '.[postgres]'"
    try:
        with psycopg.connect(POSTGRES_URL, connect_timeout=3) as conn:
            conn.execute("SELECT 1")
    except psycopg.Error as exc:
        return f"no PostgreSQL at {POSTGRES_URL} ({str(exc).strip()})"
    return None


def require_postgres() -> str:
    """The test server's URL; skips the test where there is none, fails it under CI=true."""
    why = _unreachable()
    if why is not None:
        if os.environ.get("CI") == "true":
            pytest.fail(f"{why}: CI needs it (.ci/run starts one)")
        pytest.skip(why)
    return POSTGRES_URL


def drop_schema(schema: str) -> None:
    """Drop a test schema and everything in it."""
    import psycopg
    from psycopg import sql

    with psycopg.connect(POSTGRES_URL, autocommit=True) as conn:
        conn.execute(sql.SQL("DROP SCHEMA IF EXISTS {} CASCADE").format(sql.Identifier(schema)))


@contextlib.contextmanager
def fresh_schema() -> Iterator[str]:
    """A store URL on a schema no other test uses, dropped at the end."""
    url = require_postgres()
    schema = SCHEMA_PREFIX + uuid.uuid4().hex[:12]
    try:
        yield f"{url}?schema={schema}"
    finally:
        drop_schema(schema)
