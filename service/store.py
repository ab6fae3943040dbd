"""Plan store: every plan the service answered, kept so that a re-plan by `plan_id` can be rebuilt.

`PlanStore` is the interface the service uses; `SqlitePlanStore` is the single-node
implementation. A fleet deployment can put a server-grade SQL database behind the same
interface without touching the routes.
"""

from __future__ import annotations

import sqlite3
import threading
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol


@dataclass(frozen=True)
class PlanRecord:
    """One stored plan: its request, its per-segment McCormick windows and its response (JSON)."""

    plan_id: str
    request_json: str
    windows_json: str
    response_json: str
    created_at: float
    """Unix time (s) the plan was made."""


class PlanStore(Protocol):
    """Where plans are kept: `put` one, `get` one by id, `count` them; `close` at shutdown."""

    def put(self, record: PlanRecord) -> None: ...

    def get(self, plan_id: str) -> PlanRecord | None: ...

    def count(self) -> int: ...

    def close(self) -> None: ...


_SCHEMA = """
CREATE TABLE IF NOT EXISTS plans (
    seq INTEGER PRIMARY KEY AUTOINCREMENT,
    plan_id TEXT NOT NULL UNIQUE,
    created_at REAL NOT NULL,
    request_json TEXT NOT NULL,
    windows_json TEXT NOT NULL,
    response_json TEXT NOT NULL
)
"""


class SqlitePlanStore:
    """`PlanStore` in one SQLite file (WAL), at most `max_plans` plans: the oldest go first.

    Thread-safe: one connection behind a lock, one transaction per write.
    """

    def __init__(self, path: str | Path, max_plans: int = 10_000) -> None:
        if max_plans < 1:
            raise ValueError(f"max_plans = {max_plans} must be at least 1")
        self.path = Path(path)
        self.max_plans = max_plans
        self._lock = threading.Lock()
        self._conn = sqlite3.connect(self.path, check_same_thread=False, isolation_level=None)
        self._conn.execute("PRAGMA journal_mode=WAL")
        # FULL: a commit is on disk before the plan is answered, so that no acknowledged plan is
        # lost, not even on power loss (NORMAL would keep the file but may drop the last commits).
        self._conn.execute("PRAGMA synchronous=FULL")
        self._conn.execute(_SCHEMA)

    def put(self, record: PlanRecord) -> None:
        """Store a plan (replacing one with the same id) and evict the oldest beyond the bound."""
        with self._lock:
            self._conn.execute("BEGIN IMMEDIATE")
            try:
                self._conn.execute(
                    "INSERT OR REPLACE INTO plans "
                    "(plan_id, created_at, request_json, windows_json, response_json) "
                    "VALUES (?, ?, ?, ?, ?)",
                    (
                        record.plan_id,
                        record.created_at,
                        record.request_json,
                        record.windows_json,
                        record.response_json,
                    ),
                )
                self._conn.execute(
                    "DELETE FROM plans WHERE seq <= "
                    "(SELECT seq FROM plans ORDER BY seq DESC LIMIT 1 OFFSET ?)",
                    (self.max_plans,),
                )
            except BaseException:
                self._conn.execute("ROLLBACK")
                raise
            self._conn.execute("COMMIT")

    def get(self, plan_id: str) -> PlanRecord | None:
        """The stored plan, or None."""
        with self._lock:
            row = self._conn.execute(
                "SELECT plan_id, request_json, windows_json, response_json, created_at "
                "FROM plans WHERE plan_id = ?",
                (plan_id,),
            ).fetchone()
        return PlanRecord(*row) if row else None

    def count(self) -> int:
        """Number of stored plans."""
        with self._lock:
            return int(self._conn.execute("SELECT COUNT(*) FROM plans").fetchone()[0])

    def close(self) -> None:
        """Close the database (checkpoints the WAL)."""
        with self._lock:
            self._conn.close()
