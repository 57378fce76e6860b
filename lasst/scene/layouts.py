"""Which layout a path is: a directory, a PLY or an OBJ, and the label source that goes with it."""

from __future__ import annotations

import dataclasses
import os
import re
from pathlib import Path

import numpy as np

from lasst.gravity import detect_up_axis, parse_axis, rotation_to_z_up
from lasst.scene.arrays import _check_count
from lasst.scene.budgets import UNBOUNDED, LoadBudget, check_vertices
from lasst.scene.container import InputFrame, Scene, SceneError, _check_label_range
from lasst.scene.labelfiles import _read_label_array, read_label_sidecar
from lasst.scene.obj import _load_obj_scene
from lasst.scene.ply import _load_ply_scene, _read_label_ply
from lasst.scene.textured import GLTF_SUFFIXES, is_textured_file, load_textured_scene


def load_scene(path: str | os.PathLike, labels: str | os.PathLike | None = None, *,
               up: str | None = None, densify: float | None = None,
               budget: LoadBudget | None = None) -> Scene:
    """Load a labelled mesh from any layout of docs/method.md, or a textured scan.

    Args:
        path: a ``.ply`` or ``.obj`` mesh, a textured ``.glb``/``.gltf``, an OBJ with its
            ``.mtl`` and image, a PLY naming a ``TextureFile`` (or a directory holding exactly
            one ScanNet ``*_vh_clean_2.ply`` or one mesh file).
        labels: optional label source: a ``.labels.ply`` (its ``label`` property, and its faces
            when ``path`` has none), a ``.txt`` with one integer per vertex, a ``.npy`` integer
            array ``(n,)``, or a SceneNN ``.xml`` annotation.
        up: the file's up axis (``"y"``, ``"-z"``, ...; ``"auto"``). None keeps each layout's
            default: dataset layouts are z-up as they are, textured scans ``"auto"`` (see
            :mod:`lasst.scene.textured`). A scene turned to z-up records it in ``scene.frame``.
        densify: textured scans only: split faces until no edge is longer than this (file
            units) and sample the texture at the new vertices.
        budget: bounds on what the file may decode to (texels, vertices after instancing, the
            size of files it names), checked before decoding; None: unbounded. Files a mesh
            names are read only from beside it either way (:mod:`lasst.scene.budgets`).

    Returns:
        a validated :class:`Scene`.

    Raises:
        SceneError: missing file, not a mesh, truncated/corrupt PLY, no faces, label count !=
            vertex count, labels outside 0..40, NaN/inf coordinates, face index out of range,
            empty mesh.
    """
    p = Path(path)
    if not p.exists():
        raise SceneError(f"scene file not found: {p}")
    if p.is_dir():
        p = _pick_in_directory(p)
    if not p.is_file():
        raise SceneError(f"{p} is not a regular file")
    label_path = Path(labels) if labels is not None else None
    if label_path is not None:
        if not label_path.exists():
            raise SceneError(f"label file not found: {label_path}")
        if not label_path.is_file():
            raise SceneError(f"label file {label_path} is not a regular file")
    scene = _load_mesh(p, label_path, up, densify, budget)
    check_vertices(scene.n_vertices, budget or UNBOUNDED, p.name)
    provenance = read_label_sidecar(label_path) if label_path is not None else None
    return scene if provenance is None else dataclasses.replace(scene,
                                                                label_provenance=provenance)


def _load_mesh(p: Path, label_path: Path | None, up: str | None,
               densify: float | None, budget: LoadBudget | None) -> Scene:
    kind = _sniff_mesh(p)
    if kind == "textured":
        return load_textured_scene(p, label_path, up=up, densify=densify, budget=budget)
    if densify is not None:
        raise SceneError(f"--densify samples a texture, but {p.name} has none (vertex colours)")
    scene = (_load_ply_scene(p, label_path) if kind == "ply"
             else _load_obj_scene(p, label_path, budget))
    if up is None:
        return scene
    axis = detect_up_axis(scene.vertices, scene.faces).axis if up == "auto" else parse_axis(up)
    to_scene = rotation_to_z_up(axis)
    how = "geometry" if up == "auto" else "given"
    return dataclasses.replace(scene, vertices=scene.vertices @ to_scene.T,
                               frame=InputFrame(rotation=to_scene.T, up=axis, how=how))


def load_labels(path: str | os.PathLike, n_vertices: int) -> np.ndarray:
    """Read per-vertex labels ``(n_vertices,) int64`` from ``.txt``/``.npy``/``.ply``.

    (SceneNN ``.xml`` needs the mesh's instance ids; use :func:`load_scene` for it.)
    Raises :class:`SceneError` on a missing file, a count mismatch or ids outside 0..40.
    """
    p = Path(path)
    if not p.is_file():
        raise SceneError(f"label file not found: {p}")
    if p.suffix.lower() == ".xml":
        raise SceneError(f"{p} is a SceneNN annotation; load it together with its mesh via load_scene")
    if p.suffix.lower() == ".ply":
        lab, _, n = _read_label_ply(p)
        _check_count(lab, n_vertices, p)
    else:
        lab = _read_label_array(p, n_vertices)
    _check_label_range(lab, str(p))
    return lab


#: The files a folder's mesh can be (``.labels.ply`` excepted: labels).
MESH_FILE_SUFFIXES = (".ply", ".obj", *GLTF_SUFFIXES)


def pick_mesh(names, where: str) -> str:
    """The mesh among a folder's file names (relative POSIX paths), as :func:`load_scene` picks
    it from a directory: its one ScanNet ``*_vh_clean_2.ply``, a 3RScan labelled mesh, else its
    one ``.ply``/``.obj``/``.glb``/``.gltf`` that is not a ``.labels.ply``. SceneError naming
    ``where`` when it holds none or several."""
    names = sorted(names)
    base = {n: n.rsplit("/", 1)[-1] for n in names}
    scannet = [n for n in names if base[n].endswith("_vh_clean_2.ply")]
    if len(scannet) == 1:
        return scannet[0]
    # a 3RScan scan: its labelled mesh (NYU40 per vertex) beside mesh.refined.v2.obj
    rscan = [n for n in names if base[n] == "labels.instances.annotated.v2.ply"]
    if len(rscan) == 1:
        return rscan[0]
    meshes = [n for n in names if base[n].lower().endswith(MESH_FILE_SUFFIXES)
              and not base[n].lower().endswith(".labels.ply")]
    if len(meshes) == 1:
        return meshes[0]
    if not meshes:
        raise SceneError(f"{where} holds no .ply, .obj, .glb or .gltf mesh")
    shown = ", ".join(meshes[:5])
    raise SceneError(f"{where} holds several meshes ({shown}); name the mesh file itself")


def _pick_in_directory(d: Path) -> Path:
    return d / pick_mesh([q.name for q in d.iterdir() if q.is_file()], f"directory {d}")


def _sniff_mesh(p: Path) -> str:
    try:
        with open(p, "rb") as fh:
            head = fh.read(65536)
    except OSError as e:
        raise SceneError(f"cannot read {p}: {e.strerror or e}") from None
    if not head:
        raise SceneError(f"{p} is empty (0 bytes), not a mesh")
    suffix = p.suffix.lower()
    if is_textured_file(p, head):
        return "textured"
    if head[:3] == b"ply" and head[3:4] in (b"\n", b"\r", b" "):
        return "ply"
    if suffix == ".ply":
        raise SceneError(f"{p} is not a PLY file (it does not start with a 'ply' header)")
    if suffix == ".obj" or re.search(rb"(^|\n)\s*v\s", head):
        if b"\x00" in head:
            raise SceneError(f"{p} is not a mesh: binary data, expected a PLY or a text OBJ file")
        return "obj"
    raise SceneError(
        f"{p} is not a mesh: expected a PLY, OBJ, GLB or glTF file (got {suffix or 'no extension'})"
    )
