"""Scene loading (every layout of docs/method.md "File layouts") and OBJ writing/reading.

A :class:`Scene` holds one triangle mesh with per-vertex colours and NYU40 labels:

- ``vertices``: ``(n, 3) float64``, original coordinates;
- ``faces``: ``(m, 3) int64``, 0-based vertex indices;
- ``colors``: ``(n, 3) float32`` in [0, 1];
- ``labels``: ``(n,) int64`` NYU40 ids (0 = unlabelled).

:func:`load_scene` accepts

- ScanNet v2: ``*_vh_clean_2.ply`` with the ``*_vh_clean_2.labels.ply`` beside it (found
  automatically, or given as ``labels``);
- the authors' layout: a vertex-only PLY with photo colours and ``uchar label`` next to the
  ``.labels.ply`` that supplies the faces;
- one PLY with colours and a ``label`` / ``semantic`` / ``category_id`` / ``objectId`` property;
- OBJ with ``v x y z [r g b]`` lines (faces may use ``v/vt/vn`` and polygons) plus a label file
  (``.txt`` one integer per line, or ``.npy``);
- SceneNN: a PLY whose ``label`` property holds instance ids, plus the ``.xml`` annotation mapping
  instances (by id, or by instance colour) to ``nyu_class`` names;
- predicted labels as a text file given as ``labels``.

Every problem with the input raises :class:`SceneError` (a ``ValueError``) with one sentence.

The package has one module per concern: :mod:`~lasst.scene.container` (the :class:`Scene`, the
error type, assembly), :mod:`~lasst.scene.layouts` (which layout a path is),
:mod:`~lasst.scene.ply`, :mod:`~lasst.scene.obj`, :mod:`~lasst.scene.scenenn` and
:mod:`~lasst.scene.labelfiles` (readers), :mod:`~lasst.scene.export` (writers).
"""

from lasst.scene.container import NO_COLOUR_WARNING, Scene, SceneError
from lasst.scene.export import write_obj
from lasst.scene.layouts import load_labels, load_scene
from lasst.scene.obj import read_obj, read_obj_colors
from lasst.scene.ply import LABEL_PROPERTIES

__all__ = [
    "Scene",
    "SceneError",
    "load_scene",
    "load_labels",
    "write_obj",
    "read_obj",
    "read_obj_colors",
    "NO_COLOUR_WARNING",
    "LABEL_PROPERTIES",
]
