"""Imports only go downwards, for every package of the repository, and no module imports itself
back through others.

    lasst                      the library: no web, database or queue code
      ^
    server.core                infrastructure: settings, db, tables and row views, storage,
      ^                        errors and their HTTP answers, auth/deps/throttle, headers, text
    domains                    server.health, server.scenes, server.jobs, server.experiments,
      ^                        study_app: each imports lasst and server.core, and another
      |                        domain only along a declared edge (DOMAIN_EDGES)
    across domains             server.deletion: deletes that cross domains (what holds a job,
      ^                        the retention sweep); imports the tables it deletes
    page kit                   server.webapp.pages: what every page of the web app shares
      ^                        (templates, the page answer, buttons, error pages)
    front ends, processes      server.webapp (pages over server's domains), study_app.web (the
      ^                        study's pages in the web app), worker (the Celery app and its
      |                        thin task)
    server.app, server.cli     the composition root: builds the app, runs the commands

Checked on the source (every ``import`` statement, inside functions too, relative ones resolved,
and ``import_module("...")`` with a literal name), so a lazy upward import fails as well; and the
graph of modules has no cycle (of any length, inside a package too). Between the top-level
packages, ``server`` (whose core the others build on) reaches up into ``study_app`` and
``worker`` only from the units declared in ``UPWARD_PACKAGE_ARROWS``: the composition root's.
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
    ("domains", ("server.health", "server.scenes", "server.jobs", "server.experiments",
                 "server.results", "server.shares", "study_app")),
    ("across domains", ("server.deletion",)),
    ("page kit", ("server.webapp.pages",)),
    ("front ends and processes", ("server.webapp", "study_app.web", "worker")),
    ("composition root", ("server.app", "server.cli", "server")),
)
UNITS = {unit: rank for rank, (_, units) in enumerate(LAYERS) for unit in units}
#: The domain -> domain imports that are allowed, each with why; every other import between two
#: domains is sideways. The graph of these edges has no cycle (checked below).
DOMAIN_EDGES: dict[tuple[str, str], str] = {
    ("study_app", "server.experiments"): "a study made from an experiment pairs its cells "
                                         "(server.experiments.cells)",
    ("server.experiments", "server.jobs"): "an experiment's cells are jobs, created and "
                                           "cancelled through the job lifecycle",
    ("study_app", "server.jobs"): "a study compares jobs by the settings they ran with "
                                  "(server.jobs.job_settings) and holds the jobs it shows "
                                  "(server.jobs.holders)",
    ("server.health", "server.jobs"): "/healthz shows the workers' rows and the broker",
    ("server.results", "server.scenes"): "an uploaded result arrives as a scene's upload does "
                                         "(server.scenes.uploads)",
    ("study_app", "server.results"): "a study over methods shows results made elsewhere "
                                     "(server.results.methods, server.results.participant)",
    ("server.shares", "server.jobs"): "a share link opens a job: its state, loss curve and "
                                      "result files (server.jobs.service)",
    ("server.shares", "server.experiments"): "a share link opens an experiment's view "
                                             "(server.experiments.service)",
    ("server.shares", "server.scenes"): "a share link opens its jobs' scene meshes "
                                        "(server.scenes.service.scene_mesh_key)",
}
#: Top-level packages in the order they build on each other: ``study_app`` and ``worker`` stand
#: on ``server`` (its core); an import from ``server`` into one of them goes against that order.
PACKAGE_FLOORS = {"lasst": 0, "server": 1, "study_app": 2, "worker": 2}
#: The units of ``server`` allowed to import a package above it, each with why.
UPWARD_PACKAGE_ARROWS: dict[tuple[str, str], str] = {
    ("server.app", "study_app"): "the app factory includes /studies, adds the study's pages "
                                 "to /app and mounts /study",
    ("server.cli", "worker"): "lasst serve starts the embedded worker",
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
                  and (unit, target_unit) not in DOMAIN_EDGES):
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
    assert {"lasst.cli", "server.jobs.lifecycle", "server.app", "worker.tasks",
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


def test_the_declared_domain_edges_point_one_way():
    domains = set(dict(LAYERS)["domains"])
    assert all(a in domains and b in domains for a, b in DOMAIN_EDGES), DOMAIN_EDGES
    graph = {a: set() for pair in DOMAIN_EDGES for a in pair}
    for a, b in DOMAIN_EDGES:
        graph[a].add(b)
    assert cycles(graph) == []


def upward_package_arrows(sources: dict[str, str], packages: frozenset[str] = frozenset()
                          ) -> list[str]:
    """Every import from a top-level package into one above it that is not declared."""
    out = []
    for module, source in sorted(sources.items()):
        top = module.split(".")[0]
        for line, target in imported_modules(module, source, module in packages):
            target_top = target.split(".")[0]
            if (PACKAGE_FLOORS[target_top] > PACKAGE_FLOORS[top]
                    and (unit_of(module), target_top) not in UPWARD_PACKAGE_ARROWS):
                out.append(f"{module}:{line} imports {target} ({top} -> {target_top})")
    return out


def test_server_reaches_up_only_along_declared_arrows():
    sources, packages = repository_sources()
    problems = upward_package_arrows(sources, packages)
    assert not problems, "undeclared imports into a package above:\n" + "\n".join(problems)
    assert upward_package_arrows({"server.jobs.run": "from worker.app import celery_app\n"})
    assert upward_package_arrows({"server.core.db": "import study_app.models\n"})
    assert upward_package_arrows({"server.cli": "from study_app import admin\n"})
    assert upward_package_arrows({"server.cli": "from worker.app import celery_app\n"}) == []
    # The web app's pages reach the study only as pages the composition root hands it.
    assert upward_package_arrows({"server.webapp.experiments":
                                  "from study_app.services import experiment_study\n"})
    assert upward_package_arrows({"server.webapp.app": "from study_app.web import studies\n"})
    # A delete across domains asks server.jobs.holders, which the composition root fills.
    assert upward_package_arrows({"server.deletion.cascade": "from study_app.models import Pair\n"})


def test_server_core_imports_no_domain():
    sources, packages = repository_sources()
    above = [u for _, units in LAYERS[2:] for u in units]
    found = [f"{module} imports {target}" for module, source in sorted(sources.items())
             if unit_of(module) == "server.core"
             for _, target in imported_modules(module, source, module in packages)
             if unit_of(target) in above or target.split(".")[0] in ("study_app", "worker")]
    assert not found, "\n".join(found)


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
        "server.core.rows": "from ..jobs import service\n",
        "server.jobs.service": "import study_app.services.pairs\n",
        "study_app.admin": "import importlib\nimportlib.import_module('server.app')\n",
        "server.jobs.run": "from worker.app import celery_app\n",
        "server.scenes.service": "from server.webapp import presenters\n",
    }
    found = violations(bad)
    assert len(found) == len(bad), found
    assert any("sideways" in f for f in found) and any("upwards" in f for f in found)
    good = {
        "server.app": "from server.jobs.routes import router\nfrom study_app import routes\n"
                      "from server.webapp import mount\n",
        "server.jobs.routes": "from server.jobs import service\nfrom server.core import lifecycle\n",
        "worker.tasks": "from server.jobs.lifecycle import claim\nfrom lasst.report import RunReport\n",
        "server.jobs.lifecycle": "from . import queue\nfrom lasst.report import RunReport\n",
        "study_app.services.pairs": "from study_app.services.assets import asset_token\n",
        "server.webapp.scenes": "from server.jobs import service\n"
                                          "from server.scenes.uploads import receive_multipart\n",
    }
    assert violations(good) == []
    assert violations({"server.reports.routes": "x = 1\n"}) == [
        "server.reports.routes: belongs to no layer; add its package to LAYERS"]
    assert violations({"server.experiments.service": "from server.scenes import service\n"})
    assert violations({"server.jobs.service": "from server.experiments import cells\n"})
    assert violations({"server.jobs.service": "from server.deletion import cascade\n"})
    assert violations({"server.jobs.run": "import worker.tasks\n"})
    # A declared edge is allowed one way only.
    assert violations({"study_app.services.experiment_study":
                       "from server.experiments.cells import cells\n"}) == []
    assert violations({"server.experiments.service": "from study_app.models import Study\n"})
    # The study's pages stand on the web app's page kit, not on its other pages, and no part of
    # the study domain or the kit leans on them.
    assert violations({"study_app.web.studies": "from server.webapp.pages import page\n"
                                                "from study_app.services import studies\n"}) == []
    assert violations({"study_app.web.studies": "from server.webapp import presenters\n"})
    assert violations({"study_app.admin": "from study_app.web.studies import study_summary\n"})
    assert violations({"server.webapp.pages": "from server.webapp.session import home\n"})
