"""The dashboard's static files: what the server serves, where its npm libraries come from, and the
start-up check that refuses to serve a dashboard whose charts would 404.

In a checkout the libraries are read from ``webui/node_modules`` (``make setup`` runs ``npm ci``);
a built wheel carries copies under ``webui/vendor/<library>/`` (the build step in ``setup.py``
installs them from npm and copies them, see docs/dashboard.md). This module imports only the
standard library, so that ``setup.py`` can load it to learn which files to copy.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

WEBUI_DIR = Path(__file__).resolve().parent.parent / "webui"
INDEX_FILE = "index.html"
# The only folders of webui/ the browser may fetch (never node_modules, package.json, eslint config).
SERVED_DIRS: tuple[str, ...] = ("css", "img", "js")
VENDOR_DIR = "vendor"


@dataclass(frozen=True)
class VendorLibrary:
    """A front-end library from npm, served at ``/vendor/<name>/``."""

    name: str
    npm_dist: str  # its folder inside webui/, as npm installs it
    files: tuple[str, ...]  # the files the dashboard loads (index.html)


VENDOR_LIBRARIES: tuple[VendorLibrary, ...] = (
    VendorLibrary("uplot", "node_modules/uplot/dist", ("uPlot.iife.min.js", "uPlot.min.css")),
)

FIX_HINT = "run `make setup` (or `npm ci` in webui/) in a checkout, or reinstall a wheel built with its assets"


class DashboardAssetsMissing(RuntimeError):
    """The dashboard cannot be served: a file it loads is in neither webui/node_modules nor webui/vendor."""


def library_dir(library: VendorLibrary, webui_dir: Path = WEBUI_DIR) -> Path | None:
    """Where ``library``'s files are: npm's folder (a checkout) first, else the packaged copy (a wheel)."""
    for folder in (webui_dir / library.npm_dist, webui_dir / VENDOR_DIR / library.name):
        if all((folder / f).is_file() for f in library.files):
            return folder
    return None


def check_dashboard_assets(webui_dir: Path = WEBUI_DIR) -> dict[str, Path]:
    """Each library's folder by name; raises :class:`DashboardAssetsMissing` naming every missing file."""
    missing = [webui_dir / INDEX_FILE] if not (webui_dir / INDEX_FILE).is_file() else []
    missing += [webui_dir / d for d in SERVED_DIRS if not (webui_dir / d).is_dir()]
    found: dict[str, Path] = {}
    for library in VENDOR_LIBRARIES:
        folder = library_dir(library, webui_dir)
        if folder is None:
            missing += [
                webui_dir / library.npm_dist / f
                for f in library.files
                if not (webui_dir / VENDOR_DIR / library.name / f).is_file()
            ]
        else:
            found[library.name] = folder
    if missing:
        names = ", ".join(str(p) for p in missing)
        raise DashboardAssetsMissing(f"the dashboard's assets are missing: {names}; {FIX_HINT}")
    return found
