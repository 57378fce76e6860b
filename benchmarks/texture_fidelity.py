"""Residual transfer on the real textured phone scan (../shared/scans/phonescan_washroom, an
8192² atlas): labels from `lasst label --up y`, `lasst stylize --prompt floor=...` with a tiny
CLIP-shaped model (the figures concern the texture, not the style), then: texels changed off
the floor's faces, and the floor's Laplacian variance in the output against the input and
against what baking the vertex colours gives (the barycentric, linear-light blend of the
floor's vertex colours at each texel, which --bake-texture writes).

    python benchmarks/texture_fidelity.py WORKDIR [--json out.json]
"""
import json, sys, time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from lasst.cli import main
from lasst.testing import save_tiny_clip
D = Path(sys.argv[1]); D.mkdir(parents=True, exist_ok=True)
SCAN = str(ROOT.parent / "shared" / "scans" / "phonescan_washroom" / "textured_output.obj")
t = time.time()
clip = save_tiny_clip(D / "clip")
if not (D / "labels.txt").exists():
    if main(["label", SCAN, "-o", str(D / "labels.txt"), "--up", "y"]) != 0:
        raise SystemExit("lasst label failed")
print("labelled", time.time() - t, flush=True)
labels = np.loadtxt(D / "labels.txt", dtype=np.int64)
print("floor vertices", int((labels == 2).sum()), "of", len(labels), flush=True)
out = D / "out"
if not (out / "report.json").exists():
    if main(["stylize", SCAN, "--labels", str(D / "labels.txt"), "--up", "y", "--prompt",
                 "floor=a wooden floor", "--clip", str(clip), "--iterations", "2", "--image-size",
                 "64", "--device", "cpu", "--lr", "0.003", "--quiet", "-o", str(out)]) != 0:
        raise SystemExit("lasst stylize failed")
print("stylised", time.time() - t, flush=True)
from PIL import Image
Image.MAX_IMAGE_PIXELS = None
from lasst.scene import load_scene
from lasst.scene.obj import read_obj
from lasst.scene.texel import uv_texel_hits, high_frequency_energy, add_change
from lasst.scene.textured import srgb_to_linear, linear_to_srgb
scene = load_scene(SCAN, labels=D / "labels.txt", up="y")
img = scene.texture.image
got = np.asarray(Image.open(out / "styled_texture.png").convert("RGB"))
after = np.asarray(read_obj(out / "scene.obj")[2], dtype=np.float64)
h, w = img.shape[:2]
floor_v = labels == 2
floor_f = floor_v[scene.faces].any(axis=1)
fh = uv_texel_hits(scene.texture.uv, scene.faces, (h, w), floor_f)
oh = uv_texel_hits(scene.texture.uv, scene.faces, (h, w), ~floor_f)
on_floor = np.zeros((h, w), bool); on_floor[fh.rows, fh.cols] = True
on_other = np.zeros((h, w), bool); on_other[oh.rows, oh.cols] = True
only_other = on_other & ~on_floor
diff = (got != img).any(axis=2)
res = {"atlas": [h, w], "floor_texels": int(on_floor.sum()), "changed_texels": int(diff.sum()),
       "changed_on_other_faces_only": int((diff & only_other).sum()),
       "changed_off_floor_faces_and_gutter": int((diff & ~on_floor & on_other).sum())}
# the bake: each floor texel the barycentric, linear-light blend of its face's vertex colours
tri = scene.faces[fh.face]
baked_vals = linear_to_srgb(np.einsum("kj,kjc->kc", fh.bary, srgb_to_linear(after)[tri]))
baked = img.copy(); baked[fh.rows, fh.cols] = np.round(baked_vals * 255).astype(np.uint8)
e_in = high_frequency_energy(img, on_floor & ~on_other)
res["hf_input"] = e_in
res["hf_residual_ratio"] = high_frequency_energy(got, on_floor & ~on_other) / e_in
res["hf_bake_ratio"] = high_frequency_energy(baked, on_floor & ~on_other) / e_in
res["floor_mean_in"] = img[on_floor].mean(0).tolist(); res["floor_mean_out"] = got[on_floor].mean(0).tolist()
res["seconds"] = time.time() - t
print(json.dumps(res), flush=True)
if "--json" in sys.argv:
    Path(sys.argv[sys.argv.index("--json") + 1]).write_text(json.dumps(res, indent=1))
