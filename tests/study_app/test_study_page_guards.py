"""Every participant page carries the security headers (consent, code, trial, break, end,
declined, the error pages, the throttled page), and participant codes cannot be guessed: 10
unknown codes per window from one client, then 429 with Retry-After, the right code too, until
the window ends; the right code afterwards resumes and starts the count again."""
from __future__ import annotations

import re

from fastapi.testclient import TestClient
from sqlalchemy import delete, select, update

from study_fixtures import build_two_comparison_world, make_study

LIMIT = 10


def _trial(c, sid):
    r = c.get(f"/study/{sid}/trial")
    assert r.status_code == 200, r.text
    m = re.search(r'id="trial-config">(.*?)</script>', r.text, re.S)
    import json
    return r, (json.loads(m.group(1)) if m else None)


def _secure(r, what: str) -> None:
    assert r.headers["content-type"].startswith("text/html"), (what, r.headers["content-type"])
    csp = r.headers.get("content-security-policy", "")
    assert "frame-ancestors 'none'" in csp and "default-src 'self'" in csp, what
    assert r.headers.get("x-frame-options") == "DENY", what
    assert r.headers.get("x-content-type-options") == "nosniff", what


def _clear_throttles(session) -> None:
    from server.core.models import Throttle

    session.execute(delete(Throttle))
    session.commit()


def test_every_participant_page_has_the_security_headers(world, app, session):
    build_two_comparison_world(world, n_scenes=1, prompt_sets=2)       # 4 pairs
    with TestClient(app) as admin:
        st = make_study(admin, group_size=2, groups_per_participant=2)
    sid = st["id"]
    pages = {}
    c = TestClient(app)
    pages["consent"] = c.get(f"/study/{sid}?pid=EXT-9")
    c.post(f"/study/{sid}/consent", data={"pid": "EXT-9"}, follow_redirects=False)
    code = c.cookies.get("participant")
    pages["trial"], cfg = _trial(c, sid)
    assert cfg is not None
    for _ in range(2):
        _, cfg = _trial(c, sid)
        c.post(f"/study/{sid}/choice", json={"trial": cfg["trial"], "side": "left",
                                            "response_ms": 900})
    pages["break"], cfg = _trial(c, sid)
    assert cfg is None and "done" in pages["break"].text
    c.post(f"/study/{sid}/next")
    for _ in range(2):
        _, cfg = _trial(c, sid)
        c.post(f"/study/{sid}/choice", json={"trial": cfg["trial"], "side": "right",
                                            "response_ms": 900})
    pages["end"] = c.get(f"/study/{sid}/trial")
    assert "completion code" in pages["end"].text
    other = TestClient(app)
    pages["code"] = other.get(f"/study/{sid}?pid=EXT-9")
    assert "participant code" in pages["code"].text
    pages["unknown code"] = other.post(f"/study/{sid}/resume", data={"code": "nope"})
    assert pages["unknown code"].status_code == 404
    pages["declined"] = TestClient(app).post(f"/study/{sid}/decline")
    pages["error"] = TestClient(app).get("/study/00000000-0000-0000-0000-000000000000",
                                         headers={"Accept": "text/html"})
    assert pages["error"].status_code == 404
    for _ in range(LIMIT):
        other.post(f"/study/{sid}/resume", data={"code": "nope"})
    pages["throttled"] = other.post(f"/study/{sid}/resume", data={"code": code})
    assert pages["throttled"].status_code == 429
    _clear_throttles(session)
    for name, r in pages.items():
        _secure(r, name)


def test_participant_codes_are_throttled_per_client(world, app, session):
    from server.core.models import Throttle

    build_two_comparison_world(world, n_scenes=1, prompt_sets=1)
    with TestClient(app) as admin:
        st = make_study(admin, group_size=2)
    sid = st["id"]
    c = TestClient(app)
    c.post(f"/study/{sid}/consent", data={}, follow_redirects=False)
    code = c.cookies.get("participant")
    assert code
    _clear_throttles(session)
    try:
        guesser = TestClient(app)
        for i in range(LIMIT):
            r = guesser.post(f"/study/{sid}/resume", data={"code": f"WRONG-{i:05d}"})
            assert r.status_code == 404, (i, r.status_code)
        r = guesser.post(f"/study/{sid}/resume", data={"code": "WRONG-99999"})
        assert r.status_code == 429, r.status_code
        assert 1 <= int(r.headers["retry-after"]) <= 60
        assert "Too many unknown participant codes" in r.text
        # The right code waits too: guessing learns nothing while throttled.
        r = guesser.post(f"/study/{sid}/resume", data={"code": code}, follow_redirects=False)
        assert r.status_code == 429 and guesser.cookies.get("participant") is None
        # The window ends (moved into the past rather than waited for).
        session.execute(update(Throttle).values(window_start=_minutes_ago(2)))
        session.commit()
        r = guesser.post(f"/study/{sid}/resume", data={"code": code}, follow_redirects=False)
        assert r.status_code == 303 and guesser.cookies.get("participant") == code
        session.expire_all()
        assert session.scalars(select(Throttle)).all() == []        # a success ends the window
    finally:
        _clear_throttles(session)


def _minutes_ago(n: int):
    import datetime as dt

    return dt.datetime.now(dt.timezone.utc) - dt.timedelta(minutes=n)


def _secured_headers(r, what: str) -> None:
    csp = r.headers.get("content-security-policy", "")
    assert "frame-ancestors 'none'" in csp and "default-src 'self'" in csp, (what, r.headers)
    assert r.headers.get("x-frame-options") == "DENY", what
    assert r.headers.get("x-content-type-options") == "nosniff", what
    assert r.headers.get("referrer-policy") == "no-referrer", what


def test_every_study_answer_has_the_security_headers_errors_included(world, app):
    """404s of unknown addresses, a 405, a 413, a 422 and the JSON errors of the choice
    endpoint and the meshes carry the same headers as the pages."""
    build_two_comparison_world(world, n_scenes=1, prompt_sets=1)
    with TestClient(app) as admin:
        sid = make_study(admin, group_size=2)["id"]
    c = TestClient(app)
    answers = {
        "unknown address": c.get(f"/study/{sid}/no-such-page", headers={"Accept": "text/html"}),
        "unknown deep address": c.get("/study/x/y/z/w"),
        "the bare prefix": c.get("/study", follow_redirects=False),
        "unknown study": c.get("/study/00000000-0000-0000-0000-000000000000"),
        "unknown mesh": c.get(f"/study/{sid}/asset/nope.glb"),
        "wrong method": c.put(f"/study/{sid}/choice"),
        "too large": c.post(f"/study/{sid}/consent", data={"pid": "p" * (70 * 1024)}),
        "choice without a participant": c.post(f"/study/{sid}/choice", json={"trial": "x",
                                                                             "side": "left"}),
        "bad choice": c.post(f"/study/{sid}/choice", json={"side": 3}),
        "static file": c.get("/study/static/viewer.js"),
    }
    for what, r in answers.items():
        assert r.status_code < 500, (what, r.status_code)
        _secured_headers(r, what)
    assert answers["unknown address"].status_code == 404
