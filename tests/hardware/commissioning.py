"""The commissioning job, shared by the hardware test and its run on the simulated cell.

See tests/hardware/test_commissioning.py for what it does and how to set the cell up.
"""

from __future__ import annotations

import csv
import io
import time
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient

from app.main import API_PREFIX
from core.poses import matrix_from_rotvec

CELL = f"{API_PREFIX}/cell"
JOBS = f"{API_PREFIX}/jobs"


def _recipe(client: TestClient, headers: dict[str, str]) -> int:
    version: dict[str, Any] = {
        "force_n": 5.0,
        "v_max_mm_per_s": 5.0,
        "t_acc_s": 0.5,
        "t_dec_s": 0.5,
        "abrasive_grit": 240,
        # Recorded with the recipe; the worker does not drive the spindle or the air.
        "air_pressure_bar": 4.0,
        "tool_speed_rpm": 6000.0,
        "controller": "polishcell",
        "ke_nominal_n_per_m": 5000.0,
        "approach_speed_mm_per_s": 5.0,
        "contact_threshold_n": 2.0,
        "force_ramp_s": 1.0,
        "retract_mm": 10.0,
    }
    body = {"name": f"commissioning {int(time.time())}", "version": version}
    r = client.post(f"{API_PREFIX}/recipes", json=body, headers=headers)
    assert r.status_code == 201, r.text
    return int(r.json()["version"]["id"])


def commissioning_job(client: TestClient, headers: dict[str, str]) -> dict[str, Any]:
    """Run the check's job through the API; its metrics (asserts as it goes)."""
    status = client.get(CELL, headers=headers).json()
    assert status["live"]["safety"] in ("normal", "reduced"), status
    pose = np.array(status["live"]["pose_act_mm_rad"], dtype=np.float64)
    axis = matrix_from_rotvec(pose[3:])[:, 2]  # the tool axis, base frame
    along = np.cross(axis, [0.0, 0.0, 1.0])
    if np.linalg.norm(along) < 1e-6:
        along = np.array([1.0, 0.0, 0.0])
    along /= np.linalg.norm(along)
    start = pose[:3] + 10.0 * axis  # 10 mm into the plate (the tool axis points into it)
    points = [
        {k: float(v) for k, v in zip(("x", "y", "z"), start + s * along, strict=True)}
        | dict(zip(("rx", "ry", "rz"), map(float, pose[3:]), strict=True))
        for s in (0.0, 15.0, 30.0)
    ]
    r = client.post(
        f"{API_PREFIX}/paths", json={"name": "commissioning", "waypoints": points}, headers=headers
    )
    assert r.status_code == 201, r.text
    cell_name = status["name"]
    r = client.post(
        JOBS,
        json={
            "path_id": r.json()["id"],
            "recipe_version_id": _recipe(client, headers),
            "cell": cell_name,
        },
        headers=headers,
    )
    assert r.status_code == 201, r.text
    job_id = r.json()["id"]
    assert client.post(f"{JOBS}/{job_id}/release", headers=headers).status_code == 200
    assert client.post(f"{JOBS}/{job_id}/start", headers=headers).status_code == 200
    deadline = time.monotonic() + 120
    while (job := client.get(f"{JOBS}/{job_id}", headers=headers).json())["state"] == "running":
        if time.monotonic() > deadline:
            client.post(f"{JOBS}/{job_id}/abort", headers=headers)
            pytest.fail("the job did not finish within 120 s: aborted")
        time.sleep(0.2)
    assert job["state"] == "done", job["reason"]
    time.sleep(2.0)  # the writer's last chunks
    metrics = client.get(f"{JOBS}/{job_id}/metrics", headers=headers).json()
    assert metrics["telemetry"].get("dropped", 0) == 0, metrics
    assert metrics["metrics"]["force_rms_error_n"] < 2.0, metrics
    rows = list(
        csv.DictReader(io.StringIO(client.get(f"{JOBS}/{job_id}/telemetry", headers=headers).text))
    )
    phases = {r["phase"] for r in rows}
    assert {"approach", "contact", "ramp", "polish", "retract"} <= phases
    end = client.get(CELL, headers=headers).json()["live"]
    assert end["mode"] == "idle" and abs(end["force_measured_n"] or 0.0) < 2.0
    return metrics
