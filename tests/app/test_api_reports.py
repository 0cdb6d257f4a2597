"""``/api/v1/reports``: a job's report, roughness statistics, material removal, plots, exports.

A finished job is made cheaply: a job created and released through the API, moved to ``done``
in the database, with synthetic telemetry written by the worker's own
:class:`~app.worker.telemetry.TelemetryWriter` and its metrics stored as the cell stores them.
No worker runs here (tests/app/test_cell_jobs.py runs a real one).
"""

from __future__ import annotations

import csv
import io
import math
import re
import time
from typing import Any

import numpy as np
import pytest
import scipy.stats
from fastapi.testclient import TestClient
from sqlalchemy import Engine, func, select

from app.db import session_scope
from app.main import API_PREFIX
from app.models import AuditLog, Job, JobHeightMap, RoughnessMeasurement
from app.services import jobs as job_svc
from app.services import reports as svc
from app.worker.telemetry import (
    PHASE_CODES,
    TELEMETRY_COLUMNS,
    TelemetryWriter,
    metrics_from_telemetry,
    read_telemetry,
)
from core.metrics import METRIC_NAMES, metrics_to_jsonable
from core.roughness import roughness_table
from tests.app.api_helpers import locs, problem
from tests.app.test_api_jobs import _recipe_version
from tests.app.test_api_paths import PATHS, _wp

REPORTS = f"{API_PREFIX}/reports"
JOBS = f"{API_PREFIX}/jobs"
Headers = dict[str, dict[str, str]]
RATE_HZ = 500.0


# --- a finished job with synthetic telemetry --------------------------------------------------


def synthetic_rows(duration_s: float = 6.0, rate_hz: float = RATE_HZ, seed: int = 1) -> np.ndarray:
    """Ticks of a plausible job, :data:`TELEMETRY_COLUMNS` order, SI: 0.6 s approach, 0.2 s
    contact, 0.3 s ramp to 10 N, polish along x from 400 to 460 mm, 0.5 s retract, a final
    ``done`` tick."""
    rng = np.random.default_rng(seed)
    n = round(duration_s * rate_hz)
    t = np.arange(n) / rate_hz
    t_contact, t_ramp, t_polish = 0.6, 0.8, 1.1
    t_retract = duration_s - 0.5
    phase = np.select(
        [t < t_contact, t < t_ramp, t < t_polish, t < t_retract],
        [PHASE_CODES[p] for p in ("approach", "contact", "ramp", "polish")],
        PHASE_CODES["retract"],
    ).astype(np.float64)
    phase[-1] = PHASE_CODES["done"]
    s = np.clip((t - t_polish) / (t_retract - t_polish), 0.0, 1.0)
    plan = np.column_stack([0.400 + 0.060 * s, np.full(n, -0.100), np.full(n, 0.290)])
    v_plan = np.where((t >= t_polish) & (t < t_retract), 0.060 / (t_retract - t_polish), 0.0)
    f_des = np.select(
        [t < t_ramp, t < t_polish, t < t_retract], [0.0, 10.0 * (t - t_ramp) / 0.3, 10.0], 0.0
    )
    f_meas = np.where(
        (t >= t_contact) & (t < t_retract),
        f_des + 0.3 * np.sin(2 * math.pi * 3 * t) + rng.normal(0, 0.2, n),
        rng.normal(0, 0.05, n),
    )
    along = np.where(t < t_contact, -0.004 * (1 - t / t_contact), 0.0002 * f_meas / 10)
    act = plan + np.column_stack(
        [rng.normal(0, 2e-5, n), rng.normal(0, 2e-5, n), -along]  # the tool axis is -z
    )
    cmd = act + 1e-5
    cols = {
        "t_s": t + 1000.0,
        "phase": phase,
        "index": np.arange(n, dtype=np.float64),
        "force_desired_n": f_des,
        "force_measured_n": f_meas,
        "fx_n": np.zeros(n),
        "fy_n": np.zeros(n),
        "fz_n": f_meas,
        "tx_n_m": np.zeros(n),
        "ty_n_m": np.zeros(n),
        "tz_n_m": np.zeros(n),
        "cmd_x_m": cmd[:, 0],
        "cmd_y_m": cmd[:, 1],
        "cmd_z_m": cmd[:, 2],
        "cmd_rx_rad": np.zeros(n),
        "cmd_ry_rad": np.full(n, math.pi),
        "cmd_rz_rad": np.zeros(n),
        "act_x_m": act[:, 0],
        "act_y_m": act[:, 1],
        "act_z_m": act[:, 2],
        "act_rx_rad": np.zeros(n),
        "act_ry_rad": np.full(n, math.pi),
        "act_rz_rad": np.zeros(n),
        "plan_x_m": plan[:, 0],
        "plan_y_m": plan[:, 1],
        "plan_z_m": plan[:, 2],
        "axis_x": np.zeros(n),
        "axis_y": np.zeros(n),
        "axis_z": np.full(n, -1.0),
        "v_plan_m_per_s": v_plan,
        "offset_m": along,
        "stiffness_n_per_m": np.full(n, 5000.0),
        "loop_period_s": 1.0 / rate_hz + rng.normal(0, 2e-5, n),
    }
    return np.column_stack([cols[c] for c in TELEMETRY_COLUMNS])


def _released_job(client: TestClient, db: Engine, h: Headers) -> int:
    r = client.post(
        PATHS,
        json={"name": "stroke", "waypoints": [_wp(50.0 * i) for i in range(3)]},
        headers=h["operator"],
    )
    assert r.status_code == 201, r.text
    rv = _recipe_version(db, name=f"P240 finish {time.monotonic_ns()}")
    r = client.post(
        JOBS, json={"path_id": r.json()["id"], "recipe_version_id": rv}, headers=h["operator"]
    )
    assert r.status_code == 201, r.text
    job_id = int(r.json()["id"])
    r = client.post(f"{JOBS}/{job_id}/release", headers=h["operator"])
    assert r.status_code == 200, r.text
    return job_id


def finished_job(
    client: TestClient,
    db: Engine,
    h: Headers,
    duration_s: float = 6.0,
    state: str = "done",
    seed: int = 1,
    reason: str = "finished",
) -> int:
    """A job that ran on no cell: ``done`` with synthetic telemetry and stored metrics."""
    job_id = _released_job(client, db, h)
    with session_scope(db) as s:
        job = s.get(Job, job_id)
        assert job is not None
        job_svc.transition(s, None, job, "running")
    writer = TelemetryWriter(db, job_id, chunk_s=1.0, max_queue=10**7)
    for row in synthetic_rows(duration_s, seed=seed).tolist():
        assert writer.put(row)
    report = writer.close(60.0)
    assert report.rows == round(duration_s * RATE_HZ) and not report.errors
    metrics = metrics_from_telemetry(
        read_telemetry(db, job_id), contact_threshold_n=2.0, nominal_period_s=1 / RATE_HZ
    )
    with session_scope(db) as s:
        job = s.get(Job, job_id)
        assert job is not None
        job_svc.transition(s, None, job, state, reason)
        job.metrics = {
            **metrics_to_jsonable(metrics),
            "telemetry": {"rows": report.rows, "chunks": report.chunks, "dropped": 0},
        }
    return job_id


@pytest.fixture
def job(client: TestClient, db: Engine, h: Headers) -> int:
    return finished_job(client, db, h)


# --- roughness data ---------------------------------------------------------------------------


def paired_values(
    n: int, mean: float, sd: float, reduction: float, seed: int
) -> tuple[list[float], list[float], list[float]]:
    """Before, baseline and after: the same locations (correlated), lower after."""
    rng = np.random.default_rng(seed)
    location = rng.normal(0, sd, n)
    before = np.abs(mean + location + rng.normal(0, sd / 4, n))
    baseline = np.abs(0.5 * mean + 0.5 * location + rng.normal(0, sd / 4, n))
    after = np.abs((1 - reduction) * mean + 0.3 * location + rng.normal(0, sd / 4, n))
    return (
        [round(float(v), 3) for v in before],
        [round(float(v), 3) for v in baseline],
        [round(float(v), 3) for v in after],
    )


def roughness_body(points: int = 2, n: int = 9, baseline: bool = True) -> dict[str, Any]:
    out = []
    for k in range(points):
        entry: dict[str, Any] = {"point": f"MP{k + 1}"}
        for m, (metric, mean) in enumerate((("Ra", 55.0), ("Rz", 110.0))):
            before, base, after = paired_values(n, mean, mean / 2, 0.75, seed=10 * k + m)
            entry[metric] = {"before": before, "after": after}
            if baseline:
                entry[metric]["baseline"] = base
        out.append(entry)
    return {"points": out}


def _as_input(body: dict[str, Any]) -> dict[str, dict[str, dict[str, list[float]]]]:
    return {
        p["point"]: {m: p[m] for m in ("Ra", "Rz") if p.get(m) is not None} for p in body["points"]
    }


def _count(db: Engine, model: Any) -> int:
    with session_scope(db) as s:
        return int(s.scalar(select(func.count()).select_from(model)) or 0)


def _audit(db: Engine, action: str) -> list[AuditLog]:
    with session_scope(db) as s:
        return list(s.scalars(select(AuditLog).where(AuditLog.action == action)))


def test_put_roughness_json_answers_the_papers_statistics(
    client: TestClient, db: Engine, h: Headers, job: int
) -> None:
    body = roughness_body(points=2, n=9)
    r = client.put(f"{REPORTS}/{job}/roughness", json=body, headers=h["operator"])
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["holm_family"] == "table"
    assert out["tests"] == 8  # 2 points × 2 metrics × 2 comparisons
    assert [(row["point"], row["metric"]) for row in out["table"]] == [
        ("MP1", "Ra"),
        ("MP1", "Rz"),
        ("MP2", "Ra"),
        ("MP2", "Rz"),
    ]
    expected = roughness_table(_as_input(body))
    for row, ref in zip(out["table"], expected, strict=True):
        values = body["points"][int(row["point"][2:]) - 1][row["metric"]]
        assert row["n"] == 9
        assert row["before"]["mean"] == pytest.approx(np.mean(values["before"]))
        assert row["after"]["sd"] == pytest.approx(np.std(values["after"], ddof=1))
        t, p = scipy.stats.ttest_rel(values["before"], values["after"])
        assert row["after_vs_before"]["t"] == pytest.approx(t)
        assert row["after_vs_before"]["p"] == pytest.approx(p)
        assert row["after_vs_before"]["p_adj"] == pytest.approx(ref.p_adj_after_vs_before)
        assert row["after_vs_before"]["p_adj"] >= row["after_vs_before"]["p"]
        assert row["after_vs_before"]["d_z"] == pytest.approx(ref.after_vs_before.d_z)
        assert row["after_vs_baseline"]["d_av"] == pytest.approx(ref.after_vs_baseline.d_av)
    # Read back: the same, and the stored values are the sent ones in order.
    r = client.get(f"{REPORTS}/{job}/roughness", headers=h["mes"])
    assert r.status_code == 200, r.text
    assert r.json()["table"] == out["table"]
    assert r.json()["points"][1]["Rz"]["after"] == body["points"][1]["Rz"]["after"]
    assert _count(db, RoughnessMeasurement) == 2 * 2 * 3 * 9
    (row,) = _audit(db, "report.roughness")
    assert row.object_type == "job" and row.object_id == str(job)
    assert row.before is None and row.after == {"points": ["MP1", "MP2"], "values": 108}


def test_holm_family_per_comparison_is_less_strict(
    client: TestClient, h: Headers, job: int
) -> None:
    r = client.put(f"{REPORTS}/{job}/roughness", json=roughness_body(), headers=h["engineer"])
    assert r.status_code == 200, r.text
    table = r.json()["table"]
    r = client.get(f"{REPORTS}/{job}/roughness?holm_family=comparison", headers=h["engineer"])
    assert r.status_code == 200, r.text
    assert r.json()["holm_family"] == "comparison"
    per = r.json()["table"]
    for a, b in zip(table, per, strict=True):
        assert b["after_vs_before"]["p_adj"] <= a["after_vs_before"]["p_adj"]
        assert b["after_vs_before"]["p"] == a["after_vs_before"]["p"]
    assert any(
        b["after_vs_before"]["p_adj"] < a["after_vs_before"]["p_adj"]
        for a, b in zip(table, per, strict=True)
    )


def test_put_roughness_replaces_the_old_data(
    client: TestClient, db: Engine, h: Headers, job: int
) -> None:
    assert (
        client.put(
            f"{REPORTS}/{job}/roughness", json=roughness_body(3), headers=h["admin"]
        ).status_code
        == 200
    )
    r = client.put(
        f"{REPORTS}/{job}/roughness",
        json=roughness_body(1, n=4, baseline=False),
        headers=h["admin"],
    )
    assert r.status_code == 200, r.text
    assert [p["point"] for p in r.json()["points"]] == ["MP1"]
    assert r.json()["table"][0]["baseline"] is None
    assert r.json()["table"][0]["after_vs_baseline"] is None
    assert _count(db, RoughnessMeasurement) == 2 * 2 * 4
    rows = _audit(db, "report.roughness")
    assert rows[-1].before == {"points": ["MP1", "MP2", "MP3"], "values": 162}


def test_put_roughness_csv(client: TestClient, db: Engine, h: Headers, job: int) -> None:
    body = roughness_body(points=2, n=5)
    lines = ["point,metric,stage,value"]
    for p in body["points"]:
        for metric in ("Ra", "Rz"):
            for stage in ("before", "baseline", "after"):
                lines += [f"{p['point']},{metric},{stage},{v}" for v in p[metric][stage]]
    r = client.put(
        f"{REPORTS}/{job}/roughness",
        content="\n".join(lines) + "\n",
        headers={**h["operator"], "Content-Type": "text/csv"},
    )
    assert r.status_code == 200, r.text
    r2 = client.put(f"{REPORTS}/{job}/roughness", json=body, headers=h["operator"])
    assert r2.json()["table"] == r.json()["table"]


@pytest.mark.parametrize(
    ("text", "fragment"),
    [
        ("point,metric,stage\nMP1,Ra,before\n", "header: missing column value"),
        ("point,metric,stage,value\nMP1,Ra,before,1\nMP1,Ra,before,x\n", "row 3, column value"),
        ("point,metric,stage,value\nMP1,Rq,before,1\n", "row 2, column metric"),
        (
            "point,metric,stage,value\nMP1,Ra,before,1\nMP1,Ra,before,2\nMP1,Ra,after,1\n",
            "row 4",
        ),
    ],
)
def test_bad_roughness_csv_is_422_naming_the_row_and_stores_nothing(
    client: TestClient, db: Engine, h: Headers, job: int, text: str, fragment: str
) -> None:
    r = client.put(
        f"{REPORTS}/{job}/roughness",
        content=text,
        headers={**h["operator"], "Content-Type": "text/csv"},
    )
    body = problem(r, 422)
    assert fragment in body["detail"], body["detail"]
    assert locs(body) == {("body",)}
    (error,) = body["errors"]
    assert error["msg"].startswith("CSV file: "), error
    _assert_plain(error["msg"])
    assert _count(db, RoughnessMeasurement) == 0
    assert _audit(db, "report.roughness") == []


#: What an operator must not read in a message: a JSON path (``points[0].Ra.after``,
#: ``body.points.0``), the body's name, pydantic's sentences or type names.
CODE_WORDS = re.compile(
    r"points\[|\.(Ra|Rz|after|before|baseline)\b|\bbody\b|[a-z]\.\d|Input should|_type\b"
)


def _assert_plain(message: str) -> None:
    assert CODE_WORDS.search(message) is None, message


def _point(**metrics: Any) -> dict[str, Any]:
    return {"points": [{"point": "MP1", **metrics}]}


@pytest.mark.parametrize(
    ("body", "loc", "message"),
    [
        (
            _point(Ra={"before": [1.0, 2.0], "after": [1.0]}),
            ("body", "points", 0, "Ra", "after"),
            "Measuring point MP1, Ra, after: needs at least 2 sub-measurements for an SD, got 1",
        ),
        (
            _point(Ra={"before": [1.0, 2.0, 3.0], "after": [1.0, 2.0]}),
            ("body", "points", 0, "Ra", "after"),
            "Measuring point MP1, Ra, after: 2 values, but before has 3: paired stages need one "
            "value per sub-measurement each",
        ),
        (
            _point(Ra={"before": [1.0, 2.0], "baseline": [1.0, 2.0, 3.0], "after": [1.0, 2.0]}),
            ("body", "points", 0, "Ra", "baseline"),
            "Measuring point MP1, Ra, baseline: 3 values, but before has 2: paired stages need "
            "one value per sub-measurement each",
        ),
        (
            _point(Ra={"before": [1.0, -2.0], "after": [1.0, 1.0]}),
            ("body", "points", 0, "Ra", "before", 1),
            "Measuring point MP1, Ra, before, value 2: must be ≥ 0 µm, got -2.0",
        ),
        (
            _point(Ra={"before": [1.0, "2"], "after": [1.0, 1.0]}),
            ("body", "points", 0, "Ra", "before", 1),
            "Measuring point MP1, Ra, before, value 2: must be a number (µm), got '2'",
        ),
        (
            _point(Ra={"before": [1.0, 2.0]}),
            ("body", "points", 0, "Ra", "after"),
            "Measuring point MP1, Ra, after: required: each metric needs before and after",
        ),
        (_point(), ("body", "points", 0), "Measuring point MP1: give Ra or Rz (or both)"),
        (
            _point(Rq={"before": [1.0, 2.0], "after": [1.0, 1.0]}),
            ("body", "points", 0, "Rq"),
            "Measuring point MP1, Rq: unknown metric, expected Ra or Rz",
        ),
        (
            _point(Ra={"before": [1.0, 2.0], "after": [1.0, 1.0], "later": [1.0, 1.0]}),
            ("body", "points", 0, "Ra", "later"),
            "Measuring point MP1, Ra, later: unknown stage, expected before, baseline, after",
        ),
        (
            {"points": []},
            ("body", "points"),
            "Roughness data: give at least one measuring point",
        ),
        (
            {
                "points": [
                    {"point": "MP1", "Ra": {"before": [1.0, 2.0], "after": [1.0, 1.0]}},
                    {"point": "MP1", "Ra": {"before": [1.0, 2.0], "after": [1.0, 1.0]}},
                ]
            },
            ("body", "points", 1, "point"),
            "Measuring point 2, label: MP1 is given twice (also measuring point 1)",
        ),
        (
            {"points": [{"point": " ", "Ra": {"before": [1, 2], "after": [1, 1]}}]},
            ("body", "points", 0, "point"),
            "Measuring point 1, label: must not be blank or hold control characters",
        ),
        (
            {"points": [{"Ra": {"before": [1, 2], "after": [1, 1]}}]},
            ("body", "points", 0, "point"),
            "Measuring point 1, label: needs a label",
        ),
    ],
)
def test_bad_roughness_json_is_422_naming_the_field_and_stores_nothing(
    client: TestClient,
    db: Engine,
    h: Headers,
    job: int,
    body: dict[str, Any],
    loc: tuple[Any, ...],
    message: str,
) -> None:
    """The loc is the machine path; the message, which the report page shows, is in words:
    the point's label (its number when the label is the problem), the metric, the stage."""
    r = client.put(f"{REPORTS}/{job}/roughness", json=body, headers=h["operator"])
    out = problem(r, 422)
    assert loc in locs(out), out
    messages = {tuple(e["loc"]): e["msg"] for e in out["errors"]}
    assert messages[loc] == message
    for text in (*messages.values(), out["detail"]):
        _assert_plain(text)
    assert _count(db, RoughnessMeasurement) == 0
    assert _audit(db, "report.roughness") == []


def test_a_roughness_message_names_the_point_by_its_label_the_metric_and_the_stage(
    client: TestClient, h: Headers, job: int
) -> None:
    """The issue's example: 26 values after, 27 before, at the second point (MP2) of a table,
    once as JSON and once as CSV (which names the point the same way)."""
    body = roughness_body(points=2, n=27, baseline=False)
    body["points"][1]["Ra"]["after"] = body["points"][1]["Ra"]["after"][:26]
    r = client.put(f"{REPORTS}/{job}/roughness", json=body, headers=h["operator"])
    out = problem(r, 422)
    expected = (
        "Measuring point MP2, Ra, after: 26 values, but before has 27: paired stages need one "
        "value per sub-measurement each"
    )
    assert out["errors"] == [
        {"loc": ["body", "points", 1, "Ra", "after"], "msg": expected, "type": "value_error"}
    ]
    assert out["detail"] == expected
    # The CSV: its parser names the row counts of MP2's Ra in words too.
    rows = ["point,metric,stage,value"] + [
        f"{p['point']},{metric},{stage},{v}"
        for p in body["points"]
        for metric in ("Ra", "Rz")
        for stage in ("before", "after")
        for v in p[metric][stage]
    ]
    r = client.put(
        f"{REPORTS}/{job}/roughness",
        content="\n".join(rows) + "\n",
        headers={**h["operator"], "Content-Type": "text/csv"},
    )
    out = problem(r, 422)
    assert out["detail"] == (
        "CSV file: measuring point MP2, Ra: stages have unequal row counts (before 27, "
        "after 26); paired stages need one row per sub-measurement each"
    )


def test_put_roughness_refuses_other_media_types(client: TestClient, h: Headers, job: int) -> None:
    r = client.put(
        f"{REPORTS}/{job}/roughness",
        content=b"<points/>",
        headers={**h["operator"], "Content-Type": "application/xml"},
    )
    assert "application/xml" in problem(r, 415)["detail"]
    r = client.put(
        f"{REPORTS}/{job}/roughness",
        content=b"\xff\xfe",
        headers={**h["operator"], "Content-Type": "text/csv"},
    )
    assert "UTF-8" in problem(r, 422)["detail"]


def test_roughness_of_a_job_that_has_not_ended_is_409(
    client: TestClient, db: Engine, h: Headers
) -> None:
    job_id = _released_job(client, db, h)
    r = client.put(f"{REPORTS}/{job_id}/roughness", json=roughness_body(1), headers=h["operator"])
    assert "ready" in problem(r, 409)["detail"]
    r = client.get(f"{REPORTS}/{job_id}/roughness", headers=h["operator"])
    assert r.status_code == 200 and r.json()["table"] == []


# --- height maps and removal ------------------------------------------------------------------


def height_map_csv(
    depth_mm: float = 0.0, nx: int = 21, ny: int = 11, noise: float = 0.0, x0_mm: float = 10.0
) -> str:
    """A tilted plate on a 0.5 mm grid from ``x0_mm``, lowered by a Gaussian dimple of
    ``depth_mm``."""
    rng = np.random.default_rng(7)
    lines = ["x_mm,y_mm,z_mm"]
    for j in range(ny):
        for i in range(nx):
            x, y = x0_mm + 0.5 * i, -3.0 + 0.5 * j
            dimple = depth_mm * math.exp(-((x - 15.0) ** 2 + (y + 0.5) ** 2) / 4.0)
            z = 1.0 + 0.01 * x - dimple + noise * rng.normal()
            lines.append(f"{x:.3f},{y:.3f},{z:.6f}")
    return "\n".join(lines) + "\n"


def _maps(before: str, after: str, **data: Any) -> dict[str, Any]:
    return {
        "files": {
            "before": ("before.csv", before.encode(), "text/csv"),
            "after": ("after.csv", after.encode(), "text/csv"),
        },
        "data": data,
    }


def _removed_mm3(before: str, after: str) -> float:
    def grid(text: str) -> np.ndarray:
        rows = list(csv.DictReader(io.StringIO(text)))
        return np.array([float(r["z_mm"]) for r in rows])

    return float(np.sum(np.maximum(grid(before) - grid(after), 0.0)) * 0.25)


def test_height_maps_give_the_volume_and_the_mrr_over_the_polish_time(
    client: TestClient, db: Engine, h: Headers, job: int
) -> None:
    before, after = height_map_csv(0.0), height_map_csv(0.05)
    r = client.put(f"{REPORTS}/{job}/height-maps", headers=h["operator"], **_maps(before, after))
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["grid"] == {
        "x0_mm": 10.0,
        "y0_mm": -3.0,
        "dx_mm": 0.5,
        "dy_mm": 0.5,
        "nx": 21,
        "ny": 11,
    }
    assert out["files"] == {"before": "before.csv", "after": "after.csv"}
    assert out["area_mm2"] == pytest.approx(21 * 11 * 0.25)
    assert out["removed_volume_mm3"] == pytest.approx(_removed_mm3(before, after), rel=1e-6)
    assert out["removed_volume_mm3"] > 0.4
    assert out["net_volume_mm3"] == pytest.approx(
        out["removed_volume_mm3"] - out["added_volume_mm3"]
    )
    # The time: the job's polish phase, 1.1 s to 5.5 s of the synthetic run.
    assert out["time_source"] == "polish_phase"
    assert out["time_s"] == pytest.approx(4.4, abs=0.003)
    assert out["mrr_mm3_per_s"] == pytest.approx(out["removed_volume_mm3"] / out["time_s"])
    assert client.get(f"{REPORTS}/{job}/removal", headers=h["mes"]).json() == out
    (row,) = _audit(db, "report.height_maps")
    assert row.after == {
        "before": {"filename": "before.csv", "nx": 21, "ny": 11, "time_s": None},
        "after": {"filename": "after.csv", "nx": 21, "ny": 11, "time_s": None},
    }
    # A time given wins, and replaces the maps.
    r = client.put(
        f"{REPORTS}/{job}/height-maps", headers=h["engineer"], **_maps(before, after, time_s="60")
    )
    assert r.status_code == 200, r.text
    assert r.json()["time_source"] == "given" and r.json()["time_s"] == 60.0
    assert r.json()["mrr_mm3_per_s"] == pytest.approx(out["removed_volume_mm3"] / 60.0)
    assert _count(db, JobHeightMap) == 2


@pytest.mark.parametrize(
    ("before", "after", "data", "loc", "fragment"),
    [
        (height_map_csv(), height_map_csv(nx=20), {}, ("body", "after"), "share one grid"),
        (
            height_map_csv(),
            height_map_csv(x0_mm=10.2),
            {},
            ("body", "after"),
            "Height maps: the grid's first x: after has 10.2 mm but before has 10 mm",
        ),
        (height_map_csv(), "x_mm,y_mm\n1,2\n", {}, ("body", "after"), "missing column z_mm"),
        (
            height_map_csv(),
            height_map_csv().replace("\n10.500,-3.000,", "\n10.700,-3.000,", 1),
            {},
            ("body", "after"),
            "row 3, column x_mm",
        ),
        ("", height_map_csv(), {}, ("body", "before"), "empty"),
        (height_map_csv(), height_map_csv(), {"time_s": "0"}, ("body", "time_s"), ""),
        (height_map_csv(), height_map_csv(), {"time_s": "nan"}, ("body", "time_s"), ""),
    ],
)
def test_bad_height_maps_are_422_and_store_nothing(
    client: TestClient,
    db: Engine,
    h: Headers,
    job: int,
    before: str,
    after: str,
    data: dict[str, Any],
    loc: tuple[Any, ...],
    fragment: str,
) -> None:
    r = client.put(
        f"{REPORTS}/{job}/height-maps", headers=h["operator"], **_maps(before, after, **data)
    )
    out = problem(r, 422)
    assert loc in locs(out), out
    assert fragment in out["detail"], out["detail"]
    # In words: which map (or the polishing time), then the row and column of its file. (A
    # time that is not > 0 is refused by the form's schema, in pydantic's words: the report
    # page checks it before it sends, web/static/js/report.js.)
    (error,) = out["errors"]
    if loc != ("body", "time_s"):
        assert error["msg"].startswith("Height map"), error
        assert re.search(r"\b([xy]0|d[xy])_mm\b", error["msg"]) is None, error
    assert _count(db, JobHeightMap) == 0
    assert _audit(db, "report.height_maps") == []


def test_removal_without_maps_is_404(client: TestClient, h: Headers, job: int) -> None:
    assert (
        "no height maps"
        in problem(client.get(f"{REPORTS}/{job}/removal", headers=h["operator"]), 404)["detail"]
    )


def test_a_job_that_never_polished_has_no_mrr_unless_given_a_time(
    client: TestClient, db: Engine, h: Headers
) -> None:
    job_id = finished_job(client, db, h, duration_s=1.0, state="failed")  # ends in the ramp
    before, after = height_map_csv(0.0), height_map_csv(0.05)
    r = client.put(f"{REPORTS}/{job_id}/height-maps", headers=h["operator"], **_maps(before, after))
    assert r.status_code == 200, r.text
    assert r.json()["time_s"] is None and r.json()["mrr_mm3_per_s"] is None
    assert r.json()["time_source"] is None
    assert r.json()["removed_volume_mm3"] > 0


# --- the report, plots, exports ---------------------------------------------------------------


def test_report_holds_everything_the_page_shows(
    client: TestClient, db: Engine, h: Headers, job: int
) -> None:
    client.put(f"{REPORTS}/{job}/roughness", json=roughness_body(), headers=h["operator"])
    client.put(
        f"{REPORTS}/{job}/height-maps",
        headers=h["operator"],
        **_maps(height_map_csv(), height_map_csv(0.02)),
    )
    r = client.get(f"{REPORTS}/{job}", headers=h["mes"])
    assert r.status_code == 200, r.text
    rep = r.json()
    assert rep["job"]["id"] == job and rep["job"]["state"] == "done"
    assert rep["job"]["recipe"]["force_n"] == 20.0 and rep["job"]["recipe"]["version"] == 1
    assert rep["has_run"] is True
    assert set(rep["metrics"]["values"]) == set(METRIC_NAMES)
    assert rep["metrics"]["final"] is True
    assert rep["metrics"]["values"]["samples"] == 3000
    assert 0.1 < rep["metrics"]["values"]["force_rms_error_n"] < 0.6
    assert rep["metrics"]["units"]["force_rms_error_n"] == "N"
    tel = rep["telemetry"]
    assert tel["rows"] == 3000 and tel["duration_s"] == pytest.approx(5.998)
    assert tel["phases_s"]["approach"] == pytest.approx(0.6, abs=0.003)
    assert tel["polish_time_s"] == pytest.approx(4.4, abs=0.003)
    assert len(rep["roughness"]["table"]) == 4
    assert rep["removal"]["time_source"] == "polish_phase"
    assert rep["links"]["plots"]["force"] == f"{REPORTS}/{job}/plots/force.svg"
    assert rep["links"]["telemetry"] == f"{JOBS}/{job}/telemetry"


def test_report_of_a_job_that_never_ran(client: TestClient, db: Engine, h: Headers) -> None:
    job_id = _released_job(client, db, h)
    r = client.get(f"{REPORTS}/{job_id}", headers=h["operator"])
    assert r.status_code == 200, r.text
    assert r.json()["has_run"] is False and r.json()["links"]["plots"] == {}
    assert all(v is None for v in r.json()["metrics"]["values"].values())
    for url in ("plots/force.svg", "plots/path3d.svg", "report.pdf"):
        assert (
            "has not run"
            in problem(client.get(f"{REPORTS}/{job_id}/{url}", headers=h["operator"]), 409)[
                "detail"
            ]
        )
    assert client.get(f"{REPORTS}/{job_id}/report.csv", headers=h["operator"]).status_code == 200


def test_unknown_jobs_are_404(client: TestClient, h: Headers) -> None:
    for url in (
        "999",
        "999/roughness",
        "999/removal",
        "999/plots/force.svg",
        "999/report.pdf",
        "999/report.csv",
    ):
        problem(client.get(f"{REPORTS}/{url}", headers=h["operator"]), 404)
    problem(
        client.put(f"{REPORTS}/999/roughness", json=roughness_body(1), headers=h["operator"]), 404
    )
    assert (
        "a: no job 999"
        in problem(client.get(f"{REPORTS}/compare?a=999&b=998", headers=h["operator"]), 404)[
            "detail"
        ]
    )
    problem(client.get(f"{REPORTS}/1/plots/torque.svg", headers=h["operator"]), 422)


@pytest.mark.parametrize("name", svc.PLOTS)
def test_plots_are_svg(client: TestClient, h: Headers, job: int, name: str) -> None:
    r = client.get(f"{REPORTS}/{job}/plots/{name}.svg", headers=h["mes"])
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "image/svg+xml"
    assert r.text.lstrip().startswith("<?xml") and "<svg" in r.text
    assert f"job {job}" in r.text  # the title, as text
    if name == "path3d":
        assert "|F measured - F desired| in contact (N)" in r.text  # the colour bar
        assert "data:image/png;base64" in r.text  # the coloured path, rasterised


def test_report_csv_is_one_long_table(client: TestClient, h: Headers, job: int) -> None:
    client.put(f"{REPORTS}/{job}/roughness", json=roughness_body(), headers=h["operator"])
    client.put(
        f"{REPORTS}/{job}/height-maps",
        headers=h["operator"],
        **_maps(height_map_csv(), height_map_csv(0.02), time_s="30"),
    )
    r = client.get(f"{REPORTS}/{job}/report.csv", headers=h["operator"])
    assert r.status_code == 200, r.text
    assert r.headers["content-type"].startswith("text/csv")
    assert f'filename="job-{job}-report.csv"' in r.headers["content-disposition"]
    rows = list(csv.DictReader(io.StringIO(r.text)))
    assert list(rows[0]) == list(svc.CSV_COLUMNS)
    assert {row["section"] for row in rows} == {
        "job",
        "metrics",
        "telemetry",
        "roughness",
        "removal",
    }
    rep = client.get(f"{REPORTS}/{job}", headers=h["operator"]).json()

    def value(section: str, quantity: str, **where: str) -> str:
        (found,) = [
            row["value"]
            for row in rows
            if row["section"] == section
            and row["quantity"] == quantity
            and all(row[k] == v for k, v in where.items())
        ]
        return found

    assert float(value("metrics", "force_rms_error_n")) == pytest.approx(
        rep["metrics"]["values"]["force_rms_error_n"]
    )
    mp2 = rep["roughness"]["table"][3]
    assert float(
        value("roughness", "mean", point="MP2", metric="Rz", stage="after")
    ) == pytest.approx(mp2["after"]["mean"])
    assert float(
        value("roughness", "p_adj", point="MP2", metric="Rz", stage="after_vs_before")
    ) == pytest.approx(mp2["after_vs_before"]["p_adj"])
    assert float(value("removal", "mrr_mm3_per_s")) == pytest.approx(
        rep["removal"]["mrr_mm3_per_s"]
    )
    assert value("removal", "time_source") == "given"
    assert value("job", "state") == "done"


def test_report_pdf(client: TestClient, h: Headers, job: int) -> None:
    client.put(f"{REPORTS}/{job}/roughness", json=roughness_body(), headers=h["operator"])
    client.put(
        f"{REPORTS}/{job}/height-maps",
        headers=h["operator"],
        **_maps(height_map_csv(), height_map_csv(0.02)),
    )
    r = client.get(f"{REPORTS}/{job}/report.pdf", headers=h["engineer"])
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "application/pdf"
    assert r.content.startswith(b"%PDF")
    # Title, 4 plots, roughness, removal.
    assert len(re.findall(rb"/Type\s*/Page[^s]", r.content)) == 7


def test_compare_two_jobs(client: TestClient, db: Engine, h: Headers, job: int) -> None:
    other = finished_job(client, db, h, duration_s=8.0, seed=2)
    r = client.get(f"{REPORTS}/compare?a={job}&b={other}", headers=h["mes"])
    assert r.status_code == 200, r.text
    out = r.json()
    assert out["a"]["job"]["id"] == job and out["b"]["job"]["id"] == other
    rows = {row["name"]: row for row in out["rows"]}
    assert set(METRIC_NAMES) <= set(rows)
    samples = rows["samples"]
    assert (samples["a"], samples["b"], samples["difference"]) == (3000, 4000, 1000)
    assert samples["relative_pct"] == pytest.approx(100 / 3)
    polish = rows["polish_time_s"]
    assert polish["difference"] == pytest.approx(2.0, abs=0.005)
    assert (
        rows["removed_volume_mm3"]["a"] is None and rows["removed_volume_mm3"]["difference"] is None
    )


def test_roles(client: TestClient, h: Headers, job: int) -> None:
    for role in ("operator", "engineer", "admin", "mes"):
        assert client.get(f"{REPORTS}/{job}", headers=h[role]).status_code == 200
    body = roughness_body(1)
    for role in ("operator", "engineer", "admin"):
        assert (
            client.put(f"{REPORTS}/{job}/roughness", json=body, headers=h[role]).status_code == 200
        )
    r = client.put(f"{REPORTS}/{job}/roughness", json=body, headers=h["mes"])
    assert "role" in problem(r, 403)["detail"]
    r = client.put(
        f"{REPORTS}/{job}/height-maps",
        headers=h["mes"],
        **_maps(height_map_csv(), height_map_csv()),
    )
    problem(r, 403)
    assert client.get(f"{REPORTS}/{job}").status_code == 401


def test_openapi_documents_both_roughness_bodies(client: TestClient) -> None:
    spec = client.get("/openapi.json").json()
    op = spec["paths"][f"{REPORTS}/{{job_id}}/roughness"]["put"]
    content = op["requestBody"]["content"]
    assert set(content) == {"application/json", "text/csv"}
    assert "examples" in content["application/json"]
    assert (
        content["application/json"]["schema"]["properties"]["points"]["maxItems"] == svc.MAX_POINTS
    )
    plot = spec["paths"][f"{REPORTS}/{{job_id}}/plots/{{plot}}.svg"]["get"]
    assert "image/svg+xml" in plot["responses"]["200"]["content"]
    assert {"404", "409"} <= set(plot["responses"])


# --- speed: a 60 s job at 500 Hz --------------------------------------------------------------


@pytest.mark.parametrize("backend", ["sqlite"], indirect=True)
def test_plots_and_pdf_of_a_long_job_render_and_stay_small(
    client: TestClient, db: Engine, h: Headers
) -> None:
    """A 60 s job's plots and PDF render, each under 600 kB. How fast is a benchmark's figure
    (benchmarks/bench_report.py prints it), not a timed test's on a shared machine."""
    job_id = finished_job(client, db, h, duration_s=60.0)
    client.put(f"{REPORTS}/{job_id}/roughness", json=roughness_body(5, n=27), headers=h["operator"])
    client.put(
        f"{REPORTS}/{job_id}/height-maps",
        headers=h["operator"],
        **_maps(height_map_csv(), height_map_csv(0.02)),
    )
    for url in [f"plots/{name}.svg" for name in svc.PLOTS] + ["report.pdf"]:
        r = client.get(f"{REPORTS}/{job_id}/{url}", headers=h["operator"])
        assert r.status_code == 200, (url, r.text[:200])
        assert 1_000 < len(r.content) < 600_000, (url, len(r.content))


# --- the pages, as the server renders them (the browser tests drive them) --------------------


def test_report_page_renders_metrics_plots_and_data(
    client: TestClient, h: Headers, job: int
) -> None:
    client.put(f"{REPORTS}/{job}/roughness", json=roughness_body(), headers=h["operator"])
    r = client.get(f"/reports/{job}", headers=h["operator"])
    assert r.status_code == 200, r.text
    assert f"Report: job {job}" in r.text
    for name in svc.PLOTS:
        assert f'src="{REPORTS}/{job}/plots/{name}.svg"' in r.text
    assert 'data-metric="force_rms_error_n"' in r.text
    assert 'id="rough-save"' in r.text  # an operator may write
    assert 'id="report-data"' in r.text and '"point": "MP2"' in r.text
    r = client.get(f"/reports/{job}", headers=h["mes"])
    assert r.status_code == 200 and 'id="rough-save"' not in r.text and "maps-form" not in r.text
    assert client.get("/reports/999", headers=h["mes"]).status_code == 404


def test_report_list_and_compare_pages(
    client: TestClient, db: Engine, h: Headers, job: int
) -> None:
    other = finished_job(client, db, h, seed=3)
    never = _released_job(client, db, h)
    r = client.get("/reports", headers=h["engineer"])
    assert r.status_code == 200, r.text
    assert r.text.index(f'data-job="{other}"') < r.text.index(f'data-job="{job}"')  # newest first
    assert f'data-job="{never}"' not in r.text
    r = client.get(f"/reports/compare?a={job}&b={other}", headers=h["engineer"])
    assert r.status_code == 200, r.text
    assert 'data-name="force_rms_error_n"' in r.text
    assert f'src="{REPORTS}/{other}/plots/force.svg"' in r.text
    r = client.get("/reports/compare", headers=h["engineer"])
    assert r.status_code == 200 and 'id="compare-pick"' in r.text
    assert client.get(f"/reports/compare?a={job}&b=999", headers=h["engineer"]).status_code == 404


def test_a_job_without_telemetry_still_plots(client: TestClient, db: Engine, h: Headers) -> None:
    """A worker that died before its first chunk: the plots say so instead of failing."""
    job_id = _released_job(client, db, h)
    with session_scope(db) as s:
        job = s.get(Job, job_id)
        assert job is not None
        job_svc.transition(s, None, job, "running")
        job_svc.transition(s, None, job, "failed", "the worker stopped during the job")
    for name in svc.PLOTS:
        r = client.get(f"{REPORTS}/{job_id}/plots/{name}.svg", headers=h["operator"])
        assert r.status_code == 200, r.text
        assert "no telemetry recorded" in r.text or "no positions recorded" in r.text
    r = client.get(f"{REPORTS}/{job_id}/report.pdf", headers=h["operator"])
    assert r.status_code == 200 and r.content.startswith(b"%PDF")
    rep = client.get(f"{REPORTS}/{job_id}", headers=h["operator"]).json()
    assert rep["telemetry"]["rows"] == 0 and rep["telemetry"]["polish_time_s"] is None


def test_concurrent_replacements_queue(
    client: TestClient, db: Engine, h: Headers, job: int
) -> None:
    """Two PUTs at once both succeed, one after the other (the job row is locked)."""
    from concurrent.futures import ThreadPoolExecutor

    bodies = [roughness_body(points=k, n=5) for k in (2, 3, 2, 3)]
    with ThreadPoolExecutor(4) as pool:
        answers = list(
            pool.map(
                lambda b: client.put(f"{REPORTS}/{job}/roughness", json=b, headers=h["admin"]),
                bodies,
            )
        )
    assert [r.status_code for r in answers] == [200] * 4, [r.text for r in answers]
    assert _count(db, RoughnessMeasurement) in (2 * 2 * 3 * 5, 3 * 2 * 3 * 5)
    assert len(_audit(db, "report.roughness")) == 4


# --- a job that failed or was stopped: what there is, and why the rest is missing ------------


def test_a_job_that_failed_before_contact_reports_what_there_is(
    client: TestClient, db: Engine, h: Headers
) -> None:
    """0.5 s of approach, then a fault: every plot and the PDF answer (the 3D path was a 500,
    an empty coloured collection), and the report says in words why the metrics are missing."""
    reason = "contact during the free-space approach"
    job_id = finished_job(client, db, h, duration_s=0.5, state="failed", reason=reason)
    for name in svc.PLOTS:
        r = client.get(f"{REPORTS}/{job_id}/plots/{name}.svg", headers=h["operator"])
        assert r.status_code == 200, (name, r.text)
    r = client.get(f"{REPORTS}/{job_id}/plots/path3d.svg", headers=h["operator"])
    assert "the tool never touched the part" in r.text
    r = client.get(f"{REPORTS}/{job_id}/report.pdf", headers=h["operator"])
    assert r.status_code == 200, r.text
    assert r.content.startswith(b"%PDF")
    rep = client.get(f"{REPORTS}/{job_id}", headers=h["operator"]).json()
    assert rep["metrics"]["values"]["force_rms_error_n"] is None
    (never, untouched) = rep["missing"]
    assert never.startswith("The tool never polished: the job failed (" + reason + ")")
    assert "in the approach phase" in never and "not defined" in never
    assert "never touched the part" in untouched
    assert rep["verdict"]["met"] is False
    assert rep["verdict"]["summary"] == f"Did not meet its recipe: ended failed: {reason}."


def test_a_stopped_job_says_its_path_was_not_finished(
    client: TestClient, db: Engine, h: Headers
) -> None:
    job_id = finished_job(client, db, h, duration_s=3.0, state="stopped", reason="stopped by ada")
    rep = client.get(f"{REPORTS}/{job_id}", headers=h["operator"]).json()
    (line,) = rep["missing"]
    assert line.startswith("The path was not finished: the job stopped (stopped by ada) after ")
    assert "s of polishing" in line
    assert rep["metrics"]["values"]["force_rms_error_n"] is not None
    checks = {c["name"]: c for c in rep["verdict"]["checks"]}
    assert checks["finished"]["ok"] is False and checks["force_overshoot_pct"]["ok"] is not None
    assert rep["verdict"]["met"] is False


def test_the_verdict_holds_the_recipe_to_the_force_targets(
    client: TestClient, db: Engine, h: Headers, job: int
) -> None:
    """The synthetic job's force error (0.3 N sine + 0.2 N noise at 20 N) is above
    max(1 % × 20 N, 0.2 N): done, yet not met, and the summary says by how much."""
    rep = client.get(f"{REPORTS}/{job}", headers=h["operator"]).json()
    verdict = rep["verdict"]
    checks = {c["name"]: c for c in verdict["checks"]}
    assert checks["finished"]["ok"] is True
    assert checks["force_rms_error_n"]["limit"] == pytest.approx(0.2)
    assert checks["force_rms_error_n"]["ok"] is False
    assert verdict["met"] is False
    assert verdict["summary"].startswith("Did not meet its recipe: force error, RMS 0.")
    assert "N above 0.2 N" in verdict["summary"]
    assert rep["job"]["operator"] is not None and rep["job"]["path_name"] == "stroke"


def test_the_pdfs_first_page_has_the_verdict_operator_workpiece_and_fits(
    client: TestClient, db: Engine, h: Headers
) -> None:
    """A job started by root on a named workpiece, stopped with a long reason: the first page
    says who, on what, whether it met the recipe, and every text stays on the page."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg

    from app.models import TaughtPath, User
    from app.render.pdf import title_page
    from app.services.common import audit
    from tests.app.test_api_workpieces import _created

    reason = "stopped by the operator: " + "the abrasive disc came loose near the edge " * 4
    job_id = finished_job(client, db, h, duration_s=3.0, state="stopped", reason=reason)
    wp = _created(client, h["operator"], name="door panel " + "left " * 20)
    with session_scope(db) as s:
        job = s.get(Job, job_id)
        assert job is not None
        path = s.get(TaughtPath, job.path_id)
        assert path is not None
        path.workpiece_id = wp["id"]
        root = s.scalar(select(User).where(User.username == "root"))
        audit(s, root, "job.start", "job", job_id, None, {"state": "running"})
    rep = client.get(f"{REPORTS}/{job_id}", headers=h["operator"]).json()
    assert rep["job"]["operator"] == "root"  # who started it, not ada who created it
    assert rep["job"]["workpiece"]["name"].startswith("door panel left")
    fig = title_page(rep)
    renderer = FigureCanvasAgg(fig).get_renderer()
    width, height = fig.bbox.width, fig.bbox.height
    texts = [t for t in fig.findobj(lambda a: hasattr(a, "get_text")) if t.get_text()]
    page = "\n".join(t.get_text() for t in texts)
    for t in texts:
        box = t.get_window_extent(renderer)
        assert box.x0 >= 0 and box.y0 >= 0, (t.get_text()[:60], box)
        assert box.x1 <= width and box.y1 <= height, (t.get_text()[:60], box)
    assert "Did not meet its recipe: ended stopped: stopped by the operator" in page
    assert "Operator   root" in page
    assert "Workpiece  door panel left" in page
    assert "Path       stroke (#" in page
    assert "Finished   20" in page and " UTC" in page
    assert "What is missing, and why:" in page and "The path was not finished" in page
    assert "force error, RMS" in page and "force_rms_error_n" not in page
    assert "notes §8" not in page and "core/metrics.py" not in page
    r = client.get(f"{REPORTS}/{job_id}/report.pdf", headers=h["operator"])
    assert r.status_code == 200 and r.content.startswith(b"%PDF")


def test_jobs_and_reports_carry_the_names_beside_the_numbers(
    client: TestClient, h: Headers, job: int
) -> None:
    (item,) = [j for j in client.get(JOBS, headers=h["mes"]).json()["items"] if j["id"] == job]
    assert item["path_name"] == "stroke"
    assert item["recipe_name"].startswith("P240 finish ")
    r = client.get("/reports", headers=h["operator"])
    assert f"{item['recipe_name']}</a>" in r.text and "(#" in r.text
    assert "recipe 1 v1" not in r.text and ">stroke <" in r.text
