"""Fixed-geometry differentiable rendering in two verbs: `rasterize` and `interpolate`.

Geometry never changes during stylisation, so a rendered pixel is the barycentric blend of its
triangle's three vertex colours: the image is linear in the colours. `rasterize` ray-casts each
camera once (Embree, through trimesh's binding `embreex`; no gradients needed; back faces culled
by default, as the released renderer does) and returns
`Fragments` (face id and barycentric weights per pixel); `interpolate` is a differentiable gather
of vertex colours through those fragments. Fragments can be computed once and reused.

Conventions: images are (B, H, W, C) float tensors, channels RGB, row 0 at the top; camera `eye`,
`target`, `up` in the same coordinates as the vertices.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
import torch
from embreex import rtcore_scene
from embreex.mesh_construction import TriangleMesh

#: Back-face tests: per face and camera (the released renderer's) or per ray.
CULL_RULES = ("face", "ray")

# Face id of a ray that hits nothing: Embree's -1 read as uint32 (Open3D's INVALID_ID too).
INVALID_ID = np.iinfo(np.uint32).max


@dataclass(frozen=True)
class Cameras:
    """A batch of pinhole cameras.

    eye, target, up: (B, 3) float64 numpy arrays. fov: vertical field of view in radians, one
    for the batch or one per camera ((B,) array). image_size: square resolution in pixels.
    """

    eye: np.ndarray
    target: np.ndarray
    up: np.ndarray
    fov: "float | np.ndarray"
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
        fov = np.asarray(self.fov, dtype=np.float64)
        if fov.ndim not in (0, 1) or (fov.ndim == 1 and fov.shape[0] != self.eye.shape[0]):
            raise ValueError(f"Cameras.fov must be one angle or one per camera; got shape "
                             f"{fov.shape} for {self.eye.shape[0]} cameras")
        if not np.all((fov > 0) & (fov < math.pi)):
            raise ValueError(f"Cameras.fov must lie in (0, pi); got {self.fov}")

    def __len__(self) -> int:
        return int(self.eye.shape[0])

    def __getitem__(self, index) -> "Cameras":
        idx = np.atleast_1d(np.arange(len(self))[index])
        fov = self.fov if np.ndim(self.fov) == 0 else np.asarray(self.fov)[idx]
        return Cameras(self.eye[idx], self.target[idx], self.up[idx], fov, self.image_size)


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


# Rays continue past at most this many back-facing surfaces; a ray still on a back face after
# that is left as background (only grazing rays through stacks of thin sheets get there).
MAX_BACK_FACE_LAYERS = 32
# How far past a skipped back face a continued ray starts (unit-ball coordinates: float32
# resolution near 1 is about 1e-7, so this cannot land before the face it skipped).
_CONTINUE_EPS = 1e-5


class RenderContext:
    """Ray-casting state for one fixed mesh (explicit context, as in nvdiffrast).

    vertices: (n, 3) float array; faces: (m, 3) int array with indices in [0, n).
    cull_back_faces: a triangle is seen only from the side its counter-clockwise winding faces
    (normal n = (v1 - v0) x (v2 - v0)); a ray that meets a back face continues behind it.
    False draws both sides.
    cull_rule: which test makes a face a back face. "face" (default) is the released renderer's
    (Kaolin DIB-R): one test per face and camera, the sign of n's z in camera coordinates, i.e.
    n . forward >= 0 for the camera's viewing axis `forward`; a face the camera sees at a
    grazing angle near the image border is kept or dropped as a whole. "ray" tests each pixel's
    ray instead (n . ray >= 0), what a ray tracer would do.
    """

    def __init__(self, vertices: np.ndarray, faces: np.ndarray,
                 cull_back_faces: bool = True, cull_rule: str = "face") -> None:
        if cull_rule not in CULL_RULES:
            raise ValueError(f"cull_rule must be one of {', '.join(CULL_RULES)}; got "
                             f"{cull_rule!r}")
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
        self.vertices = vertices.astype(np.float32)
        self.faces = torch.from_numpy(faces.astype(np.int64))
        self.faces32 = faces.astype(np.int32)
        self.cull_back_faces = bool(cull_back_faces)
        self.cull_rule = cull_rule
        # the winding's normals, (v1 - v0) x (v2 - v0): which side of a triangle is its front
        tri = self.vertices[self.faces32]
        self._normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
        # robust: Embree's watertight mode, so rays through shared edges do not slip between
        # the two triangles and leave pinholes of background
        self._scene = rtcore_scene.EmbreeScene(robust=True)
        TriangleMesh(self._scene, self.vertices, self.faces32)

    def cast(self, cameras: "Cameras") -> tuple[np.ndarray, np.ndarray]:
        """One ray per pixel: (face ids (B, H, W) uint32, INVALID_ID where nothing is seen;
        the hit's (u, v), the weights of the triangle's second and third vertex,
        (B, H, W, 2) float32). With culling, the nearest front-facing hit."""
        rays = look_at_rays(cameras)
        view_dirs = None
        if self.cull_back_faces and self.cull_rule == "face":
            # every pixel of a camera shares that camera's viewing axis
            b, h, w = rays.shape[:3]
            forward = camera_rotations(cameras)[:, 2].astype(np.float32)
            view_dirs = np.repeat(forward, h * w, axis=0)
        face, uv = self.cast_rays(rays.reshape(-1, 6), view_dirs)
        return face.reshape(rays.shape[:-1]), uv.reshape(rays.shape[:-1] + (2,))

    def cast_rays(self, rays: np.ndarray, view_dirs: np.ndarray | None = None
                  ) -> tuple[np.ndarray, np.ndarray]:
        """Rays (k, 6) float32, origin xyz then direction xyz: (face ids (k,) uint32,
        INVALID_ID for a miss; (u, v) of the hit (k, 2) float32). With culling, the nearest
        front-facing hit. `view_dirs` (k, 3): the direction each ray's face test uses (its
        camera's viewing axis for the per-face rule); None tests the ray's own direction."""
        rays = np.asarray(rays, dtype=np.float32)
        if rays.ndim != 2 or rays.shape[1] != 6:
            raise ValueError(f"rays must be (k, 6); got {rays.shape}")
        if view_dirs is not None and view_dirs.shape != (len(rays), 3):
            raise ValueError(f"view_dirs must be ({len(rays)}, 3); got {view_dirs.shape}")
        face, t_hit, uv = self._cast(rays)
        if self.cull_back_faces:
            tests = rays[:, 3:] if view_dirs is None else view_dirs
            back = np.flatnonzero(self._back_facing(face, tests))
            if len(back):
                face[back], uv[back] = self._continue(
                    rays[back], t_hit[back], None if view_dirs is None else view_dirs[back])
        return face, uv

    def _cast(self, rays: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Nearest hit of each ray, either side: (face ids uint32, INVALID_ID for a miss; t;
        (u, v))."""
        # embreex releases the GIL while Embree traces, so the pipeline's background cast runs
        # beside the model on another core
        answer = self._scene.run(np.ascontiguousarray(rays[:, :3]),
                                 np.ascontiguousarray(rays[:, 3:]), output=1)
        face = answer["primID"].view(np.uint32)
        uv = np.stack([answer["u"], answer["v"]], axis=1)
        return face, answer["tfar"], uv

    def _back_facing(self, face: np.ndarray, dirs: np.ndarray) -> np.ndarray:
        """(k,) bool: the hit triangle's front faces away from `dirs` (k, 3), or is edge-on."""
        hit = face != INVALID_ID
        back = np.zeros(len(face), dtype=bool)
        back[hit] = np.einsum("ij,ij->i", self._normals[face[hit].astype(np.int64)],
                              dirs[hit]) >= 0
        return back

    def _continue(self, rays: np.ndarray, t_hit: np.ndarray, view_dirs: np.ndarray | None
                  ) -> tuple[np.ndarray, np.ndarray]:
        """The next front-facing hit (face ids, uvs) of `rays` (k, 6), each now on a back face
        at distance `t_hit`; INVALID_ID where there is none."""
        face = np.full(len(rays), INVALID_ID, dtype=np.uint32)
        uv = np.zeros((len(rays), 2), dtype=np.float32)
        active = np.arange(len(rays))
        for _ in range(MAX_BACK_FACE_LAYERS):
            rays[:, :3] += (t_hit + _CONTINUE_EPS)[:, None] * rays[:, 3:]
            f, t, u = self._cast(rays)
            back = self._back_facing(f, rays[:, 3:] if view_dirs is None else view_dirs)
            done = ~back
            face[active[done]] = f[done]
            uv[active[done]] = u[done]
            if not back.any():
                break
            active, rays = active[back], np.ascontiguousarray(rays[back])
            if view_dirs is not None:
                view_dirs = view_dirs[back]
            t_hit = t[back]
        return face, uv


_DIRECTION_CACHE: dict[tuple[float, int], np.ndarray] = {}


def camera_directions(fov: float, size: int) -> np.ndarray:
    """Unit ray directions through pixel centres in camera space, (size, size, 3) float64:
    x to the right, y up, z forward. Cached per (fov, size): a camera's world-space rays are
    these directions turned by its rotation, so per view only a 3x3 product remains."""
    key = (float(fov), int(size))
    dirs = _DIRECTION_CACHE.get(key)
    if dirs is None:
        half = math.tan(fov / 2)
        coords = (np.arange(size) + 0.5) / size * 2 - 1  # -1..1 over pixel centres
        xs = np.broadcast_to(coords[None, :] * half, (size, size))   # columns go right
        ys = np.broadcast_to(-coords[:, None] * half, (size, size))  # rows go down
        dirs = np.stack([xs, ys, np.ones((size, size))], axis=-1)
        dirs /= np.linalg.norm(dirs, axis=-1, keepdims=True)
        dirs.setflags(write=False)
        if len(_DIRECTION_CACHE) > 64:
            _DIRECTION_CACHE.clear()
        _DIRECTION_CACHE[key] = dirs
    return dirs


def camera_rotations(cameras: Cameras) -> np.ndarray:
    """(B, 3, 3) float64 rotations whose rows are each camera's right, true up and forward."""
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
    return np.stack([right, true_up, forward], axis=1)


def look_at_rays(cameras: Cameras) -> np.ndarray:
    """Rays through pixel centres: (B, H, W, 6) float32, origin xyz then unit direction xyz."""
    size = cameras.image_size
    rot = camera_rotations(cameras)
    rays = np.empty((len(cameras), size * size, 6), dtype=np.float32)
    rays[..., :3] = cameras.eye[:, None, :]
    if np.ndim(cameras.fov) == 0:
        cam_dirs = camera_directions(float(cameras.fov), size).reshape(-1, 3)
        rays[..., 3:] = cam_dirs @ rot  # (P,3) @ (B,3,3) -> (B,P,3): sum_k d_k * row_k
    else:
        # one field of view per camera (the released search's candidates): no cache to share
        half = np.tan(np.asarray(cameras.fov, dtype=np.float64) / 2)[:, None]      # (B, 1)
        coords = (np.arange(size) + 0.5) / size * 2 - 1
        dirs = np.empty((len(cameras), size * size, 3))
        dirs[..., 0] = np.tile(coords, size)[None, :] * half                       # (B, P)
        dirs[..., 1] = -np.repeat(coords, size)[None, :] * half
        dirs[..., 2] = 1.0
        dirs /= np.sqrt(dirs[..., 0] ** 2 + dirs[..., 1] ** 2 + 1.0)[..., None]
        rays[..., 3:] = np.matmul(dirs, rot)
    return rays.reshape(len(cameras), size, size, 6)


def _barycentrics(uv: np.ndarray) -> np.ndarray:
    # Embree's (u, v) weight the triangle's second and third vertices.
    bary = np.empty(uv.shape[:-1] + (3,), dtype=np.float32)
    bary[..., 0] = 1.0 - uv[..., 0] - uv[..., 1]
    bary[..., 1:] = uv
    return np.clip(bary, 0.0, 1.0, out=bary)


def rasterize(ctx: RenderContext, cameras: Cameras) -> Fragments:
    """Cast one ray per pixel for every camera; returns the per-pixel `Fragments` (CPU)."""
    prim, uv = ctx.cast(cameras)
    hit = prim != INVALID_ID
    face_ids = np.where(hit, prim.astype(np.int64), -1)
    bary = _barycentrics(uv)
    bary[~hit] = 0.0
    face_ids_t = torch.from_numpy(face_ids)
    vertex_ids = ctx.faces[face_ids_t.clamp(min=0)]
    vertex_ids[~torch.from_numpy(hit)] = 0
    return Fragments(face_ids_t, vertex_ids, torch.from_numpy(bary))


@dataclass(frozen=True)
class HitFragments:
    """Fragments of the covered pixels only (what `interpolate` needs), compact enough to keep
    many views in memory.

    shape: (B, H, W). pixel: (P,) int64 flat index (b*H*W + row*W + col) of each covered
    pixel, or None when every pixel is covered. vertex_ids: (P, 3) int32. bary: (P, 3) float32.
    About 28 bytes per covered pixel (1.4 MB for a fully covered 224x224 view).
    """

    shape: tuple[int, int, int]
    pixel: torch.Tensor | None
    vertex_ids: torch.Tensor
    bary: torch.Tensor

    def __len__(self) -> int:
        return self.shape[0]

    def to(self, device: torch.device | str, non_blocking: bool = False) -> "HitFragments":
        pixel = None if self.pixel is None else self.pixel.to(device, non_blocking=non_blocking)
        return HitFragments(self.shape, pixel,
                            self.vertex_ids.to(device, non_blocking=non_blocking),
                            self.bary.to(device, non_blocking=non_blocking))

    @staticmethod
    def from_fragments(fragments: Fragments) -> "HitFragments":
        hit = fragments.hit.reshape(-1)
        b, h, w = fragments.face_ids.shape
        vids = fragments.vertex_ids.reshape(-1, 3)
        bary = fragments.bary.reshape(-1, 3)
        if bool(hit.all()):
            return HitFragments((b, h, w), None, vids.to(torch.int32), bary)
        pixel = torch.nonzero(hit).squeeze(1)
        return HitFragments((b, h, w), pixel, vids[pixel].to(torch.int32), bary[pixel])

    @staticmethod
    def concat(items: "list[HitFragments]") -> "HitFragments":
        if not items:
            raise ValueError("need at least one HitFragments batch to concatenate")
        _, h, w = items[0].shape
        if any(it.shape[1:] != (h, w) for it in items):
            raise ValueError("HitFragments to concatenate differ in image size")
        total = sum(it.shape[0] for it in items)
        if all(it.pixel is None for it in items):
            pixel = None
        else:
            parts, offset = [], 0
            for it in items:
                dev = it.vertex_ids.device
                n = it.shape[0] * h * w
                local = (torch.arange(n, device=dev) if it.pixel is None else it.pixel)
                parts.append(local + offset)
                offset += n
            pixel = torch.cat(parts)
        return HitFragments((total, h, w), pixel, torch.cat([it.vertex_ids for it in items]),
                            torch.cat([it.bary for it in items]))

    def select(self, views: "np.ndarray | list[int]") -> "HitFragments":
        """The given views (indices into the batch), in that order."""
        views = [int(v) for v in views]
        return HitFragments.concat([self._view(v) for v in views])

    def _view(self, index: int) -> "HitFragments":
        b, h, w = self.shape
        if not 0 <= index < b:
            raise IndexError(f"view {index} out of range for {b} views")
        n = h * w
        if self.pixel is None:
            sl = slice(index * n, (index + 1) * n)
            return HitFragments((1, h, w), None, self.vertex_ids[sl], self.bary[sl])
        lo, hi = torch.searchsorted(self.pixel, torch.tensor([index * n, (index + 1) * n],
                                                              device=self.pixel.device)).tolist()
        pixel = self.pixel[lo:hi] - index * n
        if hi - lo == n:
            pixel = None
        return HitFragments((1, h, w), pixel, self.vertex_ids[lo:hi], self.bary[lo:hi])


def rasterize_hits(ctx: RenderContext, cameras: Cameras) -> HitFragments:
    """`rasterize`, keeping only what covered pixels need (no full-size id maps)."""
    prim, uv = ctx.cast(cameras)
    b, h, w = prim.shape
    prim = prim.reshape(-1)
    hit = prim != INVALID_ID
    bary = _barycentrics(uv.reshape(-1, 2))
    faces = ctx.faces32
    if hit.all():
        return HitFragments((b, h, w), None, torch.from_numpy(faces[prim.astype(np.int64)]),
                            torch.from_numpy(bary))
    pixel = np.flatnonzero(hit)
    return HitFragments((b, h, w), torch.from_numpy(pixel),
                        torch.from_numpy(faces[prim[pixel].astype(np.int64)]),
                        torch.from_numpy(np.ascontiguousarray(bary[pixel])))


class _BlendHits(torch.autograd.Function):
    """image[pixel] = sum_j bary[:, j] * colors[vertex_ids[:, j]]; background elsewhere.

    Works on contiguous int64 index columns and one channel at a time (the fast paths of
    index_select / index_add on CPU); the backward pass scatters only covered pixels'
    gradients and never builds a (B, H, W, 3, C) intermediate."""

    @staticmethod
    def forward(ctx, colors, vertex_ids, bary, pixel, total, background):
        cols = vertex_ids.t().to(torch.int64).contiguous()          # (3, P)
        w = bary.t().to(colors.dtype).contiguous()                   # (3, P)
        out = colors.index_select(0, cols[0]) * w[0].unsqueeze(1)
        out.addcmul_(colors.index_select(0, cols[1]), w[1].unsqueeze(1))
        out.addcmul_(colors.index_select(0, cols[2]), w[2].unsqueeze(1))
        if pixel is not None:
            image = background.expand(total, colors.shape[1]).clone()
            image.index_copy_(0, pixel, out)
            out = image
        ctx.save_for_backward(cols, w, pixel)
        ctx.num_vertices = colors.shape[0]
        return out

    @staticmethod
    @torch.autograd.function.once_differentiable
    def backward(ctx, grad):
        cols, w, pixel = ctx.saved_tensors
        g = grad if pixel is None else grad.index_select(0, pixel)
        g = g.t().contiguous()                                       # (C, P)
        out = torch.zeros(g.shape[0], ctx.num_vertices, dtype=g.dtype, device=g.device)
        for j in range(3):
            weighted = g * w[j]
            for k in range(g.shape[0]):
                out[k].index_add_(0, cols[j], weighted[k])
        return out.t(), None, None, None, None, None


def interpolate(colors: torch.Tensor, fragments: "Fragments | HitFragments",
                background: tuple[float, float, float] | torch.Tensor = (0.0, 0.0, 0.0)
                ) -> torch.Tensor:
    """Differentiable per-pixel blend of vertex attributes.

    colors: (n, C) float tensor of per-vertex attributes (RGB colours for C = 3).
    fragments: `Fragments` or the compact `HitFragments`.
    Returns (B, H, W, C) with the dtype and device of `colors`; background pixels take
    `background` (C values). Gradients flow to `colors` only through covered pixels.
    """
    if colors.ndim != 2:
        raise ValueError(f"colors must be (n, C); got {tuple(colors.shape)}")
    bg = torch.as_tensor(background, dtype=colors.dtype, device=colors.device)
    if bg.shape != (colors.shape[1],):
        raise ValueError(f"background must have {colors.shape[1]} values; got {tuple(bg.shape)}")
    hits = (fragments if isinstance(fragments, HitFragments)
            else HitFragments.from_fragments(fragments))
    hits = hits.to(colors.device)
    b, h, w = hits.shape
    out = _BlendHits.apply(colors, hits.vertex_ids, hits.bary, hits.pixel, b * h * w, bg)
    return out.view(b, h, w, colors.shape[1])


def face_labels(faces: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Label of each face by majority of its vertices (first vertex's label on a three-way tie).

    faces: (m, 3) int; labels: (n,) int. Returns (m,) int64.
    """
    a, b, c = (labels[faces[:, i]] for i in range(3))
    return np.where((a == b) | (a == c), a, np.where(b == c, b, a)).astype(np.int64)


def category_faces(faces: np.ndarray, labels: np.ndarray, category_id: int,
                   rule: str = "all") -> np.ndarray:
    """(m,) bool: the faces of a category. "all": all three vertices carry its label (the
    released mask); "majority": `face_labels` names it."""
    if rule == "all":
        return (labels[faces] == category_id).all(axis=1)
    if rule == "majority":
        return face_labels(faces, labels) == category_id
    raise ValueError(f"category face rule must be all or majority; got {rule!r}")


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
