"""Browser-test fixtures: the real server as a subprocess, Debian's chromium through Playwright, and
pages that record console errors and every host they contact (helpers in tests/helpers/browser.py)."""

from __future__ import annotations

import contextlib
import io
import os
import shlex
import shutil
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import pytest
from playwright.sync_api import Browser, BrowserContext, Page, sync_playwright

from server.cli import main as exostride_main
from tests.helpers.browser import (
    CHROMIUM,
    CHROMIUM_ARGS,
    DOCS_IMAGES,
    OPERATOR,
    REPO_ROOT,
    VIEWER,
    LiveServer,
    OpenPage,
    PageWatch,
    Screenshots,
    check_watch,
    exostride_command,
    new_tablet_page,
    sign_in_as,
    write_small_png,
)
from tests.helpers.net import free_port


@contextlib.contextmanager
def redirect_stdin(text: str) -> Iterator[None]:
    """``sys.stdin`` reads ``text`` for the block (as a piped ``--password-stdin`` would)."""
    saved = sys.stdin
    sys.stdin = io.StringIO(text)
    try:
        yield
    finally:
        sys.stdin = saved


@pytest.fixture(scope="session")
def live_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LiveServer]:
    """`exostride serve` on a free loopback port with a fresh data dir and two accounts.

    ``EXOSTRIDE_WEBUI_SERVE_CMD`` may replace ``exostride serve`` (e.g. a development build);
    it receives the same ``--host/--port/--data-dir`` flags.
    """
    if not Path(CHROMIUM).exists():
        pytest.skip(f"{CHROMIUM} is not installed (apt-get install chromium)")
    data_dir = tmp_path_factory.mktemp("webui-server")
    env = {
        **os.environ,
        "EXOSTRIDE_DATA_DIR": str(data_dir),
        "PYTHONUNBUFFERED": "1",
        # These tests exercise the dashboard, not the loop's timing: a shared 2-core CI machine stalls
        # processes for tens of ms, so allow the widest overrun thresholds the limits permit.
        "EXOSTRIDE_LIMITS__LOOP_MAX_LATENESS_S": "0.045",
        "EXOSTRIDE_LIMITS__LOOP_MAX_COMPUTE_S": "0.045",
        # ... and the server's heartbeat to the loop may stall there too (the loop exits after it).
        "EXOSTRIDE_LOOP_HEARTBEAT_TIMEOUT_S": "2.0",
    }
    env.pop("EXOSTRIDE_DB_URL", None)
    for name, role, password in (OPERATOR, VIEWER):
        # `exostride user add` in this process: a subprocess each would spend ~2 s importing the server.
        with redirect_stdin(password + "\n"), contextlib.redirect_stdout(io.StringIO()):
            added = exostride_main(
                ["user", "add", name, "--role", role, "--password-stdin", "--data-dir", str(data_dir)]
            )
        assert added == 0, f"exostride user add {name} exited with {added}"
    port = free_port()
    serve = shlex.split(os.environ.get("EXOSTRIDE_WEBUI_SERVE_CMD", "")) or [*exostride_command(), "serve"]
    log_path = data_dir / "serve.log"
    with log_path.open("w") as log:
        proc = subprocess.Popen(
            [*serve, "--host", "127.0.0.1", "--port", str(port), "--data-dir", str(data_dir)],
            stdout=log,
            stderr=subprocess.STDOUT,
            env=env,
        )
    server = LiveServer(f"http://127.0.0.1:{port}", data_dir, log_path)
    deadline = time.monotonic() + 60
    while True:
        try:
            if httpx.get(f"{server.base_url}/api/health", timeout=1.0).status_code == 200:
                break
        except httpx.HTTPError:
            pass
        if proc.poll() is not None or time.monotonic() > deadline:
            proc.kill()
            pytest.fail(f"server did not start:\n{server.log_tail()}")
        time.sleep(0.2)
    yield server
    artifacts = REPO_ROOT / "test-artifacts"
    artifacts.mkdir(exist_ok=True)
    shutil.copyfile(log_path, artifacts / "webui-server.log")
    proc.terminate()
    try:
        proc.wait(timeout=15)
    except subprocess.TimeoutExpired:
        proc.kill()
        proc.wait()


@pytest.fixture(scope="package")
def browser(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Browser]:
    """Debian's chromium, headless; Playwright gives every launch a fresh temporary profile.

    Package-scoped: Playwright's sync API keeps an asyncio loop running in the main thread while it
    is open, which would break ``asyncio.run`` in any test that the same process runs after these
    (a plain ``pytest`` of the whole suite, or a pytest-xdist worker given browser tests)."""
    with sync_playwright() as pw:
        chromium = pw.chromium.launch(executable_path=CHROMIUM, args=CHROMIUM_ARGS, timeout=60_000)
        yield chromium
        chromium.close()


@pytest.fixture
def open_page(browser: Browser, live_server: LiveServer) -> Iterator[OpenPage]:
    """Factory of tablet pages, each in a fresh context, checked on teardown."""
    opened: list[tuple[BrowserContext, PageWatch]] = []

    def make(user: tuple[str, str, str] | None = None) -> tuple[Page, PageWatch]:
        context, page, watch = new_tablet_page(browser, live_server.base_url)
        opened.append((context, watch))
        if user is not None:
            sign_in_as(page, user)
        return page, watch

    yield make
    problems: list[str] = []
    for context, watch in opened:
        problems += check_watch(watch)
        context.close()
    assert not problems, "; ".join(problems)


@pytest.fixture(scope="session")
def screenshots(artifacts_dir: Path) -> Screenshots:
    """Saves a screenshot under test-artifacts/screenshots/; with EXOSTRIDE_UPDATE_DOC_IMAGES=1, pages
    marked ``docs=True`` also refresh their small copy in docs/images/ (so a test run leaves the tree clean)."""
    out = artifacts_dir / "screenshots"
    out.mkdir(parents=True, exist_ok=True)

    def shoot(page: Page, name: str, docs: bool = False, full_page: bool = False) -> Path:
        path = out / f"{name}.png"
        page.screenshot(path=str(path), full_page=full_page)
        if docs and os.environ.get("EXOSTRIDE_UPDATE_DOC_IMAGES") == "1":
            DOCS_IMAGES.mkdir(parents=True, exist_ok=True)
            write_small_png(path, DOCS_IMAGES / f"{name}.png")
        return path

    return shoot
