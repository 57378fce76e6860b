"""Candidate ray casters for lasst's renderer, with back-face culling, measured in one run.

The renderer needs, per pixel, the nearest triangle whose front faces the camera (back faces are
skipped: the ray continues) and its barycentrics. Each candidate is installed in its own clean
virtual environment under a temporary folder (deleted afterwards), which also gives its install
size and the system libraries it loads; the casts run in that environment on the same rays:

- open3d / open3d-cpu, recast: `RaycastingScene.cast_rays`, then the back-facing hits cast
  again from just past the hit until none is left;
- open3d, all hits: `RaycastingScene.list_intersections`, nearest front-facing hit per ray;
- embreex (trimesh's Embree binding), recast as above;
- warp-lang, one kernel per ray that loops `mesh_query_ray` past back faces (CPU device here).

Scene: `lasst.testing.synthetic.make_room(target_vertices=90000)` with walls and floor made single-sided
(only the faces looking into the room kept), as real scans are, normalised into the unit ball;
cameras as LASST's: upper hemisphere at distance 1 (often outside the walls), looking at the centre.
Loads: 5 jittered views at 224x224 (one iteration), and the view search's rounds of 100
candidates at 64x64; the search time per category is the number of candidates lasst's search
renders for it times the measured time per 64x64 view.

    python benchmarks/bench_raycast.py --json benchmarks/results/raycast-cpu.json
"""

from __future__ import annotations

import argparse
import json
import math
import os
import platform
import shutil
import statistics
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

REPO = Path(__file__).resolve().parent.parent

# name -> (pip requirements, strategies run in that environment)
CANDIDATES = {
    "open3d": (["open3d==0.20.0"], ["open3d-recast", "open3d-allhits"]),
    "open3d-cpu": (["open3d-cpu==0.20.0"], ["open3d-recast"]),
    "embreex": (["embreex"], ["embreex-recast"]),
    "warp-lang": (["warp-lang"], ["warp-loop"]),
}
EPS = 1e-5          # how far past a back-facing hit the ray starts again (unit-ball units)
MAX_ROUNDS = 32     # back faces skipped per ray at most


# ------------------------------------------------------------------------------------------
# worker side: runs inside a candidate's environment, imports only numpy and the candidate


def _recast(cast, rays: np.ndarray, normals: np.ndarray):
    """Nearest front-facing hit by repeated casts. cast(o, d) -> (face, t, u, v), face -1 = miss.
    Returns (face ids, u, v, rounds)."""
    o = np.ascontiguousarray(rays[:, :3])
    d = np.ascontiguousarray(rays[:, 3:])
    face = np.full(len(rays), -1, dtype=np.int64)
    uv = np.zeros((len(rays), 2), dtype=np.float32)
    todo = np.arange(len(rays))
    rounds = 0
    while len(todo) and rounds < MAX_ROUNDS:
        rounds += 1
        f, t, u, v = cast(o[todo], d[todo])
        hit = f >= 0
        back = np.zeros_like(hit)
        back[hit] = np.einsum("ij,ij->i", normals[f[hit]], d[todo[hit]]) > 0
        front = hit & ~back
        face[todo[front]] = f[front]
        uv[todo[front], 0] = u[front]
        uv[todo[front], 1] = v[front]
        nxt = todo[back]
        o[nxt] += d[nxt] * (t[back] + EPS)[:, None]
        todo = nxt
    return face, uv, rounds


def _make_caster(strategy: str, vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray):
    """A function rays (N, 6) float32 -> (face ids int64 (N,), bary (N, 3) float32)."""
    if strategy.startswith("open3d"):
        import open3d as o3d
        scene = o3d.t.geometry.RaycastingScene()
        scene.add_triangles(o3d.core.Tensor(vertices), o3d.core.Tensor(faces.astype(np.uint32)))
        invalid = o3d.t.geometry.RaycastingScene.INVALID_ID

        def o3d_cast(o, d):
            ans = scene.cast_rays(o3d.core.Tensor(np.concatenate([o, d], axis=1)))
            prim = ans["primitive_ids"].numpy()
            f = np.where(prim == invalid, -1, prim.astype(np.int64))
            uv = ans["primitive_uvs"].numpy()
            return f, ans["t_hit"].numpy(), uv[:, 0], uv[:, 1]

        if strategy == "open3d-recast":
            def run(rays):
                f, uv, _ = _recast(o3d_cast, rays, normals)
                return f, _bary_from_v12(uv)
            return run

        def run_all(rays):
            ans = scene.list_intersections(o3d.core.Tensor(rays))
            ray_ids = ans["ray_ids"].numpy().astype(np.int64)
            prim = ans["primitive_ids"].numpy().astype(np.int64)
            t = ans["t_hit"].numpy()
            uv = ans["primitive_uvs"].numpy()
            front = np.einsum("ij,ij->i", normals[prim], rays[ray_ids, 3:]) < 0
            ray_ids, prim, t, uv = ray_ids[front], prim[front], t[front], uv[front]
            order = np.lexsort((t, ray_ids))
            first = order[np.unique(ray_ids[order], return_index=True)[1]]
            face = np.full(len(rays), -1, dtype=np.int64)
            buv = np.zeros((len(rays), 2), dtype=np.float32)
            face[ray_ids[first]] = prim[first]
            buv[ray_ids[first]] = uv[first]
            return face, _bary_from_v12(buv)
        return run_all

    if strategy == "embreex-recast":
        from embreex import rtcore_scene
        from embreex.mesh_construction import TriangleMesh
        scene = rtcore_scene.EmbreeScene()
        TriangleMesh(scene, vertices, faces.astype(np.int32))

        def emb_cast(o, d):
            ans = scene.run(np.ascontiguousarray(o), np.ascontiguousarray(d), output=1)
            return ans["primID"].astype(np.int64), ans["tfar"], ans["u"], ans["v"]

        def run(rays):
            f, uv, _ = _recast(emb_cast, rays, normals)
            return f, _bary_from_v12(uv)
        return run

    if strategy == "warp-loop":
        import warp as wp
        wp.config.quiet = True
        wp.init()
        device = "cpu"
        mesh = wp.Mesh(points=wp.array(vertices, dtype=wp.vec3, device=device),
                       indices=wp.array(faces.astype(np.int32).reshape(-1), dtype=wp.int32,
                                        device=device))

        @wp.kernel
        def culled(mesh_id: wp.uint64, origins: wp.array(dtype=wp.vec3),
                   dirs: wp.array(dtype=wp.vec3), face: wp.array(dtype=wp.int32),
                   bary: wp.array(dtype=wp.vec3)):
            i = wp.tid()
            o = origins[i]
            d = dirs[i]
            face[i] = -1
            k = int(0)
            while k < 32:
                q = wp.mesh_query_ray(mesh_id, o, d, 1.0e6)
                if not q.result:
                    break
                if wp.dot(q.normal, d) < 0.0:
                    face[i] = q.face
                    bary[i] = wp.vec3(q.u, q.v, 1.0 - q.u - q.v)
                    break
                o = o + d * (q.t + 1.0e-5)
                k += 1

        def run(rays):
            n = len(rays)
            origins = wp.array(np.ascontiguousarray(rays[:, :3]), dtype=wp.vec3, device=device)
            dirs = wp.array(np.ascontiguousarray(rays[:, 3:]), dtype=wp.vec3, device=device)
            face = wp.empty(n, dtype=wp.int32, device=device)
            bary = wp.zeros(n, dtype=wp.vec3, device=device)
            wp.launch(culled, dim=n, inputs=[mesh.id, origins, dirs, face, bary], device=device)
            wp.synchronize_device(device)
            return face.numpy().astype(np.int64), bary.numpy()  # warp: u, v weight vertices 0, 1
        return run

    raise ValueError(f"unknown strategy {strategy!r}")


def _bary_from_v12(uv: np.ndarray) -> np.ndarray:
    # Open3D's and Embree's (u, v) weight a triangle's second and third vertices.
    return np.stack([1 - uv[:, 0] - uv[:, 1], uv[:, 0], uv[:, 1]], axis=1).astype(np.float32)


def _timed(fn, batches: list[np.ndarray]) -> tuple[list[float], list[float], list]:
    wall, cpu, outs = [], [], []
    for rays in batches:
        w0, c0 = time.perf_counter(), time.process_time()
        outs.append(fn(rays))
        wall.append(time.perf_counter() - w0)
        cpu.append(time.process_time() - c0)
    return wall, cpu, outs


def worker(data_path: Path, strategies: list[str], out_path: Path) -> None:
    data = np.load(data_path)
    vertices, faces, normals = data["vertices"], data["faces"], data["normals"]
    train = [b.reshape(-1, 6) for b in data["train"]]      # each: one iteration's 5 views
    search = [b.reshape(-1, 6) for b in data["search"]]    # each: one round of candidates
    result = {}
    arrays = {}
    for strategy in strategies:
        t0 = time.perf_counter()
        run = _make_caster(strategy, vertices, faces, normals)
        build = time.perf_counter() - t0
        run(train[0][:4096])                                # warm-up (and JIT for warp)
        tw, tc, tout = _timed(run, train)
        sw, sc, sout = _timed(run, search)
        result[strategy] = {"build_s": build, "train_wall_s": tw, "train_cpu_s": tc,
                            "search_wall_s": sw, "search_cpu_s": sc}
        arrays[f"{strategy}/train_face"] = tout[0][0]
        arrays[f"{strategy}/train_bary"] = tout[0][1]
        arrays[f"{strategy}/search_face"] = np.concatenate([o[0] for o in sout])
    np.savez(out_path.with_suffix(".npz"), **arrays)
    out_path.write_text(json.dumps(result))


# ------------------------------------------------------------------------------------------
# orchestrator: the project's environment (lasst importable)


def single_sided_room(target_vertices: int, seed: int):
    """make_room with walls and floor reduced to the faces that look into the room, about
    `target_vertices` vertices after the cut."""
    from lasst.testing.synthetic import make_room
    scene = make_room(seed=seed, target_vertices=target_vertices)
    kept = len(_cut(scene)[0])
    scene = make_room(seed=seed, target_vertices=int(target_vertices * target_vertices / kept))
    return _cut(scene)


def _cut(scene):
    v, f, lab = scene.vertices, scene.faces, scene.labels
    tri = v[f]
    normal = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    centroid = tri.mean(axis=1)
    centre = np.array([(v[:, 0].min() + v[:, 0].max()) / 2, (v[:, 1].min() + v[:, 1].max()) / 2,
                       1.3])
    face_label = lab[f[:, 0]]
    inward = np.einsum("ij,ij->i", normal, centre - centroid) > 0
    keep = np.ones(len(f), dtype=bool)
    keep[face_label == 1] = inward[face_label == 1]                 # walls
    keep[face_label == 2] = normal[face_label == 2, 2] > 0          # floor: its top only
    scene_faces = f[keep]
    used = np.unique(scene_faces)
    remap = np.full(len(v), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    return v[used], remap[scene_faces], lab[used]


def make_inputs(args, workdir: Path) -> tuple[Path, dict]:
    from lasst.pipeline import normalize_vertices
    from lasst.render import RenderContext, face_labels, look_at_rays
    from lasst.settings import StylizeSettings
    from lasst.views import lasst_cameras, search_lasst_views
    import torch

    vertices, faces, labels = single_sided_room(args.vertices, args.seed)
    unit, _, _ = normalize_vertices(vertices)
    unit32 = unit.astype(np.float32)
    tri = unit32[faces]
    normals = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0]).astype(np.float32)
    settings = StylizeSettings()
    rng = np.random.default_rng(args.seed)
    target = np.zeros(3)

    def batch(n, size):
        elev = rng.uniform(0, math.pi / 2, n)
        azim = rng.uniform(0, 2 * math.pi, n)
        cams = lasst_cameras(elev, azim, np.ones(n), target, settings.fov, size)
        return look_at_rays(cams)

    train = np.stack([batch(settings.n_views, settings.image_size) for _ in range(args.repeats)])
    search = np.stack([batch(settings.search_candidates, settings.search_image_size)
                       for _ in range(args.search_repeats)])
    data = workdir / "rays.npz"
    np.savez(data, vertices=unit32, faces=faces.astype(np.int64), normals=normals,
             train=train, search=search)

    # How many candidate views lasst's search renders per category (today's renderer).
    ctx = RenderContext(unit, faces)
    flab = face_labels(faces, labels)
    counts = {}
    from lasst.categories import NYU40
    for lab in sorted(set(labels.tolist())):
        name = NYU40[lab].name
        try:
            s = search_lasst_views(ctx, torch.from_numpy(flab == lab), settings,
                                   np.random.default_rng([args.seed, lab]), target)
            counts[str(name)] = {"candidates": s.candidates, "views": len(s.views)}
        except ValueError as exc:
            counts[str(name)] = {"candidates": settings.search_candidates
                                 * settings.search_rounds, "views": 0, "error": str(exc)}
    room = {"vertices": int(len(unit)), "faces": int(len(faces)),
            "views_per_iteration": settings.n_views, "image_size": settings.image_size,
            "search_candidates_per_round": settings.search_candidates,
            "search_image_size": settings.search_image_size, "search": counts}
    return data, room


# The candidates' environments must not see the checkout (PYTHONPATH) or anything else.
CLEAN_ENV = {k: v for k, v in os.environ.items() if k != "PYTHONPATH"}


def du_bytes(path: Path) -> int:
    out = subprocess.run(["du", "-sb", str(path)], capture_output=True, text=True, check=True)
    return int(out.stdout.split()[0])


def site_packages(venv: Path) -> Path:
    return next(venv.glob("lib/python*/site-packages"))


def install(venv: Path, requirements: list[str]) -> dict:
    subprocess.run([sys.executable, "-m", "venv", str(venv)], check=True)
    py = venv / "bin" / "python"
    sp = site_packages(venv)
    base = du_bytes(sp)
    base_pkgs = set(_pip_list(py))
    t0 = time.perf_counter()
    subprocess.run([str(py), "-m", "pip", "install", "--quiet", *requirements], check=True,
                   cwd=venv, env=CLEAN_ENV)
    seconds = time.perf_counter() - t0
    total = du_bytes(sp) - base
    numpy_bytes = sum(du_bytes(p) for p in sp.glob("numpy*") if p.is_dir())
    report = subprocess.run([str(py), str(REPO / "scripts" / "check-shared-libs"), "--python",
                             str(py), "--json", str(venv / "libs.json")],
                            capture_output=True, text=True)
    libs = json.loads((venv / "libs.json").read_text())
    from_system = {k: v for k, v in libs["needed_packages"].items()
                   if k not in {"libc6", "libgcc-s1", "libstdc++6", "zlib1g"}}
    pkgs = {k: v for k, v in _pip_list(py).items() if k not in base_pkgs}
    return {"requirements": requirements, "install_s": round(seconds, 1),
            "size_mb": round(total / 1e6, 1), "size_without_numpy_mb":
            round((total - numpy_bytes) / 1e6, 1), "packages": pkgs,
            "debian_packages": from_system, "ldd_not_found": libs["not_found"],
            "check_rc": report.returncode}


def _pip_list(py: Path) -> dict:
    out = subprocess.run([str(py), "-m", "pip", "list", "--format", "json"], capture_output=True,
                         text=True, check=True)
    return {p["name"].lower(): p["version"] for p in json.loads(out.stdout)}


def machine() -> dict:
    model = ""
    for line in Path("/proc/cpuinfo").read_text().splitlines():
        if line.startswith("model name"):
            model = line.split(":", 1)[1].strip()
            break
    return {"cpu": model, "cores": os.cpu_count(), "python": platform.python_version(),
            "date": time.strftime("%Y-%m-%d")}


def summarise(name: str, strategy: str, t: dict, agree: dict, room: dict) -> dict:
    views = room["views_per_iteration"]
    per_train = statistics.median(t["train_wall_s"])
    per_search_view = statistics.median(t["search_wall_s"]) / room["search_candidates_per_round"]
    search = {cat: round(c["candidates"] * per_search_view, 3) for cat, c in
              room["search"].items()}
    return {"package": name, "strategy": strategy, "build_s": round(t["build_s"], 3),
            "ms_per_iteration_5_views": round(per_train * 1e3, 1),
            "ms_per_224_view": round(per_train / views * 1e3, 2),
            "cpu_ms_per_iteration": round(statistics.median(t["train_cpu_s"]) * 1e3, 1),
            "ms_per_64_view": round(per_search_view * 1e3, 3),
            "cpu_ms_per_64_view": round(statistics.median(t["search_cpu_s"])
                                        / room["search_candidates_per_round"] * 1e3, 3),
            "search_s_per_category": search,
            "search_s_median_category": round(statistics.median(search.values()), 3),
            "search_cpu_s_per_category": {
                cat: round(c["candidates"] * statistics.median(t["search_cpu_s"])
                           / room["search_candidates_per_round"], 3)
                for cat, c in room["search"].items()},
            **agree}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--worker", nargs=3, metavar=("DATA", "STRATEGIES", "OUT"),
                    help=argparse.SUPPRESS)
    ap.add_argument("--vertices", type=int, default=90000)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--repeats", type=int, default=15, help="iterations (5 views each) timed")
    ap.add_argument("--search-repeats", type=int, default=5, help="search rounds timed")
    ap.add_argument("--candidates", default=",".join(CANDIDATES))
    ap.add_argument("--json", type=Path)
    args = ap.parse_args()
    if args.worker:
        data, strategies, out = args.worker
        worker(Path(data), strategies.split(","), Path(out))
        return

    workdir = Path(tempfile.mkdtemp(prefix="lasst-raycast-"))
    try:
        data, room = make_inputs(args, workdir)
        print(f"room: {room['vertices']} vertices, {room['faces']} faces (single-sided walls "
              f"and floor); search candidates per category: "
              f"{ {k: v['candidates'] for k, v in room['search'].items()} }", flush=True)
        installs, timings, arrays = {}, {}, {}
        names = args.candidates.split(",")
        for name in names:
            reqs, _ = CANDIDATES[name]
            print(f"{name}: installing {' '.join(reqs)} in a clean venv", flush=True)
            installs[name] = install(workdir / f"venv-{name}", reqs)
        # Two passes in opposite orders; each strategy keeps its faster pass (a shared machine's
        # load drifts, and this spreads it over the candidates alike).
        for order in (names, names[::-1]):
            for name in order:
                out = workdir / f"{name}.json"
                subprocess.run([str(workdir / f"venv-{name}" / "bin" / "python"), __file__,
                                "--worker", str(data), ",".join(CANDIDATES[name][1]), str(out)],
                               check=True, env=CLEAN_ENV)
                got = json.loads(out.read_text())
                for strategy, t in got.items():
                    old = timings.setdefault(name, {}).get(strategy)
                    if old is None or (statistics.median(t["train_wall_s"])
                                       < statistics.median(old["train_wall_s"])):
                        timings[name][strategy] = t
                with np.load(out.with_suffix(".npz")) as z:
                    arrays.update({f"{name}:{k}": z[k] for k in z.files})
        for name in names:
            shutil.rmtree(workdir / f"venv-{name}")
        # Reference: Open3D's every-hit listing, nearest front-facing hit, in this process.
        with np.load(data) as z:
            reference = _make_caster("open3d-allhits", z["vertices"], z["faces"], z["normals"])
            f0, b0 = reference(z["train"][0].reshape(-1, 6))
            arrays["ref/train_face"], arrays["ref/train_bary"] = f0, b0
            arrays["ref/search_face"] = np.concatenate(
                [reference(b.reshape(-1, 6))[0] for b in z["search"]])
        ref = "ref"
        rows = []
        for name, per in timings.items():
            for strategy, t in per.items():
                key = f"{name}:{strategy}"
                f_ref = arrays[f"{ref}/train_face"]
                f = arrays[f"{key}/train_face"]
                agree = {"same_face_as_reference": round(float((f == f_ref).mean()), 5),
                         "same_search_face": round(float((arrays[f"{key}/search_face"]
                                                          == arrays[f"{ref}/search_face"]).mean()), 5)}
                both = (f == f_ref) & (f >= 0)
                b = arrays[f"{key}/train_bary"]
                agree["max_bary_diff"] = round(float(np.abs(b[both] - arrays[f"{ref}/train_bary"][both])
                                                     .max()) if both.any() else 0.0, 5)
                rows.append(summarise(name, strategy, t, agree, room))
        # What culling changes: the plain first hit (today's renderer) against the culled one.
        import open3d as o3d
        with np.load(data) as z:
            scene = o3d.t.geometry.RaycastingScene()
            scene.add_triangles(o3d.core.Tensor(z["vertices"]),
                                o3d.core.Tensor(z["faces"].astype(np.uint32)))
            first = scene.cast_rays(o3d.core.Tensor(z["train"][0].reshape(-1, 6)))
            prim = first["primitive_ids"].numpy().astype(np.int64)
            prim[prim == o3d.t.geometry.RaycastingScene.INVALID_ID] = -1
        room["pixels_changed_by_culling"] = round(float(
            (prim != arrays[f"{ref}/train_face"]).mean()), 4)
        print(f"culling changes {room['pixels_changed_by_culling']:.1%} of the pixels of the "
              f"first iteration's views", flush=True)
        result = {"machine": machine(), "room": room, "installs": installs, "results": rows}
        for r in rows:
            print(f"{r['package']:<11} {r['strategy']:<15} {r['ms_per_iteration_5_views']:>8.1f} ms "
                  f"/ 5 views 224  cpu {r['cpu_ms_per_iteration']:>8.1f} ms  "
                  f"{r['ms_per_64_view']:>7.3f} ms / 64 view  search median "
                  f"{r['search_s_median_category']:.2f} s  same face {r['same_face_as_reference']}"
                  f"  bary diff {r['max_bary_diff']}", flush=True)
        for name, inst in installs.items():
            print(f"{name:<11} {inst['size_mb']:>7.1f} MB ({inst['size_without_numpy_mb']} MB "
                  f"without numpy), {len(inst['packages'])} packages, Debian: "
                  f"{sorted(inst['debian_packages'])}, not found: {len(inst['ldd_not_found'])}")
        if args.json:
            sys.path.insert(0, str(REPO))
            from lasst.atomic import write_json
            write_json(args.json, result)
    finally:
        shutil.rmtree(workdir, ignore_errors=True)


if __name__ == "__main__":
    main()
