import math

import pytest

from lasst.settings import StylizeSettings


def test_defaults_are_the_papers():
    s = StylizeSettings()
    assert (s.iterations, s.lr, s.lr_step, s.lr_gamma) == (700, 5e-4, 100, 0.9)
    assert (s.n_views, s.ratio_min, s.ratio_max, s.max_views) == (5, 0.25, 0.70, 100)
    assert (s.fourier_sigma, s.fourier_features, s.mlp_width, s.mlp_depth) == (5.0, 256, 256, 4)
    assert s.fov == pytest.approx(math.pi / 3) and s.image_size == 224
    assert s.background == (0.1, 0.1, 0.1)
    assert s.forbidden == ("human face", "English alphabet", "lighting", "human")
    assert s.crop_scale == (0.6, 0.9) and s.perspective_p == 0.8
    assert sum(s.hsv_weights) == pytest.approx(0.2)


def test_fidelity_defaults_are_the_released_scripts():
    s = StylizeSettings()
    assert s.category_mode == "independent"              # every category from the input mesh
    assert (s.cull_back_faces, s.cull_rule) == (True, "face")            # Kaolin's test
    assert s.category_faces == "all"                     # all three vertices carry the label
    assert s.search_fov == "released" and s.azim_clamp   # clamped, not folded
    assert (s.second_crop_scale, s.second_crop_schedule) == ((0.6, 0.9), "anneal")
    assert s.train_score == "first_batch" and s.text_template == "a room with {}"
    assert (s.precision, s.text2mesh_up, s.text2mesh_front) == ("auto", "y", "x")
    assert (s.hsv_input, s.band_order, s.progressive_schedule) == ("shifted", "random",
                                                                   "released")
    assert s.azim_jitter == pytest.approx(0.1 * math.pi)
    assert s.elev_jitter == pytest.approx(0.01 * math.pi)


@pytest.mark.parametrize("name, value", [
    ("category_mode", "in_turn"), ("cull_rule", "ray"), ("category_faces", "majority"),
    ("search_fov", "folded"), ("second_crop_schedule", "fixed"), ("train_score", "all_batches"),
    ("precision", "float16"), ("text2mesh_up", "z"), ("azim_clamp", False)])
def test_each_variant_is_a_named_setting_with_its_option(name, value):
    from lasst.cli import build_parser

    assert getattr(StylizeSettings.from_dict({name: value}), name) == value
    with pytest.raises(ValueError, match=name):
        StylizeSettings.from_dict({name: "nonsense"})
    flag = "--" + name.replace("_", "-")
    args = build_parser().parse_args(["stylize", "room.ply", "-o", "out", flag, str(value)])
    assert getattr(args, f"set_{name}") == str(value)


def test_round_trip_dict_and_toml(tmp_path):
    s = StylizeSettings(iterations=12, sampling="text2mesh", hsv_weights=(0.2, 0.3, 0.3))
    assert StylizeSettings.from_dict(s.to_dict()) == s
    cfg = tmp_path / "run.toml"
    cfg.write_text('[stylize]\niterations = 9\nregularization = "rgb"\n'
                   'forbidden = ["human"]\n')
    t = StylizeSettings.from_toml(cfg, {"seed": 4})
    assert (t.iterations, t.regularization, t.forbidden, t.seed) == (9, "rgb", ("human",), 4)


@pytest.mark.parametrize("bad, message", [
    ({"sampling": "random"}, "sampling must be one of"),
    ({"iterations": 0}, "iterations must be between 1 and 100000"),
    ({"fourier_features": 10**9}, "fourier_features must be between 1 and 4096; got 1000000000"),
    ({"background": [0, 0, 2]}, r"background must be between 0 and 1"),
    ({"lr": float("nan")}, "lr must be between"),
    ({"forbidden": ["x"] * 33}, "forbidden takes at most 32 items"),
    ({"text_template": "{} and {}"}, "text_template must contain '{}' exactly once"),
    ({"text_template": "a {0}"}, "exactly once"),
    ({"ratio_min": 0.8}, "ratio_min < ratio_max"),
    ({"colour": 1}, "unknown setting"),
    ({"iterations": "many"}, "expects int"),
    ({"crop_scale": [0.5]}, "expects tuple"),
])
def test_bad_values_are_rejected(bad, message):
    with pytest.raises(ValueError, match=message):
        StylizeSettings.from_dict(bad)


def test_bad_toml(tmp_path):
    p = tmp_path / "bad.toml"
    p.write_text("iterations = = 3")
    with pytest.raises(ValueError, match="not valid TOML"):
        StylizeSettings.from_toml(p)
    with pytest.raises(ValueError, match="not found"):
        StylizeSettings.from_toml(tmp_path / "missing.toml")
