import math

import numpy as np
import pytest
import torch

from lasst.pipeline import normalize_vertices
from lasst.render import RenderContext, face_labels, look_at_rays
from lasst.settings import StylizeSettings
from lasst.views import (CategoryNotVisibleError, jittered_lasst_cameras, lasst_up,
                         overview_cameras, search_lasst_views, spherical_to_eye,
                         text2mesh_cameras)


def test_up_vector_points_to_plus_z_and_is_orthogonal_to_view():
    rng = np.random.default_rng(0)
    elev = rng.uniform(0.05, math.pi / 2, 50)
    azim = rng.uniform(0, 2 * math.pi, 50)
    eye = spherical_to_eye(elev, azim, np.ones(50))
    up = lasst_up(eye)
    assert (up[:, 2] >= 0).all()
    # (-zx, -zy, x²+y²) · (x, y, z) = 0: the up vector is tangent to the sphere
    np.testing.assert_allclose((up * eye).sum(1), 0, atol=1e-12)
    assert lasst_up(np.array([[0.0, 0.0, 1.0]])).tolist() == [[0.0, 1.0, 0.0]]


def test_rooms_are_never_upside_down(small_room):
    """The image's top row is higher (in z) than its bottom row for every LASST camera."""
    unit, _, _ = normalize_vertices(small_room.vertices)
    rng = np.random.default_rng(1)
    settings = StylizeSettings(n_views=20, image_size=8)
    from lasst.views import ViewSet
    views = ViewSet(rng.uniform(0.1, math.pi / 2, 30), rng.uniform(0, 6.2, 30), np.ones(30), np.ones(30),
                    np.zeros(3), np.zeros(30))
    cams = jittered_lasst_cameras(views, settings, rng)
    rays = look_at_rays(cams)
    assert (rays[:, 0, :, 5] > rays[:, -1, :, 5]).all()


def test_search_keeps_views_within_bounds(small_room):
    unit, _, _ = normalize_vertices(small_room.vertices)
    ctx = RenderContext(unit, small_room.faces)
    is_floor = torch.from_numpy(face_labels(small_room.faces, small_room.labels) == 2)
    s = StylizeSettings(max_views=20, search_candidates=50, search_image_size=32)
    out = search_lasst_views(ctx, is_floor, s, np.random.default_rng(0), np.zeros(3))
    assert len(out.views) == 20
    lo, hi = out.bounds
    assert ((out.views.ratios > lo) & (out.views.ratios < hi)).all()
    assert (out.views.elev >= 0).all() and (out.views.elev <= math.pi / 2).all()
    # the same seed replays the same views
    again = search_lasst_views(ctx, is_floor, s, np.random.default_rng(0), np.zeros(3))
    np.testing.assert_array_equal(out.views.azim, again.views.azim)


def test_search_widens_bounds_and_reports_invisible_category(small_room):
    unit, _, _ = normalize_vertices(small_room.vertices)
    ctx = RenderContext(unit, small_room.faces)
    nothing = torch.zeros(len(small_room.faces), dtype=torch.bool)
    s = StylizeSettings(search_candidates=10, search_rounds=3, search_image_size=16)
    with pytest.raises(CategoryNotVisibleError, match="0 of 30 candidate views"):
        search_lasst_views(ctx, nothing, s, np.random.default_rng(0), np.zeros(3))


def test_text2mesh_cameras_front_view_and_radius():
    s = StylizeSettings()
    cams = text2mesh_cameras(s, np.random.default_rng(0))
    assert len(cams) == 5
    np.testing.assert_allclose(np.linalg.norm(cams.eye, axis=1), 2.0, atol=1e-2)
    np.testing.assert_allclose(cams.eye[0], [0, 0, 2.0])
    assert (cams.up == [0, 1, 0]).all()


def test_overview_cameras_see_the_room(small_room):
    from lasst.render import rasterize
    unit, _, _ = normalize_vertices(small_room.vertices)
    frags = rasterize(RenderContext(unit, small_room.faces), overview_cameras(32, math.pi / 3))
    assert (frags.hit.flatten(1).float().mean(1) > 0.2).all()
