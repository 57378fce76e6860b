"""The scene page never says a scan has no labels above the labels predicted for it: a row
stored with the loader's "no semantic labels" sentence and predicted labels shows neither that
sentence nor anything but its other warnings."""
from __future__ import annotations

import datetime as dt


def _scene(warnings, provenance):
    from server.core.schemas import SceneStored

    return SceneStored(id="s1", dataset="other", name="room.glb", mesh_path="scenes/s1/mesh.glb",
                       labels_path="scenes/s1/mesh.txt" if provenance else None,
                       predicted_labels_path=None, num_vertices=3, num_faces=1,
                       has_colors=True, categories=[], predicted_categories=None,
                       warnings=warnings, labels_provenance=provenance,
                       created_at=dt.datetime.now())


def test_predicted_labels_hide_the_no_labels_sentence():
    from server.webapp.scenes import _shown_warnings

    said = ["room.glb carries no semantic labels; every vertex is unlabelled (0)",
            "room.glb has vertices on no face"]
    assert _shown_warnings(_scene(said, {"format": "lasst-predicted-labels/1"})) == said[1:]
    assert _shown_warnings(_scene(said, None)) == said
