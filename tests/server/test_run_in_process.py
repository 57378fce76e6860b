"""The job's body (``server.jobs.run.execute_job``) called in this process, as Celery projects
test a task: the API (in process, on SQLite and the SQLite broker) queues a job, the body runs
it to its final status, the API serves its result; a second call of the body finds nothing to
claim."""
from __future__ import annotations

import pytest
from fastapi.testclient import TestClient

TOKEN = "in-process-token"


@pytest.fixture()
def api(tmp_path, monkeypatch, tiny_clip):
    from server.core.db import dispose_engines
    from server.core.migrate import upgrade_database
    from server.core.settings import reset_settings_cache

    for name, value in {
        "LASST_DATA_DIR": str(tmp_path / "data"),
        "LASST_DATABASE_URL": f"sqlite:///{tmp_path / 'jobs.sqlite3'}",
        "LASST_BROKER_URL": f"sqla+sqlite:///{tmp_path / 'broker.sqlite3'}",
        "LASST_CLIP_MODEL": str(tiny_clip),
        "LASST_API_TOKEN": TOKEN,
        "LASST_DEVICE": "cpu",
        "LASST_THREADS": "1",
        "LASST_PROGRESS_INTERVAL_S": "0.2",
        "LASST_RECOVER_ON_STARTUP": "false",
        "HF_HUB_OFFLINE": "1",
        "TRANSFORMERS_OFFLINE": "1",
    }.items():
        monkeypatch.setenv(name, value)
    reset_settings_cache()
    dispose_engines()
    upgrade_database()
    from server.app import create_app

    with TestClient(create_app(), headers={"Authorization": f"Bearer {TOKEN}"}) as client:
        yield client
    dispose_engines()
    reset_settings_cache()


def test_execute_job_runs_a_queued_job_to_its_result(api, scannet_pair):
    from server.jobs.run import execute_job

    mesh, labels = scannet_pair
    r = api.post("/scenes", data={"dataset": "scannet"}, files={
        "mesh": (mesh.name, mesh.read_bytes(), "application/octet-stream"),
        "labels": (labels.name, labels.read_bytes(), "application/octet-stream")})
    assert r.status_code == 201, r.text
    r = api.post("/jobs", json={"scene_id": r.json()["id"], "prompts": {"floor": "wooden floor"},
                                "iterations": 3})
    assert r.status_code == 202, r.text
    job_id = r.json()["id"]

    assert execute_job(job_id, worker="test:1") == "succeeded"
    job = api.get(f"/jobs/{job_id}").json()
    assert job["status"] == "succeeded" and job["attempts"] == 1
    assert job["progress"]["iteration"] == 3 and job["progress"]["category_name"] == "floor"
    assert job["clip_score"] is not None
    assert api.get(f"/jobs/{job_id}/result.obj").content.startswith(b"# lasst OBJ: 1514 vertices")
    losses = api.get(f"/jobs/{job_id}/losses").json()
    assert losses["categories"][0]["iterations"][-1] == 3
    # A second delivery of the same message finds a finished job: nothing runs again.
    assert execute_job(job_id, worker="test:2") == "skipped"
    assert api.get(f"/jobs/{job_id}").json()["attempts"] == 1


def test_execute_job_records_a_bad_row_as_failed(api, scannet_pair):
    from sqlalchemy import update

    from server.core.db import session_scope
    from server.core.models import Job
    from server.jobs.run import execute_job

    mesh, labels = scannet_pair
    scene = api.post("/scenes", data={"dataset": "scannet"}, files={
        "mesh": (mesh.name, mesh.read_bytes(), "application/octet-stream"),
        "labels": (labels.name, labels.read_bytes(), "application/octet-stream")}).json()
    job_id = api.post("/jobs", json={"scene_id": scene["id"], "prompts": {"floor": "wooden"},
                                     "iterations": 3}).json()["id"]
    with session_scope() as session:
        session.execute(update(Job).where(Job.id == job_id).values(
            settings={"iterations": 3, "mask": "nonsense"}))
        session.commit()
    assert execute_job(job_id, worker="test:1") == "failed"
    job = api.get(f"/jobs/{job_id}").json()
    assert job["status"] == "failed" and "mask" in job["error"]


# --- the job's path: which modules outside lasst/ it crosses --------------------------------
class _ModuleTrace:
    """The repository's modules outside ``lasst/`` whose functions run while it is active, in
    this thread and in the threads started meanwhile (the request's thread pool, the monitor)."""

    def __init__(self) -> None:
        from pathlib import Path

        self.repo = Path(__file__).resolve().parents[2]
        self.modules: dict[str, int] = {}
        #: (caller's module, called module) -> calls, in the thread that entered the trace
        self.entries: dict[tuple[str, str], int] = {}
        self._thread = None
        self._names: dict[str, str | None] = {}

    def _module(self, filename: str) -> str | None:
        from pathlib import Path

        if filename not in self._names:
            name = None
            try:
                parts = list(Path(filename).resolve().relative_to(self.repo).with_suffix("").parts)
            except ValueError:
                parts = []
            if parts and parts[0] in ("server", "worker"):
                name = ".".join(parts[:-1] if parts[-1] == "__init__" else parts)
            self._names[filename] = name
        return self._names[filename]

    def __call__(self, frame, event, arg) -> None:
        if event == "call":
            name = self._module(frame.f_code.co_filename)
            if name is not None:
                self.modules[name] = self.modules.get(name, 0) + 1
                import threading

                caller = frame.f_back and self._module(frame.f_back.f_code.co_filename)
                if caller and caller != name and threading.get_ident() == self._thread:
                    self.entries[caller, name] = self.entries.get((caller, name), 0) + 1

    def __enter__(self) -> "_ModuleTrace":
        import sys
        import threading

        self._thread = threading.get_ident()
        sys.setprofile(self)
        threading.setprofile(self)
        return self

    def __exit__(self, *exc) -> None:
        import sys
        import threading

        sys.setprofile(None)
        threading.setprofile(None)


def _declared_job_path() -> list[str]:
    """The modules docs/architecture.md lists as a job's path (its ``job-path`` block)."""
    import re
    from pathlib import Path

    text = (Path(__file__).resolve().parents[2] / "docs" / "architecture.md").read_text()
    block = re.search(r"<!-- job-path -->\n```\n(.*?)```", text, re.S)
    if block is None:
        raise ValueError("docs/architecture.md has no job-path block")
    return [line.split()[0] for line in block.group(1).splitlines() if line.strip()]


#: Modules every path uses for values and types rather than as a step: the database session,
#: the process's settings, the tables and row views, the error classes and their JSON answers,
#: text checks, the app's middleware and access guard's helpers. A job's path is what is left.
PLUMBING = frozenset({
    "server.core.db", "server.core.settings", "server.core.models", "server.core.schemas",
    "server.core.errors", "server.core.http", "server.core.text", "server.core.headers",
    "server.core.auth", "server.core.throttle", "server.app", "server.jobs.schemas",
    "server.core.storage_open", "server.core.request_guards", "worker.app",
})


def test_a_jobs_path_crosses_the_modules_the_architecture_lists(api, scannet_pair):
    """POST /jobs, the task run in this process, GET the result: the modules outside lasst/
    that run, less the plumbing, are the list docs/architecture.md states (at most 12)."""
    import asyncio

    import httpx

    from worker.tasks import run_job

    mesh, labels = scannet_pair
    scene = api.post("/scenes", data={"dataset": "scannet"}, files={
        "mesh": (mesh.name, mesh.read_bytes(), "application/octet-stream"),
        "labels": (labels.name, labels.read_bytes(), "application/octet-stream")}).json()

    async def call(method: str, url: str, **kwargs):
        transport = httpx.ASGITransport(app=api.app)
        async with httpx.AsyncClient(transport=transport, base_url="http://test",
                                     headers={"Authorization": f"Bearer {TOKEN}"}) as client:
            return await client.request(method, url, **kwargs)

    with _ModuleTrace() as trace:
        r = asyncio.run(call("POST", "/jobs", json={
            "scene_id": scene["id"], "prompts": {"floor": "wooden floor"}, "iterations": 2}))
        assert r.status_code == 202, r.text
        assert run_job(r.json()["id"]) == "succeeded"
        result = asyncio.run(call("GET", f"/jobs/{r.json()['id']}/result.obj"))
        assert result.status_code == 200 and result.content.startswith(b"# lasst OBJ")
    crossed = sorted(set(trace.modules) - PLUMBING)
    declared = _declared_job_path()
    assert crossed == sorted(declared), (crossed, declared)
    assert len(declared) <= 12, declared
    # The run's body enters the state machine twice: lifecycle.start (claim, clean, adopt) and
    # lifecycle.finish (the final status); its heartbeats are the monitor thread's, on a clock.
    assert trace.entries[("server.jobs.run", "server.jobs.lifecycle")] == 2, trace.entries
