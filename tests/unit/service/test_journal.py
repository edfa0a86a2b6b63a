"""The journal: schema 1 (service-wide idempotency keys) migrates to 2 (keys per principal), rows kept."""

from __future__ import annotations

import sqlite3
from pathlib import Path

import pytest

from daqctl.service.errors import IdempotencyConflict
from daqctl.service.journal import Journal

SCHEMA_1 = """
CREATE TABLE jobs (
    seq INTEGER PRIMARY KEY AUTOINCREMENT, id TEXT NOT NULL UNIQUE, state TEXT NOT NULL, name TEXT,
    sequence TEXT NOT NULL, body_sha256 TEXT NOT NULL, idempotency_key TEXT UNIQUE, submitted_by TEXT,
    created_at TEXT NOT NULL, started_at TEXT, finished_at TEXT, summary TEXT, error TEXT
);
CREATE INDEX jobs_state ON jobs(state);
CREATE TABLE kv (key TEXT PRIMARY KEY, value TEXT NOT NULL);
PRAGMA user_version=1;
"""


def test_schema_1_migrates_keeping_every_job(tmp_path: Path) -> None:
    path = tmp_path / "journal.sqlite3"
    with sqlite3.connect(path) as db:
        db.executescript(SCHEMA_1)
        db.execute(
            "INSERT INTO jobs(id, state, sequence, body_sha256, idempotency_key, submitted_by, created_at)"
            " VALUES('a' , 'queued', '{}', 'd1', 'run-1', 'alice', '2026-01-01T00:00:00.000Z')"
        )
        db.execute("INSERT INTO kv VALUES('estop_reason', 'door open')")
    j = Journal(path)
    try:
        assert j.estop_reason() == "door open"
        job = j.get("a")
        assert job is not None and job.state == "queued" and job.idempotency_key == "run-1"
        assert j.find_by_key("run-1", "d1", submitted_by="alice") is not None
        assert j.find_by_key("run-1", "d1", submitted_by="bob") is None  # another principal's key
        bob, created = j.add_job(
            sequence_text="{}", body_sha256="d2", name=None, idempotency_key="run-1", submitted_by="bob"
        )
        assert created and bob.id != "a"
        with pytest.raises(IdempotencyConflict):
            j.add_job(sequence_text="{}", body_sha256="d3", name=None, idempotency_key="run-1", submitted_by="alice")
        jobs, _ = j.list_jobs()
        assert [x.id for x in reversed(jobs)] == ["a", bob.id]  # submission order kept
    finally:
        j.close()
    with sqlite3.connect(path) as db:
        assert db.execute("PRAGMA user_version").fetchone()[0] == 2
