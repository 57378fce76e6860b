"""What a scene file may make the reader allocate, checked before anything is decoded.

A file's size says little about what it decodes to: a 100 KB GLB can hold a 6000x6000 texture
(36 million texels, 3 bytes each once decoded and more while the image library decodes it) and a 300 KB one can place one mesh
5,000 times (every instance is a copy once loaded). A :class:`LoadBudget` bounds the decoded
sizes, and the checks here read only headers (an image's size, a glTF's JSON) to compare them:

* ``max_texels``: the texels of every texture the file names, summed;
* ``max_vertices``: the vertices once every mesh instance is placed (a glTF's node graph);
* ``max_side_file_bytes``: each file that the mesh names (an OBJ's ``mtllib`` and its
  ``map_Kd``, a PLY's ``TextureFile``, a glTF's buffers and images);
* ``max_faces``: the faces once every mesh instance is placed (a glTF's index counts / 3,
  counted also for an accessor without a ``bufferView``, which decoders fill with zeros);
* ``max_decoded_bytes``: what the arrays decode to, counted before decoding: 8 bytes (the
  float64 or int64 the loader makes of it) per number of every glTF accessor (count x
  components) and of an OBJ's ``v`` and ``f`` lines, plus ``PLACED_ELEMENT_BYTES`` for each
  vertex and face of every placed glTF mesh instance (its own copy, with normals).

A glTF that requires an extension lasst cannot decode (``KHR_draco_mesh_compression`` without a
Draco decoder, ``KHR_mesh_quantization``, ...) is refused, naming it: read without it, its
accessors would be zeros or misread.

Whatever the budget, a named file is read only when it sits beside the mesh (in its directory or
below): an absolute path, a ``..`` part or a link that leads elsewhere is refused with the same
sentence whether or not such a file exists, so an answer never tells what is on the disk.
"""
from __future__ import annotations

import base64
import io
import json
import os
import struct
from dataclasses import dataclass
from pathlib import Path
from urllib.parse import unquote

from lasst.scene.container import SceneError


@dataclass(frozen=True)
class LoadBudget:
    """Upper bounds of a load (None: unbounded). ``*_setting`` name where the caller sets each
    bound (e.g. an environment variable), for the refusal's sentence."""

    #: admits one 4096² atlas (16.8 million texels, a phone scan's usual texture)
    max_texels: int | None = 17_000_000
    max_vertices: int | None = 4_000_000
    max_side_file_bytes: int | None = 64 * 2**20
    max_faces: int | None = 8_000_000
    max_decoded_bytes: int | None = 1536 * 2**20
    texels_setting: str | None = None
    vertices_setting: str | None = None
    side_file_setting: str | None = None
    faces_setting: str | None = None
    decoded_setting: str | None = None


#: No bound on sizes (the command line's default); named files must still sit beside the mesh.
UNBOUNDED = LoadBudget(max_texels=None, max_vertices=None, max_side_file_bytes=None,
                       max_faces=None, max_decoded_bytes=None)


def _how_to_raise(setting: str | None) -> str:
    return f" (raise {setting} to allow it)" if setting else ""


def beside(mesh: Path, name: str, what: str) -> Path:
    """The file ``name`` that ``mesh`` names, when it sits beside ``mesh``; SceneError else.

    Existence is not looked at for a name that leads elsewhere, so the answer is the same for a
    file that exists and one that does not.
    """
    base = mesh.parent.resolve()
    candidate = name.strip().replace("\\", "/")
    parts = Path(candidate).parts
    refused = (not candidate or os.path.isabs(candidate) or ":" in candidate.split("/")[0]
               or ".." in parts)
    if not refused:
        resolved = (base / candidate).resolve()
        refused = resolved != base and base not in resolved.parents
    if refused:
        raise SceneError(f"{mesh.name} names the {what} {name!r}, which is not a file beside it; "
                         "only files in the mesh's own directory are read")
    return base / candidate


def check_side_file(path: Path, budget: LoadBudget, owner: str, what: str) -> None:
    """``path`` (beside the mesh, existing) is within the budget's size for named files."""
    cap = budget.max_side_file_bytes
    if cap is not None and path.stat().st_size > cap:
        raise SceneError(f"{owner} names the {what} {path.name}, which is larger than the "
                         f"{cap / 2**20:g} MiB a named file may be"
                         f"{_how_to_raise(budget.side_file_setting)}")


def image_size(source: Path | bytes, owner: str) -> tuple[int, int]:
    """``(width, height)`` from an image's header only (nothing is decoded)."""
    from PIL import Image

    try:
        with Image.open(source if isinstance(source, Path) else io.BytesIO(source)) as im:
            return int(im.size[0]), int(im.size[1])
    except Image.DecompressionBombError:
        raise SceneError(f"{owner} holds a texture of more than "
                         f"{2 * (Image.MAX_IMAGE_PIXELS or 0):,} texels") from None
    except Exception:  # noqa: BLE001 - an unreadable image is the loader's to report
        return 0, 0


def check_texels(sizes: list[tuple[int, int]], budget: LoadBudget, owner: str) -> None:
    total = sum(w * h for w, h in sizes)
    cap = budget.max_texels
    if cap is not None and total > cap:
        shown = ", ".join(f"{w}x{h}" for w, h in sorted(sizes, key=lambda s: -s[0] * s[1])[:3])
        raise SceneError(f"{owner} has textures of {total:,} texels ({shown}), more than the "
                         f"budget of {cap:,} texels{_how_to_raise(budget.texels_setting)}")


def check_faces(n: int, budget: LoadBudget, owner: str, how: str = "") -> None:
    cap = budget.max_faces
    if cap is not None and n > cap:
        raise SceneError(f"{owner} has {n:,} faces{how}, more than the budget of {cap:,} "
                         f"faces{_how_to_raise(budget.faces_setting)}")


def check_decoded(n_bytes: int, budget: LoadBudget, owner: str, how: str = "") -> None:
    cap = budget.max_decoded_bytes
    if cap is not None and n_bytes > cap:
        raise SceneError(f"{owner} decodes to {n_bytes / 2**20:,.0f} MiB of arrays{how}, more "
                         f"than the budget of {cap / 2**20:,.0f} MiB"
                         f"{_how_to_raise(budget.decoded_setting)}")


#: Bytes the loader holds per number it decodes (float64 coordinates, int64 indices).
DECODED_NUMBER_BYTES = 8
#: Bytes each vertex and each face of a placed glTF mesh instance costs: its float64 position
#: and normal, its int64 indices and float64 normal (trimesh places a copy of each instance).
PLACED_ELEMENT_BYTES = 48
#: Numbers per element of a glTF accessor type.
GLTF_COMPONENTS = {"SCALAR": 1, "VEC2": 2, "VEC3": 3, "VEC4": 4, "MAT2": 4, "MAT3": 9,
                   "MAT4": 16}


def gltf_decodable_extensions() -> frozenset[str]:
    """The glTF extensions lasst's loader (trimesh) decodes, given what is installed."""
    names = {"KHR_materials_pbrSpecularGlossiness", "KHR_materials_emissive_strength",
             "KHR_materials_unlit", "EXT_texture_webp"}
    try:
        import DracoPy  # noqa: F401 - trimesh decodes Draco with it
        names.add("KHR_draco_mesh_compression")
    except ImportError:
        pass
    return frozenset(names)


def check_gltf_extensions(doc: dict, owner: str) -> None:
    """SceneError naming the first extension the file requires (or a primitive compresses its
    geometry with) that lasst cannot decode."""
    decodable = gltf_decodable_extensions()
    required = doc.get("extensionsRequired")
    names = [x for x in required if isinstance(x, str)] if isinstance(required, list) else []
    for mesh in _as_list(doc, "meshes"):
        prims = mesh.get("primitives") if isinstance(mesh.get("primitives"), list) else []
        for prim in prims:
            ext = prim.get("extensions") if isinstance(prim, dict) else None
            if isinstance(ext, dict) and "KHR_draco_mesh_compression" in ext:
                names.append("KHR_draco_mesh_compression")
    for name in names:
        if name not in decodable:
            raise SceneError(f"{owner} requires the glTF extension {name[:80]!r}, which lasst "
                             "cannot decode; export the scene without it")


def check_vertices(n: int, budget: LoadBudget, owner: str, how: str = "") -> None:
    cap = budget.max_vertices
    if cap is not None and n > cap:
        raise SceneError(f"{owner} has {n:,} vertices{how}, more than the budget of {cap:,} "
                         f"vertices{_how_to_raise(budget.vertices_setting)}")


# --- glTF ----------------------------------------------------------------------------------------
def _gltf_document(p: Path, head: bytes) -> tuple[dict, bytes | None] | None:
    """The JSON of a GLB or glTF and a GLB's binary chunk; None when it does not parse (the
    loader reports that)."""
    try:
        if head[:4] == b"glTF":
            with open(p, "rb") as fh:
                data = fh.read()
            if len(data) < 20:
                return None
            length, kind = struct.unpack_from("<I4s", data, 12)
            if kind != b"JSON" or 20 + length > len(data):
                return None
            doc = json.loads(data[20:20 + length])
            binary = None
            at = 20 + length + (-length % 4)
            if at + 8 <= len(data):
                blen, bkind = struct.unpack_from("<I4s", data, at)
                if bkind == b"BIN\x00":
                    binary = data[at + 8:at + 8 + blen]
            return (doc, binary) if isinstance(doc, dict) else None
        doc = json.loads(p.read_bytes())
        return (doc, None) if isinstance(doc, dict) else None
    except (OSError, ValueError, RecursionError, struct.error):
        return None


def _data_uri(uri: str) -> bytes | None:
    if not uri.startswith("data:"):
        return None
    _, _, payload = uri.partition(",")
    try:
        return base64.b64decode(payload) if ";base64" in uri.split(",", 1)[0] else unquote(
            payload).encode("latin-1", "replace")
    except ValueError:
        return b""


def _as_list(doc: dict, key: str) -> list:
    value = doc.get(key)
    return [x if isinstance(x, dict) else {} for x in value] if isinstance(value, list) else []


def _int(value, default: int = 0) -> int:
    ok = isinstance(value, int) and not isinstance(value, bool) and value >= 0
    return value if ok else default


def check_gltf(p: Path, head: bytes, budget: LoadBudget) -> None:
    """A GLB/glTF's named files (beside it, within size), texels and vertices after instancing."""
    parsed = _gltf_document(p, head)
    if parsed is None:
        return
    doc, binary = parsed
    check_gltf_extensions(doc, p.name)
    buffers = _as_list(doc, "buffers")
    buffer_files: dict[int, Path] = {}
    for i, buf in enumerate(buffers):
        uri = buf.get("uri")
        if isinstance(uri, str) and _data_uri(uri) is None:
            path = beside(p, unquote(uri), "buffer")
            if path.is_file():
                check_side_file(path, budget, p.name, "buffer")
                buffer_files[i] = path
    views = _as_list(doc, "bufferViews")
    sizes = []
    for image in _as_list(doc, "images"):
        uri = image.get("uri")
        if isinstance(uri, str):
            data = _data_uri(uri)
            if data is None:
                path = beside(p, unquote(uri), "image")
                if not path.is_file():
                    continue
                check_side_file(path, budget, p.name, "image")
                sizes.append(image_size(path, p.name))
            else:
                sizes.append(image_size(data, p.name))
            continue
        view = _int(image.get("bufferView"), -1)
        if not 0 <= view < len(views):
            continue
        v = views[view]
        start, length, buffer = _int(v.get("byteOffset")), _int(v.get("byteLength")), _int(
            v.get("buffer"))
        if buffer in buffer_files:
            with open(buffer_files[buffer], "rb") as fh:
                fh.seek(start)
                data = fh.read(min(length, 1 << 26))
        elif binary is not None and buffer == 0:
            data = binary[start:start + length]
        else:
            continue
        sizes.append(image_size(data, p.name))
    check_texels(sizes, budget, p.name)
    _check_gltf_instances(p, doc, budget)


def _accessor_numbers(accessors: list, index) -> int:
    """The numbers accessor ``index`` decodes to (count x components), 0 for no accessor."""
    if not (isinstance(index, int) and 0 <= index < len(accessors)):
        return 0
    acc = accessors[index]
    kind = acc.get("type")
    return _int(acc.get("count")) * GLTF_COMPONENTS.get(kind if isinstance(kind, str) else "", 1)


def _mesh_costs(mesh: dict, accessors: list) -> tuple[int, int]:
    """(vertices, faces) of one instance of a glTF mesh (faces: its index counts / 3, or its
    vertices / 3 without indices)."""
    vertices = faces = 0
    for prim in mesh.get("primitives", []) if isinstance(mesh.get("primitives"), list) else []:
        if not isinstance(prim, dict):
            continue
        attrs = prim.get("attributes") if isinstance(prim.get("attributes"), dict) else {}
        pos = attrs.get("POSITION", -1)
        count = _int(accessors[pos].get("count")) if (
            isinstance(pos, int) and 0 <= pos < len(accessors)) else 0
        vertices += count
        index = prim.get("indices")
        has_index = isinstance(index, int) and 0 <= index < len(accessors)
        faces += (_int(accessors[index].get("count")) if has_index else count) // 3
    return vertices, faces


def _check_gltf_instances(p: Path, doc: dict, budget: LoadBudget) -> None:
    accessors = _as_list(doc, "accessors")
    mesh_costs = [_mesh_costs(mesh, accessors) for mesh in _as_list(doc, "meshes")]
    nodes = _as_list(doc, "nodes")
    done: dict[int, tuple[int, int, int]] = {}
    active: set[int] = set()

    def subtree(i: int) -> tuple[int, int, int]:
        """(vertices, faces, mesh instances) one placement of node ``i`` brings, children
        included."""
        if i in done:
            return done[i]
        if i in active:
            raise SceneError(f"{p.name}: its node graph has a cycle (node {i} contains itself)")
        active.add(i)
        node = nodes[i]
        copies = 1
        ext = node.get("extensions")
        gpu = ext.get("EXT_mesh_gpu_instancing") if isinstance(ext, dict) else None
        if isinstance(gpu, dict) and isinstance(gpu.get("attributes"), dict):
            counts = [_int(accessors[a].get("count")) for a in gpu["attributes"].values()
                      if isinstance(a, int) and 0 <= a < len(accessors)]
            copies = max(counts, default=1)
        mesh = _int(node.get("mesh"), -1)
        total = [0, 0, 0]
        if 0 <= mesh < len(mesh_costs):
            v, f = mesh_costs[mesh]
            total = [v * copies, f * copies, copies]
        children = node.get("children") if isinstance(node.get("children"), list) else []
        for child in children:
            if isinstance(child, int) and 0 <= child < len(nodes):
                total = [a + b for a, b in zip(total, subtree(child))]
        active.discard(i)
        done[i] = tuple(total)
        return done[i]

    scenes = _as_list(doc, "scenes")
    which = _int(doc.get("scene"), 0)
    if scenes and which < len(scenes) and isinstance(scenes[which].get("nodes"), list):
        roots = [n for n in scenes[which]["nodes"] if isinstance(n, int) and 0 <= n < len(nodes)]
    else:
        children = {c for n in nodes for c in (n.get("children") or []) if isinstance(c, int)}
        roots = [i for i in range(len(nodes)) if i not in children]
    total = [0, 0, 0]
    try:
        for root in roots:
            total = [a + b for a, b in zip(total, subtree(root))]
    except RecursionError:
        raise SceneError(f"{p.name}: its node graph is nested too deeply") from None
    vertices, faces, instances = total
    # Every accessor is decoded once, placed or not; each placed instance is a copy of its own.
    read = sum(_accessor_numbers(accessors, i) for i in range(len(accessors)))
    placed = f" once its {instances:,} mesh instances are placed"
    check_vertices(vertices, budget, p.name, placed)
    check_faces(faces, budget, p.name, placed)
    check_decoded(read * DECODED_NUMBER_BYTES + (vertices + faces) * PLACED_ELEMENT_BYTES,
                  budget, p.name, placed)
