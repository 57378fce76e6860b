"""The wheel's build step: besides the Python packages, copy the front-end modules, the npm files
the pages load and the migrations into ``server/_bundled`` (``server.core.assets.bundle``), so that
an installed wheel serves every page with no checkout and no ``node_modules`` beside it. An
editable install serves them from the checkout instead. Everything else is in pyproject.toml."""
import importlib.util
import subprocess
from pathlib import Path

from setuptools import setup
from setuptools.command.build_py import build_py

HERE = Path(__file__).resolve().parent


def _assets_module():
    spec = importlib.util.spec_from_file_location("_lasst_assets", HERE / "server" / "core" / "assets.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


class BuildWithAssets(build_py):
    def run(self):
        super().run()
        if getattr(self, "editable_mode", False):
            return
        if not (HERE / "node_modules" / "three").is_dir():
            # An sdist, or a checkout where npm has not run: the pinned packages of package-lock.json.
            subprocess.run(["npm", "ci", "--no-audit", "--no-fund", "--loglevel=error"], cwd=HERE, check=True)
        _assets_module().bundle(Path(self.build_lib), HERE)


setup(cmdclass={"build_py": BuildWithAssets})
