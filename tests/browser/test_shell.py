"""Log in, the header (user, role, live cell state, stop), the wrong role, logging out."""

from __future__ import annotations

from typing import Any

from tests.browser.conftest import ConsoleLog, login, shot, within_width


def test_login_shows_the_header_with_the_live_cell_and_stop(
    sized_page: Any, console: ConsoleLog
) -> None:
    """At both widths (issue 19: the header's STOP and HALT say what they do, the cell's
    state, and log out, all on screen)."""
    page = sized_page
    console.allow("401")  # the wrong password below
    page.goto("/")
    page.wait_for_url("**/login?next=%2F")
    shot(page, f"login-{page.viewport_size['width']}")
    page.fill("#username", "ada")
    page.fill("#password", "wrong")
    page.click("#login-submit")
    page.wait_for_selector("#login-error:not([hidden])")
    assert "wrong username or password" in page.inner_text("#login-error")
    login(page, "ada")
    assert page.inner_text("#who-user") == "ada"
    assert page.inner_text("#who-role") == "operator"
    # The live feed reaches the header: the simulated cell's safety state and mode.
    page.wait_for_function("document.getElementById('cell-mode').textContent === 'idle'")
    assert page.inner_text("#cell-safety") == "normal"
    assert page.inner_text("#cell-driver") == "sim/sim"
    assert "ramp down, retract" in page.inner_text("#stop-button")
    assert "no retract" in page.inner_text("#halt-button")
    assert page.is_hidden("#cell-fault")  # no fault: no banner
    within_width(page, "#stop-button", "#halt-button", "#cell-safety", "#logout-button")
    page.click("#stop-button")
    page.wait_for_selector("#toast:not([hidden])")
    assert "Stop sent" in page.inner_text("#toast")
    shot(page, f"home-{page.viewport_size['width']}")
    page.click("#logout-button")
    page.wait_for_url("**/login")


def test_a_failed_login_is_the_only_console_error(page: Any, console: ConsoleLog) -> None:
    # The browser logs the 401 of a wrong password; nothing else may appear.
    console.allow("401")
    page.goto("/login")
    page.fill("#username", "nobody")
    page.fill("#password", "x")
    page.click("#login-submit")
    page.wait_for_selector("#login-error:not([hidden])")
