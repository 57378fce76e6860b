"""The job lifecycle (``server.jobs.lifecycle``), the one writer of a job's status, on a real
SQLite database migrated by Alembic and the embedded SQLite broker."""
from __future__ import annotations

import datetime as dt
import json
import socket

import pytest
from sqlalchemy import select, update

from lasst.report import CategoryReport, RunReport
from lasst.settings import StylizeSettings


@pytest.fixture()
def db(tmp_path, monkeypatch):
    from server.core.db import dispose_engines, get_sessionmaker
    from server.core.migrate import upgrade_database
    from server.core.settings import get_settings, reset_settings_cache

    monkeypatch.setenv("LASST_DATA_DIR", str(tmp_path))
    monkeypatch.setenv("LASST_DATABASE_URL", f"sqlite:///{tmp_path / 'jobs.sqlite3'}")
    monkeypatch.setenv("LASST_BROKER_URL", f"sqla+sqlite:///{tmp_path / 'broker.sqlite3'}")
    monkeypatch.setenv("LASST_HEARTBEAT_STALE_S", "30")
    reset_settings_cache()
    dispose_engines()
    upgrade_database()
    session = get_sessionmaker()()
    yield session, get_settings()
    session.close()
    dispose_engines()
    reset_settings_cache()


def _job(session, **values) -> str:
    from server.core.db import utcnow
    from server.core.models import Job, Scene, new_id

    if session.get(Scene, "scene-1") is None:
        session.add(Scene(id="scene-1", dataset="other", name="", mesh_path="scenes/x/mesh.ply",
                          num_vertices=3, num_faces=1, has_colors=True, categories=[],
                          warnings=[], created_at=utcnow()))
    job = Job(id=new_id(), scene_id="scene-1", prompts={"floor": "wooden floor"}, forbidden=[],
              settings=StylizeSettings().to_dict(), clip_model="", status="queued", attempts=0,
              cancel_requested=False, created_at=utcnow(), **values)
    session.add(job)
    session.commit()
    return job.id


def _status(session, job_id: str) -> tuple[str, int, str | None]:
    from server.core.models import Job

    session.expire_all()
    row = session.get(Job, job_id)
    return row.status, row.attempts, row.error


def _stop_heartbeat(session, job_id: str) -> None:
    from server.core.models import Job

    session.execute(update(Job).where(Job.id == job_id).values(
        heartbeat_at=dt.datetime.now(dt.timezone.utc) - dt.timedelta(hours=1)))
    session.commit()


def test_claim_is_won_once_and_owns_progress(db):
    from server.jobs import lifecycle

    session, settings = db
    job_id = _job(session)
    claim = lifecycle.claim(session, settings, job_id, "w1")
    assert claim is not None and claim.attempt == 1
    assert lifecycle.claim(session, settings, job_id, "w2") is None  # its worker is alive
    assert lifecycle.heartbeat(session, claim, {"iteration": 3}) == (True, False)
    lifecycle.request_cancel(session, job_id)
    assert lifecycle.heartbeat(session, claim) == (True, True)
    assert lifecycle.cancelled(session, claim)
    assert _status(session, job_id)[0] == "cancelled"
    assert not lifecycle.fail(session, claim, "too late")  # a final status is written once


def test_recover_requeues_a_stale_job_and_the_old_attempt_loses_it(db):
    from server.jobs import lifecycle

    session, settings = db
    job_id = _job(session)
    first = lifecycle.claim(session, settings, job_id, "w1")
    _stop_heartbeat(session, job_id)
    assert lifecycle.recover(session, settings) == [job_id]  # requeued and sent to the broker
    assert _status(session, job_id)[:2] == ("queued", 1)
    second = lifecycle.claim(session, settings, job_id, "w2")
    assert second.attempt == 2
    assert lifecycle.heartbeat(session, first) == (False, True)
    assert not lifecycle.fail(session, first, "stale writer")
    assert lifecycle.heartbeat(session, second) == (True, False)


def test_max_attempts_and_cancel_requests_of_orphans(db):
    from server.jobs import lifecycle

    session, settings = db
    worn = _job(session)
    for n in range(settings.max_attempts):
        claim = lifecycle.claim(session, settings, worn, f"w{n}")
        assert claim is not None, n
        _stop_heartbeat(session, worn)
        lifecycle.recover(session, settings, resend="none")
    status, attempts, error = _status(session, worn)
    assert (status, attempts) == ("failed", settings.max_attempts)
    assert f"started {settings.max_attempts} times" in error

    # A stale running job is claimed directly only while it has attempts left.
    direct = _job(session)
    lifecycle.claim(session, settings, direct, "w1")
    _stop_heartbeat(session, direct)
    assert lifecycle.claim(session, settings, direct, "w2").attempt == 2

    flagged = _job(session)
    lifecycle.claim(session, settings, flagged, "dead:1")
    lifecycle.request_cancel(session, flagged)
    assert lifecycle.recover(session, settings, worker="dead:1") == []
    assert _status(session, flagged)[0] == "cancelled"


def test_recover_of_a_dead_worker_resends_every_queued_job(db):
    from server.jobs import lifecycle
    from server.core.models import Job

    session, settings = db
    running = _job(session)
    waiting = _job(session)
    lifecycle.claim(session, settings, running, "host:42")
    sent = lifecycle.recover(session, settings, worker="host:42", resend="queued")
    assert set(sent) == {running, waiting}
    assert set(session.scalars(select(Job.status))) == {"queued"}


def _report(scores: list[float]) -> RunReport:
    cats = tuple(CategoryReport(name=f"cat{i}", id=i + 1, prompt="p", vertices=10, views_found=5,
                                view_candidates=9, search_attempts=1, ratio_bounds=(0.2, 0.7),
                                iterations=7, preprocess_seconds=1.5, optimize_seconds=2.5,
                                final_losses={"total": 0.1}, clip_score=s, clip_score_before=0.1)
                 for i, s in enumerate(scores))
    return RunReport(categories=cats, settings=StylizeSettings(), model_id="tiny", seed=0,
                     precision="float32", mlp_precision="float32", device="cpu", vertices=10,
                     faces=4, source="room.ply")


def test_succeed_records_scores_and_adopt_reads_a_written_report(db):
    from server.jobs import lifecycle
    from server.core.rows import get_job

    session, settings = db
    storage = settings.storage
    job_id = _job(session)
    claim = lifecycle.claim(session, settings, job_id, "w1")
    assert lifecycle.adopt(session, storage, claim) is None  # nothing written yet
    storage.write(storage.report_key(job_id), json.dumps(_report([0.25, 0.35]).to_json()).encode())
    assert lifecycle.adopt(session, storage, claim) is True
    job = get_job(session, job_id)
    assert job.status == "succeeded" and job.result_dir == f"results/{job_id}"
    assert job.clip_score == pytest.approx(0.3)
    assert [c["optimize_s"] for c in job.timings["categories"]] == [2.5, 2.5]
    assert (job.category_index, job.category_count, job.category_name, job.iteration) == (
        2, 2, "cat1", 7)


def test_enqueue_new_removes_a_job_the_broker_does_not_take(db, monkeypatch):
    from server.jobs import lifecycle
    from server.core.errors import Unavailable
    from server.core.models import Job
    from server.core.settings import reset_settings_cache

    session, settings = db
    job_id = _job(session)
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    monkeypatch.setenv("LASST_BROKER_URL", f"redis://127.0.0.1:{port}/0")
    reset_settings_cache()
    with pytest.raises(Unavailable, match="broker"):
        lifecycle.enqueue_new(session, job_id)
    assert session.get(Job, job_id) is None


def test_only_the_lifecycle_writes_a_job_status():
    """No ``Job(status=...)`` or ``.values(status=...)`` outside ``server/jobs/lifecycle.py``."""
    import ast
    from pathlib import Path

    repo = Path(__file__).resolve().parents[2]
    writers = []
    for top in ("server", "worker", "study_app"):
        for path in (repo / top).rglob("*.py"):
            for node in ast.walk(ast.parse(path.read_text(encoding="utf-8"))):
                if not isinstance(node, ast.Call):
                    continue
                name = getattr(node.func, "attr", getattr(node.func, "id", ""))
                if name in ("values", "Job") and any(k.arg == "status" for k in node.keywords):
                    writers.append(f"{path.relative_to(repo)}:{node.lineno}")
    assert writers and all(w.startswith("server/jobs/lifecycle.py:") for w in writers), writers
