"""Helpers shared by the study-app tests (imported by module name: the test directory has no
``__init__.py``): synthetic scenes and jobs written as real rows and real result files."""
from __future__ import annotations

import colorsys
import datetime as dt
import uuid
from pathlib import Path

import numpy as np

TOKEN = "study-test-token"


def _tint(colors: np.ndarray, hue_shift: float, sat: float) -> np.ndarray:
    out = np.empty_like(colors)
    for i, (r, g, b) in enumerate(colors):
        h, s, v = colorsys.rgb_to_hsv(float(r), float(g), float(b))
        out[i] = colorsys.hsv_to_rgb((h + hue_shift) % 1.0, min(1.0, s * 0.5 + sat), v)
    return out.astype(np.float32)


class World:
    """Creates scenes and jobs as rows + files in the service's data directory."""

    def __init__(self, session, data_dir: Path, room_cache: dict):
        self.session = session
        self.data_dir = Path(data_dir)
        self.rooms = room_cache

    def scene(self, dataset: str = "scannet", seed: int = 0, target_vertices: int = 2500):
        from lasst.scene import write_obj
        from lasst.testing.synthetic import make_room
        from server.core.models import Scene

        key = seed if target_vertices == 2500 else (seed, target_vertices)
        room = self.rooms.get(key)
        if room is None:
            room = self.rooms[key] = make_room(seed=seed, target_vertices=target_vertices)
        sid = str(uuid.uuid4())
        rel = Path("scenes") / sid / "mesh.obj"
        write_obj(self.data_dir / rel, room.vertices, room.faces, room.colors)
        cats = room.categories()
        row = Scene(id=sid, dataset=dataset, name=f"room{seed}", mesh_path=str(rel),
                    num_vertices=len(room.vertices), num_faces=len(room.faces), has_colors=True,
                    categories=[{"id": int(k), "name": str(k), "vertices": int(v)}
                                for k, v in sorted(cats.items())],
                    warnings=[])
        self.session.add(row)
        self.session.commit()
        row._room = room
        return row

    def job(self, scene, prompts: dict[str, str], status: str = "succeeded", write: bool = True,
            **overrides):
        from lasst.scene import write_obj
        from lasst.settings import StylizeSettings
        from server.core.models import Job

        settings = StylizeSettings.from_dict({"iterations": 50, **overrides}).to_dict()
        jid = str(uuid.uuid4())
        rel = Path("results") / jid
        room = getattr(scene, "_room", None) or self.rooms[int(scene.name.removeprefix("room"))]
        if write:
            shift = (abs(hash((jid,))) % 1000) / 1000.0
            write_obj(self.data_dir / rel / "scene.obj", room.vertices, room.faces,
                      _tint(room.colors, shift, 0.4))
        now = dt.datetime.now(dt.timezone.utc)
        row = Job(id=jid, scene_id=scene.id, prompts=prompts, forbidden=list(settings["forbidden"]),
                  settings=settings, clip_model="tiny", status=status,
                  result_dir=str(rel) if status == "succeeded" else None,
                  created_at=now, finished_at=now if status != "queued" else None)
        self.session.add(row)
        self.session.commit()
        return row


def build_two_comparison_world(world: World, n_scenes: int = 4, prompt_sets: int = 4):
    """Scenes x prompt sets, each with three jobs: base (lasst, hsv), text2mesh, no regulariser.

    Comparison 1 (sampling lasst vs text2mesh) and 2 (regularization hsv vs none) get
    ``n_scenes * prompt_sets`` pairs each. Distractors that must not pair: a base job with
    another seed, a failed text2mesh job, a text2mesh job with other iterations.
    """
    prompts = [{"floor": "a wooden floor"}, {"wall": "red brick wall"},
               {"sofa": "a green velvet sofa"}, {"floor": "marble floor", "wall": "blue wall"},
               {"table": "a glass table"}, {"chair": "a leather chair"}]
    jobs = []
    for i in range(n_scenes):
        sc = world.scene("scannet" if i % 2 == 0 else "scenenn", seed=i % 2)
        for p in prompts[:prompt_sets]:
            base = world.job(sc, p, sampling="lasst", regularization="hsv")
            t2m = world.job(sc, p, sampling="text2mesh", regularization="hsv")
            nor = world.job(sc, p, sampling="lasst", regularization="none")
            jobs.append((sc, p, base, t2m, nor))
        p = prompts[0]
        world.job(sc, p, sampling="lasst", regularization="hsv", seed=7)        # no partner
        world.job(sc, p, sampling="text2mesh", regularization="hsv", status="failed", write=False)
        world.job(sc, p, sampling="text2mesh", regularization="hsv", iterations=60)  # no partner
    return jobs


COMPARISONS = [
    {"name": "Sampling (LASST vs Text2Mesh)", "setting_a": {"sampling": "lasst"},
     "setting_b": {"sampling": "text2mesh"}},
    {"name": "Regularisation (HSV vs none)", "setting_a": {"regularization": "hsv"},
     "setting_b": {"regularization": "none"}},
]

BLIND_WORDS = ["lasst", "text2mesh", "hsv", "rgb", "gt", "predicted", "none",
               "sampling", "mask", "regularization", "regularisation"]


def make_study(client, **kw) -> dict:
    """``POST /studies`` through ``client`` (a TestClient of the app) with the two comparisons,
    groups of 30 and two groups each unless ``kw`` says otherwise; the created study."""
    body = {"name": "Ablations", "group_size": 30, "groups_per_participant": 2,
            "comparisons": COMPARISONS, **kw}
    r = client.post("/studies", json=body, headers={"Authorization": f"Bearer {TOKEN}"})
    if r.status_code != 201:
        raise AssertionError(f"creating the study answered {r.status_code}: {r.text}")
    return r.json()


def flood_consents(app, study_id: str) -> dict[tuple[str, int], int]:
    """Concurrent consents to one study: three threads of 10 from one client address and one of
    10 from another; returns (address, HTTP status) -> count."""
    import threading
    from collections import Counter

    from fastapi.testclient import TestClient

    codes: Counter = Counter()
    lock = threading.Lock()

    def flood(host: str, n: int):
        c = TestClient(app, client=(host, 4000))
        for _ in range(n):
            r = c.post(f"/study/{study_id}/consent", data={}, follow_redirects=False)
            with lock:
                codes[(host, r.status_code)] += 1
            c.cookies.clear()

    threads = [threading.Thread(target=flood, args=("10.0.0.1", 10)) for _ in range(3)]
    threads += [threading.Thread(target=flood, args=("10.0.0.2", 10))]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return codes


def payload_urls(cfg: dict) -> list[str]:
    """What a light trial page fetches: the room's geometry, then Room A's and Room B's colours."""
    return [cfg["room"], cfg["colors"]["left"], cfg["colors"]["right"]]
