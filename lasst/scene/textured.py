"""Textured scans through trimesh: GLB/glTF, OBJ + MTL + image, PLY with a ``TextureFile``.

Every mesh of the file is taken with its node transform applied and merged into one
:class:`~lasst.scene.container.Scene`; vertex order is the file's (trimesh loads with
``process=False``, so a GLB keeps its accessor's vertices, seams split as the file has them).

Colours. A vertex takes its base colour from the texture at its UV, bilinearly. Texture bytes
are sRGB-encoded, and a blend of encoded values is too dark between a dark and a light texel, so
"sRGB-correct" means: the four texels are decoded to linear light, blended there with the
bilinear weights, multiplied by the material's colour factor (which glTF defines in linear
light), and encoded back to sRGB, the encoding lasst's vertex colours use everywhere (and which
the OBJ it writes holds). glTF ``COLOR_0`` vertex colours are linear by the glTF specification
and are encoded to sRGB on reading; PLY/OBJ vertex colours are taken as sRGB. Texel centres sit
at ``(i + 0.5) / width``; UVs outside [0, 1] wrap (glTF's default REPEAT).

Up axis. lasst works z-up (the view sampling's hemisphere). ``up="auto"`` takes what the file says
(:func:`lasst.gravity.convention_up`: glTF and phone-scan exports y up) and detects it from
geometry for other OBJ and PLY files
(:func:`lasst.gravity.detect_up_axis`); a given axis overrides both. The scene is turned so its
up is +z and remembers the turn (``scene.frame``) so results go back in the file's frame.

``densify=MAX_EDGE`` (file units) splits every face with an edge longer than that at its edge
midpoints (UVs interpolated) until none is, then samples the texture at the new vertices: for
scans whose texture holds detail their coarse vertices cannot.
"""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path

import numpy as np

from lasst.gravity import convention_up, detect_up_axis, parse_axis, rotation_to_z_up
from lasst.scene.container import InputFrame, Scene, SceneError, SurfaceTexture, _assemble, \
    _check_label_range
from lasst.scene.budgets import (UNBOUNDED, LoadBudget, beside, check_gltf, check_side_file,
                                 check_texels, check_vertices, image_size)
from lasst.scene.labelfiles import _read_label_array

GLTF_SUFFIXES = (".glb", ".gltf")
_MAX_DENSIFY_ROUNDS = 12


def srgb_to_linear(c: np.ndarray) -> np.ndarray:
    """sRGB-encoded values in [0, 1] to linear light (IEC 61966-2-1)."""
    c = np.asarray(c, dtype=np.float64)
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def linear_to_srgb(c: np.ndarray) -> np.ndarray:
    """Linear light in [0, 1] to sRGB-encoded values (IEC 61966-2-1)."""
    c = np.clip(np.asarray(c, dtype=np.float64), 0.0, 1.0)
    return np.where(c <= 0.0031308, c * 12.92, 1.055 * c ** (1 / 2.4) - 0.055)


def sample_texture(image: np.ndarray, uv: np.ndarray, factor: np.ndarray | None = None
                   ) -> np.ndarray:
    """Bilinear, sRGB-correct base colour at each UV: ``(n, 3) float32`` sRGB in [0, 1].

    Args:
        image: ``(H, W, 3|4)`` uint8 sRGB texture (alpha ignored), row 0 at the top.
        uv: ``(n, 2)`` coordinates, origin at the bottom-left; wrapped into [0, 1).
        factor: optional linear RGB multiplier (glTF ``baseColorFactor``, OBJ ``Kd``).
    """
    img = np.asarray(image)
    if img.ndim == 2:
        img = img[:, :, None]
    # The four texels of each UV are gathered first and decoded through a 256-entry table, so
    # memory grows with the vertices, not with the texture (a float copy of a 16-megatexel
    # image would be 400 MB).
    if img.dtype == np.uint8:
        table = srgb_to_linear(np.arange(256, dtype=np.float64) / 255.0)
        decode = lambda texels: table[texels]  # noqa: E731
    else:
        decode = lambda texels: srgb_to_linear(texels.astype(np.float64) / 255.0)  # noqa: E731
    channels = [min(c, img.shape[2] - 1) for c in range(3)]
    h, w = img.shape[:2]
    u = np.mod(np.asarray(uv[:, 0], dtype=np.float64), 1.0)
    v = np.mod(np.asarray(uv[:, 1], dtype=np.float64), 1.0)
    x = u * w - 0.5
    y = (1.0 - v) * h - 0.5
    x0, y0 = np.floor(x), np.floor(y)
    fx, fy = (x - x0)[:, None], (y - y0)[:, None]
    x0 = x0.astype(np.int64)
    y0 = y0.astype(np.int64)
    x1, y1 = np.mod(x0 + 1, w), np.mod(y0 + 1, h)
    x0, y0 = np.mod(x0, w), np.mod(y0, h)

    def at(yy: np.ndarray, xx: np.ndarray) -> np.ndarray:
        return decode(img[yy, xx][:, channels])

    out = ((1 - fx) * (1 - fy) * at(y0, x0) + fx * (1 - fy) * at(y0, x1)
           + (1 - fx) * fy * at(y1, x0) + fx * fy * at(y1, x1))
    if factor is not None:
        out = out * np.asarray(factor, dtype=np.float64)[:3]
    return linear_to_srgb(out).astype(np.float32)


def is_textured_file(p: Path, head: bytes) -> bool:
    """GLB/glTF always; a PLY naming a TextureFile; an OBJ naming a material library, with UVs
    and without ``v x y z r g b`` colours (an OBJ with vertex colours keeps the plain reader)."""
    suffix = p.suffix.lower()
    if suffix in GLTF_SUFFIXES or head[:4] == b"glTF":
        return True
    if head[:3] == b"ply":
        end = head.find(b"end_header")
        return b"TextureFile" in head[: end if end > 0 else len(head)]
    if suffix == ".obj" and re.search(rb"(^|\n)\s*mtllib\s", head):
        first_v = re.search(rb"(?:^|\n)\s*v\s+([^\n]*)", head)
        if first_v is not None and len(first_v.group(1).split()) >= 6:
            return False
        return bool(re.search(rb"(^|\n)\s*vt\s", p.read_bytes()))
    return False


#: MTL statements that name a file (trimesh reads the colour maps; the others are refused
#: alike when they point elsewhere, so no statement probes the disk).
_MTL_FILE_KEYS = ("map_", "bump", "disp", "decal", "refl", "norm")


def _obj_referenced_files(p: Path, budget: LoadBudget) -> None:
    """The material libraries and textures an OBJ names: beside it, within the budget's sizes
    and texels; a missing one is an error, not a grey room."""
    text = p.read_text(errors="replace")
    sizes = []
    for lib in re.findall(r"^\s*mtllib\s+(.+?)\s*$", text, flags=re.M):
        mtl = beside(p, lib, "material file")
        if not mtl.is_file():
            raise SceneError(f"{p} names the material file {lib}, which is missing beside it")
        check_side_file(mtl, budget, p.name, "material file")
        for line in mtl.read_text(errors="replace").splitlines():
            parts = line.split()
            if parts and parts[0].lower().startswith(_MTL_FILE_KEYS) and len(parts) > 1:
                tex = parts[-1]
                path = beside(p, str(Path(lib).parent / tex) if "/" in lib else tex, "texture")
                if not path.is_file():
                    raise SceneError(f"{mtl.name} names the texture {tex}, which is missing "
                                     f"beside {p.name}")
                check_side_file(path, budget, p.name, "texture")
                sizes.append(image_size(path, p.name))
    check_texels(sizes, budget, p.name)


def _ply_referenced_files(p: Path, head: bytes, budget: LoadBudget) -> None:
    sizes = []
    for name in re.findall(rb"comment\s+TextureFile\s+(\S+)", head):
        tex = name.decode(errors="replace")
        path = beside(p, tex, "texture")
        if not path.is_file():
            raise SceneError(f"{p} names the texture {tex}, which is missing beside it")
        check_side_file(path, budget, p.name, "texture")
        sizes.append(image_size(path, p.name))
    check_texels(sizes, budget, p.name)


def _lost_uvs(loaded) -> bool:
    """Whether a mesh has a texture but no UVs (trimesh keeping an OBJ's vertex order drops
    them when some vertex is on no face)."""
    return any(getattr(g.visual, "kind", None) == "texture" and g.visual.uv is None
               for g in loaded.geometry.values() if hasattr(g, "visual"))


def _load_trimesh_scene(p: Path, warnings: list[str] | None = None):
    import trimesh

    try:
        if p.suffix.lower() == ".obj":
            loaded = trimesh.load(str(p), force="scene", process=False, maintain_order=True)
            if not _lost_uvs(loaded):
                return loaded
            if warnings is not None:
                warnings.append(f"{p.name} has vertices on no face; its vertices are in the "
                                "order trimesh merges them (a label file must come from "
                                "lasst label on this file)")
        return trimesh.load(str(p), force="scene", process=False)
    except SceneError:
        raise
    except Exception as e:  # noqa: BLE001 - trimesh raises many exception types
        reason = " ".join(str(e).split()) or type(e).__name__
        raise SceneError(f"{p} is not a readable mesh ({reason[:160]})") from None


def _material_image_and_factor(material, decoded: dict | None = None
                               ) -> tuple[np.ndarray | None, np.ndarray]:
    """``(uint8 image or None, linear RGB factor)`` of a trimesh material.

    glTF's ``baseColorFactor`` multiplies its texture; an OBJ/PLY material's ``Kd`` does not
    where there is a texture (as Blender's importer reads it: exporters write any Kd beside a
    map_Kd, and trimesh invents a grey one for a PLY), only where there is none.
    """
    image = getattr(material, "baseColorTexture", None)
    factor = getattr(material, "baseColorFactor", None)
    if image is None and getattr(material, "image", None) is not None:
        image, factor = material.image, None
    elif image is None and factor is None:
        factor = getattr(material, "diffuse", None)
    f = np.ones(3)
    if factor is not None:
        raw = np.asarray(factor)
        f = raw.astype(np.float64)[:3]
        if raw.dtype.kind in "iu" or f.max() > 1.0:  # trimesh stores colours as uint8
            f = f / 255.0
    return (None if image is None else _decoded(image, decoded)), f


def _decoded(image, decoded: dict | None) -> np.ndarray:
    """The image as (H, W, 3) uint8, once per image object in ``decoded`` (the meshes of one
    file share their material's image: a scan exports one mesh per part, and a 4096² atlas
    is 50 MB a copy)."""
    if decoded is not None and id(image) in decoded and decoded[id(image)][0] is image:
        return decoded[id(image)][1]
    rgb = np.asarray(image if image.mode == "RGB" else image.convert("RGB"))
    if decoded is not None:
        decoded[id(image)] = (image, rgb)
    return rgb


def _mesh_colours(mesh, gltf: bool, decoded: dict | None = None) -> tuple[np.ndarray | None, np.ndarray | None,
                                              np.ndarray | None, np.ndarray]:
    """``(colours sRGB or None, uv or None, image or None, factor)`` of one trimesh mesh."""
    visual = mesh.visual
    kind = getattr(visual, "kind", None)
    if kind == "texture":
        uv = getattr(visual, "uv", None)
        image, factor = _material_image_and_factor(visual.material, decoded)
        if uv is not None and len(uv) == len(mesh.vertices) and image is not None:
            uv = np.asarray(uv, dtype=np.float64)
            return sample_texture(image, uv, factor), uv, image, factor
        flat = linear_to_srgb(np.broadcast_to(factor, (len(mesh.vertices), 3)))
        return flat.astype(np.float32), None, None, factor
    if kind == "vertex":
        c = np.asarray(visual.vertex_colors)[:, :3].astype(np.float64) / 255.0
        return (linear_to_srgb(c) if gltf else c).astype(np.float32), None, None, np.ones(3)
    if kind == "face":
        fc = np.asarray(visual.face_colors)[:, :3].astype(np.float64) / 255.0
        acc = np.zeros((len(mesh.vertices), 3))
        cnt = np.zeros(len(mesh.vertices))
        for j in range(3):
            np.add.at(acc, mesh.faces[:, j], fc)
            np.add.at(cnt, mesh.faces[:, j], 1)
        c = acc / np.maximum(cnt, 1)[:, None]
        return (linear_to_srgb(c) if gltf else c).astype(np.float32), None, None, np.ones(3)
    return None, None, None, np.ones(3)


def _meshes_in_file_order(loaded) -> list:
    """Every mesh instance with its node transform applied, in the file's mesh order."""
    import trimesh

    out = []
    for name, geometry in loaded.geometry.items():
        if not isinstance(geometry, trimesh.Trimesh):
            continue
        for node in sorted(loaded.graph.geometry_nodes.get(name, [])):
            transform, _ = loaded.graph[node]
            vertices = np.asarray(geometry.vertices, dtype=np.float64)
            faces = np.asarray(geometry.faces)
            if not np.allclose(transform, np.eye(4)):
                vertices = vertices @ transform[:3, :3].T + transform[:3, 3]
                if np.linalg.det(transform[:3, :3]) < 0:
                    faces = faces[:, ::-1]   # a mirroring node keeps the faces' outside out
            # the geometry's visual is shared, not copied (a copy duplicates its texture)
            out.append(_PlacedMesh(vertices, faces, geometry.visual))
    return out


@dataclasses.dataclass(frozen=True, eq=False)
class _PlacedMesh:
    """One instance of a file's mesh: its vertices placed by the node, its faces and visual."""

    vertices: np.ndarray
    faces: np.ndarray
    visual: object


def densify_faces(vertices: np.ndarray, faces: np.ndarray, max_edge: float,
                  attributes: dict[str, np.ndarray]) -> tuple[np.ndarray, np.ndarray,
                                                               dict[str, np.ndarray]]:
    """Split faces with an edge longer than ``max_edge`` at edge midpoints until none is.

    Per-vertex ``attributes`` are interpolated at the new vertices. Only long faces are split,
    so a split face's neighbour may keep a vertex on its edge (a T-junction), harmless for
    colours carried by vertices.
    """
    from trimesh.remesh import subdivide

    if not max_edge > 0:
        raise SceneError(f"--densify needs a positive edge length, got {max_edge!r}")
    v, f, attrs = vertices, faces, dict(attributes)
    for _ in range(_MAX_DENSIFY_ROUNDS):
        tri = v[f]
        longest = np.max(np.linalg.norm(tri - np.roll(tri, 1, axis=1), axis=2), axis=1)
        long_faces = np.flatnonzero(longest > max_edge)
        if long_faces.size == 0:
            break
        if len(f) + 3 * long_faces.size > 20_000_000:
            raise SceneError(f"--densify {max_edge:g} would make more than 20 million faces; "
                             "give a longer edge")
        v, f, attrs = subdivide(v, f, face_index=long_faces, vertex_attributes=attrs)
    return v, f, attrs


def load_textured_scene(p: Path, label_path: Path | None, up: str | None = None,
                        densify: float | None = None, budget: LoadBudget | None = None) -> Scene:
    """A :class:`Scene` from a textured (or any trimesh-readable) file; see the module docstring.

    ``budget`` bounds what the file decodes to (``lasst.scene.budgets``), checked from headers
    before trimesh reads it; None bounds nothing but still reads named files only from beside
    the file."""
    budget = budget or UNBOUNDED
    with open(p, "rb") as fh:
        head = fh.read(65536)
    gltf = p.suffix.lower() in GLTF_SUFFIXES or head[:4] == b"glTF"
    if p.suffix.lower() == ".obj":
        _obj_referenced_files(p, budget)
    elif head[:3] == b"ply":
        _ply_referenced_files(p, head, budget)
    elif gltf:
        check_gltf(p, head, budget)
    warnings: list[str] = []
    loaded = _load_trimesh_scene(p, warnings)
    meshes = _meshes_in_file_order(loaded)
    if sum(len(m.faces) for m in meshes) == 0:
        n = sum(len(getattr(g, "vertices", ())) for g in loaded.geometry.values())
        if n:
            raise SceneError(f"{p} has {n} vertices but no faces (a point cloud, not a mesh)")
        raise SceneError(f"{p} holds no triangle mesh (no geometry to style)")
    meshes = [m for m in meshes if len(m.faces)]
    parts_v, parts_f, parts_c, parts_uv = [], [], [], []
    images: list[np.ndarray] = []
    offset = 0
    all_coloured = True
    decoded: dict = {}
    for m in meshes:
        colours, uv, image, _ = _mesh_colours(m, gltf, decoded)
        parts_v.append(np.asarray(m.vertices, dtype=np.float64))
        parts_f.append(np.asarray(m.faces, dtype=np.int64) + offset)
        all_coloured &= colours is not None
        parts_c.append(colours if colours is not None
                       else np.full((len(m.vertices), 3), 0.5, np.float32))
        parts_uv.append(uv)
        if image is not None:
            images.append(image)
        offset += len(m.vertices)
    vertices = np.concatenate(parts_v)
    faces = np.concatenate(parts_f)
    colours = np.concatenate(parts_c) if all_coloured else None
    texture = None
    one_image = (len(images) == len(meshes) and all(uv is not None for uv in parts_uv)
                 and all(im is images[0] or im.shape == images[0].shape
                         and np.array_equal(im, images[0])
                         for im in images[1:]))
    if one_image:
        texture = SurfaceTexture(uv=np.concatenate(parts_uv), image=images[0])
    elif images:
        warnings.append(f"{p.name} has {len(images)} textures on {len(meshes)} meshes; "
                        "--bake-texture will bake onto a new atlas rather than the file's UVs")
    if densify is not None:
        attrs = {"colour": (colours if colours is not None
                            else np.full((len(vertices), 3), 0.5))}
        if texture is not None:
            attrs["uv"] = texture.uv
        vertices, faces, attrs = densify_faces(vertices, faces, float(densify), attrs)
        check_vertices(len(vertices), budget, p.name, " once densified")
        if texture is not None:
            texture = SurfaceTexture(uv=attrs["uv"], image=texture.image)
            colours = sample_texture(texture.image, texture.uv,
                                     _material_image_and_factor(meshes[0].visual.material)[1])
        elif colours is not None:
            colours = np.clip(attrs["colour"], 0, 1).astype(np.float32)
    if up is None or up == "auto":
        said = convention_up(p, head)
        if said is not None:
            axis, how = said
        else:
            axis, how = detect_up_axis(vertices, faces).axis, "geometry"
    else:
        axis, how = parse_axis(up), "given"
    to_scene = rotation_to_z_up(axis)
    frame = InputFrame(rotation=to_scene.T, up=axis, how=how)
    n = len(vertices)
    if label_path is not None:
        labels = _read_label_array(label_path, n)
        _check_label_range(labels, str(label_path))
    else:
        labels = np.zeros(n, dtype=np.int64)
        warnings.append(f"{p.name} carries no semantic labels; every vertex is unlabelled (0) "
                        f"(make labels with: lasst label {p.name} -o labels.txt)")
    scene = _assemble(vertices @ to_scene.T, faces, colours, labels, p, warnings)
    return dataclasses.replace(scene, frame=frame, texture=texture)
