"""`lasst label SCENE -o labels.txt`: labels for an unlabelled room, from the command line."""

from __future__ import annotations

import argparse
import logging

log = logging.getLogger("lasst")


def add_scan_options(parser: argparse.ArgumentParser) -> None:
    """How a scan is loaded: its up axis and the optional densification."""
    parser.add_argument("--up", default=None, metavar="AXIS",
                        help="the file's up axis: auto, x, y, z, -y, ... (default: as the layout "
                             "says: z for dataset layouts, glTF's y, detected for other scans)")
    parser.add_argument("--densify", type=float, default=None, metavar="MAX_EDGE",
                        help="textured scans: split faces until no edge is longer than MAX_EDGE "
                             "(file units) and sample the texture at the new vertices")


def add_label_parser(sub) -> argparse.ArgumentParser:
    """The `label` sub-command's parser (added to `lasst`'s sub-parsers)."""
    from lasst.env import DEFAULT_SEGMENTER_MODEL

    la = sub.add_parser(
        "label", help="predict labels for an unlabelled room",
        description="Label floor, walls and ceiling from geometry, and the --find categories by "
                    "text-prompted segmentation of rendered views; writes one NYU40 id per "
                    "vertex (the --labels format of stylize) and LABELS.json describing how.")
    la.add_argument("scene", help="mesh: GLB/glTF, OBJ (+MTL), PLY")
    la.add_argument("-o", "--output", required=True, metavar="LABELS.txt",
                    help="label file to write (its sidecar goes to LABELS.txt.json, the "
                         "per-vertex confidence to LABELS.txt.confidence.txt)")
    la.add_argument("--find", nargs="+", default=[], metavar="CATEGORY",
                    help="categories to find: NYU40 names or free text (e.g. sofa table lamp)")
    la.add_argument("--segmenter", default=None, metavar="MODEL",
                    help=f"CLIPSeg model: hub id or local directory (default: "
                         f"{DEFAULT_SEGMENTER_MODEL}, or $LASST_SEGMENTER_MODEL)")
    la.add_argument("--views", type=int, default=24, help="views rendered for --find (default 24)")
    la.add_argument("--min-confidence", type=float, default=None,
                    help="below this confidence a vertex stays unlabelled, floor, walls and "
                         "ceiling as well as --find objects (default: 0.5 for objects, every "
                         "structure label kept); LABELS.txt.confidence.txt holds each vertex's")
    la.add_argument("--device", default="auto", help="torch device for the segmenter")
    add_scan_options(la)
    return la


def cmd_label(args: argparse.Namespace) -> int:
    import os

    from lasst.labeling import confidence_path, label_scene, write_label_file
    from lasst.labeling.objects import resolve_find_terms
    from lasst.env import DEFAULT_SEGMENTER_MODEL, read_env
    from lasst.labeling.segmenter import load_segmenter
    from lasst.scene import load_scene

    if args.min_confidence is not None and not 0.0 <= args.min_confidence <= 1.0:
        raise ValueError(f"--min-confidence must lie in [0, 1], got {args.min_confidence}")
    if args.views < 1:
        raise ValueError(f"--views must be at least 1, got {args.views}")
    targets = resolve_find_terms(args.find) if args.find else []
    segmenter = None
    if targets:  # before the scene: a missing segmenter fails at once, not after the loading
        model = args.segmenter or read_env().segmenter_model or DEFAULT_SEGMENTER_MODEL
        segmenter = load_segmenter(model, args.device)
    scene = load_scene(args.scene, up=args.up, densify=args.densify)
    for t in targets:
        log.info("find '%s' -> %s (%d)", t.text, t.category.name, t.category.id)
    result = label_scene(scene, args.find, segmenter, views=args.views,
                         min_confidence=args.min_confidence,
                         load_options={"up": args.up, "densify": args.densify})
    structure = result.provenance["structure"]
    log.info("up axis %s (%s), floor at %.4g%s, %d walls", structure["up_axis"],
             structure["up_how"], structure["floor_height"],
             "" if structure["ceiling_height"] is None
             else f", ceiling at {structure['ceiling_height']:.4g}", structure["walls"])
    labels_path, side = write_label_file(args.output, result)
    log.info("wrote %s, %s and %s", labels_path, side, confidence_path(labels_path))
    return 0
