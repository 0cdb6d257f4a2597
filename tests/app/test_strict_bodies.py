"""Bodies of the routes that move the robot take JSON's own types only: freedrive's ``on`` is
``true`` or ``false`` (not ``"yes"``, ``1`` or ``"true"``), a jog speed is a JSON number (not
``true`` nor ``"20"``). Lax parsing would switch freedrive on, or jog, on a client's bug.

The app here runs a stand-in worker (tests/fakes/worker.py): a body the schema accepts moves
it, one it refuses is a 422 naming the field and the cell stays as it was.
"""

from __future__ import annotations

from typing import Any

import pytest
from fastapi.testclient import TestClient

from app.main import API_PREFIX
from tests.app.api_helpers import locs, problem

CELL = f"{API_PREFIX}/cell"


@pytest.mark.parametrize("value", ["yes", 1, 0, "true", "false", "on", None, 1.0])
def test_freedrive_takes_only_json_booleans(
    client: TestClient, h: dict[str, dict[str, str]], value: Any
) -> None:
    r = client.post(f"{CELL}/freedrive", json={"on": value}, headers=h["operator"])
    assert locs(problem(r, 422)) == {("body", "on")}
    assert _mode(client, h) == "idle"


def _mode(client: TestClient, h: dict[str, dict[str, str]]) -> str:
    mode: str = client.get(CELL, headers=h["operator"]).json()["live"]["mode"]
    return mode


def test_freedrive_with_a_boolean_switches(
    client: TestClient, h: dict[str, dict[str, str]]
) -> None:
    r = client.post(f"{CELL}/freedrive", json={"on": True}, headers=h["operator"])
    assert r.status_code == 200, r.text
    assert r.json()["live"]["mode"] == "freedrive"
    r = client.post(f"{CELL}/freedrive", json={"on": False}, headers=h["operator"])
    assert r.status_code == 200, r.text
    assert r.json()["live"]["mode"] == "idle"


@pytest.mark.parametrize(
    "body",
    [
        {"linear_mm_per_s": [True, 0.0, 0.0]},
        {"linear_mm_per_s": ["20", 0.0, 0.0]},
        {"angular_rad_per_s": [0.0, 0.0, "0.1"]},
        {"angular_rad_per_s": [0.0, False, 0.0]},
    ],
)
def test_jog_speeds_must_be_json_numbers(
    client: TestClient, h: dict[str, dict[str, str]], body: dict[str, Any]
) -> None:
    r = client.post(f"{CELL}/jog", json=body, headers=h["operator"])
    (field,) = body
    assert {loc[:2] for loc in locs(problem(r, 422))} == {("body", field)}
    assert _mode(client, h) == "idle"


def test_jog_speeds_may_be_whole_numbers(client: TestClient, h: dict[str, dict[str, str]]) -> None:
    body = {"linear_mm_per_s": [1, 0, -20], "angular_rad_per_s": [0, 0, 0]}
    r = client.post(f"{CELL}/jog", json=body, headers=h["operator"])
    assert r.status_code == 200, r.text
    assert r.json()["live"]["mode"] == "jog"
