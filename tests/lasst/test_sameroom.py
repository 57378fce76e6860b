"""``lasst.scene.sameroom`` on a synthetic room: the same surface in other topology passes; the
usual exporter mistakes fail and are named (the API's tests run the real scans)."""
from __future__ import annotations

import numpy as np
import pytest

from lasst.gravity import rotation_to_z_up
from lasst.scene.sameroom import TOLERANCE, Surface, match_room


@pytest.fixture(scope="module")
def room():
    from lasst.testing.synthetic import make_room

    r = make_room(seed=2, target_vertices=3000)
    return r.vertices, r.faces


def test_the_same_surface_subdivided_passes(room):
    from trimesh.remesh import subdivide

    v, f = room
    sv, sf = subdivide(v, f)
    m = match_room(v, f, sv, sf)
    assert m.passed and m.distance < 0.01 * m.diagonal and m.cause is None


@pytest.mark.parametrize("mistake, cause", [
    ("y_up", "another up axis"), ("centred", "a centred copy"), ("mm", "a unit scale"),
    ("mirror_y", "mirrored along y")])
def test_an_exporter_mistake_fails_and_is_named(room, mistake, cause):
    v, f = room
    surface = Surface(v, f)
    moved = {"y_up": lambda: v @ rotation_to_z_up("+y").T.T,
             "centred": lambda: v - (v.min(0) + v.max(0)) / 2 + np.array([0, 0, 0.0]),
             "mm": lambda: v * 1000,
             "mirror_y": lambda: v * np.array([1, -1, 1]) + np.array(
                 [0, v[:, 1].min() + v[:, 1].max(), 0])}[mistake]()
    m = match_room(v, f, moved, f, scene=surface)
    assert not m.passed and m.distance > TOLERANCE * m.diagonal
    assert m.cause is not None and cause in m.cause, m.cause
    assert cause in m.sentence() and "tolerance of" in m.sentence()
