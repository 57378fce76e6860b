"""Decoded-size budgets of a scene file, checked before anything is decoded: texture texels,
vertices after a glTF's instancing, the size of a file an OBJ names; and the files an OBJ or a
glTF names are read only from beside it, with one answer whether or not they exist elsewhere."""
from __future__ import annotations

import io
import json
import struct
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from lasst.scene import SceneError, load_scene
from lasst.scene.budgets import LoadBudget

REPO = Path(__file__).resolve().parents[2]


def _glb(document: dict, binary: bytes) -> bytes:
    body = json.dumps(document).encode()
    body += b" " * (-len(body) % 4)
    binary += b"\x00" * (-len(binary) % 4)
    total = 12 + 8 + len(body) + 8 + len(binary)
    return (b"glTF" + struct.pack("<II", 2, total) + struct.pack("<I", len(body)) + b"JSON"
            + body + struct.pack("<I", len(binary)) + b"BIN\x00" + binary)


def _grid(n: int) -> tuple[np.ndarray, np.ndarray]:
    """An open, single-sided ``n x n`` grid (a floor patch): vertices and triangles."""
    xs, ys = np.meshgrid(np.arange(n, dtype=np.float32), np.arange(n, dtype=np.float32))
    v = np.stack([xs.ravel(), np.zeros(n * n, np.float32), ys.ravel()], 1) * 0.05
    i = np.arange(n * n).reshape(n, n)
    a, b, c, d = i[:-1, :-1].ravel(), i[:-1, 1:].ravel(), i[1:, :-1].ravel(), i[1:, 1:].ravel()
    f = np.concatenate([np.stack([a, b, c], 1), np.stack([b, d, c], 1)]).astype(np.uint32)
    return v, f


def _mesh_document(v: np.ndarray, f: np.ndarray, extra_binary: bytes = b"",
                   uv=None) -> tuple[dict, bytes]:
    pos, idx = v.astype(np.float32).tobytes(), f.astype(np.uint32).tobytes()
    views = [{"buffer": 0, "byteOffset": 0, "byteLength": len(pos)},
             {"buffer": 0, "byteOffset": len(pos), "byteLength": len(idx)}]
    accessors = [{"bufferView": 0, "componentType": 5126, "count": len(v), "type": "VEC3",
                  "min": v.min(0).tolist(), "max": v.max(0).tolist()},
                 {"bufferView": 1, "componentType": 5125, "count": f.size, "type": "SCALAR"}]
    binary = pos + idx
    attributes = {"POSITION": 0}
    if uv is not None:
        raw = uv.astype(np.float32).tobytes()
        views.append({"buffer": 0, "byteOffset": len(binary), "byteLength": len(raw)})
        accessors.append({"bufferView": 2, "componentType": 5126, "count": len(uv), "type": "VEC2"})
        attributes["TEXCOORD_0"] = 2
        binary += raw
    doc = {"asset": {"version": "2.0"}, "bufferViews": views, "accessors": accessors,
           "meshes": [{"primitives": [{"attributes": attributes, "indices": 1}]}]}
    if extra_binary:
        views.append({"buffer": 0, "byteOffset": len(binary), "byteLength": len(extra_binary)})
        binary += extra_binary
    doc["buffers"] = [{"byteLength": len(binary) + (-len(binary) % 4)}]
    return doc, binary


def textured_glb(path: Path, side: int) -> Path:
    """A small GLB whose one texture is ``side x side`` texels (a flat colour: tiny as PNG)."""
    from PIL import Image

    png = io.BytesIO()
    Image.new("RGB", (side, side), (180, 120, 60)).save(png, format="PNG", optimize=True)
    v, f = _grid(8)
    uv = v[:, [0, 2]] / max(float(v.max()), 1e-6)
    doc, binary = _mesh_document(v, f, png.getvalue(), uv=uv)
    doc["images"] = [{"bufferView": len(doc["bufferViews"]) - 1, "mimeType": "image/png"}]
    doc["textures"] = [{"source": 0}]
    doc["materials"] = [{"pbrMetallicRoughness": {"baseColorTexture": {"index": 0}}}]
    doc["meshes"][0]["primitives"][0]["material"] = 0
    doc["nodes"] = [{"mesh": 0}]
    doc["scenes"] = [{"nodes": [0]}]
    doc["scene"] = 0
    path.write_bytes(_glb(doc, binary))
    return path


def instanced_glb(path: Path, instances: int, grid: int = 35) -> Path:
    """One ``grid x grid`` mesh placed ``instances`` times by nodes (about 1,200 vertices each)."""
    v, f = _grid(grid)
    doc, binary = _mesh_document(v, f)
    doc["nodes"] = [{"mesh": 0, "translation": [float(i % 100) * 2, 0.0, float(i // 100) * 2]}
                    for i in range(instances)]
    doc["scenes"] = [{"nodes": list(range(instances))}]
    doc["scene"] = 0
    path.write_bytes(_glb(doc, binary))
    return path


def _peak_growth_mb(path: Path, budget: str) -> tuple[float, str]:
    """Load ``path`` in a fresh process under ``budget`` (a LoadBudget expression); its peak
    memory growth during the load (MiB) and the error it gave."""
    code = textwrap.dedent(f"""
        import json, sys
        from lasst.scene import SceneError, load_scene
        from lasst.scene.budgets import LoadBudget
        import trimesh, PIL.Image, numpy  # what the load imports, before the baseline

        def field(name):
            for line in open("/proc/self/status"):
                if line.startswith(name + ":"):
                    return int(line.split()[1])
        base = field("VmRSS")
        open("/proc/self/clear_refs", "w").write("5")
        try:
            load_scene(sys.argv[1], budget={budget})
            error = ""
        except SceneError as exc:
            error = str(exc)
        print(json.dumps({{"growth_kb": field("VmHWM") - base, "error": error}}))
    """)
    out = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True, text=True,
                         cwd=REPO, timeout=300)
    assert out.returncode == 0, out.stderr[-2000:]
    result = json.loads(out.stdout.strip().splitlines()[-1])
    return result["growth_kb"] / 1024, result["error"]


def test_a_huge_texture_in_a_small_glb_is_refused_before_decoding(tmp_path):
    path = textured_glb(tmp_path / "big-texture.glb", 6000)
    assert path.stat().st_size < 400_000
    growth, error = _peak_growth_mb(path, "LoadBudget()")
    print(f"6000x6000 texture in {path.stat().st_size} bytes: refused, growth {growth:.1f} MB")
    assert "6000x6000" in error and "texels" in error and "budget" in error, error
    assert growth < 200, f"the refusal cost {growth:.0f} MB"
    # The budget is the caller's: a larger one loads the same file.
    scene = load_scene(path, budget=LoadBudget(max_texels=40_000_000))
    assert scene.texture is not None and scene.texture.image.shape[:2] == (6000, 6000)


def test_a_glb_instancing_one_mesh_5000_times_is_refused(tmp_path):
    path = instanced_glb(tmp_path / "instances.glb", 5000)
    assert path.stat().st_size < 1_000_000
    growth, error = _peak_growth_mb(path, "LoadBudget()")
    print(f"5,000 instances in {path.stat().st_size} bytes: refused, growth {growth:.1f} MB")
    assert "mesh instances" in error, error
    assert "vertices" in error and "budget" in error, error
    assert growth < 200, f"the refusal cost {growth:.0f} MB"
    small = load_scene(instanced_glb(tmp_path / "three.glb", 3), budget=LoadBudget())
    assert small.n_vertices == 3 * 35 * 35


def test_the_vertex_budget_is_the_callers(tmp_path):
    path = instanced_glb(tmp_path / "few.glb", 4)
    with pytest.raises(SceneError, match="vertices"):
        load_scene(path, budget=LoadBudget(max_vertices=4000))
    load_scene(path, budget=LoadBudget(max_vertices=5000))


def _obj(tmp_path: Path, mtllib: str) -> Path:
    v, f = _grid(6)
    lines = [f"mtllib {mtllib}"] + [f"v {x} {y} {z}" for x, y, z in v]
    lines += [f"vt {x} {z}" for x, _, z in v / v.max()]
    lines += [f"f {a + 1}/{a + 1} {b + 1}/{b + 1} {c + 1}/{c + 1}" for a, b, c in f]
    path = tmp_path / "scan.obj"
    path.write_text("\n".join(lines) + "\n")
    return path


def test_an_obj_reads_material_files_only_from_beside_it(tmp_path):
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    (elsewhere / "real.mtl").write_text("newmtl a\nKd 1 0 0\n")
    upload = tmp_path / "upload"
    upload.mkdir()
    answers = {}
    for name, lib in (("absolute existing", str(elsewhere / "real.mtl")),
                      ("absolute missing", str(elsewhere / "nope.mtl")),
                      ("system file", "/etc/passwd"), ("system missing", "/etc/nope"),
                      ("parent existing", "../elsewhere/real.mtl"),
                      ("parent missing", "../elsewhere/nope.mtl")):
        with pytest.raises(SceneError) as err:
            load_scene(_obj(upload, lib))
        answers[name] = str(err.value).replace(lib, "<name>")
    # One answer whether or not the file exists: the reply tells nothing of the disk.
    assert len(set(answers.values())) == 1, answers
    assert "beside" in next(iter(answers.values()))


def test_a_texture_an_mtl_names_elsewhere_is_refused_alike(tmp_path):
    upload = tmp_path / "upload"
    upload.mkdir()
    answers = set()
    for tex in ("/etc/passwd", "/etc/nope.png", "../x.png"):
        (upload / "scan.mtl").write_text(f"newmtl a\nKd 1 1 1\nmap_Kd -s 1 1 1 {tex}\n")
        with pytest.raises(SceneError) as err:
            load_scene(_obj(upload, "scan.mtl"))
        answers.add(str(err.value).replace(tex, "<name>"))
    assert len(answers) == 1, answers


def test_files_an_obj_names_have_a_size_cap(tmp_path):
    upload = tmp_path / "upload"
    upload.mkdir()
    with open(upload / "scan.mtl", "wb") as fh:
        fh.write(b"newmtl a\nKd 1 1 1\n")
        fh.write(b"# " + b"x" * (3 * 1024 * 1024) + b"\n")
    with pytest.raises(SceneError, match="larger than"):
        load_scene(_obj(upload, "scan.mtl"), budget=LoadBudget(max_side_file_bytes=1024 * 1024))


def test_a_glb_naming_a_file_elsewhere_is_refused(tmp_path):
    v, f = _grid(4)
    doc, binary = _mesh_document(v, f)
    doc["nodes"] = [{"mesh": 0}]
    doc["scenes"] = [{"nodes": [0]}]
    doc["images"] = [{"uri": "/etc/passwd"}]
    doc["textures"] = [{"source": 0}]
    path = tmp_path / "probe.glb"
    path.write_bytes(_glb(doc, binary))
    with pytest.raises(SceneError, match="beside"):
        load_scene(path)


# --- bombs whose header or lines decode to far more than the file weighs ------------------------
def index_bomb_glb(path: Path, indices: int = 30_000_000) -> Path:
    """A GLB of about 1.5 KB whose index accessor has no bufferView (a decoder fills it with
    zeros) but claims ``indices`` indices: 10 M degenerate faces from nothing."""
    v, f = _grid(4)
    doc, binary = _mesh_document(v, f)
    doc["accessors"][1] = {"componentType": 5125, "count": indices, "type": "SCALAR"}
    doc["nodes"] = [{"mesh": 0}]
    doc["scenes"] = [{"nodes": [0]}]
    path.write_bytes(_glb(doc, binary))
    return path


def wide_line_obj(path: Path, lines: int = 20_000, width: int = 2_500) -> Path:
    """``lines`` lines ``v 0 0 0``, one ``v`` line of ``width`` numbers and one face (161 KB):
    a reader padding every line to the longest asks for lines x width x 8 bytes."""
    body = "v 0 0 0\n" * lines + "v " + " ".join(["0"] * width) + "\nf 1 2 3\n"
    path.write_text(body)
    return path


def draco_glb(path: Path) -> Path:
    """A GLB whose one primitive is Draco-compressed (its accessors have no bufferView)."""
    v, f = _grid(6)
    doc, binary = _mesh_document(v, f)
    doc["accessors"] = [{"componentType": 5126, "count": len(v), "type": "VEC3",
                         "min": [0, 0, 0], "max": [1, 1, 1]},
                        {"componentType": 5125, "count": f.size, "type": "SCALAR"}]
    doc["meshes"][0]["primitives"][0]["extensions"] = {"KHR_draco_mesh_compression": {
        "bufferView": 0, "attributes": {"POSITION": 0}}}
    doc["extensionsUsed"] = ["KHR_draco_mesh_compression"]
    doc["extensionsRequired"] = ["KHR_draco_mesh_compression"]
    doc["nodes"] = [{"mesh": 0}]
    doc["scenes"] = [{"nodes": [0]}]
    path.write_bytes(_glb(doc, binary))
    return path


def test_an_index_accessor_without_a_buffer_view_is_counted(tmp_path):
    path = index_bomb_glb(tmp_path / "indices.glb")
    assert path.stat().st_size < 2000
    growth, error = _peak_growth_mb(path, "LoadBudget()")
    print(f"30 M indices in {path.stat().st_size} bytes: refused, growth {growth:.1f} MB")
    assert "10,000,000 faces" in error and "budget of 8,000,000 faces" in error, error
    assert growth < 100, f"the refusal cost {growth:.0f} MB"


def test_decoded_bytes_of_every_placed_accessor_are_counted(tmp_path):
    """5,000 instances of a 24x24 grid stay under the vertex budget (2.9 M) but decode to more
    arrays than the budget allows."""
    path = instanced_glb(tmp_path / "instances.glb", 5000, grid=24)
    with pytest.raises(SceneError, match=r"decodes to [\d,]+ MiB of arrays once its 5,000 mesh "
                                         r"instances are placed, more than the budget of 128 MiB"):
        load_scene(path, budget=LoadBudget(max_decoded_bytes=128 * 2**20))


def test_an_obj_line_of_2500_numbers_is_refused_before_any_array(tmp_path):
    path = wide_line_obj(tmp_path / "wide.obj")
    growth, error = _peak_growth_mb(path, "LoadBudget()")
    print(f"an OBJ of {path.stat().st_size} bytes with one line of 2,500 numbers: refused, "
          f"growth {growth:.1f} MB")
    assert "vertex 20,001 has 2,500 numbers" in error.replace("20001", "20,001"), error
    assert growth < 60, f"the refusal cost {growth:.0f} MB"


def test_an_obj_over_the_decoded_budget_names_it(tmp_path):
    path = tmp_path / "big.obj"
    path.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\n" * 2000 + "f 1 2 3\n" * 2000)
    with pytest.raises(SceneError, match=r"more than the budget of 0 MiB \(raise X to allow"):
        load_scene(path, budget=LoadBudget(max_decoded_bytes=100_000, decoded_setting="X"))
    assert load_scene(path, budget=LoadBudget()).n_vertices == 6000


def test_a_glb_requiring_an_extension_lasst_cannot_decode_is_refused(tmp_path):
    with pytest.raises(SceneError, match="requires the glTF extension "
                                         "'KHR_draco_mesh_compression', which lasst cannot decode"):
        load_scene(draco_glb(tmp_path / "draco.glb"))
    v, f = _grid(4)
    doc, binary = _mesh_document(v, f)
    doc["nodes"], doc["scenes"] = [{"mesh": 0}], [{"nodes": [0]}]
    doc["extensionsRequired"] = ["KHR_mesh_quantization"]
    (tmp_path / "quantized.glb").write_bytes(_glb(doc, binary))
    with pytest.raises(SceneError, match="KHR_mesh_quantization"):
        load_scene(tmp_path / "quantized.glb")
    doc["extensionsRequired"] = ["KHR_materials_pbrSpecularGlossiness"]
    (tmp_path / "gloss.glb").write_bytes(_glb(doc, binary))
    assert load_scene(tmp_path / "gloss.glb").n_vertices == 16
