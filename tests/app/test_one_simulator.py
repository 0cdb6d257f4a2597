"""One simulated cell: a served job and ``polishcell simulate`` of the same scenario give the
same figures, from the same code.

The served side is the whole service with its worker process on ``sim-ci.toml`` (the real
500 Hz loop in real time, as in ``test_cell_jobs``). The offline side is the scenario that
names that cell file and teaches the same points with the same recipe, started at rest as a
served job is (``robot.start = "rest"``), through :func:`app.sim.scenario.simulate`: the worker's
loop on the same :class:`~drivers.sim.devices.SimCell` in virtual time. Same seed (the cell's
0), so every tick after the first reads the same noise. The first tick's reading is the
sample the cell took before the job began, after however long the served cell idled; it only
feeds the approach, and is left out of the comparison.
"""

from __future__ import annotations

import csv
import io
import json
import math
from pathlib import Path

import numpy as np
from fastapi.testclient import TestClient
from sqlalchemy import Engine

from app.db import session_scope
from app.models import Job, RecipeVersion
from app.services.paths import plan_poses
from app.services.recipes import controller_kwargs, data_of, job_recipe
from app.sim import scenario as sc
from app.sim.files import telemetry_text
from tests.app.test_cell_jobs import (  # noqa: F401  (the fixtures)
    CELL_FILE,
    JOBS,
    Headers,
    _finished,
    _metrics_stored,
    _points,
    _ready_job,
    live,
    live_settings,
)

#: The figures that must agree. Those computed from tick times (settling time, contact lost,
#: speed error, loop periods) take the served loop's wall-clock stamps, jitter and all: the
#: speed error of a served job is mostly that jitter (|Δp| over a Δt the tick did not take).
FIGURES = (
    "samples",
    "force_rms_error_n",
    "force_max_abs_error_n",
    "force_peak_n",
    "force_overshoot_pct",
    "path_rms_error_mm",
    "path_max_error_mm",
)
#: Columns of the telemetry CSV that must agree tick for tick (after the first).
SAME_COLUMNS = (
    "index",
    "force_desired_n",
    "force_measured_n",
    "fz_n",
    "cmd_x_mm",
    "cmd_z_mm",
    "act_x_mm",
    "act_z_mm",
    "plan_x_mm",
    "offset_mm",
)


def _scenario_file(tmp_path: Path, recipe_version: RecipeVersion) -> Path:
    points = [[p["x"], p["y"], p["z"], p["rx"], p["ry"], p["rz"]] for p in _points(3)]
    rv = recipe_version
    text = f"""
name = "served"
description = "the job test_cell_jobs serves, as a scenario"
seed = 0
cell = "{CELL_FILE}"

[path]
points = {json.dumps(points)}
vmax_mm_per_s = {rv.v_max_mm_per_s}
t_acc_s = {rv.t_acc_s}
t_dec_s = {rv.t_dec_s}

[recipe]
force_n = {rv.force_n}
contact_threshold_n = {rv.contact_threshold_n}
approach_speed_mm_per_s = {rv.approach_speed_mm_per_s}
contact_speed_mm_per_s = {rv.approach_speed_mm_per_s}
ramp_s = {rv.force_ramp_s}
ramp_timeout_s = {rv.force_ramp_s + 10.0}
retract_mm = {rv.retract_mm}

[controller]
name = "{rv.controller}"

[robot]
start = "rest"
"""
    path = tmp_path / "served.toml"
    path.write_text(text, encoding="utf-8")
    return path


def _columns(text: str) -> dict[str, np.ndarray]:
    rows = list(csv.DictReader(io.StringIO(text)))
    names = [n for n in rows[0] if n != "phase"]
    return {n: np.array([float(r[n]) if r[n] else math.nan for r in rows]) for n in names} | {
        "phase": np.array([r["phase"] for r in rows])
    }


def test_a_served_job_and_simulate_of_its_scenario_give_the_same_figures(
    live: TestClient,  # noqa: F811
    db: Engine,
    h: Headers,
    tmp_path: Path,
) -> None:
    op = h["operator"]
    job_id = _ready_job(live, db, op)
    with session_scope(db) as s:
        job = s.get(Job, job_id)
        assert job is not None
        version = s.get(RecipeVersion, job.recipe_version_id)
        assert version is not None
        scenario = sc.load_scenario(_scenario_file(tmp_path, version))
        # The same inputs: the recipe, the controller and the plan the service builds.
        data = data_of(version)
        assert scenario.recipe == job_recipe(data)
        built = sc.build(scenario)
        assert dict(built.command.gains) == controller_kwargs(data)
        served_plan = plan_poses(
            np.asarray(job.waypoints, dtype=np.float64),
            v_max_mm_per_s=version.v_max_mm_per_s,
            t_acc_s=version.t_acc_s,
            t_dec_s=version.t_dec_s,
            rate_hz=500.0,
        )
    np.testing.assert_array_equal(built.trajectory.p_base_m, served_plan.p_base_m)

    assert live.post(f"{JOBS}/{job_id}/start", headers=op).status_code == 200
    served = _finished(live, op, job_id)
    assert served["state"] == "done", served["reason"]
    _metrics_stored(db, job_id)
    figures = live.get(f"{JOBS}/{job_id}/metrics", headers=op).json()["metrics"]
    served_csv = live.get(f"{JOBS}/{job_id}/telemetry", headers=op).text

    sim = sc.simulate(scenario)
    r = sim.result
    assert r.outcome == "done", r.fault
    for name in FIGURES:
        assert r.metrics[name] == figures[name] or math.isclose(
            r.metrics[name], figures[name], rel_tol=1e-9, abs_tol=1e-9
        ), (name, r.metrics[name], figures[name])

    # Tick for tick: the same telemetry in the same file format, but for the first reading.
    ours = _columns(telemetry_text(r))
    theirs = _columns(served_csv)
    assert list(ours["phase"]) == list(theirs["phase"])
    for name in SAME_COLUMNS:
        np.testing.assert_allclose(ours[name][1:], theirs[name][1:], rtol=1e-9, atol=1e-9)
    # The service's columns come first, in its order; the simulation's own follow.
    served_header = served_csv.splitlines()[0].split(",")
    assert telemetry_text(r).splitlines()[0].split(",")[: len(served_header)] == served_header
