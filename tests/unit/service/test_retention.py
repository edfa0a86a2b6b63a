"""Journal retention: finished jobs beyond the age or count limit go, everything else stays; space comes back."""

from __future__ import annotations

import asyncio
import json
import sqlite3
from datetime import UTC, datetime
from pathlib import Path

import pytest

from api.settings import ServiceSettings
from daqctl.cli.main import main
from daqctl.service.journal import JOURNAL_FILE, Journal, JournalHeatStore
from daqctl.service.models import ErrorInfo, JobState
from daqctl.service.retention import RetentionPolicy, RetentionTask, prune, vacuum_full

NOW = datetime(2026, 12, 21, 12, 0, tzinfo=UTC)
HEAT = {"version": 1, "coils": {"A1.x": {"i2t_a2s": 12.5}}}


def _job(j: Journal, state: JobState, *, finished_at: str | None = None, doc_bytes: int = 100) -> str:
    job, _ = j.add_job(
        sequence_text=json.dumps({"items": [], "name": "x" * doc_bytes}),
        body_sha256="d",
        name=None,
        idempotency_key=None,
        submitted_by="lab",
    )
    if state != "queued":
        j.mark_running(job.id)
    if state not in ("queued", "running"):
        j.finish(job.id, state, error=None if state == "succeeded" else ErrorInfo(code="x", message="x"))
    if finished_at is not None:
        with sqlite3.connect(j.path) as db:
            db.execute(
                "UPDATE jobs SET finished_at = ?, created_at = ? WHERE id = ?", (finished_at, finished_at, job.id)
            )
    return job.id


def _ids(path: Path) -> set[str]:
    with sqlite3.connect(path) as db:
        return {str(r[0]) for r in db.execute("SELECT id FROM jobs")}


@pytest.fixture
def journal(tmp_path: Path) -> Journal:
    return Journal(tmp_path / JOURNAL_FILE)


def test_old_finished_jobs_go_and_queued_running_latch_heat_corners_stay(journal: Journal) -> None:
    old = "2026-09-01T00:00:00.000Z"  # 111 days before NOW
    gone = [_job(journal, s, finished_at=old) for s in ("succeeded", "failed", "cancelled", "interrupted")]
    # queued and running for months (a latched e-stop holds the queue): never deleted, however old
    held = [_job(journal, "queued", finished_at=old), _job(journal, "running", finished_at=old)]
    recent = [_job(journal, "succeeded", finished_at="2026-12-20T00:00:00.000Z")]
    JournalHeatStore(journal).save(HEAT)
    journal.set_estop("door open")
    journal.set_corners({"A1": "x-y-"})
    journal.reserve_event_ids(20_000)
    report = prune(journal.path, RetentionPolicy(keep_days=90, keep_jobs=None), now=NOW)
    assert report.deleted_jobs == 4
    assert _ids(journal.path) == set(held + recent)
    assert not set(gone) & _ids(journal.path)
    assert journal.estop_reason() == "door open"
    assert JournalHeatStore(journal).load() == HEAT
    assert journal.recover().corners == {"A1": "x-y-"}
    assert journal.event_ids_reserved() == 20_000
    journal.close()


def test_beyond_keep_jobs_the_oldest_finished_go(journal: Journal) -> None:
    finished = [_job(journal, "succeeded") for _ in range(7)]
    queued = _job(journal, "queued")
    more = [_job(journal, "failed") for _ in range(2)]
    report = prune(journal.path, RetentionPolicy(keep_days=None, keep_jobs=4), now=NOW)
    assert report.deleted_jobs == 5
    assert _ids(journal.path) == {*finished[-2:], *more, queued}
    jobs, total = journal.list_jobs()
    assert total == 5 and jobs[0].id == more[-1]  # the newest are the ones kept
    journal.close()


def test_each_transaction_deletes_at_most_batch_rows(journal: Journal) -> None:
    for _ in range(25):
        _job(journal, "succeeded", finished_at="2020-01-01T00:00:00.000Z")
    report = prune(journal.path, RetentionPolicy(keep_days=1, keep_jobs=None, batch_rows=4), now=NOW, vacuum=False)
    assert report.deleted_jobs == 25
    assert report.transactions == 7  # 6 full batches and the last one that found 1
    assert report.kept_jobs == 0
    journal.close()


def test_should_stop_ends_the_prune_between_transactions(journal: Journal) -> None:
    for _ in range(10):
        _job(journal, "succeeded", finished_at="2020-01-01T00:00:00.000Z")
    asked: list[int] = []

    def stop() -> bool:
        asked.append(1)
        return len(asked) > 2  # two transactions, then the service is stopping

    report = prune(journal.path, RetentionPolicy(keep_days=1, batch_rows=3), now=NOW, should_stop=stop)
    assert report.deleted_jobs == 6 and report.kept_jobs == 4
    journal.close()


def test_a_new_journal_gives_the_space_back(journal: Journal) -> None:
    for _ in range(300):
        _job(journal, "succeeded", finished_at="2020-01-01T00:00:00.000Z", doc_bytes=20_000)
    journal.close()
    with sqlite3.connect(journal.path) as db:
        db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
        assert db.execute("PRAGMA auto_vacuum").fetchone()[0] == 2  # incremental, set when it was created
    full = journal.path.stat().st_size
    assert full > 300 * 20_000
    report = prune(journal.path, RetentionPolicy(keep_days=30), now=NOW)
    assert report.deleted_jobs == 300 and report.freed_pages > 1000
    with sqlite3.connect(journal.path) as db:
        db.execute("PRAGMA wal_checkpoint(TRUNCATE)")
        assert db.execute("PRAGMA freelist_count").fetchone()[0] == 0
    assert journal.path.stat().st_size < full / 10


def test_an_old_journal_is_converted_by_a_full_vacuum(tmp_path: Path) -> None:
    path = tmp_path / JOURNAL_FILE
    with sqlite3.connect(path) as db:  # as a journal made before retention: auto_vacuum off
        db.execute("CREATE TABLE t(x)")
    j = Journal(path)
    _job(j, "succeeded", finished_at="2020-01-01T00:00:00.000Z", doc_bytes=50_000)
    JournalHeatStore(j).save(HEAT)
    j.close()
    with sqlite3.connect(path) as db:
        assert db.execute("PRAGMA auto_vacuum").fetchone()[0] == 0
    assert prune(path, RetentionPolicy(keep_days=30), now=NOW).freed_pages == 0  # pages reused, not returned
    vacuum_full(path)
    with sqlite3.connect(path) as db:
        assert db.execute("PRAGMA auto_vacuum").fetchone()[0] == 2
    j = Journal(path)
    assert JournalHeatStore(j).load() == HEAT
    j.close()


@pytest.mark.slow
def test_the_cli_prunes_by_hand(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    j = Journal(tmp_path / JOURNAL_FILE)
    for _ in range(5):
        _job(j, "succeeded")
    queued = _job(j, "queued")
    j.close()
    assert main(["journal", "prune", "--state-dir", str(tmp_path), "--keep-jobs", "2", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    assert out["deleted_jobs"] == 3 and out["kept_jobs"] == 3
    assert queued in _ids(tmp_path / JOURNAL_FILE)
    assert main(["journal", "prune", "--state-dir", str(tmp_path / "nowhere")]) == 2
    assert "no journal there" in capsys.readouterr().err
    assert main(["journal", "prune", "--state-dir", str(tmp_path), "--keep-days", "0"]) == 2
    assert "--keep-days" in capsys.readouterr().err


def test_the_service_settings_carry_the_policy_with_its_defaults(monkeypatch: pytest.MonkeyPatch) -> None:
    s = ServiceSettings()
    assert (s.journal_keep_days, s.journal_keep_jobs, s.journal_prune_every_s) == (90.0, 100_000, 3600.0)
    monkeypatch.setenv("DAQCTL_JOURNAL_KEEP_DAYS", "-1")
    with pytest.raises(ValueError, match="journal_keep_days"):
        ServiceSettings()


async def test_the_service_prunes_on_a_schedule_and_stops(journal: Journal) -> None:
    for _ in range(6):
        _job(journal, "succeeded")
    task = RetentionTask(journal.path, RetentionPolicy(keep_jobs=2), every_s=0.05, first_after_s=0.0)
    task.start()
    for _ in range(400):  # bounded: 20 s at most
        if task.last is not None:
            break
        await asyncio.sleep(0.05)
    await task.stop()
    assert task.last is not None and task.last.deleted_jobs == 4
    assert len(_ids(journal.path)) == 2
    journal.close()
