"""A study over four methods on a real ScanNet scan, end to end in headless Chromium: three
results made by other code (a remeshed vertex-coloured PLY, a UV-textured GLB, an OBJ + MTL +
JPG) and one lasst job. Scripted participants whose choices follow a known order get that order
back from Bradley-Terry, every cell of the 4 x 4 matrix counts exactly the choices made, and the
meshes of every method reach the browser as files of one size with the same headers and the
same GLB JSON."""
from __future__ import annotations

import csv
import io
import os
import shutil
import time
import uuid
from collections import Counter
from pathlib import Path

import pytest
import sqlalchemy as sa

from results_fixtures import SCANNET, SCANNET_LABELS, TOKEN, upload_form

pytestmark = pytest.mark.browser

CHROMIUM = os.environ.get("LASST_CHROMIUM") or shutil.which("chromium") or "/usr/bin/chromium"
CHROMIUM_ARGS = ["--headless", "--no-sandbox", "--disable-gpu", "--disable-background-networking",
                 "--use-angle=swiftshader", "--enable-unsafe-swiftshader"]
AUTH = {"Authorization": f"Bearer {TOKEN}"}
METHODS = ["lasst", "remesh", "texpaint", "text2mesh"]
#: The participants' taste: each prefers the method earlier in this list.
TRUE_ORDER = ["texpaint", "lasst", "text2mesh", "remesh"]
#: A group holds each result once, so two of the six pairs (and a catch trial) per participant.
PARTICIPANTS = 6


def _need_browser():
    if not Path(CHROMIUM).is_file():
        msg = f"Chromium not found at {CHROMIUM} (apt-get install chromium chromium-driver)"
        if os.environ.get("LASST_REQUIRE_BROWSER") == "1":
            pytest.fail(msg)
        pytest.skip(msg)


def _world(client, scans, written, results_env) -> str:
    from lasst.scene import load_scene, write_obj
    from server.core.db import get_sessionmaker, utcnow
    from server.core.models import Job
    from server.core.settings import get_settings

    mesh, labels = scans / SCANNET, scans / SCANNET_LABELS
    scene = client.post("/scenes", data={"name": "scene0470_00"},
                        files=[("mesh", (mesh.name, mesh.read_bytes())),
                               ("labels", (labels.name, labels.read_bytes()))]).json()
    for kind, method in (("remeshed_ply", "remesh"), ("textured_glb", "texpaint"),
                         ("obj_mtl_jpg", "text2mesh")):
        data, files = upload_form(written[kind], method)
        r = client.post(f"/scenes/{scene['id']}/results", data=data, files=files)
        assert r.status_code in (200, 201), r.text
    job_id = str(uuid.uuid4())
    room = load_scene(mesh)
    out = results_env["data_dir"] / "results" / job_id
    out.mkdir(parents=True)
    write_obj(out / "scene.obj", room.vertices, room.faces, room.colors[:, ::-1])
    session = get_sessionmaker()()
    try:
        session.add(Job(id=job_id, scene_id=scene["id"], prompts={"floor": "wooden floor"},
                        forbidden=[], settings={}, status="succeeded",
                        result_dir=get_settings().storage.result_ref(job_id),
                        created_at=utcnow(), finished_at=utcnow()))
        session.commit()
    finally:
        session.close()
    return scene["id"]


def _trial_truth(url: str, token: str) -> tuple[bool, bool, str, str]:
    """(catch trial, A on the left, method A, method B) of a trial, read from the database."""
    engine = sa.create_engine(url)
    try:
        with engine.connect() as c:
            row = c.execute(sa.text(
                "SELECT t.is_catch, t.a_on_left, c.setting_a, c.setting_b FROM study_trials t "
                "JOIN study_pairs p ON p.id = t.pair_id JOIN study_comparisons c "
                "ON c.id = p.comparison_id WHERE t.token = :t"), {"t": token}).one()
    finally:
        engine.dispose()
    import json

    a, b = (json.loads(x) if isinstance(x, str) else x for x in (row[2], row[3]))
    return bool(row[0]), bool(row[1]), a["method"], b["method"]


@pytest.mark.slow  # 6 participants x 4 pages of a 67k-vertex room: ~8 min on 2 busy cores;
# its parts run by default in test_participant_assets, test_method_study_form, test_ranking
def test_four_methods_in_chromium(fresh, client, served, scans, written, results_env):
    _need_browser()
    import json

    from playwright.sync_api import sync_playwright

    from lasst.scene.export import parse_glb

    scene_id = _world(client, scans, written, results_env)
    methods = client.get(f"/scenes/{scene_id}/methods").json()["methods"]
    assert sorted(m["method"] for m in methods) == sorted(METHODS)
    dry = client.post("/studies/methods?dry_run=true", json={
        "name": "four methods", "methods": METHODS, "group_size": 6}).json()
    assert dry["design"]["pairs"] == 6 and dry["design"]["missing"] == {}
    r = client.post("/studies/methods", json={
        "name": "four methods", "methods": METHODS, "group_size": 6,
        "groups_per_participant": 1, "catch_trials": 1})
    assert r.status_code == 201, r.text
    sid = r.json()["id"]

    made: Counter = Counter()
    originals: set[str] = set()
    assets: list[tuple[str, bytes, dict]] = []
    errors: list[str] = []
    timings = []
    with sync_playwright() as p:
        browser = p.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS)
        try:
            for person in range(PARTICIPANTS):
                page = browser.new_page(viewport={"width": 1200, "height": 700})
                page.on("pageerror", lambda e: errors.append(str(e)))
                page.on("response", lambda resp: errors.append(f"{resp.status} {resp.url}")
                        if resp.status >= 400 else None)

                pending = []
                page.on("response", lambda resp: pending.append(resp)
                        if "/asset/" in resp.url and resp.status == 200 else None)

                def read_pending():     # outside the event handler: the sync API blocks in it
                    while pending:
                        resp = pending.pop()
                        assets.append((resp.url, resp.body(), dict(resp.headers)))
                page.goto(f"{served}/study/{sid}?pid=P{person}")
                page.get_by_role("button", name="I agree").click()
                page.wait_for_selector("body[data-ready='1']", timeout=120_000)
                read_pending()
                page.get_by_role("button", name="Room A").click()
                with page.expect_navigation():
                    page.get_by_role("link", name="Start the study").click()
                for i in range(7):
                    start = time.perf_counter()
                    page.wait_for_selector("body[data-ready='1'], #completion-code",
                                           timeout=120_000)
                    if page.locator("#completion-code").count():
                        break
                    timings.append(time.perf_counter() - start)
                    print(f"participant {person} trial {i + 1}: ready in {timings[-1]:.1f} s",
                          flush=True)
                    read_pending()
                    cfg = json.loads(page.locator("#trial-config").text_content())
                    token = cfg["trial"]
                    originals.add(cfg["meshes"]["original"])
                    catch, a_left, ma, mb = _trial_truth(results_env["url"], token)
                    if catch:
                        side = "left" if a_left else "right"      # the edited room
                    else:
                        a_wins = TRUE_ORDER.index(ma) < TRUE_ORDER.index(mb)
                        side = "left" if a_wins == a_left else "right"
                        made[(ma, mb) if a_wins else (mb, ma)] += 1
                    with page.expect_navigation():
                        page.get_by_role("button",
                                         name="Room A" if side == "left" else "Room B").click()
                page.wait_for_selector("#completion-code")
                page.close()
        finally:
            browser.close()
    assert not errors, errors
    regular = sum(made.values())
    assert regular >= PARTICIPANTS * 2

    ranking = client.get(f"/studies/{sid}/ranking").json()
    assert ranking["order"] == TRUE_ORDER
    cells = {(c["a"], c["b"]): c for c in ranking["matrix"]}
    for a in METHODS:
        for b in METHODS:
            if a != b:
                assert cells[(a, b)]["wins"] == made[(a, b)], (a, b)
                assert cells[(a, b)]["n"] == made[(a, b)] + made[(b, a)] >= 1
    rows = list(csv.DictReader(io.StringIO(client.get(f"/studies/{sid}/ranking.csv").text)))
    assert sum(int(r["wins_a"]) for r in rows if r["context"] == "all") == regular
    assert client.get(f"/studies/{sid}/ranking.png").content[:4] == b"\x89PNG"

    # What the browser received of every method: one length, one set of headers, one JSON.
    # The original too, in its viewport and as a catch trial's candidate.
    assert len(assets) >= regular * 3
    assert len({len(body) for _, body, _ in assets}) == 1, Counter(len(b) for _, b, _ in assets)
    skip = {"date"}
    assert len({tuple(sorted((k, v) for k, v in h.items() if k not in skip))
                for _, _, h in assets}) == 1
    chunks = {b[20:20 + int.from_bytes(b[12:16], "little")] for _, b, _ in assets}
    assert len(chunks) == 1
    assert parse_glb(assets[0][1])[0]["images"]
    # Different looks: the original, lasst's job and the three uploads (5 distinct bodies).
    assert len({body for _, body, _ in assets}) == 5
    print(f"trial ready after {sorted(timings)[len(timings) // 2]:.1f} s (median), "
          f"{max(timings):.1f} s at most; {len(assets[0][1]) / 1e6:.1f} MB per mesh")
