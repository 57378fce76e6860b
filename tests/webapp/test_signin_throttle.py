"""Sign-in throttling per client address and server-side sign-out, on PostgreSQL and on SQLite
(the embedded deployment), against two API processes sharing one database: 10 wrong tokens in a
window, then 429 with Retry-After (the right token too) until the window ends; a success starts
the count again; a signed-out cookie is refused everywhere, a copy of it too."""
from __future__ import annotations

import re
import time

import httpx
import pytest

from lasst_server_testlib import TOKEN, fresh_pg_schema, migrated_api, pg_url_for_schema, \
    start_api, stop_proc

WINDOW_S = 4
LIMIT = 10


def _csrf(html: str) -> str:
    m = re.search(r'name="csrf_token" value="([^"]+)"', html)
    assert m, "no CSRF field on the page"
    return m.group(1)


def _try(base: str, token: str) -> httpx.Response:
    with httpx.Client(base_url=base, timeout=30) as c:
        page = c.get("/app/login")
        assert page.status_code == 200, page.text
        return c.post("/app/login", data={"token": token, "csrf_token": _csrf(page.text)})


@pytest.fixture(scope="module", params=["postgresql", "sqlite"])
def two_apis(request, webapp_redis, webapp_clip, tmp_path_factory):
    """Two API processes on one database of their own (the throttle's rows are no other
    test's), with a window of ``WINDOW_S`` seconds."""
    logs = tmp_path_factory.mktemp("throttle-logs")
    data = tmp_path_factory.mktemp("throttle-data")
    env = dict(LASST_THROTTLE_WINDOW_S=str(WINDOW_S))
    if request.param == "postgresql":
        with fresh_pg_schema("thr") as schema, migrated_api(
                data, webapp_clip, pg_url_for_schema(schema), webapp_redis, logs, **env) as s:
            yield from _with_second(s, logs)
    else:
        with migrated_api(data, webapp_clip, f"sqlite:///{data / 'lasst.sqlite3'}",
                          f"sqla+sqlite:///{data / 'broker.sqlite3'}", logs, **env) as s:
            yield from _with_second(s, logs)


def _with_second(service, logs):
    proc, url = start_api(service.env, logs / "api2.log")
    try:
        yield service, url
    finally:
        stop_proc(proc)


def test_wrong_sign_ins_are_throttled_per_client(two_apis):
    service, other = two_apis
    one = service.base_url
    # Failures count across processes: half on each.
    for i in range(LIMIT):
        r = _try(one if i % 2 else other, "not-the-token")
        assert r.status_code == 401, (i, r.status_code)
    refused = _try(one, "not-the-token")
    assert refused.status_code == 429, refused.status_code
    wait = int(refused.headers["retry-after"])
    assert 1 <= wait <= WINDOW_S, wait
    assert "Too many wrong sign-ins" in refused.text
    # The right token is refused too while the client is throttled, on both processes.
    for base in (one, other):
        r = _try(base, TOKEN)
        assert r.status_code == 429 and "lasst_app_session" not in r.headers.get("set-cookie", "")
    time.sleep(wait + 0.5)
    r = _try(other, TOKEN)
    assert r.status_code == 303 and "lasst_app_session" in r.headers["set-cookie"], r.status_code
    # A success starts the count again: ten more wrong ones before the next 429.
    codes = [_try(one, "still-wrong").status_code for _ in range(LIMIT + 1)]
    assert codes == [401] * LIMIT + [429], codes
    assert service.client.get("/jobs").status_code == 200     # the bearer token is not throttled
    time.sleep(WINDOW_S + 0.5)


def test_sign_out_revokes_the_session_everywhere(two_apis):
    service, other = two_apis
    c = httpx.Client(base_url=service.base_url, timeout=30)
    page = c.get("/app/login")
    r = c.post("/app/login", data={"token": TOKEN, "csrf_token": _csrf(page.text)})
    assert r.status_code == 303, r.status_code
    cookie = c.cookies.get("lasst_app_session")
    copy = {"lasst_app_session": cookie}
    assert httpx.get(other + "/jobs", cookies=copy).status_code == 200
    page = c.get("/app/jobs")
    assert page.status_code == 200
    assert c.post("/app/logout", data={"csrf_token": _csrf(page.text)}).status_code == 303
    c.close()
    # The old cookie, replayed on either process, is no credential any more.
    for base in (service.base_url, other):
        assert httpx.get(base + "/jobs", cookies=copy).status_code == 401
        r = httpx.get(base + "/app/jobs", cookies=copy)
        assert r.status_code == 303 and r.headers["location"].startswith("/app/login")
        r = httpx.get(base + "/app/login", cookies=copy)
        assert r.status_code == 200 and "Sign in" in r.text
    # Another session is not affected.
    c2 = httpx.Client(base_url=other, timeout=30)
    page = c2.get("/app/login")
    assert c2.post("/app/login", data={"token": TOKEN,
                                       "csrf_token": _csrf(page.text)}).status_code == 303
    assert c2.get("/jobs").status_code == 200
    c2.close()
