"""The login page in a real browser: a locked login says so and when to try again, and
``next`` pointing off the site lands on the home page of this one."""

from __future__ import annotations

import urllib.parse
from typing import Any

import httpx2 as httpx

from tests.browser.conftest import PASSWORD, ConsoleLog, Server


def test_a_locked_login_tells_the_operator_when_to_try_again(
    page: Any, console: ConsoleLog, server: Server
) -> None:
    console.allow("429")  # the refused login below
    page.goto("/login")
    page.fill("#username", "locked-probe")
    page.fill("#password", "wrong guess 6")
    # Six wrong passwords just before the click: the sixth locks the account for 1 s. An
    # account of its own: the server is shared by the whole browser session.
    with httpx.Client(base_url=server.url, timeout=10) as client:
        for i in range(6):
            body = {"username": "locked-probe", "password": f"wrong guess {i}"}
            assert client.post("/api/v1/auth/login", json=body).status_code == 401
    page.click("#login-submit")
    page.wait_for_selector("#login-error:not([hidden])")
    message = page.inner_text("#login-error")
    assert "too many failed logins: try again in" in message and " s" in message
    assert urllib.parse.urlsplit(page.url).path == "/login"


def test_next_off_the_site_lands_on_the_home_page(
    page: Any, console: ConsoleLog, server: Server
) -> None:
    # The link, exactly as sent.
    page.goto("/login?next=/%5Cevil.example/")
    page.fill("#username", "ada")
    page.fill("#password", PASSWORD)
    page.click("#login-submit")
    page.wait_for_url(lambda url: urllib.parse.urlsplit(url).path != "/login")
    here = urllib.parse.urlsplit(page.url)
    assert f"{here.scheme}://{here.netloc}" == server.url
    assert here.path == "/"
