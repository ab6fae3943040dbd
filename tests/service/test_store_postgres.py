"""What only the PostgreSQL store does: name a server it cannot reach, serve again once the
server is back (without a restart), refuse a schema made by a newer release. The contract that
every store keeps is in test_store_contract.py."""

from __future__ import annotations

import contextlib
import socket
import threading
import time
from collections.abc import Iterator
from urllib.parse import urlsplit

import psycopg
import pytest

from service.store import PlanRecord, StoreError, open_store
from service.store_postgres import SCHEMA_VERSION, split_url
from tests.postgres import fresh_schema
from tests.service.test_store_contract import record

RECOVERY_TIMEOUT_S = 30.0


class Relay:
    """A TCP relay on 127.0.0.1 to the test server: the store's way to the server, which a
    test can cut (every connection closed, nothing listening) and mend."""

    def __init__(self, target: tuple[str, int]) -> None:
        self.target = target
        with socket.socket() as s:
            s.bind(("127.0.0.1", 0))
            self.port = int(s.getsockname()[1])
        self._listener: socket.socket | None = None
        self._open: list[socket.socket] = []
        self._lock = threading.Lock()

    def start(self) -> None:
        listener = socket.create_server(("127.0.0.1", self.port), reuse_port=False)
        listener.settimeout(0.2)
        self._listener = listener
        threading.Thread(target=self._accept, args=(listener,), daemon=True).start()

    def _accept(self, listener: socket.socket) -> None:
        while self._listener is listener:
            try:
                client, _ = listener.accept()
            except TimeoutError:
                continue
            except OSError:
                return
            server = socket.create_connection(self.target)
            with self._lock:
                self._open += [client, server]
            for a, b in ((client, server), (server, client)):
                threading.Thread(target=self._pump, args=(a, b), daemon=True).start()

    @staticmethod
    def _pump(source: socket.socket, sink: socket.socket) -> None:
        with contextlib.suppress(OSError):
            while data := source.recv(65_536):
                sink.sendall(data)
        with contextlib.suppress(OSError):
            sink.shutdown(socket.SHUT_WR)

    def cut(self) -> None:
        listener, self._listener = self._listener, None
        if listener is not None:
            listener.close()
        with self._lock:
            for conn in self._open:
                with contextlib.suppress(OSError):
                    conn.shutdown(socket.SHUT_RDWR)
                conn.close()
            self._open.clear()


@pytest.fixture
def relayed() -> Iterator[tuple[str, Relay]]:
    """A store URL on a fresh schema that goes through a relay (not started)."""
    with fresh_schema() as url:
        parts = urlsplit(url)
        relay = Relay((parts.hostname or "127.0.0.1", parts.port or 5432))
        netloc = (
            f"{parts.username}@127.0.0.1:{relay.port}"
            if parts.username
            else f"127.0.0.1:{relay.port}"
        )
        try:
            yield parts._replace(netloc=netloc).geturl(), relay
        finally:
            relay.cut()


def _until_it_serves(call: object) -> None:
    deadline = time.monotonic() + RECOVERY_TIMEOUT_S
    while True:
        try:
            call()  # type: ignore[operator]
            return
        except StoreError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.2)


def test_an_unreachable_server_is_a_store_error_naming_it() -> None:
    store = open_store("postgresql://postgres@127.0.0.1:1/test?connect_timeout=1")
    try:
        with pytest.raises(StoreError, match=r"127\.0\.0\.1:1/test"):
            store.probe()
    finally:
        store.close()


def test_the_store_serves_again_once_the_server_is_back(relayed: tuple[str, Relay]) -> None:
    url, relay = relayed
    store = open_store(url)
    try:
        with pytest.raises(StoreError, match=f"127.0.0.1:{relay.port}"):
            store.probe()  # nothing listens yet: a store that never opened
        relay.start()
        _until_it_serves(store.probe)
        store.put(record(1))
        relay.cut()  # the server goes away under an open pool
        with pytest.raises(StoreError, match="cannot be"):
            store.get(record(1).plan_id)
        relay.start()
        _until_it_serves(store.probe)
        assert store.get(record(1).plan_id) == record(1)
    finally:
        store.close()


def test_a_schema_made_by_a_newer_release_is_refused() -> None:
    with fresh_schema() as url:
        open_store(url).count()  # creates the schema at the current version
        conninfo, schema = split_url(url)
        with psycopg.connect(conninfo, autocommit=True) as conn:
            conn.execute(
                f'INSERT INTO "{schema}".schema_version (version) VALUES (%s)',
                (SCHEMA_VERSION + 1,),
            )
        store = open_store(url)
        try:
            with pytest.raises(StoreError, match="newer than this release"):
                store.probe()
        finally:
            store.close()


def test_the_kept_totals_match_the_plans_from_a_version_1_schema_on() -> None:
    """A schema of version 1 with plans in it gets its totals at the migration; replacements
    (another size under the same id) and evictions by both bounds keep them those of the plans
    table, and the newest plans within the bounds are the ones kept."""
    with fresh_schema() as url:
        open_store(url).count()
        conninfo, schema = split_url(url)
        with psycopg.connect(conninfo, autocommit=True) as conn:
            conn.execute(f'DROP TABLE "{schema}".plan_totals')
            conn.execute(f'DROP FUNCTION "{schema}".count_plans CASCADE')
            conn.execute(f'DELETE FROM "{schema}".schema_version WHERE version = 2')
            for k in range(3):
                r = record(k)
                conn.execute(
                    f'INSERT INTO "{schema}".plans (plan_id, created_at, request_json, '
                    "windows_json, response_json, size) VALUES (%s, %s, %s, %s, %s, %s)",
                    (
                        r.plan_id,
                        r.created_at,
                        r.request_json,
                        r.windows_json,
                        r.response_json,
                        r.size,
                    ),
                )
        puts = [record(k % 12, response_json="x" * (k % 5)) for k in range(3, 30)]
        bound = 6 * record(0).size + 40
        newest: list[PlanRecord] = []  # the rule: the newest within both bounds
        for r in reversed(puts):
            if r.plan_id not in {n.plan_id for n in newest}:
                if len(newest) == 10 or sum(n.size for n in newest) + r.size > bound:
                    break
                newest.insert(0, r)
        store = open_store(url, max_plans=10, max_bytes=bound)
        try:
            for r in puts:
                store.put(r)
            with psycopg.connect(conninfo) as conn:
                kept = conn.execute(f'SELECT count(*), sum(size) FROM "{schema}".plans').fetchone()
                totals = conn.execute(f'SELECT plans, bytes FROM "{schema}".plan_totals').fetchone()
                ids = [
                    r[0] for r in conn.execute(f'SELECT plan_id FROM "{schema}".plans ORDER BY seq')
                ]
            assert totals == kept
            assert ids == [n.plan_id for n in newest]
            assert len(ids) < 10  # the byte bound binds
        finally:
            store.close()


def test_a_service_on_an_unreachable_server_answers_store_unavailable() -> None:
    from fastapi.testclient import TestClient

    from service.app import create_app
    from service.settings import Settings
    from tests.service.conftest import assert_problem

    settings = Settings(
        store_url="postgresql://eetc:s3cret@127.0.0.1:1/test",
        solver_mode="thread",
        max_concurrent_solves=1,
        access_log=False,
    )
    with TestClient(create_app(settings), raise_server_exceptions=False) as client:
        assert client.get("/health").status_code == 200
        problem = assert_problem(client.get("/ready"), 503, "store-unavailable")
        assert "127.0.0.1:1/test" in problem["detail"] and "s3cret" not in problem["detail"]
        assert "retry-after" not in {k.lower() for k in client.get("/ready").headers}
        lookup = assert_problem(client.get(f"/plans/{'0' * 32}"), 503, "store-unavailable")
        assert "Connection refused" in lookup["detail"]
