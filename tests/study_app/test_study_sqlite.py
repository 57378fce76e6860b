"""The embedded default (`lasst serve`) runs on SQLite: migrations and one participant's group."""
from __future__ import annotations

import json
import re
import threading
from pathlib import Path

import pytest
from fastapi.testclient import TestClient

from study_fixtures import (TOKEN, World, build_two_comparison_world, make_study,
                            flood_consents)

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture
def sqlite_env(study_env, tmp_path, monkeypatch, room_cache):
    from alembic import command
    from alembic.config import Config

    from server.core.db import dispose_engines, get_sessionmaker
    from server.core.settings import reset_settings_cache

    url = f"sqlite:///{tmp_path / 'lasst.sqlite3'}"
    monkeypatch.setenv("LASST_DATABASE_URL", url)
    monkeypatch.setenv("LASST_DATA_DIR", str(tmp_path))
    reset_settings_cache()
    cfg = Config(str(ROOT / "alembic.ini"))
    cfg.set_main_option("script_location", str(ROOT / "migrations"))
    cfg.set_main_option("sqlalchemy.url", url)
    cfg.attributes["configure_logger"] = False
    command.upgrade(cfg, "head")
    session = get_sessionmaker()()
    yield World(session, tmp_path, room_cache), cfg
    session.close()
    dispose_engines()
    monkeypatch.undo()
    reset_settings_cache()


def test_sqlite_group_and_downgrade(sqlite_env):
    from alembic import command
    from server.app import app

    world, cfg = sqlite_env
    build_two_comparison_world(world, n_scenes=4, prompt_sets=2)   # 16 pairs, 8 contexts
    auth = {"Authorization": f"Bearer {TOKEN}"}
    with TestClient(app) as admin:
        sid = make_study(admin, name="s", group_size=6, groups_per_participant=1)["id"]

        errors = []

        def run_participant():
            try:
                c = TestClient(app)
                c.post(f"/study/{sid}/consent", data={"pid": ""})
                for _ in range(6):
                    page = c.get(f"/study/{sid}/trial").text
                    cfg_ = json.loads(re.search(r'id="trial-config">(.*?)</script>', page).group(1))
                    glb = c.get(cfg_["room"])
                    assert glb.status_code == 200 and glb.content[:4] == b"glTF"
                    colours = c.get(cfg_["colors"]["right"])
                    assert colours.status_code == 200 and len(colours.content) % 3 == 0
                    r = c.post(f"/study/{sid}/choice", json={"trial": cfg_["trial"], "side": "left"})
                    assert r.status_code == 201, r.text
                assert "completion code" in c.get(f"/study/{sid}/trial").text
            except Exception as exc:  # noqa: BLE001
                errors.append(exc)

        threads = [threading.Thread(target=run_participant) for _ in range(3)]
        [t.start() for t in threads]
        [t.join() for t in threads]
        assert not errors, errors
        rows = admin.get(f"/studies/{sid}/choices.csv", headers=auth).text.strip().splitlines()
        assert len(rows) == 1 + 18
        res = admin.get(f"/studies/{sid}/results", headers=auth).json()
        assert sum(row["cells"]["all"]["n"] for row in res["table"]) == 18
    world.session.close()
    from server.core.db import dispose_engines
    dispose_engines()
    command.downgrade(cfg, "0001_scenes_jobs")


def test_sqlite_enrolment_flood_creates_at_most_the_limit(sqlite_env, monkeypatch):
    """The enrolment limits hold on the embedded default's SQLite too, under concurrent consents."""
    from sqlalchemy import func, select

    from server.app import app
    from server.core.settings import reset_settings_cache
    from study_app.models import Participant

    world, _ = sqlite_env
    build_two_comparison_world(world, n_scenes=1, prompt_sets=1)
    monkeypatch.setenv("LASST_STUDY_ENROL_PER_ADDRESS", "5")
    monkeypatch.setenv("LASST_STUDY_ENROL_PER_STUDY", "8")
    reset_settings_cache()
    with TestClient(app) as admin:
        sid = make_study(admin, name="flood", group_size=2, groups_per_participant=1)["id"]
        codes = flood_consents(app, sid)
    assert codes[("10.0.0.1", 303)] == 5 and codes[("10.0.0.1", 429)] == 25, codes
    assert codes[("10.0.0.2", 303)] == 3 and codes[("10.0.0.2", 429)] == 7, codes
    world.session.expire_all()
    assert world.session.scalar(select(func.count(Participant.id))
                                .where(Participant.study_id == sid)) == 8
