"""``/api/v1/cell/sim/faults`` on the in-process fake worker (which carries the drill out on a
simulated cell of its own, as the worker does): who may, what is refused by field and changes
nothing, the audit, and 404 on a real cell. The drills end to end through a real worker:
tests/app/test_sim_drills.py."""

from __future__ import annotations

from collections.abc import Iterator
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import Engine, select

from app.config.settings import Settings
from app.db import session_scope
from app.main import API_PREFIX, create_app
from app.models import AuditLog
from app.security import create_token, user_by_name
from drivers.sim.devices import SimCell
from tests.app.api_helpers import locs, problem

FAULTS = f"{API_PREFIX}/cell/sim/faults"
Headers = dict[str, dict[str, str]]


def fake_cell(client: TestClient) -> SimCell:
    cell: SimCell = client.app.state.cell.supervisor.cell  # type: ignore[attr-defined]
    return cell


def drill_audit(db: Engine) -> list[tuple[str, str, Any]]:
    with session_scope(db) as s:
        rows = s.scalars(
            select(AuditLog).where(AuditLog.action.like("cell.sim_fault%")).order_by(AuditLog.id)
        ).all()
        return [(r.action, r.object_id or "", r.after) for r in rows]


def test_an_engineer_injects_everyone_reads_an_admin_clears_and_both_are_audited(
    client: TestClient, db: Engine, h: Headers
) -> None:
    r = client.post(FAULTS, json={"fault": "surface_shift", "value": 3.0}, headers=h["engineer"])
    assert r.status_code == 200, r.text
    (drill,) = r.json()["faults"]
    assert drill == {
        "fault": "surface_shift",
        "value": 3.0,
        "unit": "mm",
        "after_s": 0.0,
        "active": True,
        "meaning": "the surface moves this far towards the tool (negative: away)",
    }
    assert fake_cell(client).surface_shift_m == pytest.approx(0.003)  # mm in, m to the cell
    r = client.post(FAULTS, json={"fault": "link_lost", "after_s": 5.0}, headers=h["admin"])
    assert r.status_code == 200, r.text
    assert [(d["fault"], d["active"]) for d in r.json()["faults"]] == [
        ("surface_shift", True),
        ("link_lost", False),
    ]
    for role in ("operator", "mes"):
        r = client.get(FAULTS, headers=h[role])
        assert r.status_code == 200, r.text
        assert len(r.json()["faults"]) == 2 and r.json()["force_true_n"] == 0.0
    r = client.delete(FAULTS, headers=h["admin"])
    assert r.status_code == 200, r.text
    assert r.json()["faults"] == [] and fake_cell(client).injected() == []
    assert fake_cell(client).surface_shift_m == 0.0
    assert drill_audit(db) == [
        ("cell.sim_fault.inject", "sim", {"fault": "surface_shift", "value": 3.0, "after_s": None}),
        ("cell.sim_fault.inject", "sim", {"fault": "link_lost", "value": None, "after_s": 5.0}),
        ("cell.sim_fault.clear", "sim", None),
    ]


@pytest.mark.parametrize("role", ["operator", "mes"])
def test_operators_and_the_mes_may_not_drill(client: TestClient, h: Headers, role: str) -> None:
    for r in (
        client.post(FAULTS, json={"fault": "sensor_nan"}, headers=h[role]),
        client.delete(FAULTS, headers=h[role]),
    ):
        assert "role" in problem(r, 403)["detail"]
    assert fake_cell(client).injected() == []


def test_a_token_needs_the_drill_scope(client: TestClient, db: Engine, h: Headers) -> None:
    with session_scope(db) as s:
        eng = user_by_name(s, "eng")
        assert eng is not None
        _row, token = create_token(s, eng, "no drills", scopes=("cell:read", "recipes:write"))
    narrow = {"Authorization": f"Bearer {token}"}
    r = client.post(FAULTS, json={"fault": "sensor_nan"}, headers=narrow)
    assert "cell:drill" in problem(r, 403)["detail"]
    assert client.get(FAULTS, headers=narrow).status_code == 200


@pytest.mark.parametrize(
    ("body", "field", "message"),
    [
        ({"fault": "force_spike"}, "value", "value: force_spike needs a value in N"),
        ({"fault": "sensor_nan", "value": 1.0}, "value", "value: sensor_nan takes no value"),
        (
            {"fault": "surface_shift", "value": 60.0},
            "value",
            "value: 60 mm is out of range for surface_shift: 0 < |value| ≤ 50 mm",
        ),
        ({"fault": "surface_shift", "value": 0.0}, "value", "out of range"),
        (
            {"fault": "sensor_rate", "value": 500.0},
            "value",
            "value: 500 Hz is not below the sensor's 500 Hz",
        ),
        ({"fault": "force_spike", "value": 2000.0}, "value", "0 < value ≤ 1000 N"),
        ({"fault": "sensor_nan", "after_s": -1.0}, "after_s", None),
        ({"fault": "sensor_nan", "after_s": 601.0}, "after_s", None),
        ({"fault": "sensor_nan", "after_s": "soon"}, "after_s", None),
        ({"fault": "sensor_nan", "value": "1e999"}, "value", None),
        ({"fault": "gremlins"}, "fault", None),
        ({}, "fault", None),
        ({"fault": "sensor_nan", "duration_s": 1.0}, "duration_s", None),
    ],
)
def test_a_bad_drill_is_a_422_naming_the_field_and_changes_nothing(
    client: TestClient,
    db: Engine,
    h: Headers,
    body: dict[str, Any],
    field: str,
    message: str | None,
) -> None:
    found = problem(client.post(FAULTS, json=body, headers=h["engineer"]), 422)
    assert ("body", field) in locs(found), found
    if message is not None:
        assert message in found["detail"], found["detail"]
    assert fake_cell(client).injected() == [] and drill_audit(db) == []


@pytest.fixture
def real_cell(settings: Settings, db: Engine) -> Iterator[TestClient]:
    from tests.fakes.worker import FakeSupervisor

    real = settings.model_copy(update={"cell_config": "ur10e"})
    with TestClient(create_app(real, supervisor_factory=FakeSupervisor)) as c:
        yield c


def test_on_a_real_cell_the_drills_do_not_exist(
    real_cell: TestClient, db: Engine, h: Headers
) -> None:
    for r in (
        real_cell.post(FAULTS, json={"fault": "link_lost"}, headers=h["admin"]),
        real_cell.post(FAULTS, json={"fault": "nonsense"}, headers=h["admin"]),  # 404 first
        real_cell.delete(FAULTS, headers=h["engineer"]),
        real_cell.get(FAULTS, headers=h["operator"]),
    ):
        assert "real robot (ur)" in problem(r, 404)["detail"]
    assert fake_cell(real_cell).injected() == [] and drill_audit(db) == []
    # Still the role first: an operator is refused before learning what the cell is.
    problem(real_cell.post(FAULTS, json={"fault": "link_lost"}, headers=h["operator"]), 403)


def test_without_a_worker_a_drill_is_503(settings: Settings, db: Engine, h: Headers) -> None:
    with TestClient(create_app(settings)) as c:
        r = c.post(FAULTS, json={"fault": "sensor_nan"}, headers=h["engineer"])
        assert "worker is off" in problem(r, 503)["detail"]
    assert drill_audit(db) == []
