"""Browser-test helpers: the live server's handle, a network switch in front of it, tablet pages that
record console errors and every host they contact, and a signed-in API client beside the browser."""

from __future__ import annotations

import json
import shutil
import socket
import sys
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager, suppress
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol
from urllib.parse import urlsplit

import httpx
from playwright.sync_api import Browser, BrowserContext, ConsoleMessage, Page, Request, ViewportSize

CHROMIUM = "/usr/bin/chromium"
CHROMIUM_ARGS = [
    "--headless",
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]
TABLET_VIEWPORT: ViewportSize = {"width": 1180, "height": 820}
TABLET_PORTRAIT_VIEWPORT: ViewportSize = {"width": 820, "height": 1180}
# The two ways a clinician holds the tablet; the clinical pages are checked in both.
TABLET_ORIENTATIONS: dict[str, ViewportSize] = {"landscape": TABLET_VIEWPORT, "portrait": TABLET_PORTRAIT_VIEWPORT}
LOCAL_HOSTS = {"127.0.0.1", "localhost", "::1"}
OPERATOR = ("olivia", "operator", "olivia-pass-1234")
VIEWER = ("victor", "viewer", "victor-pass-1234")
REPO_ROOT = Path(__file__).resolve().parents[2]
DOCS_IMAGES = REPO_ROOT / "docs" / "images"


def exostride_command() -> list[str]:
    """The `exostride` console script of this venv (or ``python -m server.cli`` where it is missing)."""
    exe = Path(sys.executable).with_name("exostride")
    return [str(exe)] if exe.exists() else [sys.executable, "-m", "server.cli"]


@dataclass
class LiveServer:
    """A running `exostride serve`: where to reach it, its data dir and its log."""

    base_url: str
    data_dir: Path
    log_path: Path

    def log_tail(self, n: int = 40) -> str:
        return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-n:])


class NetworkSwitch:
    """A TCP relay in front of the server: pages opened at :attr:`base_url` lose the network on
    :meth:`cut` (every connection closed, new ones refused) until :meth:`restore`. It works below
    the browser, so it drops the live socket wherever the page holds it (a worker included)."""

    def __init__(self, target_port: int) -> None:
        self.target_port = target_port
        self._listener = socket.create_server(("127.0.0.1", 0))
        self.port = self._listener.getsockname()[1]
        self._lock = threading.Lock()
        self._open: set[socket.socket] = set()
        self.down = False
        self.refused_live = 0  # live-socket connections refused while down (the page retrying)
        threading.Thread(target=self._accept, daemon=True).start()

    @property
    def base_url(self) -> str:
        return f"http://127.0.0.1:{self.port}"

    def cut(self) -> None:
        self.down = True
        with self._lock:
            for conn in self._open:
                _close(conn)
            self._open.clear()

    def restore(self) -> None:
        self.down = False

    def close(self) -> None:
        self.cut()
        _close(self._listener)

    def _accept(self) -> None:
        while True:
            try:
                client, _ = self._listener.accept()
            except OSError:
                return
            if self.down:
                threading.Thread(target=self._refuse, args=(client,), daemon=True).start()
                continue
            try:
                upstream = socket.create_connection(("127.0.0.1", self.target_port), timeout=5)
                upstream.settimeout(None)
            except OSError:
                _close(client)
                continue
            with self._lock:
                self._open |= {client, upstream}
            for src, dst in ((client, upstream), (upstream, client)):
                threading.Thread(target=self._pump, args=(src, dst), daemon=True).start()

    def _refuse(self, client: socket.socket) -> None:
        client.settimeout(2)
        with suppress(OSError):
            if b"/live" in client.recv(512).split(b"\r\n", 1)[0]:
                self.refused_live += 1
        _close(client)

    def _pump(self, src: socket.socket, dst: socket.socket) -> None:
        with suppress(OSError):
            while data := src.recv(65536):
                dst.sendall(data)
        for conn in (src, dst):
            _close(conn)
            with self._lock:
                self._open.discard(conn)


def _close(conn: socket.socket) -> None:
    with suppress(OSError):
        conn.shutdown(socket.SHUT_RDWR)
    with suppress(OSError):
        conn.close()


@contextmanager
def network_switch(live_server: LiveServer) -> Iterator[NetworkSwitch]:
    """A :class:`NetworkSwitch` in front of ``live_server`` for the block, closed afterwards."""
    switch = NetworkSwitch(int(urlsplit(live_server.base_url).port or 80))
    try:
        yield switch
    finally:
        switch.close()


@dataclass
class PageWatch:
    """What one browser context did: console errors, uncaught exceptions and the hosts it contacted."""

    errors: list[str] = field(default_factory=list)
    hosts: set[str] = field(default_factory=set)
    expected: list[tuple[int, str]] = field(default_factory=list)

    def expect_http_error(self, status: int, path: str) -> None:
        """Declare one deliberate failing request (the browser logs it as a console error)."""
        self.expected.append((status, path))

    def unexpected_errors(self) -> list[str]:
        left = []
        for message in self.errors:
            ok = any(f"status of {status}" in message and path in message for status, path in self.expected)
            if not ok:
                left.append(message)
        return left


class OpenPage(Protocol):
    """The ``open_page`` fixture: a tablet page in a fresh context, signed in as ``user`` if given."""

    def __call__(self, user: tuple[str, str, str] | None = None) -> tuple[Page, PageWatch]: ...


class Screenshots(Protocol):
    """The ``screenshots`` fixture: saves a screenshot of ``page`` as ``name``.png and returns its path."""

    def __call__(self, page: Page, name: str, docs: bool = False, full_page: bool = False) -> Path: ...


def new_tablet_page(
    browser: Browser, base_url: str, viewport: ViewportSize | None = None
) -> tuple[BrowserContext, Page, PageWatch]:
    """A fresh context (own cookies and storage) with touch, at tablet size unless ``viewport``
    says otherwise, and its watch."""
    # bypass_csp: Playwright's string predicates (wait_for_function) are evaluated with eval, which
    # the server's Content-Security-Policy forbids; the dashboard itself never evals.
    context = browser.new_context(
        viewport=viewport or TABLET_VIEWPORT, has_touch=True, base_url=base_url, device_scale_factor=1, bypass_csp=True
    )
    watch = PageWatch()

    # Requests are recorded from events, not intercepted with context.route: a Python route handler
    # only runs while the test is inside a Playwright call, so a page request sent while the test
    # waits in plain Python would sit unsent (that once held a Stop for 60 s). check_watch() fails
    # the test on any host outside LOCAL_HOSTS.
    def record(request: Request) -> None:
        url = urlsplit(request.url)
        if url.scheme in ("http", "https", "ws", "wss"):  # data: and blob: URLs never leave the page
            watch.hosts.add(url.hostname or "")

    context.on("request", record)
    page = context.new_page()

    def on_console(msg: ConsoleMessage) -> None:
        if msg.type == "error":
            watch.errors.append(f"{msg.text} @ {msg.location.get('url', '')}")

    page.on("console", on_console)
    page.on("pageerror", lambda exc: watch.errors.append(f"uncaught: {exc}"))
    page.set_default_timeout(20_000)
    return context, page, watch


def check_watch(watch: PageWatch) -> list[str]:
    """Problems seen by one context: unexpected console errors, requests that left localhost."""
    problems = []
    if watch.unexpected_errors():
        problems.append(f"console errors: {watch.unexpected_errors()}")
    if watch.hosts - LOCAL_HOSTS:
        problems.append(f"requests left localhost: {sorted(watch.hosts - LOCAL_HOSTS)}")
    return problems


def sign_in_as(page: Page, user: tuple[str, str, str]) -> None:
    """Sign ``user`` in through the dashboard's form and wait for the participant list."""
    name, _, password = user
    page.goto("/#/signin")
    page.fill("#username", name)
    page.fill("#password", password)
    page.tap("#signin-submit")
    page.wait_for_selector("#participants-table")


def text_of(page: Page, selector: str) -> str:
    """The text content of the element at ``selector`` (fails the test where it has none)."""
    text = page.text_content(selector)
    assert text is not None, f"{selector} has no text content"
    return text


def attribute_of(page: Page, selector: str, name: str) -> str:
    """Attribute ``name`` of the element at ``selector`` (fails the test where it is missing)."""
    value = page.get_attribute(selector, name)
    assert value is not None, f"{selector} has no {name} attribute"
    return value


def write_small_png(source: Path, target: Path) -> None:
    """A palette PNG copy (a few tens of kB) fit for committing."""
    try:
        from PIL import Image
    except ImportError:
        shutil.copyfile(source, target)
        return
    with Image.open(source) as image:
        image.convert("RGB").quantize(colors=128, method=Image.Quantize.MEDIANCUT).save(target, optimize=True)


@contextmanager
def api_client(live_server: LiveServer, user: tuple[str, str, str]) -> Iterator[httpx.Client]:
    """An httpx client signed in as ``user`` (bearer token), for checks beside the browser."""
    with httpx.Client(base_url=live_server.base_url, timeout=10.0) as client:
        response = client.post("/api/auth/login", json={"username": user[0], "password": user[2]})
        response.raise_for_status()
        client.headers["Authorization"] = f"Bearer {response.json()['access_token']}"
        # The server may answer the login before its token row is committed; wait until it counts.
        deadline = time.monotonic() + 5.0
        while client.get("/api/auth/me").status_code == 401 and time.monotonic() < deadline:
            time.sleep(0.05)
        yield client


def write_artifact(artifacts_dir: Path, name: str, payload: dict) -> None:
    """Save ``payload`` as indented JSON under the test-artifacts folder."""
    (artifacts_dir / name).write_text(json.dumps(payload, indent=2) + "\n")
