"""`lasst` is a library first: its modules import without any web or queue package."""

import subprocess
import sys

WEB_OR_QUEUE = ("fastapi", "starlette", "sqlalchemy", "celery", "kombu", "alembic", "uvicorn",
                "jinja2", "server", "worker", "study_app")


def test_library_imports_no_service_package():
    code = (
        "import sys\n"
        "import lasst, lasst.scene, lasst.categories, lasst.settings, lasst.render, lasst.views,"
        " lasst.vcdn, lasst.losses, lasst.clip, lasst.pipeline, lasst.testing.synthetic, lasst.testing,"
        " lasst.cli, lasst.bench, lasst.prompts, lasst.report, lasst.gravity,"
        " lasst.testing.synthetic_scans, lasst.testing.synthetic_layouts, lasst.scene.textured, lasst.scene.export,"
        " lasst.labeling, lasst.labeling.command, lasst.labeling.objects,"
        " lasst.labeling.segmenter, lasst.labeling.structure,"
        " lasst.experiments, lasst.experiments.cli, lasst.experiments.local,"
        " lasst.experiments.client, lasst.experiments.plots\n"
        f"bad = [m for m in sys.modules if m.split('.')[0] in {WEB_OR_QUEUE!r}]\n"
        "print(','.join(sorted(bad)))\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.strip() == "", f"lasst imported service packages: {proc.stdout}"


def _module_graph():
    """lasst's modules and, for each, the lasst modules it imports anywhere in its source:
    at the top, inside functions and under TYPE_CHECKING alike, plus the modules the package
    loads its public names from."""
    import ast
    from pathlib import Path

    import lasst

    root = Path(lasst.__file__).parent
    files = {}
    for path in root.rglob("*.py"):
        parts = ["lasst", *path.relative_to(root).with_suffix("").parts]
        if parts[-1] == "__init__":
            parts.pop()
        files[".".join(parts)] = path
    graph = {}
    for mod, path in files.items():
        package = mod.split(".") if path.name == "__init__.py" else mod.split(".")[:-1]
        deps = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                deps.update(a.name for a in node.names if a.name in files)
            elif isinstance(node, ast.ImportFrom):
                base = (package[:len(package) - node.level + 1] if node.level else [])
                name = ".".join(base + ([node.module] if node.module else []))
                for cand in [name, *(f"{name}.{a.name}" for a in node.names)]:
                    if cand in files:
                        deps.add(cand)
        deps.discard(mod)
        graph[mod] = deps
    graph["lasst"] |= set(lasst._PUBLIC.values())
    return graph


def test_no_module_imports_one_that_imports_it_back():
    graph = _module_graph()
    assert "lasst.result" in graph["lasst.outputs"]          # the graph sees real imports

    def reaches(start, goal):
        seen, todo = set(), [start]
        while todo:
            mod = todo.pop()
            for dep in graph[mod]:
                if dep == goal:
                    return True
                if dep not in seen:
                    seen.add(dep)
                    todo.append(dep)
        return False

    # an import a -> b closes a circle when b leads back to a
    circles = sorted(f"{a} -> {b}" for a in graph for b in graph[a] if reaches(b, a))
    assert circles == []


def test_package_names_the_public_api_and_stays_cheap():
    code = (
        "import sys, lasst\n"
        "heavy = [m for m in ('torch', 'transformers', 'kornia') if m in sys.modules]\n"
        "from lasst.pipeline import stylize, run_to_directory, OUTPUT_FILES\n"
        "from lasst.scene import load_scene\n"
        "from lasst.testing import save_tiny_clip\n"
        "ok = (lasst.stylize is stylize and lasst.run_to_directory is run_to_directory"
        " and lasst.OUTPUT_FILES is OUTPUT_FILES and lasst.load_scene is load_scene"
        " and lasst.save_tiny_clip is save_tiny_clip)\n"
        "names = [n for n in lasst.__all__ if n != '__version__']\n"
        "missing = [n for n in names if getattr(lasst, n, None) is None]\n"
        "print(heavy, ok, missing, len(names))\n"
    )
    proc = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True,
                          timeout=120)
    assert proc.returncode == 0, proc.stderr
    assert proc.stdout.split() == ["[]", "True", "[]", "27"], proc.stdout


def test_package_exports_every_name_of_the_documented_api():
    import re
    from pathlib import Path

    import lasst

    doc = (Path(__file__).resolve().parents[2] / "docs" / "architecture.md").read_text()
    block = doc.split("## `lasst` public API", 1)[1].split("```python", 1)[1].split("```", 1)[0]
    documented = {}
    for module, grouped, line in re.findall(r"from (lasst[\w.]*) import (?:\(([^)]*)\)|([^#\n]*))",
                                            block):
        for name in re.findall(r"\w+", grouped or line):
            documented[name] = module
    assert len(documented) >= 20
    assert {n: lasst._PUBLIC.get(n) for n in documented} == documented
