"""The released method's behaviour, checked where it differs from the obvious reading: back
faces on a single-sided open room, the released view search, progressive encoding, the HSV
input, the second augmentation batch, the scores, the learning rate and the category order."""

import json
import math

import numpy as np
import pytest
import torch

from lasst.optimize import CategoryRun, run_targets
from lasst.pipeline import run_to_directory, stylize
from lasst.prompts import resolve_prompts
from lasst.render import RenderContext, look_at_rays
from lasst.session import RunSession
from lasst.settings import StylizeSettings
from lasst.testing.synthetic import make_open_room
from lasst.vcdn import VCDN, progressive_band_weights
from lasst.views import released_search

SMALL = dict(iterations=3, image_size=64, search_image_size=32, score_views=3,
             fourier_features=32, mlp_width=64)


@pytest.fixture(scope="module")
def open_room():
    return make_open_room(seed=0, resolution=0.2)


def test_open_room_is_single_sided_and_faces_in(open_room):
    """The generator's own geometry, checked independently: floor normals up, wall normals
    towards the room's middle, one sheet per wall (no thickness)."""
    v, f, lab = open_room.vertices, open_room.faces, open_room.labels
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    centre = v[f].mean(1)
    floor, wall = lab[f[:, 0]] == 2, lab[f[:, 0]] == 1
    assert (n[floor][:, 2] > 0).all()
    middle = np.array([2.5, 2.0, 1.3])
    assert ((n[wall] * (middle - centre[wall])).sum(1) > 0).all()
    assert np.unique(np.round(v[lab == 1][:, 1], 6)).tolist()[:2] == [0.0, 0.2]  # wall at y=0


def _front_facing(ctx: RenderContext, cameras, prim: np.ndarray) -> np.ndarray:
    """n . forward per hit pixel, forward the viewing axis of the pixel's camera (negative:
    the face looks at the camera by the released renderer's per-face rule), from the
    context's own vertices and faces."""
    forward = cameras.target - cameras.eye
    forward = forward / np.linalg.norm(forward, axis=1, keepdims=True)
    per_pixel = np.repeat(forward, cameras.image_size ** 2, axis=0)
    prim = prim.reshape(-1)
    hit = prim != np.iinfo(np.uint32).max
    v = ctx.vertices.astype(np.float64)
    f = ctx.faces.numpy()[prim[hit].astype(np.int64)]
    n = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])
    return (n * per_pixel[hit]).sum(1)


@pytest.fixture
def cast_log(monkeypatch):
    """Every ray cast of the run, with how many pixels show a back face as cast and how many
    would without culling (the same mesh, the same cameras)."""
    original = RenderContext.cast
    log = []

    def spy(self, cameras):
        prim, uv = original(self, cameras)
        back = int((_front_facing(self, cameras, prim) >= 0).sum())
        two_sided = RenderContext(self.vertices, self.faces.numpy(), cull_back_faces=False)
        prim2, _ = original(two_sided, cameras)
        back2 = int((_front_facing(two_sided, cameras, prim2) >= 0).sum())
        log.append({"size": cameras.image_size, "views": len(cameras),
                    "culled": self.cull_back_faces, "back": back, "back_two_sided": back2})
        return prim, uv

    monkeypatch.setattr(RenderContext, "cast", spy)
    return log


def test_no_view_of_a_run_shows_a_back_face(open_room, tiny_clip, tmp_path, cast_log):
    settings = StylizeSettings(**SMALL, max_views=20)
    run_to_directory(open_room, {"floor": "wooden floor", "refrigerator": "steel fridge"},
                     settings, tiny_clip, tmp_path / "out")
    sizes = {e["size"] for e in cast_log}
    # search (32), training (64), evaluation (224) and before/after overviews (256)
    assert {32, 64, 224, 256} <= sizes
    assert all(e["culled"] for e in cast_log)
    assert sum(e["back"] for e in cast_log) == 0
    # the test can fail: drawn two-sided, the same cameras see wall backs in every view of the
    # whole room (the search renders the category alone: the floor from above, a closed box)
    for size in (64, 224, 256):
        assert sum(e["back_two_sided"] for e in cast_log if e["size"] == size) > 0, size


def test_two_sided_setting_draws_back_faces(open_room, tiny_clip, cast_log):
    stylize(open_room, {"floor": "wooden floor"},
            StylizeSettings(**SMALL, max_views=10, cull_back_faces=False), tiny_clip)
    # training views (64 px) are drawn two-sided; the evaluation views are always culled
    training = [e for e in cast_log if e["size"] == 64 and not e["culled"]]
    assert len(training) >= 3 and sum(e["back"] for e in training) > 0
    assert all(e["culled"] and e["back"] == 0 for e in cast_log if e["size"] == 224)


def test_floor_views_keep_the_configured_bounds(open_room, tiny_clip, tmp_path):
    """The released search (100 attempts of up to 1000 candidates, category alone, random
    field of view) never widens for the floor: bounds (0.25, 0.70), every kept ratio inside,
    as report.json shows."""
    settings = StylizeSettings(**SMALL)
    out = tmp_path / "out"
    run_to_directory(open_room, {"floor": "wooden floor"}, settings, tiny_clip, out)
    cat = json.loads((out / "report.json").read_text())["categories"][0]
    assert cat["ratio_bounds"] == [0.25, 0.7]
    assert cat["search_attempts"] == 100 and cat["views_found"] == 100
    assert cat["view_candidates"] >= 100
    views = cat["views"]
    assert len(views) == 100 and set(views[0]) == {"elevation", "azimuth", "fov", "ratio"}
    ratios = np.array([v["ratio"] for v in views])
    assert ((ratios > 0.25) & (ratios < 0.70)).all()
    elev = np.array([v["elevation"] for v in views])
    fov = np.array([v["fov"] for v in views])
    assert ((elev >= 0) & (elev <= math.pi / 2)).all()
    assert ((fov > 0) & (fov <= math.pi / 2)).all() and fov.std() > 0.05   # random, not pi/3


def _scripted(ratios):
    """A fraction measure that returns the given ratios in the order candidates are drawn."""
    it = iter(ratios)
    return lambda cams: np.array([next(it) for _ in range(len(cams))])


@pytest.mark.parametrize("batch", [1, 3, 7])
def test_search_widens_only_after_a_whole_attempt_fails(batch):
    s = StylizeSettings(max_views=3, min_views=1, search_candidates=4, search_batch=batch)
    # attempt 1: four failures -> bounds (0.24, 0.71); attempt 2 keeps 0.245 (outside the
    # configured bounds, inside the widened ones); attempt 3 keeps 0.30 after two misses
    ratios = [0.1, 0.1, 0.1, 0.1, 0.245, 0.8, 0.8, 0.3] + [0.5] * 20
    out = released_search(_scripted(ratios), s, np.random.default_rng(0), np.zeros(3))
    assert out.views.ratios.tolist() == [0.245, 0.3]
    assert (out.attempts, out.candidates) == (3, 8)
    assert out.bounds == (0.24, 0.71)


def test_search_keeps_the_first_fit_and_does_not_widen_when_attempts_succeed():
    s = StylizeSettings(max_views=4, min_views=1, search_candidates=3, search_batch=2)
    ratios = [0.9, 0.3, 0.26, 0.1, 0.1, 0.69, 0.8, 0.8, 0.5] + [0.5] * 10
    out = released_search(_scripted(ratios), s, np.random.default_rng(0), np.zeros(3))
    assert out.views.ratios.tolist() == [0.3, 0.26, 0.69, 0.5]
    assert out.bounds == (0.25, 0.7) and out.candidates == 9


def test_progressive_schedule_against_the_released_formula():
    tau = 2 * 256 / 700                                      # released: tau = 2n/T
    w = progressive_band_weights(256, 100, 700)
    i = torch.arange(256, dtype=torch.float64)
    torch.testing.assert_close(w.double(), ((100 - tau * i) / tau).clamp(0, 1), atol=1e-5,
                               rtol=0)
    assert w[136].item() == pytest.approx((100 - tau * 136) / tau, abs=1e-5)   # ~0.719
    assert (progressive_band_weights(256, 188, 700) == 1).all()       # all open by ~187
    assert progressive_band_weights(256, 187, 700)[255] < 1
    half = progressive_band_weights(256, 349, 700, schedule="half_run")
    assert half[255] < 1 and (progressive_band_weights(256, 350, 700, schedule="half_run") == 1).all()


def test_band_order_random_keeps_b_as_drawn():
    gen = lambda: torch.Generator().manual_seed(3)   # noqa: E731
    drawn = torch.randn(16, 3, generator=gen()) * 5.0
    rand = VCDN(16, 5.0, 8, 1, generator=gen(), band_order="random")
    freq = VCDN(16, 5.0, 8, 1, generator=gen(), band_order="frequency")
    assert torch.equal(rand.B, drawn)
    assert torch.equal(freq.B, drawn[torch.argsort(drawn.norm(dim=1))])
    assert not torch.equal(rand.B, freq.B)


def test_hsv_of_shifted_colours_against_hand_computation():
    from lasst.losses import hsv_loss

    a, b = torch.tensor([[1.0, 0.0, 0.0]]), torch.tensor([[0.5, 0.0, 0.0]])
    # 0.5c + 0.5: (1, .5, .5) -> s .5, v 1; (.75, .5, .5) -> s 1/3, v .75
    assert hsv_loss(a, b, (1, 1, 1)).item() == pytest.approx(0.5 - 1 / 3 + 0.25, abs=1e-6)
    assert hsv_loss(a, b, (1, 1, 1), shifted=False).item() == pytest.approx(0.5, abs=1e-6)
    red, green = torch.tensor([[1.0, 0.0, 0.0]]), torch.tensor([[0.0, 1.0, 0.0]])
    assert hsv_loss(red, green, (1, 0, 0)).item() == pytest.approx(1 / 3, abs=1e-6)


def _crop_areas(aug, draws=200):
    """Areas (fractions of the image) of `draws` crop boxes the augmentation draws."""
    areas = []
    for _ in range(draws):
        box = aug.crop.forward_parameters((1, 3, 224, 224))["src"][0]
        w = float(box[:, 0].max() - box[:, 0].min() + 1)
        h = float(box[:, 1].max() - box[:, 1].min() + 1)
        areas.append(w * h / 224 ** 2)
    return np.array(areas)


def _at_scale(areas, scale):
    # torchvision's rule: area = scale x image, aspect drawn (whole pixels); when ten draws
    # do not fit, the whole image
    near = np.abs(areas - scale) < 0.006
    return bool((near | (areas == 1.0)).all() and near.mean() > 0.7)


def test_second_batch_crop_anneals_from_0_9_to_0_6(open_room, tiny_clip):
    session = RunSession(open_room, StylizeSettings(**{**SMALL, "iterations": 700}), tiny_clip)
    first, second = session.augments
    torch.manual_seed(0)
    for it, scale in ((0, 0.9), (1, 0.9 - 0.3 / 700), (350, 0.75), (699, 0.6 + 0.3 / 700)):
        session.set_iteration(it)
        assert second.crop_scale == pytest.approx((scale, scale), abs=1e-12), it
        assert _at_scale(_crop_areas(second), scale), it
        first_areas = _crop_areas(first)
        assert first_areas.min() < 0.7 and first_areas.max() > 0.8      # batch 1: the range


def test_run_anneals_the_second_batch_every_iteration(open_room, tiny_clip, monkeypatch):
    """The optimisation loop itself moves the second batch's scale on each iteration."""
    from lasst.clip import ClipAugment

    seen = []
    original = ClipAugment.__call__

    def spy(self, images):
        seen.append(self.crop_scale)
        return original(self, images)

    monkeypatch.setattr(ClipAugment, "__call__", spy)
    settings = StylizeSettings(**{**SMALL, "iterations": 4}, max_views=5)
    stylize(open_room, {"floor": "wooden floor"}, settings, tiny_clip)
    second = [seen[i] for i in range(1, len(seen), 2)]
    assert np.array(second) == pytest.approx(np.array([(0.9 - 0.3 * t / 4,) * 2
                                                       for t in range(4)]), abs=1e-12)
    assert all(seen[i] == (0.6, 0.9) for i in range(0, len(seen), 2))
    seen.clear()
    stylize(open_room, {"floor": "wooden floor"},
            settings.replace(second_crop_schedule="fixed"), tiny_clip)
    assert [seen[i] for i in range(1, len(seen), 2)] == [(0.9, 0.9)] * 4


def test_evaluation_views_do_not_depend_on_sampling_or_mask(open_room, tiny_clip):
    runs = {}
    for kw in (dict(), dict(sampling="text2mesh"), dict(mask="none", search_candidates=400)):
        res = stylize(open_room, {"floor": "wooden floor"},
                      StylizeSettings(**{**SMALL, "max_views": 10, **kw}), tiny_clip)
        runs[kw.get("sampling", "lasst") + kw.get("mask", "gt")] = res.categories[0]
    before = {k: c.clip_score_before for k, c in runs.items()}
    assert len(set(before.values())) == 1, before        # same views, same input colours
    for cat in runs.values():
        assert cat.clip_score == cat.clip_score_eval
        assert cat.clip_score_train is not None and cat.clip_score_train != cat.clip_score_eval
    assert runs["text2meshgt"].views == () and runs["lasstgt"].views
    assert runs["lasstnone"].name == "room" and runs["lasstnone"].scored_categories == ("floor",)


def test_without_mask_joins_the_prompts_into_one_run(open_room, tiny_clip):
    session = RunSession(open_room, StylizeSettings(**SMALL, mask="none"), tiny_clip)
    specs = resolve_prompts({"floor": "wooden floor", "fridge": "steel fridge"},
                            open_room.categories())
    (target,) = run_targets(session, specs)
    assert target.spec.text == "wooden floor,steel fridge"
    assert session.settings.text_template.format(target.spec.text) == \
        "a room with wooden floor,steel fridge"
    assert len(target.free) == len(open_room.vertices) and target.face_is_target.all()


def test_learning_rate_after_a_step_lr_step(open_room, tiny_clip):
    settings = StylizeSettings(**{**SMALL, "iterations": 4}, max_views=5, lr_step=2,
                               lr_gamma=0.5, lr=1e-3)
    session = RunSession(open_room, settings, tiny_clip)
    target = run_targets(session, resolve_prompts({"floor": "x"}, open_room.categories()))[0]
    colors = torch.from_numpy(open_room.colors)
    run = CategoryRun(session, colors, target, 0, 1)
    try:
        lrs = []
        for it in range(4):
            run.iteration(it)
            lrs.append(run.optimizer.param_groups[0]["lr"])
    finally:
        run.close()
    assert lrs == pytest.approx([1e-3, 5e-4, 5e-4, 2.5e-4])


def _rendered_floor(open_room, tiny_clip, monkeypatch, **kw):
    """Per category of a floor + fridge run: the floor's colours in the room it rendered."""
    seen: dict[str, list[torch.Tensor]] = {}
    original = CategoryRun.iteration
    floor = torch.from_numpy(open_room.labels == 2)

    def spy(self, it, timer=None):
        seen.setdefault(self.target.name, []).append(self.mlp().detach()[floor].clone())
        return original(self, it, timer)

    monkeypatch.setattr(CategoryRun, "iteration", spy)
    res = stylize(open_room, {"floor": "wooden floor", "refrigerator": "steel"},
                  StylizeSettings(**SMALL, max_views=5, **kw), tiny_clip)
    return seen, res


def test_later_categories_render_the_input_colours_by_default(open_room, tiny_clip,
                                                              monkeypatch):
    seen, res = _rendered_floor(open_room, tiny_clip, monkeypatch)
    floor = open_room.labels == 2
    original = torch.from_numpy(open_room.colors[floor])
    assert not np.array_equal(res.colors[floor], open_room.colors[floor])   # floor was styled
    assert len(seen["refrigerator"]) == 3
    assert all(torch.equal(c, original) for c in seen["refrigerator"])


def test_in_turn_renders_the_previous_categories_results(open_room, tiny_clip, monkeypatch):
    seen, res = _rendered_floor(open_room, tiny_clip, monkeypatch, category_mode="in_turn")
    floor = open_room.labels == 2
    styled = torch.from_numpy(res.colors[floor])
    assert not torch.equal(styled, torch.from_numpy(open_room.colors[floor]))
    assert len(seen["refrigerator"]) == 3
    assert all(torch.equal(c, styled) for c in seen["refrigerator"])


def test_next_category_in_turn_keeps_its_own_initial_colours(open_room, tiny_clip):
    settings = StylizeSettings(**SMALL, max_views=5, category_mode="in_turn")
    session = RunSession(open_room, settings, tiny_clip)
    floor_t, fridge_t = run_targets(session, resolve_prompts(
        {"floor": "wooden floor", "refrigerator": "steel"}, open_room.categories()))
    original = torch.from_numpy(open_room.colors)
    run = CategoryRun(session, original, floor_t, 0, 2)
    try:
        for it in range(3):
            run.iteration(it)
        after_floor, _ = run.finish()
    finally:
        run.close()
    floor = torch.from_numpy(open_room.labels == 2)
    fridge = torch.from_numpy(open_room.labels == 24)
    assert (after_floor[floor] != original[floor]).any()
    nxt = CategoryRun(session, after_floor, fridge_t, 1, 2)
    try:
        # regularised towards the fridge's own input colours; the floor stays as styled
        assert torch.equal(nxt.initial, original[fridge])
        nxt.iteration(0)
        assert torch.equal(nxt.mlp()[floor], after_floor[floor])
    finally:
        nxt.close()


def test_a_categorys_result_does_not_depend_on_the_other_categories(open_room, tiny_clip):
    settings = StylizeSettings(**SMALL, max_views=5)
    fridge = open_room.labels == 24
    both = stylize(open_room, {"floor": "wooden floor", "refrigerator": "steel"}, settings,
                   tiny_clip)
    alone = stylize(open_room, {"refrigerator": "steel"}, settings, tiny_clip)
    assert np.array_equal(both.colors[fridge], alone.colors[fridge])
    assert not np.array_equal(both.colors[fridge], open_room.colors[fridge])
    # listed the other way round, the same colours again
    swapped = stylize(open_room, {"refrigerator": "steel", "floor": "wooden floor"}, settings,
                      tiny_clip)
    assert np.array_equal(swapped.colors, both.colors)
