"""Time what storing a result made elsewhere costs on one real scan, and its participant GLB.

    python benchmarks/bench_results.py --json benchmarks/results/results-scene0470.json

On ScanNet scene0470_00 (``../shared/scans``; 67,465 vertices) and the three kinds of result
the tests write by other code (``tests/results/results_fixtures.py``: a remeshed vertex-coloured
PLY, a UV-textured GLB, an OBJ + MTL + JPG), each step of ``server.results.service`` as the
upload runs it: the result read by lasst's loader, the scene read, its surface sampled, the
same-room check, the participant mesh, and its GLB (``lasst.scene.blind``) with the filled gzip.
Medians of 3 runs.
"""
from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import tempfile
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path[:0] = [str(ROOT), str(ROOT / "tests" / "results")]


def main() -> None:
    from lasst.scene import load_scene
    from lasst.scene.blind import Layout, gzip_size, gzip_to_size, participant_glb
    from lasst.scene.sameroom import Surface, match_room
    from results_fixtures import SCANNET, SCANS, write_results
    from server.results.reading import participant_mesh, result_frames

    parser = argparse.ArgumentParser()
    parser.add_argument("--json", type=Path)
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        made = write_results(SCANS, Path(tmp))
        rows = {}
        for kind in ("remeshed_ply", "textured_glb", "obj_mtl_jpg"):
            times: dict[str, list[float]] = {}

            def timed(step, fn):
                t = time.perf_counter()
                out = fn()
                times.setdefault(step, []).append(time.perf_counter() - t)
                return out

            for _ in range(args.repeats):
                result = timed("read result", lambda: load_scene(made[kind][0]))
                scene = timed("read scene", lambda: load_scene(SCANS / SCANNET))
                surface = timed("sample surface", lambda: Surface(scene.vertices, scene.faces))
                frames = result_frames(scene, result)

                def check():
                    for v in frames:
                        m = match_room(scene.vertices, scene.faces, v, result.faces,
                                       scene=surface)
                        if m.passed:
                            return v, m
                    raise ValueError(m.sentence())

                vertices, match = timed("same-room check", check)
                mesh = timed("participant mesh", lambda: participant_mesh(result, vertices))
                glb = timed("participant GLB", lambda: participant_glb(mesh, Layout.of([mesh])))
                timed("gzip filled", lambda: gzip_to_size(glb, gzip_size(glb) + 1024))
            rows[kind] = {"vertices": int(result.n_vertices), "distance_fraction":
                          round(match.fraction, 4), "glb_bytes": len(glb),
                          "seconds": {k: round(statistics.median(v), 3) for k, v in times.items()}}
            rows[kind]["seconds"]["total"] = round(sum(rows[kind]["seconds"].values()), 3)
    cpu = next((line.split(":", 1)[1].strip() for line in
                Path("/proc/cpuinfo").read_text().splitlines() if line.startswith("model name")),
               platform.processor())
    out = {"scene": "scene0470_00 (67,465 vertices)", "cpu": cpu, "results": rows}
    print(json.dumps(out, indent=2))
    if args.json:
        args.json.write_text(json.dumps(out, indent=2) + "\n")


if __name__ == "__main__":
    main()
