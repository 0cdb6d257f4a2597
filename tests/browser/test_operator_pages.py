"""The operator's pages in a real Chromium against a real service on the simulated cell.

Teach a path (CSV import of the paper's Table 1, an inline edit and a refused one, reorder,
delete, record the robot's pose, hold-to-run jog, freedrive), preview it with a recipe (the
summary, the warnings, the stability check and a speed chart that is drawn), create and run a
job from the preview (live force, progress, done), stop and abort other jobs, the jobs list,
workpieces (upload, pose), the recipe flow as an engineer (create, validate, new version,
compare), and the wrong role. Every object is made here with a unique name: the service is
shared by the session. Jobs run one at a time on the one cell, so each test waits for its own.
"""

from __future__ import annotations

import html
import math
import re
import time
import uuid
from pathlib import Path
from typing import Any

import httpx2 as httpx
import pytest

from tests.browser import conftest
from tests.browser.conftest import (
    ROOT,
    ConsoleLog,
    Server,
    shot,
    sim_recipe_version,
    within_width,
)

TABLE1 = ROOT / "tests" / "fixtures" / "paper-table1.csv"
API = "/api/v1"
Tokens = dict[str, dict[str, str]]

#: Counts the pixels of a canvas drawn in the charts' blue (#1f6feb), the line of a series.
BLUE_PIXELS = """(id) => {
  const c = document.getElementById(id);
  const d = c.getContext("2d").getImageData(0, 0, c.width, c.height).data;
  let n = 0;
  for (let i = 0; i < d.length; i += 4) {
    if (d[i + 3] > 200 && d[i + 2] > 180 && d[i] < 90 && d[i + 1] < 150) n++;
  }
  return n;
}"""


def login(page: Any, username: str, next_path: str) -> None:
    """conftest's login, then wait for the page it leads to: its own wait for the URL matches
    the login page's address already (``/login?next=/paths`` ends in ``/paths``)."""
    conftest.login(page, username, next_path)
    page.wait_for_function(f"document.getElementById('who-user')?.textContent === {username!r}")


#: Records, in the page, every value the job page shows as it changes.
WATCH = """() => {
  window.seen = { force: [], progress: [], points: [], state: [] };
  const watch = (id, key, read) => new MutationObserver(() => window.seen[key].push(read()))
    .observe(document.getElementById(id),
      { attributes: true, childList: true, characterData: true, subtree: true });
  const $ = (id) => document.getElementById(id);
  watch("force-measured", "force", () => $("force-measured").textContent);
  watch("job-progress", "progress", () => Number($("job-progress").getAttribute("aria-valuenow")));
  watch("force-chart", "points", () => Number($("force-chart").dataset.points));
  watch("job-state", "state", () => $("job-state").textContent);
}"""


def _shot(page: Any, name: str) -> None:
    # From the top: a full-page screenshot of a scrolled page draws the sticky header midway.
    page.evaluate("window.scrollTo(0, 0)")
    shot(page, name)


@pytest.fixture
def no_scene(page: Any) -> None:
    """The 3D view as an empty page. viser drawn by software WebGL on a loaded 2-core machine
    costs more than the rest of a test and slows the page it is in; the scene has tests of
    its own, and test_the_pages_embed_the_3d_view shows it in these pages."""
    page.route(
        re.compile(r"/scene/"),
        lambda route: route.fulfill(
            status=200, content_type="text/html", body="<!doctype html><title>3D view</title>"
        ),
    )


def _name(what: str) -> str:
    return f"{what} {uuid.uuid4().hex[:8]}"


def _client(server: Server, tokens: Tokens, user: str) -> httpx.Client:
    return httpx.Client(base_url=server.url, headers=tokens[user], timeout=15)


def _short_path(server: Server, tokens: Tokens) -> int:
    """Near the simulated arm's rest pose (400, -100, 300 mm, tool down): a job of seconds."""
    points = [
        {"x": x, "y": -100.0, "z": 290.0, "rx": 0.0, "ry": math.pi, "rz": 0.0}
        for x in (400.0, 430.0, 460.0)
    ]
    with _client(server, tokens, "ada") as c:
        r = c.post(f"{API}/paths", json={"name": _name("short stroke"), "waypoints": points})
        assert r.status_code == 201, r.text
        return int(r.json()["id"])


def _recipe(server: Server, tokens: Tokens, passes: int = 1) -> tuple[int, int]:
    """A recipe for the simulated cell, made by the engineer: (recipe id, version id)."""
    version = sim_recipe_version(passes=passes)
    with _client(server, tokens, "eng") as c:
        r = c.post(f"{API}/recipes", json={"name": _name("sim finish"), "version": version})
        assert r.status_code == 201, r.text
        return int(r.json()["id"]), int(r.json()["version"]["id"])


def _ready_job(server: Server, tokens: Tokens, passes: int = 1) -> int:
    path_id = _short_path(server, tokens)
    _rid, vid = _recipe(server, tokens, passes)
    with _client(server, tokens, "ada") as c:
        r = c.post(f"{API}/jobs", json={"path_id": path_id, "recipe_version_id": vid})
        assert r.status_code == 201, r.text
        job_id = int(r.json()["id"])
        assert c.post(f"{API}/jobs/{job_id}/release").status_code == 200
        return job_id


def _wait_cell_idle(server: Server, tokens: Tokens, timeout_s: float = 60) -> None:
    """The cell is shared: a job of another test must have ended before ours starts."""
    deadline = time.monotonic() + timeout_s
    with _client(server, tokens, "ada") as c:
        while time.monotonic() < deadline:
            live = c.get(f"{API}/cell").json()["live"]
            if live is not None and live["mode"] == "idle":
                return
            time.sleep(0.1)
    pytest.fail("the cell did not become idle")


def _path(server: Server, tokens: Tokens, path_id: int) -> dict[str, Any]:
    with _client(server, tokens, "ada") as c:
        body: dict[str, Any] = c.get(f"{API}/paths/{path_id}").json()
        return body


def _pose_x(page: Any) -> float:
    return float(page.inner_text("#pose-x"))


# --- teaching ---------------------------------------------------------------------------------


def _hold(page: Any, button: str, done: str, tries: int = 3) -> None:
    """Hold a hold-to-run jog ``button`` until the JS condition ``done`` holds, then let go.
    A jog that the cell ended early while held (a refresh late on this shared, loaded machine:
    the page says so, test_cell_faults.py) is pressed again, as the message tells the
    operator to."""
    ended = "document.getElementById('jog-error').classList.contains('jog-ended')"
    for _ in range(tries):
        page.hover(button)
        page.mouse.down()
        page.wait_for_function(f"({done}) || {ended}", timeout=30_000)
        finished = bool(page.evaluate(f"() => {done}"))
        page.mouse.up()
        if finished:
            return
        page.wait_for_function("document.getElementById('robot-mode').textContent === 'idle'")
    pytest.fail(f"the jog of {button} ended early {tries} times")


def test_teach_import_edit_reorder_delete_record_and_jog(
    page: Any, console: ConsoleLog, server: Server, tokens: Tokens, no_scene: None
) -> None:
    console.allow("422")  # the refused edit below
    login(page, "ada", "/paths")
    _shot(page, "paths")
    page.fill("#new-path-name", _name("table 1"))
    page.click("#new-path-submit")
    page.wait_for_url(re.compile(r"/paths/\d+$"))
    path_id = int(page.url.rsplit("/", 1)[1])
    page.wait_for_selector("#waypoints-empty:not([hidden])")

    # CSV import: the paper's nine points, listed in mm and rad.
    page.set_input_files("#csv-file", str(TABLE1))
    rows = "#waypoints tbody tr"
    page.wait_for_function(f"document.querySelectorAll('{rows}').length === 9")
    assert page.input_value('[data-index="0"] input[name=x]') == "-761.580"
    assert page.input_value('[data-index="0"] input[name=rx]') == "1.68500"
    assert page.inner_text("#waypoint-count") == "9 waypoints"
    before = _path(server, tokens, path_id)
    assert [w["source"] for w in before["waypoints"]] == ["imported"] * 9

    # A value that is not a number: the API's 422 next to the field, nothing changed.
    page.fill('[data-index="2"] input[name=x]', "abc")
    page.click('[data-index="2"] .wp-save')
    error = page.wait_for_selector('[data-index="2"] [data-error-for="x"]:not(:empty)')
    assert "number" in error.inner_text()
    assert _path(server, tokens, path_id) == before
    # A good value is saved (the other fields keep their stored values, not the shown ones).
    page.fill('[data-index="2"] input[name=x]', "-758.0")
    page.click('[data-index="2"] .wp-save')
    page.wait_for_function(
        f"document.getElementById('path-version').textContent === '{before['version'] + 1}'"
    )
    after = _path(server, tokens, path_id)
    assert after["waypoints"][2]["x"] == -758.0
    assert after["waypoints"][2]["rz"] == before["waypoints"][2]["rz"]

    # Move the first one down, delete the last one.
    page.click('[data-index="0"] .wp-down')
    page.wait_for_function(
        "document.querySelector('[data-index=\"0\"] input[name=x]').value === '-751.250'"
    )
    page.click('[data-index="8"] .wp-delete')
    page.wait_for_function(f"document.querySelectorAll('{rows}').length === 8")
    xs = [w["x"] for w in _path(server, tokens, path_id)["waypoints"]]
    assert xs[:2] == [-751.25, -761.58] and len(xs) == 8 and -837.56 not in xs

    # Record the robot's pose (the simulated arm at rest) as a hand-guided waypoint.
    _wait_cell_idle(server, tokens)
    page.wait_for_function("document.getElementById('robot-mode').textContent === 'idle'")
    x_now = _pose_x(page)
    page.click("#record-pose")
    page.wait_for_function(f"document.querySelectorAll('{rows}').length === 9")
    recorded = _path(server, tokens, path_id)["waypoints"][8]
    assert recorded["source"] == "hand_guided"
    assert abs(recorded["x"] - x_now) < 1.0
    assert page.inner_text('[data-index="8"] .source') == "hand_guided"

    # Hold +X: the pose moves while held, and stops when let go.
    _hold(
        page, "#jog-x-plus", f"Number(document.getElementById('pose-x').textContent) > {x_now + 3}"
    )
    page.wait_for_function("document.getElementById('robot-mode').textContent === 'idle'")
    held = _pose_x(page)
    page.wait_for_timeout(400)
    assert abs(_pose_x(page) - held) < 0.5, "the jog went on after the button was let go"
    _shot(page, "teach")
    # And back, so the arm is near its rest pose for the jobs.
    _hold(
        page, "#jog-x-minus", f"Number(document.getElementById('pose-x').textContent) < {x_now + 1}"
    )
    page.wait_for_function("document.getElementById('robot-mode').textContent === 'idle'")

    # Freedrive on and off.
    page.click("#freedrive-toggle")
    page.wait_for_function("document.getElementById('robot-mode').textContent === 'freedrive'")
    assert page.get_attribute("#freedrive-toggle", "aria-pressed") == "true"
    page.click("#freedrive-toggle")
    page.wait_for_function("document.getElementById('robot-mode').textContent === 'idle'")


def test_a_change_made_elsewhere_reaches_the_list(
    page: Any, server: Server, tokens: Tokens, no_scene: None
) -> None:
    # The 3D view (or another operator) appends a waypoint: the list shows it by itself.
    path_id = _short_path(server, tokens)
    login(page, "ada", f"/paths/{path_id}")
    page.wait_for_function("document.querySelectorAll('#waypoints tbody tr').length === 3")
    with _client(server, tokens, "ada") as c:
        point = {"x": 470.0, "y": -100.0, "z": 290.0, "rx": 0.0, "ry": math.pi, "rz": 0.0}
        r = c.post(f"{API}/paths/{path_id}/waypoints", json={**point, "source": "clicked"})
        assert r.status_code == 201, r.text
    page.wait_for_function(
        "document.querySelectorAll('#waypoints tbody tr').length === 4", timeout=6000
    )
    assert page.inner_text('[data-index="3"] .source') == "clicked"


# --- preview ----------------------------------------------------------------------------------


def test_preview_table1_with_a_recipe(
    page: Any, server: Server, tokens: Tokens, no_scene: None
) -> None:
    with _client(server, tokens, "ada") as c:
        r = c.post(f"{API}/paths", json={"name": _name("table 1 preview")})
        path_id, version = r.json()["id"], r.json()["version"]
        r = c.put(
            f"{API}/paths/{path_id}/waypoints.csv",
            content=TABLE1.read_bytes(),
            headers={"Content-Type": "text/csv", "If-Match": f'"{version}"'},
        )
        assert r.status_code == 200, r.text
    recipe_id, version_id = _recipe(server, tokens)
    login(page, "ada", f"/paths/{path_id}/preview")
    page.wait_for_selector(f'#recipe-select option[value="{recipe_id}"]', state="attached")
    page.select_option("#recipe-select", str(recipe_id))
    page.wait_for_selector(f'#version-select option[value="{version_id}"]', state="attached")
    assert page.is_disabled("#create-job")
    page.click("#plan-button")
    page.wait_for_selector("#plan-result:not([hidden])")
    summary = page.inner_text("#plan-summary")
    assert "Length" in summary and "Fit deviation" in summary and "Samples" in summary
    length = float(re.search(r"Length\s+([\d.]+) mm", summary).group(1))  # type: ignore[union-attr]
    assert 500 < length < 3000
    assert page.query_selector_all("#plan-warnings li"), "the warnings list is empty"
    assert "stable" in page.inner_text("#plan-stability")
    # The speed profile is drawn: many samples, and the line's pixels on the canvas.
    page.wait_for_function("Number(document.getElementById('speed-chart').dataset.points) > 100")
    page.wait_for_timeout(100)
    assert page.evaluate(BLUE_PIXELS, "speed-chart") > 500
    assert page.is_enabled("#create-job")
    assert page.url.endswith(f"?recipe_version={version_id}")
    # By arc length, the same curve.
    page.select_option("#speed-axis", "s")
    page.wait_for_timeout(100)
    assert page.evaluate(BLUE_PIXELS, "speed-chart") > 500
    _shot(page, "preview")


# --- running jobs -----------------------------------------------------------------------------


def test_create_a_job_in_the_preview_and_run_it_to_done(
    sized_page: Any, server: Server, tokens: Tokens, no_scene: None
) -> None:
    """At both widths (issue 19: the job page shows how far the job really got)."""
    page = sized_page
    path_id = _short_path(server, tokens)
    _rid, version_id = _recipe(server, tokens)
    # A link with the recipe version plans at once.
    login(page, "ada", f"/paths/{path_id}/preview?recipe_version={version_id}")
    page.wait_for_selector("#plan-result:not([hidden])")
    page.wait_for_selector("#create-job:enabled")
    page.click("#create-job")
    page.wait_for_url(re.compile(r"/jobs/\d+$"))
    job_id = int(page.url.rsplit("/", 1)[1])
    page.wait_for_function("document.getElementById('job-state').textContent === 'ready'")
    # What the page shows while the job runs, recorded in the page as it changes: a test
    # that polls from outside would see little of a job of a few seconds on a loaded machine.
    page.evaluate(WATCH)
    _wait_cell_idle(server, tokens)
    page.click("#job-start")
    page.wait_for_function(
        "['running', 'done'].includes(document.getElementById('job-state').textContent)"
    )
    page.wait_for_function(
        "document.getElementById('job-state').textContent === 'done'", timeout=60_000
    )
    seen = page.evaluate("window.seen")
    # The live force changed from one read to the next; the chart took the samples.
    assert len(set(seen["force"])) >= 3, seen["force"]
    assert all(abs(float(f)) < 30 for f in seen["force"]), seen["force"]
    assert len(set(seen["points"])) >= 2 and max(seen["points"]) > 10, seen["points"]
    # The progress bar moved through the path to its end; the job ended done.
    assert any(0 < p < 100 for p in seen["progress"]), seen["progress"]
    assert "running" in seen["state"] and seen["state"][-1] == "done", seen["state"]
    page.wait_for_selector("#job-result:not([hidden])")
    assert page.inner_text("#job-result-reason") == "finished"
    assert page.get_attribute("#job-progress", "aria-valuenow") == "100"
    assert page.inner_text("#job-progress-line") == "100 % of the path polished"
    assert page.inner_text("#job-phase") == "done: the whole path polished"
    within_width(page, "#job-progress", "#job-result", "#job-report")
    assert page.get_attribute("#job-report", "href") == f"/reports/{job_id}"
    assert float(page.inner_text("#force-desired")) >= 0
    page.wait_for_timeout(100)
    assert page.evaluate(BLUE_PIXELS, "force-chart") > 200
    _shot(page, "job-done")


@pytest.mark.parametrize(("button", "reason"), [("#job-stop", "stop"), ("#job-abort", "abort")])
def test_stop_and_abort_a_running_job(
    sized_page: Any, server: Server, tokens: Tokens, button: str, reason: str, no_scene: None
) -> None:
    """At both widths (issue 19: both named for what they do, where an operator looks; the
    halt asks first)."""
    page = sized_page
    job_id = _ready_job(server, tokens, passes=10)  # long enough to be stopped midway
    login(page, "ada", f"/jobs/{job_id}")
    page.wait_for_selector("#job-start:not([hidden])")
    # Started through the API, again while the cell is still busy with another test's job
    # (a 409): the page's own start is test_create_a_job_in_the_preview_and_run_it_to_done's.
    with _client(server, tokens, "ada") as c:
        deadline = time.monotonic() + 120
        while (r := c.post(f"{API}/jobs/{job_id}/start")).status_code != 200:
            assert r.status_code in (409, 503), r.text
            assert time.monotonic() < deadline, f"the cell stayed busy: {r.text}"
            time.sleep(0.5)
    page.wait_for_selector(f"{button}:not([hidden])", timeout=30_000)
    assert page.inner_text("#job-stop") == "Stop: ramp down, retract"
    assert page.inner_text("#job-abort") == "Halt now: no retract"
    within_width(page, "#job-stop", "#job-abort", "#stop-button", "#halt-button")
    if reason == "stop":
        page.wait_for_function("Number(document.getElementById('force-chart').dataset.points) > 20")
        _shot(page, "job-running")
    page.click(button)
    if reason == "abort":  # the halt asks first (issue 19)
        page.click("#halt-confirm-yes")
    page.wait_for_function(
        "document.getElementById('job-state').textContent === 'stopped'", timeout=30_000
    )
    page.wait_for_selector("#job-result:not([hidden])")
    shown = page.inner_text("#job-result-reason")
    assert shown and (reason != "abort" or shown == "aborted"), shown
    assert page.is_hidden("#job-stop") and page.is_hidden("#job-abort")
    # How far it really got (it said "done, 100 %" after a stop).
    line = page.inner_text("#job-progress-line")
    assert re.fullmatch(r"stopped at \d+ % of the path: the rest was not polished", line), line
    within_width(page, "#job-result", "#job-progress-line")
    with _client(server, tokens, "ada") as c:
        job = c.get(f"{API}/jobs/{job_id}").json()
    assert job["state"] == "stopped"
    assert job["reason"] == shown
    if reason == "abort":  # halted in contact: free the tool for the jobs after this one
        with _client(server, tokens, "ada") as c:
            assert c.post(f"{API}/cell/back-off", json={"distance_mm": 10}).status_code == 200


def test_the_jobs_list_newest_first_with_a_state_filter(
    page: Any, server: Server, tokens: Tokens, no_scene: None
) -> None:
    path_id = _short_path(server, tokens)
    _rid, version_id = _recipe(server, tokens)
    with _client(server, tokens, "ada") as c:
        r = c.post(f"{API}/jobs", json={"path_id": path_id, "recipe_version_id": version_id})
        draft = r.json()["id"]
    login(page, "ada", "/jobs")
    page.wait_for_selector(f'#job-table tr[data-id="{draft}"]')
    ids = [
        int(x)
        for x in page.eval_on_selector_all("#job-table tbody tr", "r => r.map(x => x.dataset.id)")
    ]
    assert ids == sorted(ids, reverse=True) and ids[0] == draft
    page.select_option("#state-filter", "draft")
    page.wait_for_url(re.compile(r"/jobs\?state=draft$"))
    page.wait_for_function(
        "[...document.querySelectorAll('#job-table tbody tr')]"
        ".every(r => r.dataset.state === 'draft')"
    )
    assert page.query_selector(f'#job-table tr[data-id="{draft}"]')
    _shot(page, "jobs")
    page.click(f'#job-table tr[data-id="{draft}"] a')
    page.wait_for_url(f"**/jobs/{draft}")
    page.wait_for_selector("#job-release:not([hidden])")


# --- workpieces -------------------------------------------------------------------------------


def test_upload_a_workpiece_and_set_its_pose(
    page: Any, console: ConsoleLog, server: Server, tokens: Tokens, tmp_path: Path, no_scene: None
) -> None:
    import trimesh

    console.allow("422")  # the refused pose below
    mesh = tmp_path / "plate.stl"
    trimesh.creation.box(extents=(200.0, 150.0, 10.0)).export(mesh)
    login(page, "ada", "/workpieces")
    name = _name("plate")
    page.set_input_files("#upload-file", str(mesh))
    page.fill("#upload-name", name)
    page.click("#upload-submit")
    page.wait_for_url(re.compile(r"/workpieces/\d+$"))
    wp_id = int(page.url.rsplit("/", 1)[1])
    page.wait_for_selector("#mesh-facts dd")
    assert page.inner_text("#workpiece-name") == name
    facts = page.inner_text("#mesh-facts")
    assert "plate.stl" in facts and "12" in facts and "yes" in facts

    page.fill("#pose-z", "high")
    page.click("#pose-save")
    error = page.wait_for_selector('[data-error-for="z"]:not(:empty)')
    assert "number" in error.inner_text()
    page.fill("#pose-x", "650")
    page.fill("#pose-z", "15")
    page.fill("#pose-rz", "1.5708")
    page.click("#pose-save")
    page.wait_for_selector("#toast:not([hidden])")
    page.wait_for_function("document.querySelector('[data-error-for=\"z\"]').textContent === ''")
    with _client(server, tokens, "ada") as c:
        pose = c.get(f"{API}/workpieces/{wp_id}").json()["pose"]
    assert pose == {"x": 650.0, "y": 0.0, "z": 15.0, "rx": 0.0, "ry": 0.0, "rz": 1.5708}
    _shot(page, "workpiece")

    page.goto("/workpieces")
    page.wait_for_selector(f'#workpiece-table tr[data-id="{wp_id}"]')
    _shot(page, "workpieces")
    # A path on it: made here, taught on the teach page.
    page.goto(f"/workpieces/{wp_id}")
    page.fill("#new-path-name", _name("on the plate"))
    page.click("#new-path-submit")
    page.wait_for_url(re.compile(r"/paths/\d+$"))
    page.wait_for_selector(f'.crumbs a[href="/workpieces/{wp_id}"]')


# --- recipes ----------------------------------------------------------------------------------


def test_recipes_create_validate_version_and_compare_as_engineer(
    page: Any, console: ConsoleLog
) -> None:
    console.allow("422")  # the incomplete form below
    login(page, "eng", "/recipes")
    page.wait_for_selector("#recipe-form-force_n")
    name = _name("door panel")
    page.fill("#recipe-name", name)
    page.fill("#recipe-description", "browser test")
    values = {
        "v_max_mm_per_s": "30",
        "t_acc_s": "0.3",
        "t_dec_s": "0.3",
        "abrasive_grit": "240",
        "air_pressure_bar": "4",
        "tool_speed_rpm": "6000",
        "ke_nominal_n_per_m": "5000",
        "approach_speed_mm_per_s": "10",
        "contact_threshold_n": "2",
        "force_ramp_s": "0.3",
        "retract_mm": "5",
        "passes": "1",
    }
    for field, value in values.items():
        page.fill(f"#recipe-form-{field}", value)
    page.select_option("#recipe-form-controller", "polishcell")
    # Without a force (the template filled one in): the API names the field, next to it.
    page.fill("#recipe-form-force_n", "")
    page.click("#recipe-create")
    error = page.wait_for_selector('#recipe-form [data-error-for="force_n"]:not(:empty)')
    assert "required" in error.inner_text().lower()
    page.fill("#recipe-form-force_n", "10")
    page.click("#recipe-validate")
    page.wait_for_selector("#recipe-form .report:not([hidden])")
    text = page.inner_text("#recipe-form .report")
    assert "Runnable" in text and "stable" in text
    _shot(page, "recipes")
    page.click("#recipe-create")
    page.wait_for_url(re.compile(r"/recipes/\d+$"))
    assert page.inner_text("#recipe-name") == name
    page.wait_for_selector('#version-table tr[data-version="1"]')

    # A new version, filled in from version 1: more force.
    assert page.input_value("#new-version-force_n") == "10"
    page.fill("#new-version-force_n", "12")
    page.fill("#new-version-notes", "a little more force")
    page.click("#new-version-create")
    page.wait_for_selector('#version-table tr[data-version="2"]')
    page.click('#version-table tr[data-version="2"] .version-validate')
    page.wait_for_selector("#version-report:not([hidden])")
    report = page.inner_text("#version-report")
    assert "Validation of version 2" in report and "Runnable" in report

    # Compare: version 1 (A) against version 2 (B), the differences marked.
    page.check('#version-table tr[data-version="1"] input[name=a]')
    page.check('#version-table tr[data-version="2"] input[name=b]')
    page.click("#compare-button")
    page.wait_for_url(re.compile(r"\?a=1&b=2#compare$"))
    differing = page.eval_on_selector_all(
        "#compare-table tr.differs", "rows => rows.map(r => r.dataset.field)"
    )
    assert set(differing) == {"force_n", "notes"}
    _shot(page, "recipe-compare")


def test_the_wrong_role_is_refused_and_operators_read_recipes(
    page: Any, console: ConsoleLog, server: Server, tokens: Tokens, no_scene: None
) -> None:
    console.allow("403")  # the refused page's own status
    path_id = _short_path(server, tokens)
    recipe_id, _vid = _recipe(server, tokens)
    login(page, "eng", "/paths")
    response = page.goto(f"/paths/{path_id}")
    assert response.status == 403
    assert page.inner_text("h1") == "Not allowed"
    assert "engineer" in page.inner_text("#error-detail")
    _shot(page, "teach-refused")
    # The engineer may preview the path (no job button: jobs are the operators').
    page.goto(f"/paths/{path_id}/preview")
    page.wait_for_selector("#plan-button")
    assert page.query_selector("#create-job") is None

    login(page, "ada", f"/recipes/{recipe_id}")
    page.wait_for_selector('#version-table tr[data-version="1"]')
    assert page.query_selector("#new-version") is None
    assert page.query_selector(".version-copy") is None
    page.wait_for_selector("#version-detail:not([hidden])")
    # One row a field in words with its unit, in the declared order (none for the duration,
    # which this version leaves out), the controller in words.
    terms = [t.inner_text() for t in page.query_selector_all("#detail-fields dt")]
    values = [d.inner_text() for d in page.query_selector_all("#detail-fields dd")]
    details = dict(zip(terms, values, strict=True))
    assert terms[:2] == ["Contact force (N)", "Cruise speed (mm/s)"]
    assert details["Acceleration time (s)"] == "0.30" and details["Abrasive grit (P…)"] == "P240"
    assert details["Force controller"] == "polishcell (default)"
    assert "Or: duration of the path (s)" not in details and terms[-1] == "Created"
    _shot(page, "recipe")
    page.goto("/recipes")
    page.wait_for_selector(f'#recipe-table tr[data-id="{recipe_id}"]')
    assert page.query_selector("#recipe-form") is None


# --- the 3D view --------------------------------------------------------------------------------


def test_the_pages_embed_the_3d_view(page: Any, server: Server, tokens: Tokens) -> None:
    # Each page's iframe leads to the scene's view of its object.
    import trimesh

    path_id = _short_path(server, tokens)
    _rid, version_id = _recipe(server, tokens)
    with _client(server, tokens, "ada") as c:
        r = c.post(f"{API}/jobs", json={"path_id": path_id, "recipe_version_id": version_id})
        job_id = r.json()["id"]
        box = trimesh.creation.box(extents=(200.0, 150.0, 10.0)).export(file_type="stl")
        r = c.post(f"{API}/workpieces", files={"file": ("plate.stl", box, "model/stl")})
        wp_id = r.json()["id"]
        views = {
            f"/paths/{path_id}": f"/scene/path/{path_id}/",
            f"/paths/{path_id}/preview": f"/scene/plan/{path_id}/",
            f"/paths/{path_id}/preview?recipe_version={version_id}": (
                f"/scene/plan/{path_id}/recipe-version/{version_id}/"
            ),
            f"/jobs/{job_id}": f"/scene/job/{job_id}/",
            f"/workpieces/{wp_id}": f"/scene/workpiece/{wp_id}/",
        }
        for url, target in views.items():
            found = re.search(r'<iframe class="scene"[^>]* src="([^"]+)"', c.get(url).text)
            assert found, url
            r = c.get(html.unescape(found.group(1)), follow_redirects=False)
            assert r.status_code in (302, 303, 307), (url, r.status_code)
            assert r.headers["location"] == target, url
    # And the real thing, drawn, in the teach page, without a console error. (Once: viser in
    # software WebGL takes seconds a page here, and the scene has tests of its own.)
    login(page, "ada", f"/paths/{path_id}")
    page.wait_for_function(
        "document.getElementById('scene').contentWindow.location.pathname === "
        f"'/scene/path/{path_id}/'"
    )
    page.frame_locator("#scene").locator("body").wait_for()
    page.wait_for_timeout(300)
    _shot(page, "teach-3d")
