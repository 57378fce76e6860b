"""Imports only go downwards, for every package of the repository, and no module imports itself
back through others.

    lasst                      the library: no web, database or queue code
      ^
    server.core                settings, db, models, storage, errors, auth, the queue's contract,
      ^                        the job lifecycle: what every room shares
    rooms                      server.health, server.scenes, server.jobs, server.experiments,
      ^                        worker, study_app: each imports lasst and server.core, and another
      |                        room only along a declared edge (ROOM_EDGES)
    front ends                 server.webapp: pages over several rooms' services (the same
      ^                        functions their JSON routes call)
    server.app, server.cli     the composition root: builds the app, runs the commands

Checked on the source (every ``import`` statement, inside functions too, relative ones resolved,
and ``import_module("...")`` with a literal name), so a lazy upward import fails as well; and the
graph of modules has no cycle (of any length, inside a package too).
"""
from __future__ import annotations

import ast
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
PACKAGES = ("lasst", "server", "worker", "study_app")

#: (layer, its units); a unit is a module prefix. A unit may import its own modules and any unit
#: of a lower layer, nothing else.
LAYERS: tuple[tuple[str, tuple[str, ...]], ...] = (
    ("library", ("lasst",)),
    ("server core", ("server.core",)),
    ("rooms", ("server.health", "server.scenes", "server.jobs", "server.experiments",
               "server.results", "worker", "study_app")),
    ("front ends", ("server.webapp",)),
    ("composition root", ("server.app", "server.cli", "server")),
)
UNITS = {unit: rank for rank, (_, units) in enumerate(LAYERS) for unit in units}
#: The room -> room imports that are allowed, each with why; every other import between two
#: rooms is sideways. The graph of these edges has no cycle (checked below).
ROOM_EDGES: dict[tuple[str, str], str] = {
    ("study_app", "server.experiments"): "a study made from an experiment pairs its cells "
                                         "(server.experiments.cells)",
    ("study_app", "server.results"): "a study over methods shows results made elsewhere "
                                     "(server.results.methods, server.results.participant)",
    ("server.results", "server.scenes"): "an uploaded result arrives as a scene's upload does "
                                         "(server.scenes.uploads)",
}
#: Units that are one module, not a prefix: the bare ``server`` package (its ``__init__``).
SINGLE_MODULES = {"server"}


def unit_of(module: str) -> str | None:
    """The unit a module belongs to: its longest matching prefix."""
    best = None
    for unit in UNITS:
        inside = module == unit or (unit not in SINGLE_MODULES and module.startswith(unit + "."))
        if inside and (best is None or len(unit) > len(best)):
            best = unit
    return best


def imported_modules(module: str, source: str, is_package: bool = False) -> list[tuple[int, str]]:
    """(line, module) of every import of one of the repository's packages in ``source``."""
    package = module if is_package else module.rpartition(".")[0]
    found = []
    for node in ast.walk(ast.parse(source)):
        targets: list[str] = []
        if isinstance(node, ast.Import):
            targets = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ""
            if node.level:
                parts = package.split(".")
                parent = ".".join(parts[: len(parts) - node.level + 1])
                base = f"{parent}.{base}" if base else parent
            targets = [f"{base}.{alias.name}" for alias in node.names]
        elif (isinstance(node, ast.Call) and getattr(node.func, "attr", getattr(node.func, "id", None))
              == "import_module" and node.args and isinstance(node.args[0], ast.Constant)
              and isinstance(node.args[0].value, str)):
            targets = [node.args[0].value]
        found += [(node.lineno, t) for t in targets if t.split(".")[0] in PACKAGES]
    return found


def violations(sources: dict[str, str], packages: frozenset[str] = frozenset()) -> list[str]:
    """Every import in ``sources`` ({module name: source}) that does not go downwards."""
    out = []
    for module, source in sorted(sources.items()):
        unit = unit_of(module)
        if unit is None:
            out.append(f"{module}: belongs to no layer; add its package to LAYERS")
            continue
        for line, target in imported_modules(module, source, module in packages):
            target_unit = unit_of(target)
            if target_unit is None:
                out.append(f"{module}:{line} imports {target}, which belongs to no layer")
            elif (target_unit != unit and UNITS[target_unit] >= UNITS[unit]
                  and (unit, target_unit) not in ROOM_EDGES):
                way = "sideways" if UNITS[target_unit] == UNITS[unit] else "upwards"
                out.append(f"{module}:{line} imports {target} ({way}: {unit} -> {target_unit})")
    return out


def module_graph(sources: dict[str, str], packages: frozenset[str] = frozenset()
                 ) -> dict[str, set[str]]:
    """module -> the repository's modules it imports (``from a.b import c`` is ``a.b.c`` when
    that is a module, else ``a.b``; a package's ``__init__`` is the package's name)."""
    graph: dict[str, set[str]] = {m: set() for m in sources}
    for module, source in sources.items():
        for _, target in imported_modules(module, source, module in packages):
            while target and target not in sources:
                target = target.rpartition(".")[0]
            if target and target != module:
                graph[module].add(target)
    return graph


def cycles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected groups of more than one module (Tarjan), each sorted."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph.get(v, ())):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            group = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                group.append(w)
                if w == v:
                    break
            if len(group) > 1:
                found.append(sorted(group))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def repository_sources() -> tuple[dict[str, str], frozenset[str]]:
    sources, packages = {}, set()
    for top in PACKAGES:
        for path in sorted((REPO / top).rglob("*.py")):
            parts = list(path.relative_to(REPO).with_suffix("").parts)
            if parts[-1] == "__init__":
                parts.pop()
                packages.add(".".join(parts))
            sources[".".join(parts)] = path.read_text(encoding="utf-8")
    return sources, frozenset(packages)


def test_every_import_goes_downwards():
    sources, packages = repository_sources()
    assert {"lasst.cli", "server.core.lifecycle", "server.app", "worker.tasks",
            "study_app.participant"} <= set(sources)
    problems = violations(sources, packages)
    assert not problems, "imports that do not go downwards:\n" + "\n".join(problems)


def test_no_module_imports_itself_back():
    sources, packages = repository_sources()
    graph = module_graph(sources, packages)
    assert "server.core.storage_s3" in graph["server.core.storage_open"]
    assert "server.core.storage_s3" not in graph["server.core.storage"]
    found = cycles(graph)
    assert not found, "import cycles:\n" + "\n".join(" <-> ".join(c) for c in found)


def test_the_declared_room_edges_point_one_way():
    rooms = set(dict(LAYERS)["rooms"])
    assert all(a in rooms and b in rooms for a, b in ROOM_EDGES), ROOM_EDGES
    graph = {a: set() for pair in ROOM_EDGES for a in pair}
    for a, b in ROOM_EDGES:
        graph[a].add(b)
    assert cycles(graph) == []


def test_the_cycle_check_sees_a_circle():
    two = {"server.core.storage": "from server.core.storage_s3 import S3Storage\n",
           "server.core.storage_s3": "from server.core.storage import Storage\n"}
    assert cycles(module_graph(two)) == [["server.core.storage", "server.core.storage_s3"]]
    three = {"lasst.a": "from lasst import b\n", "lasst.b": "import lasst.c\n",
             "lasst.c": "def f():\n    from lasst.a import x\n", "lasst.d": "import lasst.a\n"}
    assert cycles(module_graph(three)) == [["lasst.a", "lasst.b", "lasst.c"]]
    assert cycles(module_graph({"lasst.a": "import lasst.b\n", "lasst.b": "x = 1\n"})) == []


def test_the_check_sees_upward_sideways_lazy_and_relative_imports():
    bad = {
        "lasst.cli": "def serve():\n    from server import cli\n",
        "server.core.db": "from worker.app import celery_app\n",
        "server.core.queue": "from ..jobs import service\n",
        "server.jobs.service": "import study_app.services.pairs\n",
        "study_app.admin": "import importlib\nimportlib.import_module('server.app')\n",
        "worker.tasks": "from server.scenes.service import create_scene\n",
        "server.scenes.service": "from server.webapp import presenters\n",
    }
    found = violations(bad)
    assert len(found) == len(bad), found
    assert any("sideways" in f for f in found) and any("upwards" in f for f in found)
    good = {
        "server.app": "from server.jobs.routes import router\nfrom study_app import routes\n"
                      "from server.webapp import mount\n",
        "server.jobs.routes": "from server.jobs import service\nfrom server.core import lifecycle\n",
        "worker.tasks": "from server.core.lifecycle import claim\nfrom lasst.report import RunReport\n",
        "server.core.lifecycle": "from . import queue\nfrom lasst.report import RunReport\n",
        "study_app.services.pairs": "from study_app.services.assets import asset_token\n",
        "server.webapp.scenes": "from server.jobs import service\n"
                                          "from server.scenes.uploads import receive_multipart\n",
    }
    assert violations(good) == []
    assert violations({"server.reports.routes": "x = 1\n"}) == [
        "server.reports.routes: belongs to no layer; add its package to LAYERS"]
    assert violations({"server.experiments.service": "from server.jobs import service\n"})
    # A declared edge is allowed one way only.
    assert violations({"study_app.services.experiment_study":
                       "from server.experiments.cells import cells\n"}) == []
    assert violations({"server.experiments.service": "from study_app.models import Study\n"})
