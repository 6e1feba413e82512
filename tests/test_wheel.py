"""The dashboard's assets: served only what it loads, checked at start-up, and carried by a built wheel.

The slow test builds the wheel from a copy of the checkout (``setup.py``'s build step copies the npm
libraries into it), installs it into a fresh venv that borrows the project venv's dependencies, and
starts ``exostride serve`` from there.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import sysconfig
import time
import zipfile
from collections.abc import Callable
from pathlib import Path

import httpx
import pytest
from fastapi.testclient import TestClient

from server import app as app_module
from server.dashboard_assets import (
    VENDOR_LIBRARIES,
    DashboardAssetsMissing,
    check_dashboard_assets,
)
from tests.helpers.net import free_port
from tests.helpers.server import make_settings

REPO_ROOT = Path(__file__).resolve().parents[1]
NODE_MODULES = REPO_ROOT / "webui" / "node_modules"
# What a browser loads for the dashboard: the index, an ES module, a view module and the uPlot files.
DASHBOARD_URLS = {
    "/": "text/html",
    "/js/app.js": "javascript",
    "/js/views/review_session.js": "javascript",
    "/css/app.css": "text/css",
    "/vendor/uplot/uPlot.iife.min.js": "javascript",
    "/vendor/uplot/uPlot.min.css": "text/css",
}
NOT_SERVED = (
    "/package.json",
    "/package-lock.json",
    "/eslint.config.js",
    "/node_modules/uplot/package.json",
    "/__init__.py",
)


def _check_serves_dashboard(get: Callable[[str], httpx.Response]) -> None:
    for url, kind in DASHBOARD_URLS.items():
        response = get(url)
        assert response.status_code == 200, f"{url}: {response.status_code}"
        assert kind in response.headers["content-type"], f"{url}: {response.headers['content-type']}"
    assert "uPlot" in get("/vendor/uplot/uPlot.iife.min.js").text
    for url in NOT_SERVED:
        assert get(url).status_code == 404, f"{url} must not be served"


def _fake_webui(root: Path, *, with_vendor: bool) -> Path:
    """A webui/ without node_modules: index and folders, and the packaged libraries if asked."""
    webui = root / "webui"
    for folder in ("css", "img", "js"):
        (webui / folder).mkdir(parents=True)
    (webui / "index.html").write_text("<!doctype html>")
    if with_vendor:
        for library in VENDOR_LIBRARIES:
            (webui / "vendor" / library.name).mkdir(parents=True)
            for name in library.files:
                (webui / "vendor" / library.name / name).write_text("/* uPlot */")
    return webui


def test_dev_server_serves_only_the_dashboards_files(tmp_path: Path) -> None:
    if not NODE_MODULES.is_dir():
        pytest.skip("webui/node_modules is absent: run `make setup`")
    with TestClient(app_module.create_app(make_settings(tmp_path))) as client:
        _check_serves_dashboard(client.get)


def test_assets_come_from_the_packaged_copy_without_node_modules(tmp_path: Path) -> None:
    webui = _fake_webui(tmp_path, with_vendor=True)
    assert check_dashboard_assets(webui) == {"uplot": webui / "vendor" / "uplot"}


def test_startup_refuses_missing_assets_naming_the_file_and_the_fix(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    webui = _fake_webui(tmp_path, with_vendor=False)
    with pytest.raises(DashboardAssetsMissing) as missing:
        check_dashboard_assets(webui)
    assert "uPlot.iife.min.js" in str(missing.value) and "uPlot.min.css" in str(missing.value)
    assert "npm ci" in str(missing.value) and "make setup" in str(missing.value)
    (webui / "index.html").unlink()
    with pytest.raises(DashboardAssetsMissing, match="index.html"):
        check_dashboard_assets(webui)
    monkeypatch.setattr(app_module, "WEBUI_DIR", webui)
    with pytest.raises(DashboardAssetsMissing, match="uPlot.iife.min.js"):
        app_module.create_app(make_settings(tmp_path))


def _copy_checkout(target: Path) -> None:
    """The files git would commit (tracked and untracked, not ignored), and node_modules as a link."""
    listed = (
        subprocess.run(
            ["git", "ls-files", "-co", "--exclude-standard", "-z"], cwd=REPO_ROOT, check=True, capture_output=True
        )
        .stdout.decode()
        .split("\0")
    )
    for rel in filter(None, listed):
        source = REPO_ROOT / rel
        if source.is_file():
            (target / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(source, target / rel)
    (target / "webui" / "node_modules").symlink_to(NODE_MODULES, target_is_directory=True)


@pytest.mark.slow
def test_built_wheel_serves_the_dashboard_and_refuses_to_start_without_its_assets(tmp_path: Path) -> None:
    if not NODE_MODULES.is_dir() or shutil.which("git") is None:
        pytest.skip("needs git and webui/node_modules (`make setup`)")
    source, dist, venv, data = tmp_path / "src", tmp_path / "dist", tmp_path / "venv", tmp_path / "data"
    _copy_checkout(source)
    pip = [sys.executable, "-m", "pip"]
    subprocess.run(
        [*pip, "wheel", "--no-deps", "--no-build-isolation", "-q", "-w", str(dist), str(source)],
        check=True,
        capture_output=True,
        timeout=240,
    )
    (wheel,) = dist.glob("exostride-*.whl")
    names = set(zipfile.ZipFile(wheel).namelist())
    for library in VENDOR_LIBRARIES:
        assert {f"webui/vendor/{library.name}/{f}" for f in library.files} <= names
    assert "webui/js/views/review_session.js" in names
    assert not [n for n in names if "node_modules" in n or n.endswith("package.json")], "npm's files stay out"

    # A fresh venv; a .pth lends it the project venv's dependencies, without its editable exostride.
    subprocess.run(
        [getattr(sys, "_base_executable", sys.executable), "-m", "venv", "--without-pip", str(venv)],
        check=True,
        timeout=120,
    )
    python = venv / "bin" / "python"
    site = Path(
        subprocess.run(
            [python, "-c", "import sysconfig; print(sysconfig.get_paths()['purelib'])"],
            check=True,
            capture_output=True,
            text=True,
        ).stdout.strip()
    )
    (site / "project_venv.pth").write_text(sysconfig.get_paths()["purelib"] + "\n")
    subprocess.run(
        [*pip, "--python", str(python), "install", "--no-deps", "-q", str(wheel)],
        check=True,
        capture_output=True,
        timeout=240,
    )
    where = subprocess.run(
        [python, "-c", "import server, webui; print(server.__file__, webui.__file__)"],
        cwd=tmp_path,
        check=True,
        capture_output=True,
        text=True,
    ).stdout
    assert str(REPO_ROOT) not in where and str(site) in where, f"not the wheel's copy: {where}"

    env = {k: v for k, v in os.environ.items() if not k.startswith("EXOSTRIDE_")} | {"PYTHONUNBUFFERED": "1"}
    port = free_port()
    serve = [
        str(venv / "bin" / "exostride"),
        "serve",
        "--host",
        "127.0.0.1",
        "--port",
        str(port),
        "--data-dir",
        str(data),
    ]
    log = (tmp_path / "serve.log").open("w")
    proc = subprocess.Popen(serve, cwd=tmp_path, stdout=log, stderr=subprocess.STDOUT, env=env)
    try:
        deadline = time.monotonic() + 60
        while True:
            try:
                if httpx.get(f"http://127.0.0.1:{port}/api/health", timeout=1.0).status_code == 200:
                    break
            except httpx.HTTPError:
                pass
            assert proc.poll() is None and time.monotonic() < deadline, (tmp_path / "serve.log").read_text()
            time.sleep(0.2)
        with httpx.Client(base_url=f"http://127.0.0.1:{port}", timeout=5.0) as client:
            _check_serves_dashboard(client.get)
    finally:
        proc.terminate()
        proc.wait(timeout=15)
        log.close()

    shutil.rmtree(site / "webui" / "vendor")
    refused = subprocess.run(serve, check=False, cwd=tmp_path, capture_output=True, text=True, env=env, timeout=60)
    assert refused.returncode == 2, refused.stdout + refused.stderr
    assert "refusing to start" in refused.stderr and "uPlot.iife.min.js" in refused.stderr
    assert "npm ci" in refused.stderr
