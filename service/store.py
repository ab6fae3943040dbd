"""Plan store: every plan the service answered, kept so that a re-plan by `plan_id` can be rebuilt,
and the batches it planned, so that any replica on the same store answers for them.

`PlanStore` is the interface the service uses; `SqlitePlanStore` is the single-node
implementation, `service.store_postgres.PostgresPlanStore` the one that replicas share.
`open_store` picks one by the store URL (`sqlite:///path`, `postgresql://…`).
"""

from __future__ import annotations

import contextlib
import os
import sqlite3
import threading
import uuid
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, TypeVar

T = TypeVar("T")
MEMORY = ":memory:"
SQLITE_HEADER = b"SQLite format 3\x00"


@dataclass(frozen=True)
class PlanRecord:
    """One stored plan: its request, what a re-plan takes from it (`windows_json`: its tangent
    points, speeds and limits, `StandingPlan.stored`) and its response (JSON)."""

    plan_id: str
    request_json: str
    windows_json: str
    response_json: str
    created_at: float
    """Unix time (s) the plan was made."""

    @property
    def size(self) -> int:
        """Its JSON bytes (UTF-8), what the store's byte bound counts."""
        parts = (self.plan_id, self.request_json, self.windows_json, self.response_json)
        return sum(len(part.encode()) for part in parts)

    COLUMNS = "plan_id, created_at, request_json, windows_json, response_json, size"
    """The stores' plan columns, in the order of `row`."""

    def row(self) -> tuple[str, float, str, str, str, int]:
        """Its values for `COLUMNS`."""
        return (
            self.plan_id,
            self.created_at,
            self.request_json,
            self.windows_json,
            self.response_json,
            self.size,
        )


@dataclass(frozen=True)
class BatchRecord:
    """One batch: its id, when it was made and its state (JSON: the runs, their ids, status)."""

    batch_id: str
    created_at: float
    """Unix time (s) the batch was accepted."""
    state_json: str


@dataclass(frozen=True)
class StoredBatch:
    """A batch and the results of its runs that have ended so far, by run index."""

    batch: BatchRecord
    results: dict[int, str]
    """Run index → its result (JSON)."""


class StoreError(Exception):
    """The store cannot be read or written: a broken, read-only or vanished backing."""


class _Corrupt(StoreError):
    """The store file is no database any more."""


_CORRUPT_CODES = {sqlite3.SQLITE_CORRUPT, sqlite3.SQLITE_NOTADB}


class PlanStore(Protocol):
    """Where plans are kept: `put` one, `get` one by id, `count` them; `probe` that it can write;
    `close` at shutdown. Batches: `put_batch` (a new one, or its state replaced),
    `put_batch_result` of one run, `get_batch` with the results so far; at most `max_batches`
    are kept, the oldest go first with their results. `kind` and `location` name the backing
    (no password). Every method but `close` raises `StoreError` when the backing fails."""

    kind: str
    location: str

    def put(self, record: PlanRecord) -> None: ...

    def get(self, plan_id: str) -> PlanRecord | None: ...

    def count(self) -> int: ...

    def put_batch(self, batch: BatchRecord) -> None: ...

    def put_batch_result(self, batch_id: str, index: int, result_json: str) -> None: ...

    def get_batch(self, batch_id: str) -> StoredBatch | None: ...

    def probe(self) -> None: ...

    def close(self) -> None: ...


def check_bounds(max_plans: int, max_bytes: int, max_batches: int) -> None:
    """ValueError unless every bound is at least 1."""
    if min(max_plans, max_bytes, max_batches) < 1:
        raise ValueError(
            f"max_plans = {max_plans}, max_bytes = {max_bytes} and max_batches = {max_batches} "
            "must be >= 1"
        )


_SCHEMA = (
    """CREATE TABLE IF NOT EXISTS plans (
        seq INTEGER PRIMARY KEY AUTOINCREMENT,
        plan_id TEXT NOT NULL UNIQUE,
        created_at REAL NOT NULL,
        request_json TEXT NOT NULL,
        windows_json TEXT NOT NULL,
        response_json TEXT NOT NULL,
        size INTEGER NOT NULL
    )""",
    "CREATE TABLE IF NOT EXISTS probe (token TEXT NOT NULL)",
    """CREATE TABLE IF NOT EXISTS batches (
        seq INTEGER PRIMARY KEY AUTOINCREMENT,
        batch_id TEXT NOT NULL UNIQUE,
        created_at REAL NOT NULL,
        state_json TEXT NOT NULL
    )""",
    """CREATE TABLE IF NOT EXISTS batch_results (
        batch_id TEXT NOT NULL,
        run_index INTEGER NOT NULL,
        result_json TEXT NOT NULL,
        PRIMARY KEY (batch_id, run_index)
    )""",
)
_SIZE_INDEX = "CREATE INDEX IF NOT EXISTS plans_size ON plans (seq, size)"
"""Lets a store made before `plan_totals` count its sizes without reading the plans."""
_TOTALS = (
    """CREATE TABLE IF NOT EXISTS plan_totals (
        one INTEGER PRIMARY KEY CHECK (one = 1),
        plans INTEGER NOT NULL,
        bytes INTEGER NOT NULL
    )""",
    "INSERT OR IGNORE INTO plan_totals SELECT 1, count(*), coalesce(sum(size), 0) FROM plans",
    """CREATE TRIGGER IF NOT EXISTS plans_added AFTER INSERT ON plans BEGIN
        UPDATE plan_totals SET plans = plans + 1, bytes = bytes + NEW.size;
    END""",
    """CREATE TRIGGER IF NOT EXISTS plans_removed AFTER DELETE ON plans BEGIN
        UPDATE plan_totals SET plans = plans - 1, bytes = bytes - OLD.size;
    END""",
)
"""The count and bytes of the stored plans, kept by triggers in every write's transaction: the
bounds are checked against them, not by reading the plans table (`bench/store_put.py`: a put into
a full store of 5 000 plans p50 6.62 ms with a running sum over them, 0.28 ms with the totals)."""


CHECKPOINT_BYTES = 1024**2
"""Bytes written after which the checkpointer copies the WAL into the database file. Off the
writes: with SQLite's own checkpoint (1 000 pages) a write that copied them took 22–26 instead
of 2 ms, every 21st put of a 170 kB re-plan; and a copy of 1 MB is synced quickly enough that
the writes beside it seldom wait behind it on the disk (4 MB copies held them up at 10 ms
between puts: p99 14–23 against 3–6 ms, `bench/store_put.py`)."""
CHECKPOINT_PASSES = 20
"""Passive checkpoints a copy makes at most, each of what the writes added during the last."""
WAL_BOUND_BYTES = 16 * 1024**2
"""WAL size past which a write checkpoints it whole and empties it: writes so close together that
the WAL could not start over between the checkpointer's copies."""


class _Checkpointer:
    """Copies a store's WAL into its database file (passive checkpoints) from a thread and a
    connection of its own once `CHECKPOINT_BYTES` were written: the writes do not wait for the
    copy and its fsync. A commit is on disk in the WAL (synchronous=FULL) whether or not the copy
    ran; a failed copy is left to the next. The next write after a whole copy starts the WAL
    over, so that it keeps its size; past `WAL_BOUND_BYTES` the write empties it itself."""

    def __init__(self, path: Path) -> None:
        # mode=rw: a store file removed or replaced is not made anew here (the writes see it).
        self._uri = f"{path.resolve().as_uri()}?mode=rw"
        self._wal = path.with_name(path.name + "-wal")
        self._lock = threading.Lock()
        self._written = 0
        self._thread: threading.Thread | None = None

    def wrote(self, nbytes: int, conn: sqlite3.Connection) -> None:
        """After a write of about `nbytes` on `conn` (under the store's lock): start a copy
        past `CHECKPOINT_BYTES` if none runs, or empty a WAL past its bound."""
        try:
            full = self._wal.stat().st_size >= WAL_BOUND_BYTES
        except OSError:
            full = False
        if full:
            self.join()
            with contextlib.suppress(sqlite3.Error):  # the write is committed; the next tries
                conn.execute("PRAGMA wal_checkpoint(TRUNCATE)")
        with self._lock:
            self._written = 0 if full else self._written + nbytes
            if self._written < CHECKPOINT_BYTES or (self._thread and self._thread.is_alive()):
                return
            self._written = 0
            self._thread = threading.Thread(
                target=self._checkpoint, name="plan-store-checkpoint", daemon=True
            )
            self._thread.start()

    def _checkpoint(self) -> None:
        """Passive checkpoints until one finds nothing added since the one before (the writes
        go on meanwhile), `CHECKPOINT_PASSES` at most."""
        try:
            conn = sqlite3.connect(self._uri, uri=True, isolation_level=None)
            try:
                last = -1
                for _ in range(CHECKPOINT_PASSES):
                    busy, frames, copied = conn.execute("PRAGMA wal_checkpoint(PASSIVE)").fetchone()
                    if busy or (copied >= frames and frames == last):
                        break
                    last = frames
            finally:
                conn.close()
        except sqlite3.Error:
            pass  # the store's own operations report what is wrong with its file

    def join(self) -> None:
        """Until a running copy has ended."""
        with self._lock:
            thread = self._thread
        if thread is not None:
            thread.join()


class SqlitePlanStore:
    """`PlanStore` in one SQLite file (WAL), at most `max_plans` plans and `max_bytes` bytes of
    them (`PlanRecord.size`): the oldest go first, the newest always stays; at most
    `max_batches` batches.

    Thread-safe: one connection behind a lock, one transaction per write; the WAL is
    checkpointed beside them (`_Checkpointer`). The file is opened at first use; a failed
    operation drops the connection and the next one opens the file anew, so that a store an
    operator repaired serves again without a restart.
    """

    kind = "sqlite"

    def __init__(
        self,
        path: str | Path,
        max_plans: int = 10_000,
        max_bytes: int = 1024**3,
        max_batches: int = 1_000,
    ) -> None:
        check_bounds(max_plans, max_bytes, max_batches)
        self.path = Path(path)
        self.location = str(path)
        self.max_plans = max_plans
        self.max_bytes = max_bytes
        self.max_batches = max_batches
        self._lock = threading.Lock()
        self._conn: sqlite3.Connection | None = None
        self._inode: int | None = None
        self._broken: str | None = None  # why the file is refused, once it was found corrupt
        self._memory = str(path) == MEMORY
        self._checkpointer = None if self._memory else _Checkpointer(self.path)

    def _connect(self) -> sqlite3.Connection:
        conn = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None)
        try:
            conn.execute("PRAGMA journal_mode=WAL")
            # FULL: a commit is on disk before the plan is answered, so that no acknowledged plan
            # is lost, not even on power loss (NORMAL would keep the file but may drop the last
            # commits).
            conn.execute("PRAGMA synchronous=FULL")
            conn.execute("PRAGMA wal_autocheckpoint=0")  # the checkpointer's (`_Checkpointer`)
            for statement in _SCHEMA:
                conn.execute(statement)
            columns = {row[1] for row in conn.execute("PRAGMA table_info(plans)")}
            if "size" not in columns:  # a store made before the byte bound
                conn.execute("ALTER TABLE plans ADD COLUMN size INTEGER NOT NULL DEFAULT 0")
                conn.execute(
                    "UPDATE plans SET size = length(CAST(plan_id AS BLOB)) + "
                    "length(CAST(request_json AS BLOB)) + length(CAST(windows_json AS BLOB)) + "
                    "length(CAST(response_json AS BLOB))"
                )
            conn.execute(_SIZE_INDEX)
            made = conn.execute(
                "SELECT count(*) FROM sqlite_master "
                "WHERE name IN ('plan_totals', 'plans_added', 'plans_removed')"
            ).fetchone()[0]
            if made < 3:  # (a read-only store that has them is read without a write)
                conn.execute("BEGIN IMMEDIATE")  # the totals start from the plans they count
                for statement in _TOTALS:
                    conn.execute(statement)
                conn.execute("COMMIT")
            self._inode = None if self._memory else os.stat(self.path).st_ino
        except BaseException:
            conn.close()
            raise
        return conn

    def _file_id(self) -> int | None:
        """The store file's inode; None when it is gone."""
        try:
            return os.stat(self.path).st_ino
        except FileNotFoundError:
            return None

    def _check_file(self) -> None:
        """`StoreError` unless the file is still the one opened and still an SQLite database:
        SQLite reads the pages it holds from its cache or the WAL, and would not see either."""
        if self._file_id() != self._inode:
            raise StoreError(f"the store file {self.path} was removed or replaced")
        with self.path.open("rb") as f:
            if f.read(len(SQLITE_HEADER)) != SQLITE_HEADER:
                raise _Corrupt(f"the store file {self.path} is no SQLite database any more")

    def _drop(self) -> None:
        if self._conn is not None:
            self._conn.close()
            self._conn = None

    def _run(self, operation: Callable[[sqlite3.Connection], T], writes: int = 0) -> T:
        """`operation` on the connection, under the lock (a write of about `writes` bytes,
        counted for the checkpointer); a failure is a `StoreError`.

        A corrupt file stays refused until it is replaced or removed (a new one is made then);
        other failures (read-only, a directory gone, locked) are tried afresh every time.
        """
        with self._lock:
            if self._broken is not None:
                if self._memory or self._file_id() == self._inode:
                    raise StoreError(self._broken)
                self._broken = None
                self._drop()
            try:
                if self._conn is None:
                    self._conn = self._connect()
                if not self._memory:
                    self._check_file()
                result = operation(self._conn)
                if writes and self._checkpointer is not None:
                    self._checkpointer.wrote(writes, self._conn)
                return result
            except (sqlite3.Error, OSError, StoreError) as exc:
                self._drop()
                detail = str(exc)
                if not isinstance(exc, StoreError):
                    detail = f"the store file {self.path} cannot be used ({exc})"
                code = getattr(exc, "sqlite_errorcode", 0) & 0xFF
                if isinstance(exc, _Corrupt) or code in _CORRUPT_CODES:
                    self._broken = detail = (
                        f"{detail}: move it away or restore it from a backup (a new store is "
                        "made where none is)"
                    )
                raise StoreError(detail) from exc

    @staticmethod
    def _write(conn: sqlite3.Connection, statements: list[tuple[str, tuple[object, ...]]]) -> None:
        SqlitePlanStore._transaction(conn, lambda: [conn.execute(*st) for st in statements])

    @staticmethod
    def _transaction(conn: sqlite3.Connection, body: Callable[[], object]) -> None:
        conn.execute("BEGIN IMMEDIATE")
        try:
            body()
        except BaseException:
            conn.execute("ROLLBACK")
            raise
        conn.execute("COMMIT")

    def put(self, record: PlanRecord) -> None:
        """Store a plan (replacing one with the same id, as the newest) and evict the oldest
        beyond the bounds: the newest plans whose sizes add up to at most max_bytes stay, and
        the newest always."""

        def write(conn: sqlite3.Connection) -> None:
            conn.execute("DELETE FROM plans WHERE plan_id = ?", (record.plan_id,))
            conn.execute(
                f"INSERT INTO plans ({PlanRecord.COLUMNS}) VALUES (?, ?, ?, ?, ?, ?)", record.row()
            )
            conn.execute(
                "DELETE FROM plans WHERE seq IN (SELECT seq FROM plans ORDER BY seq "
                "LIMIT max((SELECT plans FROM plan_totals) - ?, 0))",
                (self.max_plans,),
            )
            while True:
                plans, size = conn.execute("SELECT plans, bytes FROM plan_totals").fetchone()
                if plans <= 1 or size <= self.max_bytes:
                    break
                conn.execute("DELETE FROM plans WHERE seq = (SELECT min(seq) FROM plans)")

        self._run(lambda conn: self._transaction(conn, lambda: write(conn)), record.size)

    def get(self, plan_id: str) -> PlanRecord | None:
        """The stored plan, or None."""
        row = self._run(
            lambda conn: conn.execute(
                "SELECT plan_id, request_json, windows_json, response_json, created_at "
                "FROM plans WHERE plan_id = ?",
                (plan_id,),
            ).fetchone()
        )
        return PlanRecord(*row) if row else None

    def count(self) -> int:
        """Number of stored plans."""
        return int(self._run(lambda conn: conn.execute("SELECT count(*) FROM plans").fetchone()[0]))

    def put_batch(self, batch: BatchRecord) -> None:
        """Store a new batch, or replace the state of a stored one; evict the oldest batches
        (and their results) beyond `max_batches`."""
        upsert = (
            "INSERT INTO batches (batch_id, created_at, state_json) VALUES (?, ?, ?) "
            "ON CONFLICT (batch_id) DO UPDATE SET state_json = excluded.state_json",
            (batch.batch_id, batch.created_at, batch.state_json),
        )
        evicted = "SELECT batch_id FROM batches ORDER BY seq DESC LIMIT -1 OFFSET ?"
        results = (
            f"DELETE FROM batch_results WHERE batch_id IN ({evicted})",
            (self.max_batches,),
        )
        batches = (f"DELETE FROM batches WHERE batch_id IN ({evicted})", (self.max_batches,))
        self._run(lambda conn: self._write(conn, [upsert, results, batches]), len(batch.state_json))

    def put_batch_result(self, batch_id: str, index: int, result_json: str) -> None:
        """Store the result of run `index` of a stored batch (replacing one stored before)."""
        insert = (
            "INSERT OR REPLACE INTO batch_results (batch_id, run_index, result_json) "
            "SELECT ?, ?, ? WHERE EXISTS (SELECT 1 FROM batches WHERE batch_id = ?)",
            (batch_id, index, result_json, batch_id),
        )
        self._run(lambda conn: self._write(conn, [insert]), len(result_json))

    def get_batch(self, batch_id: str) -> StoredBatch | None:
        """The batch and its results so far, or None."""

        def read(conn: sqlite3.Connection) -> StoredBatch | None:
            row = conn.execute(
                "SELECT batch_id, created_at, state_json FROM batches WHERE batch_id = ?",
                (batch_id,),
            ).fetchone()
            if row is None:
                return None
            results = conn.execute(
                "SELECT run_index, result_json FROM batch_results WHERE batch_id = ?",
                (batch_id,),
            ).fetchall()
            return StoredBatch(BatchRecord(*row), dict(results))

        return self._run(read)

    def probe(self) -> None:
        """Write a token, read it back and delete it (two small commits) and read the newest
        plan's row; `StoreError` when any step fails."""
        token = uuid.uuid4().hex

        def check(conn: sqlite3.Connection) -> None:
            self._write(conn, [("INSERT INTO probe (token) VALUES (?)", (token,))])
            found = conn.execute("SELECT count(*) FROM probe WHERE token = ?", (token,)).fetchone()
            if found[0] != 1:
                raise StoreError(f"{self.path}: a probe written was not read back")
            self._write(conn, [("DELETE FROM probe WHERE token = ?", (token,))])
            conn.execute("SELECT plan_id, size FROM plans ORDER BY seq DESC LIMIT 1").fetchall()

        self._run(check)

    def close(self) -> None:
        """Close the database (checkpoints the WAL), after a checkpoint under way."""
        if self._checkpointer is not None:
            self._checkpointer.join()
        with self._lock:
            if self._conn is not None:
                self._conn.close()
                self._conn = None


SQLITE_SCHEME = "sqlite:///"
POSTGRES_SCHEMES = ("postgresql://", "postgres://")


def open_store(
    url: str, max_plans: int = 10_000, max_bytes: int = 1024**3, max_batches: int = 1_000
) -> PlanStore:
    """The store a URL names: `sqlite:///PATH` (`sqlite:////abs/path`, `sqlite:///:memory:`) or
    `postgresql://user@host:port/database[?schema=NAME]` (psycopg's connection URI; needs the
    `postgres` extra). Opens nothing yet: each store connects at its first use."""
    if url.startswith(SQLITE_SCHEME):
        return SqlitePlanStore(url.removeprefix(SQLITE_SCHEME), max_plans, max_bytes, max_batches)
    if url.startswith(POSTGRES_SCHEMES):
        try:
            from service.store_postgres import PostgresPlanStore
        except ImportError as exc:
            raise RuntimeError(
                f"the store URL names PostgreSQL but psycopg is missing ({exc}): install the "
                "postgres extra, pip install 'eetc-advisory[postgres]'"
            ) from exc
        return PostgresPlanStore(url, max_plans, max_bytes, max_batches)
    raise ValueError(
        f"store URL {redact(url)!r}: give sqlite:///PATH or postgresql://USER@HOST:PORT/DATABASE"
    )


def redact(url: str) -> str:
    """`url` without the password of its user part."""
    scheme, sep, rest = url.partition("://")
    if not sep or "@" not in rest.split("/", 1)[0]:
        return url
    user, _, host = rest.partition("@")
    return f"{scheme}://{user.split(':', 1)[0]}@{host}"
