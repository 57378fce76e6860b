"""``StylizeSettings`` has two kinds of fields: the method's settings (what a row of the paper's
tables varies) and the run settings (how a machine executes the run). Both are views of the one
flat record, which callers, TOML files and flags keep using."""
from __future__ import annotations

import dataclasses

import pytest

from lasst.settings import (METHOD_SETTINGS, RUN_SETTINGS, MethodSettings, RunSettings,
                            StylizeSettings)


def test_every_field_is_of_one_kind():
    names = [f.name for f in dataclasses.fields(StylizeSettings)]
    assert sorted(METHOD_SETTINGS + RUN_SETTINGS) == sorted(names)
    assert not set(METHOD_SETTINGS) & set(RUN_SETTINGS)
    assert {"device", "threads", "precision", "mlp_precision", "compile", "render_ahead",
            "render_threads", "search_batch"} == set(RUN_SETTINGS)
    assert {"iterations", "seed", "sampling", "mask", "regularization", "forbidden",
            "view_pool"} <= set(METHOD_SETTINGS)


def test_the_views_and_the_flat_record_agree():
    flat = StylizeSettings(iterations=7, sampling="text2mesh", device="cpu", threads=2)
    assert flat.method == MethodSettings(iterations=7, sampling="text2mesh")
    assert flat.run == RunSettings(device="cpu", threads=2)
    assert StylizeSettings.compose(flat.method, flat.run) == flat
    assert StylizeSettings.compose(flat.method) == flat.replace(device="auto", threads=0)
    assert not hasattr(flat.method, "device") and not hasattr(flat.run, "iterations")
    # defaults, help and bounds are the flat record's (each field is declared once)
    by_name = {f.name: f for f in dataclasses.fields(StylizeSettings)}
    for part in (MethodSettings, RunSettings):
        for f in dataclasses.fields(part):
            assert (f.default, f.metadata) == (by_name[f.name].default, by_name[f.name].metadata)
    assert flat.run.to_dict() == {n: flat.to_dict()[n] for n in RUN_SETTINGS}


def test_a_view_validates_as_the_flat_record_does():
    with pytest.raises(ValueError, match="iterations must be between 1"):
        MethodSettings(iterations=0)
    with pytest.raises(ValueError, match="precision must be one of"):
        RunSettings(precision="float8")
    with pytest.raises(dataclasses.FrozenInstanceError):
        RunSettings().device = "cpu"  # type: ignore[misc]

