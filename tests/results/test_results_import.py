"""`lasst study import DIR --server URL` against the service over HTTP (uvicorn in a thread of
this process): a folder of 12 results of three real scans, four methods each, prints 12 lines
and a summary; run again it stores nothing new."""
from __future__ import annotations

import csv
import time


from results_fixtures import (OTHER_ROOM, SCANNET, SCANNET_LABELS, TOKEN, cluster, displaced,
                              write_obj_mtl_jpg, write_ply, write_textured_glb)

BATHROOM = "3rscan_0ad2d3a3/labels.instances.annotated.v2.ply"


def _folder(scans, tmp_path, scene_keys: dict[str, str]):
    """DIR/<method>/<scene>.<ext>: four methods of three rooms, written by other code."""
    from lasst.scene import load_scene

    root = tmp_path / "results"
    for method in ("remesh", "displace", "texpaint", "text2mesh"):
        (root / method).mkdir(parents=True)
    for source, key in scene_keys.items():
        room = load_scene(scans / source)
        v, f, c = room.vertices, room.faces, room.colors
        cv, cf, cc = cluster(v, f, c, 0.15)
        write_ply(root / "remesh" / f"{key}.ply", cv, cf, 1 - cc)
        write_ply(root / "displace" / f"{key}.ply", *cluster(displaced(v, f, 0.01), f, c, 0.15))
        write_textured_glb(root / "texpaint" / f"{key}.glb", cv, cf, cc)
        write_obj_mtl_jpg(root / "text2mesh", key, cv, cf, cc, seed=2)
    with open(root / "manifest.csv", "w", newline="") as fh:
        w = csv.writer(fh)
        w.writerow(["scene", "method", "prompt", "file"])
        for key in scene_keys.values():
            w.writerow(["", "", "floor=marble floor; wall=brick wall", f"text2mesh/{key}.obj"])
    return root


def test_a_folder_of_twelve_results_imports_once(fresh, client, served, scans, tmp_path,
                                                  capsys):
    from lasst.cli import main

    ids = {}
    for source, labels, name in ((SCANNET, SCANNET_LABELS, "scene0470_00"),
                                 (OTHER_ROOM, None, "apartment"),
                                 (BATHROOM, None, "bathroom_b")):
        files = [("mesh", ((scans / source).name, (scans / source).read_bytes()))]
        if labels:
            files.append(("labels", ((scans / labels).name, (scans / labels).read_bytes())))
        r = client.post("/scenes", data={"name": name}, files=files)
        assert r.status_code in (200, 201), r.text
        ids[name] = r.json()
    # Matched by name, by content hash and by id.
    keys = {SCANNET: "scene0470_00", OTHER_ROOM: ids["apartment"]["content_hash"][:16],
            BATHROOM: ids["bathroom_b"]["id"]}
    root = _folder(scans, tmp_path, keys)
    argv = ["study", "import", str(root), "--server", served, "--token", TOKEN,
            "--prompt", "floor=wooden floor"]
    start = time.perf_counter()
    assert main(argv) == 0
    first_s = time.perf_counter() - start
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 13, out
    assert all(line.startswith("stored   ") for line in out[:12]), out
    assert out[12] == "12 file(s): 12 stored, 0 already on the service, 0 refused"
    listed = {name: client.get(f"/scenes/{s['id']}/results").json() for name, s in ids.items()}
    assert all(page["total"] == 4 for page in listed.values()), listed
    t2m = [r for r in listed["scene0470_00"]["items"] if r["method"] == "text2mesh"][0]
    assert t2m["prompts"] == {"floor": "marble floor", "wall": "brick wall"}
    assert t2m["colour_kind"] == "texture" and len(t2m["files"]) == 3

    start = time.perf_counter()
    assert main(argv) == 0
    again_s = time.perf_counter() - start
    out = capsys.readouterr().out.splitlines()
    assert len(out) == 13 and all(line.startswith("already  ") for line in out[:12]), out
    assert out[12] == "12 file(s): 0 stored, 12 already on the service, 0 refused"
    assert all(client.get(f"/scenes/{s['id']}/results").json()["total"] == 4
               for s in ids.values())
    print(f"import of 12 results: {first_s:.1f} s, again {again_s:.1f} s")


def test_a_file_of_no_known_scene_is_refused_with_why(client, served, tmp_path, capsys):
    from lasst.cli import main

    root = tmp_path / "r"
    (root / "remesh").mkdir(parents=True)
    (root / "remesh" / "nowhere.ply").write_bytes(b"ply\n")
    code = main(["study", "import", str(root), "--server", served, "--token", TOKEN,
                 "--prompt", "floor=wooden floor"])
    out = capsys.readouterr().out.splitlines()
    assert code == 1
    assert out[0].startswith("refused  remesh/nowhere.ply: no scene on the service is named")
    assert out[-1] == "1 file(s): 0 stored, 0 already on the service, 1 refused"
