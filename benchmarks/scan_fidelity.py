"""What the released rules change on a real ScanNet room (default: scene0470_00 from the
shared scans): per-face against per-ray back-face culling on the kept views, all-three-vertex
against majority category faces in the pixel fraction, and how much of the image a
Text2Mesh view covers with up +y (the released sampler) and +z.

    python benchmarks/scan_fidelity.py [SCAN.ply] [--json out.json]
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1]))   # this checkout's lasst

from lasst.render import INVALID_ID, RenderContext, category_faces, face_labels
from lasst.scene import load_scene
from lasst.run_env import normalize_vertices
from lasst.settings import StylizeSettings
from lasst.views import fraction_measure, search_lasst_views, text2mesh_cameras

DEFAULT = (Path(__file__).resolve().parents[1] / ".." / "shared" / "scans" / "scene0470_00"
           / "scene0470_00_vh_clean_2.ply")


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scan", nargs="?", default=str(DEFAULT))
    ap.add_argument("--categories", default="2,8", help="NYU40 ids, comma separated")
    ap.add_argument("--json")
    args = ap.parse_args()
    scene = load_scene(args.scan)
    unit, _, _ = normalize_vertices(scene.vertices)
    settings = StylizeSettings()
    per_face = RenderContext(unit, scene.faces)
    per_ray = RenderContext(unit, scene.faces, cull_rule="ray")
    labels_of_face = np.append(face_labels(scene.faces, scene.labels), -1)
    out: dict = {"scan": Path(args.scan).name, "categories": {}}
    for cat in (int(c) for c in args.categories.split(",")):
        faces = category_faces(scene.faces, scene.labels, cat)
        alone = RenderContext(unit, scene.faces[faces])
        found = search_lasst_views(per_face, faces, settings, np.random.default_rng([0, cat]),
                                   np.zeros(3), alone)
        views = found.views
        cams = views.cameras(np.arange(len(views)), settings.fov, settings.image_size)
        changed = []
        for i in range(len(cams)):
            a = per_face.cast(cams[i])[0].astype(np.int64)
            b = per_ray.cast(cams[i])[0].astype(np.int64)
            a[a == INVALID_ID], b[b == INVALID_ID] = -1, -1
            changed.append(float((labels_of_face[a] != labels_of_face[b]).mean()))
        search_cams = views.cameras(np.arange(len(views)), views.fov, settings.search_image_size)
        search_cams = type(search_cams)(search_cams.eye, search_cams.target, search_cams.up,
                                        views.fov, settings.search_image_size)
        majority = category_faces(scene.faces, scene.labels, cat, "majority")
        frac_major = fraction_measure(per_face, majority,
                                      RenderContext(unit, scene.faces[majority]), "alone")
        moved = np.abs(frac_major(search_cams) - views.ratios)
        outside = int(((frac_major(search_cams) <= found.bounds[0])
                       | (frac_major(search_cams) >= found.bounds[1])).sum())
        out["categories"][str(cat)] = {
            "views": len(views), "candidates": found.candidates,
            "pixels_changing_label_face_vs_ray": {"min": min(changed), "median":
                                                  float(np.median(changed)),
                                                  "max": max(changed)},
            "fraction_moved_all_three_vs_majority_max": float(moved.max()),
            "kept_views_crossing_a_bound_with_majority": outside}
    cover = {}
    for up in ("y", "z"):
        s = settings.replace(sampling="text2mesh", text2mesh_up=up, n_views=16)
        cams = text2mesh_cameras(s, np.random.default_rng(0))
        cover[up] = float((per_face.cast(cams)[0] != INVALID_ID).mean())
    out["text2mesh_coverage"] = cover
    print(json.dumps(out, indent=2))
    if args.json:
        Path(args.json).write_text(json.dumps(out, indent=2))


if __name__ == "__main__":
    main()
