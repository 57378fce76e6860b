"""Writers of every scene layout :func:`lasst.scene.load_scene` reads, for round-trip tests.

Each one writes a :class:`~lasst.scene.Scene` (for instance a room of :mod:`lasst.testing.synthetic`) in
a layout of docs/method.md "File layouts", so every loader path can be tested:

- :func:`write_scannet_pair`: ScanNet v2 ``_vh_clean_2.ply`` + ``_vh_clean_2.labels.ply``;
- :func:`write_authors_layout`: vertex-only PLY with colours + ``uchar label`` + ``.labels.ply``;
- :func:`write_single_ply`: one PLY with colours and a label property;
- :func:`write_obj_with_labels`: OBJ ``v x y z r g b`` + ``.txt``/``.npy`` labels;
- :func:`write_scenenn`: SceneNN PLY (instance ids) + XML annotation;
- :func:`write_ply`: any PLY with exact property types (the others' building block).

Also :func:`label_palette` (a colour per NYU40 id) and :func:`connected_components`.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from lasst.categories import NYU40
from lasst.scene import Scene, write_obj

__all__ = [
    "label_palette",
    "write_scannet_pair",
    "write_authors_layout",
    "write_single_ply",
    "write_obj_with_labels",
    "write_scenenn",
    "write_ply",
    "connected_components",
]


def label_palette(labels: np.ndarray) -> np.ndarray:
    """A fixed, distinct colour per NYU40 id: ``(n,) int`` -> ``(n, 3) uint8`` (0 -> black)."""
    ids = np.arange(len(NYU40))
    hue = (ids * 0.618033988749895) % 1.0
    sat = 0.55 + 0.35 * ((ids * 7) % 3) / 2
    val = 0.95 - 0.3 * ((ids * 5) % 4) / 3
    i = np.floor(hue * 6).astype(int) % 6
    f = hue * 6 - np.floor(hue * 6)
    p, q, t = val * (1 - sat), val * (1 - f * sat), val * (1 - (1 - f) * sat)
    table = np.select(
        [i[:, None] == k for k in range(6)],
        [
            np.stack(x, axis=1)
            for x in ((val, t, p), (q, val, p), (p, val, t), (p, q, val), (t, p, val), (val, p, q))
        ],
    )
    table = np.round(table * 255).astype(np.uint8)
    table[0] = 0
    return table[np.clip(np.asarray(labels, dtype=np.int64), 0, len(NYU40) - 1)]


def _u8(colours: np.ndarray) -> np.ndarray:
    return np.round(np.clip(np.asarray(colours, dtype=np.float64), 0, 1) * 255).astype(np.uint8)


def write_ply(
    path: str | os.PathLike,
    vertex_fields: list[tuple[str, str, np.ndarray]],
    faces: np.ndarray | None,
    binary: bool = True,
    comment: str = "VCGLIB generated",
    face_index_type: str = "int",
) -> Path:
    """Write a PLY (binary little endian or ASCII) with exact property types.

    Args:
        vertex_fields: ``[(name, ply_type, values (n,))]``, ply_type in
            ``float double uchar ushort int uint``.
        faces: ``(m, k) int`` or None (vertex-only PLY); written as ``list uchar <index type>
            vertex_indices``.
    """
    types = {
        "float": "<f4",
        "double": "<f8",
        "uchar": "u1",
        "ushort": "<u2",
        "short": "<i2",
        "int": "<i4",
        "uint": "<u4",
    }
    n = len(vertex_fields[0][2])
    lines = ["ply", f"format {'binary_little_endian' if binary else 'ascii'} 1.0"]
    if comment:
        lines.append(f"comment {comment}")
    lines.append(f"element vertex {n}")
    for name, ptype, _ in vertex_fields:
        lines.append(f"property {ptype} {name}")
    if faces is not None:
        faces = np.asarray(faces)
        lines.append(f"element face {len(faces)}")
        lines.append(f"property list uchar {face_index_type} vertex_indices")
    lines.append("end_header")
    header = ("\n".join(lines) + "\n").encode("ascii")
    dest = Path(path)
    dest.parent.mkdir(parents=True, exist_ok=True)
    with open(dest, "wb") as fh:
        fh.write(header)
        if binary:
            vdt = np.dtype([(name, types[ptype]) for name, ptype, _ in vertex_fields])
            rec = np.empty(n, dtype=vdt)
            for name, _, values in vertex_fields:
                rec[name] = values
            fh.write(rec.tobytes())
            if faces is not None:
                k = faces.shape[1]
                fdt = np.dtype([("n", "u1"), ("i", types[face_index_type], (k,))])
                frec = np.empty(len(faces), dtype=fdt)
                frec["n"] = k
                frec["i"] = faces
                fh.write(frec.tobytes())
        else:
            cols = []
            fmts = []
            for _, ptype, values in vertex_fields:
                cols.append(np.asarray(values, dtype=np.float64))
                fmts.append("%.9g" if ptype in ("float", "double") else "%d")
            table = np.stack(cols, axis=1)
            row = " ".join(fmts) + "\n"
            fh.write(((row * n) % tuple(table.ravel().tolist())).encode("ascii"))
            if faces is not None:
                k = faces.shape[1]
                frow = f"{k}" + " %d" * k + "\n"
                fh.write(((frow * len(faces)) % tuple(faces.ravel().tolist())).encode("ascii"))
    return dest


def _xyz(scene: Scene) -> list[tuple[str, str, np.ndarray]]:
    v = scene.vertices
    return [("x", "float", v[:, 0]), ("y", "float", v[:, 1]), ("z", "float", v[:, 2])]


def _rgba(rgb: np.ndarray) -> list[tuple[str, str, np.ndarray]]:
    return [
        ("red", "uchar", rgb[:, 0]),
        ("green", "uchar", rgb[:, 1]),
        ("blue", "uchar", rgb[:, 2]),
        ("alpha", "uchar", np.full(len(rgb), 255, dtype=np.uint8)),
    ]


def write_scannet_pair(
    scene: Scene, directory: str | os.PathLike, name: str = "scene0000_00"
) -> tuple[Path, Path]:
    """Write ``{name}_vh_clean_2.ply`` and ``{name}_vh_clean_2.labels.ply`` (ScanNet v2 layout).

    Both binary_little_endian, vertex ``float x,y,z, uchar red,green,blue,alpha``, faces ``list
    uchar int vertex_indices``; the labels file's rgb is the label palette colour and it adds
    ``ushort label``. Returns ``(mesh_path, labels_path)``.
    """
    d = Path(directory)
    mesh = write_ply(d / f"{name}_vh_clean_2.ply", _xyz(scene) + _rgba(_u8(scene.colors)), scene.faces)
    return mesh, _write_labels_ply(scene, d / f"{name}_vh_clean_2.labels.ply")


def _write_labels_ply(scene: Scene, path: Path) -> Path:
    """The labels mesh of the ScanNet release: palette colours, ``ushort label``, faces."""
    return write_ply(path, _xyz(scene) + _rgba(label_palette(scene.labels))
                     + [("label", "ushort", scene.labels.astype(np.uint16))], scene.faces)


def write_authors_layout(
    scene: Scene, directory: str | os.PathLike, name: str = "scene0000_00"
) -> tuple[Path, Path]:
    """The authors' layout: vertex-only ``{name}.ply`` (photo colours + ``uchar label``) and
    ``{name}.labels.ply`` (palette colours, ``ushort label``, faces).

    Returns ``(vertex_ply, labels_ply)``.
    """
    d = Path(directory)
    verts = write_ply(
        d / f"{name}.ply",
        _xyz(scene)
        + _rgba(_u8(scene.colors))[:3]
        + [("label", "uchar", scene.labels.astype(np.uint8))],
        None,
        comment="",
    )
    return verts, _write_labels_ply(scene, d / f"{name}.labels.ply")


def write_single_ply(
    scene: Scene,
    path: str | os.PathLike,
    label_property: str = "label",
    binary: bool = True,
    float_colours: bool = False,
    colours: bool = True,
) -> Path:
    """One PLY with colours (uchar, or float in [0,1]) and an int label property.

    ``label_property`` is e.g. ``"label"``, ``"semantic"``, ``"category_id"``, ``"objectId"``
    (or None for no labels). Returns the path.
    """
    fields = _xyz(scene)
    if colours:
        if float_colours:
            c = scene.colors
            fields += [("red", "float", c[:, 0]), ("green", "float", c[:, 1]), ("blue", "float", c[:, 2])]
        else:
            fields += _rgba(_u8(scene.colors))[:3]
    if label_property:
        fields.append((label_property, "int", scene.labels.astype(np.int32)))
    return write_ply(path, fields, scene.faces, binary=binary, comment="lasst test scene")


def write_obj_with_labels(
    scene: Scene,
    directory: str | os.PathLike,
    name: str = "room",
    label_format: str = "txt",
    colours: bool = True,
) -> tuple[Path, Path]:
    """``{name}.obj`` (``v x y z r g b``, or ``v x y z`` when ``colours=False``) plus
    ``{name}.labels.txt`` (one integer per line) or ``{name}.labels.npy`` (int64 ``(n,)``).

    Returns ``(obj_path, labels_path)``.
    """
    d = Path(directory)
    d.mkdir(parents=True, exist_ok=True)
    obj = d / f"{name}.obj"
    if colours:
        write_obj(obj, scene.vertices, scene.faces, scene.colors)
    else:
        n, m = scene.n_vertices, scene.n_faces
        text = ("v %.17g %.17g %.17g\n" * n) % tuple(scene.vertices.ravel().tolist())
        text += ("f %d %d %d\n" * m) % tuple((scene.faces + 1).ravel().tolist())
        obj.write_text(text)
    if label_format == "txt":
        lab = d / f"{name}.labels.txt"
        lab.write_text("\n".join(str(int(x)) for x in scene.labels) + "\n")
    elif label_format == "npy":
        lab = d / f"{name}.labels.npy"
        np.save(lab, scene.labels.astype(np.int64))
    else:
        raise ValueError(f"label_format must be 'txt' or 'npy', got {label_format!r}")
    return obj, lab


def connected_components(n: int, faces: np.ndarray) -> np.ndarray:
    """Component id per vertex ``(n,) int64`` (0..k-1, ordered by first vertex) of a mesh."""
    comp = np.arange(n, dtype=np.int64)
    faces = np.asarray(faces, dtype=np.int64)
    while True:
        low = comp[faces].min(axis=1)
        new = comp.copy()
        np.minimum.at(new, faces.ravel(), np.repeat(low, faces.shape[1]))
        new = new[new]
        while not np.array_equal(new, new[new]):
            new = new[new]
        if np.array_equal(new, comp):
            break
        comp = new
    _, inverse = np.unique(comp, return_inverse=True)
    return inverse.reshape(-1).astype(np.int64)


def write_scenenn(
    scene: Scene,
    directory: str | os.PathLike,
    name: str = "005",
    match_by: str = "id",
) -> tuple[Path, Path]:
    """SceneNN layout: ``{name}.ply`` + ``{name}.xml``.

    Each connected component of the mesh is an instance; the XML holds
    ``<label id=".." color="r g b" nyu_class=".." text=".." aabbox=".."/>`` per instance.
    ``match_by="id"``: the PLY has photo colours and a ``uint label`` property with instance
    ids. ``match_by="colour"``: no instance property; vertices carry the instance colour.
    Returns ``(ply_path, xml_path)``.
    """
    if match_by not in ("id", "colour"):
        raise ValueError(f"match_by must be 'id' or 'colour', got {match_by!r}")
    d = Path(directory)
    comp = connected_components(scene.n_vertices, scene.faces)
    k = int(comp.max()) + 1
    inst_ids = 1000 + 7 * np.arange(k)  # deliberately not NYU40 ids
    vertex_inst = inst_ids[comp]
    first = np.full(k, -1)
    first[comp[::-1]] = np.arange(scene.n_vertices)[::-1]
    inst_class = scene.labels[first]
    # distinct instance colours
    r = (37 * np.arange(k) + 11) % 256
    g = (91 * np.arange(k) + 53) % 256
    b = (np.arange(k) // 256 * 17 + 7 * np.arange(k) + 101) % 256
    inst_rgb = np.stack([r, g, b], axis=1).astype(np.uint8)
    if len({tuple(x) for x in inst_rgb.tolist()}) != k:
        raise ValueError(f"too many instances ({k}) for distinct instance colours")
    if match_by == "id":
        fields = _xyz(scene) + _rgba(_u8(scene.colors)) + [("label", "uint", vertex_inst.astype(np.uint32))]
    else:
        fields = _xyz(scene) + _rgba(inst_rgb[comp])
    ply = write_ply(d / f"{name}.ply", fields, scene.faces, comment="SceneNN-style test scene")
    out = ["<annotation>"]
    for i in range(k):
        cls = NYU40[int(inst_class[i])].name
        # SceneNN spells the "other" classes without spaces
        xml_cls = cls.replace(" ", "") if cls.startswith("other") else cls
        sel = scene.vertices[comp == i]
        box = " ".join(f"{x:.4f}" for x in np.concatenate([sel.min(0), sel.max(0)]))
        rgb = " ".join(str(int(x)) for x in inst_rgb[i])
        out.append(
            f'  <label id="{int(inst_ids[i])}" color="{rgb}" text="{cls}" '
            f'nyu_class="{xml_cls}" aabbox="{box}"/>'
        )
    out.append("</annotation>")
    xml = d / f"{name}.xml"
    xml.write_text("\n".join(out) + "\n")
    return ply, xml
