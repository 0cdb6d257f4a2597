"""``/api/v1/paths/{id}/plan`` and ``…/trajectory.csv`` on the paper's Table 1."""

from __future__ import annotations

import csv
import io
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import Engine, func, select

from app.db import session_scope
from app.formats.pose_csv import TRAJECTORY_COLUMNS
from app.models import AuditLog, Recipe, RecipeVersion
from tests.app.api_helpers import locs as _locs
from tests.app.api_helpers import problem as _problem
from tests.app.test_api_paths import CSV, PATHS, TABLE1, _wp

Headers = dict[str, dict[str, str]]


@pytest.fixture
def table1(client: TestClient, h: Headers) -> int:
    """A path holding the paper's Table 1 (9 taught poses)."""
    r = client.post(PATHS, json={"name": "table 1"}, headers=h["operator"])
    pid, version = int(r.json()["id"]), r.json()["version"]
    r = client.put(
        f"{PATHS}/{pid}/waypoints.csv",
        content=TABLE1.read_bytes(),
        headers={**h["operator"], **CSV, "If-Match": f'"{version}"'},
    )
    assert r.status_code == 200, r.text
    return pid


def _audit_rows(db: Engine) -> int:
    with session_scope(db) as s:
        return int(s.scalar(select(func.count()).select_from(AuditLog)) or 0)


def _plan(client: TestClient, pid: int, headers: dict[str, str], **body: Any) -> dict[str, Any]:
    r = client.post(f"{PATHS}/{pid}/plan", json=body, headers=headers)
    assert r.status_code == 200, r.text
    out: dict[str, Any] = r.json()
    return out


def test_plan_summary_of_table1(client: TestClient, db: Engine, h: Headers, table1: int) -> None:
    audited = _audit_rows(db)
    s = _plan(client, table1, h["operator"])
    assert s["points"] == 9
    assert s["length_mm"] == pytest.approx(1682, abs=1)
    # 50 mm/s with 1 s ramps: length / v + (t_acc + t_dec) / 2.
    assert s["duration_s"] == pytest.approx(1681.85 / 50 + 1, abs=0.01)
    assert s["samples"] == pytest.approx(s["duration_s"] * 500, abs=2)
    assert s["fit_max_deviation_mm"] < 1e-6  # interpolation passes through every point
    assert s["peak_angular_speed_rad_per_s"] > 0
    codes = [w["code"] for w in s["warnings"]]
    assert "curve_excursion" in codes
    assert all(set(w) == {"code", "message", "value"} for w in s["warnings"])
    composite = _plan(client, table1, h["mes"], fit="composite")
    assert composite["length_mm"] == pytest.approx(882, abs=1)
    assert "curve_excursion" in [w["code"] for w in composite["warnings"]]
    slow = _plan(client, table1, h["engineer"], duration_s=60.0, rate_hz=100.0)
    assert slow["duration_s"] == pytest.approx(60.0)
    assert slow["samples"] == 6001
    approx = _plan(client, table1, h["admin"], fit="approximate", degree=4, timing="quintic")
    assert approx["fit_max_deviation_mm"] > 0
    assert _audit_rows(db) == audited  # planning stores nothing


def test_trajectory_csv(client: TestClient, h: Headers, table1: int) -> None:
    params = {"fit": "composite", "rate_hz": 100, "v_max_mm_per_s": 80}
    summary = _plan(client, table1, h["operator"], **params)
    r = client.get(f"{PATHS}/{table1}/trajectory.csv", params=params, headers=h["mes"])
    assert r.status_code == 200, r.text
    assert r.headers["content-type"].startswith("text/csv")
    rows = list(csv.reader(io.StringIO(r.text)))
    assert tuple(rows[0]) == TRAJECTORY_COLUMNS
    assert len(rows) - 1 == summary["samples"]
    first, last = rows[1], rows[-1]
    assert [float(v) for v in first[1:4]] == pytest.approx([-761.58, 273.71, 201.17], abs=1e-6)
    assert float(first[0]) == 0.0
    assert float(last[TRAJECTORY_COLUMNS.index("s")]) == pytest.approx(summary["length_mm"])
    assert [float(v) for v in last[1:4]] == pytest.approx([-837.56, 172.88, 257.67], abs=1e-3)


def test_trajectory_csv_bad_query_is_422(client: TestClient, h: Headers, table1: int) -> None:
    url = f"{PATHS}/{table1}/trajectory.csv"
    for params, field in (
        ({"fit": "spline"}, "fit"),
        ({"rate_hz": "nan"}, "rate_hz"),
        ({"v_max_mm_per_s": "-1"}, "v_max_mm_per_s"),
        ({"t_acc_s": "fast"}, "t_acc_s"),
    ):
        body = _problem(client.get(url, params=params, headers=h["operator"]), 422)
        assert ("query", field) in _locs(body), params
    body = _problem(client.get(url, params={"v_max_mm_per_s": 5000}, headers=h["operator"]), 422)
    assert ("query", "v_max_mm_per_s") in _locs(body)


@pytest.mark.parametrize(
    ("body", "field", "words"),
    [
        ({"v_max_mm_per_s": 5000.0}, "v_max_mm_per_s", "too short"),
        ({"v_max_mm_per_s": 50.0, "duration_s": 30.0}, "duration_s", "exactly one"),
        ({"duration_s": 1.0}, "duration_s", "exceed the duration"),
        ({"degree": 3}, "degree", "only applies"),
        ({"fit": "approximate", "degree": 12}, "degree", "needs at least 13 points"),
    ],
)
def test_plan_errors_are_422_naming_the_field(
    client: TestClient,
    db: Engine,
    h: Headers,
    table1: int,
    body: dict[str, Any],
    field: str,
    words: str,
) -> None:
    problem = _problem(client.post(f"{PATHS}/{table1}/plan", json=body, headers=h["operator"]), 422)
    assert ("body", field) in _locs(problem)
    assert field in problem["detail"]
    assert words in problem["detail"]
    assert "m_per_s" not in problem["detail"].replace("mm_per_s", "")


@pytest.mark.parametrize(
    ("raw", "field"),
    [
        (b'{"v_max_mm_per_s": NaN}', "v_max_mm_per_s"),
        (b'{"t_acc_s": Infinity}', "t_acc_s"),
        (b'{"rate_hz": "500"}', "rate_hz"),
        (b'{"fit": "spline"}', "fit"),
        (b'{"spin": 1}', "spin"),
        (b'{"t_dec_s": 0}', "t_dec_s"),
        (b'{"colour": "red"}', "colour"),
    ],
)
def test_bad_plan_bodies_are_422_with_the_field_path(
    client: TestClient, h: Headers, table1: int, raw: bytes, field: str
) -> None:
    headers = {**h["operator"], "content-type": "application/json"}
    body = _problem(client.post(f"{PATHS}/{table1}/plan", content=raw, headers=headers), 422)
    assert _locs(body) == {("body", field)}


def test_a_path_with_fewer_than_two_points_cannot_be_planned(
    client: TestClient, h: Headers
) -> None:
    op = h["operator"]
    pid = client.post(PATHS, json={"name": "one", "waypoints": [_wp()]}, headers=op).json()["id"]
    body = _problem(client.post(f"{PATHS}/{pid}/plan", json={}, headers=op), 422)
    assert _locs(body) == {("body", "waypoints")}
    assert "at least 2" in body["detail"]


def test_plan_unknown_path_and_authentication(client: TestClient, h: Headers) -> None:
    _problem(client.post(f"{PATHS}/999/plan", json={}, headers=h["operator"]), 404)
    _problem(client.get(f"{PATHS}/999/trajectory.csv", headers=h["mes"]), 404)
    _problem(client.post(f"{PATHS}/999/plan", json={}), 401)
    _problem(client.get(f"{PATHS}/999/trajectory.csv"), 401)


def _recipe_version(
    db: Engine,
    controller: str = "polishcell",
    gains: dict[str, float] | None = None,
    name: str = "P240 finish",
    **speed: float | None,
) -> int:
    with session_scope(db) as s:
        rv = RecipeVersion(
            recipe=Recipe(name=name),
            version=1,
            force_n=10.0,
            t_acc_s=0.5,
            t_dec_s=0.5,
            abrasive_grit=240,
            air_pressure_bar=4.0,
            tool_speed_rpm=6000.0,
            controller=controller,
            controller_gains=gains or {},
            ke_nominal_n_per_m=5000.0,
            approach_speed_mm_per_s=5.0,
            contact_threshold_n=2.0,
            force_ramp_s=0.5,
            retract_mm=20.0,
            **speed,
        )
        s.add(rv)
        s.flush()
        return rv.id


def test_plan_with_a_recipe_version(
    client: TestClient, db: Engine, h: Headers, table1: int
) -> None:
    rv = _recipe_version(db, duration_s=40.0)
    s = _plan(client, table1, h["operator"], recipe_version_id=rv, rate_hz=100.0)
    assert s["duration_s"] == pytest.approx(40.0)
    assert s["samples"] == 4001
    url = f"{PATHS}/{table1}/plan"
    body = _problem(
        client.post(url, json={"recipe_version_id": rv, "t_acc_s": 2.0}, headers=h["operator"]),
        422,
    )
    assert _locs(body) == {("body", "t_acc_s")}
    body = _problem(client.post(url, json={"recipe_version_id": 99}, headers=h["operator"]), 422)
    assert _locs(body) == {("body", "recipe_version_id")}


def test_plan_with_a_recipe_reports_its_stability(
    client: TestClient, db: Engine, h: Headers, table1: int
) -> None:
    stable = _recipe_version(db, duration_s=40.0)
    s = _plan(client, table1, h["operator"], recipe_version_id=stable, rate_hz=100.0)
    assert s["stability"]["stable"] is True
    assert s["stability"]["ke_margin"] > 1
    assert not [w for w in s["warnings"] if w["code"] in ("unstable", "recipe_not_runnable")]
    # The paper's ABBIFC gains behind a UR servo are stable only to about 1.5 kN/m; this
    # recipe's surface is 5 kN/m, checked from 2.5 to 10 kN/m: unstable from the bottom (the
    # limit is then 0 by definition).
    paper = _recipe_version(
        db,
        controller="abbifc",
        gains={"mass_kg": 1.0, "damping_n_s_per_m": 40.0},
        name="paper gains",
        duration_s=40.0,
    )
    s = _plan(client, table1, h["operator"], recipe_version_id=paper, rate_hz=100.0)
    assert s["stability"]["stable"] is False
    (unstable,) = [w for w in s["warnings"] if w["code"] == "unstable"]
    assert unstable["value"] == s["stability"]["ke_limit_n_per_m"] == 0.0
    assert "unstable" in unstable["message"]
    assert s["samples"] == 4001  # a warning, not a refusal: the path itself plans


def test_trajectory_csv_streams_the_bytes_polishcell_plan_writes(
    client: TestClient, h: Headers, table1: int
) -> None:
    """Sampled a window at a time (8,192 samples) and sent as it goes: 2,000 Hz on Table 1 is
    ~69,000 samples, nine windows, and the body is still the text of the whole trajectory."""
    from app.formats.pose_csv import CSV_WINDOW_SAMPLES, read_ur_poses_csv, trajectory_csv_text
    from app.services.paths import plan_poses
    from tests.app.test_api_paths import TABLE1

    for params in (
        {"rate_hz": 2000.0},
        {"rate_hz": 500.0, "fit": "composite", "timing": "quintic", "v_max_mm_per_s": 20.0},
    ):
        r = client.get(f"{PATHS}/{table1}/trajectory.csv", params=params, headers=h["mes"])
        assert r.status_code == 200, r.text
        assert "content-length" not in r.headers  # streamed, not built whole
        expected = trajectory_csv_text(plan_poses(read_ur_poses_csv(TABLE1), **params))
        assert r.content == expected.encode()
        assert expected.count("\n") - 1 > 2 * CSV_WINDOW_SAMPLES


def test_trajectory_csv_over_the_sample_cap_is_a_422_naming_rate_and_duration(
    client: TestClient, db: Engine, h: Headers, table1: int, settings: Any
) -> None:
    url = f"{PATHS}/{table1}/trajectory.csv"
    audited = _audit_rows(db)
    # The request: 490 s at 10 kHz, 4.9 million samples, against the default cap.
    params = {"duration_s": 490, "rate_hz": 10000}
    body = _problem(client.get(url, params=params, headers=h["mes"]), 422)
    assert _locs(body) == {("query", "rate_hz"), ("query", "duration_s")}
    assert "490.0 s at 10000 Hz is 4,900,001 samples" in body["detail"]
    assert f"limit of {settings.max_trajectory_samples:,}" in body["detail"]
    # From a speed: the duration comes from the path's length, and the speed is named.
    settings.max_trajectory_samples = 10_000
    body = _problem(client.get(url, params={"rate_hz": 500}, headers=h["mes"]), 422)
    assert _locs(body) == {("query", "rate_hz"), ("query", "v_max_mm_per_s")}
    assert "more than the limit of 10,000" in body["detail"]
    # Within the cap it answers.
    r = client.get(url, params={"rate_hz": 250}, headers=h["mes"])
    assert r.status_code == 200
    assert r.text.count("\n") - 1 <= 10_000
    assert _audit_rows(db) == audited


def test_the_minimum_path_length_is_a_warning_only_for_a_shorter_path(
    client: TestClient, db: Engine, h: Headers, table1: int
) -> None:
    """Issue 19: "min_path_length … 10 mm" came with every plan, even of a 286 mm path."""
    # 60 mm/s with 0.5 s ramps needs 30 mm to reach its speed.
    rv = _recipe_version(db, v_max_mm_per_s=60.0)
    long = _plan(client, table1, h["operator"], recipe_version_id=rv, rate_hz=100.0)
    assert long["length_mm"] > 1000
    assert "min_path_length" not in [w["code"] for w in long["warnings"]]
    # A shorter path does not plan at all: the planner's refusal names the speed and ramps.
    short = client.post(
        PATHS, json={"name": "short", "waypoints": [_wp(0.0), _wp(20.0)]}, headers=h["operator"]
    ).json()["id"]
    body = _problem(
        client.post(f"{PATHS}/{short}/plan", json={"recipe_version_id": rv}, headers=h["operator"]),
        422,
    )
    assert ("body", "v_max_mm_per_s") in _locs(body)


def test_the_fit_tolerance_sets_when_a_missed_point_is_a_warning(
    client: TestClient, h: Headers, table1: int
) -> None:
    approx = {"fit": "approximate", "degree": 4}
    s = _plan(client, table1, h["operator"], **approx)
    deviation = s["fit_max_deviation_mm"]
    assert "fit_deviation" in [w["code"] for w in s["warnings"]]  # above the default 0.5 mm
    loose = _plan(client, table1, h["operator"], **approx, fit_tolerance_mm=deviation * 1.01)
    assert "fit_deviation" not in [w["code"] for w in loose["warnings"]]
    tight = _plan(client, table1, h["operator"], **approx, fit_tolerance_mm=deviation * 0.99)
    assert "fit_deviation" in [w["code"] for w in tight["warnings"]]
    for bad in (0, -1.0, 1000.0, "1"):
        body = _problem(
            client.post(
                f"{PATHS}/{table1}/plan", json={"fit_tolerance_mm": bad}, headers=h["operator"]
            ),
            422,
        )
        assert _locs(body) == {("body", "fit_tolerance_mm")}, bad
