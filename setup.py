"""Build hook: a wheel carries the dashboard's front-end libraries, installed from npm at build time.

Everything else is in pyproject.toml. ``build_py`` runs ``npm ci`` in webui/ when node_modules is
absent, then copies the files the dashboard loads (``server.dashboard_assets.VENDOR_LIBRARIES``)
into the build's ``webui/vendor/<library>/``; they are never copied into the source tree.
Editable installs (``pip install -e``) skip the copy: the server reads webui/node_modules there.
"""

from __future__ import annotations

import importlib.util
import shutil
import subprocess
import sys
from pathlib import Path
from types import ModuleType

from setuptools import setup
from setuptools.command.build_py import build_py

ROOT = Path(__file__).resolve().parent
WEBUI = ROOT / "webui"


def _dashboard_assets() -> ModuleType:
    """server/dashboard_assets.py (standard library only), loaded without importing the server package."""
    spec = importlib.util.spec_from_file_location(
        "_exostride_dashboard_assets", ROOT / "server" / "dashboard_assets.py"
    )
    assert spec is not None and spec.loader is not None
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module  # dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


def _npm_ci() -> None:
    npm = shutil.which("npm")
    if npm is None:
        raise SystemExit(
            "building exostride needs npm (Node.js) to install the dashboard's libraries: "
            "install Node.js, or run `npm ci` in webui/ first"
        )
    print("webui/node_modules is absent: running `npm ci --omit=dev` in webui/")
    subprocess.run([npm, "ci", "--omit=dev", "--no-audit", "--no-fund", "--loglevel=error"], cwd=WEBUI, check=True)


class BuildPyWithDashboardAssets(build_py):
    """``build_py`` that also puts the dashboard's npm libraries into ``webui/vendor/``."""

    def run(self) -> None:
        super().run()
        if getattr(self, "editable_mode", False):
            return
        assets = _dashboard_assets()
        if not (WEBUI / "node_modules").is_dir():
            _npm_ci()
        for library in assets.VENDOR_LIBRARIES:
            target = Path(self.build_lib) / "webui" / assets.VENDOR_DIR / library.name
            target.mkdir(parents=True, exist_ok=True)
            for name in library.files:
                source = WEBUI / library.npm_dist / name
                if not source.is_file():
                    raise SystemExit(
                        f"{source} is missing after `npm ci`: check webui/package.json lists {library.name}"
                    )
                self.copy_file(str(source), str(target / name))


setup(cmdclass={"build_py": BuildPyWithDashboardAssets})
