"""Texel-space styling (``color_space="texture"``), an extension beyond the paper.

The colour network is a field over 3D positions, so it can colour a textured scan's texels as
well as its vertices: the category's charts are rasterised in UV space at a working density (at
most ``texel_budget`` texels; the atlas's own density when it fits), each working texel's
surface point (its barycentric blend of the face's vertices) is encoded once, and the network
styles those points. A render samples the working texture at each covered pixel's UV
(``grid_sample``, bilinear, differentiable) where the pixel's face belongs to the category, and
takes the vertex colours elsewhere, as vertex styling does. The HSV regulariser compares the
styled texels with the input texture's at the same texels.

At the end the working texture's change (styled minus input, in the sRGB encoding) is carried a
few texels past the category's charts, upsampled bilinearly to every atlas texel of the
category's faces and added to the input texture there (``lasst.scene.texel.add_change``):
the output keeps the atlas's detail, and texels of other faces keep their bytes. The vertices
of the category take the styled working texture at their UVs (for the vertex-coloured outputs
and the scores, which are rendered from vertex colours).
"""

from __future__ import annotations

import numpy as np
import torch

from .optimize import CategoryRun
from .render import HitFragments, interpolate
from .scene.texel import (TexelHits, add_change, bilinear, fill_rings, texel_uv,
                          uv_texel_hits)
from .vcdn import stylized_colors

#: Working texels past a chart's edge that take its change before the upsampling.
_WORK_RINGS = 2


def working_size(uv: np.ndarray, faces: np.ndarray, face_is_target: np.ndarray,
                 atlas: tuple[int, int], budget: int) -> tuple[int, int]:
    """The working texture's (h, w): the atlas's, shrunk evenly until the category's charts
    (their UV area) hold at most ``budget`` texels."""
    tri = np.asarray(uv, np.float64)[faces[face_is_target]]
    e1, e2 = tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]
    area = 0.5 * np.abs(e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0]).sum()
    h, w = atlas
    scale = min(1.0, float(np.sqrt(budget / max(area * h * w, 1e-12))))
    return max(8, int(round(h * scale))), max(8, int(round(w * scale)))


def check_textured(scene) -> None:
    if scene.texture is None:
        raise ValueError("color_space=texture needs a textured scan (a texture on UVs); this "
                         "scan has none, use color_space=vertex")


class TexelCategoryRun(CategoryRun):
    """`CategoryRun` whose network styles the category's texels (see the module docstring)."""

    def prepare_inputs(self) -> None:
        from PIL import Image

        scene, run_env = self.run_env.scene, self.run_env
        check_textured(scene)
        faces = np.asarray(scene.faces, dtype=np.int64)
        self.face_is_cat = np.asarray(self.target.face_is_target, dtype=bool)
        self.atlas = scene.texture.image
        self.work_size = working_size(scene.texture.uv, faces, self.face_is_cat,
                                      self.atlas.shape[:2], self.settings.texel_budget)
        h, w = self.work_size
        hits = uv_texel_hits(scene.texture.uv, faces, (h, w), self.face_is_cat)
        flat, first = np.unique(hits.rows * w + hits.cols, return_index=True)
        if not len(flat):
            raise ValueError(f"category '{self.target.name}' covers no texel of the atlas at "
                             f"{w}x{h}; raise texel_budget")
        hits = TexelHits(hits.rows[first], hits.cols[first], hits.face[first], hits.bary[first])
        self.work_flat = flat
        points = np.einsum("kj,kjc->kc", hits.bary, run_env.unit[faces[hits.face]])
        work = np.asarray(Image.fromarray(self.atlas).resize((w, h), Image.Resampling.BOX),
                          dtype=np.float32) / 255.0
        device = self.device
        self.work_initial = torch.from_numpy(work).to(device)
        self.initial = self.work_initial.view(-1, 3)[torch.from_numpy(flat).to(device)]
        with torch.no_grad():
            self.encoded = self.net.encode(torch.from_numpy(points.astype(np.float32)).to(device))
        if self.mlp_bf16:
            self.encoded = self.encoded.to(torch.bfloat16)
        self.flat_t = torch.from_numpy(flat).to(device)
        # the regulariser compares the styled working texels with these (CategoryRun.loss)
        self.free_t = torch.arange(len(flat), device=device)
        is_cat_vertex = np.zeros(len(scene.vertices), dtype=bool)
        is_cat_vertex[faces[self.face_is_cat].ravel()] = True
        self.cat_vertex = torch.from_numpy(is_cat_vertex).to(device)
        self.uv_t = torch.from_numpy(np.asarray(scene.texture.uv, np.float32)).to(device)

    def mlp(self) -> torch.Tensor:
        """The category's working texels (k, 3), styled."""
        with self._mlp_precision():
            residual = self.net.forward_encoded(self.encoded)
        return stylized_colors(self.initial, residual.float())

    def working_texture(self, texels: torch.Tensor) -> torch.Tensor:
        h, w = self.work_size
        return self.work_initial.reshape(-1, 3).index_put((self.flat_t,), texels).view(h, w, 3)

    def render(self, styled: torch.Tensor, frags: HitFragments) -> torch.Tensor:
        frags = frags.to(self.device)
        b, h, w = frags.shape
        base = interpolate(self.colors, frags, self.run_env.background).reshape(-1, 3)
        vids = frags.vertex_ids.to(torch.int64)
        on_cat = self.cat_vertex[vids].all(dim=1)
        which = torch.nonzero(on_cat).squeeze(1)
        uv = (frags.bary[which].unsqueeze(2) * self.uv_t[vids[which]]).sum(dim=1)
        u, v = torch.remainder(uv[:, 0], 1.0), torch.remainder(uv[:, 1], 1.0)
        grid = torch.stack([u * 2 - 1, (1 - v) * 2 - 1], dim=1).view(1, 1, -1, 2)
        texture = self.working_texture(styled).permute(2, 0, 1).unsqueeze(0)
        sampled = torch.nn.functional.grid_sample(texture, grid, mode="bilinear",
                                                  padding_mode="border", align_corners=False)
        pixel = which if frags.pixel is None else frags.pixel[which]
        image = base.index_copy(0, pixel, sampled[0, :, 0].t().to(base.dtype))
        return image.view(b, h, w, 3).permute(0, 3, 1, 2)

    def final_colors(self) -> torch.Tensor:
        """The vertex colours (n, 3): the category's vertices sample the styled working
        texture at their UVs; also keeps the styled working texture for `apply_to`."""
        self.net.set_step(self.settings.iterations, self.settings.iterations)
        with torch.no_grad():
            self.final_work = self.working_texture(self.mlp()).cpu().numpy().astype(np.float64)
        scene = self.run_env.scene
        free = self.target.free
        colors = self.colors.clone()
        at_vertices = bilinear(self.final_work, np.asarray(scene.texture.uv)[free])
        colors[torch.from_numpy(free).to(self.device)] = torch.from_numpy(
            np.clip(at_vertices, 0, 1).astype(np.float32)).to(self.device)
        return colors

    def color_change(self, final: torch.Tensor) -> float:
        """Mean absolute change of the category's working texels (``final_colors`` keeps them)
        against the atlas's texels before the run; ``final`` (the vertex colours) is not used."""
        styled = torch.from_numpy(self.final_work.reshape(-1, 3)[self.work_flat])
        return float((styled.float() - self.initial.cpu().float()).abs().mean())

    def apply_to(self, image: np.ndarray) -> np.ndarray:
        """``image`` (the atlas so far) with this category's styled change upsampled onto every
        atlas texel of its faces (texels of other faces keep their bytes)."""
        scene = self.run_env.scene
        h, w = self.work_size
        known = np.zeros(h * w, dtype=bool)
        known[self.work_flat] = True
        known = known.reshape(h, w)
        change = np.where(known[:, :, None], self.final_work
                          - self.work_initial.cpu().numpy().astype(np.float64), 0.0)
        change = fill_rings(change, known, _WORK_RINGS)
        hits = uv_texel_hits(scene.texture.uv, scene.faces, image.shape[:2], self.face_is_cat)
        at = bilinear(change, texel_uv(hits.rows, hits.cols, image.shape[:2]))
        return add_change(image, hits, at, "srgb")

