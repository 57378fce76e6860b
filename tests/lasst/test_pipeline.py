import json

import numpy as np
import pytest
import torch

from lasst.pipeline import (Cancelled, ProgressEvent, normalize_vertices,
                            run_to_directory, stylize)
from lasst.render import rasterize
from lasst.report import RunReport
from lasst.session import RunSession
from lasst.scene import read_obj
from lasst.settings import StylizeSettings
from lasst.views import CategoryNotVisibleError, ViewSet, jittered_lasst_cameras

# Small network and renders keep these tests quick; the defaults run in test_cli.py.
FAST = dict(iterations=3, image_size=64, max_views=10, search_candidates=40,
            search_image_size=32, score_views=3, fourier_features=32, mlp_width=64)


def _settings(**kw):
    return StylizeSettings(**{**FAST, **kw})


def test_only_target_vertices_change(small_room, tiny_clip):
    res = stylize(small_room, {"floor": "wooden floor"}, _settings(), tiny_clip)
    floor = small_room.labels == 2
    assert np.array_equal(res.colors[~floor], small_room.colors[~floor])
    assert np.abs(res.colors[floor] - small_room.colors[floor]).max() > 1e-4
    assert res.colors.dtype == np.float32 and (res.colors >= 0).all() and (res.colors <= 1).all()
    rep = res.categories[0]
    assert (rep.name, rep.id, rep.vertices, rep.iterations) == ("floor", 2, int(floor.sum()), 3)
    assert rep.views_found == 10 and set(rep.final_losses) == {
        "total", "semantic", "forbidden", "regularization"}


def test_non_target_pixels_carry_no_gradient(small_room, tiny_clip):
    """Stop-gradient local awareness: pixels of other categories do not depend on the
    optimised colours."""
    session = RunSession(small_room, _settings(), tiny_clip)
    floor = np.flatnonzero(small_room.labels == 2)
    free = torch.from_numpy(floor)
    base = torch.from_numpy(small_room.colors)
    styled = base[free].clone().requires_grad_(True)
    full = base.index_put((free,), styled)
    rng = np.random.default_rng(0)
    views = ViewSet(np.full(5, 0.6), rng.uniform(0, 6, 5), np.ones(5), np.ones(5), np.zeros(3),
                    np.zeros(5))
    frags = rasterize(session.ctx, jittered_lasst_cameras(views, _settings(), rng))
    image = session.render(full, frags)                       # (B, 3, H, W)
    vids = frags.vertex_ids
    is_floor = torch.from_numpy(small_room.labels == 2)
    touches_floor = is_floor[vids].any(-1) & frags.hit
    other = (~touches_floor).unsqueeze(1).expand_as(image)
    assert other.any() and touches_floor.any()
    (image * other).sum().backward()
    assert styled.grad is None or torch.count_nonzero(styled.grad) == 0
    styled.grad = None
    image2 = session.render(base.index_put((free,), styled), frags)
    (image2 * (~other)).sum().backward()
    assert torch.count_nonzero(styled.grad) > 0


def test_seed_replays_and_changes(small_room, tiny_clip):
    a = stylize(small_room, {"floor": "wooden floor"}, _settings(seed=1), tiny_clip)
    b = stylize(small_room, {"floor": "wooden floor"}, _settings(seed=1), tiny_clip)
    c = stylize(small_room, {"floor": "wooden floor"}, _settings(seed=2), tiny_clip)
    # replayed up to float rounding of multi-threaded reductions
    np.testing.assert_allclose(a.colors, b.colors, atol=1e-5)
    # another seed: other colours, far beyond that rounding
    assert np.abs(a.colors - c.colors).max() > 1e-4


def test_two_categories_in_sequence(small_room, tiny_clip):
    events: list[ProgressEvent] = []
    res = stylize(small_room, {"floor": "wooden floor", "sofa": "leather sofa"},
                  _settings(ratio_min=0.02), tiny_clip, progress=events.append)
    assert [c.name for c in res.categories] == ["floor", "sofa"]
    steps = [e for e in events if not e.starts_phase]
    assert len(steps) == 6 and steps[-1].category_index == 1 and steps[-1].iteration == 3
    # a phase event where each phase starts, per category for the search and the optimisation
    assert [(e.phase, e.category_name) for e in events if e.starts_phase] == [
        ("loading", ""), ("searching views", "floor"), ("optimising", "floor"),
        ("searching views", "sofa"), ("optimising", "sofa")]
    for e in steps:
        assert e.phase == "optimising" and e.total == e.loss
        assert abs(e.semantic + e.forbidden + e.regularization - e.loss) < 1e-4
    changed = np.abs(res.colors - small_room.colors).max(axis=1) > 0
    labels = small_room.labels[changed]
    assert set(np.unique(labels)) <= {2, 6} and {2, 6} <= set(np.unique(labels))


@pytest.fixture(scope="module")
def default_run(small_room, tiny_clip):
    return stylize(small_room, {"floor": "wooden floor"}, _settings(), tiny_clip)


@pytest.mark.parametrize("kw", [
    dict(sampling="text2mesh"), dict(regularization="rgb"), dict(regularization="none"),
    dict(ratio_mode="visible"), dict(look_at="category"), dict(progressive_encoding=False),
    dict(forbidden=()), dict(hsv_input="plain"), dict(progressive_schedule="half_run"),
    dict(second_crop_schedule="fixed"), dict(second_crop_schedule="range"),
    dict(views_with_replacement=False), dict(search_fov="training"),
    dict(hsv_weights=(0.2, 0.3, 0.3)), dict(cull_rule="ray"), dict(azim_clamp=False)])
def test_each_setting_changes_the_result(small_room, tiny_clip, default_run, kw):
    """Every ablation and fidelity setting takes effect: the same seed with the setting changed
    gives other colours (an ignored setting would give the default run's exactly)."""
    # the azimuth clamp acts only on a jittered azimuth past 0 or 2pi, here late in the run:
    # one more iteration lets that step show in the final colours (the last forward pass)
    base = {"iterations": 4} if "azim_clamp" in kw else {}
    default = (stylize(small_room, {"floor": "wooden floor"}, _settings(**base), tiny_clip)
               if base else default_run)
    res = stylize(small_room, {"floor": "wooden floor"}, _settings(**base, **kw), tiny_clip)
    floor = small_room.labels == 2
    assert np.array_equal(res.colors[~floor], small_room.colors[~floor])
    assert np.isfinite(res.categories[0].clip_score)
    assert np.abs(res.colors - default.colors).max() > 1e-6
    for name, value in kw.items():
        assert getattr(res.settings, name) == (tuple(value) if isinstance(value, tuple) else value)


def test_band_order_changes_the_result(small_room, tiny_clip):
    """Band order matters once bands are partly open (not in 3 steps of 32 bands, and not
    visibly under bf16): 12 steps in float32. (`cull_back_faces` is checked on the open room
    in test_fidelity.py: this closed-box room shows no back face.)"""
    runs = [stylize(small_room, {"floor": "wooden floor"},
                    _settings(iterations=12, mlp_precision="float32", band_order=order),
                    tiny_clip).colors for order in ("random", "frequency")]
    assert np.abs(runs[0] - runs[1]).max() > 1e-6


def test_without_mask_every_vertex_is_free(small_room, tiny_clip):
    res = stylize(small_room, {"floor": "wooden floor"},
                  _settings(mask="none", search_candidates=400), tiny_clip)
    assert res.categories[0].vertices == len(small_room.vertices)
    walls = small_room.labels == 1
    assert np.abs(res.colors[walls] - small_room.colors[walls]).max() > 1e-4


def test_style_image_prompt(small_room, tiny_clip, tmp_path):
    from PIL import Image
    path = tmp_path / "marble.png"
    Image.fromarray(np.full((64, 64, 3), 200, np.uint8)).save(path)
    res = stylize(small_room, {"floor": f"image:{path}"}, _settings(), tiny_clip)
    assert res.categories[0].prompt == f"image:{path}"


def test_invisible_category_is_reported(small_room, tiny_clip):
    s = _settings(ratio_min=0.98, ratio_max=0.99, max_views=6, search_candidates=10)
    with pytest.raises(CategoryNotVisibleError, match="category 'picture': only 0 of 60 "
                                                      "candidate views"):
        stylize(small_room, {"picture": "a painting"}, s, tiny_clip)


def test_cancel_leaves_no_output(small_room, tiny_clip, tmp_path):
    out = tmp_path / "out"
    calls = []
    with pytest.raises(Cancelled):
        run_to_directory(small_room, {"floor": "wooden floor"}, _settings(iterations=50),
                         tiny_clip, out, should_cancel=lambda: calls.append(1) or len(calls) >= 2)
    assert len(calls) == 2
    assert not out.exists() and list(tmp_path.iterdir()) == []


def test_run_to_directory_writes_four_outputs(small_room, tiny_clip, tmp_path):
    out = tmp_path / "result"
    report = run_to_directory(small_room, {"floor": "wooden floor"}, _settings(), tiny_clip, out)
    assert sorted(p.name for p in out.iterdir()) == ["after.png", "before.png", "report.json",
                                                     "scene.obj"]
    v, f, c = read_obj(out / "scene.obj")
    np.testing.assert_allclose(v, small_room.vertices, atol=1e-5)
    assert np.array_equal(f, small_room.faces)
    stored = json.loads((out / "report.json").read_text())
    assert stored == json.loads(json.dumps(report))
    assert stored["settings"]["iterations"] == 3 and stored["model_id"]
    assert {"torch", "transformers", "lasst"} <= set(stored["versions"])
    cat = stored["categories"][0]
    for key in ("name", "id", "vertices", "views_found", "iterations", "preprocess_seconds",
                "optimize_seconds", "final_losses", "clip_score"):
        assert key in cat
    typed = RunReport.read(out / "report.json")
    assert typed.to_json() == stored and typed.settings == _settings()
    assert typed.categories[0].name == "floor"
    # a second run into the same directory replaces the files and leaves no temporary dirs
    run_to_directory(small_room, {"floor": "marble floor"}, _settings(), tiny_clip, out)
    assert [p.name for p in tmp_path.iterdir()] == ["result"]
    assert json.loads((out / "report.json").read_text())["categories"][0]["prompt"] == \
        "marble floor"


def test_normalize_vertices_unit_ball(small_room):
    unit, centre, scale = normalize_vertices(small_room.vertices)
    assert abs(np.linalg.norm(unit, axis=1).max() - 1) < 1e-12
    np.testing.assert_allclose(unit * scale + centre, small_room.vertices)
    with pytest.raises(ValueError, match="degenerate"):
        normalize_vertices(np.ones((4, 3)))


@pytest.mark.parametrize("phase, where", [("loading", "loading"),
                                          ("searching views", "the view search"),
                                          ("optimising", "at iteration 1"),
                                          ("exporting", "exporting")])
def test_cancel_acts_inside_every_phase(small_room, tiny_clip, tmp_path, phase, where):
    """A cancel asked for when a phase starts ends the run inside that phase: no later phase
    starts and nothing is written."""
    seen, asked = [], []

    def progress(ev: ProgressEvent) -> None:
        if ev.starts_phase:
            seen.append(ev.phase)

    def should_cancel() -> bool:
        asked.append(seen[-1] if seen else None)
        return phase in seen

    out = tmp_path / "out"
    with pytest.raises(Cancelled, match=where):
        run_to_directory(small_room, {"floor": "wooden floor"}, _settings(iterations=5),
                         tiny_clip, out, progress=progress, should_cancel=should_cancel)
    assert seen[-1] == phase, seen
    assert not out.exists() and list(tmp_path.iterdir()) == []
