"""The latched fault through the API on the served simulated cell (issue 19): ``GET /cell``
names it with since when; ``POST /cell/fault/reset`` answers 409 naming every condition not
met, then clears it (audited: who and when); ``POST /cell/back-off`` frees a pressing tool;
``POST /cell/abort`` halts a job at once. A real worker process, the drills API for the fault
(the service fixture of tests/app/test_sim_drills.py)."""

from __future__ import annotations

from datetime import UTC, datetime, timedelta

from sqlalchemy import select

from app.db import session_scope
from app.models import AuditLog, User
from tests.app import test_sim_drills
from tests.app.test_cell_jobs import _finished, _wait
from tests.app.test_sim_drills import (
    CELL,
    FAULTS,
    RESTING_N,
    Service,
    _connected,
    _lift,
    _true_force,
    polishing_job,
)

#: One served cell with its worker for this module, as test_sim_drills has.
service = test_sim_drills.service


def test_bad_bodies_and_no_fault_change_nothing(service: Service) -> None:
    c, op = service.client, service.operator
    _connected(service)
    r = c.post(f"{CELL}/fault/reset", headers=op)
    assert r.status_code == 409 and r.json()["detail"] == "there is no fault to reset", r.text
    assert r.headers["content-type"] == "application/problem+json"
    for bad in (0, -1, 50.5, "10", True, None):
        r = c.post(f"{CELL}/back-off", json={"distance_mm": bad}, headers=op)
        assert r.status_code == 422, (bad, r.text)
        assert "distance_mm" in r.text
    r = c.post(f"{CELL}/back-off", json={"distance_mm": 5, "speed": 1}, headers=op)
    assert r.status_code == 422
    # Cell control is for operators and admins.
    assert c.post(f"{CELL}/fault/reset", headers=service.engineer).status_code == 403
    assert c.post(f"{CELL}/back-off", json={}, headers=service.engineer).status_code == 403
    assert c.get(CELL, headers=op).json()["live"]["mode"] == "idle"


def test_a_fault_is_shown_and_reset_only_once_the_robot_and_the_tool_are_free(
    service: Service,
) -> None:
    c, op = service.client, service.operator
    job_id = polishing_job(service)
    r = c.post(FAULTS, json={"fault": "protective_stop"}, headers=service.engineer)
    assert r.status_code == 200, r.text
    job = _finished(c, op, job_id, timeout_s=30.0)
    assert job["state"] == "failed"

    def faulted() -> dict[str, object] | None:
        body = c.get(CELL, headers=op).json()
        return body if body["fault"] and body["live"]["safety"] == "protective_stop" else None

    body = _wait(faulted, 5.0, "the fault on GET /cell")
    fault = body["fault"]
    assert "protective stop" in fault["reason"] and fault["job_id"] == job_id
    since = datetime.fromisoformat(fault["since"])
    assert abs(datetime.now(UTC) - since) < timedelta(seconds=30)
    assert body["contact_threshold_n"] == 2.0
    assert _true_force(service) > 5.0  # the arm could not back off: the tool still presses

    r = c.post(f"{CELL}/fault/reset", headers=op)
    assert r.status_code == 409, r.text
    detail = r.json()["detail"]
    assert "the robot is in protective stop: clear it on the robot first" in detail
    assert "back it off first" in detail
    r = c.post(f"{CELL}/back-off", json={"distance_mm": 10}, headers=op)
    assert r.status_code == 409 and "the robot cannot move" in r.json()["detail"]

    assert c.delete(FAULTS, headers=service.engineer).status_code == 200
    _wait(lambda: c.get(CELL, headers=op).json()["live"]["safety"] == "normal", 2.0, "normal")
    r = c.post(f"{CELL}/fault/reset", headers=op)
    assert r.status_code == 409 and "protective stop" not in r.json()["detail"], r.text
    assert "back it off first" in r.json()["detail"]

    r = c.post(f"{CELL}/back-off", json={"distance_mm": 10}, headers=op)
    assert r.status_code == 200, r.text
    _wait(lambda: _true_force(service) <= RESTING_N, 5.0, "the tool off the part")
    _wait(lambda: c.get(CELL, headers=op).json()["live"]["mode"] == "idle", 5.0, "idle")
    r = c.post(f"{CELL}/fault/reset", headers=op)
    assert r.status_code == 200, r.text
    assert r.json()["fault"] is None
    assert c.get(CELL, headers=op).json()["fault"] is None
    with session_scope(service.db) as s:
        row = s.scalars(
            select(AuditLog).where(AuditLog.action == "cell.fault_reset").order_by(AuditLog.id)
        ).all()[-1]
        actor = s.get(User, row.actor_id)
        assert actor is not None and actor.username == "ada"
        assert row.before is not None and "protective stop" in row.before["fault"]
        assert abs(datetime.now(UTC) - row.at.replace(tzinfo=UTC)) < timedelta(seconds=30)
        backs = s.scalars(select(AuditLog).where(AuditLog.action == "cell.back_off")).all()
        assert backs and backs[-1].after == {
            "distance_mm": 10.0,
            "force_before_n": backs[-1].after["force_before_n"],
        }


def test_abort_from_the_cell_halts_the_job_at_once(service: Service) -> None:
    c, op = service.client, service.operator
    job_id = polishing_job(service)
    r = c.post(f"{CELL}/abort", headers=op)
    assert r.status_code == 200, r.text
    job = _finished(c, op, job_id, timeout_s=10.0)
    assert (job["state"], job["reason"]) == ("stopped", "aborted")
    # The tool was left pressing: the back-off frees it.
    assert _true_force(service) > RESTING_N
    assert c.post(f"{CELL}/back-off", json={"distance_mm": 10}, headers=op).status_code == 200
    _wait(lambda: _true_force(service) <= RESTING_N, 5.0, "the tool off the part")
    _lift(service)
