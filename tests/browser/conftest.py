"""A real service and a real Chromium: what the browser tests share.

``server`` (once per session) runs ``polishcell serve`` as the operator would, on a free port
and a fresh data directory, with its worker on the simulated cell
(``tests/fixtures/cells/sim-ci.toml``: the loop's overrun rule relaxed for a shared test
machine, see tests/app/test_cell_jobs.py). Users ``ada`` (operator), ``eng`` (engineer) and
``root`` (admin) are created before it starts; ``tokens`` are bearer headers for set-up by
API.

``page`` is a fresh browser context per test on Debian's Chromium (``executable_path``: no
downloaded browser), ``sized_page`` the same at each of issue 19's :data:`WIDTHS`. Every
console error and uncaught page error fails the test, and :func:`shot` writes screenshots
under ``tests/browser/artifacts/`` (ignored by git). Without Chromium the tests skip, except in
CI, where they fail: CI must install it (``.ci/run``).
"""

from __future__ import annotations

import os
import shutil
import socket
import subprocess
import sys
import time
import urllib.parse
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx2 as httpx
import pytest

ROOT = Path(__file__).resolve().parents[2]
ARTIFACTS = Path(__file__).resolve().parent / "artifacts"
CELL_FILE = ROOT / "tests" / "fixtures" / "cells" / "sim-ci.toml"
PASSWORD = "correct horse battery"
USERS = {"ada": "operator", "eng": "engineer", "root": "admin"}
#: Both widths issue 19 names: the cell PC's 1280×800 and a narrow 800 px.
WIDTHS = {"1280": {"width": 1280, "height": 800}, "800": {"width": 800, "height": 800}}


def pytest_collection_modifyitems(items: list[pytest.Item]) -> None:
    here = Path(__file__).resolve().parent
    for item in items:
        if Path(str(item.fspath)).resolve().is_relative_to(here):
            item.add_marker(pytest.mark.browser)


def sim_recipe_version(**overrides: Any) -> dict[str, Any]:
    """A recipe version that finishes a short job on the simulated cell in seconds: 10 N at
    30 mm/s, short ramps, polishcell's controller."""
    return {
        "force_n": 10.0,
        "v_max_mm_per_s": 30.0,
        "t_acc_s": 0.3,
        "t_dec_s": 0.3,
        "abrasive_grit": 240,
        "air_pressure_bar": 4.0,
        "tool_speed_rpm": 6000.0,
        "controller": "polishcell",
        "ke_nominal_n_per_m": 5000.0,
        "approach_speed_mm_per_s": 10.0,
        "contact_threshold_n": 2.0,
        "force_ramp_s": 0.3,
        "retract_mm": 5.0,
        **overrides,
    }


def chromium_path() -> str:
    for name in ("chromium", "chromium-browser", "google-chrome"):
        found = shutil.which(name)
        if found:
            return found
    if os.environ.get("CI") == "true":
        pytest.fail("CI must provide Chromium (.ci/run installs Debian's chromium)")
    pytest.skip("no Chromium here: apt-get install chromium to run the browser tests")


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Server:
    def __init__(self, url: str, data_dir: Path, process: subprocess.Popen[bytes]) -> None:
        self.url = url
        self.data_dir = data_dir
        self.process = process


@pytest.fixture(scope="session")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[Server]:
    chromium_path()  # no browser, no point starting the service
    data = tmp_path_factory.mktemp("browser-data")
    env = {k: v for k, v in os.environ.items() if not k.startswith("POLISHCELL_") or k == "CI"}
    env.update(
        POLISHCELL_DATA_DIR=str(data),
        POLISHCELL_CELL_CONFIG=str(CELL_FILE),
        POLISHCELL_REALTIME_PRIORITY="50",
    )
    from app.cli.serve import prepare
    from app.config.settings import Settings
    from app.db import session_scope
    from app.security import create_user

    engine = prepare(Settings(data_dir=data, worker=False))
    with session_scope(engine) as s:
        for name, role in USERS.items():
            create_user(s, name, role, PASSWORD)
    engine.dispose()
    port = _free_port()
    log = (data / "serve.log").open("wb")
    process = subprocess.Popen(
        [sys.executable, "-m", "app.cli.main", "serve", "--port", str(port)],
        cwd=ROOT,
        env=env,
        stdout=log,
        stderr=subprocess.STDOUT,
    )
    url = f"http://127.0.0.1:{port}"
    deadline = time.monotonic() + 60
    while True:
        try:
            if httpx.get(f"{url}/readyz", timeout=1).status_code == 200:
                break
        except httpx.HTTPError:
            pass
        if process.poll() is not None or time.monotonic() > deadline:
            process.kill()
            pytest.fail(f"polishcell serve did not start: {(data / 'serve.log').read_text()}")
        time.sleep(0.2)
    yield Server(url, data, process)
    process.terminate()
    try:
        process.wait(30)
    except subprocess.TimeoutExpired:
        process.kill()
    log.close()


@pytest.fixture(scope="session")
def tokens(server: Server) -> dict[str, dict[str, str]]:
    """Bearer headers per user name, made through the API as root."""
    out = {}
    admin = _session(server, "root")
    try:
        users = admin.get("/api/v1/users").json()["items"]
        for user in users:
            if user["username"] in USERS:
                r = admin.post(f"/api/v1/users/{user['id']}/tokens", json={"name": "browser-tests"})
                assert r.status_code == 201, r.text
                out[user["username"]] = {"Authorization": f"Bearer {r.json()['token']}"}
    finally:
        admin.close()  # an open socket is a ResourceWarning, an error under this suite
    return out


def _session(server: Server, username: str) -> httpx.Client:
    client = httpx.Client(base_url=server.url, timeout=10)
    r = client.post("/api/v1/auth/login", json={"username": username, "password": PASSWORD})
    assert r.status_code == 200, r.text
    client.headers["X-CSRF-Token"] = r.json()["csrf_token"]
    return client


@pytest.fixture(scope="session")
def browser(server: Server) -> Iterator[Any]:
    from playwright.sync_api import sync_playwright

    with sync_playwright() as p:
        b = p.chromium.launch(
            executable_path=chromium_path(),
            # WebGL for the 3D view without a GPU: SwiftShader, as headless CI machines need.
            args=["--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--no-sandbox"],
        )
        yield b
        b.close()


class ConsoleLog:
    def __init__(self) -> None:
        self.errors: list[str] = []
        self.allowed: list[str] = []

    def allow(self, fragment: str) -> None:
        """An error the test provokes on purpose (a refused request's console line)."""
        self.allowed.append(fragment)

    def unexpected(self) -> list[str]:
        return [e for e in self.errors if not any(a in e for a in self.allowed)]


@pytest.fixture
def console() -> ConsoleLog:
    return ConsoleLog()


@pytest.fixture
def page(browser: Any, server: Server, console: ConsoleLog) -> Iterator[Any]:
    context = browser.new_context(base_url=server.url, viewport={"width": 1400, "height": 900})
    pg = context.new_page()
    pg.set_default_timeout(15_000)
    pg.on("console", lambda m: console.errors.append(m.text) if m.type == "error" else None)
    pg.on("pageerror", lambda e: console.errors.append(f"page error: {e}"))
    yield pg
    context.close()
    assert console.unexpected() == [], f"console errors: {console.unexpected()}"


@pytest.fixture(params=sorted(WIDTHS), ids=lambda w: f"{w}px")
def sized_page(page: Any, request: pytest.FixtureRequest) -> Any:
    """``page`` at each of :data:`WIDTHS` (a test that covers an issue-19 item runs at both)."""
    page.set_viewport_size(WIDTHS[str(request.param)])
    return page


def within_width(page: Any, *selectors: str) -> None:
    """Each selected element lies inside the window's width: nothing to scroll sideways to."""
    width = page.viewport_size["width"]
    for selector in selectors:
        box = page.locator(selector).first.bounding_box()
        assert box is not None, f"{selector} is not shown"
        assert box["x"] >= 0 and box["x"] + box["width"] <= width, (selector, box, width)


def shot(page: Any, name: str) -> Path:
    """A full-page screenshot under tests/browser/artifacts/."""
    ARTIFACTS.mkdir(exist_ok=True)
    path = ARTIFACTS / f"{name}.png"
    page.screenshot(path=str(path), full_page=True)
    return path


def login(page: Any, username: str, next_path: str = "/") -> None:
    page.goto(f"/login?next={next_path}")
    page.fill("#username", username)
    page.fill("#password", PASSWORD)
    page.click("#login-submit")
    # Not a glob on next_path: the login page's own URL ends with it too.
    page.wait_for_url(lambda url: urllib.parse.urlsplit(url).path != "/login")
