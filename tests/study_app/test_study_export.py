import gzip
import struct

import numpy as np
import pytest
import trimesh

from study_app.export import (MeshExportError, glb_bytes, obj_to_glb_gz, parse_glb, read_obj,
                              srgb_to_linear)


def write_obj(path, v, f, c):
    with open(path, "w") as fh:
        for p, col in zip(v, c):
            fh.write(f"v {p[0]} {p[1]} {p[2]} {col[0]} {col[1]} {col[2]}\n")
        for a, b, d in f:
            fh.write(f"f {a + 1} {b + 1} {d + 1}\n")


def box(n=0):
    m = trimesh.creation.box(extents=(4.0, 3.0, 2.5))
    v = np.asarray(m.vertices)
    f = np.asarray(m.faces)
    rng = np.random.default_rng(n)
    c = rng.random((len(v), 3)).astype(np.float32)
    return v, f, c


def test_obj_roundtrip_to_glb(tmp_path):
    v, f, c = box()
    write_obj(tmp_path / "scene.obj", v, f, c)
    v2, f2, c2 = read_obj(tmp_path / "scene.obj")
    assert np.allclose(v2, v) and (f2 == f).all() and np.allclose(c2, c, atol=1e-6)
    out = obj_to_glb_gz(tmp_path / "scene.obj", tmp_path / "cache" / "x.glb.gz")
    data = gzip.decompress(out.read_bytes())
    doc, binary = parse_glb(data)
    acc = doc["accessors"]
    assert acc[0]["count"] == len(v) and acc[2]["count"] == f.size
    pos = np.frombuffer(binary, "<f4", len(v) * 3, 0).reshape(-1, 3)
    col = np.frombuffer(binary, "<u2", len(v) * 4, len(v) * 12).reshape(-1, 4)
    idx = np.frombuffer(binary, "<u4", f.size, len(v) * 20).reshape(-1, 3)
    assert np.allclose(pos, v, atol=1e-6)
    assert (idx == f).all()
    assert np.allclose(col[:, :3] / 65535.0, srgb_to_linear(c), atol=1e-4)
    assert (col[:, 3] == 65535).all()
    # Every bufferView offset is 4-byte aligned (glTF rule for vertex attributes).
    assert all(bv["byteOffset"] % 4 == 0 for bv in doc["bufferViews"])


def test_trimesh_reads_our_glb(tmp_path):
    v, f, c = box(1)
    data = glb_bytes(v, f, c)
    scene = trimesh.load(trimesh.util.wrap_as_stream(data), file_type="glb", force="scene")
    mesh = list(scene.geometry.values())[0]
    assert len(mesh.faces) == len(f)
    assert np.allclose(np.sort(mesh.vertices, axis=0), np.sort(v, axis=0), atol=1e-5)


def test_obj_variants(tmp_path):
    p = tmp_path / "q.obj"
    p.write_text("# quad\nv 0 0 0 255 0 0\nv 1 0 0 0 255 0\nv 1 1 0 0 0 255\nv 0 1 0 10 10 10\n"
                 "vt 0 0\nf 1/1/1 2/1/1 3//1 4\nf -4 -2 -1\n")
    v, f, c = read_obj(p)
    assert f.tolist() == [[0, 1, 2], [0, 2, 3], [0, 2, 3]]
    assert np.allclose(c[0], [1, 0, 0])


@pytest.mark.parametrize("text,msg", [
    ("", "no vertex"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\n", "no faces"),
    ("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 9\n", "uses vertex index 9, but the file defines only 3"),
    ("v 0 0 x\n", "vertex 1 is not numeric"),
    ("v 0 0 0\nv 1 0 0\nf 1 2\n", "face 1 has 2 vertices; a face needs at least 3"),
])
def test_bad_obj(tmp_path, text, msg):
    p = tmp_path / "bad.obj"
    p.write_text(text)
    with pytest.raises(MeshExportError, match=msg):
        read_obj(p)


def test_compression_helps(tmp_path):
    m = trimesh.creation.icosphere(subdivisions=5)
    c = np.tile(np.array([[0.8, 0.4, 0.2]], np.float32), (len(m.vertices), 1))
    raw = glb_bytes(m.vertices, m.faces, c)
    assert len(gzip.compress(raw)) < 0.7 * len(raw)
    assert struct.unpack_from("<I", raw, 8)[0] == len(raw)
