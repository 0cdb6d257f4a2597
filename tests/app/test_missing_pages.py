"""The pages issue 19 found missing, as the server renders them: the cell's file in words and
units with its payload calibration, the 403 and 404 pages in the app's layout, and who may
open the users and audit pages."""

from __future__ import annotations

import re
from collections.abc import Iterator
from dataclasses import fields
from pathlib import Path

import pytest
from fastapi.testclient import TestClient
from scipy.spatial.transform import Rotation
from sqlalchemy import Engine

from app.cli.calibrate import read_calibration
from app.config.cell import CELLS_DIR, LIMIT_KEYS
from app.config.settings import Settings
from app.main import API_PREFIX, create_app
from app.services.cell_limits import LimitsData
from app.worker.limits import SafetyLimits
from tests.app.test_calibrate import cli, write_readings
from web.cell_page import LIMIT_LABELS, RECIPE_LIMIT_LABELS

Headers = dict[str, dict[str, str]]


def test_every_safety_limit_has_a_plain_name_and_unit() -> None:
    # A limit added to SafetyLimits must not reach the cell page as a code name (or crash it).
    assert set(LIMIT_LABELS) == {f.name for f in fields(SafetyLimits)}
    for name, (label, unit, _scale) in LIMIT_LABELS.items():
        assert "_" not in label and unit, name
    # And the engineers' limits for recipes, shown beside them.
    assert set(RECIPE_LIMIT_LABELS) == {f.name for f in fields(LimitsData)}


@pytest.fixture
def calibrated_cell(tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> Path:
    """The built-in sim cell with its [payload] replaced by calibrate-payload's output."""
    readings = write_readings(tmp_path / "r.csv", Rotation.random(9, random_state=4), seed=4)
    assert cli(["calibrate-payload", f"--readings={readings}"]) == 0
    fitted = capsys.readouterr().out
    text = (CELLS_DIR / "sim.toml").read_text()
    start = text.index("\n[payload]") + 1
    end = text.index("\n[limits]") + 1
    cell = tmp_path / "calibrated.toml"
    cell.write_text(text[:start] + fitted + "\n\n" + text[end:])
    return cell


def test_the_calibration_comments_read_back(calibrated_cell: Path) -> None:
    found = read_calibration(calibrated_cell.read_text())
    assert found is not None
    assert (found.readings, found.orientations) == (9, 9)
    assert 0 < found.residual_force_n < 1 and 0 < found.residual_torque_nm < 1
    assert found.readings_file.endswith("r.csv")
    assert read_calibration((CELLS_DIR / "sim.toml").read_text()) is None


@pytest.fixture
def calibrated_client(
    settings: Settings, db: Engine, calibrated_cell: Path
) -> Iterator[TestClient]:
    from tests.fakes.worker import FakeSupervisor

    served = settings.model_copy(update={"cell_config": str(calibrated_cell)})
    with TestClient(create_app(served, supervisor_factory=FakeSupervisor)) as c:
        yield c


def test_the_cell_page_shows_the_file_in_words_and_units(
    calibrated_client: TestClient, h: Headers
) -> None:
    for role in ("operator", "engineer", "admin"):
        assert calibrated_client.get("/cell", headers=h[role]).status_code == 200, role
    r = calibrated_client.get("/cell", headers=h["operator"])
    html = r.text
    # The tool, the rate and a limit, each with its unit, from the served file.
    assert re.search(
        r"Tool centre point in the flange frame: position.*?<td>0, 0, 180</td><td>mm</td>",
        html,
        re.S,
    )
    assert re.search(r"Control rate</th><td>500</td><td>Hz</td>", html)
    assert re.search(r"Force cap along the tool axis</th><td>150</td><td>N</td>", html)
    assert re.search(
        r"Workspace box, lower corner.*?<td>-1300, -1300, -200</td><td>mm</td>", html, re.S
    )
    # The payload as fitted, and the fit's results.
    assert re.search(r"Mass after the sensor</th><td>1\.3\d*</td><td>kg</td>", html)
    assert 'id="cell-calibration"' in html
    assert re.search(r"Readings</th><td>9</td>", html)
    assert "Force residual, RMS" in html
    # The engineers' limits for recipes, as stored (the defaults here).
    assert re.search(r"Largest contact force a recipe may ask for</th><td>100</td><td>N</td>", html)
    # No code names: no key of the file's [limits] or of the stored limits is on the page.
    for key in [*LIMIT_KEYS, *RECIPE_LIMIT_LABELS]:
        assert key not in html, key


def test_a_cell_without_calibration_says_so(client: TestClient, h: Headers) -> None:
    html = client.get("/cell", headers=h["operator"]).text
    assert 'id="cell-no-calibration"' in html and 'id="cell-calibration"' not in html


def _path(client: TestClient, h: Headers) -> int:
    point = {"x": 400.0, "y": -100.0, "z": 290.0, "rx": 0.0, "ry": 3.14159, "rz": 0.0}
    r = client.post(
        f"{API_PREFIX}/paths", json={"name": "p", "waypoints": [point]}, headers=h["operator"]
    )
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


def test_403_and_404_pages_keep_the_header_and_say_where_to_go(
    client: TestClient, h: Headers
) -> None:
    path_id = _path(client, h)
    r = client.get(f"/paths/{path_id}", headers=h["engineer"])
    assert r.status_code == 403
    assert 'id="header"' in r.text and 'href="/reports"' in r.text
    assert "This page is for operators and admins" in r.text
    assert "teaching moves the robot" in r.text and "signed in as eng, a process engineer" in r.text
    assert f'id="error-instead" href="/paths/{path_id}/preview"' in r.text
    for url in ("/no-such-page", "/jobs/999"):
        r = client.get(url, headers=h["operator"])
        assert r.status_code == 404 and "Not found" in r.text, url
        assert 'id="header"' in r.text and 'id="who-user">ada<' in r.text, url
    # Signed out, a 404 page has no header (nobody to show it for); the API stays problem+json.
    r = client.get("/no-such-page")
    assert r.status_code == 404 and 'id="header"' not in r.text
    r = client.get(f"{API_PREFIX}/no-such-thing", headers=h["operator"])
    assert r.status_code == 404 and r.headers["content-type"] == "application/problem+json"


def test_the_start_up_log_gives_no_address_but_the_application_s(
    settings: Settings, db: Engine, capfd: pytest.CaptureFixture[str]
) -> None:
    from tests.fakes.worker import FakeSupervisor

    served = settings.model_copy(update={"scene": True})
    app = create_app(served, supervisor_factory=FakeSupervisor)
    with TestClient(app):
        port = app.state.scene.port
    out, err = capfd.readouterr()
    # viser's banner gave its loopback address ("HTTP  http://127.0.0.1:PORT"), and a line
    # when it stopped; the service's log has neither.
    assert str(port) not in out + err
    assert "viser" not in out + err


def test_the_users_and_audit_pages_are_the_admins(client: TestClient, h: Headers) -> None:
    for url in ("/users", "/audit"):
        r = client.get(url, headers=h["admin"])
        assert r.status_code == 200, url
        assert 'href="/users"' in r.text and 'href="/audit"' in r.text
        for role in ("operator", "engineer"):
            r = client.get(url, headers=h[role])
            assert r.status_code == 403, (url, role)
            assert "This page is for admins" in r.text and 'id="header"' in r.text
            # The navigation offers only what the role may open.
            assert 'href="/users"' not in r.text.split("<main>")[0]
    users = client.get("/users", headers=h["admin"]).text
    # Each role's scopes in words, for the token form; no scope's code name as its label.
    assert "change jobs" in users and "read the audit log" in users
