"""The study ready for a real crowd, through the real app (in process) on PostgreSQL: blindness
audited over a whole group, leases under drop-outs, design checks, statuses, preview,
participants' identity, CSV safety, body caps, enrolment limits, crowd platforms, the new
statistics in ``results``."""
from __future__ import annotations

import csv
import datetime as dt
import html
import io
import json
import re
import shutil
import struct
import threading
import time

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select, update

from study_fixtures import (BLIND_WORDS, COMPARISONS, TOKEN, build_two_comparison_world,
                            flood_consents)
from study_fixtures import make_study as make_study_with

AUTH = {"Authorization": f"Bearer {TOKEN}"}


def admin_client(app):
    return TestClient(app)


def make_study(app, **kw):
    with admin_client(app) as c:
        return make_study_with(c, **kw)


def enrol(c, sid, query: str = "", form: dict | None = None):
    r = c.get(f"/study/{sid}{query}")
    assert r.status_code == 200 and "I agree" in r.text, r.text[:300]
    hidden = {k: html.unescape(v) for k, v in
              re.findall(r'<input type="hidden" name="(\w+)" value="([^"]*)">', r.text)}
    r = c.post(f"/study/{sid}/consent", data={**hidden, **(form or {})}, follow_redirects=False)
    assert r.status_code == 303, r.text[:300]
    return r


def trial_config(c, sid):
    r = c.get(f"/study/{sid}/trial")
    assert r.status_code == 200, r.text[:300]
    m = re.search(r'<script type="application/json" id="trial-config">(.*?)</script>', r.text, re.S)
    return r, (json.loads(m.group(1)) if m else None)


def choose(c, sid, cfg, side="left", ms=1000):
    body = {"trial": cfg["trial"], "side": side}
    if ms is not None:
        body["response_ms"] = ms
    return c.post(f"/study/{sid}/choice", json=body)


def glb_json_chunk(data: bytes) -> bytes:
    magic, version, total = struct.unpack_from("<III", data, 0)
    assert magic == 0x46546C67 and version == 2 and total == len(data)
    jlen, jtype = struct.unpack_from("<II", data, 12)
    assert jtype == 0x4E4F534A
    return data[20:20 + jlen]


# --- 1. blindness -------------------------------------------------------------------------------
def test_blindness_audit_of_a_whole_group(world, app, session):
    from study_app.models import Asset, Pair

    build_two_comparison_world(world, n_scenes=1, prompt_sets=4)   # 8 pairs, one room
    st = make_study(app, group_size=8, groups_per_participant=1, catch_trials=2)
    sid = st["id"]
    c = TestClient(app)
    enrol(c, sid)
    html, urls, sizes, headers, rooms = [], [], [], [], set()
    while True:
        r, cfg = trial_config(c, sid)
        if "completion code" in r.text:
            break
        html.append(r.text)
        rooms.add(cfg["room"])
        trial_urls = [cfg["colors"][k] for k in ("left", "right")]
        urls += trial_urls
        for url in trial_urls:
            a = c.get(url, headers={"Accept-Encoding": "gzip, deflate, br"})
            assert a.status_code == 200
            # Sent as is: no compression whose ratio follows the colours, no validators.
            assert a.headers.get("content-encoding", "identity") == "identity"
            assert not {"etag", "last-modified"} & set(a.headers)
            headers.append(tuple(sorted((k, v) for k, v in a.headers.items()
                                        if k not in ("date",))))
            sizes.append(len(a.content))
        assert choose(c, sid, cfg).status_code == 201
    # 4 contexts of one room: 4 regular trials (no result twice) and 2 catch trials.
    assert len(html) == 6
    # One room, fetched under one name for all of its trials; one JSON chunk.
    assert len(rooms) == 1
    room = c.get(next(iter(rooms)))
    chunks = [glb_json_chunk(room.content)]
    # Every colour name is unique to this participant and trial, catch trials included.
    assert len(urls) == len(set(urls)) == 12
    page_text = "\n".join(html)
    for url in urls:
        assert page_text.count(url.rsplit("/", 1)[1].removesuffix(".bin")) == 1, url
    # The names behind the scenes (per job and per scene) never reach the participant, nor ids.
    internal = set(session.scalars(select(Asset.token).where(Asset.study_id == sid)).all())
    pair_rows = session.scalars(select(Pair).where(Pair.study_id == sid)).all()
    job_ids = {p.job_a_id for p in pair_rows} | {p.job_b_id for p in pair_rows}
    for secret in internal | job_ids:
        assert secret not in page_text and all(secret not in u for u in urls)
    assert len(set(sizes)) == 1 and len(set(headers)) == 1
    for chunk in chunks:
        doc = json.loads(chunk)
        assert set(doc) == {"asset", "scene", "scenes", "nodes", "meshes", "buffers",
                            "bufferViews", "accessors"}
        assert not re.search(r"\b(" + "|".join(BLIND_WORDS) + r")\b", chunk.decode(), re.I)
    for word in BLIND_WORDS:
        assert not re.search(rf"\b{re.escape(word)}\b", page_text, re.I), word
    # Another participant cannot fetch this participant's meshes.
    other = TestClient(app)
    enrol(other, sid)
    assert other.get(urls[0]).status_code == 404


# --- 2. leases ----------------------------------------------------------------------------------
def test_leases_keep_judged_counts_balanced_when_half_drop_out(world, app, session):
    from study_app.models import Group, Participant, Pair

    build_two_comparison_world(world, n_scenes=4, prompt_sets=4)   # 16 pairs of the first
    st = make_study(app, group_size=8, groups_per_participant=1, comparisons=[COMPARISONS[0]])
    sid = st["id"]
    assert st["lease_minutes"] == 60

    def age_unfinished_groups():
        # An hour and more passes: every group handed out so far is past its lease.
        session.execute(update(Group).where(Group.participant_id.in_(
            select(Participant.id).where(Participant.study_id == sid)))
            .values(lease_expires_at=dt.datetime.now(dt.timezone.utc) - dt.timedelta(seconds=1)))
        session.commit()

    for wave in range(20):   # 40 participants, two at a time; one of each two stops after 2
        stays = TestClient(app, client=(f"10.1.{wave}.1", 1))
        leaves = TestClient(app, client=(f"10.1.{wave}.2", 1))
        enrol(stays, sid)
        enrol(leaves, sid)
        trial_config(stays, sid)
        trial_config(leaves, sid)   # both groups are handed out (live) before anyone answers
        for i in range(8):
            _, cfg = trial_config(stays, sid)
            assert choose(stays, sid, cfg).status_code == 201
            if i < 2:
                _, cfg = trial_config(leaves, sid)
                assert choose(leaves, sid, cfg).status_code == 201
        age_unfinished_groups()
    with admin_client(app) as a:
        detail = a.get(f"/studies/{sid}", headers=AUTH).json()
    judged = [p["judged"] for p in detail["pairs"]]
    assert sum(judged) == 20 * 8 + 20 * 2
    assert max(judged) - min(judged) <= 1, judged
    # Handed out far more often than judged: the abandoned trials went back to the pool.
    assigned = sum(session.scalars(select(Pair.assigned_count).where(Pair.study_id == sid)))
    assert assigned == 40 * 8


def test_a_participant_back_after_the_lease_continues_with_a_new_group(world, app, session):
    from study_app.models import Group

    build_two_comparison_world(world, n_scenes=1, prompt_sets=4)   # 8 pairs
    sid = make_study(app, group_size=3, groups_per_participant=2, lease_minutes=5)["id"]
    c = TestClient(app)
    enrol(c, sid)
    _, cfg = trial_config(c, sid)
    assert choose(c, sid, cfg).status_code == 201
    session.execute(update(Group).values(
        lease_expires_at=dt.datetime.now(dt.timezone.utc) - dt.timedelta(seconds=1)))
    session.commit()
    r, cfg = trial_config(c, sid)
    assert cfg is None and "Group 1 of 2 done" in r.text
    r = c.post(f"/study/{sid}/next")
    assert "Trial 1 of 3" in r.text


def test_pages_count_the_groups_the_pairs_allow(world, app):
    build_two_comparison_world(world, n_scenes=1, prompt_sets=3)   # 6 pairs
    sid = make_study(app, group_size=4, groups_per_participant=10)["id"]
    c = TestClient(app)
    enrol(c, sid)
    r, _ = trial_config(c, sid)
    assert "group 1 of 2" in r.text


# --- 3. design checks ---------------------------------------------------------------------------
MASK = {"name": "Mask (gt vs none)", "setting_a": {"mask": "gt"}, "setting_b": {"mask": "none"}}


def test_dry_run_explains_the_design_and_creates_nothing(world, app, session):
    from study_app.models import Pair, Study

    build_two_comparison_world(world, n_scenes=1, prompt_sets=2)   # 2 + 2 pairs
    body = {"name": "Check", "group_size": 30, "groups_per_participant": 10,
            "comparisons": COMPARISONS + [MASK]}
    with admin_client(app) as c:
        r = c.post("/studies?dry_run=true", json=body, headers=AUTH)
        assert r.status_code == 200, r.text
        d = r.json()
        assert c.get("/studies", headers=AUTH).json() == []
        assert c.post("/studies?dry_run=maybe", json=body, headers=AUTH).status_code == 422
    assert session.scalar(select(func.count(Study.id))) == 0
    assert session.scalar(select(func.count(Pair.id))) == 0
    assert d["dry_run"] is True and d["id"] is None
    assert {x["name"]: x["pairs"] for x in d["comparisons"]} == {
        COMPARISONS[0]["name"]: 2, COMPARISONS[1]["name"]: 2, MASK["name"]: 0}
    design = {x["name"]: x for x in d["design"]["comparisons"]}
    unpaired = design[COMPARISONS[0]["name"]]["unpaired_jobs"]
    # The distractors: a base job with seed 7, a text2mesh job with 60 iterations.
    # The distractors (a base job with seed 7, a text2mesh job with 60 iterations) and the jobs
    # of the other comparison (sampling=lasst, regularization=none).
    assert sorted(u["setting"] for u in unpaired) == [
        "iterations", "regularization", "regularization", "seed"], unpaired
    assert any("seed differs" in u["reason"] for u in unpaired)
    warnings = " | ".join(d["design"]["warnings"])
    assert "need 300 pairs but the study has 4" in warnings
    assert f"{MASK['name']!r} has no pair while others have some" in warnings


def test_identical_meshes_excluded_and_refresh_adds_no_second_pair(world, app, session):
    sc = world.scene(seed=0)
    p = {"floor": "a wooden floor"}
    a = world.job(sc, p, sampling="lasst")
    b = world.job(sc, p, sampling="text2mesh")
    # A second context whose two results are the same bytes.
    p2 = {"wall": "red brick wall"}
    a2 = world.job(sc, p2, sampling="lasst")
    b2 = world.job(sc, p2, sampling="text2mesh")
    data = world.data_dir
    shutil.copyfile(data / a2.result_dir / "scene.obj", data / b2.result_dir / "scene.obj")
    st = make_study(app, comparisons=[COMPARISONS[0]])
    sid = st["id"]
    assert [(x["job_a"], x["job_b"]) for x in st["pairs"]] == [(a.id, b.id)]
    ident = st["design"]["comparisons"][0]["identical_meshes"]
    assert ident == [{"job_a": a2.id, "job_b": b2.id, "scene": sc.id}]
    assert any("both meshes are identical" in w for w in st["design"]["warnings"])
    # A re-run of side B finishes later: the context already has its pair, refresh adds none.
    world.job(sc, p, sampling="text2mesh")
    with admin_client(app) as c:
        r = c.post(f"/studies/{sid}/pairs/refresh", headers=AUTH).json()
    assert r["pairs_added"] == {COMPARISONS[0]["name"]: 0} and len(r["pairs"]) == 1
    # A new context still pairs.
    world.job(sc, {"sofa": "a green sofa"}, sampling="lasst")
    world.job(sc, {"sofa": "a green sofa"}, sampling="text2mesh")
    with admin_client(app) as c:
        r = c.post(f"/studies/{sid}/pairs/refresh", headers=AUTH).json()
    assert r["pairs_added"] == {COMPARISONS[0]["name"]: 1} and len(r["pairs"]) == 2


def test_status_pause_close_and_delete(world, app, session):
    from study_app.models import Asset, Pair, Study

    build_two_comparison_world(world, n_scenes=1, prompt_sets=2)
    sid = make_study(app, group_size=2)["id"]
    a = admin_client(app)
    c = TestClient(app)
    enrol(c, sid)
    _, cfg = trial_config(c, sid)
    assert a.patch(f"/studies/{sid}", json={"status": "paused"}, headers=AUTH).json()["status"] == "paused"
    assert c.get(f"/study/{sid}/trial", headers={"Accept": "text/html"}).status_code == 503
    newcomer = TestClient(app)
    r = newcomer.get(f"/study/{sid}", headers={"Accept": "text/html"})
    assert r.status_code == 503 and "paused" in r.text
    assert newcomer.post(f"/study/{sid}/consent", data={}).status_code == 503
    assert a.patch(f"/studies/{sid}", json={"status": "open"}, headers=AUTH).status_code == 200
    assert choose(c, sid, cfg).status_code == 201
    assert a.patch(f"/studies/{sid}", json={"status": "nope"}, headers=AUTH).status_code == 422
    assert a.patch(f"/studies/{sid}", json={"status": "closed"}, headers=AUTH).status_code == 200
    assert c.post(f"/study/{sid}/choice", json={"trial": cfg["trial"], "side": "left"}).status_code == 410
    assert a.patch(f"/studies/{sid}", json={"status": "open"}, headers=AUTH).status_code == 409
    assert a.patch(f"/studies/{sid}", json={"status": "open"}).status_code == 401
    # A study with choices is not deleted; one without is, with its rows and cached meshes.
    r = a.delete(f"/studies/{sid}", headers=AUTH)
    assert r.status_code == 409 and "close" in r.json()["detail"]
    sid2 = make_study(app, group_size=2)["id"]
    v = TestClient(app)
    enrol(v, sid2)
    _, cfg = trial_config(v, sid2)
    assert v.get(cfg["room"]).status_code == 200
    cache = list((world.data_dir / "study_cache").glob("*.glb.gz"))
    tokens = set(session.scalars(select(Asset.token).where(Asset.study_id == sid2)).all())
    assert any(p.name.split(".")[0] in tokens for p in cache)
    assert a.delete(f"/studies/{sid2}", headers=AUTH).status_code == 204
    assert a.get(f"/studies/{sid2}", headers=AUTH).status_code == 404
    session.expire_all()
    assert session.get(Study, sid2) is None
    assert session.scalar(select(func.count(Pair.id)).where(Pair.study_id == sid2)) == 0
    assert not any((world.data_dir / "study_cache" / f"{t}.glb.gz").exists() for t in tokens)
    assert a.delete(f"/studies/{sid2}", headers=AUTH).status_code == 404


def test_preview_walks_the_pages_and_records_nothing(world, app, session):
    from study_app.models import Pair

    build_two_comparison_world(world, n_scenes=1, prompt_sets=2)   # 4 pairs
    st = make_study(app, group_size=2, groups_per_participant=1, completion_url="https://x.test/done")
    sid = st["id"]
    assert st["preview_url"] == f"/study/{sid}?preview=1"
    assert TestClient(app).get(f"/study/{sid}?preview=1&token=wrong",
                               follow_redirects=False).status_code == 404
    p = TestClient(app)
    r = p.get(f"/study/{sid}?preview=1", headers=AUTH, follow_redirects=False)
    assert r.status_code == 303 and p.cookies.get("participant")
    for _ in range(2):
        r, cfg = trial_config(p, sid)
        assert "Preview" in r.text
        assert p.get(cfg["room"]).status_code == 200
        assert choose(p, sid, cfg).status_code == 201
    r = p.get(f"/study/{sid}/trial", follow_redirects=False)
    assert r.status_code == 200 and "completion code" in r.text   # no redirect to the platform
    with admin_client(app) as a:
        d = a.get(f"/studies/{sid}", headers=AUTH).json()
        assert d["choices"] == 0 and d["participants"] == []
        assert all(x["judged"] == 0 for x in d["pairs"])
        res = a.get(f"/studies/{sid}/results", headers=AUTH).json()
        assert all(cell["n"] == 0 for row in res["table"] for cell in row["cells"].values())
        assert a.get(f"/studies/{sid}/choices.csv", headers=AUTH).text.count("\n") == 1
        assert a.get(f"/studies/{sid}/participants.csv", headers=AUTH).text.count("\n") == 1
    assert sum(session.scalars(select(Pair.assigned_count).where(Pair.study_id == sid))) == 0
    # A real participant still gets the least-judged pairs as if no preview had happened.
    c = TestClient(app)
    enrol(c, sid)
    assert trial_config(c, sid)[1] is not None


# --- 4. participants, CSV safety, body caps -----------------------------------------------------
def test_exports_neutralise_formulas(world, app):
    sc = world.scene(dataset="scannet", seed=0)
    for prompt in ("=1+1", "@SUM(A1)"):
        world.job(sc, {"floor": prompt}, sampling="lasst")
        world.job(sc, {"floor": prompt}, sampling="text2mesh")
    comps = [{**COMPARISONS[0], "name": "-cmd|' /C calc'!A0"}]
    sid = make_study(app, group_size=2, groups_per_participant=1, comparisons=comps)["id"]
    c = TestClient(app)
    enrol(c, sid, "?pid=" + "%3DHYPERLINK(%22http://x.test%22)")
    for _ in range(2):
        _, cfg = trial_config(c, sid)
        assert choose(c, sid, cfg).status_code == 201
    semicolon = TestClient(app)  # a spreadsheet whose list separator is ';' splits there
    enrol(semicolon, sid, "?pid=" + "p1%3B%3D1%2B2*3")
    _, cfg = trial_config(semicolon, sid)
    assert choose(semicolon, sid, cfg).status_code == 201
    with admin_client(app) as a:
        files = [a.get(f"/studies/{sid}/{name}", headers=AUTH).text
                 for name in ("choices.csv", "results.csv", "participants.csv")]
    cells = [cell for f in files for row in csv.reader(io.StringIO(f)) for cell in row]
    assert not [x for x in cells if x[:1] in ("=", "+", "-", "@", "\t", "\r")]
    assert "'=HYPERLINK(\"http://x.test\")" in cells
    assert {"'=1+1", "'@SUM(A1)"} <= set(cells)
    assert "'-cmd|' /C calc'!A0" in cells
    assert "p1;'=1+2*3" in cells
    for f in files:
        pieces = [cell for row in csv.reader(io.StringIO(f), delimiter=";") for cell in row]
        assert not [x for x in pieces if x.lstrip(" ")[:1] in ("=", "+", "-", "@", "\t", "\r")]


def test_participant_bodies_are_capped_at_64_kb(world, app):
    build_two_comparison_world(world, n_scenes=1, prompt_sets=1)
    sid = make_study(app, group_size=2)["id"]
    c = TestClient(app)
    enrol(c, sid)
    _, cfg = trial_config(c, sid)
    big = json.dumps({"trial": cfg["trial"], "side": "left", "pad": "x" * (65 * 1024)})
    r = c.post(f"/study/{sid}/choice", content=big, headers={"Content-Type": "application/json"})
    assert r.status_code == 413 and "64 KB" in r.json()["detail"]

    def chunks():   # no Content-Length: the stream itself is counted
        for _ in range(70):
            yield b"x" * 1024
    r = c.post(f"/study/{sid}/choice", content=chunks(), headers={"Content-Type": "application/json"})
    assert r.status_code == 413
    r = c.post(f"/study/{sid}/consent", data={"pid": "p" * (70 * 1024)})
    assert r.status_code == 413
    small = json.dumps({"trial": cfg["trial"], "side": "left", "pad": "x" * (60 * 1024)})
    r = c.post(f"/study/{sid}/choice", content=small, headers={"Content-Type": "application/json"})
    assert r.status_code == 422   # read and refused for its content, not its size
    assert choose(c, sid, cfg).status_code == 201


def test_enrolment_flood_creates_at_most_the_limit(world, app, session, monkeypatch):
    from server.core.settings import reset_settings_cache
    from study_app.models import Participant

    build_two_comparison_world(world, n_scenes=1, prompt_sets=1)
    sid = make_study(app)["id"]
    monkeypatch.setenv("LASST_STUDY_ENROL_PER_ADDRESS", "5")
    monkeypatch.setenv("LASST_STUDY_ENROL_PER_STUDY", "8")
    reset_settings_cache()
    try:
        codes = flood_consents(app, sid)
        assert codes[("10.0.0.1", 303)] == 5 and codes[("10.0.0.1", 429)] == 25
        assert codes[("10.0.0.2", 303)] == 3 and codes[("10.0.0.2", 429)] == 7   # the study's 8
        session.expire_all()
        assert session.scalar(select(func.count(Participant.id))
                              .where(Participant.study_id == sid)) == 8
        r = TestClient(app, client=("10.0.0.3", 1)).post(f"/study/{sid}/consent", data={})
        assert r.status_code == 429 and "try again later" in r.text
    finally:
        monkeypatch.undo()
        reset_settings_cache()


# --- 5. crowd platforms -------------------------------------------------------------------------
def test_prolific_ids_completion_and_durations(world, app, session):
    from study_app.models import Participant, Trial

    build_two_comparison_world(world, n_scenes=2, prompt_sets=1)   # 2 pairs of the first
    sid = make_study(app, group_size=2, groups_per_participant=1, platform="prolific",
                     comparisons=[COMPARISONS[0]],
                     completion_url="https://x.test/submissions/complete?cc={code}",
                     return_url="https://x.test/return")["id"]
    c = TestClient(app)
    enrol(c, sid, "?PROLIFIC_PID=P-77&STUDY_ID=S-1&SESSION_ID=X-9")
    p = session.scalar(select(Participant).where(Participant.study_id == sid))
    assert (p.external_id, p.platform_study_id, p.platform_session_id) == ("P-77", "S-1", "X-9")
    # Response time counts from the first showing, across a reload.
    r, cfg = trial_config(c, sid)
    assert cfg["shownMs"] < 300
    time.sleep(0.4)
    r, cfg_again = trial_config(c, sid)
    assert cfg_again["trial"] == cfg["trial"] and cfg_again["shownMs"] >= 400
    assert choose(c, sid, cfg, ms=None).status_code == 201   # no browser time: the server's
    _, cfg = trial_config(c, sid)
    assert choose(c, sid, cfg).status_code == 201
    r = c.get(f"/study/{sid}/trial", follow_redirects=False)
    session.expire_all()
    p = session.get(Participant, p.id)
    assert r.status_code == 303
    assert r.headers["location"] == f"https://x.test/submissions/complete?cc={p.completion_code}"
    with admin_client(app) as a:
        rows = list(csv.DictReader(io.StringIO(a.get(f"/studies/{sid}/choices.csv", headers=AUTH).text)))
        people = list(csv.DictReader(io.StringIO(
            a.get(f"/studies/{sid}/participants.csv", headers=AUTH).text)))
    assert rows[0]["response_ms"] and int(rows[0]["response_ms"]) >= 400
    shown = {t.position: t.first_shown_at for t in session.scalars(select(Trial)).all()}
    assert [dt.datetime.fromisoformat(r_["first_shown_at"]) for r_ in rows] == [shown[1], shown[2]]
    assert {(r_["external_id"], r_["platform_study_id"], r_["platform_session_id"]) for r_ in rows} \
        == {("P-77", "S-1", "X-9")}
    (person,) = people
    assert person["external_id"] == "P-77" and person["finished"] == "1"
    start = dt.datetime.fromisoformat(person["started_at"])
    end = dt.datetime.fromisoformat(person["finished_at"])
    assert float(person["duration_s"]) == pytest.approx((end - start).total_seconds(), abs=1e-3)
    assert float(person["duration_s"]) >= 0.4
    # Refusing consent goes back to the platform.
    r = TestClient(app).post(f"/study/{sid}/decline", follow_redirects=False)
    assert r.status_code == 303 and r.headers["location"] == "https://x.test/return"


def test_mturk_parameters_and_bad_urls(world, app, session):
    from study_app.models import Participant

    build_two_comparison_world(world, n_scenes=1, prompt_sets=1)
    sid = make_study(app, platform="mturk")["id"]
    enrol(TestClient(app), sid, "?workerId=W1&hitId=H1&assignmentId=A1")
    p = session.scalar(select(Participant).where(Participant.study_id == sid))
    assert (p.external_id, p.platform_study_id, p.platform_session_id) == ("W1", "H1", "A1")
    r = TestClient(app).post(f"/study/{sid}/decline")
    assert r.status_code == 200 and "Nothing was recorded" in r.text
    # The worker only previews the HIT: no button to start.
    r = TestClient(app).get(f"/study/{sid}?workerId=W2&assignmentId=ASSIGNMENT_ID_NOT_AVAILABLE")
    assert r.status_code == 200 and "accept the task first" in r.text and 'id="agree"' not in r.text
    with admin_client(app) as a:
        for bad in ({"platform": "crowdflower"}, {"completion_url": "javascript:alert(1)"}):
            r = a.post("/studies", json={"name": "x", "comparisons": COMPARISONS, **bad},
                       headers=AUTH)
            assert r.status_code == 422, bad


# --- 6. analysis --------------------------------------------------------------------------------
def test_results_gain_bootstrap_bradley_terry_and_agreement(world, app):
    build_two_comparison_world(world, n_scenes=2, prompt_sets=2)   # 4 + 4 pairs
    # A group shows each base once: the 8 pairs take two groups of 4.
    sid = make_study(app, group_size=4, groups_per_participant=2)["id"]
    for i in range(6):
        c = TestClient(app)
        enrol(c, sid)
        for group in range(2):
            for _ in range(4):
                r, cfg = trial_config(c, sid)
                assert choose(c, sid, cfg, side="left" if i % 3 else "right").status_code == 201
            if group == 0:
                c.post(f"/study/{sid}/next")
    with admin_client(app) as a:
        res = a.get(f"/studies/{sid}/results", headers=AUTH).json()
        header = a.get(f"/studies/{sid}/results.csv", headers=AUTH).text.splitlines()[0]
    assert header.split(",")[:9] == ["comparison", "setting_a", "setting_b", "scannet_rate_a",
                                     "scannet_n", "scannet_k", "scannet_ci_low",
                                     "scannet_ci_high", "scannet_p_value"]
    assert "boot" not in header
    for row in res["table"]:
        cell = row["cells"]["all"]
        assert cell["n"] == 24
        assert 0 <= cell["boot_ci_low"] <= cell["rate_a"] <= cell["boot_ci_high"] <= 1
    assert res["bootstrap"]["seed"] == 20251214 and res["bootstrap"]["resamples"] == 2000
    again = TestClient(app).get(f"/studies/{sid}/results", headers=AUTH).json()
    assert again["table"] == res["table"] and again["bradley_terry"] == res["bradley_terry"]
    items = {i["setting"]: i for i in res["bradley_terry"]["items"]}
    # Three conditions: the base job is one item shared by both comparisons.
    assert set(items) == {"regularization=hsv; sampling=lasst",
                          "regularization=hsv; sampling=text2mesh",
                          "regularization=none; sampling=lasst"}
    assert sum(i["judged"] for i in items.values()) == 2 * 48
    for i in items.values():
        assert i["ci_low"] <= i["score"] <= i["ci_high"]
    agreement = res["agreement"]
    assert len(agreement["pairs"]) == 8 and all(p["n"] == 6 for p in agreement["pairs"])
    for p in agreement["pairs"]:
        assert p["majority_share"] == max(p["chose_a"], 6 - p["chose_a"]) / 6


def test_concurrent_consents_with_one_new_pid_let_one_in(world, app, session):
    from study_app.models import Participant

    build_two_comparison_world(world, n_scenes=1, prompt_sets=1)
    sid = make_study(app)["id"]
    results = []
    lock = threading.Lock()
    barrier = threading.Barrier(6)

    def consent(i):
        c = TestClient(app, client=(f"10.2.0.{i}", 1))
        barrier.wait()
        r = c.post(f"/study/{sid}/consent", data={"pid": "SAME-PID"}, follow_redirects=False)
        with lock:
            results.append((r.status_code, c.cookies.get("participant")))

    threads = [threading.Thread(target=consent, args=(i,)) for i in range(6)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    entered = [code for status, code in results if status == 303]
    assert len(entered) == 1 and entered[0]
    assert all(status == 200 and code is None for status, code in results if status != 303)
    session.expire_all()
    assert session.scalar(select(func.count(Participant.id))
                          .where(Participant.study_id == sid)) == 1
