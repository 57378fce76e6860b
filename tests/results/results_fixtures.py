"""Results of the real scans as other methods' code writes them (imported by module name).

None of these files is written by lasst: trimesh exports the PLY and the GLB, the OBJ, its MTL
and JPG are written here as text and by PIL, and the topology is changed the way other methods
change it (vertex clustering, a UV atlas by xatlas, displacement along the normals). They carry
real exporters' habits: trimesh's GLB keeps the z-up coordinates it was given (no turn to
glTF's y-up), the OBJ's texture is a JPEG named by ``map_Kd``.
"""
from __future__ import annotations

from pathlib import Path

import numpy as np

TOKEN = "results-test-token"
SCANS = Path(__file__).resolve().parents[3] / "shared" / "scans"
SCANNET = "scene0470_00/scene0470_00_vh_clean_2.ply"
SCANNET_LABELS = "scene0470_00/scene0470_00_vh_clean_2.labels.ply"
OTHER_ROOM = "scene0000_00/scene0000_00_vh_clean_2.ply"
PROMPTS = {"floor": "wooden floor"}


def cluster(vertices: np.ndarray, faces: np.ndarray, colors: np.ndarray, cell: float):
    """Vertex clustering on a grid of ``cell``: a decimated remesh of other topology."""
    key = np.floor(vertices / cell).astype(np.int64)
    _, inverse = np.unique(key, axis=0, return_inverse=True)
    inverse = inverse.ravel()
    counts = np.bincount(inverse)[:, None]
    v = np.zeros((len(counts), 3))
    c = np.zeros((len(counts), 3))
    np.add.at(v, inverse, vertices)
    np.add.at(c, inverse, colors)
    f = inverse[faces]
    keep = (f[:, 0] != f[:, 1]) & (f[:, 1] != f[:, 2]) & (f[:, 0] != f[:, 2])
    return v / counts, f[keep], c / counts


def displaced(vertices: np.ndarray, faces: np.ndarray, fraction: float, seed: int = 0):
    """Vertices moved along their normals by a smooth field of ``fraction`` of the diagonal
    (a Text2Mesh-like displacement)."""
    import trimesh

    diag = np.linalg.norm(vertices.max(0) - vertices.min(0))
    normals = trimesh.Trimesh(vertices, faces, process=False).vertex_normals
    rng = np.random.default_rng(seed)
    freq = rng.normal(0, 12.0 / diag, (8, 3))
    field = np.sin(vertices @ freq.T + rng.random(8) * 6.28).mean(axis=1)
    return vertices + normals * (field / np.abs(field).max() * fraction * diag)[:, None]


def texture_image(colors: np.ndarray, size: int = 256, seed: int = 0) -> np.ndarray:
    """A texture in the room's own colours (a painted look), made from noise."""
    rng = np.random.default_rng(seed)
    base = np.asarray(colors)[rng.integers(0, len(colors), (size // 16) ** 2)]
    small = base.reshape(size // 16, size // 16, 3)
    big = np.kron(small, np.ones((16, 16, 1)))
    return np.clip(big * 255, 0, 255).astype(np.uint8)


def write_ply(path: Path, vertices, faces, colors) -> Path:
    import trimesh

    rgba = np.concatenate([np.round(np.clip(colors, 0, 1) * 255), np.full((len(colors), 1), 255)],
                          axis=1).astype(np.uint8)
    mesh = trimesh.Trimesh(vertices, faces, vertex_colors=rgba, process=False)
    path.write_bytes(mesh.export(file_type="ply"))
    return path


def atlas(vertices, faces):
    import xatlas

    vmap, f, uv = xatlas.parametrize(vertices.astype(np.float32), faces.astype(np.uint32))
    return vertices[vmap.astype(np.int64)], f.astype(np.int64), uv.astype(np.float64), vmap


def write_textured_glb(path: Path, vertices, faces, colors, seed: int = 0) -> Path:
    """A UV-atlased GLB with a base-colour texture, by trimesh (z-up coordinates as given)."""
    import trimesh
    from PIL import Image

    v, f, uv, _ = atlas(vertices, faces)
    material = trimesh.visual.material.PBRMaterial(
        baseColorTexture=Image.fromarray(texture_image(colors, seed=seed)))
    mesh = trimesh.Trimesh(v, f, visual=trimesh.visual.TextureVisuals(uv=uv, material=material),
                           process=False)
    path.write_bytes(mesh.export(file_type="glb"))
    return path


def write_obj_mtl_jpg(directory: Path, stem: str, vertices, faces, colors, seed: int = 0
                      ) -> list[Path]:
    """An OBJ with ``vt`` UVs, its MTL naming a JPEG, written as text and by PIL."""
    from PIL import Image

    v, f, uv, _ = atlas(vertices, faces)
    obj, mtl, jpg = (directory / f"{stem}.obj", directory / f"{stem}.mtl",
                     directory / f"{stem}_albedo.jpg")
    Image.fromarray(texture_image(colors, seed=seed)).save(jpg, quality=90)
    mtl.write_text(f"newmtl painted\nKd 1 1 1\nmap_Kd {jpg.name}\n")
    lines = [f"mtllib {mtl.name}", "usemtl painted"]
    lines += [f"v {a:.6f} {b:.6f} {c:.6f}" for a, b, c in v]
    lines += [f"vt {a:.6f} {b:.6f}" for a, b in uv]
    lines += [f"f {a}/{a} {b}/{b} {c}/{c}" for a, b, c in f + 1]
    obj.write_text("\n".join(lines) + "\n")
    return [obj, mtl, jpg]


def write_results(scans: Path, out: Path) -> dict[str, list[Path]]:
    """The three accepted kinds of result of ScanNet scene0470_00 and the three refused ones."""
    from lasst.scene import load_scene

    room = load_scene(scans / SCANNET)
    v, f, c = room.vertices, room.faces, room.colors
    made: dict[str, list[Path]] = {}
    cv, cf, cc = cluster(v, f, c, 0.05)
    made["remeshed_ply"] = [write_ply(out / "remeshed.ply", cv, cf, 1 - cc)]
    gv, gf, gc = cluster(displaced(v, f, 0.01), f, c, 0.08)
    made["textured_glb"] = [write_textured_glb(out / "painted.glb", gv, gf, gc)]
    ov, of, oc = cluster(v, f, c, 0.1)
    made["obj_mtl_jpg"] = write_obj_mtl_jpg(out, "scene0470_styled", ov, of, oc, seed=1)
    other = load_scene(scans / OTHER_ROOM)
    made["other_room"] = [write_ply(out / "other.ply", *cluster(other.vertices, other.faces,
                                                                  other.colors, 0.05))]
    mirrored = cv.copy()
    centre = (v.min(axis=0) + v.max(axis=0)) / 2
    mirrored[:, 0] = 2 * centre[0] - mirrored[:, 0]
    made["mirrored"] = [write_ply(out / "mirrored.ply", mirrored, cf, cc)]
    made["scaled_100"] = [write_ply(out / "centimetres.ply", cv * 100, cf, cc)]
    return made


def upload_form(files: list[Path], method: str, prompts: dict[str, str] = PROMPTS,
                notes: str | None = None):
    """(data, files) of ``POST /scenes/{id}/results`` for TestClient: the mesh, then the files
    it names."""
    import json

    parts = [("mesh", (files[0].name, files[0].read_bytes(), "application/octet-stream"))]
    parts += [(f"file{i}", (p.name, p.read_bytes(), "application/octet-stream"))
              for i, p in enumerate(files[1:], start=1)]
    data = {"method": method, "prompts": json.dumps(prompts)}
    if notes is not None:
        data["notes"] = notes
    return data, parts
