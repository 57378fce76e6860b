"""One concept, one definition, checked on the source of every package: the terminal statuses
of a job (``server.core.models.TERMINAL_STATUSES``), the files a run writes
(``lasst.output_files``), and the ``LASST_*`` variables (read only by the settings modules)."""
from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("lasst", "server", "worker", "study_app")
TERMINAL = {"succeeded", "failed", "cancelled"}


def sources() -> dict[str, str]:
    return {str(p.relative_to(REPO)): p.read_text(encoding="utf-8")
            for top in PACKAGES for p in sorted((REPO / top).rglob("*.py"))}


def terminal_lists(files: dict[str, str]) -> list[str]:
    """Where a tuple, list or set of exactly the terminal statuses is written out."""
    found = []
    for path, text in files.items():
        for node in ast.walk(ast.parse(text)):
            if isinstance(node, (ast.Tuple, ast.List, ast.Set)) and node.elts and all(
                    isinstance(e, ast.Constant) and isinstance(e.value, str) for e in node.elts):
                if {e.value for e in node.elts} == TERMINAL:
                    found.append(f"{path}:{node.lineno}")
    return found


def output_file_names(files: dict[str, str], names: set[str]) -> list[str]:
    """Where one of the run's file names is typed as a string of its own."""
    return [f"{path}:{node.lineno} {node.value!r}" for path, text in files.items()
            for node in ast.walk(ast.parse(text))
            if isinstance(node, ast.Constant) and node.value in names]


def lasst_variable_reads(files: dict[str, str]) -> list[str]:
    """Where a ``LASST_*`` variable is read from the environment: ``os.environ[...]``,
    ``os.environ.get(...)``, ``os.getenv(...)``, ``setdefault``. Setting one for a child process
    (``os.environ[...] = ...``) is not a read."""
    found = []
    for path, text in files.items():
        for node in ast.walk(ast.parse(text)):
            key = None
            if (isinstance(node, ast.Subscript) and _is_environ(node.value)
                    and not isinstance(node.ctx, ast.Store)):
                key = node.slice
            elif isinstance(node, ast.Call) and node.args and (
                    (isinstance(node.func, ast.Attribute) and _is_environ(node.func.value))
                    or _dotted(node.func) in ("os.getenv", "getenv")):
                key = node.args[0]
            if (isinstance(key, ast.Constant) and isinstance(key.value, str)
                    and key.value.startswith("LASST_")):
                found.append(f"{path}:{node.lineno} {key.value}")
    return found


def _dotted(node: ast.AST) -> str:
    if isinstance(node, ast.Name):
        return node.id
    if isinstance(node, ast.Attribute):
        return f"{_dotted(node.value)}.{node.attr}"
    return ""


def _is_environ(node: ast.AST) -> bool:
    return _dotted(node) in ("os.environ", "environ")


def test_the_terminal_statuses_are_defined_once():
    found = terminal_lists(sources())
    assert found == ["server/core/models.py:" + found[0].split(":")[1]], found
    assert terminal_lists({"a.py": "x = ('failed', 'cancelled', 'succeeded')\n"}) == ["a.py:1"]
    assert terminal_lists({"a.py": "x = ('queued', 'failed', 'cancelled', 'succeeded')\n"}) == []


def test_the_output_files_are_named_once():
    from lasst.output_files import MESH_FORMATS, OUTPUT_FILES

    names = set(OUTPUT_FILES) | set(MESH_FORMATS.values())
    found = output_file_names(sources(), names)
    where = {f.split(":")[0] for f in found}
    assert where == {"lasst/output_files.py", "lasst/report.py"}, found
    assert output_file_names({"a.py": "f = d / 'before.png'\n"}, names) == ["a.py:1 'before.png'"]


def test_the_default_clip_model_is_typed_once():
    from lasst.env import DEFAULT_CLIP_MODEL

    found = output_file_names(sources(), {DEFAULT_CLIP_MODEL})
    assert [f.split(":")[0] for f in found] == ["lasst/env.py"], found


def test_only_the_settings_modules_read_lasst_variables():
    allowed = {"server/core/settings.py", "lasst/env.py"}
    found = [f for f in lasst_variable_reads(sources()) if f.split(":")[0] not in allowed]
    assert not found, "LASST_* read outside the settings modules:\n" + "\n".join(found)
    seen = lasst_variable_reads({
        "a.py": "import os\nos.environ['LASST_A']\nos.environ.get('LASST_B')\nos.getenv('LASST_C')\n"
                "os.environ.setdefault('LASST_D', '1')\nos.environ.get('HOME')\n"
                "os.environ['LASST_E'] = 'x'\n"})
    assert [s.split(" ")[1] for s in seen] == ["LASST_A", "LASST_B", "LASST_C", "LASST_D"]
