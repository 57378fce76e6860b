"""`lasst study import DIR --server URL`: upload a folder of results made by other methods.

The folder holds ``DIR/<method>/<scene>.<ext>`` (``.ply``, ``.obj``, ``.glb``, ``.gltf``), with
the files each mesh names beside it (an OBJ's MTL and the images the MTL names, a glTF's
buffers and images), and optionally ``DIR/manifest.csv`` with the columns ``scene``,
``method``, ``prompt``, ``file`` (the mesh's path under DIR): a row says a file's prompts and
may name its scene and method otherwise than its path does. A prompt is
``category=text`` (several joined by ``;``) or a JSON object; ``--prompt`` gives the prompts of
files the manifest does not list.

``<scene>`` is matched against the service's scenes by name (as uploaded, or without its
extension), by id, or by content hash (or its first 12 or more characters). Each file is sent
as ``POST /scenes/{id}/results``; the service stores it (201), answers that it holds it already
(200: nothing new is stored, so a second run of the same folder stores nothing), or refuses it
with one sentence (422: another room, a unit scale, ...). One line per file, then a summary.
Through ``lasst.remote.ServiceClient``, like `lasst experiment submit`.
"""
from __future__ import annotations

import csv
import json
import re
import urllib.parse
from dataclasses import dataclass, field
from pathlib import Path

from ..remote import ServiceClient, SubmitError, multipart_body

MESH_SUFFIXES = (".ply", ".obj", ".glb", ".gltf")
MANIFEST = "manifest.csv"
MANIFEST_FIELDS = ("scene", "method", "prompt", "file")
#: The side files one result may carry (the service's ``file1`` .. ``file8``).
MAX_SIDE_FILES = 8


def parse_prompt(text: str) -> dict[str, str]:
    """``{"floor": "wooden floor"}`` from ``floor=wooden floor; wall=brick`` or a JSON object."""
    text = (text or "").strip()
    if text.startswith("{"):
        try:
            value = json.loads(text)
        except ValueError:
            raise ValueError(f"the prompt {text[:60]!r} is not a JSON object") from None
        if not isinstance(value, dict):
            raise ValueError(f"the prompt {text[:60]!r} is not a JSON object")
        return {str(k): str(v) for k, v in value.items()}
    out = {}
    for part in filter(None, (p.strip() for p in text.split(";"))):
        category, sep, prompt = part.partition("=")
        if not sep or not category.strip() or not prompt.strip():
            raise ValueError(f"a prompt is CATEGORY=TEXT (such as floor=wooden floor), got "
                             f"{part[:60]!r}")
        out[category.strip()] = prompt.strip().strip('"')
    return out


def named_files(mesh: Path) -> list[Path]:
    """The files beside ``mesh`` that it names: an OBJ's ``mtllib`` files and the maps they
    name, a glTF's buffers and images (data URIs and files that are not there are skipped: the
    service says what is missing)."""
    names: list[str] = []
    suffix = mesh.suffix.lower()
    if suffix == ".obj":
        for line in mesh.read_text(errors="replace").splitlines():
            if line.startswith("mtllib"):
                names += line.split(None, 1)[1:]
        for mtl in list(names):
            path = mesh.parent / mtl
            if path.is_file():
                for line in path.read_text(errors="replace").splitlines():
                    words = line.split()
                    if words and (words[0].lower().startswith("map_") or words[0] in ("bump",
                                                                                      "disp")):
                        names.append(words[-1])
    elif suffix == ".gltf":
        try:
            doc = json.loads(mesh.read_text())
        except ValueError:
            doc = {}
        for item in [*doc.get("buffers", []), *doc.get("images", [])]:
            uri = item.get("uri") if isinstance(item, dict) else None
            if isinstance(uri, str) and not uri.startswith("data:"):
                names.append(urllib.parse.unquote(uri))
    found = []
    for name in dict.fromkeys(n.strip() for n in names):
        path = mesh.parent / name
        if path.is_file() and path.parent == mesh.parent and path not in found:
            found.append(path)
    return found


@dataclass
class Entry:
    """One mesh of the folder: where it is, what it is said to be."""

    path: Path
    method: str
    scene: str
    prompts: dict[str, str] | None
    problem: str | None = None

    def label(self, root: Path) -> str:
        return self.path.relative_to(root).as_posix() if self.path.is_relative_to(root) else str(
            self.path)


def _read_manifest(root: Path) -> dict[Path, dict[str, str]]:
    path = root / MANIFEST
    if not path.is_file():
        return {}
    with open(path, newline="", encoding="utf-8") as fh:
        reader = csv.DictReader(fh)
        missing = [f for f in MANIFEST_FIELDS if f not in (reader.fieldnames or [])]
        if missing:
            raise ValueError(f"{path} lacks the column(s) {', '.join(missing)}; its columns are "
                             f"{', '.join(MANIFEST_FIELDS)}")
        return {(root / row["file"].strip()).resolve(): row for row in reader if row.get("file")}


def folder_entries(root: Path, default_prompts: dict[str, str] | None) -> list[Entry]:
    """Every result mesh under ``root`` (``<method>/<scene>.<ext>`` and the manifest's files),
    in a stable order."""
    root = Path(root)
    if not root.is_dir():
        raise ValueError(f"{root} is not a directory of results (DIR/<method>/<scene>.<ext>)")
    manifest = _read_manifest(root)
    paths = {p.resolve() for p in root.glob("*/*") if p.is_file()
             and p.suffix.lower() in MESH_SUFFIXES and not p.name.lower().endswith(".labels.ply")}
    paths |= set(manifest)
    entries = []
    for path in sorted(paths, key=lambda p: p.as_posix()):
        row = manifest.get(path, {})
        method = (row.get("method") or "").strip() or path.parent.name
        scene = (row.get("scene") or "").strip() or path.stem
        entry = Entry(path, method, scene, None)
        try:
            entry.prompts = parse_prompt(row["prompt"]) if row.get("prompt") else default_prompts
        except ValueError as exc:
            entry.problem = str(exc)
        if entry.problem is None and not entry.prompts:
            entry.problem = ("no prompt: give --prompt CATEGORY=TEXT or a prompt column in "
                             f"{MANIFEST}")
        if entry.problem is None and not path.is_file():
            entry.problem = f"{MANIFEST} names a file that is not there"
        entries.append(entry)
    return entries


def service_scenes(client: ServiceClient) -> list[dict]:
    scenes, offset = [], 0
    while True:
        _, page = client.request("GET", f"/scenes?limit=500&offset={offset}")
        scenes += page.get("items", [])
        offset += 500
        if offset >= int(page.get("total", 0)):
            return scenes


def match_scene(name: str, scenes: list[dict]) -> tuple[str | None, str | None]:
    """(scene id, None) of the scene ``name`` means, or (None, why not)."""
    key = name.strip()
    low = key.lower()

    def stem(n: str) -> str:
        return re.sub(r"(\.[A-Za-z0-9]{1,5})+$", "", n or "")

    for how in (lambda s: s["id"] == key,
                lambda s: len(low) >= 12 and (s.get("content_hash") or "").startswith(low),
                lambda s: s.get("name") == key,
                lambda s: stem(s.get("name", "")) == stem(key)):
        found = [s for s in scenes if how(s)]
        if len(found) == 1:
            return found[0]["id"], None
        if len(found) > 1:
            return None, (f"{len(found)} scenes on the service match {key!r}; name the file by "
                          "the scene's id or content hash")
    return None, f"no scene on the service is named {key!r} (nor has that id or content hash)"


@dataclass
class ImportOutcome:
    lines: list[str] = field(default_factory=list)
    stored: int = 0
    already: int = 0
    refused: int = 0

    def summary(self) -> str:
        total = self.stored + self.already + self.refused
        return (f"{total} file(s): {self.stored} stored, {self.already} already on the service, "
                f"{self.refused} refused")


def import_results(root: str | Path, url: str, token: str | None,
                   default_prompts: dict[str, str] | None = None, timeout: float = 600,
                   echo=lambda line: None) -> ImportOutcome:
    """Upload every result of the folder; ``echo`` receives each line as it is decided."""
    root = Path(root).resolve()
    entries = folder_entries(root, default_prompts)
    client = ServiceClient(url, token, timeout)
    scenes = service_scenes(client)
    out = ImportOutcome()

    def say(line: str) -> None:
        out.lines.append(line)
        echo(line)

    for entry in entries:
        label = entry.label(root)
        problem = entry.problem
        scene_id = None
        if problem is None:
            scene_id, problem = match_scene(entry.scene, scenes)
        side = named_files(entry.path) if problem is None else []
        if problem is None and len(side) > MAX_SIDE_FILES:
            problem = f"it names {len(side)} files; a result may carry {MAX_SIDE_FILES}"
        if problem is not None:
            out.refused += 1
            say(f"refused  {label}: {problem}")
            continue
        files = {"mesh": entry.path, **{f"file{i}": p for i, p in enumerate(side, start=1)}}
        body, ctype, length = multipart_body(
            {"method": entry.method, "prompts": json.dumps(entry.prompts)}, files)
        try:
            with body:
                code, answer = client.request(
                    "POST", f"/scenes/{scene_id}/results", body,
                    {"Content-Type": ctype, "Content-Length": str(length)})
        except SubmitError as exc:
            if " answered " not in str(exc) or re.search(r" answered (401|403|5\d\d)", str(exc)):
                raise
            out.refused += 1
            say(f"refused  {label}: {str(exc).split(': ', 1)[-1]}")
            continue
        where = f"result {answer.get('id')} of method {entry.method!r}, scene {entry.scene!r}"
        if code == 201:
            out.stored += 1
            say(f"stored   {label}: {where}")
        else:
            out.already += 1
            say(f"already  {label}: {where} (stored before; nothing new)")
    return out


def add_study_parser(sub) -> None:
    """Add `study` with its `import` action to lasst's subparsers."""
    st = sub.add_parser("study", help="bring results of other methods into a study",
                        description="Results made by other methods, as conditions of a study "
                                    "on a lasst service.")
    st_sub = st.add_subparsers(dest="study_command", metavar="ACTION")
    imp = st_sub.add_parser("import", help="upload a folder of results (DIR/<method>/<scene>.<ext>)",
                            description=__doc__.split("\n\n", 1)[1].split("Through ``lasst.remote")[0])
    imp.add_argument("folder", metavar="DIR")
    imp.add_argument("--server", required=True, metavar="URL", help="the service's base URL")
    imp.add_argument("--token", default=None, help="API token (default: $LASST_API_TOKEN)")
    imp.add_argument("--prompt", action="append", default=[], metavar="CATEGORY=TEXT",
                     help="the prompts of files the manifest does not list (repeatable)")
    st.set_defaults(study_parser=st)


def cmd_study(args) -> int:
    import sys

    if args.study_command is None:
        args.study_parser.print_help()
        return 2
    prompts = {}
    for item in args.prompt:
        prompts.update(parse_prompt(item))
    from ..env import read_env

    token = args.token or read_env().api_token
    try:
        outcome = import_results(args.folder, args.server, token, prompts or None,
                                 echo=lambda line: print(line, flush=True))
    except SubmitError as exc:
        print(f"lasst: error: {exc}", file=sys.stderr)
        return 1
    print(outcome.summary())
    return 1 if outcome.refused else 0
