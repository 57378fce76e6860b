"""Structure labels against the true labels: floor, wall and ceiling IoU, precision and recall.

Scores `lasst label`'s geometry step (`lasst.labeling.label_scene`, labels withheld: the scene
is given with every label 0) on every labelled scan it is given: ScanNet folders holding
`<scene>_vh_clean_2.ply` and its `.labels.ply`, 3RScan folders holding
`labels.instances.annotated.v2.ply` (truth: its `NYU40` property). Default: every labelled scan
in `../shared/scans` beside the repository. Floor, wall and ceiling IoU, precision and recall
(NYU40 2, 1, 22), CPU seconds, one row each and the mean of the real scans (each vertex
counting once, the headline; and each weighted by a third of its faces' area, so a finely
tessellated object counts by its surface, not its vertex count); then the same
figures keeping only vertices of confidence 0.5 and above and 0.75 and above (`--min-confidence`
trading recall for precision), and the synthetic scan variants (`lasst.testing.synthetic_scans`).

    python benchmarks/bench_labels.py --json benchmarks/results/labels-cpu-xeon.json
    python benchmarks/bench_labels.py ../shared/scans/scene0470_00 ../shared/scans/scene0000_00

A scan without labels (scene0000_00) is labelled and timed, its vertex fractions shown.
"""

from __future__ import annotations

import argparse
import dataclasses
import datetime as dt
import os
import time
from pathlib import Path

import numpy as np

from lasst.atomic import write_json
from lasst.bench import cpu_name
from lasst.labeling import label_scene
from lasst.labeling.scores import STRUCTURE_CLASSES, class_scores, is_labelled_scan, labelled_scan, \
    scannet_mesh, vertex_areas
from lasst.scene import Scene, load_scene
from lasst.testing.synthetic_scans import make_scan_room

REPO = Path(__file__).resolve().parents[1]
SCANS = REPO.parent / "shared" / "scans"
#: Confidence floors shown beside the default (every structure label kept).
MIN_CONFIDENCES = (0.5, 0.75)

#: The synthetic variants: name -> make_scan_room options.
SYNTHETIC = {
    "synthetic plain": dict(seed=0, noise=0.004),
    "synthetic noisy, no ceiling": dict(seed=1, size=(6.0, 3.5, 2.8), noise=0.01, ceiling=False),
    "synthetic warped floor 8 cm": dict(seed=4, noise=0.008, warp=0.08),
    "synthetic doorway, wardrobe": dict(seed=5, noise=0.006, doorway=True, wardrobe=True),
    "synthetic all hard cases": dict(seed=3, noise=0.008, warp=0.08, doorway=True,
                                     wardrobe=True, ceiling=False),
}


def _row(name: str, scene, truth: np.ndarray | None, min_confidence: float | None = None) -> dict:
    start, cpu = time.perf_counter(), time.process_time()
    result = label_scene(scene, min_confidence=min_confidence)
    seconds, cpu = time.perf_counter() - start, time.process_time() - cpu
    # CPU seconds as well as wall seconds: on a shared machine the wall clock counts the waits
    row = {"scan": name, "vertices": int(scene.n_vertices), "seconds": round(seconds, 2),
           "cpu_seconds": round(cpu, 2),
           "walls": result.provenance["structure"]["walls"],
           "up": f'{result.provenance["structure"]["up_axis"]} '
                 f'({result.provenance["structure"]["up_how"]})',
           "min_confidence": min_confidence,
           "fractions": {c: round(float((result.labels == k).mean()), 3)
                         for c, k in STRUCTURE_CLASSES.items()}}
    if truth is not None:
        row["scores"] = class_scores(result.labels, truth)
        row["area_scores"] = class_scores(result.labels, truth,
                                          vertex_areas(scene.vertices, scene.faces))
    return row


def _mean_row(rows: list[dict], min_confidence: float | None) -> dict:
    """The mean of the labelled rows' figures (a class counts where a scan has it)."""
    scored = [r for r in rows if "scores" in r]
    mean = {"scan": f"mean of {len(scored)} real scans", "vertices": 0,
            "seconds": round(sum(r["seconds"] for r in scored), 2),
            "cpu_seconds": round(sum(r["cpu_seconds"] for r in scored), 2),
            "min_confidence": min_confidence, "scores": {}, "area_scores": {}}
    for key in ("scores", "area_scores"):
        for c in STRUCTURE_CLASSES:
            mean[key][c] = {}
            for k in ("iou", "precision", "recall"):
                vals = [r[key][c][k] for r in scored if r[key][c]["true"] > 0
                        and r[key][c][k] is not None]
                mean[key][c][k] = float(np.mean(vals)) if vals else None
    return mean


def _fmt(x) -> str:
    return "    -" if x is None else f"{x:5.3f}"


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("scans", nargs="*", default=None,
                    help="ScanNet or 3RScan scan folders (default: every labelled scan in "
                         "../shared/scans)")
    ap.add_argument("--no-synthetic", action="store_true", help="only the given scans")
    ap.add_argument("--json", default=None, metavar="PATH", help="also write the figures here")
    args = ap.parse_args(argv)
    folders = args.scans or sorted(str(p) for p in SCANS.iterdir() if is_labelled_scan(p))

    rows = []
    for min_confidence in (None, *MIN_CONFIDENCES):
        real = []
        for folder in folders:
            if is_labelled_scan(folder):
                mesh, truth = labelled_scan(folder)
            elif min_confidence is None:
                mesh, truth = scannet_mesh(folder), None
            else:
                continue
            scene = load_scene(str(mesh))
            withheld = dataclasses.replace(scene, labels=np.zeros(scene.n_vertices, np.int64))
            real.append(_row(Path(folder).name, withheld, truth, min_confidence))
        rows.extend(real)
        rows.append(_mean_row(real, min_confidence))
    if not args.no_synthetic:
        for name, options in SYNTHETIC.items():
            room = make_scan_room(**options)
            scene = Scene(vertices=room.vertices, faces=room.faces, colors=room.colors,
                          labels=np.zeros(len(room.vertices), dtype=np.int64), source=name)
            rows.append(_row(name, scene, room.labels))

    head = f"{'scan':32} {'conf':>4} {'verts':>7} {'secs':>5} {'cpu s':>5}"
    for c in STRUCTURE_CLASSES:
        head += f" | {c + ' IoU':>11} {'P':>5} {'R':>5}"
    print(head)
    for r in rows:
        conf = "" if r.get("min_confidence") is None else format(r["min_confidence"], ".2f")
        line = (f"{r['scan']:32} {conf:>4} {r['vertices']:7d} {r['seconds']:5.1f} "
                f"{r['cpu_seconds']:5.1f}")
        for c in STRUCTURE_CLASSES:
            s = r.get("scores", {}).get(c)
            if s is None and "fractions" in r:
                line += f" | {'frac ' + format(r['fractions'][c], '.3f'):>11} {'':5} {'':5}"
            else:
                line += f" | {_fmt(s['iou']):>11} {_fmt(s['precision'])} {_fmt(s['recall'])}"
        print(line)
    print("\nthe same, each vertex weighted by its share of the surface (a third of its faces' area)")
    for r in rows:
        if "area_scores" not in r or r.get("min_confidence") is not None:
            continue
        line = f"{r['scan']:32}"
        for c in STRUCTURE_CLASSES:
            s = r["area_scores"][c]
            line += f" | {_fmt(s['iou']):>11} {_fmt(s['precision'])} {_fmt(s['recall'])}"
        print(line)
    cpu = cpu_name()
    load = os.getloadavg()[0]
    print(f"\n{cpu}, {os.cpu_count()} cores, load average {load:.1f}, "
          f"{dt.date.today().isoformat()}")
    if args.json:
        write_json(args.json, {"cpu": cpu, "cores": os.cpu_count(), "load_average": round(load, 1),
                               "date": dt.date.today().isoformat(), "rows": rows})
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
