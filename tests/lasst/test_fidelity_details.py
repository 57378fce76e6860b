"""Smaller pieces of the released behaviour, each checked against numbers worked out by hand
or drawn independently: the HSV input wiring, the view jitter, the text template, the
candidates' field of view, the training score, the pass the final colours come from and the
Text2Mesh sampler's orientation."""

import math

import numpy as np
import pytest
import torch

import lasst.optimize as optimize
from lasst.optimize import CategoryRun, regularizer, run_targets
from lasst.prompts import resolve_prompts
from lasst.render import RenderContext, camera_rotations, rasterize
from lasst.session import RunSession, normalize_vertices
from lasst.settings import StylizeSettings
from lasst.testing.synthetic import make_open_room
from lasst.vcdn import progressive_band_weights
from lasst.views import (ViewSet, candidate_fov, jittered_lasst_cameras, released_search,
                         text2mesh_cameras)

SMALL = dict(iterations=3, image_size=64, search_image_size=32, score_views=3,
             fourier_features=32, mlp_width=64, max_views=5)


@pytest.fixture(scope="module")
def open_room():
    return make_open_room(seed=0, resolution=0.2)


def test_hsv_regulariser_converts_shifted_colours_by_default():
    """Red against half red, by hand. Shifted (0.5 c + 0.5): (1, .5, .5) has s 1/2, v 1;
    (.75, .5, .5) has s 1/3, v 3/4. Plain: both s 1, v 1 and 1/2. Hue 0 for all."""
    a, b = torch.tensor([[1.0, 0.0, 0.0]]), torch.tensor([[0.5, 0.0, 0.0]])
    w = 0.2 / 3
    default = StylizeSettings()
    assert regularizer(default, a, b, torch.device("cpu")).item() == pytest.approx(
        w * (1 / 2 - 1 / 3) + w * (1 - 3 / 4), abs=1e-6)
    plain = default.replace(hsv_input="plain")
    assert regularizer(plain, a, b, torch.device("cpu")).item() == pytest.approx(
        w * 0 + w * (1 - 1 / 2), abs=1e-6)


def _azimuths(cams):
    return np.mod(np.arctan2(cams.eye[:, 1], cams.eye[:, 0]), 2 * math.pi)


def _elevations(cams):
    return np.arccos(np.clip(cams.eye[:, 2] / np.linalg.norm(cams.eye, axis=1), -1, 1))


def _one_view(elev, azim):
    one = np.array([1.0])
    return ViewSet(one * elev, one * azim, one, one * math.pi / 3, np.zeros(3), one * 0.5)


def _jitter_many(view, settings, seed, rounds=80):
    rng = np.random.default_rng(seed)
    cams = [jittered_lasst_cameras(view, settings, rng) for _ in range(rounds)]
    return (np.concatenate([_azimuths(c) for c in cams]),
            np.concatenate([_elevations(c) for c in cams]))


def test_view_jitter_has_the_released_spread():
    s = StylizeSettings(n_views=64, image_size=8)
    azim, elev = _jitter_many(_one_view(1.0, math.pi), s, 0)
    assert np.std(azim - math.pi) == pytest.approx(0.1 * math.pi, rel=0.05)
    assert np.mean(azim) == pytest.approx(math.pi, abs=0.02)
    assert np.std(elev - 1.0) == pytest.approx(0.01 * math.pi, rel=0.05)


def test_azimuth_jitter_is_clamped_to_0_2pi():
    s = StylizeSettings(n_views=64, image_size=8)
    near_zero = _one_view(1.0, 0.05)
    azim, _ = _jitter_many(near_zero, s, 1)
    at_zero = np.isclose(azim, 0.0, atol=1e-9) | np.isclose(azim, 2 * math.pi, atol=1e-9)
    # P(N(0, 0.1 pi) < -0.05) = 0.437: that share sits exactly at 0, none wraps round
    assert at_zero.mean() == pytest.approx(0.437, abs=0.03)
    assert ((azim < 0.05 + 1.5) | at_zero).all()
    free, _ = _jitter_many(near_zero, s.replace(azim_clamp=False), 1)
    wrapped = free > math.pi
    assert wrapped.mean() == pytest.approx(0.437, abs=0.03)


def test_text_prompt_is_wrapped_in_a_room_with(open_room, tiny_clip):
    session = RunSession(open_room, StylizeSettings(**SMALL), tiny_clip)
    (spec,) = resolve_prompts({"floor": "wooden floor"}, open_room.categories())
    got = session.target_embedding(spec)
    torch.testing.assert_close(got, tiny_clip.encode_text(["a room with wooden floor"])[0])
    assert not torch.allclose(got, tiny_clip.encode_text(["wooden floor"])[0], atol=1e-4)


def test_candidate_fov_follows_the_released_clamp():
    s = StylizeSettings()
    rng, twin = np.random.default_rng(5), np.random.default_rng(5)
    fov = candidate_fov(s, rng, 20000)
    draw = twin.normal(0.0, math.pi / 6, 20000)          # the released draw, by hand
    expected = np.clip(math.pi / 2 * (1 - np.abs(draw)), 0.0, math.pi)
    np.testing.assert_allclose(fov, expected)
    # P(|N(0, pi/6)| > 1) = P(|Z| > 1.91) = 0.056: that share is exactly 0
    assert (fov == 0).mean() == pytest.approx(0.056, abs=0.006)
    folded = candidate_fov(s.replace(search_fov="folded"), np.random.default_rng(5), 20000)
    assert (folded > 0).all()
    np.testing.assert_allclose(folded[fov > 0], fov[fov > 0], atol=1e-3)


def test_zero_fov_candidates_count_as_drawn_and_rejected():
    seen = []

    def fraction(cams):          # every candidate the search casts fits
        seen.extend(np.atleast_1d(cams.fov).tolist())
        return np.full(len(cams), 0.5)

    s = StylizeSettings(search_batch=8)
    out = released_search(fraction, s, np.random.default_rng(2), np.zeros(3))
    assert len(out.views) == 100 and out.attempts == 100
    assert (out.views.fov > 0).all() and min(seen) > 0
    # each zero-fov candidate before a kept one was drawn and rejected
    assert out.candidates > 100
    folded = released_search(fraction, s.replace(search_fov="folded"),
                             np.random.default_rng(2), np.zeros(3))
    assert folded.candidates == 100


def _run(open_room, tiny_clip, monkeypatch, iterations, **kw):
    """A floor run, with every batch's semantic loss of every iteration recorded."""
    record = []
    real = optimize.semantic_loss

    def spy(emb, target):
        out = real(emb, target)
        record.append(out.item())
        return out

    monkeypatch.setattr(optimize, "semantic_loss", spy)
    settings = StylizeSettings(**{**SMALL, "iterations": iterations, **kw})
    session = RunSession(open_room, settings, tiny_clip)
    target = run_targets(session, resolve_prompts({"floor": "x"}, open_room.categories()))[0]
    run = CategoryRun(session, torch.from_numpy(open_room.colors), target, 0, 1)
    try:
        for it in range(iterations):
            run.iteration(it)
        final, report = run.finish()
    finally:
        run.close()
    return np.array(record).reshape(iterations, 2), run, final, report


def test_training_score_is_batch_one_over_the_last_ten_iterations(open_room, tiny_clip,
                                                                  monkeypatch):
    sem, _, _, report = _run(open_room, tiny_clip, monkeypatch, 12)
    assert not np.allclose(sem[:, 0], sem[:, 1])         # the two batches differ
    assert report.clip_score_train == pytest.approx(-sem[2:, 0].mean(), abs=1e-6)
    monkeypatch.undo()
    sem, _, _, report = _run(open_room, tiny_clip, monkeypatch, 12, train_score="all_batches")
    assert report.clip_score_train == pytest.approx(-sem[2:].mean(), abs=1e-6)


def _last_forward_and_final(room, clip, **kw):
    """Run 3 iterations; return the colours the network gives before the last iteration
    (weights after 2 steps, encoding counter at 2), the run and its final colours."""
    settings = StylizeSettings(**{**SMALL, "iterations": 3, "mlp_precision": "float32", **kw})
    session = RunSession(room, settings, clip)
    target = run_targets(session, resolve_prompts({"floor": "x"}, room.categories()))[0]
    run = CategoryRun(session, torch.from_numpy(room.colors), target, 0, 1)
    points = torch.from_numpy(session.unit[run.free].astype(np.float32))
    initial = torch.from_numpy(room.colors[run.free])
    try:
        for it in range(2):
            run.iteration(it)
        run.net.set_step(2, 3)
        with torch.no_grad():
            before_last = (initial + run.net(points).float()).clamp(0, 1)
        run.iteration(2)
        final, _ = run.finish()
    finally:
        run.close()
    return before_last, run, final[torch.from_numpy(run.free)], points, initial


def test_final_colours_are_the_last_forward_pass(open_room, tiny_clip):
    """As the released export: the colours of the last iteration's forward pass, before its
    optimiser step (2 steps taken of 3, the encoding's counter at 2)."""
    before_last, run, final, points, initial = _last_forward_and_final(open_room, tiny_clip)
    torch.testing.assert_close(final, before_last, atol=1e-6, rtol=0)
    # the test can fail: the last step moved the network, and one more pass would differ
    run.net.set_step(3, 3)
    with torch.no_grad():
        after = (initial + run.net(points).float()).clamp(0, 1)
    assert (after - before_last).abs().max() > 1e-5


def test_final_colours_after_last_step_run_one_more_pass(open_room, tiny_clip):
    """final_colors="after_last_step": the network after its last step, its encoding's
    counter at `iterations`."""
    before_last, run, final, points, initial = _last_forward_and_final(
        open_room, tiny_clip, final_colors="after_last_step")
    bands = progressive_band_weights(32, 3, 3)
    assert not torch.equal(bands, progressive_band_weights(32, 2, 3))
    torch.testing.assert_close(run.net.band_weights, bands)
    with torch.no_grad():
        after = (initial + run.net(points).float()).clamp(0, 1)
    torch.testing.assert_close(final, after, atol=1e-6, rtol=0)
    assert (final - before_last).abs().max() > 1e-5


def _coverage_and_image_up(room, settings):
    """Per drawn Text2Mesh view: the share of the image the room covers and how far the
    world's +z (the room's up) points up in the image (1 upright, 0 sideways)."""
    cams = text2mesh_cameras(settings, np.random.default_rng(0))
    unit, _, _ = normalize_vertices(room.vertices)
    cover = rasterize(RenderContext(unit, room.faces), cams).hit.flatten(1).float().mean(1)
    image_up = camera_rotations(cams)[:, 1] @ np.array([0.0, 0.0, 1.0])
    return cover.numpy(), image_up


def test_text2mesh_sampler_sees_a_z_up_room_sideways_unless_turned(open_room):
    s = StylizeSettings(sampling="text2mesh", image_size=64, n_views=16)
    cover_y, up_y = _coverage_and_image_up(open_room, s)
    assert up_y[0] == pytest.approx(0.0, abs=1e-9)       # the room's up lies across the image
    assert np.median(np.abs(up_y)) < 0.1
    cover_z, up_z = _coverage_and_image_up(open_room, s.replace(text2mesh_up="z"))
    assert np.median(up_z) > 0.9                          # upright, give or take the tilt
    assert up_z[0] == pytest.approx(1.0)                  # the front view exactly so
    # the same distances and spread: the room covers as much of the image, only turned
    assert cover_z[0] == pytest.approx(cover_y[0], abs=0.02)
    cams = text2mesh_cameras(s.replace(text2mesh_up="z"), np.random.default_rng(0))
    assert (cams.up == [0, 0, 1]).all()
    assert np.linalg.norm(cams.eye, axis=1) == pytest.approx(2.0)
