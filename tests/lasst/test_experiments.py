"""lasst.experiments as the service and the CLI use it: expansion, validation, Table 2 from
reports, the CSV/JSON files and the pictures."""

import csv
import io
import json
import math
import statistics

import numpy as np
import pytest
from PIL import Image

from lasst.experiments import (PAPER_VARIANTS, RUNS_FIELDS, TABLE2_FIELDS, ExperimentSpec,
                               RunSpec, SceneRef, Variant, content_key, expand, job_record, plan,
                               read_report_scores, runs_rows, seed_spread, table2,
                               write_tables)
from lasst.experiments.plots import plot_results, plot_table2
from lasst.settings import MASK_CHOICES, SAMPLING_CHOICES, StylizeSettings

SCANNET_A = SceneRef("scene-a", "scannet", "a", has_predicted_labels=True)
SCANNET_B = SceneRef("scene-b", "scannet", "b")
SCENENN_C = SceneRef("scene-c", "scenenn", "c")
RUNS = (RunSpec(SCANNET_A, (("floor", "wooden floor"), ("table", "steel table"))),
        RunSpec(SCANNET_B, (("floor", "marble floor"),)),
        RunSpec(SCENENN_C, (("sofa", "leather sofa"),)))


def spec(**kw):
    return ExperimentSpec(**{"name": "t", "runs": RUNS, **kw})


# --- expansion ---------------------------------------------------------------------------------

def test_default_matrix_counts_and_predicted_skip():
    p = plan(spec(seeds=(0, 1)))
    # 3 runs x 5 variants everywhere + mask=predicted on the one scene with predicted labels
    assert len(p.jobs) == (3 * 5 + 1) * 2
    assert [v.name for v in PAPER_VARIANTS] == ["base", "sampling=text2mesh", "mask=none",
                                                "mask=predicted", "regularization=rgb",
                                                "regularization=none"]
    predicted = [j for j in p.jobs if j.variant == "mask=predicted"]
    assert {j.run for j in predicted} == {0}
    assert [(s.run, s.variant) for s in p.skipped] == [(1, "mask=predicted"),
                                                      (2, "mask=predicted")]
    assert p.skipped[0].reason == "scene 'b' has no predicted labels"
    assert p.skipped[1].reason == "scene 'c' has no predicted labels"
    # every job: the base's settings with exactly its variant's change, and its own seed
    base = StylizeSettings()
    for j in p.jobs:
        changes = {k: v for k, v in j.settings.to_dict().items() if base.to_dict()[k] != v}
        expected = dict(PAPER_VARIANTS[j.variant_index].settings) if j.variant != "base" else {}
        if j.seed:
            expected["seed"] = j.seed
        assert changes == expected, j.variant
    assert sorted({(j.run, j.variant) for j in p.jobs if j.seed == 1}) == \
        sorted({(j.run, j.variant) for j in p.jobs if j.seed == 0})


def test_predicted_labels_lacking_a_prompted_category_skip_with_the_reason():
    scene = SceneRef("x", "scannet", "x", has_predicted_labels=True,
                     categories=frozenset({1, 2, 7}), predicted_categories=frozenset({1, 2}))
    p = plan(ExperimentSpec("t", (RunSpec(scene, (("floor", "f"), ("table", "t"))),)))
    assert [s.reason for s in p.skipped] == ["the predicted labels of scene 'x' have no 'table'"]
    assert "mask=predicted" not in {j.variant for j in p.jobs}


def test_seeds_options_and_iterations_reach_every_job():
    jobs = expand(spec(seeds=(3, 7), iterations=12, options=(("image_size", 96),)))
    assert {j.seed for j in jobs} == {3, 7}
    assert all(j.settings.seed == j.seed for j in jobs)
    assert {(j.settings.iterations, j.settings.image_size) for j in jobs} == {(12, 96)}
    # run-major, then variant, then seed
    assert [(j.run, j.variant_index, j.seed) for j in jobs] == \
        sorted((j.run, j.variant_index, j.seed) for j in jobs)


def test_variants_apply_on_top_of_the_base():
    s = spec(variants=(Variant("base", (("regularization", "rgb"), ("hsv_weights", "0.2,0.3,0.3"))),
                       Variant("t2m", (("sampling", "text2mesh"),))))
    t2m = [j for j in expand(s) if j.variant == "t2m"][0].settings
    assert (t2m.sampling, t2m.regularization, t2m.hsv_weights) == ("text2mesh", "rgb",
                                                                  (0.2, 0.3, 0.3))


def test_content_key_is_stable_and_tells_apart_what_differs():
    a = {(j.run, j.variant, j.seed): j.content_key for j in expand(spec(seeds=(0, 1)))}
    b = {(j.run, j.variant, j.seed): j.content_key for j in
         expand(ExperimentSpec("other name", RUNS, seeds=(0, 1)))}
    assert a == b                                     # the experiment's name is not content
    assert len(set(a.values())) == len(a)             # every job of the matrix differs
    s = StylizeSettings()
    key = content_key("scene-a", (("floor", "wooden floor"),), s)
    assert key == content_key("scene-a", (("2", " wooden floor"),), s)  # same category, text
    for other in (content_key("scene-b", (("floor", "wooden floor"),), s),
                  content_key("scene-a", (("floor", "oak floor"),), s),
                  content_key("scene-a", (("floor", "wooden floor"),), s.replace(seed=1)),
                  content_key("scene-a", (("floor", "wooden floor"),), s.replace(lr=1e-3)),
                  content_key("scene-a", (("floor", "wooden floor"), ("wall", "w")), s)):
        assert other != key
    # the same run in another experiment (another run index) has the same key
    moved = expand(ExperimentSpec("t", (RUNS[1], RUNS[0])))
    assert {j.content_key for j in moved if j.run == 1} <= set(a.values())


def test_request_body_round_trip():
    s = spec(seeds=(0, 2), iterations=5, options=(("image_size", 64),),
             variants=(Variant("base"), Variant("rgb", (("regularization", "rgb"),))))
    scenes = {r.scene.id: r.scene for r in RUNS}
    again = ExperimentSpec.from_dict(json.loads(json.dumps(s.to_dict())), scenes)
    assert again == s
    assert [j.content_key for j in expand(again)] == [j.content_key for j in expand(s)]
    default = ExperimentSpec.from_dict({"name": "d", "runs": [{"scene_id": "scene-b",
                                                               "prompts": {"floor": "x"}}]},
                                       scenes)
    assert default.variants == PAPER_VARIANTS and default.seeds == (0,)


# --- validation --------------------------------------------------------------------------------

def _message(fn):
    with pytest.raises(ValueError) as info:
        fn()
    msg = str(info.value)
    assert "\n" not in msg and msg.strip() == msg and msg
    return msg


def test_bad_input_gets_one_sentence():
    mask_choices = ", ".join(MASK_CHOICES)
    cases = {
        "unknown setting 'colour'": lambda: spec(variants=(Variant("v", (("colour", "red"),)),)),
        f"mask must be one of {mask_choices}; got 'perfect'":
            lambda: spec(variants=(Variant("v", (("mask", "perfect"),)),)),
        f"sampling must be one of {', '.join(SAMPLING_CHOICES)}; got 'grid'":
            lambda: ExperimentSpec.from_dict({"name": "n", "runs": [
                {"scene_id": "scene-b", "prompts": {"floor": "x"}}],
                "variants": {"base": {}, "v": {"sampling": "grid"}}}, {"scene-b": SCANNET_B}),
        "setting lr expects float; got 'fast'":
            lambda: spec(variants=(Variant("v", (("lr", "fast"),)),)),
        "variant 'v': need 0 <= ratio_min < ratio_max <= 1":
            lambda: spec(variants=(Variant("v", (("ratio_min", 0.9),)),)),
        "'seed' cannot be set here; it is the experiment's own 'seeds' field":
            lambda: spec(variants=(Variant("v", (("seed", 3),)),)),
        "options: 'iterations' cannot be set here":
            lambda: spec(options=(("iterations", 3),)),
        "the experiment has no run": lambda: ExperimentSpec("t", ()),
        "the experiment has no variant": lambda: spec(variants=()),
        "the experiment has no seed": lambda: spec(seeds=()),
        "seeds must not repeat; got [1, 1]": lambda: spec(seeds=(1, 1)),
        "variant names must be unique; 'v' is given more than once":
            lambda: spec(variants=(Variant("v"), Variant("v", (("mask", "none"),)))),
        "variants 'base' and 'same' have the same settings":
            lambda: spec(variants=(Variant("base"), Variant("same", (("mask", "gt"),)))),
        "the experiment expands to no job (scene 'b' has no predicted labels)":
            lambda: plan(ExperimentSpec("t", RUNS[1:2],
                                        variants=(Variant("p", (("mask", "predicted"),)),))),
        "the experiment expands to 32 jobs, more than the maximum of 31":
            lambda: plan(spec(seeds=(0, 1)), max_jobs=31),
        "run 0: unknown scene 'nope'":
            lambda: ExperimentSpec.from_dict({"name": "n", "runs": [
                {"scene_id": "nope", "prompts": {"floor": "x"}}]}, {}),
        "run on scene 'x': category 'sofa' (6) is not in the scene":
            lambda: RunSpec(SceneRef("x", categories=frozenset({1, 2})), (("sofa", "s"),)),
        "run on scene 'b': the prompt for 'floor' is empty":
            lambda: RunSpec(SCANNET_B, (("floor", "  "),)),
        "run on scene 'b': unknown category 'flor'":
            lambda: RunSpec(SCANNET_B, (("flor", "x"),)),
        "dataset must be one of scannet, scenenn, other; got 'nyu'":
            lambda: SceneRef("s", "nyu"),
    }
    for expected, fn in cases.items():
        assert expected in _message(fn), expected
    assert len(expand(spec(seeds=(0, 1)), max_jobs=32)) == 32   # the maximum itself is allowed


# --- Table 2 from reports ------------------------------------------------------------------------

def _report(device, cats, legacy=False):
    """A complete report.json dict with the given (eval, train, optimise s, preprocess s) per
    category; `legacy`: written before the train/eval split (only clip_score)."""
    out = []
    for i, (ev, tr, opt, pre) in enumerate(cats):
        c = {"name": f"c{i}", "id": i + 1, "prompt": f"p{i}", "vertices": 10, "views_found": 5,
             "view_candidates": 40, "search_rounds": 1, "ratio_bounds": [0.25, 0.7],
             "iterations": 3, "optimize_seconds": opt, "preprocess_seconds": pre,
             "final_losses": {"total": 1.0}, "clip_score": ev, "clip_score_before": 0.0}
        if not legacy:
            c.update(clip_score_eval=ev, clip_score_train=tr, clip_score=ev)
        out.append(c)
    return {"categories": out, "device": device, "settings": StylizeSettings().to_dict(),
            "model_id": "tiny", "seed": 0, "precision": "float32", "mlp_precision": "float32",
            "vertices": 100, "faces": 200, "source": "synthetic", "warnings": [],
            "versions": {}}


# (run, variant) -> report. base: new reports (eval and train); regularization=none: reports
# written before the train/eval split (only clip_score).
REPORTS = {
    (0, "base"): _report("cuda:0", [(0.30, 0.40, 10.0, 1.0), (0.20, 0.30, 20.0, 3.0)]),
    (1, "base"): _report("cuda:0", [(0.35, 0.45, 30.0, 2.0)]),
    (2, "base"): _report("cuda:0", [(0.10, 0.20, 40.0, 4.0)]),
    (0, "regularization=none"): _report("cpu", [(0.5, None, 5.0, 1.0), (0.3, None, 7.0, 1.0)],
                                        legacy=True),
    (1, "regularization=none"): _report("cpu", [(0.2, None, 9.0, 1.0)], legacy=True),
    (2, "regularization=none"): _report("cpu", [(0.6, None, 11.0, 1.0)], legacy=True),
}


@pytest.fixture()
def records():
    s = spec(variants=(PAPER_VARIANTS[0], PAPER_VARIANTS[5]))
    return [job_record(j, f"job-{j.run}-{j.variant_index}", REPORTS[(j.run, j.variant)], "t")
            for j in expand(s)]


def test_report_adapter_reads_new_and_legacy_reports():
    cats, device = read_report_scores(REPORTS[(0, "base")])
    assert device == "cuda:0"
    assert [(c.clip_score_eval, c.clip_score_train, c.clip_score_eval_from) for c in cats] == \
        [(0.30, 0.40, "clip_score_eval"), (0.20, 0.30, "clip_score_eval")]
    cats, _ = read_report_scores(REPORTS[(1, "regularization=none")])
    assert (cats[0].clip_score_eval, cats[0].clip_score_train,
            cats[0].clip_score_eval_from) == (0.2, None, "clip_score")
    broken = _report("cpu", [(0.1, None, 1.0, 1.0)], legacy=True)
    del broken["categories"][0]["clip_score"]
    assert "clip_score is missing" in _message(lambda: read_report_scores(broken))
    broken = _report("cpu", [(0.1, 0.2, 1.0, 1.0)])
    broken["categories"][0]["clip_score_train"] = "high"
    assert "clip_score_train must be a number; got 'high'" in _message(
        lambda: read_report_scores(broken))
    assert "no categories" in _message(lambda: read_report_scores(_report("cpu", [])))
    # a typed report and its JSON text read the same
    from lasst.report import RunReport
    legacy = REPORTS[(1, "regularization=none")]
    assert read_report_scores(RunReport.from_json(legacy)) == read_report_scores(legacy) == \
        read_report_scores(json.dumps(legacy))


def test_table2_cells_against_hand_computed_values(records):
    rows = table2(records)
    cells = {(r["variant"], r["dataset"]): r for r in rows}
    # paper layout: regulariser none before hsv; datasets scannet, scenenn, all
    assert [(r["variant"], r["dataset"]) for r in rows] == [
        ("regularization=none", "scannet"), ("regularization=none", "scenenn"),
        ("regularization=none", "all"), ("base", "scannet"), ("base", "scenenn"),
        ("base", "all")]
    approx = lambda x: pytest.approx(x, abs=1e-12)  # noqa: E731
    b = cells[("base", "scannet")]       # jobs 0.25 (mean of 0.30, 0.20) and 0.35
    assert (b["n_runs"], b["n_categories"]) == (2, 3)
    assert b["clip_score_eval_mean"] == approx(0.30)
    assert b["clip_score_eval_sd"] == approx(math.sqrt(2 * 0.05 ** 2))
    assert b["clip_score_train_mean"] == approx((0.35 + 0.45) / 2)
    assert b["optimize_seconds_mean"] == approx(20.0)
    assert b["optimize_seconds_sd"] == approx(10.0)
    assert b["preprocess_seconds_mean"] == approx(2.0)
    assert (b["device"], b["clip_score_eval_from"]) == ("cuda:0", "clip_score_eval")
    assert b["job_ids"] == ["job-0-0", "job-1-0"]
    n = cells[("base", "scenenn")]
    assert (n["n_runs"], n["clip_score_eval_mean"], n["clip_score_eval_sd"],
            n["optimize_seconds_sd"]) == (1, approx(0.10), None, None)
    a = cells[("base", "all")]
    assert a["clip_score_eval_mean"] == approx(0.7 / 3)
    assert a["clip_score_eval_sd"] == approx(math.sqrt(0.0316666666666667 / 2))
    assert a["optimize_seconds_mean"] == approx(25.0)
    assert a["optimize_seconds_sd"] == approx(math.sqrt(500 / 3))
    assert a["preprocess_seconds_mean"] == approx(2.5)
    r = cells[("regularization=none", "all")]   # legacy reports: no train score is invented
    assert r["clip_score_eval_mean"] == approx((0.4 + 0.2 + 0.6) / 3)
    assert r["clip_score_train_mean"] is None
    assert (r["clip_score_eval_from"], r["device"]) == ("clip_score", "cpu")
    assert (r["regularization"], r["sampling"], r["mask"]) == ("none", "lasst", "gt")


def test_seed_spread_is_over_the_per_seed_means(records):
    """Two seeds: each seed's score is the mean over its runs' jobs, and the spread is over
    those per-seed scores (not over every job)."""
    s = spec(variants=(PAPER_VARIANTS[0], PAPER_VARIANTS[5]), seeds=(0, 1))
    shift = {0: 0.0, 1: 0.1}  # seed 1 scores 0.1 higher in every category

    def report(j):
        r = json.loads(json.dumps(REPORTS[(j.run, j.variant)]))
        for c in r["categories"]:
            for key in ("clip_score", "clip_score_eval"):
                if key in c:
                    c[key] += shift[j.seed]
        return r

    two = [job_record(j, f"job-{j.run}-{j.variant_index}-{j.seed}", report(j), "t")
           for j in expand(s)]
    spread = {row["variant"]: row for row in seed_spread(two)}
    assert list(spread) == [row["variant"] for row in table2(two) if row["dataset"] == "all"]
    base = spread["base"]
    # base per job at seed 0: run 0 mean(0.30, 0.20) = 0.25, run 1 0.35, run 2 0.10
    seed0 = statistics.fmean([0.25, 0.35, 0.10])
    assert base["n_seeds"] == 2
    assert base["per_seed"][0] == pytest.approx(seed0)
    assert base["per_seed"][1] == pytest.approx(seed0 + 0.1)
    assert base["mean"] == pytest.approx(seed0 + 0.05)
    assert base["sd"] == pytest.approx(statistics.stdev([seed0, seed0 + 0.1]))
    assert (base["min"], base["max"]) == (pytest.approx(seed0), pytest.approx(seed0 + 0.1))
    # one seed: no standard deviation, never 0
    one = {row["variant"]: row for row in seed_spread(records)}
    assert one["base"]["n_seeds"] == 1 and one["base"]["sd"] is None
    assert one["base"]["mean"] == pytest.approx(seed0)
    assert seed_spread([]) == []


def test_runs_rows_trace_every_number_to_a_job(records):
    rows = runs_rows(records)
    assert len(rows) == 8 and set(rows[0]) == set(RUNS_FIELDS)
    by_job = {}
    for r in rows:
        by_job.setdefault(r["job_id"], []).append(r)
    for row in table2(records):
        jobs = [by_job[j] for j in row["job_ids"]]
        per_job = [statistics.fmean(c["clip_score_eval"] for c in cats) for cats in jobs]
        assert row["clip_score_eval_mean"] == pytest.approx(statistics.fmean(per_job))
        assert row["n_categories"] == sum(len(c) for c in jobs)
        assert all(c["variant"] == row["variant"] for cats in jobs for c in cats)
    assert by_job["job-0-0"][1]["prompt"] == "p1"
    assert by_job["job-2-0"][0]["dataset"] == "scenenn"


def test_csv_and_json_round_trip(records, tmp_path):
    rows = write_tables(tmp_path, "t", records)
    with open(tmp_path / "table2.csv", newline="") as fh:
        back = list(csv.DictReader(fh))
    assert list(back[0]) == list(TABLE2_FIELDS) and len(back) == len(rows)
    for row, text in zip(rows, back):
        for k, v in row.items():
            if v is None:
                assert text[k] == ""
            elif isinstance(v, float):
                assert float(text[k]) == v          # exact, not rounded
            elif isinstance(v, list):
                assert text[k].split(";") == v
            else:
                assert text[k] == str(v)
    data = json.loads((tmp_path / "table2.json").read_text())
    assert data["rows"] == rows and data["experiment"] == "t"
    with open(tmp_path / "runs.csv", newline="") as fh:
        runs = list(csv.DictReader(fh))
    assert [float(r["clip_score_eval"]) for r in runs] == \
        [r["clip_score_eval"] for r in runs_rows(records)]
    assert not list(tmp_path.glob(".*tmp"))


# --- pictures ------------------------------------------------------------------------------------

def _check_png(path):
    assert path.stat().st_size > 0
    with Image.open(path) as im:
        im.load()
        assert im.format == "PNG" and im.width > 100 and im.height > 100
        pixels = np.asarray(im.convert("RGB")).reshape(-1, 3)
    colours = np.unique(pixels, axis=0)
    assert len(colours) > 10, "the picture is (nearly) one colour"
    return pixels


def test_table2_picture(records, tmp_path):
    rows = table2(records)
    plot_table2(rows, tmp_path / "table2.png")
    pixels = _check_png(tmp_path / "table2.png")
    # each dataset gets its own colour (matplotlib's C0, C1, C2)
    for rgb in ((0x1F, 0x77, 0xB4), (0xFF, 0x7F, 0x0E), (0x2C, 0xA0, 0x2C)):
        assert (np.abs(pixels.astype(int) - rgb).sum(1) < 10).any(), rgb
    with pytest.raises(ValueError):
        plot_table2([], tmp_path / "empty.png")


def test_results_picture_takes_plain_rows(tmp_path):
    rows = [{"comparison": "sampling", "dataset": "scannet", "rate_a": 0.79, "ci_low": 0.7,
             "ci_high": 0.86, "n": 120},
            {"comparison": "sampling", "dataset": "scenenn", "rate_a": 0.76, "ci_low": 0.66,
             "ci_high": 0.84, "n": 96},
            {"comparison": "mask", "dataset": "scannet", "rate_a": 0.87, "ci_low": 0.8,
             "ci_high": 0.92, "n": 130},
            {"comparison": "mask", "dataset": "scenenn", "rate_a": None, "ci_low": None,
             "ci_high": None, "n": 0}]
    plot_results(rows, tmp_path / "results.png")
    _check_png(tmp_path / "results.png")
    with pytest.raises(ValueError):
        plot_results([], tmp_path / "empty.png")


# --- the example file and the layering rule ---------------------------------------------------

def test_paper_example_is_the_paper_matrix():
    from pathlib import Path

    from lasst.experiments.local import read_experiment_file, request_body, used_scene_names

    path = Path(__file__).resolve().parents[2] / "examples" / "paper.toml"
    data, _ = read_experiment_file(path)
    names = used_scene_names(data)
    refs = {n: SceneRef(n, data["scenes"][n]["dataset"], n,
                        has_predicted_labels="predicted_labels" in data["scenes"][n])
            for n in names}
    s = ExperimentSpec.from_dict(request_body(data, {n: n for n in names}), refs)
    assert s.variants == PAPER_VARIANTS and s.seeds == (0,)
    p = plan(s)
    # 3 runs x 5 variants, plus mask=predicted on the two runs of the scan with predictions
    assert len(p.jobs) == 3 * 5 + 2 and [x.run for x in p.skipped] == [2]
    base = [j for j in p.jobs if j.variant == "base"][0].settings
    assert base == StylizeSettings(iterations=700, seed=0)   # the released script's defaults


def test_comparison_pairs_pair_each_variant_with_the_base_by_run_and_seed():
    from lasst.experiments import comparison_pairs

    jobs = expand(spec(seeds=(0, 1)))
    pairs = comparison_pairs(jobs)
    assert len(pairs) == len(jobs) - 3 * 2          # every job but the base ones
    for p in pairs:
        assert (p.a.variant, p.a.run, p.a.seed) == ("base", p.run, p.seed)
        assert (p.b.run, p.b.seed) == (p.run, p.seed) and p.b.variant != "base"
        assert p.comparison == f"base vs {p.b.variant}"
    keys = [(p.a.content_key, p.b.content_key) for p in pairs]
    assert len(set(keys)) == len(keys)
    assert keys == [(p.a.content_key, p.b.content_key) for p in comparison_pairs(reversed(jobs))]
    assert {p.comparison for p in pairs if p.run != 0} == {
        "base vs sampling=text2mesh", "base vs mask=none", "base vs regularization=rgb",
        "base vs regularization=none"}


# --- the one CSV writer: hostile text is shown, never run ------------------------------------------

HOSTILE = ("=HYPERLINK(\"http://x\",\"y\")", "+SUM(A1:A2)", "-2+3", "@cmd", "\tTAB", "\rCR")


def test_hostile_prompts_and_names_are_neutralised_in_runs_and_table2(tmp_path):
    """Prompts, the experiment's name and a variant's name that start like a formula get a
    leading apostrophe in runs.csv and table2.csv; numbers, negative ones included, stay
    numbers."""
    from lasst.experiments import csv_cell

    variant = Variant(HOSTILE[0], (("regularization", "rgb"),))
    s = spec(name="=1+1", variants=(PAPER_VARIANTS[0], variant))
    jobs = expand(s)
    records = []
    for j in jobs:
        report = _report("cpu", [(-0.25, -0.5, 1.0, 1.0), (0.5, 0.25, 2.0, 1.0)])
        for c, prompt in zip(report["categories"], HOSTILE[1:]):
            c["prompt"] = prompt
        records.append(job_record(j, f"job-{j.run}-{j.variant_index}", report, "=1+1"))
    write_tables(tmp_path, "=1+1", records)
    with open(tmp_path / "runs.csv", newline="") as fh:
        runs = list(csv.DictReader(fh))
    assert {r["experiment"] for r in runs} == {"'=1+1"}
    assert {r["prompt"] for r in runs} == {"'+SUM(A1:A2)", "'-2+3"}
    assert {r["variant"] for r in runs} == {"base", "'" + HOSTILE[0]}
    assert {float(r["clip_score_eval"]) for r in runs} == {-0.25, 0.5}   # numbers stay numbers
    with open(tmp_path / "table2.csv", newline="") as fh:
        t2 = list(csv.DictReader(fh))
    assert {r["variant"] for r in t2} == {"base", "'" + HOSTILE[0]}
    assert all(not v.startswith(("=", "+", "@", "\t", "\r")) for r in runs + t2 for v in r.values())
    assert [csv_cell(h) for h in HOSTILE] == ["'" + h for h in HOSTILE]
    assert (csv_cell(-0.5), csv_cell(-3), csv_cell("-3"), csv_cell(None)) == ("-0.5", "-3", "'-3", "")


def test_cells_split_on_semicolons_are_guarded_too():
    """A spreadsheet whose list separator is ';' splits a line there: every piece of a text cell
    that starts like a formula is guarded, and a cell holding ';' is quoted as one cell."""
    from lasst.experiments import csv_lines

    text = csv_lines(["pid", "n"], [["p1;=1+2*3", 3], ["a; @cmd;ok", -2], ["x,=y", 1]])
    rows = list(csv.reader(io.StringIO(text)))
    assert rows[1:] == [["p1;'=1+2*3", "3"], ["a; '@cmd;ok", "-2"], ["x,=y", "1"]]
    assert '"p1;\'=1+2*3"' in text
    pieces = [cell for row in csv.reader(io.StringIO(text), delimiter=";") for cell in row]
    assert not [p for p in pieces if p.lstrip(" ")[:1] in ("=", "+", "-", "@", "\t", "\r")]
