import math

import numpy as np
import pytest
import torch

from lasst.pipeline import normalize_vertices
from lasst.render import RenderContext, face_labels, look_at_rays, rasterize
from lasst.settings import StylizeSettings
from lasst.views import (CategoryNotVisibleError, jittered_lasst_cameras, lasst_cameras,
                         lasst_up,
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
    views = ViewSet(rng.uniform(0.1, math.pi / 2, 30), rng.uniform(0, 6.2, 30), np.ones(30),
                    np.ones(30),
                    np.zeros(3), np.zeros(30))
    cams = jittered_lasst_cameras(views, settings, rng)
    rays = look_at_rays(cams)
    assert (rays[:, 0, :, 5] > rays[:, -1, :, 5]).all()


@pytest.mark.parametrize("ratio_mode", ["alone", "visible"])
def test_search_keeps_views_within_the_configured_bounds(small_room, ratio_mode):
    """Each kept view's fraction, measured again independently, lies in the configured
    (0.25, 0.70): the floor never needs the bounds widened."""
    unit, _, _ = normalize_vertices(small_room.vertices)
    ctx = RenderContext(unit, small_room.faces)
    is_floor = face_labels(small_room.faces, small_room.labels) == 2
    alone = RenderContext(unit, small_room.faces[is_floor])
    s = StylizeSettings(max_views=20, search_image_size=32, ratio_mode=ratio_mode)
    out = search_lasst_views(ctx, torch.from_numpy(is_floor), s, np.random.default_rng(0),
                             np.zeros(3), alone)
    assert len(out.views) == 20 and out.attempts == 20
    assert out.bounds == (0.25, 0.7)
    assert ((out.views.ratios > 0.25) & (out.views.ratios < 0.70)).all()
    assert (out.views.elev >= 0).all() and (out.views.elev <= math.pi / 2).all()
    cams = lasst_cameras(out.views.elev, out.views.azim, out.views.dist, np.zeros(3),
                         out.views.fov, 32)
    if ratio_mode == "alone":
        again = rasterize(alone, cams).hit.flatten(1).float().mean(1).numpy()
    else:
        frags = rasterize(ctx, cams)
        again = (frags.hit & torch.from_numpy(is_floor)[frags.face_ids.clamp(min=0)]
                 ).flatten(1).float().mean(1).numpy()
    np.testing.assert_allclose(again, out.views.ratios, atol=1e-6)
    # the same seed replays the same views
    again = search_lasst_views(ctx, torch.from_numpy(is_floor), s, np.random.default_rng(0),
                               np.zeros(3), alone)
    np.testing.assert_array_equal(out.views.azim, again.views.azim)


def test_search_widens_after_failed_attempts_and_reports_an_invisible_category(small_room):
    unit, _, _ = normalize_vertices(small_room.vertices)
    ctx = RenderContext(unit, small_room.faces)
    nothing = torch.zeros(len(small_room.faces), dtype=torch.bool)
    s = StylizeSettings(max_views=6, search_candidates=10, search_image_size=16,
                        ratio_mode="visible")
    with pytest.raises(CategoryNotVisibleError, match=r"only 0 of 60 candidate views show the "
                                                      r"category in 0\.19 < R < 0\.76"):
        search_lasst_views(ctx, nothing, s, np.random.default_rng(0), np.zeros(3))


def test_text2mesh_cameras_front_view_and_radius():
    s = StylizeSettings()
    cams = text2mesh_cameras(s, np.random.default_rng(0))
    assert len(cams) == 5
    np.testing.assert_allclose(np.linalg.norm(cams.eye, axis=1), 2.0, atol=1e-2)
    np.testing.assert_allclose(cams.eye[0], [2.0, 0, 0])      # the released sampler: +x
    assert (cams.up == [0, 1, 0]).all()
    z = text2mesh_cameras(s.replace(text2mesh_front="z"), np.random.default_rng(0))
    np.testing.assert_allclose(z.eye[0], [0, 0, 2.0])


def test_overview_cameras_see_the_room(small_room):
    from lasst.render import rasterize
    unit, _, _ = normalize_vertices(small_room.vertices)
    frags = rasterize(RenderContext(unit, small_room.faces), overview_cameras(32, math.pi / 3))
    assert (frags.hit.flatten(1).float().mean(1) > 0.2).all()
