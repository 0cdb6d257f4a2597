"""``/api/v1/limits``: the default row, whole replacement, versions, checks, roles, audit."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import Engine, func, select

from app.config.settings import Settings
from app.db import session_scope
from app.main import API_PREFIX, create_app
from app.models import AuditLog, CellLimits
from app.services import cell_limits as svc
from tests.app.api_helpers import locs as _locs
from tests.app.api_helpers import problem as _problem
from tests.fakes.worker import FakeSupervisor

LIMITS = f"{API_PREFIX}/limits"
READERS = ("operator", "engineer", "admin", "mes")
WRITERS = ("engineer", "admin")
Headers = dict[str, dict[str, str]]
CELLS = Path(__file__).resolve().parents[2] / "app" / "cells"

DEFAULTS: dict[str, Any] = {
    "max_force_n": 100.0,
    "max_speed_mm_per_s": 250.0,
    "max_approach_speed_mm_per_s": 50.0,
    "max_tool_speed_rpm": 12000.0,
    "max_air_pressure_bar": 7.0,
    "max_passes": 20,
    "max_retract_mm": 200.0,
    "control_rate_hz": 500.0,
    "servo_delay_s": 0.024,
    "servo_lag_s": 0.010,
    "ke_min_factor": 0.5,
    "ke_max_factor": 2.0,
}


def _rows(db: Engine) -> tuple[list[tuple[Any, ...]], int]:
    """The limits row(s) and the audit row count: a refused request changes neither."""
    with session_scope(db) as s:
        rows = [
            (r.version, *(getattr(r, f) for f in svc.LIMIT_FIELDS))
            for r in s.scalars(select(CellLimits))
        ]
        n = int(s.scalar(select(func.count()).select_from(AuditLog)) or 0)
    return rows, n


def test_the_start_creates_the_defaults_without_an_audit_row(
    client: TestClient, db: Engine, h: Headers
) -> None:
    rows, n_audit = _rows(db)
    assert rows == [(1, *DEFAULTS.values())]
    with session_scope(db) as s:
        audited = s.scalars(select(AuditLog).where(AuditLog.object_type == svc.OBJECT_TYPE)).all()
        assert audited == []
    r = client.get(LIMITS, headers=h["operator"])
    assert r.status_code == 200, r.text
    body = r.json()
    assert {k: body[k] for k in DEFAULTS} == DEFAULTS
    assert body["version"] == 1
    assert r.headers["etag"] == '"1"'
    assert _rows(db) == ([(1, *DEFAULTS.values())], n_audit)
    # A second read finds the same row.
    assert client.get(LIMITS, headers=h["mes"]).json()["version"] == 1
    assert len(_rows(db)[0]) == 1


def test_put_replaces_and_audits(client: TestClient, db: Engine, h: Headers) -> None:
    client.get(LIMITS, headers=h["engineer"])
    new = {**DEFAULTS, "max_force_n": 60.0, "servo_delay_s": 0.0}
    r = client.put(LIMITS, json={**new, "version": 1}, headers=h["engineer"])
    assert r.status_code == 200, r.text
    assert r.json()["max_force_n"] == 60.0 and r.json()["servo_delay_s"] == 0.0
    assert r.json()["version"] == 2
    assert r.headers["etag"] == '"2"'
    r = client.put(LIMITS, json={**new, "max_passes": 5}, headers={**h["admin"], "If-Match": '"2"'})
    assert r.status_code == 200, r.text
    assert r.json()["max_passes"] == 5 and r.json()["version"] == 3
    got = client.get(LIMITS, headers=h["operator"]).json()
    assert got["max_passes"] == 5 and got["max_force_n"] == 60.0

    with session_scope(db) as s:
        rows = list(
            s.scalars(
                select(AuditLog).where(AuditLog.object_type == "cell_limits").order_by(AuditLog.id)
            )
        )
    assert [(a.action, a.object_type, a.object_id) for a in rows] == [
        ("limits.update", "cell_limits", "1"),
        ("limits.update", "cell_limits", "1"),
    ]
    assert rows[0].before == {**DEFAULTS, "version": 1}
    assert rows[0].after == {**new, "version": 2}
    assert rows[1].before == {**new, "version": 2}
    assert rows[1].after == {**new, "max_passes": 5, "version": 3}


def test_put_creates_the_row_if_nobody_read_it(client: TestClient, h: Headers) -> None:
    r = client.put(LIMITS, json={**DEFAULTS, "max_force_n": 50.0, "version": 1}, headers=h["admin"])
    assert r.status_code == 200, r.text
    assert r.json()["version"] == 2


def test_stale_version_is_a_409_and_changes_nothing(
    client: TestClient, db: Engine, h: Headers
) -> None:
    client.put(LIMITS, json={**DEFAULTS, "version": 1}, headers=h["engineer"])
    before = _rows(db)
    body = _problem(
        client.put(
            LIMITS, json={**DEFAULTS, "max_force_n": 1.0, "version": 1}, headers=h["engineer"]
        ),
        409,
    )
    assert "version 2" in body["detail"]
    _problem(client.put(LIMITS, json=DEFAULTS, headers={**h["engineer"], "If-Match": "1"}), 409)
    # Neither If-Match nor version: 428; both but different: 422; a malformed If-Match: 422.
    _problem(client.put(LIMITS, json=DEFAULTS, headers=h["engineer"]), 428)
    _problem(
        client.put(
            LIMITS, json={**DEFAULTS, "version": 2}, headers={**h["engineer"], "If-Match": "3"}
        ),
        422,
    )
    body = _problem(
        client.put(LIMITS, json=DEFAULTS, headers={**h["engineer"], "If-Match": "abc"}), 422
    )
    assert "If-Match" in body["detail"]
    assert _rows(db) == before


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"max_force_n": 0.0}, "max_force_n"),
        ({"max_speed_mm_per_s": -1.0}, "max_speed_mm_per_s"),
        ({"max_approach_speed_mm_per_s": 0.0}, "max_approach_speed_mm_per_s"),
        ({"max_tool_speed_rpm": 0.0}, "max_tool_speed_rpm"),
        ({"max_air_pressure_bar": -2.0}, "max_air_pressure_bar"),
        ({"max_passes": 0}, "max_passes"),
        ({"max_passes": 10_001}, "max_passes"),
        ({"max_retract_mm": 0.0}, "max_retract_mm"),
        ({"control_rate_hz": 0.0}, "control_rate_hz"),
        ({"control_rate_hz": 1e6}, "control_rate_hz"),
        ({"servo_delay_s": -0.001}, "servo_delay_s"),
        ({"servo_delay_s": 24.0}, "servo_delay_s"),  # milliseconds typed as seconds
        ({"servo_lag_s": -0.01}, "servo_lag_s"),
        ({"ke_min_factor": 0.0}, "ke_min_factor"),
        ({"ke_min_factor": 1.5}, "ke_min_factor"),
        ({"ke_max_factor": 0.9}, "ke_max_factor"),
    ],
)
def test_each_bad_value_is_a_422_naming_it(
    client: TestClient, db: Engine, h: Headers, change: dict[str, Any], field: str
) -> None:
    client.get(LIMITS, headers=h["engineer"])
    before = _rows(db)
    body = _problem(
        client.put(LIMITS, json={**DEFAULTS, **change, "version": 1}, headers=h["engineer"]), 422
    )
    assert _locs(body) == {("body", field)}
    assert _rows(db) == before


def test_bad_types_are_422_with_the_path(client: TestClient, h: Headers) -> None:
    for body, loc in (
        ({**DEFAULTS, "max_force_n": "100", "version": 1}, ("body", "max_force_n")),
        ({**DEFAULTS, "max_passes": 2.5, "version": 1}, ("body", "max_passes")),
        ({**DEFAULTS, "surprise": 1, "version": 1}, ("body", "surprise")),
        ({**DEFAULTS, "version": 0}, ("body", "version")),
        (
            {k: v for k, v in DEFAULTS.items() if k != "servo_lag_s"} | {"version": 1},
            ("body", "servo_lag_s"),
        ),
    ):
        problem = _problem(client.put(LIMITS, json=body, headers=h["engineer"]), 422)
        assert loc in _locs(problem)
    text = '{"max_force_n": NaN}'
    problem = _problem(
        client.put(
            LIMITS, content=text, headers={**h["engineer"], "content-type": "application/json"}
        ),
        422,
    )
    assert ("body", "max_force_n") in _locs(problem)


def test_roles(client: TestClient, db: Engine, h: Headers) -> None:
    for role in READERS:
        assert client.get(LIMITS, headers=h[role]).status_code == 200
    before = _rows(db)
    for role in ("operator", "mes"):
        _problem(client.put(LIMITS, json={**DEFAULTS, "version": 1}, headers=h[role]), 403)
    assert _rows(db) == before
    version = 1
    for role in WRITERS:
        r = client.put(LIMITS, json={**DEFAULTS, "version": version}, headers=h[role])
        assert r.status_code == 200, r.text
        version += 1
    _problem(client.get(LIMITS), 401)
    _problem(client.put(LIMITS, json={**DEFAULTS, "version": version}), 401)


# --- the cell file's caps ---------------------------------------------------------------------


@pytest.mark.parametrize(
    ("change", "words"),
    [
        ({"max_force_n": 200.0}, "max_force_n: 200 N is above the cell file's cap of 150 N"),
        (
            {"max_speed_mm_per_s": 600.0},
            "max_speed_mm_per_s: 600 mm/s is above the cell file's cap of 500 mm/s",
        ),
        (
            {"max_approach_speed_mm_per_s": 501.0},
            "max_approach_speed_mm_per_s: 501 mm/s is above the cell file's cap of 500 mm/s",
        ),
    ],
)
def test_a_limit_above_the_cell_files_cap_is_a_422(
    client: TestClient, db: Engine, h: Headers, change: dict[str, float], words: str
) -> None:
    client.get(LIMITS, headers=h["engineer"])
    before = _rows(db)
    body = _problem(
        client.put(LIMITS, json={**DEFAULTS, **change, "version": 1}, headers=h["engineer"]), 422
    )
    (field,) = change
    assert _locs(body) == {("body", field)}
    assert body["detail"].startswith(words), body["detail"]
    assert "sim.toml" in body["detail"]  # where the cap is set
    assert _rows(db) == before


def test_limits_at_the_cell_files_caps_are_accepted(client: TestClient, h: Headers) -> None:
    at_caps = {
        **DEFAULTS,
        "max_force_n": 150.0,
        "max_speed_mm_per_s": 500.0,
        "max_approach_speed_mm_per_s": 500.0,
    }
    r = client.put(LIMITS, json={**at_caps, "version": 1}, headers=h["engineer"])
    assert r.status_code == 200, r.text


def test_the_caps_are_the_served_cell_files(
    settings: Settings, db: Engine, h: Headers, tmp_path: Path
) -> None:
    text = (CELLS / "sim.toml").read_text(encoding="utf-8")
    assert "force_cap_n = 150.0" in text
    cell = tmp_path / "soft-cell.toml"
    cell.write_text(text.replace("force_cap_n = 150.0", "force_cap_n = 80.0"), encoding="utf-8")
    app = create_app(
        settings.model_copy(update={"cell_config": str(cell)}), supervisor_factory=FakeSupervisor
    )
    with TestClient(app) as client:
        body = _problem(
            client.put(LIMITS, json={**DEFAULTS, "version": 1}, headers=h["engineer"]), 422
        )
        assert body["detail"].startswith(
            "max_force_n: 100 N is above the cell file's cap of 80 N ([limits] force_cap_n in"
        ), body["detail"]
        assert "soft-cell.toml" in body["detail"]
        # The start fitted the stored row to this file's cap already.
        now = client.get(LIMITS, headers=h["engineer"]).json()
        assert now["max_force_n"] == 80.0
        changed = {**DEFAULTS, "max_force_n": 80.0, "version": now["version"]}
        assert client.put(LIMITS, json=changed, headers=h["engineer"]).status_code == 200


def test_the_start_lowers_stored_limits_above_a_smaller_cell_files_caps(
    settings: Settings, db: Engine, h: Headers, tmp_path: Path
) -> None:
    """A row made under a 150 N cell, then served on an 80 N cell: the start lowers it to 80 N
    (audited, no actor), so no recipe validates above the file's cap; the rest stays."""
    with TestClient(create_app(settings, supervisor_factory=FakeSupervisor)) as client:
        wide = {**DEFAULTS, "max_force_n": 140.0, "max_speed_mm_per_s": 300.0, "version": 1}
        assert client.put(LIMITS, json=wide, headers=h["engineer"]).status_code == 200
    text = (CELLS / "sim.toml").read_text(encoding="utf-8")
    cell = tmp_path / "soft-cell.toml"
    cell.write_text(text.replace("force_cap_n = 150.0", "force_cap_n = 80.0"), encoding="utf-8")
    app = create_app(
        settings.model_copy(update={"cell_config": str(cell)}), supervisor_factory=FakeSupervisor
    )
    with TestClient(app) as client:
        body = client.get(LIMITS, headers=h["engineer"]).json()
        assert body["max_force_n"] == 80.0
        assert body["max_speed_mm_per_s"] == 300.0
        assert body["version"] == 3
    with session_scope(db) as s:
        row = s.scalars(select(AuditLog).order_by(AuditLog.id.desc())).first()
        assert row is not None
        assert (row.action, row.actor_id) == ("limits.fit_to_cell", None)
        assert row.before is not None and row.after is not None
        assert (row.before["max_force_n"], row.after["max_force_n"]) == (140.0, 80.0)
        assert "soft-cell.toml" in row.after["reason"]
