import math

import numpy as np
import pytest
import torch

from lasst.render import (Cameras, RenderContext, face_labels,
                          interpolate, look_at_rays, rasterize)


def _quad():
    """A unit square in the z=0 plane made of two triangles, seen from +z."""
    v = np.array([[-1, -1, 0], [1, -1, 0], [1, 1, 0], [-1, 1, 0]], dtype=np.float64)
    f = np.array([[0, 1, 2], [0, 2, 3]])
    return v, f


def _top_camera(size=16, height=3.0):
    return Cameras(np.array([[0, 0, height]], float), np.zeros((1, 3)),
                   np.array([[0, 1.0, 0]]), math.pi / 3, size)


def test_fragments_shapes_and_dtypes():
    v, f = _quad()
    frags = rasterize(RenderContext(v, f), _top_camera(size=20))
    assert frags.face_ids.shape == (1, 20, 20) and frags.face_ids.dtype == torch.int64
    assert frags.vertex_ids.shape == (1, 20, 20, 3)
    assert frags.bary.shape == (1, 20, 20, 3) and frags.bary.dtype == torch.float32
    hit = frags.hit
    assert hit.any() and (~hit).any()
    # barycentrics of covered pixels sum to one and are the blend weights of the hit point
    np.testing.assert_allclose(frags.bary[hit].sum(-1).numpy(), 1.0, atol=1e-5)
    assert (frags.bary[~hit] == 0).all() and (frags.face_ids[~hit] == -1).all()


def test_barycentric_reference_values():
    """The blended vertex position of every pixel is where its ray meets the plane."""
    v, f = _quad()
    cam = _top_camera(size=12, height=2.0)
    frags = rasterize(RenderContext(v, f), cam)
    pos = interpolate(torch.from_numpy(v), frags)[0]          # (H, W, 3) blended positions
    rays = look_at_rays(cam)[0]
    t = -rays[..., 2] / rays[..., 5]
    expected = rays[..., :3] + t[..., None] * rays[..., 3:]
    hit = frags.hit[0].numpy()
    np.testing.assert_allclose(pos.numpy()[hit], expected[hit], atol=1e-4)


def test_image_orientation_up_is_top_row():
    """+y (the camera's up) appears in the top rows; +x to the right."""
    v = np.array([[0, 0.5, 0], [0.2, 0.9, 0], [-0.2, 0.9, 0],       # triangle above centre
                  [0.5, -0.1, 0], [0.9, 0.1, 0], [0.9, -0.1, 0]])   # triangle right of centre
    f = np.array([[0, 1, 2], [3, 5, 4]])   # both counter-clockwise seen from the camera
    frags = rasterize(RenderContext(v, f), _top_camera(size=32, height=2.0))
    rows, cols = np.nonzero((frags.face_ids[0] == 0).numpy())
    assert rows.mean() < 16
    rows, cols = np.nonzero((frags.face_ids[0] == 1).numpy())
    assert cols.mean() > 16


def test_back_faces_are_culled_and_rays_continue_behind_them():
    """A sheet facing away from the camera is not drawn; the ray goes on to the front-facing
    sheet behind it, whose barycentrics are those of its own hit point."""
    v, f = _quad()
    behind = v + [0, 0, -0.5]                       # front-facing, below
    above = v * [0.5, 0.5, 1] + [0, 0, 0.5]         # smaller sheet above, wound to face down
    verts = np.concatenate([behind, above])
    faces = np.concatenate([f, f[:, ::-1] + 4])
    cam = _top_camera(size=24, height=2.0)
    culled = rasterize(RenderContext(verts, faces), cam)
    both = rasterize(RenderContext(verts, faces, cull_back_faces=False), cam)
    assert (both.face_ids[0] >= 2).any()            # two-sided: the upper sheet is seen
    assert (culled.face_ids[0] < 2).all()            # culled: never
    seen_through = (both.face_ids[0] >= 2) & culled.hit[0]
    assert seen_through.sum() > 20
    pos = interpolate(torch.from_numpy(verts), culled)[0]
    np.testing.assert_allclose(pos[culled.hit[0]][:, 2].numpy(), -0.5, atol=1e-5)
    rays = look_at_rays(cam)[0]
    t = (-0.5 - rays[..., 2]) / rays[..., 5]
    expected = rays[..., :3] + t[..., None] * rays[..., 3:]
    hit = culled.hit[0].numpy()
    np.testing.assert_allclose(pos.numpy()[hit], expected[hit], atol=1e-4)
    colors = torch.rand(8, 3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda c: interpolate(c, culled, (0.1, 0.1, 0.1)), (colors,))


def test_a_mesh_seen_only_from_behind_is_background():
    v, f = _quad()
    frags = rasterize(RenderContext(v, f[:, ::-1].copy()), _top_camera(size=16))
    assert not frags.hit.any()
    frags = rasterize(RenderContext(v, f[:, ::-1].copy(), cull_back_faces=False),
                      _top_camera(size=16))
    assert frags.hit.any()


def test_interpolate_gradient_matches_finite_differences():
    v, f = _quad()
    frags = rasterize(RenderContext(v, f), _top_camera(size=8))
    colors = torch.rand(4, 3, dtype=torch.float64, requires_grad=True)
    assert torch.autograd.gradcheck(lambda c: interpolate(c, frags, (0.1, 0.1, 0.1)), (colors,))


def test_gradient_is_linear_blend_weights():
    """d(sum of image)/d(colour of vertex i) equals the total barycentric weight of i."""
    v, f = _quad()
    frags = rasterize(RenderContext(v, f), _top_camera(size=10))
    colors = torch.rand(4, 3, requires_grad=True)
    interpolate(colors, frags).sum().backward()
    weights = torch.zeros(4).index_add_(0, frags.vertex_ids.reshape(-1),
                                        frags.bary.reshape(-1))
    np.testing.assert_allclose(colors.grad[:, 0].numpy(), weights.numpy(), rtol=1e-5)


def test_background_and_untouched_vertices_carry_no_gradient():
    v, f = _quad()
    v = np.concatenate([v, [[5, 5, 0], [6, 5, 0], [5, 6, 0]]])     # a triangle out of view
    f = np.concatenate([f, [[4, 5, 6]]])
    frags = rasterize(RenderContext(v, f), _top_camera(size=10))
    colors = torch.rand(7, 3, requires_grad=True)
    img = interpolate(colors, frags, (0.1, 0.2, 0.3))
    np.testing.assert_allclose(img[~frags.hit].detach().numpy(), [[0.1, 0.2, 0.3]] *
                               int((~frags.hit).sum()), atol=1e-7)
    img.sum().backward()
    assert (colors.grad[4:] == 0).all()


def test_occlusion_nearest_surface_wins():
    v, f = _quad()
    near = v.copy()
    near[:, 2] = 0.5
    near[:, :2] *= 0.3
    verts = np.concatenate([v, near])
    faces = np.concatenate([f, f + 4])
    frags = rasterize(RenderContext(verts, faces), _top_camera(size=16))
    centre = frags.face_ids[0, 8, 8].item()
    assert centre in (2, 3)


def test_face_labels():
    v, f = _quad()
    labels = np.array([2, 2, 2, 5])
    fl = face_labels(f, labels)
    assert fl.tolist() == [2, 2]


def test_bad_input_messages():
    v, f = _quad()
    with pytest.raises(ValueError, match=r"\(n, 3\)"):
        RenderContext(v[:, :2], f)
    with pytest.raises(ValueError, match="face indices"):
        RenderContext(v, f + 10)
    with pytest.raises(ValueError, match="without faces"):
        RenderContext(v, np.zeros((0, 3), int))
    frags = rasterize(RenderContext(v, f), _top_camera(size=4))
    with pytest.raises(ValueError, match=r"\(n, C\)"):
        interpolate(torch.rand(4), frags)
    with pytest.raises(ValueError, match="background"):
        interpolate(torch.rand(4, 3), frags, (0.1, 0.1))
    with pytest.raises(ValueError, match="coincides"):
        look_at_rays(Cameras(np.zeros((1, 3)), np.zeros((1, 3)), np.array([[0, 1.0, 0]]), 1.0, 4))
    with pytest.raises(ValueError, match="parallel"):
        look_at_rays(Cameras(np.array([[0, 0, 1.0]]), np.zeros((1, 3)), np.array([[0, 0, 1.0]]),
                             1.0, 4))


def test_fragments_are_reused_across_colours():
    v, f = _quad()
    frags = rasterize(RenderContext(v, f), _top_camera(size=6))
    a, b = torch.rand(4, 3), torch.rand(4, 3)
    # the image is linear in the colours: one set of fragments serves every colouring
    torch.testing.assert_close(interpolate(a + b, frags), interpolate(a, frags)
                               + interpolate(b, frags))


def _grazing_triangle():
    """A small triangle near the image's edge of a camera at the origin looking along +z
    (field of view pi/3), whose normal (-1, 0, 0.3) points away from the viewing axis
    (n . forward = 0.3 > 0) but towards every ray that meets it (n . p = -0.2 < 0 for each
    point p of its plane)."""
    p0 = np.array([0.5, 0.0, 1.0])
    along, across = np.array([0.3, 0.0, 1.0]), np.array([0.0, 1.0, 0.0])
    v0 = p0 - 0.2 * along - 0.1 * across
    v = np.stack([v0, v0 + 0.4 * along, v0 + 0.2 * across])
    n = np.cross(v[1] - v[0], v[2] - v[0])
    assert n @ [0, 0, 1] > 0 and n @ (p0 / np.linalg.norm(p0)) < 0
    cam = Cameras(np.zeros((1, 3)), np.array([[0, 0, 1.0]]), np.array([[0, 1.0, 0]]),
                  math.pi / 3, 64)
    return v, np.array([[0, 1, 2]]), cam


def test_back_faces_are_culled_per_face_by_default_not_per_ray():
    v, f, cam = _grazing_triangle()
    per_face = rasterize(RenderContext(v, f), cam)
    per_ray = rasterize(RenderContext(v, f, cull_rule="ray"), cam)
    both = rasterize(RenderContext(v, f, cull_back_faces=False), cam)
    assert int(both.hit.sum()) > 5                      # the camera sees the triangle
    assert int(per_ray.hit.sum()) == int(both.hit.sum())
    assert int(per_face.hit.sum()) == 0                 # Kaolin drops it whole
    # wound the other way it faces the viewing axis: per face drawn, per ray culled
    flipped = np.ascontiguousarray(f[:, ::-1])
    assert int(rasterize(RenderContext(v, flipped), cam).hit.sum()) == int(both.hit.sum())
    assert int(rasterize(RenderContext(v, flipped, cull_rule="ray"), cam).hit.sum()) == 0
    with pytest.raises(ValueError, match="cull_rule"):
        RenderContext(v, f, cull_rule="pixel")


def test_category_faces_need_all_three_vertices_by_default():
    from lasst.render import category_faces

    f = np.array([[0, 1, 2], [1, 2, 3], [2, 3, 4]])
    labels = np.array([8, 8, 8, 1, 1])
    assert category_faces(f, labels, 8).tolist() == [True, False, False]
    assert category_faces(f, labels, 8, "majority").tolist() == [True, True, False]
    assert category_faces(f, labels, 1).tolist() == [False, False, False]
    with pytest.raises(ValueError, match="all or majority"):
        category_faces(f, labels, 8, "any")
