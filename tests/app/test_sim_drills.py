"""Every fault drill end to end: a real service with its worker process on the simulated cell
(tests/fixtures/cells/sim-ci.toml, as tests/app/test_cell_jobs.py), a job polishing, the drill
injected through ``POST /api/v1/cell/sim/faults``: the job ends ``failed`` (or ``stopped``) with
a reason that names the fault, and where the robot can still move the tool ends backed off
(the simulated surface's true contact force ~0 N, read back through ``GET``).

One service for the whole module (a worker process takes seconds to start on a loaded machine),
on SQLite: the drills are about the worker, the database path is that of every other job. Each
drill runs once and both tests of it read its outcome. After each, the drills are cleared and the
tool is jogged up off the part; where that cannot be done (a frozen reading the controller
pushed against: far above the absolute cap) the worker is killed and the supervisor starts a new
one on a fresh simulated cell. Either way no drill starts where the last one left it.
"""

from __future__ import annotations

import math
import os
import re
import shutil
import signal
import time
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import Engine
from sqlalchemy.engine import make_url

from app.config.settings import Settings
from app.db import make_engine, session_scope
from app.main import API_PREFIX, create_app
from app.security import create_token, create_user, user_by_name
from tests.app.conftest import PASSWORD
from tests.app.test_cell_jobs import CELL_FILE, _finished, _ready_job, _recipe_version, _wait

CELL = f"{API_PREFIX}/cell"
FAULTS = f"{CELL}/sim/faults"
JOBS = f"{API_PREFIX}/jobs"
#: A drill's back-off is done within this long after the job ended (a 5 mm retract).
BACK_OFF_S = 3.0
#: What counts as "not pressing" on the 5000 N/m surface: 0.1 mm of it.
RESTING_N = 0.5


@dataclass(frozen=True)
class Drill:
    fault: str
    body: dict[str, Any]
    reason: str  # a regex the job's reason must match
    robot_can_move: bool = True


#: Each drill, and what its job's reason must say. The job force is 10 N (cap 15 N).
DRILLS = {
    "sensor_frozen": Drill("sensor_frozen", {}, r"frozen"),
    # After 0.3 s, so the POST answers while the job still runs with the drill armed.
    "sensor_silent": Drill("sensor_silent", {"after_s": 0.3}, r"force sensor stale"),
    "sensor_nan": Drill("sensor_nan", {}, r"non-finite"),
    # 50 Hz: samples 20 ms apart, well inside the 250 ms staleness limit: only a rate rule sees it.
    "sensor_rate": Drill("sensor_rate", {"value": 50.0}, r"rate"),
    "force_spike": Drill("force_spike", {"value": 60.0}, r"force \d+\.\d N above the job's cap"),
    # 3 mm: 25 N, above the 15 N cap. The back-off (contact point + the recipe's 5 mm retract,
    # blind to the force) clears a part that moved less than the retract towards the tool.
    "surface_shift": Drill("surface_shift", {"value": 3.0}, r"force \d+\.\d N above the job's cap"),
    "protective_stop": Drill("protective_stop", {}, r"protective stop", robot_can_move=False),
    "link_lost": Drill("link_lost", {}, r"link is down", robot_can_move=False),
}


@dataclass
class Service:
    client: TestClient
    db: Engine
    engineer: dict[str, str]
    operator: dict[str, str]
    outcomes: dict[str, dict[str, Any]]


@pytest.fixture(scope="module")
def service(tmp_path_factory: pytest.TempPathFactory, sqlite_seed: Path) -> Iterator[Service]:
    data = tmp_path_factory.mktemp("drills")
    with pytest.MonkeyPatch.context() as mp:
        for name in ("ENVIRONMENT", "DATABASE_URL", "SECRET_KEY", "CELL_CONFIG", "WORKER"):
            mp.delenv(f"POLISHCELL_{name}", raising=False)
        cell = str(CELL_FILE)
        settings = Settings(
            data_dir=data, scene=False, worker=True, realtime_priority=50, cell_config=cell
        )
        shutil.copyfile(sqlite_seed, str(make_url(settings.database_url).database))
        db = make_engine(settings.database_url)
        headers = {}
        with session_scope(db) as s:
            create_user(s, "eng", "engineer", PASSWORD)
            for name in ("eng", "ada"):
                user = user_by_name(s, name)
                assert user is not None
                headers[name] = {"Authorization": f"Bearer {create_token(s, user, 'drill')[1]}"}
        with TestClient(create_app(settings)) as client:
            service = Service(client, db, headers["eng"], headers["ada"], {})
            _connected(service)
            yield service
        db.dispose()


def _connected(service: Service) -> None:
    def up() -> bool:
        body = service.client.get(CELL, headers=service.operator).json()
        return bool(body["connected"] and body["live"]["mode"] == "idle")

    _wait(up, 60.0, "the cell's worker to be up and idle")


def _fresh_cell(service: Service) -> None:
    """Kill the worker; wait for the supervisor's new one (idle, on a new simulated cell)."""
    worker = service.client.get(CELL, headers=service.operator).json()["worker"]
    if worker["pid"] is not None:
        os.kill(worker["pid"], signal.SIGKILL)

    def restarted() -> bool:
        body = service.client.get(CELL, headers=service.operator).json()
        return bool(body["worker"]["starts"] > worker["starts"] and body["connected"])

    _wait(restarted, 60.0, "a new worker")
    _connected(service)


def _lift(service: Service) -> None:
    """Jog the tool 20 mm up off the part (hold-to-run, as an operator would)."""
    c, op = service.client, service.operator
    if c.post(f"{CELL}/jog", json={"linear_mm_per_s": [0, 0, 50]}, headers=op).status_code == 200:
        end = time.monotonic() + 0.4
        while time.monotonic() < end:
            c.post(f"{CELL}/jog/refresh", headers=op)
            time.sleep(0.05)
        c.post(f"{CELL}/jog/stop", headers=op)
    if not _poll(lambda: _true_force(service) <= RESTING_N, 2.0):
        _fresh_cell(service)


def _true_force(service: Service) -> float:
    r = service.client.get(FAULTS, headers=service.operator)
    assert r.status_code == 200, r.text
    force = r.json()["force_true_n"]
    return math.nan if force is None else float(force)


def _poll(condition: Any, timeout_s: float) -> bool:
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(0.05)
    return True


def polishing_job(service: Service) -> int:
    """A ready job started on the connected cell, once it polishes (its id); the drills here
    and the fault resets of tests/app/test_cell_fault_reset.py start from it."""
    c, op = service.client, service.operator
    _connected(service)
    job_id = _ready_job(c, service.db, op, n=6)
    assert c.post(f"{JOBS}/{job_id}/start", headers=op).status_code == 200

    def polishing() -> bool:
        job = c.get(f"{JOBS}/{job_id}", headers=op).json()
        assert job["state"] == "running", job["reason"]
        return bool(job["phase"] == "polish")

    _wait(polishing, 30.0, "polish")
    return job_id


def run_drill(service: Service, drill: Drill) -> dict[str, Any]:
    """Start a job, inject the drill while it polishes, and record how it ended (once)."""
    if drill.fault in service.outcomes:
        return service.outcomes[drill.fault]
    c, op = service.client, service.operator
    job_id = polishing_job(service)
    r = c.post(FAULTS, json={"fault": drill.fault, **drill.body}, headers=service.engineer)
    assert r.status_code == 200, r.text
    armed = r.json()["faults"]
    job = _finished(c, op, job_id, timeout_s=30.0)
    outcome: dict[str, Any] = {"armed": armed, "state": job["state"], "reason": job["reason"]}
    if drill.robot_can_move:
        deadline = time.monotonic() + BACK_OFF_S
        force = _true_force(service)
        while not force <= RESTING_N and time.monotonic() < deadline:
            time.sleep(0.1)
            force = _true_force(service)
        outcome["force_true_n"] = force
    if drill.fault == "protective_stop":
        # The cell says it cannot move: the robot's state in the live snapshot (≤ 30 Hz).
        def stopped() -> Any:
            return c.get(CELL, headers=op).json()["live"]["safety"] == "protective_stop"

        outcome["safety"] = "protective_stop" if _poll(stopped, 2.0) else "not reported"
    if drill.fault != "link_lost":  # that worker is gone, its cell with it
        r = c.delete(FAULTS, headers=service.engineer)
        assert r.status_code == 200 and r.json()["faults"] == [], r.text

        # The live snapshot (≤ 30 Hz) shows the clear within a few of its periods.
        def released() -> Any:
            return c.get(CELL, headers=op).json()["live"]["safety"] == "normal"

        outcome["cleared_safety"] = "normal" if _poll(released, 2.0) else "not released"
        _lift(service)
    service.outcomes[drill.fault] = outcome
    return outcome


def _ends_with_its_reason(service: Service, fault: str) -> None:
    drill = DRILLS[fault]
    outcome = run_drill(service, drill)
    assert outcome["state"] in ("failed", "stopped"), outcome
    assert re.search(drill.reason, outcome["reason"]), outcome


@pytest.mark.parametrize("fault", list(DRILLS))
def test_every_drill_ends_the_job_with_a_reason_naming_the_fault(
    service: Service, fault: str
) -> None:
    _ends_with_its_reason(service, fault)


@pytest.mark.parametrize("fault", [f for f, d in DRILLS.items() if d.robot_can_move])
def test_where_the_robot_can_move_the_tool_ends_backed_off(service: Service, fault: str) -> None:
    outcome = run_drill(service, DRILLS[fault])
    assert outcome["state"] in ("failed", "stopped"), outcome  # after a fault, not a finish
    assert outcome["force_true_n"] <= RESTING_N, outcome


def test_a_delayed_drill_is_armed_first_and_a_protective_stop_shows_on_the_cell(
    service: Service,
) -> None:
    silent = run_drill(service, DRILLS["sensor_silent"])
    assert [(d["fault"], d["active"], d["after_s"]) for d in silent["armed"]] == [
        ("sensor_silent", False, 0.3)
    ]
    stopped = run_drill(service, DRILLS["protective_stop"])
    assert stopped["safety"] == "protective_stop"
    assert stopped["cleared_safety"] == "normal"  # released by the clear
    # After the drills (link_lost among them, whose worker left with its link): a job runs.
    for drill in DRILLS.values():
        run_drill(service, drill)
    _connected(service)
    c, op = service.client, service.operator
    job_id = _ready_job(c, service.db, op)
    assert c.post(f"{JOBS}/{job_id}/start", headers=op).status_code == 200
    assert _finished(c, op, job_id)["state"] == "done"


TABLE1 = Path(__file__).resolve().parents[1] / "fixtures" / "paper-table1.csv"


def _table1_job(service: Service, recipe_version_id: int) -> int:
    """A released job on the paper's Table 1 path, imported from its CSV."""
    c, op = service.client, service.operator
    r = c.post(f"{API_PREFIX}/paths", json={"name": "Table 1", "waypoints": []}, headers=op)
    assert r.status_code == 201, r.text
    path_id = r.json()["id"]
    r = c.put(
        f"{API_PREFIX}/paths/{path_id}/waypoints.csv",
        content=TABLE1.read_bytes(),
        headers={**op, "content-type": "text/csv", "If-Match": f'"{r.json()["version"]}"'},
    )
    assert r.status_code == 200 and len(r.json()) == 9, r.text
    r = c.post(
        f"{API_PREFIX}/paths/{path_id}/plan",
        json={"recipe_version_id": recipe_version_id},
        headers=op,
    )
    assert r.status_code == 200, r.text
    r = c.post(JOBS, json={"path_id": path_id, "recipe_version_id": recipe_version_id}, headers=op)
    assert r.status_code == 201, r.text
    job_id = int(r.json()["id"])
    assert c.post(f"{JOBS}/{job_id}/release", headers=op).status_code == 200
    return job_id


def _idle_forces(service: Service, n: int = 5) -> list[float]:
    """The measured force of ``n`` distinct idle snapshots from ``GET /cell``, N."""
    seen: dict[float, float] = {}
    c, op = service.client, service.operator

    def enough() -> bool:
        live = c.get(CELL, headers=op).json()["live"]
        if live is not None and live["mode"] == "idle":
            seen[live["t_s"]] = live["force_measured_n"]
        return len(seen) >= n

    _wait(enough, 10.0, f"{n} idle snapshots")
    return list(seen.values())


def test_table1_runs_to_done_from_home_after_a_failed_job(service: Service) -> None:
    """The README's path on the served simulated cell, approaching from the arm's home 1.2 m
    away: before, its first tick read 435 N (the plan's surface an infinite sheet under home),
    and once that job had failed the idle arm read it on and on, so every later job failed.
    Now a failed job leaves the idle cell at ~0 N and the next job polishes to done."""
    _fresh_cell(service)  # the arm at its home, wherever the drills above left it
    c, op = service.client, service.operator
    # The 1.2 m from home at the free-space transfer speed (100 mm/s, core/job.py; at the
    # guarded approach speed alone it took two minutes), the 1.7 m curve at 100 mm/s.
    rv = _recipe_version(service.db, v_max_mm_per_s=100.0)
    # A job that fails: the sensor sends NaN from the start.
    failing = _table1_job(service, rv)
    r = c.post(FAULTS, json={"fault": "sensor_nan"}, headers=service.engineer)
    assert r.status_code == 200, r.text
    assert c.post(f"{JOBS}/{failing}/start", headers=op).status_code == 200
    job = _finished(c, op, failing, timeout_s=30.0)
    assert job["state"] == "failed" and "non-finite" in job["reason"], job
    assert c.delete(FAULTS, headers=service.engineer).status_code == 200
    forces = _idle_forces(service)
    assert max(abs(f) for f in forces) < 3.0, forces  # 0.5 N of sensor noise
    # The next job runs, from home, to done.
    job_id = _table1_job(service, rv)
    assert c.post(f"{JOBS}/{job_id}/start", headers=op).status_code == 200
    job = _finished(c, op, job_id, timeout_s=120.0)
    assert (job["state"], job["reason"]) == ("done", "finished"), job
    assert max(abs(f) for f in _idle_forces(service)) < 3.0
