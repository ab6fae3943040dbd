"""The store a URL names (`EETC_STORE_URL`): SQLite files, PostgreSQL servers, nothing else."""

from __future__ import annotations

from pathlib import Path

import pytest
from pydantic import ValidationError

from service.settings import Settings
from service.store import SqlitePlanStore, open_store, redact


def test_sqlite_urls_name_the_file(tmp_path: Path) -> None:
    store = open_store(f"sqlite:///{tmp_path}/plans.sqlite3", max_plans=5)
    assert isinstance(store, SqlitePlanStore)
    assert store.path == tmp_path / "plans.sqlite3" and store.max_plans == 5
    assert (store.kind, store.location) == ("sqlite", f"{tmp_path}/plans.sqlite3")
    relative = open_store("sqlite:///plans.sqlite3")
    assert isinstance(relative, SqlitePlanStore) and relative.path == Path("plans.sqlite3")


def test_the_default_url_is_the_sqlite_file_setting() -> None:
    assert Settings(plan_store_path="/data/p.sqlite3").plan_store_url == "sqlite:////data/p.sqlite3"
    url = "postgresql://eetc@db:5432/eetc"
    assert Settings(store_url=url, plan_store_path="/data/p.sqlite3").plan_store_url == url


@pytest.mark.parametrize("url", ["mysql://db/eetc", "/data/plans.sqlite3", "sqlite://x"])
def test_other_urls_are_refused_naming_the_setting(url: str) -> None:
    with pytest.raises(ValidationError, match="EETC_STORE_URL must start with"):
        Settings(store_url=url)
    with pytest.raises(ValueError, match="give sqlite:///PATH or postgresql://"):
        open_store(url)


def test_passwords_never_leave_the_url() -> None:
    assert redact("postgresql://eetc:s3cret@db:5432/eetc") == "postgresql://eetc@db:5432/eetc"
    assert redact("postgresql://db/eetc") == "postgresql://db/eetc"


def test_a_postgres_store_names_its_server_and_schema_not_its_password() -> None:
    store = open_store("postgresql://eetc:s3cret@db.example:5432/eetc?schema=fleet&sslmode=require")
    assert store.kind == "postgresql"
    assert store.location == "postgresql://eetc@db.example:5432/eetc?sslmode=require (schema fleet)"
    assert "s3cret" not in store.location
    store.close()
