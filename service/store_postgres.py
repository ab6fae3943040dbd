"""`PlanStore` on PostgreSQL (psycopg 3 and its connection pool): one store that several replicas
share, so that a re-plan by `plan_id` or a batch's progress is answered by any of them.

The tables live in one schema (`public` unless the URL's `schema=` names another); they are
created, or migrated to `SCHEMA_VERSION`, at the first use, under an advisory lock so that
replicas starting together do not race. Every write is one transaction committed before it
returns (the server's `synchronous_commit` is left on), so an acknowledged plan survives a crash
of the replica that made it. The writers of one store take its advisory lock for the
transaction, which keeps the bounds exact and the eviction order the commit order.
"""

from __future__ import annotations

import hashlib
import threading
import time
import uuid
from collections.abc import Callable
from typing import TypeVar
from urllib.parse import parse_qsl, urlencode, urlsplit, urlunsplit

import psycopg
from psycopg import sql
from psycopg_pool import ConnectionPool, PoolTimeout

from service.store import BatchRecord, PlanRecord, StoredBatch, StoreError, check_bounds, redact

T = TypeVar("T")
SCHEMA_VERSION = 2
POOL_MAX_SIZE = 4
"""Connections per store: the routes' store calls run in threads, a few at a time."""
CONNECT_TIMEOUT_S = 3
"""A call that gets no connection within this fails with a `StoreError` (s): /ready and a
route answer 503 soon, not at the request deadline."""
STATEMENT_TIMEOUT_MS = 15_000
"""A statement the server has not finished within this is cancelled (ms)."""

_MIGRATIONS: dict[int, tuple[str, ...]] = {
    1: (
        "CREATE SEQUENCE IF NOT EXISTS {schema}.plan_seq",
        """CREATE TABLE IF NOT EXISTS {schema}.plans (
            seq BIGINT PRIMARY KEY DEFAULT nextval({seq}),
            plan_id TEXT NOT NULL UNIQUE,
            created_at DOUBLE PRECISION NOT NULL,
            request_json TEXT NOT NULL,
            windows_json TEXT NOT NULL,
            response_json TEXT NOT NULL,
            size BIGINT NOT NULL
        )""",
        "CREATE INDEX IF NOT EXISTS plans_seq_size ON {schema}.plans (seq, size)",
        "CREATE TABLE IF NOT EXISTS {schema}.probe (token TEXT NOT NULL)",
        """CREATE TABLE IF NOT EXISTS {schema}.batches (
            seq BIGSERIAL PRIMARY KEY,
            batch_id TEXT NOT NULL UNIQUE,
            created_at DOUBLE PRECISION NOT NULL,
            state_json TEXT NOT NULL
        )""",
        """CREATE TABLE IF NOT EXISTS {schema}.batch_results (
            batch_id TEXT NOT NULL REFERENCES {schema}.batches (batch_id) ON DELETE CASCADE,
            run_index INTEGER NOT NULL,
            result_json TEXT NOT NULL,
            PRIMARY KEY (batch_id, run_index)
        )""",
    ),
    2: (
        """CREATE TABLE IF NOT EXISTS {schema}.plan_totals (
            one BOOLEAN PRIMARY KEY DEFAULT TRUE CHECK (one),
            plans BIGINT NOT NULL,
            bytes BIGINT NOT NULL
        )""",
        "INSERT INTO {schema}.plan_totals (plans, bytes) "
        "SELECT count(*), coalesce(sum(size), 0) FROM {schema}.plans ON CONFLICT DO NOTHING",
        """CREATE OR REPLACE FUNCTION {schema}.count_plans() RETURNS trigger
        LANGUAGE plpgsql AS $$
        BEGIN
            IF TG_OP = 'INSERT' THEN
                UPDATE {schema}.plan_totals SET plans = plans + 1, bytes = bytes + NEW.size;
            ELSIF TG_OP = 'UPDATE' THEN
                UPDATE {schema}.plan_totals SET bytes = bytes + NEW.size - OLD.size;
            ELSE
                UPDATE {schema}.plan_totals SET plans = plans - 1, bytes = bytes - OLD.size;
            END IF;
            RETURN NULL;
        END $$""",
        "DROP TRIGGER IF EXISTS plans_counted ON {schema}.plans",
        "CREATE TRIGGER plans_counted AFTER INSERT OR UPDATE OF size OR DELETE ON {schema}.plans "
        "FOR EACH ROW EXECUTE FUNCTION {schema}.count_plans()",
    ),
}
"""Version → the statements that bring the schema from the version before to it. Version 2
keeps the plans' count and bytes in `plan_totals` (by a trigger, in each write's transaction):
the bounds are checked against them instead of a running sum over every plan at every put
(`bench/store_put.py`: a put into a full store of 5 000 plans p50 8.10 ms before, 1.68 ms)."""


def split_url(url: str) -> tuple[str, str]:
    """The connection URI for psycopg and the schema (`schema=` taken out of the query)."""
    parts = urlsplit(url)
    query = parse_qsl(parts.query, keep_blank_values=True)
    schemas = [v for k, v in query if k == "schema"]
    rest = urlencode([(k, v) for k, v in query if k != "schema"])
    schema = schemas[-1] if schemas else "public"
    if not schema or len(schema) > 63:
        raise ValueError(f"store URL {redact(url)!r}: schema= must be 1 to 63 characters")
    return urlunsplit(parts._replace(query=rest)), schema


def _first_line(exc: Exception) -> str:
    text = str(exc).strip()
    return text.splitlines()[0] if text else type(exc).__name__


class PostgresPlanStore:
    """`PlanStore` in a PostgreSQL schema: at most `max_plans` plans and `max_bytes` bytes of
    them (the oldest go first, the newest always stays), at most `max_batches` batches.

    Thread-safe (a connection pool). Nothing is opened until the first call; a server that
    cannot be reached fails that call with a `StoreError` naming it, and the next call tries
    again, so that a store restarted by an operator serves again without a restart here.
    """

    kind = "postgresql"

    def __init__(
        self,
        url: str,
        max_plans: int = 10_000,
        max_bytes: int = 1024**3,
        max_batches: int = 1_000,
    ) -> None:
        check_bounds(max_plans, max_bytes, max_batches)
        self.conninfo, self.schema = split_url(url)
        self.location = f"{redact(self.conninfo)} (schema {self.schema})"
        self.max_plans = max_plans
        self.max_bytes = max_bytes
        self.max_batches = max_batches
        digest = hashlib.blake2b(f"eetc-store:{self.schema}".encode(), digest_size=8).digest()
        self._lock_key = int.from_bytes(digest, "big", signed=True)
        self._ident = {
            "schema": sql.Identifier(self.schema),
            "seq": sql.Literal(f'"{self.schema}".plan_seq'),
        }
        self._pool: ConnectionPool | None = None
        self._pool_lock = threading.Lock()
        self._migrated = False

    def _sql(self, template: str) -> sql.Composed:
        return sql.SQL(template).format(**self._ident)

    def _get_pool(self) -> ConnectionPool:
        with self._pool_lock:
            if self._pool is None:
                self._pool = ConnectionPool(
                    self.conninfo,
                    min_size=1,
                    max_size=POOL_MAX_SIZE,
                    kwargs={
                        "autocommit": True,
                        "connect_timeout": CONNECT_TIMEOUT_S,
                        "options": f"-c statement_timeout={STATEMENT_TIMEOUT_MS}",
                    },
                    timeout=CONNECT_TIMEOUT_S,
                    check=ConnectionPool.check_connection,
                    open=False,
                    name=f"eetc-store-{self.schema}",
                )
                self._pool.open(wait=False)
            return self._pool

    def _migrate(self, conn: psycopg.Connection) -> None:
        """Create the schema, or bring it to `SCHEMA_VERSION`, under the store's lock."""
        with conn.transaction():
            conn.execute("SELECT pg_advisory_xact_lock(%s)", (self._lock_key,))
            conn.execute(self._sql("CREATE SCHEMA IF NOT EXISTS {schema}"))
            conn.execute(
                self._sql("CREATE TABLE IF NOT EXISTS {schema}.schema_version (version INTEGER)")
            )
            row = conn.execute(self._sql("SELECT max(version) FROM {schema}.schema_version"))
            found = row.fetchone()
            version = int(found[0]) if found and found[0] is not None else 0
            if version > SCHEMA_VERSION:
                raise StoreError(
                    f"{self.location} holds schema version {version}, newer than this "
                    f"release's {SCHEMA_VERSION}: run a release that knows it"
                )
            for step in range(version + 1, SCHEMA_VERSION + 1):
                for statement in _MIGRATIONS[step]:
                    conn.execute(self._sql(statement))
                conn.execute(
                    self._sql("INSERT INTO {schema}.schema_version (version) VALUES (%s)"),
                    (step,),
                )

    def _reset(self, pool: ConnectionPool) -> None:
        """Drop a pool whose server went away, so that the next call connects afresh (the pool's
        own reconnection backs off for minutes) and checks the schema again."""
        with self._pool_lock:
            if self._pool is pool:
                self._pool = None
                self._migrated = False
        # Its workers may be waiting out a connect: they end on their own, off this thread.
        threading.Thread(target=pool.close, name="eetc-store-close", daemon=True).start()

    def _why_not(self) -> str:
        """What a direct connection says, when the pool has none to give."""
        try:
            psycopg.connect(self.conninfo, connect_timeout=1).close()
        except psycopg.Error as exc:
            return _first_line(exc)
        return "every pooled connection is busy"

    def _run(self, operation: Callable[[psycopg.Connection], T]) -> T:
        """`operation` in one transaction on a pooled connection; a failure is a `StoreError`."""
        pool = self._get_pool()
        try:
            with pool.connection() as conn:
                if not self._migrated:
                    self._migrate(conn)
                    self._migrated = True
                with conn.transaction():
                    return operation(conn)
        except StoreError:
            raise
        except PoolTimeout as exc:
            self._reset(pool)
            raise StoreError(
                f"the PostgreSQL store {self.location} cannot be reached within "
                f"{CONNECT_TIMEOUT_S} s ({self._why_not()})"
            ) from exc
        except psycopg.OperationalError as exc:  # the server went away under the pool
            self._reset(pool)
            raise StoreError(
                f"the PostgreSQL store {self.location} cannot be used ({_first_line(exc)})"
            ) from exc
        except psycopg.Error as exc:
            raise StoreError(
                f"the PostgreSQL store {self.location} cannot be used ({_first_line(exc)})"
            ) from exc

    def _write_lock(self, conn: psycopg.Connection) -> None:
        conn.execute("SELECT pg_advisory_xact_lock(%s)", (self._lock_key,))

    def put(self, record: PlanRecord) -> None:
        """Store a plan (replacing one with the same id, as the newest) and evict the oldest
        beyond the bounds."""

        def write(conn: psycopg.Connection) -> None:
            self._write_lock(conn)
            conn.execute(
                self._sql(
                    f"INSERT INTO {{schema}}.plans ({PlanRecord.COLUMNS}) "
                    "VALUES (%s, %s, %s, %s, %s, %s) "
                    "ON CONFLICT (plan_id) DO UPDATE SET seq = nextval({seq}), "
                    "created_at = EXCLUDED.created_at, request_json = EXCLUDED.request_json, "
                    "windows_json = EXCLUDED.windows_json, "
                    "response_json = EXCLUDED.response_json, size = EXCLUDED.size"
                ),
                record.row(),
            )
            conn.execute(
                self._sql(
                    "DELETE FROM {schema}.plans WHERE seq IN (SELECT seq FROM {schema}.plans "
                    "ORDER BY seq LIMIT greatest((SELECT plans FROM {schema}.plan_totals) - %s, 0))"
                ),
                (self.max_plans,),
            )
            # The newest plans whose sizes add up to at most max_bytes stay, and the newest.
            totals = self._sql("SELECT plans, bytes FROM {schema}.plan_totals")
            oldest = self._sql(
                "DELETE FROM {schema}.plans WHERE seq = (SELECT min(seq) FROM {schema}.plans)"
            )
            while True:
                row = conn.execute(totals).fetchone()
                assert row is not None  # made with the schema
                if row[0] <= 1 or row[1] <= self.max_bytes:
                    break
                conn.execute(oldest)

        self._run(write)

    def get(self, plan_id: str) -> PlanRecord | None:
        """The stored plan, or None."""

        def read(conn: psycopg.Connection) -> PlanRecord | None:
            row = conn.execute(
                self._sql(
                    "SELECT plan_id, request_json, windows_json, response_json, created_at "
                    "FROM {schema}.plans WHERE plan_id = %s"
                ),
                (plan_id,),
            ).fetchone()
            return PlanRecord(*row) if row else None

        return self._run(read)

    def count(self) -> int:
        """Number of stored plans."""

        def read(conn: psycopg.Connection) -> int:
            row = conn.execute(self._sql("SELECT count(*) FROM {schema}.plans")).fetchone()
            return int(row[0]) if row else 0

        return self._run(read)

    def put_batch(self, batch: BatchRecord) -> None:
        """Store a new batch, or replace the state of a stored one; evict the oldest batches
        (their results go with them) beyond `max_batches`."""

        def write(conn: psycopg.Connection) -> None:
            self._write_lock(conn)
            conn.execute(
                self._sql(
                    "INSERT INTO {schema}.batches (batch_id, created_at, state_json) "
                    "VALUES (%s, %s, %s) ON CONFLICT (batch_id) "
                    "DO UPDATE SET state_json = EXCLUDED.state_json"
                ),
                (batch.batch_id, batch.created_at, batch.state_json),
            )
            conn.execute(
                self._sql(
                    "DELETE FROM {schema}.batches WHERE seq <= (SELECT seq FROM "
                    "{schema}.batches ORDER BY seq DESC LIMIT 1 OFFSET %s)"
                ),
                (self.max_batches,),
            )

        self._run(write)

    def put_batch_result(self, batch_id: str, index: int, result_json: str) -> None:
        """Store the result of run `index` of a stored batch (replacing one stored before)."""

        def write(conn: psycopg.Connection) -> None:
            conn.execute(
                self._sql(
                    "INSERT INTO {schema}.batch_results (batch_id, run_index, result_json) "
                    "SELECT %s, %s, %s WHERE EXISTS "
                    "(SELECT 1 FROM {schema}.batches WHERE batch_id = %s) "
                    "ON CONFLICT (batch_id, run_index) "
                    "DO UPDATE SET result_json = EXCLUDED.result_json"
                ),
                (batch_id, index, result_json, batch_id),
            )

        self._run(write)

    def get_batch(self, batch_id: str) -> StoredBatch | None:
        """The batch and its results so far, or None."""

        def read(conn: psycopg.Connection) -> StoredBatch | None:
            row = conn.execute(
                self._sql(
                    "SELECT batch_id, created_at, state_json FROM {schema}.batches "
                    "WHERE batch_id = %s"
                ),
                (batch_id,),
            ).fetchone()
            if row is None:
                return None
            results = conn.execute(
                self._sql(
                    "SELECT run_index, result_json FROM {schema}.batch_results WHERE batch_id = %s"
                ),
                (batch_id,),
            ).fetchall()
            return StoredBatch(BatchRecord(*row), {int(k): v for k, v in results})

        return self._run(read)

    def probe(self) -> None:
        """Write a token, read it back and delete it (two commits) and read the newest plan's
        row; `StoreError` when any step fails."""
        token = f"{uuid.uuid4().hex}-{time.time():.0f}"
        self._run(
            lambda conn: conn.execute(
                self._sql("INSERT INTO {schema}.probe (token) VALUES (%s)"), (token,)
            )
        )

        def check(conn: psycopg.Connection) -> None:
            found = conn.execute(
                self._sql("SELECT count(*) FROM {schema}.probe WHERE token = %s"), (token,)
            ).fetchone()
            if not found or found[0] != 1:
                raise StoreError(f"{self.location}: a probe written was not read back")
            conn.execute(self._sql("DELETE FROM {schema}.probe WHERE token = %s"), (token,))
            conn.execute(
                self._sql("SELECT plan_id, size FROM {schema}.plans ORDER BY seq DESC LIMIT 1")
            ).fetchall()

        self._run(check)

    def close(self) -> None:
        """Close the pool's connections."""
        with self._pool_lock:
            if self._pool is not None:
                self._pool.close()
                self._pool = None
