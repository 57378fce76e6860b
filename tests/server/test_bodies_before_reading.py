"""Every body is capped and authorised before it is read, forms and multipart included: a large
multipart body without a cookie, a token or a CSRF value costs the API no memory and no temp
file, on PostgreSQL and on SQLite; sign-in takes a small URL-encoded form only."""
from __future__ import annotations

import socket
import threading
import time
from urllib.parse import urlsplit

import httpx
import pytest

from lasst_server_testlib import TOKEN, start_api, stop_proc

BOUNDARY = "lasstboundary"


def _rss_kb(pid: int) -> int:
    with open(f"/proc/{pid}/status") as fh:
        for line in fh:
            if line.startswith("VmRSS:"):
                return int(line.split()[1])
    raise RuntimeError(f"no VmRSS for process {pid}")


def send_multipart(url: str, path: str, total: int, headers: str = "") -> tuple[int, bytes]:
    """POST a multipart body of ``total`` bytes (one file part) with a Content-Length, in 1 MB
    chunks, stopping as soon as the server answers; (status, the answer's first bytes)."""
    parts = urlsplit(url)
    sock = socket.create_connection((parts.hostname, parts.port), timeout=60)
    head = (f"POST {path} HTTP/1.1\r\nHost: {parts.hostname}\r\nContent-Type: "
            f"multipart/form-data; boundary={BOUNDARY}\r\nContent-Length: {total}\r\n"
            f"{headers}\r\n").encode()
    part = (f"--{BOUNDARY}\r\nContent-Disposition: form-data; name=\"token\"; "
            "filename=\"big.bin\"\r\nContent-Type: application/octet-stream\r\n\r\n").encode()
    sock.sendall(head + part)
    chunk, sent, answer = b"x" * (1 << 20), len(part), b""
    sock.setblocking(False)
    try:
        while sent < total:
            try:
                answer += sock.recv(65536)
                break
            except BlockingIOError:
                pass
            try:
                sent += sock.send(chunk[:total - sent])
            except BlockingIOError:
                time.sleep(0.001)
    except (BrokenPipeError, ConnectionResetError):
        pass
    sock.setblocking(True)
    sock.settimeout(60)
    try:
        while b"\r\n\r\n" not in answer:
            data = sock.recv(65536)
            if not data:
                break
            answer += data
    except (ConnectionResetError, socket.timeout):
        pass
    sock.close()
    status = int(answer.split(b" ", 2)[1]) if answer.startswith(b"HTTP/") else -1
    return status, answer


@pytest.fixture()
def own_any_api(any_service, tmp_path):
    """A second API process on ``any_service``'s database, whose memory the test reads."""
    proc, url = start_api(dict(any_service.env), tmp_path / "api.log")
    try:
        yield proc, url, any_service
    finally:
        stop_proc(proc)


def _spooled_files(proc_pid: int) -> int:
    """Unlinked files the process holds open (Starlette spools form files to such)."""
    import os

    count = 0
    for fd in os.listdir(f"/proc/{proc_pid}/fd"):
        try:
            target = os.readlink(f"/proc/{proc_pid}/fd/{fd}")
        except OSError:
            continue
        count += target.endswith("(deleted)")
    return count


def test_large_multipart_bodies_cost_no_memory_before_the_check(own_any_api):
    proc, url, service = own_any_api
    httpx.get(url + "/app/login", timeout=10)  # warm the routes
    before, spooled_before = _rss_kb(proc.pid), _spooled_files(proc.pid)
    peak, spooled = [before], [spooled_before]
    stop = threading.Event()

    def sample():
        while not stop.is_set():
            peak[0] = max(peak[0], _rss_kb(proc.pid))
            spooled[0] = max(spooled[0], _spooled_files(proc.pid))
            time.sleep(0.01)

    sampler = threading.Thread(target=sample, daemon=True)
    sampler.start()
    size = 256 * 1024 * 1024
    targets = ["/app/login", "/app/login", "/app/scenes/x/jobs", "/app/jobs/x/cancel",
               "/app/experiments/new", "/app/logout", "/jobs", "/app/studies/x/design"]
    codes: dict[str, int] = {}
    try:
        threads = [threading.Thread(target=lambda i=i, p=p: codes.__setitem__(
            f"{i}:{p}", send_multipart(url, p, size)[0])) for i, p in enumerate(targets)]
        for t in threads:
            t.start()
        for t in threads:
            t.join(180)
    finally:
        stop.set()
        sampler.join()
    assert len(codes) == len(targets), codes
    for key, code in codes.items():
        # sign-in without its form cookie: 403; every other form signed out: 401 or 403
        assert code in (401, 403), (key, code)
    growth_mb = (peak[0] - before) / 1024
    print(f"{len(targets)} multipart bodies of 256 MB without credentials: "
          f"API growth {growth_mb:.1f} MB")
    assert growth_mb < 50, f"the API grew by {growth_mb:.0f} MB"
    assert spooled[0] == spooled_before, "the API spooled a body to a temp file"
    assert httpx.get(url + "/healthz", timeout=10).status_code == 200


def test_sign_in_takes_a_small_url_encoded_form_only(any_service):
    with httpx.Client(base_url=any_service.base_url, timeout=30) as c:
        page = c.get("/app/login")
        assert page.status_code == 200
        cookie = {"Cookie": f"lasst_app_login={c.cookies.get('lasst_app_login')}"}
        # With its form cookie, a multipart sign-in is still refused before it is read.
        status, answer = send_multipart(any_service.base_url, "/app/login", 64 * 1024 * 1024,
                                        f"Cookie: lasst_app_login={c.cookies.get('lasst_app_login')}\r\n")
        assert status == 415, answer[:300]
        assert b"application/x-www-form-urlencoded" in answer
        r = c.post("/app/login", content=b"token=" + b"t" * (9 * 1024),
                   headers={"Content-Type": "application/x-www-form-urlencoded", **cookie})
        assert r.status_code == 413 and "8 KB" in r.json()["detail"], r.text[:300]
        r = c.post("/app/login", content=b'{"token": "x"}',
                   headers={"Content-Type": "application/json", **cookie})
        assert r.status_code in (403, 415), r.text[:300]  # a JSON body is never read as a form
    with httpx.Client(base_url=any_service.base_url, timeout=30) as c:
        r = c.post("/app/login", data={"token": TOKEN, "csrf_token": "x"})
        assert r.status_code == 403 and "security token" in r.text


def test_signed_in_multipart_without_csrf_is_refused_unread(any_service):
    """A session cookie but no CSRF header: a form route refuses a multipart body (whose CSRF
    field it would have to read) before reading it; the JSON API too."""
    import re

    with httpx.Client(base_url=any_service.base_url, timeout=30) as c:
        page = c.get("/app/login")
        csrf = re.search(r'name="csrf_token" value="([^"]+)"', page.text).group(1)
        r = c.post("/app/login", data={"token": TOKEN, "csrf_token": csrf, "next": "/app/jobs"})
        assert r.status_code == 303, r.text[:300]
        cookies = "; ".join(f"{k}={v}" for k, v in c.cookies.items())
    for path in ("/app/jobs/x/cancel", "/app/experiments/new", "/jobs"):
        status, answer = send_multipart(any_service.base_url, path, 64 * 1024 * 1024,
                                        f"Cookie: {cookies}\r\n")
        assert status == 403, (path, answer[:300])
