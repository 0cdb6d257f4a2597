"""The pages issue 19 found missing, in Chromium at 1280×800 and at 800 px wide: users and their
API tokens, the audit log, the cell's file, and 403/404 pages that keep the header and say
where to go; and a start-up log that gives only the application's address."""

from __future__ import annotations

import math
import re
from typing import Any

import httpx2 as httpx
import pytest

from tests.browser.conftest import ConsoleLog, Server, login, shot

Tokens = dict[str, dict[str, str]]
API = "/api/v1"
GOOD_PASSWORD = "violet tractor sings at noon"


@pytest.fixture(params=[1280, 800], ids=["1280x800", "800"])
def width(request: pytest.FixtureRequest, page: Any) -> int:
    """Each test at both widths the issue names."""
    page.set_viewport_size({"width": request.param, "height": 800})
    return int(request.param)


def _fits(page: Any, selector: str) -> bool:
    """The element's content needs no sideways scrolling of the page."""
    return bool(
        page.eval_on_selector(
            selector,
            "e => e.getBoundingClientRect().right <= document.documentElement.clientWidth + 1"
            " && e.scrollWidth <= e.clientWidth + 1",
        )
    )


def _confirm_each(page: Any) -> list[str]:
    """Accept every confirm() and keep its question."""
    asked: list[str] = []

    def accept(dialog: Any) -> None:
        asked.append(dialog.message)
        dialog.accept()

    page.on("dialog", accept)
    return asked


def test_an_admin_manages_users_and_their_tokens(
    page: Any, console: ConsoleLog, server: Server, width: int
) -> None:
    console.allow("422")  # the refused passwords below
    asked = _confirm_each(page)
    name = f"op{width}"
    login(page, "root", "/users")
    page.wait_for_selector('#user-table tr[data-username="root"]')
    assert page.is_visible('header nav a[href="/users"]')
    assert page.is_visible('header nav a[href="/audit"]')

    # The service's own password rule, in its words, and nothing is created.
    page.fill("#user-name", name)
    page.select_option("#user-role", "operator")
    page.fill("#user-password", "password1234")
    page.click("#user-submit")
    page.wait_for_selector("#user-error:not([hidden])")
    assert "password: too easy to guess" in page.inner_text("#user-error")
    page.fill("#user-password", "short")
    page.click("#user-submit")
    page.wait_for_function(
        "document.getElementById('user-error').textContent.includes('12 characters')"
    )
    assert page.query_selector(f'#user-table tr[data-username="{name}"]') is None
    page.fill("#user-password", GOOD_PASSWORD)
    page.click("#user-submit")
    row = f'#user-table tr[data-username="{name}"]'
    page.wait_for_selector(row)
    assert page.is_hidden("#user-error")
    assert _fits(page, "#users-page")

    # A token with one scope, shown once; it works until revoked.
    page.click(f"{row} .user-tokens")
    page.wait_for_selector("#token-panel:not([hidden])")
    labels = page.eval_on_selector_all("#token-scopes label", "ls => ls.map(l => l.textContent)")
    assert " read jobs" in labels and not any(":" in label for label in labels)
    for box in page.query_selector_all("#token-scopes input"):
        if box.get_attribute("value") != "jobs:read":
            box.uncheck()
    page.fill("#token-name", "line 3")
    page.click("#token-submit")
    page.wait_for_selector("#token-once:not([hidden])")
    token = page.inner_text("#token-value").strip()
    page.wait_for_selector('#token-table tr[data-state="valid"]')
    assert page.inner_text('#token-table tr[data-state="valid"] .token-scopes') == "read jobs"
    bearer = {"Authorization": f"Bearer {token}"}
    with httpx.Client(base_url=server.url, timeout=10) as c:
        assert c.get(f"{API}/jobs", headers=bearer).status_code == 200
        assert c.get(f"{API}/paths", headers=bearer).status_code == 403  # not its scope
        shot(page, f"users-token-{width}")
        page.click('#token-table tr[data-state="valid"] .token-revoke')
        page.wait_for_selector('#token-table tr[data-state="revoked"]')
        assert c.get(f"{API}/jobs", headers=bearer).status_code == 401
    # The token is not on the page once the panel is opened again.
    page.click(f"{row} .user-tokens")
    page.wait_for_selector("#token-once", state="hidden")
    assert token not in page.content()

    # A new password: refused in the service's words, then set; the user logs in with it.
    page.click(f"{row} .user-password")
    page.fill("#password-new", f"{name}-{name}-{name}")
    page.click("#password-submit")
    page.wait_for_selector("#password-error:not([hidden])")
    assert "password:" in page.inner_text("#password-error")
    page.fill("#password-new", GOOD_PASSWORD + " again")
    page.click("#password-submit")
    page.wait_for_selector("#password-panel", state="hidden")
    with httpx.Client(base_url=server.url, timeout=10) as c:
        body = {"username": name, "password": GOOD_PASSWORD + " again"}
        assert c.post(f"{API}/auth/login", json=body).status_code == 200

        # A new role (confirmed: it ends sessions and tokens), then deactivated.
        page.select_option(f"{row} .user-role", "engineer")
        page.wait_for_function(
            f"document.querySelector('{row} .user-role').value === 'engineer'"
            " && document.getElementById('toast').textContent.includes('now process engineer')"
        )
        page.click(f"{row} .user-deactivate")
        page.wait_for_selector(f'{row}[data-active="false"]')
        assert page.inner_text(f"{row} .user-state") == "deactivated"
        assert c.post(f"{API}/auth/login", json=body).status_code == 401
    assert any("sessions and API tokens end" in q for q in asked)
    assert any("Deactivate" in q for q in asked)
    shot(page, f"users-{width}")


def test_an_admin_reads_the_audit_log_by_who_what_and_when(
    page: Any, server: Server, tokens: Tokens, width: int
) -> None:
    with httpx.Client(base_url=server.url, timeout=10, headers=tokens["ada"]) as c:
        point = {"x": 400.0, "y": -100.0, "z": 290.0, "rx": 0.0, "ry": math.pi, "rz": 0.0}
        r = c.post(f"{API}/paths", json={"name": f"audited {width}", "waypoints": [point]})
        assert r.status_code == 201, r.text
        path_id = r.json()["id"]
    login(page, "root", "/audit")
    page.wait_for_selector("#audit-table tbody tr")
    page.fill("#filter-actor", "ada")
    page.fill("#filter-action", "path")
    page.click("#filter-submit")
    page.wait_for_function("location.search.includes('actor=ada')")
    page.wait_for_selector('#audit-table tr[data-action="path.create"]')
    actors = page.eval_on_selector_all(
        "#audit-table .audit-actor", "cs => cs.map(c => c.textContent)"
    )
    actions = page.eval_on_selector_all(
        "#audit-table .audit-code", "cs => cs.map(c => c.textContent)"
    )
    assert set(actors) == {"ada"} and all(a.startswith("path.") for a in actions)
    assert f"path {path_id}" in page.inner_text("#audit-table")
    assert (
        page.inner_text('#audit-table tr[data-action="path.create"] .audit-words')
        == "path: created"
    )
    assert _fits(page, "#audit-filter")
    shot(page, f"audit-{width}")
    # The address keeps the filter: a reload shows the same.
    page.reload()
    page.wait_for_selector('#audit-table tr[data-action="path.create"]')
    assert page.input_value("#filter-actor") == "ada"
    # When: from a time after everything, nothing matches.
    page.fill("#filter-after", "2099-01-01T00:00:00")
    page.click("#filter-submit")
    page.wait_for_selector("#audit-empty:not([hidden])")
    assert page.query_selector("#audit-table tbody tr") is None


def test_the_cell_page_shows_the_tool_and_limits_in_force(page: Any, width: int) -> None:
    login(page, "ada", "/cell")
    page.wait_for_selector("#cell-page")
    assert page.is_visible('header nav a[href="/cell"]')
    assert page.query_selector('header nav a[href="/users"]') is None  # an operator
    text = page.inner_text("#cell-page")
    for title in ("Robot", "Tool (TCP)", "Payload", "Force sensor", "Safety limits"):
        assert title in text, title
    tool = page.inner_text("#cell-tool")
    assert re.search(
        r"Tool centre point in the flange frame: position \(x, y, z\)\s+0, 0, 180\s+mm", tool
    )
    limits = page.inner_text("#cell-limits")
    assert re.search(r"Force cap along the tool axis\s+\d+\s+N", limits)
    assert "_" not in page.inner_text("main")  # no code names
    assert page.is_visible("#cell-no-calibration")
    assert "Largest contact force a recipe may ask for" in page.inner_text("#cell-recipe-limits")
    assert _fits(page, "#cell-page")
    shot(page, f"cell-{width}")


def test_refused_and_unknown_pages_keep_the_header_and_say_where_to_go(
    page: Any, console: ConsoleLog, server: Server, tokens: Tokens, width: int
) -> None:
    console.allow("403")
    console.allow("404")
    with httpx.Client(base_url=server.url, timeout=10, headers=tokens["ada"]) as c:
        point = {"x": 400.0, "y": -100.0, "z": 290.0, "rx": 0.0, "ry": math.pi, "rz": 0.0}
        r = c.post(f"{API}/paths", json={"name": f"refused {width}", "waypoints": [point]})
        assert r.status_code == 201, r.text
        path_id = r.json()["id"]
    login(page, "eng", "/recipes")
    response = page.goto(f"/paths/{path_id}")
    assert response.status == 403
    assert page.inner_text("h1") == "Not allowed"
    assert page.inner_text("#who-user") == "eng"  # the header, with the STOP
    assert page.is_visible("#stop-button") and page.is_visible('header nav a[href="/paths"]')
    detail = page.inner_text("#error-detail")
    assert "for operators and admins" in detail and "teaching moves the robot" in detail
    assert "signed in as eng, a process engineer" in detail
    assert page.get_attribute("#error-instead", "href") == f"/paths/{path_id}/preview"
    assert _fits(page, "#error-page")
    shot(page, f"refused-{width}")
    response = page.goto("/users")
    assert response.status == 403 and "for admins" in page.inner_text("#error-detail")

    response = page.goto("/no-such-page")
    assert response.status == 404
    assert page.inner_text("h1") == "Not found" and page.inner_text("#who-user") == "eng"
    # The API keeps answering problem+json.
    r = page.request.get(f"{API}/no-such-thing")
    assert r.status == 404 and r.headers["content-type"] == "application/problem+json"

    # The service's start-up log: the application's address, not viser's.
    log = (server.data_dir / "serve.log").read_text()
    assert f"Uvicorn running on {server.url}" in log
    assert "viser" not in log and "Websocket" not in log
