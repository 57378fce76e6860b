"""The study toolbox through the real FastAPI app (in process), on PostgreSQL."""
from __future__ import annotations

import csv
import io
import re
import threading
from collections import Counter

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import func, select

from study_fixtures import payload_urls
from study_fixtures import (BLIND_WORDS, COMPARISONS, TOKEN, build_two_comparison_world,
                            make_study)

AUTH = {"Authorization": f"Bearer {TOKEN}"}
CHOICE_COLUMNS = ["participant", "group", "trial", "comparison", "scene", "dataset", "prompt",
                  "left_setting", "right_setting", "chosen_setting", "chose_a", "response_ms",
                  "created_at"]


@pytest.fixture
def client(app):
    with TestClient(app) as c:
        yield c


def new_client(app):
    return TestClient(app)


def enrol(c, study_id, pid=None):
    r = c.get(f"/study/{study_id}" + (f"?pid={pid}" if pid else ""))
    assert r.status_code == 200 and "I agree" in r.text
    r = c.post(f"/study/{study_id}/consent", data={"pid": pid or ""}, follow_redirects=False)
    assert r.status_code == 303
    return r


def trial_config(c, study_id):
    r = c.get(f"/study/{study_id}/trial")
    assert r.status_code == 200, r.text
    m = re.search(r'<script type="application/json" id="trial-config">(.*?)</script>', r.text, re.S)
    if m is None:
        return r, None
    import json
    return r, json.loads(m.group(1))


def choose(c, study_id, cfg, side="left", ms=1234):
    return c.post(f"/study/{study_id}/choice",
                  json={"trial": cfg["trial"], "side": side, "response_ms": ms})


# --- admin ----------------------------------------------------------------------------------------
def test_pairs_found_and_distractors_excluded(world, client):
    build_two_comparison_world(world)
    st = make_study(client)
    comps = {c["name"]: c["pairs"] for c in st["comparisons"]}
    assert comps == {"Sampling (LASST vs Text2Mesh)": 16, "Regularisation (HSV vs none)": 16}
    assert len(st["pairs"]) == 32
    assert {p["dataset"] for p in st["pairs"]} == {"scannet", "scenenn"}
    r = client.get(f"/studies/{st['id']}", headers=AUTH)
    assert r.status_code == 200 and r.json()["choices"] == 0
    assert client.get("/studies", headers=AUTH).json()[0]["id"] == st["id"]


def test_pairs_use_latest_rerun_and_refresh(world, client, session):
    sc = world.scene("scannet", 0)
    p = {"floor": "a wooden floor"}
    world.job(sc, p, sampling="lasst")
    b = world.job(sc, p, sampling="text2mesh")
    st = make_study(client, comparisons=[COMPARISONS[0]])
    assert len(st["pairs"]) == 1 and st["pairs"][0]["job_b"] == b.id
    # A new prompt set finishes later: refresh adds its pair, keeps the old one.
    p2 = {"wall": "green wall"}
    world.job(sc, p2, sampling="lasst")
    world.job(sc, p2, sampling="text2mesh")
    r = client.post(f"/studies/{st['id']}/pairs/refresh", headers=AUTH)
    assert r.status_code == 200 and r.json()["pairs_added"] == {COMPARISONS[0]["name"]: 1}
    assert len(r.json()["pairs"]) == 2


@pytest.mark.parametrize("body,fragment", [
    ({"comparisons": []}, "comparisons"),
    ({"group_size": 0}, "group_size"),
    ({"name": ""}, "name"),
    ({"comparisons": [{"name": "x", "setting_a": {"sampling": "lasst"},
                       "setting_b": {"mask": "gt"}}]}, "same keys"),
    ({"comparisons": [{"name": "x", "setting_a": {"sampling": "lasst"},
                       "setting_b": {"sampling": "lasst"}}]}, "identical"),
    ({"comparisons": [{"name": "x", "setting_a": {"sampling": "lasst"},
                       "setting_b": {"sampling": "sideways"}}]}, "setting_b"),
    ({"comparisons": [{"name": "x", "setting_a": {"colour": 1}, "setting_b": {"colour": 2}}]},
     "unknown"),
    ({"comparisons": [{"name": "x", "setting_a": {"device": "cpu"},
                       "setting_b": {"device": "cuda"}}]}, "server"),
    ({"comparisons": [COMPARISONS[0], COMPARISONS[0]]}, "unique"),
    ({"exclusion": {"enabled": True, "max_catch_failure_rate": 2}}, "max_catch_failure_rate"),
    ({"surprise": 1}, "surprise"),
])
def test_bad_study_input_is_422_json(world, client, body, fragment):
    full = {"name": "s", "comparisons": COMPARISONS, **body}
    r = client.post("/studies", json=full, headers=AUTH)
    assert r.status_code == 422, r.text
    assert fragment in r.json()["detail"]


def test_no_pairs_is_422_unless_allowed(world, client):
    r = client.post("/studies", json={"name": "s", "comparisons": COMPARISONS}, headers=AUTH)
    assert r.status_code == 422 and "no pairs" in r.json()["detail"]
    r = client.post("/studies", json={"name": "s", "comparisons": COMPARISONS,
                                      "allow_empty": True}, headers=AUTH)
    assert r.status_code == 201
    # A participant of an empty study is told to come back, and is not marked finished.
    sid = r.json()["id"]
    enrol(client, sid)
    page = client.get(f"/study/{sid}/trial")
    assert page.status_code == 503 and "no rooms to compare yet" in page.text
    assert client.get(f"/studies/{sid}", headers=AUTH).json()["participants"][0]["finished"] is False
    # Unknown study: an HTML page for browsers, JSON otherwise.
    html = client.get("/study/0000", headers={"Accept": "text/html"})
    assert html.status_code == 404 and "<html" in html.text and "no such study" in html.text
    assert client.get("/study/0000").json() == {"detail": "no such study"}


def test_admin_needs_token(world, client):
    build_two_comparison_world(world, n_scenes=1, prompt_sets=1)
    st = make_study(client)
    for method, path in [("post", "/studies"), ("get", "/studies"), ("get", f"/studies/{st['id']}"),
                         ("get", f"/studies/{st['id']}/results"),
                         ("get", f"/studies/{st['id']}/results.csv"),
                         ("get", f"/studies/{st['id']}/choices.csv"),
                         ("post", f"/studies/{st['id']}/pairs/refresh")]:
        r = getattr(client, method)(path, headers={"Authorization": "Bearer wrong"})
        assert r.status_code == 401, path
        assert "token" in r.json()["detail"]
    assert client.get("/studies/nope", headers=AUTH).status_code == 404
    assert client.get(f"/studies/{st['id']}/results?exclude=maybe", headers=AUTH).status_code == 422


# --- participants ---------------------------------------------------------------------------------
def test_participant_flow_resume_and_end(world, app):
    build_two_comparison_world(world, n_scenes=2, prompt_sets=3)   # 6 pairs of the first
    with TestClient(app) as admin:
        st = make_study(admin, group_size=4, groups_per_participant=2,
                        comparisons=[COMPARISONS[0]])
    sid = st["id"]
    c = new_client(app)
    r = c.get(f"/study/{sid}/trial", follow_redirects=False)
    assert r.status_code == 303 and r.headers["location"] == f"/study/{sid}"
    enrol(c, sid, pid="EXT-1")
    code = c.cookies.get("participant")
    seen_tokens = []
    r, cfg = trial_config(c, sid)
    assert "Trial 1 of 4" in r.text and "group 1 of 2" in r.text
    for i in range(4):
        r, cfg = trial_config(c, sid)
        assert f"Trial {i + 1} of 4" in r.text
        seen_tokens.append(cfg["trial"])
        assert choose(c, sid, cfg, "left" if i % 2 else "right").status_code == 201
    r, cfg = trial_config(c, sid)
    assert cfg is None and "Group 1 of 2 done" in r.text
    # Another day, another browser: the same external id alone is asked for the code ...
    c2 = new_client(app)
    r = c2.get(f"/study/{sid}?pid=EXT-1", follow_redirects=False)
    assert r.status_code == 200 and "enter the\n     participant code" in r.text
    assert c2.cookies.get("participant") is None
    r = c2.post(f"/study/{sid}/consent", data={"pid": "EXT-1"}, follow_redirects=False)
    assert r.status_code == 200 and c2.cookies.get("participant") is None
    assert c2.get(f"/study/{sid}/trial", follow_redirects=False).status_code == 303
    # ... a wrong code with it is refused, the right one resumes at the break.
    r = c2.post(f"/study/{sid}/resume", data={"code": "AAAAA-AAAAA", "pid": "EXT-1"})
    assert r.status_code == 404 and c2.cookies.get("participant") is None
    r = c2.post(f"/study/{sid}/resume", data={"code": code, "pid": "EXT-1"},
                follow_redirects=False)
    assert r.status_code == 303
    # The same browser coming back with its pid goes straight on.
    assert c2.get(f"/study/{sid}?pid=EXT-1", follow_redirects=False).status_code == 303
    r = c2.get(f"/study/{sid}/trial")
    assert "Group 1 of 2 done" in r.text
    r = c2.post(f"/study/{sid}/next", follow_redirects=True)
    assert "Trial 1 of 2" in r.text  # 6 pairs: the second group gets the 2 left
    # A third browser with the typed code resumes at the same open trial.
    c3 = new_client(app)
    assert c3.post(f"/study/{sid}/resume", data={"code": code.lower().replace("-", " ")},
                   follow_redirects=False).status_code == 303
    _, cfg3 = trial_config(c3, sid)
    _, cfg2 = trial_config(c2, sid)
    assert cfg3["trial"] == cfg2["trial"]
    assert cfg3["trial"] not in seen_tokens
    for _ in range(2):
        _, cfg = trial_config(c3, sid)
        assert choose(c3, sid, cfg).status_code == 201
    r = c3.get(f"/study/{sid}/trial")
    assert "completion code" in r.text
    # Bad code: an explicit message.
    r = new_client(app).post(f"/study/{sid}/resume", data={"code": "nope"})
    assert r.status_code == 404 and "We do not know this participant code" in r.text
    assert new_client(app).get("/study/unknown-study").status_code == 404


def test_choice_idempotent_and_private(world, app, session):
    from study_app.models import Choice

    build_two_comparison_world(world, n_scenes=2, prompt_sets=2)
    with TestClient(app) as admin:
        st = make_study(admin, group_size=4, comparisons=[COMPARISONS[0]])
    sid = st["id"]
    a, b = new_client(app), new_client(app)
    enrol(a, sid)
    enrol(b, sid)
    _, cfg_a = trial_config(a, sid)
    _, cfg_b = trial_config(b, sid)
    # Double click / resubmit: stored once, the first answer stands.
    r1 = choose(a, sid, cfg_a, "left")
    r2 = choose(a, sid, cfg_a, "right")
    assert (r1.status_code, r2.status_code) == (201, 200)
    assert r2.json()["duplicate"] is True and r2.json()["side"] == "left"
    # B cannot answer A's trial; no cookie at all is 403.
    assert choose(b, sid, cfg_a).status_code == 404
    assert choose(new_client(app), sid, cfg_b).status_code == 403
    assert b.post(f"/study/{sid}/choice", json={"trial": cfg_b["trial"], "side": "up"}).status_code == 422
    assert b.post(f"/study/{sid}/choice", json={"trial": cfg_b["trial"], "side": "left",
                                                "response_ms": -5}).status_code == 422
    # Concurrent duplicate posts of B's trial: exactly one row.
    codes = []
    def post():
        codes.append(choose(b, sid, cfg_b, "right").status_code)
    threads = [threading.Thread(target=post) for _ in range(6)]
    [t.start() for t in threads]
    [t.join() for t in threads]
    assert sorted(codes) == [200] * 5 + [201]
    session.expire_all()
    assert session.scalar(select(func.count()).select_from(Choice)) == 2
    # Assets need the participant's cookie.
    url = cfg_b["colors"]["left"]
    assert new_client(app).get(url).status_code == 404
    r = b.get(url, headers={"Accept-Encoding": "gzip"})
    assert r.status_code == 200 and len(r.content) > 0 and len(r.content) % 3 == 0
    assert new_client(app).get(cfg_b["room"]).status_code == 404
    assert b.get(cfg_b["room"]).content[:4] == b"glTF"


def test_concurrent_participants_get_own_balanced_trials(world, app, session):
    from study_app.models import Group, Pair, Trial

    build_two_comparison_world(world, n_scenes=4, prompt_sets=3)  # 12 pairs of the first
    with TestClient(app) as admin:
        st = make_study(admin, group_size=5, groups_per_participant=1,
                        comparisons=[COMPARISONS[0]])
    sid = st["id"]
    results = {}
    errors = []

    def participant(i):
        try:
            c = new_client(app)
            enrol(c, sid)
            tokens = []
            for _ in range(5):
                _, cfg = trial_config(c, sid)
                tokens.append(cfg["trial"])
                assert choose(c, sid, cfg).status_code == 201
            results[i] = (c.cookies.get("participant"), tokens)
        except Exception as exc:  # noqa: BLE001
            errors.append(exc)

    threads = [threading.Thread(target=participant, args=(i,)) for i in range(12)]
    [t.start() for t in threads]
    [t.join() for t in threads]
    assert not errors, errors
    all_tokens = [t for _, toks in results.values() for t in toks]
    assert len(all_tokens) == len(set(all_tokens)) == 60
    session.expire_all()
    # Every trial belongs to the participant of its group; no pair twice for one participant.
    for tr, gr in session.execute(select(Trial, Group).join(Group, Trial.group_id == Group.id)):
        assert tr.participant_id == gr.participant_id
    per = Counter(session.execute(select(Trial.participant_id, Trial.pair_id)).all())
    assert max(per.values()) == 1
    counts = [c for (c,) in session.execute(select(Pair.assigned_count).where(Pair.study_id == sid))]
    assert sum(counts) == 60 and max(counts) - min(counts) <= 1


def test_trial_page_is_blind(world, app):
    build_two_comparison_world(world, n_scenes=2, prompt_sets=2)
    with TestClient(app) as admin:
        st = make_study(admin, group_size=4, title="Room style study",
                        comparisons=[COMPARISONS[0]])
    sid = st["id"]
    c = new_client(app)
    enrol(c, sid)
    pages = [c.get(f"/study/{sid}").text]
    for _ in range(4):
        r, cfg = trial_config(c, sid)
        pages.append(r.text)
        pages.append(" ".join(payload_urls(cfg)))
        for url in payload_urls(cfg):
            asset = c.get(url)
            assert asset.status_code == 200
            assert "content-disposition" not in asset.headers
        choose(c, sid, cfg)
    pages.append(c.get("/study/static/viewer.js").text)
    pages.append(c.get("/study/static/trial.js").text)
    pages.append(c.get("/study/static/study.css").text)
    text_all = "\n".join(pages)
    for word in BLIND_WORDS:
        assert not re.search(rf"\b{re.escape(word)}\b", text_all, re.I), word
    # Cookie value and names are as opaque.
    assert not any(w in c.cookies.get("participant").lower() for w in ("lasst", "hsv", "rgb"))


def test_csv_columns_and_results_match_choices(world, app):
    build_two_comparison_world(world, n_scenes=4, prompt_sets=2)  # 16 pairs, 8 contexts
    with TestClient(app) as admin:
        st = make_study(admin, group_size=8, groups_per_participant=1, catch_trials=2,
                        exclusion={"enabled": True, "max_catch_failure_rate": 0.4})
        sid = st["id"]
        for i in range(5):
            c = new_client(app)
            enrol(c, sid)
            for j in range(10):
                r, cfg = trial_config(c, sid)
                # Participant 0 always picks the right side: fails about half of the catches.
                choose(c, sid, cfg, "right" if i == 0 or (i + j) % 3 else "left", ms=100 + j)
        text = admin.get(f"/studies/{sid}/choices.csv", headers=AUTH).text
        rows = list(csv.DictReader(io.StringIO(text)))
        header = text.splitlines()[0].split(",")
        assert header[:13] == CHOICE_COLUMNS
        assert len(rows) == 50
        res = admin.get(f"/studies/{sid}/results", headers=AUTH).json()
        res_off = admin.get(f"/studies/{sid}/results?exclude=false", headers=AUTH).json()
        table = list(csv.DictReader(io.StringIO(
            admin.get(f"/studies/{sid}/results.csv", headers=AUTH).text)))
    # Catch rows are marked and left out of the table; exclusion follows the documented rule.
    catches = [r for r in rows if r["is_catch"] == "1"]
    assert len(catches) == 10
    failed = Counter(r["participant"] for r in catches if r["chose_a"] == "0")
    n_catch = Counter(r["participant"] for r in catches)
    expected_excluded = sorted(p for p in n_catch if failed[p] / n_catch[p] > 0.4)
    assert res["exclusion"]["excluded_participants"] == expected_excluded
    assert res_off["exclusion"]["excluded_participants"] == []
    for result, excluded in ((res, set(expected_excluded)), (res_off, set())):
        hand = Counter()
        for r in rows:
            if r["is_catch"] == "1" or r["participant"] in excluded:
                continue
            for col in (r["dataset"], "all"):
                hand[(r["comparison"], col, "n")] += 1
                hand[(r["comparison"], col, "k")] += int(r["chose_a"])
        for row in result["table"]:
            for col, cell in row["cells"].items():
                assert cell["n"] == hand[(row["comparison"], col, "n")]
                assert cell["k"] == hand[(row["comparison"], col, "k")]
    assert {r["comparison"] for r in table} == {c["name"] for c in COMPARISONS}
    with TestClient(app) as admin:
        detail = admin.get(f"/studies/{sid}", headers=AUTH).json()
    assert detail["choices"] == 50
    assert sum(detail["choices_by_comparison"].values()) == 40
    assert sum(p["judged"] for p in detail["pairs"]) == 40
    assert len(detail["participants"]) == 5
    assert set(table[0]) >= {"scannet_rate_a", "scannet_n", "scannet_ci_low", "scannet_ci_high",
                             "scannet_p_value", "scenenn_rate_a", "all_n"}
    # chosen_setting is one of the sides, and chose_a agrees with it.
    for r in rows:
        assert r["chosen_setting"] in (r["left_setting"], r["right_setting"])
        assert int(r["response_ms"]) >= 100


def test_a_mesh_that_cannot_be_converted_is_a_clear_4xx(world, app, study_env):
    build_two_comparison_world(world, n_scenes=1, prompt_sets=1)
    with TestClient(app) as admin:
        st = make_study(admin, group_size=2)
    # The results broke on disk after the study was made.
    for obj in (study_env["data_dir"] / "results").glob("*/scene.obj"):
        obj.write_text("v 0 0 0\nf 1 2 3\n")
    c = new_client(app)
    enrol(c, st["id"])
    _, cfg = trial_config(c, st["id"])
    original = c.get(cfg["room"])
    assert original.status_code == 200
    for side in ("left", "right"):
        r = c.get(cfg["colors"][side])
        assert r.status_code == 422, (r.status_code, r.text)
        assert r.headers["content-type"].startswith("application/json")
        assert "cannot be shown in the viewer" in r.json()["detail"]


def test_every_html_page_has_the_security_headers(world, app):
    """The study's pages and the web app's (its sign-in, an error page) carry one policy: CSP
    with ``frame-ancestors 'none'`` and the page's import map by hash, X-Frame-Options,
    nosniff, a referrer policy; the JSON API's answers are left alone."""
    import hashlib
    import base64

    from study_app.participant import IMPORT_MAP

    build_two_comparison_world(world, n_scenes=1, prompt_sets=1)
    with TestClient(app) as admin:
        st = make_study(admin, group_size=2)
        api = admin.get("/studies", headers=AUTH)
    c = new_client(app)
    enrol(c, st["id"])
    trial, _ = trial_config(c, st["id"])
    gone = c.get("/study/00000000-0000-0000-0000-000000000000", headers={"Accept": "text/html"})
    login = c.get("/app/login")
    signed_out = c.post("/app/logout", data={})
    assert gone.status_code == 404 and signed_out.status_code == 403
    digest = base64.b64encode(hashlib.sha256(IMPORT_MAP.encode()).digest()).decode()
    assert IMPORT_MAP in trial.text and f"'sha256-{digest}'" in trial.headers["content-security-policy"]
    for r, referrer in ((trial, "no-referrer"), (gone, "no-referrer"), (login, "same-origin"),
                        (signed_out, "same-origin")):
        assert r.headers["content-type"].startswith("text/html"), r.url
        csp = r.headers["content-security-policy"]
        assert "frame-ancestors 'none'" in csp and "default-src 'self'" in csp, r.url
        assert r.headers["x-frame-options"] == "DENY", r.url
        assert r.headers["x-content-type-options"] == "nosniff", r.url
        assert r.headers["referrer-policy"] == referrer, r.url
    assert "content-security-policy" not in api.headers


def test_table1_is_computed_once_per_choice_and_the_csv_runs_no_bootstrap(world, app):
    """results.csv, the picture and the web app read Table 1 computed once per change of the
    study's choices, without the bootstrap intervals and Bradley-Terry fits that only the JSON
    results print; a new choice computes it anew."""
    from study_app.services import results

    build_two_comparison_world(world, n_scenes=1, prompt_sets=2)
    with TestClient(app) as admin:
        st = make_study(admin, group_size=4)
        sid = st["id"]
        before = results._TABLES.computed
        first = admin.get(f"/studies/{sid}/results.csv", headers=AUTH).text
        assert admin.get(f"/studies/{sid}/results.csv", headers=AUTH).text == first
        assert admin.get(f"/studies/{sid}/results.png", headers=AUTH).status_code == 200
        assert results._TABLES.computed == before + 1
        study = world.session.get(results.Study, sid)
        table = results.table1(world.session, study)
        assert "bradley_terry" not in table and "bootstrap" not in table
        assert all("boot_ci_low" not in cell for row in table["table"]
                   for cell in row["cells"].values())
        full = admin.get(f"/studies/{sid}/results", headers=AUTH).json()
        assert "bradley_terry" in full and "boot_ci_low" in full["table"][0]["cells"]["all"]
        assert results._TABLES.computed == before + 2
        c = new_client(app)
        enrol(c, sid)
        _, cfg = trial_config(c, sid)
        assert choose(c, sid, cfg).status_code == 201
        admin.get(f"/studies/{sid}/results.csv", headers=AUTH)
        assert results._TABLES.computed == before + 3
