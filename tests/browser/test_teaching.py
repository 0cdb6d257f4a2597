"""Teaching in Chromium at 1280×800 and at 800 px (issue 19, "Teaching"): one numbering
(from 1, as in 3D), roll-pitch-yaw in degrees beside the rotation vector, undo of the last
edits, a reorder that gives clicked points the spin of the new travel, and the preview's fit
and fit tolerance with only the warnings that apply.

The 3D view is an empty page (the scene has tests of its own, test_scene_browser.py).
"""

from __future__ import annotations

import math
import re
import uuid
from collections.abc import Iterator
from contextlib import closing
from typing import Any

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from core.poses import matrix_from_rotvec
from tests.browser.conftest import WIDTHS, ConsoleLog, Server, _session, sim_recipe_version
from tests.browser.test_operator_pages import login

API = "/api/v1"
#: Whether the plan's warnings include a code (a JS predicate on the page).
HAS_WARNING = (
    "code => [...document.querySelectorAll('#plan-warnings li')].some(l => l.dataset.code === code)"
)


@pytest.fixture(scope="module", params=sorted(WIDTHS), ids=lambda w: f"{w}px")
def width(request: pytest.FixtureRequest) -> dict[str, int]:
    return WIDTHS[str(request.param)]


@pytest.fixture
def api(server: Server) -> Iterator[Any]:
    """A logged-in API session as ada (operator), for set-up and to read what changed."""
    with closing(_session(server, "ada")) as op:
        yield op


@pytest.fixture
def teach_page(page: Any, width: dict[str, int]) -> Any:
    page.set_viewport_size(width)
    page.route(
        re.compile(r"/scene/"),
        lambda route: route.fulfill(
            status=200, content_type="text/html", body="<!doctype html><title>3D</title>"
        ),
    )
    return page


def _path(api: Any, waypoints: list[dict[str, Any]]) -> int:
    r = api.post(
        f"{API}/paths", json={"name": f"teach {uuid.uuid4().hex[:8]}", "waypoints": waypoints}
    )
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


def _waypoints(api: Any, path_id: int) -> list[dict[str, Any]]:
    rows: list[dict[str, Any]] = api.get(f"{API}/paths/{path_id}").json()["waypoints"]
    return rows


def _rows(page: Any, n: int) -> None:
    page.wait_for_function(f"document.querySelectorAll('#waypoints tbody tr').length === {n}")


def test_numbers_from_1_roll_pitch_yaw_and_undo_of_the_last_edits(
    teach_page: Any, api: Any
) -> None:
    page = teach_page
    # Table 1's first three poses.
    poses = [
        (-761.58, 273.71, 201.17, 1.6850, -1.6046, 0.6381),
        (-751.25, 167.53, 260.11, 1.8299, -1.8496, 0.2826),
        (-758.49, 42.49, 297.31, 2.0191, -2.2469, -0.1053),
    ]
    keys = ("x", "y", "z", "rx", "ry", "rz")
    path_id = _path(api, [{**dict(zip(keys, p, strict=True)), "source": "typed"} for p in poses])
    login(page, "ada", f"/paths/{path_id}")
    _rows(page, 3)

    # One numbering: 1, 2, 3 in the table, as the 3D view labels them.
    numbers = page.eval_on_selector_all(
        "#waypoints tbody td.number", "tds => tds.map(t => t.textContent)"
    )
    assert numbers == ["1", "2", "3"]
    assert page.get_attribute('[data-index="0"] input[name=x]', "aria-label") == "waypoint 1 x (mm)"

    # Roll, pitch, yaw in degrees beside the rotation vector: R = Rz(yaw)·Ry(pitch)·Rx(roll).
    expected = np.degrees(Rotation.from_rotvec(poses[0][3:]).as_euler("xyz"))
    shown = page.inner_text('[data-index="0"] td.rpy')
    assert shown == ", ".join(f"{a:.2f}" for a in expected)
    assert "roll, pitch, yaw" in page.inner_text("#waypoints thead")

    # Undo: a delete, then a move, are put back one at a time, exactly as they were.
    before = _waypoints(api, path_id)
    page.click('[data-index="1"] .wp-delete')
    _rows(page, 2)
    page.click('[data-index="0"] .wp-down')
    page.wait_for_function("document.getElementById('undo').textContent.includes('move')")
    assert page.inner_text("#undo") == "Undo move of waypoint 1 to 2"
    page.click("#undo")
    page.wait_for_function("document.getElementById('undo').textContent.includes('delete')")
    assert [w["x"] for w in _waypoints(api, path_id)] == [poses[0][0], poses[2][0]]
    page.click("#undo")
    _rows(page, 3)
    page.wait_for_function("document.getElementById('undo').disabled")
    after = _waypoints(api, path_id)
    assert [{k: w[k] for k in (*keys, "source")} for w in after] == [
        {k: w[k] for k in (*keys, "source")} for w in before
    ]
    # A change made elsewhere ends the history rather than being overwritten by an undo.
    page.click('[data-index="2"] .wp-delete')
    _rows(page, 2)
    assert not page.is_disabled("#undo")
    r = api.post(
        f"{API}/paths/{path_id}/waypoints", json={**dict(zip(keys, poses[2], strict=True))}
    )
    assert r.status_code == 201, r.text
    _rows(page, 3)  # the list polls every 2 s
    page.wait_for_function("document.getElementById('undo').disabled")


def test_a_reorder_in_the_table_gives_clicked_points_the_new_travels_spin(
    teach_page: Any, api: Any
) -> None:
    """Clicked at (0,0), (100,0), (100,100) mm, tool down: tool x along the travel. Moving
    the last to the front: each point's x follows the travel of the new order."""
    down = {"z": 100.0, "rx": math.pi, "ry": 0.0, "rz": 0.0, "source": "clicked"}
    pts = [{"x": 0.0, "y": 0.0, **down}, {"x": 100.0, "y": 0.0, **down}]
    pts.append({"x": 100.0, "y": 100.0, **down})
    path_id = _path(api, pts)
    page = teach_page
    login(page, "ada", f"/paths/{path_id}")
    _rows(page, 3)
    version = page.inner_text("#path-version")
    page.click('[data-index="2"] .wp-up')
    page.wait_for_function(f"document.getElementById('path-version').textContent !== '{version}'")
    version = page.inner_text("#path-version")
    page.click('[data-index="1"] .wp-up')
    page.wait_for_function(f"document.getElementById('path-version').textContent !== '{version}'")
    rows = _waypoints(api, path_id)
    assert [(w["x"], w["y"]) for w in rows] == [(100.0, 100.0), (0.0, 0.0), (100.0, 0.0)]
    x_axes = [matrix_from_rotvec([w["rx"], w["ry"], w["rz"]])[:, 0] for w in rows]
    travel = [(-1, -1, 0), (-1, -1, 0), (1, 0, 0)]  # leaving the first; arriving at the rest
    for x_axis, t in zip(x_axes, travel, strict=True):
        t_unit = np.array(t, dtype=float) / np.linalg.norm(t)
        np.testing.assert_allclose(x_axis, t_unit, atol=1e-9)
    # And the table shows the new orientations.
    assert page.input_value('[data-index="2"] input[name=rz]') == f"{rows[2]['rz']:.5f}"


def test_the_preview_offers_the_fit_and_its_tolerance_and_warns_only_where_it_applies(
    teach_page: Any, api: Any, server: Server, console: ConsoleLog
) -> None:
    console.allow("422")  # the refused tolerance below
    # Table 1's nine points: "use fit 'composite'" is the advice for them.
    table1 = np.loadtxt(
        "tests/fixtures/paper-table1.csv", delimiter=",", skiprows=1, dtype=np.float64
    )
    keys = ("x", "y", "z", "rx", "ry", "rz")
    path_id = _path(api, [dict(zip(keys, map(float, row), strict=True)) for row in table1])
    with closing(_session(server, "eng")) as eng:
        r = eng.post(
            f"{API}/recipes",
            json={"name": f"preview fit {uuid.uuid4().hex[:8]}", "version": sim_recipe_version()},
        )
        assert r.status_code == 201, r.text
        recipe_id, version_id = int(r.json()["id"]), int(r.json()["version"]["id"])
    page = teach_page
    login(page, "ada", f"/paths/{path_id}/preview?recipe_version={version_id}")
    page.wait_for_selector("#plan-result:not([hidden])")
    codes = page.eval_on_selector_all("#plan-warnings li", "lis => lis.map(l => l.dataset.code)")
    assert "curve_excursion" in codes  # the advice to use fit 'composite'
    # 1682 mm is far longer than 30 mm/s with 0.3 s ramps needs: no "minimum path length".
    assert "min_path_length" not in codes
    assert "min_path_length" not in page.inner_text("#plan-warnings")
    # Every warning in words, without its code name.
    assert "curve_excursion" not in page.inner_text("#plan-warnings")

    # The fit the advice names is on offer, and planning with it follows it.
    page.select_option("#fit-select", "approximate")
    assert page.is_visible("#fit-degree")
    page.fill("#fit-degree", "4")
    page.fill("#fit-tolerance", "1000")
    page.click("#plan-button")
    page.wait_for_selector("#plan-error:not([hidden])")
    error = page.inner_text("#plan-error")  # bad input: the field by its label, and why
    assert error.startswith("Fit tolerance:") and "100" in error, error
    assert "invalid" in (page.get_attribute("#fit-tolerance", "class") or "")
    page.fill("#fit-tolerance", "0.5")
    page.click("#plan-button")
    page.wait_for_function(HAS_WARNING, arg="fit_deviation")
    page.fill("#fit-tolerance", "100")
    page.click("#plan-button")
    page.wait_for_function(f"c => !({HAS_WARNING})(c)", arg="fit_deviation")
    page.select_option("#fit-select", "composite")
    assert not page.is_visible("#fit-degree")
    assert page.is_disabled("#create-job")  # the shown plan is not the composite one
    page.click("#plan-button")
    page.wait_for_function("!document.getElementById('create-job').disabled")
    codes = page.eval_on_selector_all("#plan-warnings li", "lis => lis.map(l => l.dataset.code)")
    assert "min_path_length" not in codes
    # The 3D view shows the plan with that fit.
    assert page.get_attribute("#scene", "src") == (
        f"/scene/?path={path_id}&recipe_version={version_id}&fit=composite"
    )
    # The job is created with the fit that was previewed.
    page.click("#create-job")
    page.wait_for_url(re.compile(r"/jobs/\d+$"))
    job_id = int(page.url.rsplit("/", 1)[1])
    job = api.get(f"{API}/jobs/{job_id}").json()
    assert job["plan_options"]["fit"] == "composite"
    assert job["recipe_id"] == recipe_id
    r = api.post(f"{API}/jobs/{job_id}/cancel", json={"reason": "preview test"})
    assert r.status_code == 200, r.text
