"""Styled textures of a textured scan: residual transfer keeps the texture's detail and leaves
every texel off the styled faces as it was; the GLB passes the Khronos validator."""

import dataclasses
import json
import shutil
import subprocess
from pathlib import Path

import numpy as np
import pytest

from lasst.cli import main
from lasst.scene import load_scene
from lasst.scene.export import bake_colors, parse_glb
from lasst.scene.texel import (TEXTURED_FILES, high_frequency_energy, residual_texture,
                               resample_textured_glb, textured_glb_bytes, uv_texel_hits)
from lasst.scene.textured import sample_texture
from lasst.testing.synthetic_scans import make_scan_room, write_scan_glb
from lasst.testing.synthetic_textures import detailed_scan_room

ROOT = Path(__file__).resolve().parents[2]
VALIDATOR = ROOT / "scripts" / "validate-gltf.cjs"
SCALE = 4          # the atlas is 4x the synthetic room's: 2048², 256 texels a surface
TILE = 64 * SCALE


def detailed_room(seed: int = 5):
    """A scan-like room (single-sided walls, one chart a surface, seams between them) over
    coarse 1 m faces, its texture a 2048² atlas whose every chart holds a one-texel pattern:
    detail the 5 x 4 floor quads' vertices cannot carry."""
    return detailed_scan_room(seed=seed, scale=SCALE)


def floor_tile_mask(shape) -> np.ndarray:
    """The floor's chart (the atlas's first tile) and its margin."""
    mask = np.zeros(shape[:2], dtype=bool)
    mask[:TILE, :TILE] = True
    return mask


def floor_interior(shape) -> np.ndarray:
    """Texels well inside the floor's chart (away from its edge and margin)."""
    mask = np.zeros(shape[:2], dtype=bool)
    mask[16:TILE - 16, 16:TILE - 16] = True
    return mask


def validate(path: Path) -> dict:
    node = shutil.which("node")
    if node is None or not (ROOT / "node_modules" / "gltf-validator").is_dir():
        pytest.fail("the glTF validator needs node and `npm install` (gltf-validator is a "
                    "devDependency in package.json)")
    done = subprocess.run([node, str(VALIDATOR), str(path)], capture_output=True, text=True,
                          timeout=120)
    if done.returncode not in (0, 1):
        raise RuntimeError(f"validator failed to run: {done.stderr.strip()}")
    return json.loads(done.stdout.splitlines()[0])


@pytest.fixture(scope="module")
def room():
    return detailed_room()


@pytest.fixture(scope="module")
def scene(room, tmp_path_factory):
    return load_scene(write_scan_glb(room, tmp_path_factory.mktemp("in") / "room.glb"))


def _restyled(room, scene):
    after = scene.colors.copy()
    floor = room.labels == 2
    after[floor] = np.clip(after[floor] * np.array([1.3, 0.7, 0.45]) + 0.05, 0, 1)
    return after


def test_residual_keeps_detail_and_every_other_texel(room, scene):
    after = _restyled(room, scene)
    image = scene.texture.image
    styled = residual_texture(scene.texture.uv, scene.faces, image, scene.colors, after)
    assert styled.shape == image.shape and styled.dtype == np.uint8
    outside = ~floor_tile_mask(image.shape)
    assert np.array_equal(styled[outside], image[outside])        # bit for bit
    inner = floor_interior(image.shape)
    assert (styled[inner] != image[inner]).any(axis=1).mean() > 0.95
    # the floor's colour moved as its vertices did (red up, blue down)
    mean_in, mean_out = image[inner].mean(0), styled[inner].mean(0)
    assert mean_out[0] > mean_in[0] + 5 and mean_out[2] < mean_in[2] - 20
    kept = high_frequency_energy(styled, inner) / high_frequency_energy(image, inner)
    baked = bake_colors(scene.texture.uv, scene.faces, after, image.shape[:2])
    blurred = high_frequency_energy(baked, inner) / high_frequency_energy(image, inner)
    assert kept >= 0.9, kept
    assert blurred < 0.05, blurred           # what --bake-texture gives: the detail is gone


def test_texels_on_any_other_face_are_never_touched_at_a_shared_edge():
    """One chart holding a styled and an unstyled face side by side: texels whose centres lie
    only in the unstyled face keep their bytes, the gutter around the chart takes the change."""
    uv = np.array([[0.25, 0.25], [0.5, 0.25], [0.5, 0.75], [0.25, 0.75], [0.75, 0.25],
                   [0.75, 0.75]])
    faces = np.array([[0, 1, 2], [0, 2, 3], [1, 4, 5], [1, 5, 2]])
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (64, 64, 3), dtype=np.uint8)
    before = sample_texture(image, uv)
    after = before.copy()
    after[[0, 3]] = np.clip(after[[0, 3]] + 0.3, 0, 1)    # vertices only the left quad has
    styled = residual_texture(uv, faces, image, before, after)
    right = uv_texel_hits(uv, faces, (64, 64), np.array([False, False, True, True]))
    left = uv_texel_hits(uv, faces, (64, 64), np.array([True, True, False, False]))
    only_right = set(zip(right.rows, right.cols)) - set(zip(left.rows, left.cols))
    r, c = np.array(sorted(only_right)).T
    assert np.array_equal(styled[r, c], image[r, c])
    assert (styled[left.rows, left.cols] != image[left.rows, left.cols]).any()
    # two gutter rings left of the chart (no face there) moved with it; the third did not
    chart_left = int(left.cols.min())
    assert (styled[24:40, chart_left - 2] != image[24:40, chart_left - 2]).any()
    assert np.array_equal(styled[:, :chart_left - 2], image[:, :chart_left - 2])


def test_stylize_writes_textured_glb_and_obj(room, tmp_path, tiny_clip_dir):
    """The CLI on the textured scan with --prompt floor=...: styled_texture.glb/.obj at the
    input's resolution on its UVs, nothing off the floor changed, detail kept, GLB valid."""
    glb = write_scan_glb(room, tmp_path / "room.glb")
    labels = tmp_path / "labels.txt"
    np.savetxt(labels, room.labels, fmt="%d")
    out = tmp_path / "out"
    assert main(["stylize", str(glb), "--labels", str(labels), "--prompt",
                 "floor=a bright orange floor", "--clip", str(tiny_clip_dir), "--iterations",
                 "4", "--image-size", "64", "--device", "cpu", "--lr", "0.003",
                 "--bake-texture", "--quiet", "-o", str(out)]) == 0
    for name in TEXTURED_FILES.values():
        assert (out / name).is_file(), name
    import trimesh

    mesh = trimesh.load(str(out / TEXTURED_FILES["glb"]), force="mesh", process=False)
    got = np.asarray(mesh.visual.material.baseColorTexture.convert("RGB"))
    assert got.shape == room.image.shape
    assert np.abs(np.asarray(mesh.visual.uv) - room.uv).max() < 1e-6
    outside = ~floor_tile_mask(got.shape)
    assert np.array_equal(got[outside], room.image[outside])
    inner = floor_interior(got.shape)
    assert (got[inner] != room.image[inner]).any(axis=1).mean() > 0.5
    # a style that drives a channel to 0 or 1 clamps the detail there (docs/method.md); this
    # one stays inside the range, so the detail must survive
    assert high_frequency_energy(got, inner) >= 0.9 * high_frequency_energy(room.image, inner)
    obj = trimesh.load(str(out / TEXTURED_FILES["obj"]), force="mesh", process=False)
    assert len(obj.vertices) == len(room.vertices)
    assert np.array_equal(np.asarray(obj.visual.material.image.convert("RGB")), got)
    report = validate(out / TEXTURED_FILES["glb"])
    assert report["errors"] == 0, report["messages"]


def test_validator_reports_a_broken_glb(scene, tmp_path):
    """The validator test can fail: a GLB whose index accessor points past its vertices."""
    data = textured_glb_bytes(scene, scene.texture.image)
    doc, binary = parse_glb(data)
    good = tmp_path / "good.glb"
    good.write_bytes(data)
    assert validate(good)["errors"] == 0
    raw = bytearray(data)
    indices = doc["accessors"][doc["meshes"][0]["primitives"][0]["indices"]]
    view = doc["bufferViews"][indices["bufferView"]]
    start = 20 + int.from_bytes(raw[12:16], "little") + 8 + view["byteOffset"]
    raw[start:start + 4] = (10**8).to_bytes(4, "little")
    bad = tmp_path / "bad.glb"
    bad.write_bytes(bytes(raw))
    assert validate(bad)["errors"] > 0


def test_resample_gives_one_texture_size(scene, tmp_path):
    data = textured_glb_bytes(scene, scene.texture.image)
    small = resample_textured_glb(data, 512)
    doc, binary = parse_glb(small)
    view = doc["bufferViews"][doc["images"][0]["bufferView"]]
    from PIL import Image
    import io

    with Image.open(io.BytesIO(binary[view["byteOffset"]:view["byteOffset"]
                                      + view["byteLength"]])) as im:
        assert im.size == (512, 512)
    old_doc, _ = parse_glb(data)
    assert doc["accessors"] == old_doc["accessors"]
    (tmp_path / "small.glb").write_bytes(small)
    assert validate(tmp_path / "small.glb")["errors"] == 0
    with pytest.raises(ValueError, match="size must be a whole number"):
        resample_textured_glb(data, 0)


def test_color_space_texture_runs_end_to_end(room, tmp_path, tiny_clip_dir):
    """color_space=texture styles the floor's texels through its UVs: the styled texture keeps
    the atlas's detail, the other texels keep their bytes, the GLB is valid."""
    glb = write_scan_glb(room, tmp_path / "room.glb")
    labels = tmp_path / "labels.txt"
    np.savetxt(labels, room.labels, fmt="%d")
    out = tmp_path / "out"
    assert main(["stylize", str(glb), "--labels", str(labels), "--prompt",
                 "floor=a bright orange floor", "--clip", str(tiny_clip_dir), "--iterations",
                 "4", "--image-size", "64", "--device", "cpu", "--lr", "0.003",
                 "--color-space", "texture", "--texel-budget", "4096", "--quiet",
                 "-o", str(out)]) == 0
    from PIL import Image

    got = np.asarray(Image.open(out / TEXTURED_FILES["png"]).convert("RGB"))
    assert got.shape == room.image.shape
    outside = ~floor_tile_mask(got.shape)
    assert np.array_equal(got[outside], room.image[outside])
    inner = floor_interior(got.shape)
    assert (got[inner] != room.image[inner]).any(axis=1).mean() > 0.5
    assert high_frequency_energy(got, inner) >= 0.9 * high_frequency_energy(room.image, inner)
    assert validate(out / TEXTURED_FILES["glb"])["errors"] == 0
    report = json.loads((out / "report.json").read_text())
    assert report["settings"]["color_space"] == "texture"


def test_color_space_texture_refuses_a_scan_without_uvs(tmp_path, tiny_clip_dir):
    from lasst.testing.synthetic_scans import write_scan_ply

    room = make_scan_room(seed=1, step=1.0)
    ply = write_scan_ply(room, tmp_path / "room.ply", textured=False)
    labels = tmp_path / "labels.txt"
    np.savetxt(labels, room.labels, fmt="%d")
    rc = main(["stylize", str(ply), "--labels", str(labels), "--prompt", "floor=wood",
               "--clip", str(tiny_clip_dir), "--iterations", "1", "--image-size", "32",
               "--device", "cpu", "--color-space", "texture", "--quiet",
               "-o", str(tmp_path / "out")])
    assert rc != 0
    assert not (tmp_path / "out").exists()


def test_a_4096_atlas_loads_under_the_default_budget(tmp_path):
    """An ordinary phone-scan atlas (4096², noise: it does not compress) loads with the default
    budget; the load's peak memory growth in a fresh process stays within 400 MiB."""
    import subprocess
    import sys
    import textwrap

    from lasst.scene.budgets import LoadBudget

    assert LoadBudget().max_texels >= 4096 * 4096
    room = make_scan_room(seed=2, step=1.0)
    rng = np.random.default_rng(0)
    image = rng.integers(0, 256, (4096, 4096, 3), dtype=np.uint8)
    path = write_scan_glb(dataclasses.replace(room, image=image), tmp_path / "atlas.glb")
    code = textwrap.dedent("""
        import json, sys
        from lasst.scene import load_scene
        from lasst.scene.budgets import LoadBudget
        import trimesh, PIL.Image, numpy

        def field(name):
            for line in open("/proc/self/status"):
                if line.startswith(name + ":"):
                    return int(line.split()[1])
        base = field("VmRSS")
        open("/proc/self/clear_refs", "w").write("5")
        scene = load_scene(sys.argv[1], budget=LoadBudget())
        print(json.dumps({"growth_kb": field("VmHWM") - base,
                          "shape": list(scene.texture.image.shape)}))
    """)
    done = subprocess.run([sys.executable, "-c", code, str(path)], capture_output=True,
                          text=True, cwd=ROOT, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    result = json.loads(done.stdout.strip().splitlines()[-1])
    growth = result["growth_kb"] / 1024
    print(f"4096² atlas GLB of {path.stat().st_size / 2**20:.1f} MiB: peak growth {growth:.0f} MiB")
    assert result["shape"] == [4096, 4096, 3]
    assert growth < 400, growth


def test_an_obj_with_a_vertex_on_no_face_keeps_its_uvs(tmp_path):
    """A scanner's OBJ (the phone scan's export does this) lists a vertex no face uses: the
    texture and its UVs still come through, with a warning about the vertex order."""
    from PIL import Image

    Image.fromarray(np.random.default_rng(0).integers(0, 256, (16, 16, 3), dtype=np.uint8)
                    ).save(tmp_path / "t.png")
    (tmp_path / "m.mtl").write_text("newmtl a\nKd 1 1 1\nmap_Kd t.png\n")
    (tmp_path / "s.obj").write_text(
        "mtllib m.mtl\nusemtl a\nv 0 0 0\nv 5 5 5\nv 1 0 0\nv 0 1 0\nv 1 1 0\n"
        "vt 0 0\nvt 0.5 0.5\nvt 1 0\nvt 0 1\nvt 1 1\nf 1/1 3/3 4/4\nf 3/3 5/5 4/4\n")
    scene = load_scene(tmp_path / "s.obj")
    assert scene.texture is not None and scene.texture.image.shape == (16, 16, 3)
    assert len(scene.texture.uv) == scene.n_vertices
    assert any("vertices on no face" in w for w in scene.warnings)


def test_a_face_on_the_atlas_edge_keeps_its_texels():
    """UVs of exactly 1.0 (a chart on the atlas's right or top edge) stay in this tile; UVs a
    whole tile away (REPEAT) land on the same texels."""
    faces = np.array([[0, 1, 2]])
    uv = np.array([[1.0, 1.0], [0.5, 0.5], [1.0, 0.5]])
    hits = uv_texel_hits(uv, faces, (8, 8))
    assert len(hits) == 10
    moved = uv_texel_hits(uv + [2.0, -1.0], faces, (8, 8))
    assert sorted(zip(moved.rows, moved.cols)) == sorted(zip(hits.rows, hits.cols))
