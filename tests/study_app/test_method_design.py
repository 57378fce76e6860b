"""``study_app.method_design``: the pairs of a study over methods."""
from __future__ import annotations

import pytest

from study_app.method_design import design_summary, method_pairs

AVAILABLE = {
    "scene A|floor": {"lasst": ["j1", "j2"], "remesh": ["r1"], "texpaint": ["t1", "t2"]},
    "scene B|floor": {"lasst": ["j3"], "remesh": ["r2"]},
}


def test_every_two_methods_of_a_context_are_paired_result_by_result():
    pairs = method_pairs(AVAILABLE, ["lasst", "remesh", "texpaint"])
    got = [(p.context, p.result_a, p.result_b) for p in pairs]
    assert got == [("scene A|floor", "j1", "r1"), ("scene A|floor", "j1", "t1"),
                   ("scene A|floor", "j2", "t2"), ("scene A|floor", "r1", "t1"),
                   ("scene B|floor", "j3", "r2")]
    summary = design_summary(AVAILABLE, ["lasst", "remesh", "texpaint"])
    assert summary["pairs"] == 5 and summary["missing"] == {"texpaint": ["scene B|floor"]}
    assert summary["per_couple"] == {"lasst vs remesh": 2, "lasst vs texpaint": 2,
                                     "remesh vs texpaint": 1}


def test_each_against_a_reference():
    pairs = method_pairs(AVAILABLE, ["lasst", "remesh", "texpaint"], reference="lasst")
    assert {(p.method_a, p.method_b) for p in pairs} == {("remesh", "lasst"),
                                                          ("texpaint", "lasst")}
    assert len(pairs) == 4
    with pytest.raises(ValueError, match="not one of the study's methods"):
        method_pairs(AVAILABLE, ["lasst", "remesh"], reference="text2mesh")
    with pytest.raises(ValueError, match="two or more"):
        method_pairs(AVAILABLE, ["lasst"])
