"""The header's STOP says so, in words and until dismissed, when the stop may not have
reached the cell: no network, no answer in time, logged out, refused, no worker."""

from __future__ import annotations

import json
from typing import Any

from tests.browser.conftest import ConsoleLog, login, shot

STOP_URL = "**/api/v1/cell/stop"


def _problem(status: int, detail: str) -> dict[str, Any]:
    body = {"type": "about:blank", "title": "x", "status": status, "detail": detail}
    return {"status": status, "content_type": "application/problem+json", "body": json.dumps(body)}


def _press_and_read(page: Any) -> str:
    # A message left on screen from the last press would satisfy the wait below at once.
    if page.is_visible("#stop-failed"):
        page.click("#stop-failed-close")
    page.click("#stop-button")
    page.wait_for_selector("#stop-failed:not([hidden])", timeout=10_000)
    return str(page.inner_text("#stop-failed-text"))


def test_a_failed_stop_says_why_and_stays_until_dismissed(page: Any, console: ConsoleLog) -> None:
    for provoked in ("ERR_FAILED", "401", "503", "403"):
        console.allow(provoked)
    login(page, "ada")
    page.wait_for_function("document.getElementById('cell-mode').textContent !== ''")

    # The network is gone.
    page.route(STOP_URL, lambda route: route.abort())
    text = _press_and_read(page)
    assert text.startswith("STOP NOT SENT: the service cannot be reached"), text
    assert "emergency stop" in text
    shot(page, "stop-failed-network")
    # It stays (it is not a toast that fades): still there after the toast's time.
    page.wait_for_timeout(8_500)
    assert page.is_visible("#stop-failed")
    page.click("#stop-failed-close")
    assert page.is_hidden("#stop-failed")
    page.unroute(STOP_URL)

    # The service never answers: the page says the stop is not confirmed after 3 s.
    page.route(STOP_URL, lambda route: None)
    text = _press_and_read(page)
    assert text.startswith("STOP NOT CONFIRMED: the service did not answer within 3 s"), text
    page.unroute(STOP_URL)

    # The session ended, or the worker is down.
    page.route(STOP_URL, lambda route: route.fulfill(**_problem(401, "not authenticated")))
    assert "you are no longer logged in (not authenticated)" in _press_and_read(page)
    page.unroute(STOP_URL)
    detail = "the cell's worker is not running (it restarts by itself)"
    page.route(STOP_URL, lambda route: route.fulfill(**_problem(503, detail)))
    assert _press_and_read(page).startswith("STOP NOT SENT: the cell's worker is not running")
    page.unroute(STOP_URL)

    # A real refusal by the service: the page's CSRF token is wrong.
    page.evaluate("document.querySelector('meta[name=\"csrf-token\"]').content = 'stale'")
    text = _press_and_read(page)
    assert text.startswith("STOP NOT SENT: refused (missing or wrong X-CSRF-Token header)"), text
    page.reload()

    # And once the stop goes through, it says so and the warning is gone.
    page.wait_for_function("document.getElementById('cell-mode').textContent !== ''")
    page.click("#stop-button")
    page.wait_for_selector("#toast:not([hidden])")
    assert "Stop sent" in page.inner_text("#toast")
    assert page.is_hidden("#stop-failed")
