"""Fixed-geometry differentiable rendering in two verbs: `rasterize` and `interpolate`.

Geometry never changes during stylisation, so a rendered pixel is the barycentric blend of its
triangle's three vertex colours: the image is linear in the colours. `rasterize` ray-casts each
camera once (Open3D's Embree-backed `RaycastingScene`, no gradients needed) and returns
`Fragments` (face id and barycentric weights per pixel); `interpolate` is a differentiable gather
of vertex colours through those fragments. Fragments can be computed once and reused.

Conventions: images are (B, H, W, C) float tensors, channels RGB, row 0 at the top; camera `eye`,
`target`, `up` in the same coordinates as the vertices.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import open3d as o3d
import torch

_INVALID_ID = o3d.t.geometry.RaycastingScene.INVALID_ID


@dataclass(frozen=True)
class Cameras:
    """A batch of pinhole cameras.

    eye, target, up: (B, 3) float64 numpy arrays. fov: vertical field of view in radians.
    image_size: square resolution in pixels.
    """

    eye: np.ndarray
    target: np.ndarray
    up: np.ndarray
    fov: float
    image_size: int

    def __post_init__(self) -> None:
        for name in ("eye", "target", "up"):
            arr = getattr(self, name)
            if arr.ndim != 2 or arr.shape[1] != 3:
                raise ValueError(f"Cameras.{name} must be (B, 3); got {arr.shape}")
        if not (self.eye.shape == self.target.shape == self.up.shape):
            raise ValueError(f"Cameras arrays differ in batch size: {self.eye.shape}, "
                             f"{self.target.shape}, {self.up.shape}")
        if self.image_size < 1:
            raise ValueError(f"image_size must be positive; got {self.image_size}")

    def __len__(self) -> int:
        return int(self.eye.shape[0])

    def __getitem__(self, index) -> "Cameras":
        idx = np.atleast_1d(np.arange(len(self))[index])
        return Cameras(self.eye[idx], self.target[idx], self.up[idx], self.fov, self.image_size)

    @staticmethod
    def concat(items: "list[Cameras]") -> "Cameras":
        if not items:
            raise ValueError("need at least one Cameras batch to concatenate")
        return Cameras(np.concatenate([c.eye for c in items]),
                       np.concatenate([c.target for c in items]),
                       np.concatenate([c.up for c in items]), items[0].fov, items[0].image_size)


@dataclass(frozen=True)
class Fragments:
    """What each pixel sees.

    face_ids: (B, H, W) int64, the triangle hit, -1 for background.
    vertex_ids: (B, H, W, 3) int64, that triangle's vertex indices (0 for background).
    bary: (B, H, W, 3) float32, barycentric weights of those vertices (0 for background).
    """

    face_ids: torch.Tensor
    vertex_ids: torch.Tensor
    bary: torch.Tensor

    @property
    def hit(self) -> torch.Tensor:
        """(B, H, W) bool, pixels covered by the mesh."""
        return self.face_ids >= 0

    def to(self, device: torch.device | str) -> "Fragments":
        return Fragments(self.face_ids.to(device), self.vertex_ids.to(device),
                         self.bary.to(device))

    def __getitem__(self, index) -> "Fragments":
        return Fragments(self.face_ids[index], self.vertex_ids[index], self.bary[index])

    @staticmethod
    def concat(items: "list[Fragments]") -> "Fragments":
        return Fragments(torch.cat([f.face_ids for f in items]),
                         torch.cat([f.vertex_ids for f in items]),
                         torch.cat([f.bary for f in items]))


class RenderContext:
    """Ray-casting state for one fixed mesh (explicit context, as in nvdiffrast).

    vertices: (n, 3) float array; faces: (m, 3) int array with indices in [0, n).
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray) -> None:
        vertices = np.asarray(vertices)
        faces = np.asarray(faces)
        if vertices.ndim != 2 or vertices.shape[1] != 3:
            raise ValueError(f"vertices must be (n, 3); got {vertices.shape}")
        if faces.ndim != 2 or faces.shape[1] != 3:
            raise ValueError(f"faces must be (m, 3); got {faces.shape}")
        if len(faces) == 0:
            raise ValueError("cannot render a mesh without faces")
        if faces.min() < 0 or faces.max() >= len(vertices):
            raise ValueError(f"face indices must lie in [0, {len(vertices)}); got range "
                             f"[{faces.min()}, {faces.max()}]")
        self.num_vertices = len(vertices)
        self.faces = torch.from_numpy(faces.astype(np.int64))
        self._scene = o3d.t.geometry.RaycastingScene()
        self._scene.add_triangles(o3d.core.Tensor(vertices.astype(np.float32)),
                                  o3d.core.Tensor(faces.astype(np.uint32)))


def look_at_rays(cameras: Cameras) -> np.ndarray:
    """Rays through pixel centres: (B, H, W, 6) float32, origin xyz then unit direction xyz."""
    size = cameras.image_size
    forward = cameras.target - cameras.eye
    norm = np.linalg.norm(forward, axis=1, keepdims=True)
    if np.any(norm < 1e-12):
        raise ValueError("a camera's eye coincides with its target")
    forward = forward / norm
    right = np.cross(forward, cameras.up)
    rnorm = np.linalg.norm(right, axis=1, keepdims=True)
    if np.any(rnorm < 1e-12):
        raise ValueError("a camera's up vector is parallel to its viewing direction")
    right = right / rnorm
    true_up = np.cross(right, forward)
    half = math.tan(cameras.fov / 2)
    coords = (np.arange(size) + 0.5) / size * 2 - 1  # -1..1 over pixel centres
    xs = coords * half                               # columns go right
    ys = -coords * half                              # rows go down
    dirs = (forward[:, None, None, :]
            + xs[None, None, :, None] * right[:, None, None, :]
            + ys[None, :, None, None] * true_up[:, None, None, :])
    dirs /= np.linalg.norm(dirs, axis=-1, keepdims=True)
    origins = np.broadcast_to(cameras.eye[:, None, None, :], dirs.shape)
    return np.concatenate([origins, dirs], axis=-1).astype(np.float32)


def rasterize(ctx: RenderContext, cameras: Cameras) -> Fragments:
    """Cast one ray per pixel for every camera; returns the per-pixel `Fragments` (CPU)."""
    rays = look_at_rays(cameras)
    answer = ctx._scene.cast_rays(o3d.core.Tensor(rays))
    prim = answer["primitive_ids"].numpy().astype(np.int64)
    uv = answer["primitive_uvs"].numpy()
    hit = prim != _INVALID_ID
    face_ids = np.where(hit, prim, -1)
    # Open3D's (u, v) weight the triangle's second and third vertices.
    bary = np.stack([1.0 - uv[..., 0] - uv[..., 1], uv[..., 0], uv[..., 1]], axis=-1)
    bary = np.where(hit[..., None], np.clip(bary, 0.0, 1.0), 0.0).astype(np.float32)
    face_ids_t = torch.from_numpy(face_ids)
    vertex_ids = ctx.faces[face_ids_t.clamp(min=0)]
    vertex_ids[~torch.from_numpy(hit)] = 0
    return Fragments(face_ids_t, vertex_ids, torch.from_numpy(bary))


def interpolate(colors: torch.Tensor, fragments: Fragments,
                background: tuple[float, float, float] | torch.Tensor = (0.0, 0.0, 0.0)
                ) -> torch.Tensor:
    """Differentiable per-pixel blend of vertex attributes.

    colors: (n, C) float tensor of per-vertex attributes (RGB colours for C = 3).
    Returns (B, H, W, C) with the dtype and device of `colors`; background pixels take
    `background` (C values). Gradients flow to `colors` only through covered pixels.
    """
    if colors.ndim != 2:
        raise ValueError(f"colors must be (n, C); got {tuple(colors.shape)}")
    bg = torch.as_tensor(background, dtype=colors.dtype, device=colors.device)
    if bg.shape != (colors.shape[1],):
        raise ValueError(f"background must have {colors.shape[1]} values; got {tuple(bg.shape)}")
    vids = fragments.vertex_ids.to(colors.device)
    bary = fragments.bary.to(device=colors.device, dtype=colors.dtype)
    gathered = colors[vids.reshape(-1)].reshape(*vids.shape, colors.shape[1])  # B,H,W,3,C
    image = (bary.unsqueeze(-1) * gathered).sum(dim=-2)
    hit = fragments.hit.to(colors.device).unsqueeze(-1)
    return torch.where(hit, image, bg)


def face_labels(faces: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Label of each face by majority of its vertices (first vertex's label on a three-way tie).

    faces: (m, 3) int; labels: (n,) int. Returns (m,) int64.
    """
    a, b, c = (labels[faces[:, i]] for i in range(3))
    return np.where((a == b) | (a == c), a, np.where(b == c, b, a)).astype(np.int64)


def category_fraction(fragments: Fragments, face_is_target: torch.Tensor) -> torch.Tensor:
    """Fraction of each view's pixels showing target faces: (B,) float32.

    face_is_target: (m,) bool tensor.
    """
    fid = fragments.face_ids
    target = fragments.hit & face_is_target[fid.clamp(min=0)]
    return target.flatten(1).float().mean(dim=1)


def grid_image(images: torch.Tensor, columns: int) -> np.ndarray:
    """Tile (B, H, W, 3) images in [0, 1] into one (rows*H, columns*W, 3) uint8 array."""
    b, h, w, _ = images.shape
    rows = math.ceil(b / columns)
    canvas = np.zeros((rows * h, columns * w, 3), dtype=np.uint8)
    arr = (images.detach().float().clamp(0, 1).cpu().numpy() * 255 + 0.5).astype(np.uint8)
    for i in range(b):
        r, c = divmod(i, columns)
        canvas[r * h:(r + 1) * h, c * w:(c + 1) * w] = arr[i]
    return canvas
