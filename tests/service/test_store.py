"""The SQLite plan store: put/get, bounded size, persistence, concurrent writers."""

from __future__ import annotations

import dataclasses
import sqlite3
import threading
import time
from pathlib import Path

import pytest

from service import store as store_module
from service.store import PlanRecord, PlanStore, SqlitePlanStore


def _record(k: int) -> PlanRecord:
    return PlanRecord(
        plan_id=f"plan-{k}",
        request_json=f'{{"k": {k}}}',
        windows_json='{"psi_lower": [0.5]}',
        response_json=f'{{"plan_id": "plan-{k}"}}',
        created_at=1_700_000_000.0 + k,
    )


@pytest.fixture
def path(tmp_path: Path) -> Path:
    return tmp_path / "plans.sqlite3"


def test_put_then_get(path: Path) -> None:
    store: PlanStore = SqlitePlanStore(path)
    store.put(_record(1))
    assert store.get("plan-1") == _record(1)
    assert store.get("plan-2") is None
    assert store.count() == 1


def test_put_same_id_replaces(path: Path) -> None:
    store = SqlitePlanStore(path)
    store.put(_record(1))
    newer = dataclasses.replace(_record(1), response_json="{}")
    store.put(newer)
    assert store.get("plan-1") == newer
    assert store.count() == 1


def test_oldest_plans_are_evicted(path: Path) -> None:
    store = SqlitePlanStore(path, max_plans=3)
    for k in range(5):
        store.put(_record(k))
    assert store.count() == 3
    assert [store.get(f"plan-{k}") is not None for k in range(5)] == [
        False,
        False,
        True,
        True,
        True,
    ]


def test_plans_survive_a_restart(path: Path) -> None:
    store = SqlitePlanStore(path)
    for k in range(3):
        store.put(_record(k))
    store.close()
    reopened = SqlitePlanStore(path)
    assert reopened.count() == 3
    assert reopened.get("plan-2") == _record(2)


def test_store_runs_in_wal_mode(path: Path) -> None:
    SqlitePlanStore(path).put(_record(0))
    with sqlite3.connect(path) as conn:
        assert conn.execute("PRAGMA journal_mode").fetchone()[0] == "wal"


def test_concurrent_writers_lose_nothing(path: Path) -> None:
    store = SqlitePlanStore(path, max_plans=1_000)

    def write(offset: int) -> None:
        for k in range(offset, offset + 50):
            store.put(_record(k))
            assert store.get(f"plan-{k}") is not None

    threads = [threading.Thread(target=write, args=(100 * t,)) for t in range(4)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    assert store.count() == 200


def test_max_plans_must_be_positive(path: Path) -> None:
    with pytest.raises(ValueError, match="max_plans"):
        SqlitePlanStore(path, max_plans=0)


def test_a_store_from_before_the_byte_bound_gets_its_sizes(path: Path) -> None:
    old = sqlite3.connect(path)
    old.execute(
        "CREATE TABLE plans (seq INTEGER PRIMARY KEY AUTOINCREMENT, plan_id TEXT NOT NULL UNIQUE, "
        "created_at REAL NOT NULL, request_json TEXT NOT NULL, windows_json TEXT NOT NULL, "
        "response_json TEXT NOT NULL)"
    )
    for k in range(3):
        r = dataclasses.replace(_record(k), request_json="é" * 500)
        old.execute(
            "INSERT INTO plans (plan_id, created_at, request_json, windows_json, response_json) "
            "VALUES (?, ?, ?, ?, ?)",
            (r.plan_id, r.created_at, r.request_json, r.windows_json, r.response_json),
        )
    old.commit()
    old.close()
    sizes = dataclasses.replace(_record(0), request_json="é" * 500).size
    store = SqlitePlanStore(path, max_bytes=2 * sizes + _record(3).size)
    assert store.count() == 3
    store.put(_record(3))
    assert [store.get(f"plan-{k}") is not None for k in range(4)] == [False, True, True, True]


def test_the_kept_totals_match_the_plans_through_replacements_and_evictions(path: Path) -> None:
    """Two stores on one file (two service workers) put, replace and evict by both bounds: the
    count and bytes the bounds are checked against stay those of the plans table, and the newest
    plans within both bounds are the ones kept."""
    sizes = [_record(k).size for k in range(40)]
    first = SqlitePlanStore(path, max_plans=12, max_bytes=8 * max(sizes))
    second = SqlitePlanStore(path, max_plans=12, max_bytes=8 * max(sizes))
    for k in range(40):
        (first if k % 2 else second).put(_record(k % 25))
    with sqlite3.connect(path) as conn:
        kept = conn.execute("SELECT count(*), sum(size) FROM plans").fetchone()
        totals = conn.execute("SELECT plans, bytes FROM plan_totals").fetchone()
        newest = [row[0] for row in conn.execute("SELECT plan_id FROM plans ORDER BY seq")]
    assert totals == kept
    assert kept[0] == 8  # the byte bound binds before the count bound
    assert newest == [f"plan-{k % 25}" for k in range(32, 40)]


def _large(k: int) -> PlanRecord:
    """A plan of about 16 kB: four WAL pages and more."""
    return dataclasses.replace(_record(k), response_json="x" * 16_000)


def _file_kb(path: Path) -> float:
    return path.stat().st_size / 1024


def test_writes_leave_the_wal_to_the_checkpointer(
    path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Below the write bound a put only appends to the WAL (no copy into the database file and
    its fsync on the request's path, where SQLite's own checkpoint would copy after 1 000 pages);
    the plans are read from it, and after a restart too."""
    monkeypatch.setattr(store_module, "CHECKPOINT_BYTES", 10**12)  # no checkpointer
    store = SqlitePlanStore(path)
    plans = [dataclasses.replace(_record(k), response_json="x" * 64_000) for k in range(80)]
    for record in plans:
        store.put(record)
    wal = path.with_name(path.name + "-wal")
    assert _file_kb(wal) > 80 * 64  # 5 MB: past SQLite's 1 000 pages of 4 kB
    assert _file_kb(path) < 100  # the schema's pages, none of the plans
    assert store.get("plan-79") == plans[79]
    store.close()
    assert SqlitePlanStore(path).count() == 80


def test_the_checkpointer_copies_the_wal_into_the_file(
    path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    monkeypatch.setattr(store_module, "CHECKPOINT_BYTES", 64 * 1024)
    store = SqlitePlanStore(path)
    for k in range(40):
        store.put(_large(k))
    deadline = time.monotonic() + 10
    while _file_kb(path) < 40 * 16 * 0.9 and time.monotonic() < deadline:
        time.sleep(0.05)
    assert _file_kb(path) >= 40 * 16 * 0.9
    assert store.count() == 40


def test_back_to_back_writes_keep_the_wal_bounded(
    path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Writes so close that the WAL may not start over between the checkpointer's copies: past
    `WAL_BOUND_BYTES` a write empties it, and it stays near that bound instead of holding every
    plan (1.6 MB here)."""
    monkeypatch.setattr(store_module, "CHECKPOINT_BYTES", 64 * 1024)
    monkeypatch.setattr(store_module, "WAL_BOUND_BYTES", 256 * 1024)
    store = SqlitePlanStore(path)
    for k in range(100):
        store.put(_large(k))
    wal = path.with_name(path.name + "-wal")
    assert _file_kb(wal) < 2 * 256
    assert store.count() == 100
