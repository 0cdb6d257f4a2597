"""Log in, the header (user, role, live cell state, stop), the wrong role, logging out."""

from __future__ import annotations

from typing import Any

from tests.browser.conftest import ConsoleLog, login, shot


def test_login_shows_the_header_with_the_live_cell_and_stop(page: Any, console: ConsoleLog) -> None:
    console.allow("401")  # the wrong password below
    page.goto("/")
    page.wait_for_url("**/login?next=%2F")
    shot(page, "login")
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
    page.click("#stop-button")
    page.wait_for_selector("#toast:not([hidden])")
    assert "Stop sent" in page.inner_text("#toast")
    shot(page, "home")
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
