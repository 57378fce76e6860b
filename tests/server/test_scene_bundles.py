"""A mesh with the files it names, through ``POST /scenes``: a textured OBJ as three files (the
mesh and repeated ``files`` parts) or as one zip is stored with every file under its own name
and read textured; the two are one scene (content-addressed on the files, not on the zip's
bytes). Hostile zips (names leading out, absolute names, links, encrypted members, too many
members, a bomb past the upload cap, no zip at all) and bad side files are refused with one
sentence, leaving no row and no file. On an object store a copy of the mesh fetches its files."""
from __future__ import annotations

import io
import json
import stat
import uuid
import zipfile
from pathlib import Path

import numpy as np
import pytest

from lasst_server_testlib import distinct_copy
from test_storage_s3 import s3_server, s3_storage  # noqa: F401 - the moto server's fixtures

@pytest.fixture(scope="module")
def textured_obj(tmp_path_factory):
    """A small synthetic textured scan: room.obj + room.mtl + room.png (about 300 KB)."""
    from lasst.testing.synthetic_scans import make_scan_room, write_scan_obj

    room = make_scan_room(seed=3, step=0.5)
    obj = write_scan_obj(room, tmp_path_factory.mktemp("textured") / "room.obj")
    return room, obj, obj.with_suffix(".mtl"), obj.with_suffix(".png")


def _parts(obj: bytes, mtl: Path, png: Path, mesh_name: str = "room.obj"):
    return [("mesh", (mesh_name, obj)), ("files", (mtl.name, mtl.read_bytes())),
            ("files", (png.name, png.read_bytes()))]


def _zip(members: dict[str, bytes]) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        for name, data in members.items():
            z.writestr(name, data)
    return buf.getvalue()


def _one_sentence(r, *codes: int) -> str:
    assert r.status_code in codes, (r.status_code, r.text[:400])
    detail = r.json()["detail"]
    assert isinstance(detail, str) and 0 < len(detail) < 400 and "staging" not in detail, detail
    return detail


def _scene_dir(service, scene_id: str) -> set[str]:
    d = service.data_dir / "scenes" / scene_id
    return {p.relative_to(d).as_posix() for p in d.rglob("*") if p.is_file()}


def test_a_textured_obj_as_three_files_or_one_zip_is_one_textured_scene(pg_service,
                                                                        textured_obj):
    room, obj_path, mtl, png = textured_obj
    obj = distinct_copy(obj_path.read_bytes())
    data = {"labels": "auto", "dataset": "other"}
    first = pg_service.client.post("/scenes", files=_parts(obj, mtl, png), data=data)
    assert first.status_code == 201, first.text
    scene = first.json()
    assert scene["name"] == "room.obj"
    assert scene["num_vertices"] == len(room.vertices) and scene["has_colors"] is True
    assert {c["name"] for c in scene["categories"]} >= {"floor", "wall"}
    # labels=auto: no sentence saying the scene has no labels
    assert not [w for w in scene["warnings"] if "no semantic labels" in w], scene["warnings"]
    stored = _scene_dir(pg_service, scene["id"])
    assert {"room.obj", "room.mtl", "room.png", "side_files.json"} <= stored, stored
    assert json.loads((pg_service.data_dir / "scenes" / scene["id"] / "side_files.json")
                      .read_text()) == {"files": ["room.mtl", "room.png"]}

    # the viewer's GLB carries the texture's colours (every part its own tiles), not a grey
    import trimesh

    glb = pg_service.client.get(f"/scenes/{scene['id']}/mesh.glb")
    assert glb.status_code == 200
    loaded = trimesh.load(io.BytesIO(glb.content), file_type="glb", force="mesh", process=False)
    colours = np.asarray(loaded.visual.vertex_colors)[:, :3].astype(float)
    assert colours.std(axis=0).min() > 10, colours.std(axis=0)

    again = pg_service.client.post("/scenes", files=_parts(obj, mtl, png), data=data)
    assert again.status_code == 200 and again.json()["id"] == scene["id"], again.text
    # the same files zipped in a folder, with a resource fork macOS adds: the same scene
    zipped = _zip({"scan/room.obj": obj, "scan/room.mtl": mtl.read_bytes(),
                   "scan/room.png": png.read_bytes(), "__MACOSX/scan/._room.obj": b"x"})
    as_zip = pg_service.client.post("/scenes", files={"mesh": ("scan.zip", zipped)}, data=data)
    assert as_zip.status_code == 200 and as_zip.json()["id"] == scene["id"], as_zip.text

    # a zip under another name, with a file no mesh names: stored without it, with a warning
    junk = _zip({"room.obj": obj, "room.mtl": mtl.read_bytes(), "room.png": png.read_bytes(),
                 "notes.txt": b"scanned on Tuesday"})
    other = pg_service.client.post("/scenes", files={"mesh": ("scan.zip", junk)},
                                   data={**data, "name": f"zipped {uuid.uuid4().hex[:6]}"})
    assert other.status_code == 201, other.text
    assert any("notes.txt" in w and "not stored" in w for w in other.json()["warnings"])
    assert "notes.txt" not in _scene_dir(pg_service, other.json()["id"])


def test_a_missing_side_file_says_what_to_send(pg_service, textured_obj):
    _, obj_path, mtl, png = textured_obj
    obj = distinct_copy(obj_path.read_bytes())
    rows, files = pg_service.count_rows("scenes"), set(pg_service.stored_files())
    alone = pg_service.client.post("/scenes", files={"mesh": ("room.obj", obj)})
    detail = _one_sentence(alone, 422)
    assert "room.obj names the material file room.mtl, which is missing beside it" in detail
    assert "send the files the mesh names with it" in detail
    no_image = pg_service.client.post("/scenes", files=[("mesh", ("room.obj", obj)),
                                                        ("files", ("room.mtl", mtl.read_bytes()))])
    assert "names the texture room.png, which is missing" in _one_sentence(no_image, 422)
    assert pg_service.count_rows("scenes") == rows
    assert set(pg_service.stored_files()) == files


def _link_zip(obj: bytes) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z:
        z.writestr("room.obj", obj)
        link = zipfile.ZipInfo("room.png")
        link.create_system = 3
        link.external_attr = (stat.S_IFLNK | 0o777) << 16
        z.writestr(link, "/etc/passwd")
    return buf.getvalue()


def _encrypted_zip(obj: bytes) -> bytes:
    """room.png flagged encrypted (bit 0 of its flags, in its local and central headers):
    zipfile writes no encrypted members, so the flag is set in the bytes."""
    import struct

    data = bytearray(_zip({"room.obj": obj, "room.png": b"not really encrypted"}))
    for sig, flags_at, name_len_at, name_at in ((b"PK\x03\x04", 6, 26, 30),
                                                (b"PK\x01\x02", 8, 28, 46)):
        at = data.find(sig)
        while at >= 0:
            n = struct.unpack_from("<H", data, at + name_len_at)[0]
            if bytes(data[at + name_at:at + name_at + n]) == b"room.png":
                data[at + flags_at] |= 0x1
            at = data.find(sig, at + 4)
    return bytes(data)


def _bomb_zip(obj: bytes) -> bytes:
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w", zipfile.ZIP_DEFLATED) as z:
        z.writestr("room.obj", obj)
        z.writestr("room.png", b"\0" * (3 << 20))  # 3 MB unpacked, a few KB packed; cap 1 MB
    return buf.getvalue()


def _twice_zip(obj: bytes) -> bytes:
    import warnings

    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as z, warnings.catch_warnings():
        warnings.simplefilter("ignore")  # zipfile warns of the duplicate it writes
        z.writestr("room.obj", obj)
        z.writestr("room.png", b"a")
        z.writestr("room.png", b"b")
    return buf.getvalue()


def _many_zip(obj: bytes) -> bytes:
    return _zip({"room.obj": obj, **{f"t{i}.png": b"" for i in range(300)}})


HOSTILE_ZIPS = {
    "dot-dot": (lambda o: _zip({"room.obj": o, "../room.png": b"x"}), 422, "leads out"),
    "absolute": (lambda o: _zip({"room.obj": o, "/etc/room.png": b"x"}), 422, "absolute path"),
    "drive": (lambda o: _zip({"room.obj": o, "C:\\room.png": b"x"}), 422, "absolute path"),
    "link": (_link_zip, 422, "a link or special file"),
    "encrypted": (_encrypted_zip, 422, "encrypted"),
    "bomb": (_bomb_zip, 413, "more than the limit of 1 MB"),
    "many members": (_many_zip, 413, "301 members, more than the 256"),
    "two meshes": (lambda o: _zip({"a.obj": o, "b.obj": o}), 422, "several meshes (a.obj, b.obj)"),
    "no mesh": (lambda o: _zip({"room.png": b"x"}), 422, "holds no .ply, .obj, .glb or .gltf"),
    "back out": (lambda o: _zip({"room.obj": o, "x/../../room.png": b"x"}), 422, "leads out"),
    "twice": (_twice_zip, 422, "'room.png' more than once"),
    "not a zip": (lambda o: b"PK\x03\x04 but no archive follows", 422, "not a readable zip"),
}


@pytest.mark.parametrize("case", sorted(HOSTILE_ZIPS))
def test_a_hostile_zip_is_refused_and_leaves_nothing(pg_service, textured_obj, case):
    make, status, words = HOSTILE_ZIPS[case]
    obj = distinct_copy(textured_obj[1].read_bytes())
    rows, files = pg_service.count_rows("scenes"), set(pg_service.stored_files())
    r = pg_service.client.post("/scenes", files={"mesh": ("scan.zip", make(obj))})
    detail = _one_sentence(r, status)
    assert words in detail and "scan.zip" in detail, detail
    assert pg_service.count_rows("scenes") == rows
    assert set(pg_service.stored_files()) == files


@pytest.mark.parametrize("name,words", [
    ("../room.png", "leads out of the mesh's folder"),
    ("/tmp/room.png", "is an absolute path"),
    (".hidden.png", "is a hidden file"),
    ("room.obj", "is not a file a mesh names"),
    ("notes.txt", "is not a file a mesh names"),
])
def test_a_bad_side_file_is_refused_and_leaves_nothing(pg_service, textured_obj, name, words):
    _, obj_path, mtl, png = textured_obj
    obj = distinct_copy(obj_path.read_bytes())
    rows, files = pg_service.count_rows("scenes"), set(pg_service.stored_files())
    r = pg_service.client.post("/scenes", files=[("mesh", ("room.obj", obj)),
                                                 ("files", (name, b"x"))])
    assert words in _one_sentence(r, 422)
    both = pg_service.client.post("/scenes", files=[("mesh", ("scan.zip", _zip({"room.obj": obj}))),
                                                    ("files", ("room.mtl", mtl.read_bytes()))])
    assert "without files beside it" in _one_sentence(both, 422)
    twice = pg_service.client.post("/scenes", files=[("mesh", ("room.obj", obj)),
                                                     ("files", ("room.mtl", b"a")),
                                                     ("files", ("room.mtl", b"b"))])
    assert "is sent twice" in _one_sentence(twice, 422)
    assert pg_service.count_rows("scenes") == rows
    assert set(pg_service.stored_files()) == files


def test_more_parts_than_an_upload_may_have_is_a_413(pg_service, textured_obj):
    """Every part may become a file on disk: their number is bounded before the bytes are."""
    obj = distinct_copy(textured_obj[1].read_bytes())
    rows, files = pg_service.count_rows("scenes"), set(pg_service.stored_files())
    many = [("mesh", ("room.obj", obj))] + [("files", (f"t{i}.png", b"")) for i in range(400)]
    r = pg_service.client.post("/scenes", files=many)
    assert "parts" in _one_sentence(r, 413)
    assert pg_service.count_rows("scenes") == rows
    assert set(pg_service.stored_files()) == files


def test_an_object_store_copy_of_the_mesh_fetches_its_files(tmp_path, textured_obj,
                                                            s3_storage):  # noqa: F811
    """The worker and the viewer read a scene from local copies: on an object store the files
    its mesh names come beside the copy (side_files.json lists them), so it reads textured."""
    import datetime as dt

    from lasst.scene import load_scene

    from server.core.scene_files import SIDE_FILES_MANIFEST, load_scene_for_job
    from server.core.schemas import SceneStored

    room, obj, mtl, png = textured_obj
    staged = tmp_path / "staged"
    (staged / "tex").mkdir(parents=True)
    (staged / "room.obj").write_bytes(obj.read_bytes())
    (staged / "room.mtl").write_text(mtl.read_text().replace("map_Kd room.png",
                                                             "map_Kd tex/room.png"))
    (staged / "tex" / "room.png").write_bytes(png.read_bytes())
    (staged / SIDE_FILES_MANIFEST).write_text(json.dumps({"files": ["room.mtl", "tex/room.png"]}))
    scene_id = uuid.uuid4().hex
    s3_storage.put_dir(f"scenes/{scene_id}", staged)
    row = SceneStored(id=scene_id, dataset="other", name="room.obj",
                      mesh_path=f"scenes/{scene_id}/room.obj", labels_path=None,
                      predicted_labels_path=None, num_vertices=len(room.vertices),
                      num_faces=len(room.faces), has_colors=True, categories=[],
                      predicted_categories=None, warnings=[], created_at=dt.datetime.now())
    scene = load_scene_for_job(s3_storage, row, "gt")
    local = load_scene(obj)
    assert scene.texture is not None
    np.testing.assert_allclose(scene.colors, local.colors, atol=1e-6)



def test_a_gltf_with_its_buffers_in_a_zip_is_read_as_the_glb(pg_service, tmp_path):
    """A glTF names its buffers (.bin) beside it: zipped together they are one scene, read as
    the same room's GLB is."""
    import trimesh

    from lasst.testing.synthetic_scans import make_scan_room, write_scan_glb

    room = make_scan_room(seed=uuid.uuid4().int % 1000, step=0.5)
    glb = write_scan_glb(room, tmp_path / "room.glb")
    parts = trimesh.load(glb, force="scene", process=False).export(file_type="gltf")
    assert len(parts) > 2 and "model.gltf" in parts
    r = pg_service.client.post("/scenes", files={"mesh": ("export.zip", _zip(parts))})
    assert r.status_code == 201, r.text
    scene = r.json()
    assert scene["name"] == "model.gltf" and scene["has_colors"] is True
    as_glb = pg_service.client.post("/scenes", files={"mesh": ("room.glb", glb.read_bytes())})
    assert as_glb.status_code == 201, as_glb.text
    assert (scene["num_vertices"], scene["num_faces"]) == (as_glb.json()["num_vertices"],
                                                           as_glb.json()["num_faces"])
    assert len(_scene_dir(pg_service, scene["id"])) == len(parts) + 1  # and side_files.json


PHONE_SCAN = Path(__file__).resolve().parents[2] / ".." / "shared" / "scans" / "phonescan_washroom"


@pytest.mark.slow
@pytest.mark.skipif(not (PHONE_SCAN / "textured_output.obj").is_file(),
                    reason="the phone scan ../shared/scans/phonescan_washroom is not here")
def test_a_phone_scan_as_three_files_and_as_a_zip(pg_service, tmp_path):
    """3D Scanner App's export (textured_output.obj + .mtl + an 8192² .jpg, 11 MB), read from
    where it lies: its three files, then a zip of them, are one scene, y up by the app's file
    name (which the stored mesh keeps)."""
    from lasst_server_testlib import start_api, stop_proc

    import httpx

    env = dict(pg_service.env, LASST_MAX_UPLOAD_MB="64", LASST_MAX_TEXTURE_MPX="70")
    proc, url = start_api(env, tmp_path / "api.log")
    try:
        client = httpx.Client(base_url=url, headers=pg_service.client.headers, timeout=300)
        names = ("textured_output.obj", "textured_output.mtl", "textured_output.jpg")
        blobs = {n: (PHONE_SCAN / n).read_bytes() for n in names}
        name = f"washroom {uuid.uuid4().hex[:6]}"
        files = [("mesh", (names[0], blobs[names[0]]))] + [
            ("files", (n, blobs[n])) for n in names[1:]]
        first = client.post("/scenes", files=files, data={"name": name, "labels": "auto"})
        assert first.status_code == 201, first.text
        scene = first.json()
        assert scene["has_colors"] and scene["num_vertices"] > 10_000
        assert scene["labels_provenance"]["structure"]["up_axis"] == "+y", scene
        zipped = client.post("/scenes", files={"mesh": ("washroom.zip", _zip(blobs))},
                             data={"name": name, "labels": "auto"})
        assert zipped.status_code == 200 and zipped.json()["id"] == scene["id"], zipped.text
    finally:
        stop_proc(proc)
