"""`/experiments` on PostgreSQL + Redis without a worker: every bad input of the request is one
422 sentence and creates nothing; a good one expands into queued jobs recorded with run,
variant and seed; Idempotency-Key; cancel through the lifecycle; a study made from an unfinished
experiment; the tables before any job finished."""
from __future__ import annotations

import pytest

from experiment_rooms import OPTIONS, RUN_PROMPTS, write_rooms


@pytest.fixture(scope="module")
def scenes(pg_service, tmp_path_factory):
    rooms = write_rooms(tmp_path_factory.mktemp("rooms"))
    ids = {}
    for name, files in rooms.items():
        upload = {role: (files[role].name, files[role].read_bytes())
                  for role in ("mesh", "labels", "predicted_labels") if role in files}
        r = pg_service.client.post("/scenes", data={"dataset": files["dataset"], "name": name},
                                   files=upload)
        assert r.status_code == 201, r.text
        ids[name] = r.json()["id"]
    return ids


def body_for(scenes, **kw):
    body = {"name": "three rooms", "iterations": 2, "options": dict(OPTIONS),
            "runs": [{"scene_id": scenes[n], "prompts": p} for n, p in RUN_PROMPTS.items()]}
    body.update(kw)
    return body


def counts(service):
    return {t: service.count_rows(t) for t in ("experiments", "experiment_jobs", "jobs")}


def test_bad_input_is_one_sentence_and_creates_nothing(pg_service, scenes):
    runs = body_for(scenes)["runs"]
    cases = {
        "unknown scene": (dict(runs=[{"scene_id": "nope", "prompts": {"floor": "x"}}]),
                          "run 0: unknown scene 'nope'"),
        "absent category": (dict(runs=[{"scene_id": scenes["b"], "prompts": {"toilet": "gold"}}]),
                            "category 'toilet' (33) is not in the scene"),
        "unknown variant key": (dict(variants={"base": {}, "odd": {"colour": "red"}}),
                                "variant 'odd': unknown setting 'colour'"),
        "unknown variant value": (dict(variants={"base": {}, "odd": {"mask": "perfect"}}),
                                  "mask must be one of gt, predicted, none; got 'perfect'"),
        "no run": (dict(runs=[]), "the experiment has no run"),
        "no variant": (dict(variants={}), "the experiment has no variant"),
        "no seed": (dict(seeds=[]), "the experiment has no seed"),
        "nothing left": (dict(runs=runs[1:], variants={"p": {"mask": "predicted"}}),
                         "the experiment expands to no job"),
        "too many jobs": (dict(seeds=list(range(32))),
                          "the experiment expands to 512 jobs, more than the maximum of 500"),
        "server's setting": (dict(options={"device": "cuda"}),
                             "setting(s) chosen by the server, not by an experiment: device"),
        "too many iterations": (dict(iterations=6000), "iterations must be at most 5000"),
        "style image": (dict(runs=[{"scene_id": scenes["b"], "prompts": {"floor": "image:/x"}}]),
                        "style-image prompts are not accepted"),
    }
    before = counts(pg_service)
    for name, (change, expected) in cases.items():
        r = pg_service.client.post("/experiments", json=body_for(scenes, **change),
                                   headers={"Idempotency-Key": f"bad-{name}"})
        assert r.status_code == 422, (name, r.text)
        detail = r.json()["detail"]
        assert expected in detail, (name, detail)
        assert "\n" not in detail, (name, detail)
    assert counts(pg_service) == before


def test_experiment_expands_into_recorded_jobs_and_cancels(pg_service, scenes):
    c = pg_service.client
    before = counts(pg_service)
    key = {"Idempotency-Key": "experiment-one"}
    r = c.post("/experiments", json=body_for(scenes), headers=key)
    assert r.status_code == 202, r.text
    exp = r.json()
    # 3 runs x 6 variants, less mask=predicted on the two scenes without predicted labels
    assert exp["jobs"] == 16 and exp["reused"] == 0
    assert exp["status"] == "queued" and exp["counts"]["queued"] == 16
    assert exp["remaining_iterations"] == 6 * 2 * 2 + 10 * 1 * 2
    # queued: the time left is the one estimator's, the queue ahead included
    assert exp["eta_seconds"] > 0 and "16 queued" in exp["eta_basis"], exp["eta_basis"]
    assert [(s["run"], s["variant"]) for s in exp["skipped"]] == [(1, "mask=predicted"),
                                                                   (2, "mask=predicted")]
    assert "has no predicted labels" in exp["skipped"][0]["reason"]
    assert {v["variant"]: v["jobs"] for v in exp["variants"]} == {
        "base": 3, "sampling=text2mesh": 3, "mask=none": 3, "mask=predicted": 1,
        "regularization=rgb": 3, "regularization=none": 3}
    after = counts(pg_service)
    assert after["jobs"] - before["jobs"] == 16 and after["experiment_jobs"] - before[
        "experiment_jobs"] == 16 and after["experiments"] - before["experiments"] == 1

    # every cell's job runs the cell's settings on the cell's scene
    for cell in exp["cells"]:
        job = c.get(f"/jobs/{cell['job_id']}").json()
        assert job["status"] == "queued" and job["scene_id"] == cell["scene_id"]
        assert job["settings"]["seed"] == cell["seed"] == 0
        assert job["settings"]["iterations"] == 2
        assert job["settings"]["image_size"] == OPTIONS["image_size"]
        expected = {"base": ("lasst", "gt", "hsv"), "sampling=text2mesh": ("text2mesh", "gt", "hsv"),
                    "mask=none": ("lasst", "none", "hsv"), "mask=predicted": ("lasst", "predicted", "hsv"),
                    "regularization=rgb": ("lasst", "gt", "rgb"),
                    "regularization=none": ("lasst", "gt", "none")}[cell["variant"]]
        assert (job["settings"]["sampling"], job["settings"]["mask"],
                job["settings"]["regularization"]) == expected
        run = list(RUN_PROMPTS)[cell["run"]]
        assert cell["scene_id"] == scenes[run]
        assert list(job["prompts"].values()) == list(RUN_PROMPTS[run].values())

    # the same request again under its key: the same experiment, nothing new
    again = c.post("/experiments", json=body_for(scenes), headers=key)
    assert again.status_code == 202 and again.json()["id"] == exp["id"]
    assert counts(pg_service) == after
    other = c.post("/experiments", json=body_for(scenes, seeds=[3]), headers=key)
    assert other.status_code == 409
    assert exp["id"] in [e["id"] for e in c.get("/experiments").json()["items"]]
    assert c.get("/experiments/no-such-experiment").status_code == 404

    # tables before any job finished: headers only, no picture
    t2 = c.get(f"/experiments/{exp['id']}/table2.csv")
    assert t2.status_code == 200 and t2.text.startswith("variant,regularization,sampling,mask,")
    assert len(t2.text.strip().splitlines()) == 1
    assert c.get(f"/experiments/{exp['id']}/table2.json").json()["rows"] == []
    assert len(c.get(f"/experiments/{exp['id']}/runs.csv").text.strip().splitlines()) == 1
    png = c.get(f"/experiments/{exp['id']}/table2.png")
    assert png.status_code == 409 and "no job of this experiment has succeeded" in png.json()["detail"]

    # a study of an unfinished experiment: its comparisons now, its pairs as jobs succeed
    st = c.post(f"/experiments/{exp['id']}/study", json={"title": "Rooms"})
    assert st.status_code == 201, st.text
    study = st.json()
    assert study["created"] is True and study["title"] == "Rooms"
    assert [x["name"] for x in study["comparisons"]] == [
        "base vs sampling=text2mesh", "base vs mask=none", "base vs mask=predicted",
        "base vs regularization=rgb", "base vs regularization=none"]
    assert study["comparisons"][0]["setting_a"] == {"sampling": "lasst"}
    assert study["comparisons"][0]["setting_b"] == {"sampling": "text2mesh"}
    assert study["pairs"] == []
    st2 = c.post(f"/experiments/{exp['id']}/study")
    assert st2.status_code == 200 and st2.json()["id"] == study["id"]
    assert st2.json()["created"] is False
    assert c.get(f"/experiments/{exp['id']}").json()["study_id"] == study["id"]

    # cancel: every queued job is cancelled through the lifecycle
    r = c.post(f"/experiments/{exp['id']}/cancel")
    assert r.status_code == 202, r.text
    done = r.json()
    assert done["status"] == "cancelled" and done["cancel_requested"] is True
    assert done["counts"]["cancelled"] == 16 and done["remaining_iterations"] == 0
    assert all(c.get(f"/jobs/{cell['job_id']}").json()["status"] == "cancelled"
               for cell in exp["cells"])


def test_broker_unreachable_creates_nothing(pg_service, scenes, tmp_path):
    import httpx

    from lasst_server_testlib import TOKEN, base_env, free_port, start_api, stop_proc

    env = base_env(tmp_path / "data", tmp_path, LASST_DATABASE_URL=pg_service.db_url,
                   LASST_BROKER_URL=f"redis://127.0.0.1:{free_port()}/5", LASST_API_TOKEN=TOKEN,
                   LASST_RECOVER_ON_STARTUP="false")
    proc, url = start_api(env, tmp_path / "api.log")
    try:
        with httpx.Client(base_url=url, headers={"Authorization": f"Bearer {TOKEN}"},
                          timeout=120) as client:
            before = counts(pg_service)
            r = client.post("/experiments", json=body_for(scenes, variants={"base": {}},
                                                          seeds=[7, 8]),
                            headers={"Idempotency-Key": "broker-down"})
            assert r.status_code == 503 and "broker" in r.json()["detail"], r.text
            assert counts(pg_service) == before
    finally:
        stop_proc(proc)


def test_tables_are_computed_once_per_change_of_the_jobs(pg_service, scenes):
    """Table 2 (and runs.csv, table2.json) is computed from the jobs once; asking again gives the
    same tables without re-reading anything, and a change of a job (here: cancelled) computes
    them anew."""
    from sqlalchemy import create_engine
    from sqlalchemy.orm import Session

    from server.core.models import Experiment
    from server.core.storage import LocalStorage
    from server.experiments import tables

    c = pg_service.client
    exp = c.post("/experiments", json=body_for(scenes, name="cached tables")).json()
    engine = create_engine(pg_service.env["LASST_DATABASE_URL"])
    storage = LocalStorage(pg_service.data_dir)
    try:
        with Session(engine) as s:
            row = s.get(Experiment, exp["id"])
            before = tables._CACHE.computed
            first = tables.tables(s, storage, row)
            assert tables.tables(s, storage, row) is first
            assert tables._CACHE.computed == before + 1
            assert first.rows == [] and first.body["failures"] == []
        assert c.post(f"/experiments/{exp['id']}/cancel").status_code == 202
        with Session(engine) as s:
            row = s.get(Experiment, exp["id"])
            again = tables.tables(s, storage, row)
            assert again is not first and tables._CACHE.computed == before + 2
            assert tables.tables(s, storage, row) is again
    finally:
        engine.dispose()
