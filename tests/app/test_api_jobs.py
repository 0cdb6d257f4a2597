"""``/api/v1/jobs``: creation, idempotency, release, cancel, filters, roles and the audit log."""

from __future__ import annotations

import math
from datetime import UTC, datetime
from pathlib import Path
from typing import Any, get_args

import numpy as np
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from sqlalchemy import Engine, func, select

from app.api.deps import route_permissions
from app.api.job_schemas import JobState
from app.config.settings import Settings
from app.db import session_scope
from app.formats.pose_csv import parse_ur_poses_csv
from app.main import API_PREFIX, create_app
from app.models import (
    JOB_STATES,
    AuditLog,
    CellLimits,
    Job,
    JobTransition,
    Recipe,
    RecipeVersion,
)
from app.security import user_by_name
from app.services import jobs as svc
from app.services.common import ConflictError
from tests.app.api_helpers import locs as _locs
from tests.app.api_helpers import problem as _problem
from tests.app.test_api_paths import PATHS, TABLE1, _wp

JOBS = f"{API_PREFIX}/jobs"
Headers = dict[str, dict[str, str]]
READERS = ("operator", "engineer", "admin", "mes")
WRITERS = ("operator", "admin", "mes")


def _recipe_version(db: Engine, name: str = "P240 finish", **values: Any) -> int:
    with session_scope(db) as s:
        rv = RecipeVersion(
            recipe=Recipe(name=name),
            version=1,
            force_n=20.0,
            v_max_mm_per_s=20.0,
            t_acc_s=1.0,
            t_dec_s=1.0,
            abrasive_grit=240,
            air_pressure_bar=4.0,
            tool_speed_rpm=6000.0,
            controller="constant-relative",
            # The defaults (1 kg, 40 N·s/m) are unstable behind the cell's 24 ms servo delay.
            controller_gains={"mass_kg": 10.0, "damping_n_s_per_m": 2000.0},
            ke_nominal_n_per_m=5000.0,
            approach_speed_mm_per_s=10.0,
            contact_threshold_n=2.0,
            force_ramp_s=1.0,
            retract_mm=20.0,
        )
        for key, value in values.items():
            setattr(rv, key, value)
        s.add(rv)
        s.flush()
        return rv.id


def _path(client: TestClient, headers: dict[str, str], n: int = 3) -> int:
    r = client.post(
        PATHS,
        json={"name": "stroke", "waypoints": [_wp(50.0 * i) for i in range(n)]},
        headers=headers,
    )
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


@pytest.fixture
def rv(db: Engine) -> int:
    return _recipe_version(db)


@pytest.fixture
def pid(client: TestClient, h: Headers) -> int:
    return _path(client, h["operator"])


def _create(
    client: TestClient,
    headers: dict[str, str],
    path_id: int,
    recipe_version_id: int,
    key: str | None = None,
    status: int = 201,
    **body: Any,
) -> dict[str, Any]:
    extra = {} if key is None else {"Idempotency-Key": key}
    r = client.post(
        JOBS,
        json={"path_id": path_id, "recipe_version_id": recipe_version_id, **body},
        headers={**headers, **extra},
    )
    assert r.status_code == status, r.text
    out: dict[str, Any] = r.json()
    return out


def _locked(db: Engine, version_id: int) -> bool:
    with session_scope(db) as s:
        version = s.get(RecipeVersion, version_id)
        assert version is not None
        return version.locked


def _job_audit(db: Engine) -> list[AuditLog]:
    with session_scope(db) as s:
        return list(
            s.scalars(select(AuditLog).where(AuditLog.object_type == "job").order_by(AuditLog.id))
        )


def _stored(db: Engine) -> tuple[int, int, int, list[bool]]:
    """Jobs, transitions, audit rows and the locked flags: a refused request changes none."""
    with session_scope(db) as s:

        def count(model: Any) -> int:
            return int(s.scalar(select(func.count()).select_from(model)) or 0)

        locked = list(s.scalars(select(RecipeVersion.locked).order_by(RecipeVersion.id)))
        return count(Job), count(JobTransition), count(AuditLog), locked


def _user_id(db: Engine, name: str) -> int:
    with session_scope(db) as s:
        user = user_by_name(s, name)
        assert user is not None
        return user.id


# --- create, release, cancel ------------------------------------------------------------------


def test_create_release_cancel(
    client: TestClient, db: Engine, h: Headers, pid: int, rv: int
) -> None:
    assert not _locked(db, rv)
    r = client.post(
        JOBS,
        json={"path_id": pid, "recipe_version_id": rv, "mes_reference": "WO-1"},
        headers=h["operator"],
    )
    assert r.status_code == 201, r.text
    job = r.json()
    jid = job["id"]
    assert r.headers["location"] == f"{JOBS}/{jid}"
    assert "idempotent-replayed" not in r.headers
    assert job["state"] == "draft"
    assert job["phase"] is None
    assert (job["path_id"], job["path_version"]) == (pid, 1)
    assert job["recipe_version_id"] == rv
    assert job["recipe_version"] == 1
    assert job["mes_reference"] == "WO-1"
    assert job["cell"] == "sim"
    assert job["created_by"] == "ada"
    assert job["started_at"] is None and job["finished_at"] is None
    assert job["waypoints"] == [[50.0 * i, 1.0, 2.0, 0.0, 0.0, 0.1] for i in range(3)]
    assert job["plan_options"] == {
        "fit": "interpolate",
        "degree": None,
        "timing": "accurate",
        "spin": "fixed",
        "rate_hz": 500.0,
    }
    summary = job["plan_summary"]
    assert summary["length_mm"] == pytest.approx(100.0, abs=1e-6)
    # 20 mm/s with 1 s ramps: length / v + (t_acc + t_dec) / 2.
    assert summary["duration_s"] == pytest.approx(100.0 / 20.0 + 1.0, abs=1e-3)
    assert summary["samples"] > 0
    assert isinstance(summary["warnings"], list)
    assert [(t["from_state"], t["to_state"], t["reason"]) for t in job["transitions"]] == [
        (None, "draft", "created by ada")
    ]
    assert _locked(db, rv)
    with session_scope(db) as s:
        recipe_id = s.get(RecipeVersion, rv).recipe_id  # type: ignore[union-attr]
    assert job["recipe_id"] == recipe_id
    assert client.get(f"{JOBS}/{jid}", headers=h["mes"]).json() == job

    r = client.post(f"{JOBS}/{jid}/release", headers=h["mes"])
    assert r.status_code == 200, r.text
    ready = r.json()
    assert ready["state"] == "ready"
    assert ready["reason"] == "released by line"
    assert [t["to_state"] for t in ready["transitions"]] == ["draft", "ready"]
    assert ready["transitions"][1]["from_state"] == "draft"
    assert ready["finished_at"] is None
    body = _problem(client.post(f"{JOBS}/{jid}/release", headers=h["operator"]), 409)
    assert "ready" in body["detail"]

    r = client.post(f"{JOBS}/{jid}/cancel", json={"reason": "wrong part"}, headers=h["admin"])
    assert r.status_code == 200, r.text
    cancelled = r.json()
    assert cancelled["state"] == "cancelled"
    assert cancelled["reason"] == "cancelled by root: wrong part"
    assert cancelled["finished_at"] is not None
    assert cancelled["started_at"] is None
    assert [(t["from_state"], t["to_state"]) for t in cancelled["transitions"]] == [
        (None, "draft"),
        ("draft", "ready"),
        ("ready", "cancelled"),
    ]
    assert cancelled["transitions"][2]["reason"] == "cancelled by root: wrong part"

    before = _stored(db)
    body = _problem(client.post(f"{JOBS}/{jid}/cancel", headers=h["operator"]), 409)
    assert "cancelled" in body["detail"]
    body = _problem(client.post(f"{JOBS}/{jid}/release", headers=h["operator"]), 409)
    assert "cancelled" in body["detail"]
    assert _stored(db) == before

    rows = _job_audit(db)
    assert [r.action for r in rows] == ["job.create", "job.release", "job.cancel"]
    assert {r.object_id for r in rows} == {str(jid)}
    assert [r.actor_id for r in rows] == [
        _user_id(db, "ada"),
        _user_id(db, "line"),
        _user_id(db, "root"),
    ]
    create, release, cancel = rows
    assert create.before is None
    assert create.after is not None
    assert create.after["state"] == "draft"
    assert create.after["path_version"] == 1
    assert create.after["mes_reference"] == "WO-1"
    assert (release.before, release.after) == (
        {"state": "draft", "reason": "created by ada"},
        {"state": "ready", "reason": "released by line"},
    )
    assert cancel.before is not None and cancel.after is not None
    assert (cancel.before["state"], cancel.after["state"]) == ("ready", "cancelled")


def test_cancel_a_draft_without_a_body(
    client: TestClient, db: Engine, h: Headers, pid: int, rv: int
) -> None:
    jid = _create(client, h["mes"], pid, rv)["id"]
    r = client.post(f"{JOBS}/{jid}/cancel", headers=h["mes"])
    assert r.status_code == 200, r.text
    assert r.json()["state"] == "cancelled"
    assert r.json()["reason"] == "cancelled by line"
    assert [(t["from_state"], t["to_state"]) for t in r.json()["transitions"]] == [
        (None, "draft"),
        ("draft", "cancelled"),
    ]
    # A cancelled job stays cancelled: it cannot be released either.
    _problem(client.post(f"{JOBS}/{jid}/release", headers=h["mes"]), 409)


def test_cancel_reason_is_validated(
    client: TestClient, db: Engine, h: Headers, pid: int, rv: int
) -> None:
    jid = _create(client, h["operator"], pid, rv)["id"]
    before = _stored(db)
    for body, loc in (
        ({"reason": ""}, ("body", "reason")),
        ({"reason": "   "}, ("body", "reason")),
        ({"reason": "x" * 1001}, ("body", "reason")),
        ({"reason": "bad\x00part"}, ("body", "reason")),
        ({"why": "x"}, ("body", "why")),
    ):
        problem = _problem(
            client.post(f"{JOBS}/{jid}/cancel", json=body, headers=h["operator"]), 422
        )
        assert loc in _locs(problem), body
    assert _stored(db) == before


def test_unknown_job_ids_are_404(client: TestClient, h: Headers) -> None:
    for method, url in (
        ("GET", f"{JOBS}/999"),
        ("POST", f"{JOBS}/999/release"),
        ("POST", f"{JOBS}/999/cancel"),
        # Beyond the 32-bit ids of the schema: still a 404, not a database error.
        ("GET", f"{JOBS}/{2**40}"),
        ("POST", f"{JOBS}/{2**63}/cancel"),
        ("GET", f"{JOBS}/0"),
    ):
        _problem(client.request(method, url, headers=h["admin"]), 404)
    _problem(client.get(f"{JOBS}/abc", headers=h["admin"]), 422)


def test_the_job_keeps_its_snapshot_when_the_path_is_edited(
    client: TestClient, db: Engine, h: Headers, pid: int, rv: int
) -> None:
    job = _create(client, h["operator"], pid, rv)
    etag = client.get(f"{PATHS}/{pid}", headers=h["operator"]).headers["ETag"]
    r = client.put(
        f"{PATHS}/{pid}/waypoints",
        json=[_wp(0.0), _wp(10.0), _wp(20.0), _wp(30.0)],
        headers={**h["operator"], "If-Match": etag},
    )
    assert r.status_code == 200, r.text
    got = client.get(f"{JOBS}/{job['id']}", headers=h["operator"]).json()
    assert got["waypoints"] == job["waypoints"]
    assert len(got["waypoints"]) == 3
    assert got["path_version"] == 1
    assert got["plan_summary"] == job["plan_summary"]
    released = client.post(f"{JOBS}/{job['id']}/release", headers=h["operator"]).json()
    assert released["state"] == "ready"
    assert "now at version 2" in released["reason"]
    assert "snapshot of version 1" in released["reason"]
    # A new job takes the path as it is now.
    again = _create(client, h["operator"], pid, rv)
    assert again["path_version"] == 2
    assert len(again["waypoints"]) == 4


def test_a_path_a_job_used_cannot_be_deleted(
    client: TestClient, db: Engine, h: Headers, pid: int, rv: int
) -> None:
    _create(client, h["operator"], pid, rv)
    r = client.delete(f"{PATHS}/{pid}", headers=h["operator"])
    assert r.status_code == 409, r.text
    assert "used by 1 job" in r.json()["detail"]
    assert client.get(f"{PATHS}/{pid}", headers=h["operator"]).status_code == 200
    unused = _path(client, h["operator"])
    assert client.delete(f"{PATHS}/{unused}", headers=h["operator"]).status_code == 204


def test_create_with_cell_and_plan_options(
    client: TestClient, db: Engine, h: Headers, rv: int
) -> None:
    pid = _path(client, h["operator"], n=6)
    job = _create(
        client,
        h["operator"],
        pid,
        rv,
        cell="cell-1.a_B",
        mes_reference="Auftrag Ä-1 / Op 20",
        plan={"fit": "approximate", "degree": 3, "rate_hz": 100},
    )
    assert job["cell"] == "cell-1.a_B"
    assert job["mes_reference"] == "Auftrag Ä-1 / Op 20"
    assert job["plan_options"] == {
        "fit": "approximate",
        "degree": 3,
        "timing": "accurate",
        "spin": "fixed",
        "rate_hz": 100.0,
    }
    # 250 mm at 20 mm/s with 1 s ramps is 13.5 s; at 100 Hz, both ends included.
    assert job["plan_summary"]["duration_s"] == pytest.approx(13.5, abs=1e-3)
    assert job["plan_summary"]["samples"] == pytest.approx(1351, abs=1)


# --- refusals ---------------------------------------------------------------------------------


def test_create_validates_the_body(
    client: TestClient, db: Engine, h: Headers, pid: int, rv: int
) -> None:
    before = _stored(db)
    base = {"path_id": pid, "recipe_version_id": rv}
    cases: list[tuple[dict[str, Any], tuple[Any, ...]]] = [
        ({"recipe_version_id": rv}, ("body", "path_id")),
        ({"path_id": pid}, ("body", "recipe_version_id")),
        ({**base, "path_id": "1"}, ("body", "path_id")),
        ({**base, "path_id": True}, ("body", "path_id")),
        ({**base, "path_id": 0}, ("body", "path_id")),
        ({**base, "path_id": 2**31}, ("body", "path_id")),
        ({**base, "recipe_version_id": 2**63}, ("body", "recipe_version_id")),
        ({**base, "cell": ""}, ("body", "cell")),
        ({**base, "cell": "x" * 65}, ("body", "cell")),
        ({**base, "cell": "cell 1"}, ("body", "cell")),
        ({**base, "mes_reference": ""}, ("body", "mes_reference")),
        ({**base, "mes_reference": "   "}, ("body", "mes_reference")),
        ({**base, "mes_reference": "x" * 256}, ("body", "mes_reference")),
        # PostgreSQL's text cannot hold NUL: refused before it gets there.
        ({**base, "mes_reference": "WO\x001"}, ("body", "mes_reference")),
        ({**base, "mes_reference": "WO\n1"}, ("body", "mes_reference")),
        ({**base, "plan": {"fit": "spline"}}, ("body", "plan", "fit")),
        ({**base, "plan": {"rate_hz": 0}}, ("body", "plan", "rate_hz")),
        ({**base, "plan": {"rate_hz": "500"}}, ("body", "plan", "rate_hz")),
        ({**base, "plan": {"v_max_mm_per_s": 10}}, ("body", "plan", "v_max_mm_per_s")),
        ({**base, "state": "ready"}, ("body", "state")),
    ]
    for body, loc in cases:
        problem = _problem(client.post(JOBS, json=body, headers=h["operator"]), 422)
        assert loc in _locs(problem), body
    _problem(
        client.post(
            JOBS,
            content=b"{not json",
            headers={**h["operator"], "content-type": "application/json"},
        ),
        422,
    )
    assert _stored(db) == before


def test_unknown_path_or_recipe_version_is_422_naming_the_field(
    client: TestClient, db: Engine, h: Headers, pid: int, rv: int
) -> None:
    before = _stored(db)
    body = _problem(
        client.post(JOBS, json={"path_id": 999, "recipe_version_id": rv}, headers=h["operator"]),
        422,
    )
    assert _locs(body) == {("body", "path_id")}
    assert "no path 999" in body["detail"]
    body = _problem(
        client.post(JOBS, json={"path_id": pid, "recipe_version_id": 999}, headers=h["operator"]),
        422,
    )
    assert _locs(body) == {("body", "recipe_version_id")}
    assert _stored(db) == before


def test_a_path_with_one_waypoint_is_422(
    client: TestClient, db: Engine, h: Headers, rv: int
) -> None:
    pid = _path(client, h["operator"], n=1)
    empty = _path(client, h["operator"], n=0)
    before = _stored(db)
    for path_id in (pid, empty):
        body = _problem(
            client.post(
                JOBS, json={"path_id": path_id, "recipe_version_id": rv}, headers=h["operator"]
            ),
            422,
        )
        assert _locs(body) == {("body", "path_id")}
        assert "at least 2" in body["detail"]
    assert _stored(db) == before


def test_a_recipe_the_limits_refuse_is_422_and_stores_nothing(
    client: TestClient, db: Engine, h: Headers, pid: int, rv: int
) -> None:
    with session_scope(db) as s:
        limits = s.get(CellLimits, 1)  # made when the service started
        assert limits is not None
        limits.max_force_n = 10.0
    before = _stored(db)
    assert before[3] == [False]
    body = _problem(
        client.post(JOBS, json={"path_id": pid, "recipe_version_id": rv}, headers=h["operator"]),
        422,
    )
    locs = _locs(body)
    assert locs
    assert all(loc[:2] == ("body", "recipe_version_id") for loc in locs), locs
    assert "force" in body["detail"]
    assert _stored(db) == before
    assert not _locked(db, rv)
    assert _job_audit(db) == []


def test_release_rechecks_the_limits(
    client: TestClient, db: Engine, h: Headers, pid: int, rv: int
) -> None:
    jid = _create(client, h["operator"], pid, rv)["id"]
    with session_scope(db) as s:
        limits = s.get(CellLimits, 1)
        if limits is None:
            s.add(CellLimits(id=1, max_force_n=10.0))
        else:
            limits.max_force_n = 10.0
    before = _stored(db)
    body = _problem(client.post(f"{JOBS}/{jid}/release", headers=h["operator"]), 409)
    assert "force" in body["detail"]
    assert _stored(db) == before
    assert client.get(f"{JOBS}/{jid}", headers=h["operator"]).json()["state"] == "draft"
    # A draft that may not run can still be withdrawn.
    r = client.post(f"{JOBS}/{jid}/cancel", headers=h["operator"])
    assert r.json()["state"] == "cancelled"


def test_a_plan_the_planner_refuses_is_422_and_stores_nothing(
    client: TestClient, db: Engine, h: Headers, pid: int, rv: int
) -> None:
    before = _stored(db)
    # Degree 5 needs 6 points; the path has 3.
    body = _problem(
        client.post(
            JOBS,
            json={
                "path_id": pid,
                "recipe_version_id": rv,
                "plan": {"fit": "approximate", "degree": 5},
            },
            headers=h["operator"],
        ),
        422,
    )
    assert ("body", "degree") in _locs(body)
    assert _stored(db) == before


# --- idempotency ------------------------------------------------------------------------------


def test_same_key_same_body_replays_the_job(
    client: TestClient, db: Engine, h: Headers, pid: int, rv: int
) -> None:
    first = client.post(
        JOBS,
        json={"path_id": pid, "recipe_version_id": rv, "mes_reference": "WO-7"},
        headers={**h["mes"], "Idempotency-Key": "mes-0001"},
    )
    assert first.status_code == 201, first.text
    before = _stored(db)
    # The same request: explicit defaults and another key order are the same validated body.
    again = client.post(
        JOBS,
        json={"mes_reference": "WO-7", "cell": "sim", "recipe_version_id": rv, "path_id": pid},
        headers={**h["mes"], "Idempotency-Key": "mes-0001"},
    )
    assert again.status_code == 200, again.text
    assert again.headers["idempotent-replayed"] == "true"
    assert again.headers["location"] == first.headers["location"]
    assert again.json() == first.json()
    assert _stored(db) == before
    assert before[0] == 1
    # Without a key every request is a new job.
    _create(client, h["mes"], pid, rv, mes_reference="WO-7")
    _create(client, h["mes"], pid, rv, mes_reference="WO-7")
    assert _stored(db)[0] == 3


def test_same_key_another_body_or_user_is_409(
    client: TestClient, db: Engine, h: Headers, pid: int, rv: int
) -> None:
    _create(client, h["mes"], pid, rv, key="mes-0002", mes_reference="WO-8")
    before = _stored(db)
    for headers, body in (
        (h["mes"], {"mes_reference": "WO-9"}),
        (h["mes"], {"mes_reference": "WO-8", "cell": "cell-2"}),
        (h["mes"], {"mes_reference": "WO-8", "plan": {"rate_hz": 250.0}}),
        (h["operator"], {"mes_reference": "WO-8"}),
    ):
        problem = _problem(
            client.post(
                JOBS,
                json={"path_id": pid, "recipe_version_id": rv, **body},
                headers={**headers, "Idempotency-Key": "mes-0002"},
            ),
            409,
        )
        assert "Idempotency-Key 'mes-0002' was used for a different request" in problem["detail"]
    assert _stored(db) == before


def test_a_bad_idempotency_key_is_422_naming_the_header(
    client: TestClient, db: Engine, h: Headers, pid: int, rv: int
) -> None:
    before = _stored(db)
    for key in ("k" * 256, "clé".encode(), b"tab\there", b""):
        r = client.post(
            JOBS,
            json={"path_id": pid, "recipe_version_id": rv},
            headers={**h["mes"], "Idempotency-Key": key},  # type: ignore[dict-item]
        )
        body = _problem(r, 422)
        assert _locs(body) == {("header", "Idempotency-Key")}, key
    assert _stored(db) == before
    # 255 printable characters, spaces included, are a key.
    r = client.post(
        JOBS,
        json={"path_id": pid, "recipe_version_id": rv},
        headers={**h["mes"], "Idempotency-Key": "a b~" + "k" * 251},
    )
    assert r.status_code == 201, r.text


@pytest.mark.parametrize("same_body", [True, False])
def test_a_concurrent_request_with_the_key_is_caught_by_the_unique_constraint(
    client: TestClient,
    db: Engine,
    h: Headers,
    pid: int,
    rv: int,
    monkeypatch: pytest.MonkeyPatch,
    same_body: bool,
) -> None:
    """The second request's look-up ran before the first committed: its insert collides."""
    first = _create(client, h["mes"], pid, rv, key="race", mes_reference="WO-1")
    before = _stored(db)
    looked_up: list[str] = []
    real = svc._by_key

    def not_yet(session: Any, key: str) -> Job | None:
        looked_up.append(key)
        # The first look-up misses (the other request had not committed yet); the one after
        # the failed insert sees the row.
        return None if len(looked_up) == 1 else real(session, key)

    monkeypatch.setattr(svc, "_by_key", not_yet)
    r = client.post(
        JOBS,
        json={
            "path_id": pid,
            "recipe_version_id": rv,
            "mes_reference": "WO-1" if same_body else "WO-2",
        },
        headers={**h["mes"], "Idempotency-Key": "race"},
    )
    assert looked_up == ["race", "race"]
    if same_body:
        assert r.status_code == 200, r.text
        assert r.headers["idempotent-replayed"] == "true"
        assert r.json()["id"] == first["id"]
    else:
        body = _problem(r, 409)
        assert "different request" in body["detail"]
    # The savepoint undid the lock, the job, its transition and the audit row of the loser.
    assert _stored(db) == before
    assert [row.action for row in _job_audit(db)] == ["job.create"]


# --- listing ----------------------------------------------------------------------------------


def test_list_filters(client: TestClient, db: Engine, h: Headers, pid: int, rv: int) -> None:
    other_path = _path(client, h["operator"])
    other_rv = _recipe_version(db, name="P400 polish")
    a = _create(client, h["operator"], pid, rv, mes_reference="WO-A")["id"]
    b = _create(client, h["mes"], pid, other_rv, mes_reference="WO-B", cell="cell-2")["id"]
    c = _create(client, h["operator"], other_path, rv, mes_reference="WO-A")["id"]
    client.post(f"{JOBS}/{b}/release", headers=h["operator"])
    client.post(f"{JOBS}/{c}/cancel", headers=h["operator"])
    with session_scope(db) as s:
        job = s.get(Job, a)
        assert job is not None
        job.created_at = datetime(2020, 1, 1, 12, 0, tzinfo=UTC)
        other_recipe = s.get(RecipeVersion, other_rv).recipe_id  # type: ignore[union-attr]

    def ids(**params: Any) -> list[int]:
        r = client.get(JOBS, params=params, headers=h["engineer"])
        assert r.status_code == 200, r.text
        page = r.json()
        assert page["total"] == len(page["items"])
        return [j["id"] for j in page["items"]]

    assert ids() == [c, b, a]  # newest first
    assert ids(state="draft") == [a]
    assert ids(state=["ready", "cancelled"]) == [c, b]
    assert ids(state=["ready", "ready"]) == [b]
    assert ids(mes_reference="WO-A") == [c, a]
    assert ids(mes_reference="WO-C") == []
    assert ids(path_id=pid) == [b, a]
    assert ids(path_id=other_path, state="draft") == []
    assert ids(recipe_version_id=other_rv) == [b]
    assert ids(recipe_id=other_recipe) == [b]
    assert ids(cell="cell-2") == [b]
    assert ids(cell="sim") == [c, a]
    assert ids(created_after="2021-01-01T00:00:00Z") == [c, b]
    assert ids(created_before="2021-01-01T00:00:00+00:00") == [a]
    # 12:00 UTC is 14:00 at +02:00: inclusive after, exclusive before.
    assert ids(created_after="2020-01-01T14:00:00+02:00") == [c, b, a]
    assert ids(created_before="2020-01-01T14:00:00+02:00") == []
    assert ids(created_after="2020-01-01T12:00:00.000001Z") == [c, b]

    listed = client.get(JOBS, headers=h["mes"]).json()["items"]
    assert "waypoints" not in listed[0]
    assert listed[0]["transitions"][-1]["to_state"] == "cancelled"
    assert listed[1]["recipe_id"] == other_recipe
    assert listed[1]["created_by"] == "line"

    for params, loc in (
        ({"created_after": "2021-01-01T00:00:00"}, ("query", "created_after")),
        ({"created_before": "2021-01-01"}, ("query", "created_before")),
        ({"created_after": "yesterday"}, ("query", "created_after")),
        ({"state": "paused"}, ("query", "state", 0)),
        ({"state": ["draft", "paused"]}, ("query", "state", 1)),
        ({"path_id": 0}, ("query", "path_id")),
        ({"path_id": 2**40}, ("query", "path_id")),
        ({"recipe_id": "x"}, ("query", "recipe_id")),
        ({"cell": "a b"}, ("query", "cell")),
        ({"mes_reference": "x" * 256}, ("query", "mes_reference")),
        ({"mes_reference": "WO\x00A"}, ("query", "mes_reference")),
    ):
        body = _problem(client.get(JOBS, params=params, headers=h["operator"]), 422)
        assert _locs(body) == {loc}, params


def test_pagination(client: TestClient, db: Engine, h: Headers, pid: int, rv: int) -> None:
    made = [_create(client, h["operator"], pid, rv)["id"] for _ in range(5)]
    page = client.get(JOBS, params={"limit": 2, "offset": 1}, headers=h["operator"]).json()
    assert page["total"] == 5
    assert (page["limit"], page["offset"]) == (2, 1)
    assert [j["id"] for j in page["items"]] == [made[3], made[2]]
    tail = client.get(JOBS, params={"offset": 4}, headers=h["operator"]).json()
    assert [j["id"] for j in tail["items"]] == [made[0]]
    assert client.get(JOBS, params={"limit": 200}, headers=h["operator"]).status_code == 200
    for params, field in (
        ({"limit": 0}, "limit"),
        ({"limit": 201}, "limit"),
        ({"offset": -1}, "offset"),
        ({"offset": 10**12}, "offset"),
    ):
        body = _problem(client.get(JOBS, params=params, headers=h["operator"]), 422)
        assert _locs(body) == {("query", field)}


# --- roles ------------------------------------------------------------------------------------


def test_roles(client: TestClient, db: Engine, h: Headers, pid: int, rv: int) -> None:
    jid = _create(client, h["admin"], pid, rv)["id"]
    for role in READERS:
        assert client.get(JOBS, headers=h[role]).status_code == 200, role
        assert client.get(f"{JOBS}/{jid}", headers=h[role]).status_code == 200, role
    before = _stored(db)
    writes: list[tuple[str, dict[str, Any]]] = [
        (JOBS, {"json": {"path_id": pid, "recipe_version_id": rv}}),
        (f"{JOBS}/{jid}/release", {}),
        (f"{JOBS}/{jid}/cancel", {}),
    ]
    for url, kw in writes:
        body = _problem(client.post(url, headers=h["engineer"], **kw), 403)
        assert "engineer" in body["detail"]
        r = client.post(url, **kw)
        _problem(r, 401)
        assert r.headers["www-authenticate"] == "Bearer"
    _problem(client.get(JOBS), 401)
    _problem(client.get(f"{JOBS}/{jid}"), 401)
    assert _stored(db) == before
    for role in WRITERS:
        job = _create(client, h[role], pid, rv)
        assert client.post(f"{JOBS}/{job['id']}/release", headers=h[role]).status_code == 200
        assert client.post(f"{JOBS}/{job['id']}/cancel", headers=h[role]).status_code == 200


def test_every_job_route_is_marked(client: TestClient) -> None:
    app = client.app
    assert isinstance(app, FastAPI)
    perms = {k: v for k, v in route_permissions(app).items() if k.split(" ")[1].startswith(JOBS)}
    assert set(perms) == {
        f"POST {JOBS}",
        f"GET {JOBS}",
        f"GET {JOBS}/{{job_id}}",
        f"POST {JOBS}/{{job_id}}/release",
        f"POST {JOBS}/{{job_id}}/cancel",
        f"POST {JOBS}/{{job_id}}/start",
        f"POST {JOBS}/{{job_id}}/stop",
        f"POST {JOBS}/{{job_id}}/abort",
        f"GET {JOBS}/{{job_id}}/telemetry",
        f"GET {JOBS}/{{job_id}}/metrics",
    }
    for route, marks in perms.items():
        expected = READERS if route.startswith("GET") else WRITERS
        assert marks == [expected], route


def test_openapi_documents_the_jobs_api(client: TestClient) -> None:
    doc = client.get("/openapi.json").json()
    create = doc["paths"][JOBS]["post"]
    params = {p["name"]: p for p in create["parameters"]}
    assert params["Idempotency-Key"]["in"] == "header"
    assert {"200", "201", "409", "422"} <= set(create["responses"])
    conflict = create["responses"]["409"]["content"]["application/problem+json"]
    assert conflict["schema"] == {"$ref": "#/components/schemas/Problem"}
    assert "different request" in conflict["example"]["detail"]
    replay = create["responses"]["200"]
    assert "Idempotent-Replayed" in replay["headers"]
    assert "Location" in create["responses"]["201"]["headers"]
    assert "JobDetail" in str(create["responses"]["201"]["content"])
    schemas = doc["components"]["schemas"]
    assert schemas["JobCreate"]["examples"]
    assert schemas["JobDetail"]["examples"][0]["waypoints"]
    listed = doc["paths"][JOBS]["get"]
    assert {p["name"] for p in listed["parameters"]} >= {
        "state",
        "path_id",
        "recipe_version_id",
        "recipe_id",
        "mes_reference",
        "cell",
        "created_after",
        "created_before",
        "limit",
        "offset",
    }


def test_the_schema_states_are_the_models(client: TestClient) -> None:
    assert get_args(JobState) == JOB_STATES


# --- the state machine ------------------------------------------------------------------------


def test_transition_enforces_the_table(
    client: TestClient, db: Engine, h: Headers, pid: int, rv: int
) -> None:
    jid = _create(client, h["operator"], pid, rv)["id"]
    with session_scope(db) as s:
        job = s.get(Job, jid)
        assert job is not None
        for to_state in ("done", "running", "interrupted", "draft"):
            with pytest.raises(ConflictError, match=f"draft: it cannot go to {to_state}"):
                svc.transition(s, None, job, to_state)
        with pytest.raises(ValueError, match="unknown job state"):
            svc.transition(s, None, job, "paused")
        assert job.state == "draft"
        svc.transition(s, None, job, "ready")
        row = svc.transition(s, None, job, "running", "started by the worker")
        assert row.from_state == "ready" and row.reason == "started by the worker"
        assert job.started_at is not None and job.finished_at is None
        with pytest.raises(ConflictError, match="running: it cannot go to cancelled"):
            svc.transition(s, None, job, "cancelled")
        svc.transition(s, None, job, "interrupted", "found running at start-up")
        assert job.finished_at is not None
        with pytest.raises(ConflictError, match="it is final"):
            svc.transition(s, None, job, "running")
    got = client.get(f"{JOBS}/{jid}", headers=h["operator"]).json()
    assert got["state"] == "interrupted"
    assert got["reason"] == "found running at start-up"
    assert [(t["from_state"], t["to_state"], t["reason"]) for t in got["transitions"]] == [
        (None, "draft", "created by ada"),
        ("draft", "ready", "released by the service"),
        ("ready", "running", "started by the worker"),
        ("running", "interrupted", "found running at start-up"),
    ]
    assert got["started_at"] is not None and got["finished_at"] is not None
    # Motion never resumes by itself: nothing leads out of interrupted over the API either.
    _problem(client.post(f"{JOBS}/{jid}/release", headers=h["operator"]), 409)
    _problem(client.post(f"{JOBS}/{jid}/cancel", headers=h["operator"]), 409)


def test_transition_refuses_a_job_changed_meanwhile(
    client: TestClient, db: Engine, h: Headers, pid: int, rv: int
) -> None:
    jid = _create(client, h["operator"], pid, rv)["id"]
    with session_scope(db) as first:
        loaded = first.get(Job, jid)
        assert loaded is not None and loaded.state == "draft"
    # Another request cancels the job after it was loaded. (A new session: on SQLite a read
    # transaction cannot write once another writer has committed past its snapshot.)
    r = client.post(f"{JOBS}/{jid}/cancel", headers=h["operator"])
    assert r.status_code == 200, r.text
    with session_scope(db) as stale:
        job = stale.merge(loaded, load=False)
        with pytest.raises(ConflictError, match="changed by someone else"):
            svc.transition(stale, None, job, "ready")
        stale.rollback()
    got = client.get(f"{JOBS}/{jid}", headers=h["operator"]).json()
    assert got["state"] == "cancelled"
    assert [t["to_state"] for t in got["transitions"]] == ["draft", "cancelled"]


@pytest.mark.parametrize("kind", ["ur", "sim"])
def test_a_started_job_carries_its_cells_own_servo_lag_and_only_a_simulated_part(
    settings: Settings, db: Engine, h: Headers, tmp_path: Path, kind: str
) -> None:
    """A UR's lag from its cell file's ``[robot] servo_lag_s``, never the simulator's 10 ms;
    a simulated cell's from ``[sim] lag_s``, with the part along the plan (depth 0 on a path
    with no workpiece). A real cell gets no simulated part."""
    from app.config.cell import CELLS_DIR
    from app.worker.commands import StartJob
    from tests.fakes.worker import FakeSupervisor

    text = (CELLS_DIR / ("ur10e.toml" if kind == "ur" else "sim.toml")).read_text("utf-8")
    old, new = ("servo_lag_s = 0.010", "servo_lag_s = 0.004")
    if kind == "sim":
        old, new = ("lag_s = 0.010", "lag_s = 0.006")
    assert old in text
    cell = tmp_path / "cell.toml"
    cell.write_text(text.replace(old, new, 1), encoding="utf-8")
    app = create_app(
        settings.model_copy(update={"cell_config": str(cell)}), supervisor_factory=FakeSupervisor
    )
    op = h["operator"]
    with TestClient(app) as c:
        poses = parse_ur_poses_csv(TABLE1.read_text())  # inside the UR10e's workspace box
        points = [
            dict(zip(("x", "y", "z", "rx", "ry", "rz"), map(float, p), strict=True)) for p in poses
        ]
        r = c.post(PATHS, json={"name": "Table 1", "waypoints": points}, headers=op)
        assert r.status_code == 201, r.text
        job = _create(c, op, r.json()["id"], _recipe_version(db))
        assert c.post(f"{JOBS}/{job['id']}/release", headers=op).status_code == 200
        assert c.post(f"{JOBS}/{job['id']}/start", headers=op).status_code == 200
        sent = [m for m in app.state.cell.supervisor.sent if isinstance(m, StartJob)]
    assert len(sent) == 1
    if kind == "ur":
        assert sent[0].servo_lag_s == 0.004 and sent[0].surface_depth_m is None
    else:
        depth = sent[0].surface_depth_m
        assert sent[0].servo_lag_s == 0.006
        assert depth is not None and depth.shape == sent[0].plan.t_s.shape and not depth.any()


def test_a_simulated_job_on_a_workpiece_carries_the_meshs_box(
    client: TestClient, db: Engine, h: Headers
) -> None:
    """The simulated part ends where the workpiece's mesh does: its box, in the base frame."""
    import trimesh

    from app.worker.commands import StartJob

    op = h["operator"]
    stl = trimesh.creation.box(extents=(200.0, 60.0, 20.0)).export(file_type="stl")
    r = client.post(f"{API_PREFIX}/workpieces", files={"file": ("plate.stl", stl)}, headers=op)
    assert r.status_code == 201, r.text
    wp = r.json()["id"]
    pose = {"x": 450.0, "y": -100.0, "z": 280.0, "rx": 0.0, "ry": 0.0, "rz": 0.0}
    r = client.put(
        f"{API_PREFIX}/workpieces/{wp}/pose", json=pose, headers={**op, "If-Match": '"1"'}
    )
    assert r.status_code == 200, r.text
    points = [
        {"x": 420.0 + 30.0 * i, "y": -100.0, "z": 290.0, "rx": 0.0, "ry": math.pi, "rz": 0.0}
        for i in range(3)
    ]
    r = client.post(
        PATHS, json={"name": "on the plate", "workpiece_id": wp, "waypoints": points}, headers=op
    )
    assert r.status_code == 201, r.text
    job = _create(client, op, r.json()["id"], _recipe_version(db))
    assert client.post(f"{JOBS}/{job['id']}/release", headers=op).status_code == 200
    assert client.post(f"{JOBS}/{job['id']}/start", headers=op).status_code == 200
    app: Any = client.app
    sent = [m for m in app.state.cell.supervisor.sent if isinstance(m, StartJob)]
    assert len(sent) == 1
    bounds, depth = sent[0].surface_bounds_m, sent[0].surface_depth_m
    assert bounds is not None and depth is not None
    np.testing.assert_allclose(bounds, [[0.35, -0.13, 0.27], [0.55, -0.07, 0.29]], atol=1e-9)
    np.testing.assert_allclose(depth, 0.0, atol=1e-9)  # the path lies on the plate's top
