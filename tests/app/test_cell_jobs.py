"""Jobs that really run: the service with its worker process on the simulated cell.

Each test starts the app with a real worker (a spawned process running the 500 Hz loop in real
time against the simulated cell) and drives it through the API: start, live data, done,
metrics and telemetry; stop, abort; a worker killed with SIGKILL mid-job; a service restarted
with a job marked running.

The cell is ``tests/fixtures/cells/sim-ci.toml``: the built-in simulated cell with the loop's
overrun rule relaxed (25 periods over 6 ms in a row instead of 5 over 3 ms) and the sensor's
staleness limit at 250 ms instead of 50, because these tests run the 500 Hz loop on a shared
two-core machine beside the test process itself and PostgreSQL (SCHED_FIFO is asked for and
granted where the tests run as root, as in CI; without it a loaded machine has stalled the
worker for 100 ms). The rule itself is tested in tests/worker; the loop's timing is measured by
benchmarks/bench_loop.py.
"""

from __future__ import annotations

import csv
import io
import math
import os
import signal
import sqlite3
import time
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import Engine, select

from app.config.settings import Settings
from app.db import session_scope
from app.main import API_PREFIX, create_app
from app.models import AuditLog, Job, Recipe, RecipeVersion, TelemetryChunk
from tests.app.api_helpers import problem

JOBS = f"{API_PREFIX}/jobs"
CELL = f"{API_PREFIX}/cell"
Headers = dict[str, dict[str, str]]

CELL_FILE = Path(__file__).resolve().parents[1] / "fixtures" / "cells" / "sim-ci.toml"
#: Near the simulated arm's resting pose (400, -100, 300 mm, tool down): the approach is short.
Z_MM = 290.0


def _points(n: int = 3, step_mm: float = 30.0) -> list[dict[str, float]]:
    return [
        {"x": 400.0 + step_mm * i, "y": -100.0, "z": Z_MM, "rx": 0.0, "ry": math.pi, "rz": 0.0}
        for i in range(n)
    ]


def _recipe_version(db: Engine, **values: Any) -> int:
    with session_scope(db) as s:
        rv = RecipeVersion(
            recipe=Recipe(name=f"sim finish {time.monotonic_ns()}"),
            version=1,
            force_n=10.0,
            v_max_mm_per_s=30.0,
            t_acc_s=0.3,
            t_dec_s=0.3,
            abrasive_grit=240,
            air_pressure_bar=4.0,
            tool_speed_rpm=6000.0,
            controller="polishcell",
            controller_gains={},
            ke_nominal_n_per_m=5000.0,
            approach_speed_mm_per_s=10.0,
            contact_threshold_n=2.0,
            force_ramp_s=0.3,
            retract_mm=5.0,
        )
        for key, value in values.items():
            setattr(rv, key, value)
        s.add(rv)
        s.flush()
        return rv.id


@pytest.fixture
def live_settings(settings: Settings) -> Settings:
    return settings.model_copy(
        update={"worker": True, "realtime_priority": 50, "cell_config": str(CELL_FILE)}
    )


@pytest.fixture
def live(live_settings: Settings, db: Engine) -> Iterator[TestClient]:
    with TestClient(create_app(live_settings)) as c:
        _wait(lambda: c.get(CELL, headers=_any_headers(db)).json()["connected"], 60.0)
        yield c


_HEADERS: dict[int, dict[str, str]] = {}


def _any_headers(db: Engine) -> dict[str, str]:
    from tests.app.api_helpers import bearer

    key = id(db)
    if key not in _HEADERS:
        _HEADERS.clear()
        _HEADERS[key] = bearer(db, "ada")
    return _HEADERS[key]


def _wait(condition: Callable[[], Any], timeout_s: float, what: str = "condition") -> Any:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        value = condition()
        if value:
            return value
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def _ready_job(c: TestClient, db: Engine, op: dict[str, str], n: int = 3, **recipe: Any) -> int:
    r = c.post(f"{API_PREFIX}/paths", json={"name": "stroke", "waypoints": _points(n)}, headers=op)
    assert r.status_code == 201, r.text
    path_id = r.json()["id"]
    rv = _recipe_version(db, **recipe)
    r = c.post(JOBS, json={"path_id": path_id, "recipe_version_id": rv}, headers=op)
    assert r.status_code == 201, r.text
    job_id = int(r.json()["id"])
    r = c.post(f"{JOBS}/{job_id}/release", headers=op)
    assert r.status_code == 200, r.text
    return job_id


def _finished(c: TestClient, op: dict[str, str], job_id: int, timeout_s: float = 60.0) -> Any:
    def done() -> Any:
        body = c.get(f"{JOBS}/{job_id}", headers=op).json()
        return body if body["state"] not in ("ready", "running") else None

    return _wait(done, timeout_s, f"job {job_id} to finish")


def _metrics_stored(db: Engine, job_id: int, timeout_s: float = 20.0) -> dict[str, Any]:
    def stored() -> Any:
        with session_scope(db) as s:
            job = s.get(Job, job_id)
            assert job is not None
            m = job.metrics or {}
            return m if "chunks" in m.get("telemetry", {}) else None

    result: dict[str, Any] = _wait(stored, timeout_s, f"job {job_id}'s metrics")
    return result


def test_a_job_runs_to_done_with_live_data_metrics_and_telemetry(
    live: TestClient, db: Engine, h: Headers
) -> None:
    op = h["operator"]
    job_id = _ready_job(live, db, op)
    with live.websocket_connect(f"{CELL}/live", headers=op) as ws:
        hello = ws.receive_json()
        assert hello["type"] == "hello" and hello["name"] == "sim"
        r = live.post(f"{JOBS}/{job_id}/start", headers=op)
        assert r.status_code == 200, r.text
        assert r.json()["state"] == "running"
        # A second start, or another job, while this one runs: one job per cell.
        problem(live.post(f"{JOBS}/{job_id}/start", headers=op), 409)
        seen: dict[str, Any] = {"phases": [], "forces": []}
        while True:
            m = ws.receive_json()
            if m["type"] == "phase" and m["job_id"] == job_id:
                seen["phases"].append(m["phase"])
            if m["type"] == "snapshot" and m["job_id"] == job_id and m["phase"] == "polish":
                seen["forces"].append(m["force_measured_n"])
            if m["type"] == "job_finished" and m["job_id"] == job_id:
                seen["end"] = m
                break
    assert seen["end"]["state"] == "done", seen["end"]
    assert seen["phases"][:4] == ["approach", "contact", "ramp", "polish"]
    assert "retract" in seen["phases"]
    # Live force during polish is near the recipe's 10 N (noise 0.5 N, a spring of 5000 N/m).
    assert len(seen["forces"]) >= 10
    polish = sorted(seen["forces"])[len(seen["forces"]) // 2]
    assert abs(polish - 10.0) < 1.5

    job = _finished(live, op, job_id)
    assert job["state"] == "done" and job["reason"] == "finished"
    assert [t["to_state"] for t in job["transitions"]][-2:] == ["running", "done"]
    stored = _metrics_stored(db, job_id)
    assert stored["telemetry"]["dropped"] == 0
    assert stored["telemetry"]["rows"] > 500

    r = live.get(f"{JOBS}/{job_id}/metrics", headers=op)
    assert r.status_code == 200, r.text
    body = r.json()
    assert body["final"] is True
    assert body["metrics"]["force_rms_error_n"] < 1.5
    assert body["telemetry"]["rows"] == stored["telemetry"]["rows"]

    r = live.get(f"{JOBS}/{job_id}/telemetry", headers=h["mes"])
    assert r.status_code == 200, r.text
    assert r.headers["content-type"].startswith("text/csv")
    rows = list(csv.DictReader(io.StringIO(r.text)))
    assert len(rows) == stored["telemetry"]["rows"]
    assert rows[0]["t_s"] == "0" and rows[-1]["phase"] == "done"
    assert {"act_x_mm", "cmd_z_mm", "v_plan_mm_per_s", "force_measured_n"} <= set(rows[0])
    polish_rows = [r for r in rows if r["phase"] == "polish"]
    # mm, not m: the path runs at x 400–460 mm.
    xs = [float(r["act_x_mm"]) for r in polish_rows]
    assert 390 < min(xs) < max(xs) < 470

    with session_scope(db) as s:
        actions = s.scalars(select(AuditLog.action).where(AuditLog.object_id == str(job_id)))
        assert {"job.start", "job.done"} <= set(actions)


def test_stop_ramps_down_and_abort_stops_now(live: TestClient, db: Engine, h: Headers) -> None:
    op = h["operator"]
    for action, reason in (("stop", "stopped by ada"), ("abort", "aborted")):
        job_id = _ready_job(live, db, op, n=6)
        assert live.post(f"{JOBS}/{job_id}/start", headers=op).status_code == 200

        def polishing(job_id: int = job_id) -> bool:
            job = live.get(f"{JOBS}/{job_id}", headers=op).json()
            assert job["state"] == "running", job["reason"]
            return bool(job["phase"] == "polish")

        _wait(polishing, 30.0, "polish")
        r = live.post(f"{JOBS}/{job_id}/{action}", headers=op)
        assert r.status_code == 202, r.text
        job = _finished(live, op, job_id)
        assert job["state"] == "stopped" and job["reason"] == reason
        rows = list(
            csv.DictReader(io.StringIO(live.get(f"{JOBS}/{job_id}/telemetry", headers=op).text))
        )
        phases = [r["phase"] for r in rows]
        # A stop ramps the force down and retracts; an abort ends where it is.
        assert ("retract" in phases) == (action == "stop")
    problem(live.post(f"{JOBS}/{job_id}/stop", headers=op), 409)


def test_jog_expires_and_record_appends_a_hand_guided_waypoint(
    live: TestClient, db: Engine, h: Headers
) -> None:
    op = h["operator"]
    before = live.get(CELL, headers=op).json()["live"]["pose_act_mm_rad"]
    r = live.post(f"{CELL}/jog", json={"linear_mm_per_s": [0.0, 0.0, 20.0]}, headers=op)
    assert r.status_code == 200, r.text
    time.sleep(0.15)
    assert live.post(f"{CELL}/jog/refresh", headers=op).status_code == 204
    # No more refreshes: the jog stops 200 ms after the last one.
    _wait(lambda: live.get(CELL, headers=op).json()["live"]["mode"] == "idle", 2.0, "expiry")
    after = live.get(CELL, headers=op).json()["live"]["pose_act_mm_rad"]
    time.sleep(0.3)
    still = live.get(CELL, headers=op).json()["live"]["pose_act_mm_rad"]
    assert 2.0 < after[2] - before[2] < 15.0  # ~0.35 s at 20 mm/s
    assert abs(still[2] - after[2]) < 0.05  # nothing moves after expiry
    # Too fast for the cell: 422 naming the field, nothing sent.
    r = live.post(f"{CELL}/jog", json={"linear_mm_per_s": [300.0, 0.0, 0.0]}, headers=op)
    assert problem(r, 422)["errors"][0]["loc"] == ["body", "linear_mm_per_s"]

    r = live.post(f"{API_PREFIX}/paths", json={"name": "taught by hand"}, headers=op)
    path_id = r.json()["id"]
    r = live.post(f"{CELL}/record", json={"path_id": path_id}, headers=op)
    assert r.status_code == 201, r.text
    wp = r.json()
    assert wp["source"] == "hand_guided"
    assert abs(wp["z"] - still[2]) < 0.5 and abs(wp["x"] - still[0]) < 0.5
    problem(live.post(f"{CELL}/record", json={"path_id": 999999}, headers=op), 404)

    assert live.post(f"{CELL}/freedrive", json={"on": True}, headers=op).status_code == 200
    _wait(lambda: live.get(CELL, headers=op).json()["live"]["mode"] == "freedrive", 2.0)
    problem(live.post(f"{CELL}/jog", json={"linear_mm_per_s": [1.0, 0, 0]}, headers=op), 409)
    assert live.post(f"{CELL}/freedrive", json={"on": False}, headers=op).status_code == 200
    assert live.post(f"{CELL}/zero-sensor", headers=op).status_code == 200
    # Anyone who may watch the cell may press stop; an engineer may not jog, nor the MES zero.
    for role in ("engineer", "mes"):
        assert live.post(f"{CELL}/stop", headers=h[role]).status_code == 200
    problem(live.post(f"{CELL}/jog", json={}, headers=h["engineer"]), 403)
    problem(live.post(f"{CELL}/zero-sensor", headers=h["mes"]), 403)


def _sqlite_file(settings: Settings) -> str | None:
    url = settings.database_url
    return url.removeprefix("sqlite:///") if url.startswith("sqlite:///") else None


def test_kill_9_of_the_worker_mid_job_fails_the_job_and_a_new_job_runs(
    live: TestClient, live_settings: Settings, db: Engine, h: Headers
) -> None:
    op = h["operator"]
    job_id = _ready_job(live, db, op, n=8)
    assert live.post(f"{JOBS}/{job_id}/start", headers=op).status_code == 200

    def polishing() -> bool:
        job = live.get(f"{JOBS}/{job_id}", headers=op).json()
        assert job["state"] == "running", job["reason"]
        return bool(job["phase"] == "polish")

    _wait(polishing, 30.0, "polish")
    time.sleep(0.6)  # a few chunks committed
    pid = live.get(CELL, headers=op).json()["worker"]["pid"]
    os.kill(pid, signal.SIGKILL)
    job = _finished(live, op, job_id, 20.0)
    assert job["state"] == "failed"
    assert "killed by signal 9" in job["reason"] and "polish" in job["reason"]
    # The committed telemetry is intact and readable up to the last chunk.
    path = _sqlite_file(live_settings)
    if path is not None:
        with sqlite3.connect(path) as conn:
            assert conn.execute("PRAGMA integrity_check").fetchone() == ("ok",)
    with session_scope(db) as s:
        chunks = s.scalars(select(TelemetryChunk.seq).where(TelemetryChunk.job_id == job_id))
        seqs = sorted(chunks)
    assert seqs and seqs == list(range(seqs[0], seqs[0] + len(seqs)))
    metrics = live.get(f"{JOBS}/{job_id}/metrics", headers=op).json()
    assert metrics["final"] is True and metrics["telemetry"]["committed_rows"] > 200
    rows = live.get(f"{JOBS}/{job_id}/telemetry", headers=op).text.splitlines()
    assert len(rows) - 1 == metrics["telemetry"]["committed_rows"]

    # The service stays up; a new worker starts (idle: nothing resumes) and runs a new job.
    status = _wait(
        lambda: (s := live.get(CELL, headers=op).json())["connected"] and s, 30.0, "restart"
    )
    assert status["worker"]["pid"] != pid and status["worker"]["starts"] == 2
    assert status["live"]["mode"] == "idle" and status["live"]["job_id"] is None
    assert "killed by signal 9" in status["worker"]["last_exit"]
    again = _ready_job(live, db, op)
    assert live.post(f"{JOBS}/{again}/start", headers=op).status_code == 200
    assert _finished(live, op, again)["state"] == "done"


def test_a_service_restart_interrupts_a_running_job_and_nothing_moves(
    live_settings: Settings, db: Engine, h: Headers
) -> None:
    op = h["operator"]
    with TestClient(create_app(live_settings.model_copy(update={"worker": False}))) as c:
        job_id = _ready_job(c, db, op)
    # As if the service died with the job running.
    with session_scope(db) as s:
        job = s.get(Job, job_id)
        assert job is not None
        job.state, job.phase = "running", "polish"
    with TestClient(create_app(live_settings)) as c:
        job = c.get(f"{JOBS}/{job_id}", headers=op).json()
        assert job["state"] == "interrupted"
        assert "does not resume" in job["reason"] and "polish" in job["reason"]
        status = _wait(
            lambda: (s := c.get(CELL, headers=op).json())["connected"] and s, 60.0, "worker"
        )
        assert status["live"]["mode"] == "idle" and status["live"]["pose_cmd_mm_rad"] is None
        problem(c.post(f"{JOBS}/{job_id}/start", headers=op), 409)


@pytest.fixture
def no_worker(settings: Settings, db: Engine) -> Iterator[TestClient]:
    with TestClient(create_app(settings)) as c:
        yield c


def test_without_a_worker_starting_is_503_and_the_cell_says_off(
    no_worker: TestClient, db: Engine, h: Headers
) -> None:
    client = no_worker
    op = h["operator"]
    job_id = _ready_job(client, db, op)
    body = problem(client.post(f"{JOBS}/{job_id}/start", headers=op), 503)
    assert "worker is off" in body["detail"]
    assert client.get(f"{JOBS}/{job_id}", headers=op).json()["state"] == "ready"
    status = client.get(CELL, headers=op).json()
    assert status["worker"]["state"] == "off" and status["connected"] is False
    problem(client.get(f"{JOBS}/{job_id}/telemetry", headers=op), 409)
    problem(client.get(f"{JOBS}/{job_id}/metrics", headers=op), 409)
    for route in ("jog/refresh", "zero-sensor", "stop"):
        assert problem(client.post(f"{CELL}/{route}", headers=op), 503)["detail"]


def test_the_live_feed_needs_a_credential_and_the_same_origin(
    client: TestClient, db: Engine, h: Headers
) -> None:
    from starlette.websockets import WebSocketDisconnect

    with pytest.raises(WebSocketDisconnect), client.websocket_connect(f"{CELL}/live") as ws:
        ws.receive_json()
    bad = {"Authorization": "Bearer nope"}
    with pytest.raises(WebSocketDisconnect), client.websocket_connect(f"{CELL}/live", headers=bad):
        pass
    r = client.post(f"{API_PREFIX}/auth/login", json={"username": "ada", "password": _pw()})
    assert r.status_code == 200, r.text
    evil = {"Origin": "https://evil.example"}
    with pytest.raises(WebSocketDisconnect), client.websocket_connect(f"{CELL}/live", headers=evil):
        pass
    with client.websocket_connect(f"{CELL}/live", headers={"Origin": "http://testserver"}) as ws:
        hello = ws.receive_json()
        assert hello["type"] == "hello" and hello["user"] == "ada"


def _pw() -> str:
    from tests.app.conftest import PASSWORD

    return PASSWORD


def test_the_commissioning_check_passes_on_the_simulated_cell(live: TestClient, h: Headers) -> None:
    """tests/hardware/test_commissioning.py's job, here where the simulated part is taught
    10 mm below the resting tool: the check itself is exercised on every run."""
    from tests.hardware.commissioning import commissioning_job

    metrics = commissioning_job(live, h["admin"])
    assert metrics["final"] is True
