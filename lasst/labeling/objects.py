"""Objects by open-vocabulary segmentation: render the room, segment each view by text, vote.

1. What to find: each ``--find`` term is a NYU40 name or alias (:func:`lasst.categories.
   resolve_category`), or free text mapped to the nearest NYU40 name (its words tried last
   first, "leather couch" -> sofa, then the closest name by spelling); the text itself is what
   the segmenter is prompted with, the category is the label written.
2. Views: the method's own viewpoints: cameras on the upper hemisphere of the unit ball around
   the normalised room (:func:`lasst.views.lasst_cameras`, up vector ``(-z x, -z y, x^2+y^2)``),
   azimuths stratified around the room, elevations drawn in [0, pi/2], the method's field of
   view and image size. Walls and ceiling (already found by geometry) are left out of these
   renders: a camera outside the room then sees in, as the released renderer's back-face culling
   lets it see through single-sided walls.
3. Scores: the segmenter gives each pixel a probability per prompt.
4. Fusion: each covered pixel votes for the three vertices of the triangle it hits, weighted by
   its barycentric weights times the visibility ``|cos|`` between the view ray and the face
   normal (a face seen edge-on says little). A vertex's score per prompt is its weighted mean;
   it takes the best prompt's category when that score reaches ``min_confidence``, otherwise,
   or when no view saw it, it stays unlabelled.
"""

from __future__ import annotations

import difflib
import math
import re
from dataclasses import dataclass

import numpy as np
import torch

from lasst.categories import NYU40, Category, resolve_category


@dataclass(frozen=True)
class FindTarget:
    """A category to find: ``text`` the prompt given to the segmenter, ``category`` the label."""

    text: str
    category: Category


def _try(name: str) -> Category | None:
    try:
        return resolve_category(name)
    except ValueError:
        return None


def _nearest_category(text: str, names: list[str]) -> Category | None:
    """The category a free-text term names: the whole text, then its words last first (also
    without a plural ending), then the closest name by spelling."""
    found = _try(text)
    if found is not None:
        return found
    words = [w.lower() for w in re.findall(r"[a-zA-Z]+", text)]
    for word in reversed(words):
        for form in (word, word[:-1] if word.endswith("s") else "",
                     word[:-2] if word.endswith("es") else ""):
            if form and _try(form) is not None:
                return _try(form)
    for candidate in [text.lower()] + list(reversed(words)):
        close = difflib.get_close_matches(candidate, names, n=1, cutoff=0.8)
        if close:
            return resolve_category(close[0])
    return None


def resolve_find_terms(terms: list[str]) -> list[FindTarget]:
    """Map each term to a NYU40 category; ``ValueError`` (one sentence) for one that maps to none."""
    if not terms:
        raise ValueError("--find needs at least one category name")
    names = [c.name for c in NYU40[1:]]
    out: list[FindTarget] = []
    for term in terms:
        text = " ".join(str(term).split())
        if not text:
            raise ValueError(f"a category to find is empty, got {term!r}")
        category = _nearest_category(text, names)
        if category is None or category.id == 0:
            raise ValueError(f"'{text}' maps to no NYU40 category to find; use a name such as "
                             f"'sofa', 'table' or 'lamp'")
        if any(t.category.id == category.id for t in out):
            raise ValueError(f"'{text}' and another term both map to {category.name}; "
                             "give each category once")
        out.append(FindTarget(text, category))
    return out


def labelling_cameras(count: int, fov: float, image_size: int, distance: tuple[float, float],
                      seed: int = 0):
    """``count`` upper-hemisphere cameras (stratified azimuth) looking at the unit ball's centre."""
    from lasst.views import lasst_cameras

    if count < 1:
        raise ValueError(f"the number of views must be at least 1, got {count}")
    rng = np.random.default_rng(seed)
    azim = 2 * math.pi * (np.arange(count) + rng.uniform(0, 1, count)) / count
    elev = rng.uniform(0.0, math.pi / 2, count)
    dist = rng.uniform(distance[0], distance[1], count)
    return lasst_cameras(elev, azim, dist, np.zeros(3), fov, image_size)


def fuse_view_scores(n_vertices: int, face_normals: np.ndarray, centroids: np.ndarray,
                     cameras, fragments, probabilities: torch.Tensor
                     ) -> tuple[np.ndarray, np.ndarray]:
    """Visibility-weighted per-vertex mean of per-pixel scores.

    Args:
        face_normals, centroids: ``(m, 3)`` of the rendered mesh's faces (unit-ball frame).
        cameras: the views; fragments: their :class:`lasst.render.Fragments`.
        probabilities: ``(B, P, H, W)`` per-pixel scores per prompt.

    Returns:
        ``(scores (n, P) float64, weight (n,) float64)``; unseen vertices have weight 0.
    """
    p = probabilities.shape[1]
    weight = np.zeros(n_vertices)
    total = np.zeros((n_vertices, p))
    face_ids = fragments.face_ids.numpy()
    vertex_ids = fragments.vertex_ids.numpy()
    bary = fragments.bary.numpy().astype(np.float64)
    probs = probabilities.numpy().astype(np.float64)
    for b in range(face_ids.shape[0]):
        hit = face_ids[b] >= 0
        if not hit.any():
            continue
        fid = face_ids[b][hit]
        ray = centroids[fid] - cameras.eye[b]
        ray /= np.maximum(np.linalg.norm(ray, axis=1, keepdims=True), 1e-12)
        vis = np.abs(np.einsum("ij,ij->i", ray, face_normals[fid]))
        w = bary[b][hit] * vis[:, None]                       # (K, 3)
        s = probs[b][:, hit].T                                # (K, P)
        vids = vertex_ids[b][hit]
        for j in range(3):
            np.add.at(weight, vids[:, j], w[:, j])
            np.add.at(total, vids[:, j], w[:, j, None] * s)
    scores = np.divide(total, weight[:, None], out=np.zeros_like(total),
                       where=weight[:, None] > 0)
    return scores, weight


def decide_labels(scores: np.ndarray, weight: np.ndarray, category_ids: list[int],
                  min_confidence: float) -> np.ndarray:
    """Per vertex the best prompt's category where its score >= ``min_confidence``, else 0."""
    if not 0.0 <= min_confidence <= 1.0:
        raise ValueError(f"min_confidence must lie in [0, 1], got {min_confidence}")
    best = scores.argmax(axis=1)
    conf = scores[np.arange(len(scores)), best]
    ids = np.asarray(category_ids, dtype=np.int64)[best]
    return np.where((weight > 0) & (conf >= min_confidence), ids, 0).astype(np.int64)


@dataclass(frozen=True)
class ObjectResult:
    """Labels ``(n,) int64`` of the found objects (0 elsewhere), ``confidence (n,)`` the fused
    score of each vertex's best prompt (0 where no view saw it), and how they were made."""

    labels: np.ndarray
    confidence: np.ndarray
    targets: tuple[FindTarget, ...]
    views: int
    seen_vertices: int

    def summary(self, model: str, min_confidence: float) -> dict:
        return {"method": "text-prompted 2D segmentation of rendered views, visibility-weighted "
                          "vertex vote",
                "model": model, "views": self.views, "min_confidence": min_confidence,
                "seen_vertices": self.seen_vertices,
                "find": [{"text": t.text, "category": t.category.name, "id": t.category.id,
                          "vertices": int((self.labels == t.category.id).sum())}
                         for t in self.targets]}


def label_objects(scene, targets: list[FindTarget], segmenter, structure_labels: np.ndarray,
                  views: int = 24, min_confidence: float = 0.5, settings=None, seed: int = 0
                  ) -> ObjectResult:
    """Find ``targets`` among the vertices that are not floor, wall or ceiling."""
    from lasst.gravity import face_geometry
    from lasst.pipeline import normalize_vertices
    from lasst.render import RenderContext, interpolate, rasterize
    from lasst.settings import StylizeSettings

    settings = settings or StylizeSettings()
    unit, _, _ = normalize_vertices(scene.vertices)
    structural = np.isin(structure_labels, (1, 22))
    keep = ~structural[scene.faces].all(axis=1)
    faces = scene.faces[keep]
    if len(faces) == 0:
        raise ValueError(f"{scene.source}: nothing but walls and ceiling to search for objects")
    normals, _, centroids = face_geometry(unit, faces)
    ctx = RenderContext(unit, faces)
    cams = labelling_cameras(views, settings.fov, settings.image_size, settings.camera_distance,
                             seed)
    frags = rasterize(ctx, cams)
    images = interpolate(torch.from_numpy(scene.colors.astype(np.float32)), frags,
                         (0.1, 0.1, 0.1))
    probs = segmenter.probabilities(images, [t.text for t in targets])
    scores, weight = fuse_view_scores(scene.n_vertices, normals, centroids, cams, frags, probs)
    labels = decide_labels(scores, weight, [t.category.id for t in targets], min_confidence)
    labels[np.isin(structure_labels, (1, 2, 22))] = 0
    confidence = np.where(weight > 0, scores.max(axis=1), 0.0)
    return ObjectResult(labels=labels, confidence=confidence, targets=tuple(targets),
                        views=len(cams),
                        seen_vertices=int((weight > 0).sum()))
