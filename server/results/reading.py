"""A result made elsewhere is read in a child process, as a scene upload is
(``server.scenes.reading.read_in_child``): the child loads the result and the scene's room,
checks that they are the same room, writes the mesh a study shows and sends back only what the
result's row needs (:class:`ResultSummary`)."""
from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from server.core.errors import Invalid


@dataclass(frozen=True)
class ResultFiles:
    mesh: Path
    mesh_name: str               # the client's name of the mesh, for messages
    scene_id: str
    scene_mesh: Path
    scene_labels: Path | None
    canonical: Path              # where the mesh a study shows is written
    budget: Any                  # lasst.scene.budgets.LoadBudget


@dataclass
class ResultSummary:
    """What a result's row needs from its decoded files."""

    n_vertices: int
    n_faces: int
    colour_kind: str
    distance: float
    tolerance: float
    warnings: list[str]


def result_frames(scene, result) -> list[np.ndarray]:
    """The result's vertices in the scene's frame, each way its file may be meant: after its
    own format's normalisation (a glTF's y-up, a detected up axis), and, where that differs, in
    the scene file's own coordinates (an exporter that kept them as the scene had them)."""
    own = np.asarray(result.vertices, dtype=np.float64)
    raw = result.input_vertices()
    as_scene_file = raw @ np.asarray(scene.frame.rotation) if scene.frame is not None else raw
    same = as_scene_file.shape == own.shape and np.allclose(as_scene_file, own)
    return [own] if same else [own, as_scene_file]


def participant_mesh(result, vertices: np.ndarray):
    """The mesh a study shows of a loaded result (its texture resampled to the one size)."""
    from lasst.scene.blind import ParticipantMesh, resample_texture

    if result.texture is not None:
        return ParticipantMesh(vertices=vertices, faces=result.faces, uv=result.texture.uv,
                               texture=resample_texture(result.texture.image))
    return ParticipantMesh(vertices=vertices, faces=result.faces, colors=result.colors)


def check_same_room(scene, result):
    """(vertices in the scene's frame, the match) of a result that is the scene's room;
    ``Invalid`` naming the distance, the tolerance and the likely cause otherwise."""
    from lasst.scene.sameroom import Surface, match_room

    surface = Surface(scene.vertices, scene.faces)
    first = None
    for vertices in result_frames(scene, result):
        match = match_room(scene.vertices, scene.faces, vertices, result.faces, scene=surface)
        if match.passed:
            return vertices, match
        first = first or match
    raise Invalid(first.sentence())


def summarise_result(files: ResultFiles) -> ResultSummary:
    """Load the result and the scene, check they are one room, write the study's mesh to
    ``files.canonical``. Runs in the child; ``Invalid``/lasst's errors on a bad file."""
    from lasst.scene import SceneError, load_scene
    from server.core.scene_files import load_scene_files

    result = load_scene(files.mesh, budget=files.budget)
    if not result.has_colors:
        raise Invalid(f"{files.mesh_name} carries no colour (neither vertex colours nor a "
                      "base-colour texture): there is nothing to compare")
    try:
        scene, _ = load_scene_files(files.scene_mesh, files.scene_labels, None)
    except (SceneError, ValueError) as exc:
        raise Invalid(f"the mesh of scene {files.scene_id!r} cannot be read: {exc}") from None
    vertices, match = check_same_room(scene, result)
    mesh = participant_mesh(result, vertices)
    mesh.save(files.canonical)
    return ResultSummary(n_vertices=int(result.n_vertices), n_faces=int(result.n_faces),
                         colour_kind=mesh.kind, distance=float(match.distance),
                         tolerance=float(match.tolerance),
                         warnings=[w for w in result.warnings if "label" not in w])
