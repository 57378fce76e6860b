"""The `lasst` command line: `stylize`, `submit`, `bench`, `label`, `experiment`, `serve`,
`worker`.

Every `StylizeSettings` field is an option of `stylize` (and `bench`), generated from the
dataclass so `--help` documents all of them; a TOML file (`--config`) can set them too, and
explicit options win over the file.
"""

from __future__ import annotations

import argparse
import dataclasses
import logging
import sys
import time
from pathlib import Path
from typing import Any, get_type_hints

from .env import DEFAULT_CLIP_MODEL, read_env
from .settings import StylizeSettings, coerce_setting

log = logging.getLogger("lasst")

# Options with their own dedicated flags (not generated from the settings).
_DEDICATED = {"forbidden"}


class CliError(Exception):
    """A user-facing error: one line on stderr, exit code 2."""


def _add_settings_options(parser: argparse.ArgumentParser) -> None:
    method = parser.add_argument_group(
        "the method's settings (defaults are the released script's; see docs/method.md)")
    run = parser.add_argument_group("run settings (how this machine executes the run)")
    hints = get_type_hints(StylizeSettings)
    for f in dataclasses.fields(StylizeSettings):
        if f.name in _DEDICATED:
            continue
        group = run if f.metadata.get("run") else method
        flag = "--" + f.name.replace("_", "-")
        default = f.default
        shown = ",".join(f"{v:g}" if isinstance(v, float) else str(v) for v in default) \
            if isinstance(default, tuple) else default
        kwargs: dict[str, Any] = {"dest": f"set_{f.name}", "default": None,
                                  "help": f"{f.metadata.get('help', '')} (default: {shown})"}
        if "choices" in f.metadata:
            kwargs["choices"] = f.metadata["choices"]
            kwargs["metavar"] = "{" + ",".join(f.metadata["choices"]) + "}"
        elif hints[f.name] is bool:
            kwargs["metavar"] = "{true,false}"
        elif isinstance(default, tuple):
            kwargs["metavar"] = "A,B" if len(default) == 2 else "A,B,C"
        else:
            kwargs["metavar"] = type(default).__name__.upper()
        group.add_argument(flag, **kwargs)
    method.add_argument("--forbidden", dest="set_forbidden", default=None, metavar="TEXT,...",
                       help="negative prompts, comma separated; '' for none (default: human face,"
                            " English alphabet, lighting, human)")


def _add_scene_options(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("scene", help="mesh file: PLY or OBJ (for ScanNet, the _vh_clean_2.ply; "
                                      "its .labels.ply beside it is found automatically)")
    parser.add_argument("--labels", help="labels: a .labels.ply, a text file of one integer per "
                                         "vertex, a .npy array, or a SceneNN .xml")
    parser.add_argument("--predicted-labels", metavar="FILE",
                        help="labels predicted by a segmentation network (one integer per vertex);"
                             " used instead of the ground truth and recorded as mask=predicted")
    parser.add_argument("--prompt", action="append", default=[], metavar="CATEGORY=TEXT",
                        help="restyle CATEGORY (NYU40 name, alias or id) as TEXT; repeatable. "
                             "TEXT 'image:PATH' uses a style image")
    parser.add_argument("--style-image", action="append", default=[], metavar="CATEGORY=PATH",
                        help="restyle CATEGORY towards the CLIP embedding of an image")
    parser.add_argument("--clip", default=None, metavar="MODEL",
                        help="CLIP model: Hugging Face hub id or local directory (default: "
                             f"$LASST_CLIP_MODEL, or {DEFAULT_CLIP_MODEL})")
    parser.add_argument("--config", metavar="TOML", help="read settings from a TOML file")
    from .labeling.command import add_scan_options

    add_scan_options(parser)


def build_parser() -> argparse.ArgumentParser:
    from . import __version__

    parser = argparse.ArgumentParser(
        prog="lasst", description="Language-guided semantic style transfer of 3D indoor scenes.")
    parser.add_argument("--version", action="version", version=f"lasst {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")

    st = sub.add_parser("stylize", help="restyle categories of a scanned room",
                        description="Restyle the named categories of a room mesh with CLIP "
                                    "guidance; writes scene.obj, before.png, after.png and "
                                    "report.json to OUT.")
    _add_scene_options(st)
    st.add_argument("-o", "--output", required=True, metavar="OUT", help="output directory")
    st.add_argument("--quiet", action="store_true", help="no progress output")
    st.add_argument("--formats", default="", metavar="glb,ply",
                    help="also write scene.glb / scene.ply (vertex colours, the input's frame)")
    st.add_argument("--bake-texture", action="store_true",
                    help="also write scene_textured.glb: the vertex colours baked into a texture "
                         "(on a new atlas for a scan without UVs; a textured scan's input UVs, "
                         "blurred to its vertex spacing). A textured scan always gets "
                         "styled_texture.glb/.obj, which keep its texture's detail")
    _add_settings_options(st)

    be = sub.add_parser("bench", help="time the reference and fast compute patterns",
                        description="Time N iterations of the released code's compute pattern "
                                    "(reference) and of lasst's default path (fast).")
    _add_scene_options(be)
    be.add_argument("--json", metavar="OUT.json", help="write the measurements as JSON")
    be.add_argument("--modes", default="reference,fast", help="modes to run, comma separated: "
                    "reference, fast, eager (the fast path uncompiled), culling (culled against "
                    "two-sided, interleaved)")
    _add_settings_options(be)

    su = sub.add_parser("submit", help="style a room on a lasst job service",
                        description="Upload the room to a job service (the same upload again is "
                                    "the scene stored before), queue one job with these settings, "
                                    "show its progress and download its outputs (the files "
                                    "`lasst stylize` writes) into OUT. Ctrl-C cancels the job.")
    _add_scene_options(su)
    su.add_argument("-o", "--output", required=True, metavar="OUT", help="output directory")
    su.add_argument("--server", default=None, metavar="URL",
                    help="the service's base URL (default: $LASST_SERVER)")
    su.add_argument("--token", default=None, help="API token (default: $LASST_API_TOKEN)")
    su.add_argument("--dataset", default="other", help="the scene's dataset, as the service "
                    "reports results per dataset (scannet, scenenn, other; default: other)")
    su.add_argument("--name", default=None, help="the scene's name on the service (default: the "
                                                 "mesh's file name)")
    su.add_argument("--quiet", action="store_true", help="no progress bar")
    _add_settings_options(su)

    from .labeling.command import add_label_parser
    from .experiments.cli import add_experiment_parser
    from .experiments.results_import import add_study_parser

    add_label_parser(sub)
    add_experiment_parser(sub)
    add_study_parser(sub)

    # Listed for --help; dispatched before parsing (they have their own options and --help).
    sub.add_parser("serve", help="run the job service with an embedded worker "
                                 "(lasst serve --help)")
    sub.add_parser("worker", help="run a job worker against the configured database and broker "
                                  "(lasst worker --help)")
    return parser


def _parse_pairs(items: list[str], what: str) -> dict[str, str]:
    out: dict[str, str] = {}
    for item in items:
        if "=" not in item:
            raise CliError(f"{what} must look like CATEGORY=TEXT; got {item!r}")
        key, value = item.split("=", 1)
        key = key.strip()
        if not key:
            raise CliError(f"{what} has no category before '=': {item!r}")
        if key in out:
            raise CliError(f"category '{key}' is given more than once")
        out[key] = value
    return out


def settings_from_args(args: argparse.Namespace) -> StylizeSettings:
    overrides: dict[str, Any] = {}
    hints = get_type_hints(StylizeSettings)
    for f in dataclasses.fields(StylizeSettings):
        value = getattr(args, f"set_{f.name}", None)
        if value is not None:
            overrides[f.name] = coerce_setting(f.name, hints[f.name], value)
    if getattr(args, "predicted_labels", None):
        if overrides.get("mask", "predicted") != "predicted":
            raise CliError("--predicted-labels conflicts with --mask " + overrides["mask"])
        overrides["mask"] = "predicted"
    if args.config:
        return StylizeSettings.from_toml(args.config, overrides)
    return StylizeSettings.from_dict(overrides)


def _load_inputs(args: argparse.Namespace):
    """Scene, prompt specs and settings, validated before any model is loaded."""
    from .prompts import resolve_prompts
    from .scene import load_scene

    prompts = _parse_pairs(args.prompt, "--prompt")
    for key, path in _parse_pairs(args.style_image, "--style-image").items():
        if key in prompts:
            raise CliError(f"category '{key}' has both a prompt and a style image")
        prompts[key] = "image:" + path
    if not prompts:
        raise CliError('no prompt given; use e.g. --prompt floor="wooden floor"')
    settings = settings_from_args(args)
    labels = args.predicted_labels or args.labels
    scene = load_scene(args.scene, labels=labels, up=args.up, densify=args.densify)
    specs = resolve_prompts(prompts, scene.categories(), whole_room=settings.mask == "none")
    resolved = [f"'{key}' -> {spec.category.name} ({spec.category.id}), "
                f"{int((scene.labels == spec.category.id).sum())} vertices: {spec.label}"
                for key, spec in zip(prompts, specs)]
    return scene, specs, settings, resolved


def _model_id(args: argparse.Namespace) -> str:
    return args.clip or read_env().clip_model or DEFAULT_CLIP_MODEL


class _Progress:
    """tqdm bar on a terminal, plain log lines (every ~10%) otherwise."""

    def __init__(self, quiet: bool) -> None:
        self.quiet = quiet
        self.tty = sys.stderr.isatty()
        self.bar = None
        self.current = None

    def __call__(self, ev) -> None:
        if self.quiet:
            return
        if getattr(ev, "iteration", 1) == 0:  # a phase starts: one line, no bar step
            if not self.tty or ev.phase in ("exporting", "baking"):
                log.info("%s%s", ev.phase, f" for {ev.category_name}" if ev.category_name else "")
            return
        key = (ev.category_index, ev.category_name)
        if self.tty:
            from tqdm import tqdm

            if key != self.current:
                if self.bar is not None:
                    self.bar.close()
                self.bar = tqdm(total=ev.iterations, file=sys.stderr, unit="it",
                                desc=f"[{ev.category_index + 1}/{ev.category_count}] "
                                     f"{ev.category_name}")
                self.current = key
            self.bar.update(1)
            self.bar.set_postfix(loss=f"{ev.loss:.4f}")
            if ev.iteration == ev.iterations:
                self.bar.close()
                self.bar = None
        else:
            step = max(1, ev.iterations // 10)
            if ev.iteration % step == 0 or ev.iteration == ev.iterations:
                log.info("[%d/%d] %s: iteration %d/%d, loss %.4f", ev.category_index + 1,
                         ev.category_count, ev.category_name, ev.iteration, ev.iterations,
                         ev.loss)


def cmd_stylize(args: argparse.Namespace) -> int:
    from .clip import load_clip
    from .pipeline import run_to_directory
    from .prompts import check_prompt_tokens, guide_counter, load_token_counter

    from .scene.export import check_formats

    formats = check_formats(args.formats)
    scene, specs, settings, resolved = _load_inputs(args)
    out = Path(args.output)
    if out.exists() and not out.is_dir():
        raise CliError(f"output {out} exists and is not a directory")
    model = _model_id(args)
    for warning in scene.warnings:
        log.warning("warning: %s", warning)
    # A prompt CLIP would cut is refused before the model loads where its tokenizer is at hand
    # (else by a lower bound), and exactly once the model is loaded.
    counter = load_token_counter(model)
    check_prompt_tokens(specs, settings, counter)
    start = time.perf_counter()
    clip = load_clip(model, settings.device, settings.precision)
    log.info("loaded CLIP %s on %s (%s) in %.1f s", model, clip.device, clip.precision,
             time.perf_counter() - start)
    if not counter.exact:
        check_prompt_tokens(specs, settings, guide_counter(clip))
    for line in resolved:
        log.info("category %s", line)
    report = run_to_directory(scene, specs, settings, clip, out, progress=_Progress(args.quiet),
                              log=log.info, formats=formats, bake_texture=args.bake_texture)
    for cat in report["categories"]:
        log.info("%s: CLIP score %.4f (before %.4f), %d views, %.1f s + %.1f s", cat["name"],
                 cat["clip_score"], cat["clip_score_before"], cat["views_found"],
                 cat["preprocess_seconds"], cat["optimize_seconds"])
    for cat in report.get("skipped", []):
        log.warning("warning: %s not styled (%d views found, bounds %s): %s", cat["name"],
                    cat["views_found"], "-".join(f"{b:.2f}" for b in cat["ratio_bounds"]),
                    cat["reason"])
    log.info("wrote %s", out)
    return 0


def _changed_settings(settings: StylizeSettings) -> dict[str, Any]:
    """The settings that differ from the defaults (what a job request must name)."""
    default = StylizeSettings()
    return {f.name: getattr(settings, f.name) for f in dataclasses.fields(StylizeSettings)
            if getattr(settings, f.name) != getattr(default, f.name)}


def _labels_to_send(args: argparse.Namespace) -> Path | None:
    """The label file the service needs beside the mesh: the one given, or the ScanNet-style
    ``.labels.ply`` that `lasst stylize` finds beside it."""
    if args.labels:
        return Path(args.labels)
    mesh = Path(args.scene)
    beside = mesh.with_name(mesh.stem + ".labels.ply")
    return beside if mesh.suffix.lower() == ".ply" and beside.is_file() else None


def cmd_submit(args: argparse.Namespace) -> int:
    from .remote import ServiceClient, SubmitError, submit_job

    from .env import read_env

    env = read_env()
    url = args.server or env.server
    if not url:
        raise CliError("no server given: pass --server URL or set LASST_SERVER")
    if Path(args.scene).is_dir():
        raise CliError(f"{args.scene} is a directory; name the mesh file itself")
    # The checks `lasst stylize` makes, before anything is sent.
    _, specs, settings, resolved = _load_inputs(args)
    from .prompts import check_prompt_tokens, estimated_counter

    check_prompt_tokens(specs, settings, estimated_counter())
    for line in resolved:
        log.info("category %s", line)
    prompts = _parse_pairs(args.prompt, "--prompt")
    if args.style_image:
        raise CliError("--style-image needs the image on the server; `lasst submit` sends text "
                       "prompts only")
    mesh = Path(args.scene)
    scene = {"name": args.name or mesh.name, "dataset": args.dataset, "mesh": mesh,
             "labels": _labels_to_send(args),
             "predicted": Path(args.predicted_labels) if args.predicted_labels else None}
    client = ServiceClient(url, args.token or env.api_token)
    try:
        job = submit_job(client, scene, prompts, _changed_settings(settings), Path(args.output),
                         quiet=args.quiet, log=log.info)
    except SubmitError as exc:
        print(f"lasst: error: {exc}", file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        return 130
    log.info("job %s succeeded: CLIP score %s; wrote %s", job["id"], job.get("clip_score"),
             args.output)
    return 0


def cmd_bench(args: argparse.Namespace) -> int:
    from .bench import run_bench

    scene, specs, settings, _ = _load_inputs(args)
    return run_bench(scene, specs, settings, _model_id(args), args.json,
                     [m.strip() for m in args.modes.split(",") if m.strip()])


#: Entry-point group of the commands another package provides (the job service registers
#: `serve` and `worker` in its pyproject.toml); each is `main(argv) -> int` with its own options.
COMMAND_GROUP = "lasst.commands"
#: Those commands, with the extra that installs their package.
SERVICE_COMMANDS = {"serve": "server", "worker": "server"}


def _service_command(command: str, rest: list[str]) -> int:
    """Run a command registered under COMMAND_GROUP; lasst itself never imports the service."""
    from importlib.metadata import entry_points

    hint = f"pip install 'lasst[{SERVICE_COMMANDS[command]}]'"
    found = [ep for ep in entry_points(group=COMMAND_GROUP) if ep.name == command]
    if not found:
        print(f"lasst: error: '{command}' is part of the job service, which is not installed "
              f"({hint})", file=sys.stderr)
        return 2
    try:
        fn = found[0].load()
    except ImportError as exc:
        print(f"lasst: error: '{command}' needs the job service's packages ({hint}): {exc}",
              file=sys.stderr)
        return 2
    return int(fn(rest) or 0)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if argv and argv[0] in SERVICE_COMMANDS:
        return _service_command(argv[0], argv[1:])
    logging.basicConfig(level=logging.INFO, format="%(message)s", stream=sys.stderr)
    parser = build_parser()
    args = parser.parse_args(argv)
    if args.command is None:
        parser.print_help()
        return 2
    from .clip import ModelUnavailableError
    from .pipeline import Cancelled

    try:
        if getattr(args, "quiet", False):
            log.setLevel(logging.WARNING)
        if args.command == "label":
            from .labeling.command import cmd_label

            return cmd_label(args)
        if args.command == "experiment":
            from .experiments.cli import cmd_experiment

            return cmd_experiment(args)
        if args.command == "submit":
            return cmd_submit(args)
        if args.command == "study":
            from .experiments.results_import import cmd_study

            return cmd_study(args)
        return cmd_stylize(args) if args.command == "stylize" else cmd_bench(args)
    except (CliError, ValueError, ModelUnavailableError) as exc:
        print(f"lasst: error: {exc}", file=sys.stderr)
        return 2
    except Cancelled as exc:
        print(f"lasst: {exc}", file=sys.stderr)
        return 130
    except KeyboardInterrupt:
        print("lasst: interrupted; no output written", file=sys.stderr)
        return 130


if __name__ == "__main__":
    sys.exit(main())
