"""What every `PlanStore` promises the service, run against each implementation.

An implementation joins by one entry in `BACKENDS`: a context manager of a per-test directory
that yields a function of the bounds opening a store on that test's own backing (a file, a
database schema, …) and removes the backing at the end, so that every store a test opens sees
what the earlier ones stored. The contract:

- `get` returns exactly the record `put` stored, and None for an id never stored or evicted;
- `put` of a stored id replaces the record and counts as the newest put;
- beyond `max_plans`, or beyond `max_bytes` of plans (`PlanRecord.size`), the least recently
  put plans go first, never one within the bounds, and the newest always stays;
- `probe` passes on a working store and leaves it as it was;
- plans outlive `close` and are read by a store opened on the same backing, also one open beside;
- concurrent writers lose nothing, and the bound holds under them;
- a batch reads back as put, its state replaced by a later put, with the results of its runs by
  index; beyond `max_batches` the oldest batches go, their results with them.

The PostgreSQL backing skips where no server is reachable (and fails under CI=true).
"""

from __future__ import annotations

import contextlib
import dataclasses
import json
import threading
from collections.abc import Callable, Iterator
from pathlib import Path

import pytest

from service.store import BatchRecord, PlanRecord, PlanStore, SqlitePlanStore, open_store
from tests.postgres import fresh_schema

Opener = Callable[[int, int, int], PlanStore]
"""A store on the test's backing, with `max_plans`, `max_bytes` and `max_batches`."""
Backing = Callable[[Path], contextlib.AbstractContextManager[Opener]]
UNBOUNDED_BYTES = 1024**3


@contextlib.contextmanager
def _sqlite(directory: Path) -> Iterator[Opener]:
    yield lambda *bounds: SqlitePlanStore(directory / "plans.sqlite3", *bounds)


@contextlib.contextmanager
def _postgresql(directory: Path) -> Iterator[Opener]:
    with fresh_schema() as url:
        yield lambda *bounds: open_store(url, *bounds)


BACKENDS: dict[str, Backing] = {"sqlite": _sqlite, "postgresql": _postgresql}


class Stores:
    """Opens stores on one test's backing and closes them at the end of the test."""

    def __init__(self, opener: Opener) -> None:
        self._opener = opener
        self._open: list[PlanStore] = []

    def open(
        self, max_plans: int = 10_000, max_bytes: int = UNBOUNDED_BYTES, max_batches: int = 100
    ) -> PlanStore:
        store = self._opener(max_plans, max_bytes, max_batches)
        self._open.append(store)
        return store

    def close(self, store: PlanStore) -> None:
        self._open.remove(store)
        store.close()

    def close_all(self) -> None:
        while self._open:
            self.close(self._open[-1])


@pytest.fixture(params=sorted(BACKENDS))
def stores(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[Stores]:
    with BACKENDS[request.param](tmp_path) as opener:
        opened = Stores(opener)
        try:
            yield opened
        finally:
            opened.close_all()


def record(k: int, **changes: str | float) -> PlanRecord:
    """The k-th plan put (made k seconds after the first), its JSON parts distinct per plan."""
    base = PlanRecord(
        plan_id=f"{k:032x}",
        request_json=f'{{"line": {{"length_m": {1_000 + k}}}, "note": "grade −18 ‰"}}',
        windows_json=f'{{"psi_lower": [{k}.5, 0.25]}}',
        response_json=f'{{"plan_id": "{k:032x}", "energy_kwh": {k}.125}}',
        created_at=1_700_000_000.123456 + k,
    )
    return dataclasses.replace(base, **changes)


def stored(store: PlanStore, ks: range) -> list[bool]:
    return [store.get(record(k).plan_id) is not None for k in ks]


def test_get_returns_what_was_put(stores: Stores) -> None:
    store = stores.open()
    big = record(1, response_json='{"v": [' + ", ".join(["61.25"] * 100_000) + "]}")
    store.put(big)
    store.put(record(2))
    assert store.get(big.plan_id) == big
    assert store.get(record(2).plan_id) == record(2)
    assert store.count() == 2


def test_unknown_id_is_none(stores: Stores) -> None:
    store = stores.open()
    assert store.count() == 0
    assert store.get(record(1).plan_id) is None
    store.put(record(1))
    assert store.get(record(2).plan_id) is None
    assert store.get("") is None


def test_put_of_a_stored_id_replaces_it(stores: Stores) -> None:
    store = stores.open()
    store.put(record(1))
    newer = record(1, request_json="{}", windows_json="[]", response_json='{"v": 2}')
    store.put(newer)
    assert store.get(newer.plan_id) == newer
    assert store.count() == 1


@pytest.mark.parametrize("max_plans", [1, 3])
def test_oldest_put_goes_first_beyond_the_bound(stores: Stores, max_plans: int) -> None:
    store = stores.open(max_plans)
    for k in range(max_plans):
        store.put(record(k))
    assert stored(store, range(max_plans)) == [True] * max_plans
    for k in range(max_plans, max_plans + 2):
        store.put(record(k))
        assert store.count() == max_plans
        assert stored(store, range(k + 1)) == [j > k - max_plans for j in range(k + 1)]


def test_size_counts_the_utf8_bytes_of_every_part() -> None:
    plan = record(1)
    parts = (plan.plan_id, plan.request_json, plan.windows_json, plan.response_json)
    assert plan.size == sum(len(p.encode()) for p in parts) > sum(len(p) for p in parts)


def sized(k: int, size: int) -> PlanRecord:
    """The k-th plan, padded to `size` bytes."""
    plan = record(k)
    return dataclasses.replace(plan, windows_json=plan.windows_json + " " * (size - plan.size))


@pytest.mark.parametrize("kept", [1, 2, 3])
def test_oldest_put_goes_first_beyond_the_byte_bound(stores: Stores, kept: int) -> None:
    store = stores.open(max_bytes=kept * 1_000)
    for k in range(6):
        store.put(sized(k, 1_000))
        assert stored(store, range(k + 1)) == [j > k - kept for j in range(k + 1)]
    # One byte over the bound takes one more plan.
    store.put(sized(6, 1_001))
    assert stored(store, range(7)) == [j > 6 - kept + (kept > 1) for j in range(7)]


def test_plans_of_unequal_size_fill_the_byte_bound(stores: Stores) -> None:
    store = stores.open(max_bytes=10_000)
    for k, size in enumerate([4_000, 3_000, 2_000, 1_000]):
        store.put(sized(k, size))
    assert store.count() == 4
    store.put(sized(4, 4_500))  # 4 500 + 1 000 + 2 000 ≤ 10 000 < + 3 000
    assert stored(store, range(5)) == [False, False, True, True, True]


def test_the_newest_plan_stays_even_above_the_byte_bound(stores: Stores) -> None:
    store = stores.open(max_bytes=500)
    store.put(sized(1, 400))
    store.put(sized(2, 5_000))
    assert stored(store, range(1, 3)) == [False, True]
    assert store.get(record(2).plan_id) == sized(2, 5_000)


def test_both_bounds_hold_together(stores: Stores) -> None:
    store = stores.open(max_plans=3, max_bytes=2_400)
    for k in range(3):
        store.put(sized(k, 500))
    assert store.count() == 3
    store.put(sized(3, 1_500))  # the count takes plan 0, the bytes plan 1 (500 + 500 + 1 500)
    assert stored(store, range(4)) == [False, False, True, True]


def test_probe_leaves_the_store_as_it_was(stores: Stores) -> None:
    store = stores.open(max_plans=2)
    store.probe()
    store.put(record(1))
    store.put(record(2))
    for _ in range(5):
        store.probe()
    assert store.count() == 2
    assert [store.get(record(k).plan_id) for k in (1, 2)] == [record(1), record(2)]


def test_a_replaced_plan_counts_as_the_newest(stores: Stores) -> None:
    store = stores.open(max_plans=3)
    for k in range(3):
        store.put(record(k))
    store.put(record(0, created_at=record(3).created_at))
    store.put(record(4))
    assert stored(store, range(5)) == [True, False, True, False, True]


def test_plans_outlive_a_reopen_and_the_bound_goes_on(stores: Stores) -> None:
    first = stores.open(max_plans=3)
    for k in range(3):
        first.put(record(k))
    stores.close(first)
    reopened = stores.open(max_plans=3)
    assert reopened.count() == 3
    assert [reopened.get(record(k).plan_id) for k in range(3)] == [record(k) for k in range(3)]
    reopened.put(record(3))
    assert stored(reopened, range(4)) == [False, True, True, True]


def test_a_store_beside_reads_what_another_put(stores: Stores) -> None:
    writer, reader = stores.open(), stores.open()
    writer.put(record(1))
    assert reader.get(record(1).plan_id) == record(1)
    reader.put(record(2))
    assert writer.get(record(2).plan_id) == record(2)
    assert writer.count() == reader.count() == 2


def _in_threads(work: Callable[[int], None], threads: int) -> None:
    """Run work(0) … work(threads − 1) at once; re-raise the first failure."""
    barrier = threading.Barrier(threads)
    errors: list[BaseException] = []

    def run(t: int) -> None:
        try:
            barrier.wait()
            work(t)
        except BaseException as exc:
            errors.append(exc)

    pool = [threading.Thread(target=run, args=(t,)) for t in range(threads)]
    for thread in pool:
        thread.start()
    for thread in pool:
        thread.join()
    if errors:
        raise errors[0]


def test_concurrent_writers_lose_nothing(stores: Stores) -> None:
    store = stores.open()

    def write(t: int) -> None:
        for k in range(100 * t, 100 * t + 50):
            store.put(record(k))
            assert store.get(record(k).plan_id) == record(k)

    _in_threads(write, threads=4)
    assert store.count() == 200
    for t in range(4):
        assert stored(store, range(100 * t, 100 * t + 50)) == [True] * 50


def test_concurrent_writers_keep_the_bound(stores: Stores) -> None:
    store = stores.open(max_plans=20)

    def write(t: int) -> None:
        for k in range(100 * t, 100 * t + 30):
            store.put(record(k))

    _in_threads(write, threads=4)
    assert store.count() == 20
    # Each writer's plans go oldest first, so what is left of a writer's is its last ones.
    for t in range(4):
        kept = stored(store, range(100 * t, 100 * t + 30))
        assert kept == sorted(kept)


def test_concurrent_writers_keep_the_byte_bound(stores: Stores) -> None:
    store = stores.open(max_bytes=20 * 1_000)

    def write(t: int) -> None:
        for k in range(100 * t, 100 * t + 30):
            store.put(sized(k, 1_000))

    _in_threads(write, threads=4)
    assert store.count() == 20


def test_concurrent_puts_of_one_id_leave_one_whole_record(stores: Stores) -> None:
    store = stores.open()
    versions = [record(7, response_json=f'{{"writer": {t}}}') for t in range(4)]

    def write(t: int) -> None:
        for _ in range(20):
            store.put(versions[t])

    _in_threads(write, threads=4)
    assert store.count() == 1
    assert store.get(versions[0].plan_id) in versions


def batch(k: int, status: str = "running") -> BatchRecord:
    """The k-th batch accepted."""
    state = {"runs": 3, "ids": ["a", "b", "c"], "status": status, "note": "dry → wet"}
    return BatchRecord(f"batch-{k:04d}", 1_700_000_000.5 + k, json.dumps(state))


def test_a_batch_reads_back_with_its_results(stores: Stores) -> None:
    store = stores.open()
    assert store.get_batch(batch(1).batch_id) is None
    store.put_batch(batch(1))
    found = store.get_batch(batch(1).batch_id)
    assert found is not None and found.batch == batch(1) and found.results == {}
    store.put_batch_result(batch(1).batch_id, 2, '{"energy_kwh": 12.5}')
    store.put_batch_result(batch(1).batch_id, 0, '{"energy_kwh": 7.25}')
    store.put_batch_result(batch(1).batch_id, 0, '{"energy_kwh": 7.5}')
    store.put_batch(batch(1, status="done"))
    found = store.get_batch(batch(1).batch_id)
    assert found is not None
    assert found.batch == batch(1, status="done")
    assert found.results == {0: '{"energy_kwh": 7.5}', 2: '{"energy_kwh": 12.5}'}
    # A batch's results are its own, and the plans are not touched.
    store.put_batch(batch(2))
    other = store.get_batch(batch(2).batch_id)
    assert other is not None and other.results == {}
    assert store.count() == 0


def test_a_result_of_an_unknown_batch_is_not_kept(stores: Stores) -> None:
    store = stores.open()
    store.put_batch_result("no-such-batch", 0, "{}")
    store.put_batch(batch(1))
    found = store.get_batch(batch(1).batch_id)
    assert found is not None and found.results == {}
    assert store.get_batch("no-such-batch") is None


def test_oldest_batches_go_first_with_their_results(stores: Stores) -> None:
    store = stores.open(max_batches=2)
    for k in range(4):
        store.put_batch(batch(k))
        store.put_batch_result(batch(k).batch_id, 0, f'{{"k": {k}}}')
    assert [store.get_batch(batch(k).batch_id) is not None for k in range(4)] == [
        False,
        False,
        True,
        True,
    ]
    # A state update is no new batch: it keeps its place.
    store.put_batch(batch(2, status="done"))
    store.put_batch(batch(4))
    assert [store.get_batch(batch(k).batch_id) is not None for k in range(5)] == [
        False,
        False,
        False,
        True,
        True,
    ]
    # What another store opens on the same backing sees the same.
    beside = stores.open(max_batches=2)
    found = beside.get_batch(batch(3).batch_id)
    assert found is not None and found.results == {0: '{"k": 3}'}
