"""Where the service's files that are not Python live, in a checkout and in an installed wheel.

Three kinds: the front-end modules of the repository's ``static/`` (the viewer, the trial), the
files of the npm packages the pages load (three.js, Swagger UI, Redoc; versions pinned by
``package-lock.json``) and the Alembic migrations with ``alembic.ini``. A checkout serves them
where they are (``static/``, ``node_modules/``, ``migrations/``); a wheel carries a copy inside the
package, ``server/_bundled/``, made at build time by :func:`bundle` (``setup.py`` calls it), with
only the npm files a page can load: three.js's module build and the add-ons the pages import
(followed through their own imports), and the three Swagger UI / Redoc files. One lookup,
:func:`locate`, prefers the bundle when there is one.

This module imports nothing but the standard library: the build step loads it by path.
"""
from __future__ import annotations

import re
import shutil
from pathlib import Path

PACKAGE_DIR = Path(__file__).resolve().parents[1]
REPO_ROOT = PACKAGE_DIR.parent
BUNDLE_DIR = PACKAGE_DIR / "_bundled"

#: The files of the API documentation pages: URL name -> (npm package, the file inside it).
DOC_ASSETS: dict[str, tuple[str, str]] = {
    "swagger-ui-bundle.js": ("swagger-ui-dist", "swagger-ui-bundle.js"),
    "swagger-ui.css": ("swagger-ui-dist", "swagger-ui.css"),
    "favicon.png": ("swagger-ui-dist", "favicon-32x32.png"),
    "redoc.standalone.js": ("redoc", "bundles/redoc.standalone.js"),
}
#: three.js's module build: ``three.module.js`` imports ``three.core.js``.
THREE_BUILD_FILES = ("three.module.js", "three.core.js")
#: Where the pages' own scripts are, searched for the ``three/addons/...`` modules they import.
PAGE_SCRIPT_DIRS = ("static", "study_app/templates", "server/webapp/templates")

_ADDON_IMPORT = re.compile(r"three/addons/([A-Za-z0-9_./-]+\.js)")
_RELATIVE_IMPORT = re.compile(r"""(?:from|import)\s*['"](\.{1,2}/[^'"]+\.js)['"]""")


def locate(kind: str) -> Path:
    """The directory of ``kind`` (``static``, ``node_modules``, ``migrations``): inside the
    installed package's bundle when it has one, else in the checkout."""
    if kind not in ("static", "node_modules", "migrations"):
        raise ValueError(f"unknown asset kind {kind!r}")
    bundled = BUNDLE_DIR / kind
    return bundled if bundled.is_dir() else REPO_ROOT / kind


def alembic_ini() -> Path:
    bundled = BUNDLE_DIR / "alembic.ini"
    return bundled if bundled.is_file() else REPO_ROOT / "alembic.ini"


def three_files(node_modules: Path, repo: Path = REPO_ROOT) -> list[Path]:
    """Every file under ``node_modules/three`` the pages of ``repo`` can load, relative to
    ``three/``."""
    three = node_modules / "three"
    files = [Path("build") / name for name in THREE_BUILD_FILES]
    pending: list[Path] = []
    for folder in PAGE_SCRIPT_DIRS:
        root = repo / folder
        if not root.is_dir():
            continue
        for script in sorted(root.rglob("*")):
            if script.suffix in (".js", ".html") and script.is_file():
                pending += [Path("examples/jsm") / m
                            for m in _ADDON_IMPORT.findall(script.read_text(encoding="utf-8"))]
    seen: set[Path] = set()
    while pending:
        module = pending.pop()
        if module in seen:
            continue
        seen.add(module)
        text = (three / module).read_text(encoding="utf-8")
        for relative in _RELATIVE_IMPORT.findall(text):
            resolved = Path(*_normalise((module.parent / relative).parts))
            pending.append(resolved)
    return files + sorted(seen)


def _normalise(parts: tuple[str, ...]) -> list[str]:
    out: list[str] = []
    for part in parts:
        if part == "..":
            out.pop()
        elif part != ".":
            out.append(part)
    return out


def npm_files(node_modules: Path, repo: Path = REPO_ROOT) -> list[Path]:
    """Every npm file the service serves, relative to ``node_modules``."""
    files = [Path("three") / f for f in three_files(node_modules, repo)]
    files += [Path(package) / inside for package, inside in DOC_ASSETS.values()]
    missing = [str(f) for f in files if not (node_modules / f).is_file()]
    if missing:
        raise FileNotFoundError(f"{node_modules} lacks {', '.join(missing)}: run `npm ci` first")
    return files


def bundle(dest: Path, repo: Path = REPO_ROOT) -> Path:
    """Copy what a wheel must carry into ``dest/server/_bundled``: ``static/``, the npm files
    :func:`npm_files` names, ``migrations/`` and ``alembic.ini``. Returns the bundle directory."""
    out = dest / "server" / "_bundled"
    if out.exists():
        shutil.rmtree(out)
    ignore = shutil.ignore_patterns("__pycache__", "*.pyc", "*.test.js", "*.test.mjs")
    shutil.copytree(repo / "static", out / "static", ignore=ignore)
    shutil.copytree(repo / "migrations", out / "migrations", ignore=ignore)
    shutil.copy2(repo / "alembic.ini", out / "alembic.ini")
    node_modules = repo / "node_modules"
    for rel in npm_files(node_modules, repo):
        target = out / "node_modules" / rel
        target.parent.mkdir(parents=True, exist_ok=True)
        shutil.copy2(node_modules / rel, target)
    return out


def missing_npm_files(node_modules: Path) -> list[str]:
    """The npm files the service serves that are absent under ``node_modules`` (empty when all
    are there)."""
    wanted = [Path("three/build") / f for f in THREE_BUILD_FILES]
    wanted += [Path(package) / inside for package, inside in DOC_ASSETS.values()]
    return [str(f) for f in wanted if not (node_modules / f).is_file()]
