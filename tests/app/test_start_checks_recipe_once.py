"""A job's start checks its JobRecipe once in the service, where it is built, and sends that
checked object on; the worker checks what comes down the pipe once (not again in the
sequencer), and still refuses a bad one."""

from __future__ import annotations

from dataclasses import replace

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import Engine

from app.main import API_PREFIX
from app.worker.commands import StartJob
from app.worker.limits import SafetyLimits
from app.worker.modes import JobRun
from core.job import JobRecipe
from tests.app.test_cell_jobs import _points, _recipe_version

JOBS = f"{API_PREFIX}/jobs"
Headers = dict[str, dict[str, str]]


@pytest.fixture
def checked(monkeypatch: pytest.MonkeyPatch) -> list[JobRecipe]:
    """Every JobRecipe whose ``validate()`` runs, in order."""
    calls: list[JobRecipe] = []
    validate = JobRecipe.validate

    def counting(self: JobRecipe) -> list[str]:
        calls.append(self)
        return validate(self)

    monkeypatch.setattr(JobRecipe, "validate", counting)
    return calls


def _started(
    client: TestClient, db: Engine, op: dict[str, str], checked: list[JobRecipe]
) -> StartJob:
    r = client.post(
        f"{API_PREFIX}/paths", json={"name": "stroke", "waypoints": _points()}, headers=op
    )
    assert r.status_code == 201, r.text
    r = client.post(
        JOBS, json={"path_id": r.json()["id"], "recipe_version_id": _recipe_version(db)}, headers=op
    )
    assert r.status_code == 201, r.text
    job_id = r.json()["id"]
    assert client.post(f"{JOBS}/{job_id}/release", headers=op).status_code == 200
    checked.clear()  # creating and releasing check the version too: not the start path
    r = client.post(f"{JOBS}/{job_id}/start", headers=op)
    assert r.status_code == 200, r.text
    supervisor = client.app.state.cell.supervisor  # type: ignore[attr-defined]
    (command,) = [m for m in supervisor.sent if isinstance(m, StartJob)]
    return command


def test_one_start_validates_the_job_recipe_once_per_process(
    client: TestClient, db: Engine, h: Headers, checked: list[JobRecipe]
) -> None:
    command = _started(client, db, h["operator"], checked)
    # The service: once, on the very object it sends to the worker.
    assert len(checked) == 1
    assert checked[0] is command.recipe
    # The worker: once more for what came down the pipe, and not again in the sequencer.
    rate_hz = client.app.state.cell.cell.robot.rate_hz  # type: ignore[attr-defined]
    run = JobRun(command, 1.0 / rate_hz, SafetyLimits())
    assert len(checked) == 2
    assert run.seq.recipe is command.recipe


def test_the_worker_still_refuses_a_bad_recipe_from_the_pipe(
    client: TestClient, db: Engine, h: Headers, checked: list[JobRecipe]
) -> None:
    command = _started(client, db, h["operator"], checked)
    bad = replace(command, recipe=replace(command.recipe, force_n=-1.0))
    rate_hz = client.app.state.cell.cell.robot.rate_hz  # type: ignore[attr-defined]
    checked.clear()
    with pytest.raises(ValueError, match=r"recipe\.force_n"):
        JobRun(bad, 1.0 / rate_hz, SafetyLimits())
    assert len(checked) == 1
