"""Every page at 1280×800 and at 800 px wide: no sideways scrolling, the header's controls
(log out) and every visible control inside the viewport; a skip link to the main content and
focus outlines one can see (issue 19, "Layout and logs").

To cover a new page, add its address to :data:`PAGES` (``{wp}``, ``{path}``, ``{job}``,
``{recipe}`` are filled in from the objects :func:`objects` makes). The 3D view is an empty
page here: its frame's size is the page's CSS, and software WebGL would cost more than the
rest of the test (the scene has tests of its own).
"""

from __future__ import annotations

import math
import re
import time
from collections.abc import Iterator
from contextlib import closing
from typing import Any

import pytest

from tests.browser.conftest import (
    PASSWORD,
    WIDTHS,
    ConsoleLog,
    Server,
    _session,
    shot,
    sim_recipe_version,
)
from tests.browser.test_report_pages import _run_job

API = "/api/v1"

#: Every page of the application, as an admin sees it (admins see every page).
PAGES = [
    "/",
    "/workpieces",
    "/workpieces/{wp}",
    "/paths",
    "/paths/{path}",
    "/paths/{path}/preview",
    "/jobs",
    "/jobs/{job}",
    "/recipes",
    "/recipes/{recipe}",
    "/reports",
    "/reports/{job}",
    "/reports/compare?a={job}&b={job}",
    "/cell",
    "/users",
    "/audit",
    "/no-such-page",
]
#: Pages without a login.
PUBLIC_PAGES = ["/login"]

#: Inside the viewport, read in the page: the document does not scroll sideways, and every
#: visible control's box lies within the viewport's width (a control in a box that scrolls
#: on its own, or pushed past the edge, is off screen all the same).
FITS = """() => {
  const w = window.innerWidth;
  const out = { scrollWidth: document.documentElement.scrollWidth, innerWidth: w, off: [] };
  for (const e of document.querySelectorAll("a[href], button, input, select, textarea")) {
    const r = e.getBoundingClientRect();
    const style = getComputedStyle(e);
    if (r.width === 0 || r.height === 0 || style.visibility === "hidden") continue;
    if (e.classList.contains("skip-link")) continue;  // off screen until focused, by design
    if (r.left < -0.5 || r.right > w + 0.5) {
      const text = (e.textContent || e.value || "").trim().slice(0, 30);
      out.off.push(`${e.tagName.toLowerCase()}#${e.id}.${e.className} "${text}"`
        + ` ${r.left.toFixed(0)}–${r.right.toFixed(0)}`);
    }
  }
  const logout = document.getElementById("logout-button");
  if (logout) {
    const r = logout.getBoundingClientRect();
    out.logout = { left: r.left, right: r.right, top: r.top, bottom: r.bottom };
  }
  return out;
}"""


@pytest.fixture(scope="module")
def objects(server: Server, tmp_path_factory: pytest.TempPathFactory) -> dict[str, int]:
    """A workpiece, a path on it, a recipe and a finished job (the widest report)."""
    import trimesh

    mesh = tmp_path_factory.mktemp("layout") / "plate.stl"
    trimesh.creation.box(extents=(200.0, 150.0, 10.0)).export(mesh)
    with closing(_session(server, "ada")) as op, closing(_session(server, "eng")) as eng:
        r = op.post(
            f"{API}/workpieces",
            files={"file": ("plate.stl", mesh.read_bytes(), "model/stl")},
            data={"name": f"layout plate {time.monotonic_ns()}", "units": "mm"},
        )
        assert r.status_code == 201, r.text
        wp = int(r.json()["id"])
        waypoints = [
            {"x": x, "y": -100.0, "z": 290.0, "rx": 0.0, "ry": math.pi, "rz": 0.0}
            for x in (400.0, 430.0, 460.0)
        ]
        # The teach page's path is on the workpiece (its 3D view shows); the job's is not (the
        # simulated cell would press on the mesh, which is elsewhere).
        ids = []
        for workpiece_id in (wp, None):
            r = op.post(
                f"{API}/paths",
                json={"name": "layout", "workpiece_id": workpiece_id, "waypoints": waypoints},
            )
            assert r.status_code == 201, r.text
            ids.append(int(r.json()["id"]))
        path, job_path = ids
        r = eng.post(
            f"{API}/recipes",
            json={"name": f"layout {time.monotonic_ns()}", "version": sim_recipe_version()},
        )
        assert r.status_code == 201, r.text
        recipe, version = int(r.json()["id"]), int(r.json()["version"]["id"])
        job = _run_job(op, job_path, version)
    return {"wp": wp, "path": path, "job": job, "recipe": recipe}


@pytest.fixture(scope="module", params=sorted(WIDTHS), ids=lambda w: f"{w}px")
def width(request: pytest.FixtureRequest) -> str:
    return str(request.param)


@pytest.fixture(scope="module")
def contexts(browser: Any, server: Server) -> Iterator[dict[tuple[str, bool], Any]]:
    """One browser context per width and login state (the admin logged in once each)."""
    out: dict[tuple[str, bool], Any] = {}
    for name, viewport in WIDTHS.items():
        for logged_in in (True, False):
            ctx = browser.new_context(base_url=server.url, viewport=viewport)
            ctx.route(
                re.compile(r"/scene/"),
                lambda route: route.fulfill(
                    status=200, content_type="text/html", body="<!doctype html><title>3D</title>"
                ),
            )
            if logged_in:
                pg = ctx.new_page()
                pg.goto("/login")
                pg.fill("#username", "root")
                pg.fill("#password", PASSWORD)
                pg.click("#login-submit")
                pg.wait_for_url(lambda url: "/login" not in url)
                pg.close()
            out[(name, logged_in)] = ctx
    yield out
    for ctx in out.values():
        ctx.close()


@pytest.fixture
def open_page(contexts: dict[tuple[str, bool], Any], console: ConsoleLog) -> Iterator[Any]:
    pages: list[Any] = []

    def _open(width_name: str, url: str, logged_in: bool = True) -> Any:
        pg = contexts[(width_name, logged_in)].new_page()
        pg.set_default_timeout(15_000)
        pg.on("console", lambda m: console.errors.append(m.text) if m.type == "error" else None)
        pg.on("pageerror", lambda e: console.errors.append(f"page error: {e}"))
        pages.append(pg)
        pg.goto(url)
        pg.wait_for_load_state("networkidle")
        return pg

    yield _open
    for pg in pages:
        pg.close()
    assert console.unexpected() == [], f"console errors: {console.unexpected()}"


def _check_fits(pg: Any, url: str, width_name: str) -> dict[str, Any]:
    fits: dict[str, Any] = pg.evaluate(FITS)
    if fits["scrollWidth"] > fits["innerWidth"] or fits["off"]:
        shot(pg, f"layout-{width_name}-{re.sub(r'[^a-z0-9]+', '-', url)}")
    assert fits["scrollWidth"] <= fits["innerWidth"], f"{url} scrolls sideways: {fits}"
    assert fits["off"] == [], f"{url}: controls off screen: {fits['off']}"
    return fits


@pytest.mark.parametrize("template", PAGES)
def test_every_page_fits_the_width_with_the_header_on_screen(
    open_page: Any, objects: dict[str, int], width: str, template: str, console: ConsoleLog
) -> None:
    url = template.format(**objects)
    if template == "/no-such-page":
        console.allow("status of 404")  # the page's own answer, which the browser logs
    pg = open_page(width, url)
    fits = _check_fits(pg, url, width)
    logout = fits.get("logout")
    assert logout is not None, f"{url} has no log out"
    assert logout["left"] >= 0 and logout["right"] <= fits["innerWidth"], logout
    assert logout["top"] >= 0 and logout["bottom"] <= WIDTHS[width]["height"], logout
    if template == "/paths/{path}":
        # The teach table's move and delete buttons (804 px of table in a 730 px panel).
        pg.wait_for_selector('#waypoints tbody tr[data-index="0"] .wp-delete')
        for sel in (".wp-down", ".wp-delete", ".wp-up", ".wp-save"):
            box = pg.locator(f'#waypoints tbody tr[data-index="0"] {sel}').bounding_box()
            assert box is not None and box["x"] + box["width"] <= fits["innerWidth"], (sel, box)
        _check_fits(pg, url, width)  # again, with the rows drawn


@pytest.mark.parametrize("template", PUBLIC_PAGES)
def test_the_public_pages_fit_the_width(open_page: Any, width: str, template: str) -> None:
    pg = open_page(width, template, logged_in=False)
    _check_fits(pg, template, width)


def test_a_skip_link_leads_to_the_main_content_and_focus_is_visible(
    open_page: Any, objects: dict[str, int], width: str
) -> None:
    pg = open_page(width, f"/paths/{objects['path']}")
    pg.keyboard.press("Tab")
    focused = pg.evaluate(
        """() => { const e = document.activeElement; const r = e.getBoundingClientRect();
        return { cls: e.className, text: e.textContent.trim(), href: e.getAttribute("href"),
                 top: r.top, bottom: r.bottom, left: r.left, right: r.right }; }"""
    )
    assert focused["cls"] == "skip-link" and focused["href"] == "#main", focused
    assert "main content" in focused["text"]
    # Shown while focused: inside the viewport.
    assert focused["top"] >= 0 and focused["bottom"] <= WIDTHS[width]["height"], focused
    assert focused["left"] >= 0 and focused["right"] <= WIDTHS[width]["width"], focused
    pg.keyboard.press("Enter")
    assert pg.evaluate("document.activeElement.id") == "main"
    # The next Tab goes into the page's content, past the header.
    pg.keyboard.press("Tab")
    inside = pg.evaluate("document.getElementById('main').contains(document.activeElement)")
    assert inside
    # Focus outlines one can see: a solid outline at least 2 px wide, on a light control in
    # the page and on the dark header (where the browser's own ring is nearly invisible).
    ring = pg.evaluate(
        """() => { const s = getComputedStyle(document.activeElement);
        return [s.outlineStyle, parseFloat(s.outlineWidth), s.outlineColor]; }"""
    )
    assert ring[0] == "solid" and ring[1] >= 2, ring
    pg.focus("#logout-button")  # programmatic focus: make it the keyboard's
    pg.keyboard.press("Shift+Tab")
    pg.keyboard.press("Tab")
    ring = pg.evaluate(
        """() => { const e = document.activeElement; const s = getComputedStyle(e);
        return [e.id, s.outlineStyle, parseFloat(s.outlineWidth), s.outlineColor]; }"""
    )
    assert ring[0] == "logout-button", ring
    assert ring[1] == "solid" and ring[2] >= 2 and ring[3] == "rgb(255, 211, 61)", ring
