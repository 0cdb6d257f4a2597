"""Faults and the cell's state in the browser (issue 19), at 1280×800 and at 800 px wide, on the
served simulated cell with real faults from the drills API (``POST /api/v1/cell/sim/faults``):

- a fault shows under the header on every page, with its reason and since when, in the colour
  of danger; the reset is refused in words until the robot and the tool are free, then clears
  it; the tool left pressing is shown with its force and backed off from the panel; zeroing
  the sensor is there;
- STOP and HALT say what they do; a stop says on screen that the force ramps down; HALT asks
  first; a job stopped midway says how far it got, not "done, 100 %";
- a hold-to-run jog that the cell ends early says so, how far it went and why.
"""

from __future__ import annotations

import math
import re
import time
from typing import Any

import httpx2 as httpx
import pytest

from tests.browser import test_operator_pages as ops
from tests.browser.conftest import ConsoleLog, Server, shot, sim_recipe_version
from tests.browser.test_operator_pages import API, Tokens, _ready_job, _wait_cell_idle, login

#: The header's red (--bad, #cf222e).
DANGER = "rgb(207, 34, 46)"
no_scene = ops.no_scene


@pytest.fixture(params=[(1280, 800), (800, 800)], ids=["1280x800", "800px"])
def sized(page: Any, request: pytest.FixtureRequest) -> Any:
    width, height = request.param
    page.set_viewport_size({"width": width, "height": height})
    page.set_default_timeout(60_000)  # a shared 2-core machine under load
    page.width = width
    return page


def _drill(server: Server, tokens: Tokens, body: dict[str, Any] | None) -> None:
    with httpx.Client(base_url=server.url, headers=tokens["eng"], timeout=15) as c:
        r = (
            c.post(f"{API}/cell/sim/faults", json=body)
            if body
            else c.delete(f"{API}/cell/sim/faults")
        )
        assert r.status_code == 200, r.text


def _cell(server: Server, tokens: Tokens) -> dict[str, Any]:
    with httpx.Client(base_url=server.url, headers=tokens["root"], timeout=15) as c:
        body: dict[str, Any] = c.get(f"{API}/cell").json()
        return body


def _long_job(server: Server, tokens: Tokens) -> int:
    """200 mm at 10 mm/s near the arm's rest pose: some 20 s of polish, time to stop midway
    on a loaded machine."""
    points = [
        {"x": x, "y": -100.0, "z": 290.0, "rx": 0.0, "ry": math.pi, "rz": 0.0}
        for x in (400.0, 450.0, 500.0, 550.0, 600.0)
    ]
    version = sim_recipe_version(v_max_mm_per_s=10.0)
    with httpx.Client(base_url=server.url, headers=tokens["eng"], timeout=15) as c:
        r = c.post(f"{API}/recipes", json={"name": ops._name("slow pass"), "version": version})
        assert r.status_code == 201, r.text
        version_id = r.json()["version"]["id"]
    with httpx.Client(base_url=server.url, headers=tokens["ada"], timeout=15) as c:
        r = c.post(f"{API}/paths", json={"name": ops._name("long stroke"), "waypoints": points})
        assert r.status_code == 201, r.text
        r = c.post(f"{API}/jobs", json={"path_id": r.json()["id"], "recipe_version_id": version_id})
        assert r.status_code == 201, r.text
        job_id = int(r.json()["id"])
        assert c.post(f"{API}/jobs/{job_id}/release").status_code == 200
        return job_id


def _wait_free(server: Server, tokens: Tokens, timeout_s: float = 20.0) -> None:
    """The back-off has ended and the simulated part feels no tool (its true force)."""
    deadline = time.monotonic() + timeout_s
    with httpx.Client(base_url=server.url, headers=tokens["root"], timeout=15) as c:
        while time.monotonic() < deadline:
            mode = c.get(f"{API}/cell").json()["live"]["mode"]
            force = c.get(f"{API}/cell/sim/faults").json()["force_true_n"]
            if mode == "idle" and force is not None and force <= 0.5:
                return
            time.sleep(0.1)
    pytest.fail("the tool did not come off the part")


def _start_and_polish(page: Any, server: Server, tokens: Tokens, long: bool = False) -> int:
    job_id = _long_job(server, tokens) if long else _ready_job(server, tokens)
    login(page, "root", f"/jobs/{job_id}")
    page.wait_for_selector("#job-start:not([hidden])")
    _wait_cell_idle(server, tokens)
    page.click("#job-start")
    page.wait_for_function("document.getElementById('job-phase').textContent === 'polish'")
    return job_id


def _in_view(page: Any, *selectors: str) -> None:
    """Each element (those visible) lies inside the window's width: nothing to scroll to."""
    for selector in selectors:
        box = page.eval_on_selector(
            selector, "e => { const r = e.getBoundingClientRect(); return [r.left, r.right]; }"
        )
        if page.is_visible(selector):
            assert box[0] >= 0 and box[1] <= page.width, f"{selector} at {box} in {page.width} px"


def _background(page: Any, selector: str) -> str:
    return str(page.eval_on_selector(selector, "e => getComputedStyle(e).backgroundColor"))


def test_a_fault_is_shown_everywhere_and_reset_once_the_robot_and_tool_are_free(
    sized: Any, console: ConsoleLog, server: Server, tokens: Tokens, no_scene: None
) -> None:
    page = sized
    console.allow("409")  # the refused resets below
    _start_and_polish(page, server, tokens)
    try:
        _drill(server, tokens, {"fault": "protective_stop"})
        page.wait_for_selector("#cell-fault:not([hidden])", timeout=10_000)
        page.wait_for_function("document.getElementById('job-state').textContent === 'failed'")
        # The job page's own words: how far it got, and no script error on the way.
        page.wait_for_function(
            "document.getElementById('job-progress-line').textContent.startsWith('failed at')"
        )
        page.wait_for_timeout(2_500)  # the page reads the job again on the next events
        toast = page.eval_on_selector("#toast", "e => e.textContent")
        assert "Cannot" not in toast, toast
        fault = page.inner_text("#cell-fault")
        assert "FAULT" in fault and "protective stop" in fault, fault
        assert re.search(r"since \d+:\d\d:\d\d.* \(\d+ s ago\)", fault), fault
        assert _background(page, "#cell-fault") == DANGER
        assert page.inner_text("#cell-safety") == "protective stop"
        assert _background(page, "#cell-safety") == DANGER
        # The tool was left pressing: its force, and the offer to back it off.
        page.wait_for_selector("#cell-contact:not([hidden])")
        assert float(page.inner_text("#contact-force")) > 2.0
        _in_view(page, "#stop-button", "#halt-button", "#cell-fault", "#cell-contact")
        shot(page, f"cell-fault-{page.width}")

        # Another page: the same fault, read from GET /cell (since when included).
        page.goto("/recipes")
        page.wait_for_selector("#cell-fault:not([hidden])")
        assert "protective stop" in page.inner_text("#cell-fault-reason")
        assert "since" in page.inner_text("#cell-fault-since")

        # Refused while the robot is stopped and the tool presses: both named.
        page.click("#fault-reset")
        refused = page.wait_for_selector("#fault-reset-refused:not([hidden])").inner_text()
        assert "protective stop: clear it on the robot first" in refused, refused
        assert "back it off first" in refused, refused

        _drill(server, tokens, None)  # the protective stop is cleared "on the robot"
        page.wait_for_function("document.getElementById('cell-safety').textContent === 'FAULT'")
        page.click("#fault-reset")
        page.wait_for_function(
            "!document.getElementById('fault-reset-refused').textContent.includes('protective')"
        )
        refused = page.inner_text("#fault-reset-refused")
        assert "back it off first" in refused, refused
        assert not page.is_hidden("#cell-fault")

        page.click("#back-off")
        _wait_free(server, tokens)
        page.wait_for_function(
            "document.getElementById('cell-mode').textContent === 'idle'", timeout=10_000
        )
        page.wait_for_selector("#cell-contact", state="hidden")
        page.click("#fault-reset")
        page.wait_for_function(
            "document.getElementById('cell-fault').hidden"
            " || !document.getElementById('fault-reset-refused').hidden"
        )
        assert page.is_hidden("#cell-fault"), page.inner_text("#fault-reset-refused")
        assert "Fault reset" in page.inner_text("#toast")
        # The header follows with the next snapshot.
        page.wait_for_function("document.getElementById('cell-safety').textContent === 'normal'")
        assert _cell(server, tokens)["fault"] is None

        # Zeroing the sensor, from the cell panel.
        page.click("#cell-panel-toggle")
        page.wait_for_selector("#zero-sensor:not([disabled])")
        page.click("#zero-sensor")
        page.wait_for_function("document.getElementById('toast').textContent.includes('zeroed')")
    finally:
        _drill(server, tokens, None)


def test_stop_and_halt_say_what_they_do_and_the_job_says_how_far_it_got(
    sized: Any, console: ConsoleLog, server: Server, tokens: Tokens, no_scene: None
) -> None:
    page = sized
    job_id = _start_and_polish(page, server, tokens, long=True)  # time to stop midway
    assert "ramp down, retract" in page.inner_text("#stop-button")
    assert "no retract" in page.inner_text("#halt-button")
    assert page.inner_text("#job-stop") == "Stop: ramp down, retract"
    assert page.inner_text("#job-abort") == "Halt now: no retract"
    _in_view(page, "#stop-button", "#halt-button", "#job-stop", "#job-abort")
    page.wait_for_function("Number(document.getElementById('job-progress').ariaValueNow) >= 10")

    page.click("#stop-button")
    stopping = page.wait_for_selector("#cell-stopping:not([hidden])", timeout=5_000)
    assert f"Stopping job {job_id}: the force" in stopping.inner_text()
    page.wait_for_function(
        "document.getElementById('job-state').textContent === 'stopped'", timeout=30_000
    )
    page.wait_for_selector("#cell-stopping", state="hidden")
    phase = page.inner_text("#job-phase")
    assert phase.startswith("stopped:") and "done" not in phase, phase
    line = page.inner_text("#job-progress-line")
    found = re.fullmatch(r"stopped at (\d+) % of the path: the rest was not polished", line)
    assert found and 10 <= int(found.group(1)) < 90, line
    # The same after a reload: from the job's stored end, not this page's memory.
    page.reload()
    page.wait_for_function("document.getElementById('job-state').textContent === 'stopped'")
    assert page.inner_text("#job-progress-line") == line

    # HALT asks first; "Cancel" leaves the job running; "Halt now" halts it where it is.
    job_id = _start_and_polish(page, server, tokens, long=True)
    page.click("#halt-button")
    page.wait_for_selector("#halt-confirm:not([hidden])")
    assert "no ramp-down and no retract" in page.inner_text("#halt-confirm-text")
    _in_view(page, "#halt-confirm")
    page.click("#halt-confirm-no")
    page.wait_for_selector("#halt-confirm", state="hidden")
    assert page.inner_text("#job-state") == "running"
    assert _cell(server, tokens)["live"]["mode"] == "job"  # nothing was sent
    page.click("#job-abort")  # the job page's halt asks through the same box
    page.wait_for_selector("#halt-confirm:not([hidden])")
    assert f"Halt job {job_id} now?" in page.inner_text("#halt-confirm-text")
    shot(page, f"halt-confirm-{page.width}")
    page.click("#halt-confirm-yes")
    page.wait_for_function("document.getElementById('job-state').textContent === 'stopped'")
    assert page.inner_text("#job-result-reason") == "aborted"
    assert page.inner_text("#job-phase").startswith("halted where it was")
    # Halted in the polish, the tool still presses: the panel says so and backs it off.
    page.wait_for_selector("#cell-contact:not([hidden])", timeout=5_000)
    page.click("#back-off")
    _wait_free(server, tokens)
    page.wait_for_selector("#cell-contact", state="hidden")


def test_a_jog_the_cell_ends_early_says_so_and_why(
    sized: Any, server: Server, tokens: Tokens, no_scene: None
) -> None:
    page = sized
    path_id = ops._short_path(server, tokens)
    login(page, "root", f"/paths/{path_id}")
    page.wait_for_function("document.getElementById('robot-mode').textContent === 'idle'")
    # The refreshes never reach the service, as on a machine too loaded to send them in time.
    page.route("**/api/v1/cell/jog/refresh", lambda route: route.fulfill(status=204))
    page.fill("#jog-speed", "50")
    page.hover("#jog-x-plus")
    page.mouse.down()
    message = page.wait_for_selector("#jog-error:not([hidden])", timeout=20_000).inner_text()
    page.mouse.up()
    found = re.search(r"The jog stopped early, after ([\d.]+) mm in ([\d.]+) s", message)
    assert found, message
    assert 0.0 < float(found.group(1)) < 30.0
    assert "heard no refresh for 200 ms" in message, message
    assert "while the button was still held" in message
    _in_view(page, "#jog-error")
    page.unroute("**/api/v1/cell/jog/refresh")
    page.wait_for_function("document.getElementById('robot-mode').textContent === 'idle'")
