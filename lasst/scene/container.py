"""The :class:`Scene` container, its one error type, and the assembly step every reader ends with."""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from lasst.categories import NYU40

NO_COLOUR_WARNING = "no vertex colours; styling from grey 0.5 (the paper's 'without prior colour')"
_MAX_LABEL = len(NYU40) - 1


@dataclass(frozen=True, eq=False)
class InputFrame:
    """How a scene's coordinates relate to its file's: ``input = scene @ rotation.T``.

    Attributes:
        rotation: ``(3, 3) float64`` proper rotation from the scene's z-up frame to the file's.
        up: the file's up axis as a signed axis name (``"+y"``, ``"+z"``, ...).
        how: how ``up`` was decided (``"glTF convention"``, ``"geometry"``, ``"given"``).
    """

    rotation: np.ndarray
    up: str
    how: str

    def to_input(self, points: np.ndarray) -> np.ndarray:
        """``(n, 3)`` scene-frame points in the file's frame."""
        return np.asarray(points, dtype=np.float64) @ self.rotation.T


@dataclass(frozen=True, eq=False)
class SurfaceTexture:
    """The base-colour texture a textured file carried, kept for baking results onto it.

    Attributes:
        uv: ``(n, 2) float64`` per-vertex texture coordinates, origin at the image's bottom-left
            (the OBJ convention trimesh uses for every format).
        image: ``(H, W, 3) uint8`` sRGB-encoded base colour (glTF's factor already applied).
    """

    uv: np.ndarray
    image: np.ndarray


class SceneError(ValueError):
    """A scene file (or label file) cannot be used; the message is one human sentence."""


def _where(source: str) -> str:
    return f"{source}: " if source else ""


@dataclass(frozen=True, eq=False)
class Scene:
    """A labelled, coloured triangle mesh.

    Attributes:
        vertices: ``(n, 3) float64`` original coordinates.
        faces: ``(m, 3) int64`` 0-based vertex indices.
        colors: ``(n, 3) float32`` in [0, 1] (grey 0.5 when the file had none).
        labels: ``(n,) int64`` NYU40 ids, 0 = unlabelled.
        has_colors: False when the file carried no vertex colours.
        source: where the scene came from (a path, or a short description).
        warnings: human-readable warnings produced while loading.
        frame: for a file whose up axis is not +z, how to write results back in its frame
            (None: the scene's coordinates are the file's).
        texture: for a textured file, its UVs and base-colour image (None otherwise).
        label_provenance: for labels predicted by ``lasst label``, its sidecar (how they were
            made); None for labels that came with the scan.

    The constructor converts dtypes and validates shapes, finiteness, colour range, label range
    (0..40) and face indices, raising :class:`SceneError`.
    """

    vertices: np.ndarray
    faces: np.ndarray
    colors: np.ndarray
    labels: np.ndarray
    has_colors: bool = True
    source: str = ""
    warnings: tuple[str, ...] = field(default_factory=tuple)
    frame: InputFrame | None = None
    texture: SurfaceTexture | None = None
    label_provenance: dict | None = None

    def __post_init__(self) -> None:
        where = _where(self.source)
        v = np.ascontiguousarray(np.asarray(self.vertices, dtype=np.float64))
        if v.ndim != 2 or v.shape[1] != 3:
            raise SceneError(f"{where}vertices must have shape (n, 3), got {v.shape}")
        n = v.shape[0]
        if n == 0:
            raise SceneError(f"{where}the mesh is empty (0 vertices)")
        finite = np.isfinite(v).all(axis=1)
        if not finite.all():
            bad = np.flatnonzero(~finite)
            many = "1 vertex has" if bad.size == 1 else f"{bad.size} vertices have"
            raise SceneError(
                f"{where}{many} NaN or infinite coordinates "
                f"(first: vertex {bad[0]} = {v[bad[0]].tolist()})"
            )
        f = np.asarray(self.faces)
        if f.ndim != 2 or f.shape[1] != 3:
            raise SceneError(f"{where}faces must have shape (m, 3), got {f.shape}")
        if f.shape[0] == 0:
            raise SceneError(f"{where}the mesh has {n} vertices but no faces")
        if f.dtype.kind not in "iu":
            if f.dtype.kind == "f" and np.all(np.mod(f, 1) == 0):
                f = f.astype(np.int64)
            else:
                raise SceneError(f"{where}face indices must be integers, got dtype {f.dtype}")
        f = np.ascontiguousarray(f, dtype=np.int64)
        lo, hi = int(f.min()), int(f.max())
        if lo < 0 or hi >= n:
            bad = lo if lo < 0 else hi
            face = int(np.flatnonzero((f == bad).any(axis=1))[0])
            raise SceneError(
                f"{where}face {face} uses vertex index {bad}, but the mesh has {n} vertices "
                f"(valid indices 0-{n - 1})"
            )
        c = np.asarray(self.colors, dtype=np.float32)
        if c.shape != (n, 3):
            raise SceneError(f"{where}colors must have shape ({n}, 3), got {c.shape}")
        if not np.isfinite(c).all():
            raise SceneError(f"{where}vertex colours contain NaN or infinite values")
        if c.size and (c.min() < -1e-4 or c.max() > 1 + 1e-4):
            raise SceneError(
                f"{where}vertex colours must lie in [0, 1], got range "
                f"[{float(c.min()):.4g}, {float(c.max()):.4g}]"
            )
        c = np.ascontiguousarray(np.clip(c, 0.0, 1.0))
        lab = np.asarray(self.labels)
        if lab.ndim == 2 and lab.shape[1] == 1:
            lab = lab[:, 0]
        if lab.ndim != 1 or lab.shape[0] != n:
            raise SceneError(
                f"{where}there are {lab.size} labels but the mesh has {n} vertices"
                if lab.ndim == 1
                else f"{where}labels must have shape ({n},), got {lab.shape}"
            )
        if lab.dtype.kind not in "iu":
            if lab.dtype.kind == "f" and np.isfinite(lab).all() and np.all(np.mod(lab, 1) == 0):
                pass
            else:
                raise SceneError(f"{where}labels must be integers, got dtype {lab.dtype}")
        lab = np.ascontiguousarray(lab, dtype=np.int64)
        _check_label_range(lab, self.source)
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "faces", f)
        object.__setattr__(self, "colors", c)
        object.__setattr__(self, "labels", lab)
        object.__setattr__(self, "has_colors", bool(self.has_colors))
        object.__setattr__(self, "source", str(self.source))
        object.__setattr__(self, "warnings", tuple(str(w) for w in self.warnings))
        if self.texture is not None and self.texture.uv.shape != (n, 2):
            raise SceneError(f"{where}texture coordinates must have shape ({n}, 2), "
                             f"got {self.texture.uv.shape}")

    def __repr__(self) -> str:
        return (
            f"Scene(n_vertices={self.n_vertices}, n_faces={self.n_faces}, "
            f"categories={self.categories()}, has_colors={self.has_colors}, "
            f"source={self.source!r}, warnings={len(self.warnings)})"
        )

    @property
    def n_vertices(self) -> int:
        return int(self.vertices.shape[0])

    @property
    def n_faces(self) -> int:
        return int(self.faces.shape[0])

    def categories(self) -> dict[int, int]:
        """``{NYU40 id: vertex count}`` for every id present except 0, sorted by id."""
        ids, counts = np.unique(self.labels, return_counts=True)
        return {int(i): int(c) for i, c in zip(ids, counts) if i != 0}

    def input_vertices(self) -> np.ndarray:
        """``(n, 3)`` vertices in the file's own frame (where results are written back)."""
        return self.vertices if self.frame is None else self.frame.to_input(self.vertices)


def _check_label_range(labels: np.ndarray, source: str = "") -> None:
    if labels.size == 0:
        return
    lo, hi = int(labels.min()), int(labels.max())
    if lo < 0 or hi > _MAX_LABEL:
        bad = lo if lo < 0 else hi
        count = int(np.count_nonzero((labels < 0) | (labels > _MAX_LABEL)))
        raise SceneError(
            f"{_where(source)}label {bad} is outside the NYU40 ids 0-{_MAX_LABEL} "
            f"({count} vertices have such labels)"
        )


def _assemble(vertices: np.ndarray, faces: np.ndarray, colours: np.ndarray | None,
              labels: np.ndarray, p: Path, warnings: list[str]) -> Scene:
    """The Scene of a loaded file; no colours means grey 0.5 and a warning."""
    has_colors = colours is not None
    if colours is None:
        colours = np.full((len(vertices), 3), 0.5, dtype=np.float32)
        warnings.append(NO_COLOUR_WARNING)
    return Scene(vertices=vertices, faces=faces, colors=colours, labels=labels,
                 has_colors=has_colors, source=str(p), warnings=tuple(warnings))
