"""A database pool that runs dry answers 503 with Retry-After, never 500, and /healthz answers
within a second meanwhile, against a real API process on PostgreSQL."""
from __future__ import annotations

import asyncio
import time

import httpx
import psycopg
import pytest

from lasst_server_testlib import PG_BASE, start_api, stop_proc


@pytest.fixture()
def api_with(pg_service, tmp_path):
    procs = []

    def start(**env: str) -> str:
        proc, url = start_api({**pg_service.env, **env}, tmp_path / f"api{len(procs)}.log")
        procs.append(proc)
        return url

    try:
        yield start
    finally:
        for proc in procs:
            stop_proc(proc)


async def _storm(url: str, token: str, n: int, path: str = "/jobs?limit=500"
                 ) -> tuple[list[httpx.Response], list[float]]:
    """``n`` concurrent GETs of ``path`` while /healthz is polled; (answers, health seconds)."""
    limits = httpx.Limits(max_connections=n + 5, max_keepalive_connections=0)
    async with httpx.AsyncClient(base_url=url, timeout=60, limits=limits,
                                 headers={"Authorization": f"Bearer {token}"}) as client:
        health: list[float] = []
        done = asyncio.Event()

        async def poll_health():
            async with httpx.AsyncClient(base_url=url, timeout=10) as bare:
                while not done.is_set():
                    t0 = time.monotonic()
                    r = await bare.get("/healthz")
                    health.append(time.monotonic() - t0)
                    assert r.status_code in (200, 503), r.text
                    await asyncio.sleep(0.05)

        poller = asyncio.create_task(poll_health())
        await asyncio.sleep(0.05)
        answers = await asyncio.gather(*(client.get(path) for _ in range(n)))
        done.set()
        await poller
    return list(answers), health


def _seed_jobs(pg_service, scannet_pair, count: int) -> None:
    """``count`` job rows (cancelled at once: no worker is needed) so that a page costs work."""
    mesh, labels = scannet_pair
    scene = pg_service.upload_scene(mesh, labels).json()["id"]
    for _ in range(count):
        r = pg_service.post_job(scene, {"floor": "wooden floor"})
        assert r.status_code == 202, r.text
        pg_service.client.post(f"/jobs/{r.json()['id']}/cancel")


@pytest.mark.slow
def test_200_concurrent_listings_answer_200_or_503(pg_service, scannet_pair, api_with):
    _seed_jobs(pg_service, scannet_pair, 60)
    url = api_with()
    answers, health = asyncio.run(_storm(url, pg_service.token, 200))
    codes = [r.status_code for r in answers]
    print(f"200 concurrent GET /jobs: {codes.count(200)} x 200, {codes.count(503)} x 503, "
          f"{codes.count(500)} x 500; /healthz slowest {max(health):.3f} s of {len(health)}")
    assert codes.count(500) == 0, codes
    assert set(codes) <= {200, 503}, set(codes)
    assert all("retry-after" in r.headers for r in answers if r.status_code == 503)
    assert health and max(health) < 1.0, health


def test_an_exhausted_pool_is_a_503_with_retry_after(pg_service, api_with):
    """One connection in the pool, held by a listing that waits on a table lock: every other
    request that needs the pool gets 503 after the pool's timeout; /healthz stays fast."""
    url = api_with(LASST_DB_POOL_SIZE="1", LASST_DB_MAX_OVERFLOW="0",
                   LASST_DB_POOL_TIMEOUT_S="0.5")
    schema = pg_service.db_url.split("search_path%3D")[1]
    lock = psycopg.connect(PG_BASE.replace("postgresql+psycopg://", "postgresql://"),
                           autocommit=False)
    try:
        lock.execute(f'LOCK TABLE "{schema}".jobs IN ACCESS EXCLUSIVE MODE')

        async def scenario():
            headers = {"Authorization": f"Bearer {pg_service.token}"}
            async with httpx.AsyncClient(base_url=url, timeout=8, headers=headers) as client:
                held = asyncio.create_task(client.get("/jobs"))
                await asyncio.sleep(0.5)  # it holds the pool's one connection now
                others = await asyncio.gather(*(client.get("/scenes") for _ in range(5)))
                t0 = time.monotonic()
                health = await client.get("/healthz")
                took = time.monotonic() - t0
                lock.rollback()  # the held listing goes on
                return await held, others, health, took

        held, others, health, took = asyncio.run(scenario())
    finally:
        lock.close()
    assert held.status_code in (200, 503), held.text
    for r in others:
        assert r.status_code == 503, (r.status_code, r.text[:200])
        assert int(r.headers["retry-after"]) >= 1
        assert "busy" in r.json()["detail"]
    assert took < 1.0, took
    assert health.status_code in (200, 503)
    assert httpx.get(url + "/jobs", headers={"Authorization": f"Bearer {pg_service.token}"},
                     timeout=10).status_code == 200
