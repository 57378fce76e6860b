"""Meshes a study's participants fetch, encoded so that nothing but their look tells them apart.

Results of one room come from different methods: lasst's own (the scene's vertices, new vertex
colours), a remeshed vertex-coloured PLY, a UV-textured GLB of other topology. Sent as they are,
a participant's browser would see their differences in size, in the GLB's JSON (vertex counts,
bounds, a texture or none) and in the time they take. Here every mesh of one room is written
by the one GLB writer (:func:`lasst.scene.export.glb_bytes`) in one structure:

* ``POSITION``, ``COLOR_0``, ``TEXCOORD_0`` and the indices, padded to the counts of the
  :class:`Layout` (the largest mesh of the room plus two vertices): the padding vertices sit at
  the corners of the room's common bounds, so every file's bounds are the layout's, and the
  padding faces are degenerate (one vertex three times: nothing is drawn);
* one base-colour texture of :data:`TEXTURE_SIZE` squared, stored as a PNG without compression
  (its size depends only on its dimensions): a textured result's texture resampled to it, white
  for a vertex-coloured one (whose ``COLOR_0`` holds its colours; a textured one's is white, so
  that texture x colour is each one's base colour);
* the same node (the scene frame stood upright) and material.

Every file of one layout then has the same length and, byte for byte, the same JSON chunk.
Compressed for the network, sizes would differ again with the content; :func:`gzip_to_size`
fills a gzip member's comment field so that every file of a room is sent as the same number of
bytes (:func:`gzip_size` gives each one's size before filling, whose largest is the target).
"""
from __future__ import annotations

import gzip
import io
import struct
import zlib
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from lasst.scene.export import Y_UP_FROM_SCENE, glb_bytes

#: The side of the one texture every participant mesh carries.
TEXTURE_SIZE = 1024


def resample_texture(image: np.ndarray, size: int = TEXTURE_SIZE) -> np.ndarray:
    """``(H, W, 3|4) uint8`` sRGB image resampled to ``(size, size, 3) uint8`` (Lanczos)."""
    from PIL import Image

    img = np.asarray(image)
    if img.ndim == 2:
        img = np.repeat(img[:, :, None], 3, axis=2)
    if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] < 3:
        raise ValueError(f"a texture is an (H, W, 3) uint8 image, got {img.shape} {img.dtype}")
    pil = Image.fromarray(np.ascontiguousarray(img[:, :, :3]))
    if pil.size != (size, size):
        pil = pil.resize((size, size), Image.Resampling.LANCZOS)
    return np.asarray(pil, dtype=np.uint8)


@dataclass(frozen=True, eq=False)
class ParticipantMesh:
    """One result as a study shows it, in its scene's z-up frame.

    ``colors`` (``(n, 3)`` sRGB in [0, 1]) for a vertex-coloured mesh; ``uv`` (``(n, 2)``, v
    up) with ``texture`` (``(TEXTURE_SIZE, TEXTURE_SIZE, 3) uint8``) for a textured one.
    """

    vertices: np.ndarray
    faces: np.ndarray
    colors: np.ndarray | None = None
    uv: np.ndarray | None = None
    texture: np.ndarray | None = None

    def __post_init__(self) -> None:
        n = len(self.vertices)
        if (self.colors is None) == (self.texture is None):
            raise ValueError("a participant mesh has vertex colours or a texture, exactly one")
        if self.texture is not None and (self.uv is None or len(self.uv) != n):
            raise ValueError(f"a textured mesh needs ({n}, 2) UVs")
        if self.colors is not None and np.shape(self.colors) != (n, 3):
            raise ValueError(f"colors must have shape ({n}, 3), got {np.shape(self.colors)}")

    @property
    def kind(self) -> str:
        return "texture" if self.texture is not None else "vertex"

    def save(self, path: str | Path) -> None:
        arrays = {"vertices": np.asarray(self.vertices, np.float64),
                  "faces": np.asarray(self.faces, np.int64)}
        if self.colors is not None:
            arrays["colors"] = np.asarray(self.colors, np.float32)
        else:
            arrays["uv"] = np.asarray(self.uv, np.float64)
            arrays["texture"] = np.asarray(self.texture, np.uint8)
        with open(path, "wb") as fh:
            np.savez_compressed(fh, **arrays)

    @classmethod
    def load(cls, path: str | Path) -> "ParticipantMesh":
        with np.load(path, allow_pickle=False) as z:
            return cls(vertices=z["vertices"], faces=z["faces"],
                       colors=z["colors"] if "colors" in z else None,
                       uv=z["uv"] if "uv" in z else None,
                       texture=z["texture"] if "texture" in z else None)


@dataclass(frozen=True)
class Layout:
    """The counts and bounds every participant mesh of one room is padded to."""

    n_vertices: int
    n_faces: int
    low: tuple[float, float, float]
    high: tuple[float, float, float]

    @classmethod
    def of(cls, meshes: list[ParticipantMesh]) -> "Layout":
        if not meshes:
            raise ValueError("a layout needs at least one mesh")
        low = np.min([np.asarray(m.vertices, np.float32).min(axis=0) for m in meshes], axis=0)
        high = np.max([np.asarray(m.vertices, np.float32).max(axis=0) for m in meshes], axis=0)
        return cls(n_vertices=max(len(m.vertices) for m in meshes) + 2,
                   n_faces=max(len(m.faces) for m in meshes) + 1,
                   low=tuple(float(a) for a in low), high=tuple(float(a) for a in high))

    def to_dict(self) -> dict:
        return {"n_vertices": self.n_vertices, "n_faces": self.n_faces,
                "low": list(self.low), "high": list(self.high)}

    @classmethod
    def from_dict(cls, d: dict) -> "Layout":
        return cls(n_vertices=int(d["n_vertices"]), n_faces=int(d["n_faces"]),
                   low=tuple(float(a) for a in d["low"]), high=tuple(float(a) for a in d["high"]))


_WHITE_PNG: dict[int, bytes] = {}


def _png(image: np.ndarray) -> bytes:
    """PNG without compression: its size is fixed by the image's dimensions."""
    from PIL import Image

    out = io.BytesIO()
    Image.fromarray(np.ascontiguousarray(image)).save(out, format="PNG", compress_level=0)
    return out.getvalue()


def participant_glb(mesh: ParticipantMesh, layout: Layout) -> bytes:
    """The mesh as GLB in ``layout``'s structure (see the module's docstring)."""
    v = np.asarray(mesh.vertices, dtype=np.float64)
    f = np.asarray(mesh.faces, dtype=np.int64)
    n, m = len(v), len(f)
    if n + 2 > layout.n_vertices or m + 1 > layout.n_faces:
        raise ValueError(f"a mesh of {n} vertices and {m} faces does not fit a layout of "
                         f"{layout.n_vertices} vertices and {layout.n_faces} faces")
    v32 = v.astype(np.float32)
    low, high = np.asarray(layout.low, np.float32), np.asarray(layout.high, np.float32)
    if (v32 < low).any() or (v32 > high).any():
        raise ValueError("the mesh lies outside its layout's bounds")
    pad = np.empty((layout.n_vertices - n, 3))
    pad[:] = low
    pad[1] = high
    vertices = np.vstack([v32.astype(np.float64), pad])
    faces = np.vstack([f, np.full((layout.n_faces - m, 3), n, dtype=np.int64)])
    white = np.ones((layout.n_vertices, 3))
    uv = np.full((layout.n_vertices, 2), 0.5)
    if mesh.texture is not None:
        colors = white
        uv[:n] = mesh.uv
        if mesh.texture.shape != (TEXTURE_SIZE, TEXTURE_SIZE, 3):
            raise ValueError(f"the texture must be {TEXTURE_SIZE}x{TEXTURE_SIZE} RGB "
                             "(resample_texture)")
        png = _png(mesh.texture)
    else:
        colors = white.copy()
        colors[:n] = mesh.colors
        if TEXTURE_SIZE not in _WHITE_PNG:
            _WHITE_PNG[TEXTURE_SIZE] = _png(np.full((TEXTURE_SIZE, TEXTURE_SIZE, 3), 255,
                                                    np.uint8))
        png = _WHITE_PNG[TEXTURE_SIZE]
    return glb_bytes(vertices, faces, colors, uv=uv, texture_png=png, to_y_up=Y_UP_FROM_SCENE)


def gzip_size(payload: bytes) -> int:
    """The length of ``gzip_to_size``'s output before any filling (the smallest it can be)."""
    return len(_gzip_member(payload, b""))


def _gzip_member(payload: bytes, comment: bytes) -> bytes:
    flags = 0x10 if comment else 0              # FCOMMENT
    header = struct.pack("<BBBBIBB", 0x1F, 0x8B, 8, flags, 0, 0, 255)
    body = zlib.compressobj(6, zlib.DEFLATED, -15)
    deflated = body.compress(payload) + body.flush()
    trailer = struct.pack("<II", zlib.crc32(payload) & 0xFFFFFFFF, len(payload) & 0xFFFFFFFF)
    return header + (comment + b"\0" if comment else b"") + deflated + trailer


def gzip_to_size(payload: bytes, size: int) -> bytes:
    """``payload`` as one gzip member of exactly ``size`` bytes, its comment field (which every
    decoder skips) filled with spaces; ValueError when ``size`` is below what it compresses to
    (at least ``gzip_size(payload) + 2``: a comment takes its terminator and one byte)."""
    bare = gzip_size(payload)
    if size == bare:
        return _gzip_member(payload, b"")
    fill = size - bare - 1
    if fill < 1:
        raise ValueError(f"the payload compresses to {bare} bytes; it cannot be sent as {size}")
    out = _gzip_member(payload, b" " * fill)
    if len(out) != size or gzip.decompress(out) != payload:
        raise ValueError("the filled gzip member does not read back")
    return out
