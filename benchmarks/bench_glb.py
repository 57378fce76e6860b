"""lasst's GLB writer against trimesh's exporter on the real ScanNet scans, in one run.

For each scan in ``../shared/scans`` (beside the repository): the median time of
``lasst.scene.export.scene_glb_bytes`` (16-bit linear colours, ``_LABEL``, the y-up node) and of
trimesh's ``export(file_type="glb")`` of the same vertices, faces and linear colours (8 bits,
what trimesh writes), the files' sizes, and gzip level 6 (what the service caches and sends to
clients that accept it): size and time.

    python benchmarks/bench_glb.py [--json benchmarks/results/glb.json]
"""

from __future__ import annotations

import argparse
import gzip
import json
import platform
import statistics
import time
from pathlib import Path

import numpy as np

SCANS = Path(__file__).resolve().parents[1].parent / "shared" / "scans"


def _median_s(fn, repeats: int = 5) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return statistics.median(times)


def measure(mesh: Path, labels: Path | None) -> dict:
    import trimesh

    from lasst.scene import load_scene
    from lasst.scene.export import scene_glb_bytes
    from lasst.scene.textured import srgb_to_linear

    scene = load_scene(mesh, labels=labels)
    ours = scene_glb_bytes(scene)
    rgba = np.concatenate([np.round(srgb_to_linear(scene.colors) * 255),
                           np.full((scene.n_vertices, 1), 255)], axis=1).astype(np.uint8)

    def with_trimesh() -> bytes:
        return trimesh.Trimesh(scene.input_vertices(), scene.faces, vertex_colors=rgba,
                               process=False).export(file_type="glb")

    theirs = with_trimesh()
    t = time.perf_counter()
    zipped = gzip.compress(ours, compresslevel=6, mtime=0)
    gzip_s = time.perf_counter() - t
    return {
        "scan": mesh.parent.name, "vertices": scene.n_vertices, "faces": scene.n_faces,
        "lasst_ms": round(1000 * _median_s(lambda: scene_glb_bytes(scene)), 1),
        "trimesh_ms": round(1000 * _median_s(with_trimesh), 1),
        "lasst_bytes": len(ours), "trimesh_bytes": len(theirs),
        "lasst_bytes_per_vertex": round(len(ours) / scene.n_vertices, 1),
        "gzip6_bytes": len(zipped), "gzip6_ratio": round(len(zipped) / len(ours), 3),
        "gzip6_ms": round(1000 * gzip_s),
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--json", type=Path, help="also write the results here")
    args = parser.parse_args()
    if not SCANS.is_dir():
        raise SystemExit(f"the real scans are not at {SCANS}")
    rows = []
    for folder in sorted(p for p in SCANS.iterdir() if p.is_dir()):
        mesh = next(folder.glob("*_vh_clean_2.ply"))
        labels = next(folder.glob("*_vh_clean_2.labels.ply"), None)
        rows.append(measure(mesh, labels))
        print(json.dumps(rows[-1]))
    if args.json:
        args.json.write_text(json.dumps({"machine": platform.processor() or platform.machine(),
                                         "results": rows}, indent=2) + "\n")


if __name__ == "__main__":
    main()
