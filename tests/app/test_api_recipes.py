"""``/api/v1/recipes``: versions, locking, hard checks, the validation report, roles, audit."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fastapi.testclient import TestClient
from httpx2 import Response
from sqlalchemy import Engine, func, select

from app.db import session_scope
from app.main import API_PREFIX
from app.models import AuditLog, CellLimits, Recipe, RecipeVersion
from app.security import create_token, user_by_name
from app.services import recipes as svc
from core.control import DEFAULT_GAINS
from tests.app.api_helpers import locs as _locs
from tests.app.api_helpers import problem as _problem
from tests.recipe_bodies import template_version

RECIPES = f"{API_PREFIX}/recipes"
LIMITS = f"{API_PREFIX}/limits"
PATHS = f"{API_PREFIX}/paths"
TABLE1 = Path(__file__).resolve().parents[1] / "fixtures" / "paper-table1.csv"
READERS = ("operator", "engineer", "admin", "mes")
WRITERS = ("engineer", "admin")
Headers = dict[str, dict[str, str]]

#: A whole version body: the finish-pass template (10 N at 50 mm/s, polishcell's controller,
#: P240 at 4 bar on about 5000 N/m), without its notes.
VERSION: dict[str, Any] = template_version("finish-10n-50", notes="")
#: The paper's ABBIFC gains (M_r = 1, C_r = 40; K̂ = 0 whenever F_ref < 2 F_d).
PAPER_ABBIFC = {
    "controller": "abbifc",
    "controller_gains": {"mass_kg": 1.0, "damping_n_s_per_m": 40.0},
}


def _create(
    client: TestClient, headers: dict[str, str], name: str = "panel", **version: Any
) -> dict[str, Any]:
    r = client.post(
        RECIPES, json={"name": name, "version": {**VERSION, **version}}, headers=headers
    )
    assert r.status_code == 201, r.text
    out: dict[str, Any] = r.json()
    return out


def _patch(client: TestClient, url: str, json: dict[str, Any], headers: dict[str, str]) -> Response:
    """PATCH a version as a client does: based on the ETag it has just read."""
    etag = client.get(url, headers=headers).headers["ETag"]
    return client.patch(url, json=json, headers={**headers, "If-Match": etag})


def _audit(db: Engine) -> list[AuditLog]:
    with session_scope(db) as s:
        return list(s.scalars(select(AuditLog).order_by(AuditLog.id)))


def _snapshot(db: Engine) -> tuple[list[tuple[Any, ...]], list[tuple[Any, ...]], int]:
    """Every recipe and version row and the audit row count: a refused request changes none."""
    with session_scope(db) as s:
        recipes = [(r.id, r.name, r.description) for r in s.scalars(select(Recipe))]
        versions = [
            (
                v.recipe_id,
                v.version,
                v.locked,
                *(repr(getattr(v, f)) for f in svc.VERSION_FIELDS),
            )
            for v in s.scalars(select(RecipeVersion).order_by(RecipeVersion.id))
        ]
        n = int(s.scalar(select(func.count()).select_from(AuditLog)) or 0)
    return recipes, versions, n


def _lock(db: Engine, recipe_id: int, number: int) -> None:
    with session_scope(db) as s:
        version = s.scalars(
            select(RecipeVersion).where(
                RecipeVersion.recipe_id == recipe_id, RecipeVersion.version == number
            )
        ).one()
        actor = user_by_name(s, "root")
        assert actor is not None
        svc.lock_version(s, actor, version)


def _set_limits(client: TestClient, headers: dict[str, str], **changes: Any) -> dict[str, Any]:
    current = client.get(LIMITS, headers=headers).json()
    body = {k: v for k, v in current.items() if k != "updated_at"} | changes
    r = client.put(LIMITS, json=body, headers=headers)
    assert r.status_code == 200, r.text
    out: dict[str, Any] = r.json()
    return out


def _table1_path(client: TestClient, headers: dict[str, str], rows: int | None = None) -> int:
    poses = np.loadtxt(TABLE1, delimiter=",", skiprows=1)[:rows]
    waypoints = [
        dict(zip(("x", "y", "z", "rx", "ry", "rz"), map(float, p), strict=True)) for p in poses
    ]
    r = client.post(PATHS, json={"name": "table 1", "waypoints": waypoints}, headers=headers)
    assert r.status_code == 201, r.text
    return int(r.json()["id"])


# --- create, read, versions -------------------------------------------------------------------


def test_create_get_new_version_list(client: TestClient, h: Headers) -> None:
    r = client.post(
        RECIPES,
        json={"name": "panel", "description": "door", "version": {**VERSION, "notes": "first"}},
        headers=h["engineer"],
    )
    assert r.status_code == 201, r.text
    created = r.json()
    rid = created["id"]
    assert r.headers["location"] == f"{RECIPES}/{rid}"
    assert created["latest_version"] == 1
    assert created["version"]["version"] == 1
    assert created["version"]["locked"] is False
    assert created["version"]["notes"] == "first"
    assert created["version"]["force_n"] == 10.0
    assert created["version"]["duration_s"] is None

    got = client.get(f"{RECIPES}/{rid}", headers=h["mes"])
    assert got.status_code == 200
    assert got.json()["name"] == "panel" and got.json()["description"] == "door"
    assert [v["version"] for v in got.json()["versions"]] == [1]

    v2 = {**VERSION, "v_max_mm_per_s": None, "duration_s": 40.0, "force_n": 12.0}
    r = client.post(f"{RECIPES}/{rid}/versions", json=v2, headers=h["admin"])
    assert r.status_code == 201, r.text
    assert r.json()["version"] == 2
    assert r.headers["location"] == f"{RECIPES}/{rid}/versions/2"
    assert r.json()["duration_s"] == 40.0 and r.json()["v_max_mm_per_s"] is None

    one = client.get(f"{RECIPES}/{rid}/versions/1", headers=h["operator"]).json()
    assert one["force_n"] == 10.0
    two = client.get(f"{RECIPES}/{rid}/versions/2", headers=h["operator"]).json()
    assert two["force_n"] == 12.0

    versions = client.get(f"{RECIPES}/{rid}/versions", headers=h["operator"]).json()
    assert versions["total"] == 2
    assert [v["version"] for v in versions["items"]] == [1, 2]
    page = client.get(
        f"{RECIPES}/{rid}/versions", params={"limit": 1, "offset": 1}, headers=h["operator"]
    ).json()
    assert [v["version"] for v in page["items"]] == [2] and page["total"] == 2

    listed = client.get(RECIPES, headers=h["operator"]).json()
    assert listed["total"] == 1
    assert listed["items"][0]["latest_version"] == 2
    assert [
        v["version"]
        for v in client.get(f"{RECIPES}/{rid}", headers=h["operator"]).json()["versions"]
    ] == [1, 2]


def test_rename_and_name_clash(client: TestClient, db: Engine, h: Headers) -> None:
    a = _create(client, h["engineer"], "a")
    _create(client, h["engineer"], "b")
    r = client.patch(f"{RECIPES}/{a['id']}", json={"description": "new"}, headers=h["engineer"])
    assert r.status_code == 200, r.text
    assert r.json()["description"] == "new" and r.json()["name"] == "a"
    r = client.patch(f"{RECIPES}/{a['id']}", json={"name": "a2"}, headers=h["engineer"])
    assert r.json()["name"] == "a2"
    before = _snapshot(db)
    _problem(
        client.post(RECIPES, json={"name": "b", "version": VERSION}, headers=h["engineer"]), 409
    )
    _problem(client.patch(f"{RECIPES}/{a['id']}", json={"name": "b"}, headers=h["engineer"]), 409)
    assert _snapshot(db) == before


def test_unknown_ids_are_404(client: TestClient, h: Headers) -> None:
    rid = _create(client, h["engineer"])["id"]
    for method, url in (
        ("GET", f"{RECIPES}/999"),
        ("GET", f"{RECIPES}/{2**40}"),
        ("GET", f"{RECIPES}/999/versions"),
        ("GET", f"{RECIPES}/{rid}/versions/2"),
        ("GET", f"{RECIPES}/{rid}/versions/{2**40}"),
        ("POST", f"{RECIPES}/{rid}/versions/3/validate"),
    ):
        _problem(client.request(method, url, headers=h["engineer"]), 404)
    _problem(client.patch(f"{RECIPES}/999", json={"name": "x"}, headers=h["engineer"]), 404)
    _problem(client.post(f"{RECIPES}/999/versions", json=VERSION, headers=h["engineer"]), 404)
    _problem(
        client.patch(f"{RECIPES}/{rid}/versions/5", json={"force_n": 1.0}, headers=h["engineer"]),
        404,
    )


def test_pagination_bounds(client: TestClient, h: Headers) -> None:
    for i in range(3):
        _create(client, h["engineer"], f"r{i}")
    page = client.get(RECIPES, params={"limit": 2, "offset": 1}, headers=h["operator"]).json()
    assert [r["name"] for r in page["items"]] == ["r1", "r2"]
    assert (page["total"], page["limit"], page["offset"]) == (3, 2, 1)
    rid = page["items"][0]["id"]
    for url in (RECIPES, f"{RECIPES}/{rid}/versions"):
        for params, field in (
            ({"limit": 0}, "limit"),
            ({"limit": 201}, "limit"),
            ({"offset": -1}, "offset"),
            ({"offset": 10**12}, "offset"),
        ):
            body = _problem(client.get(url, params=params, headers=h["operator"]), 422)
            assert _locs(body) == {("query", field)}


# --- editing and locking ----------------------------------------------------------------------


def test_edit_unlocked_then_locked_is_409_and_unchanged(
    client: TestClient, db: Engine, h: Headers
) -> None:
    rid = _create(client, h["engineer"])["id"]
    url = f"{RECIPES}/{rid}/versions/1"
    r = _patch(client, url, json={"force_n": 12.0, "notes": "more"}, headers=h["engineer"])
    assert r.status_code == 200, r.text
    assert r.json()["force_n"] == 12.0 and r.json()["notes"] == "more"
    assert r.json()["tool_speed_rpm"] == 6000.0
    # Switching from a speed to a duration needs the speed cleared in the same request.
    body = _problem(_patch(client, url, json={"duration_s": 30.0}, headers=h["engineer"]), 422)
    assert ("body", "duration_s") in _locs(body)
    r = _patch(
        client, url, json={"duration_s": 30.0, "v_max_mm_per_s": None}, headers=h["engineer"]
    )
    assert r.status_code == 200, r.text
    assert r.json()["duration_s"] == 30.0 and r.json()["v_max_mm_per_s"] is None
    body = _problem(_patch(client, url, json={"force_n": None}, headers=h["engineer"]), 422)
    assert _locs(body) == {("body", "force_n")}

    _lock(db, rid, 1)
    assert client.get(url, headers=h["engineer"]).json()["locked"] is True
    before = _snapshot(db)
    body = _problem(_patch(client, url, json={"force_n": 15.0}, headers=h["engineer"]), 409)
    assert "used by a job and is immutable" in body["detail"]
    assert "new version" in body["detail"]
    assert _snapshot(db) == before
    assert client.get(url, headers=h["engineer"]).json()["force_n"] == 12.0
    # The way to change it: a new version.
    r = client.post(
        f"{RECIPES}/{rid}/versions", json={**VERSION, "force_n": 15.0}, headers=h["engineer"]
    )
    assert r.status_code == 201 and r.json()["version"] == 2 and r.json()["locked"] is False


def test_lock_version_is_idempotent(client: TestClient, db: Engine, h: Headers) -> None:
    rid = _create(client, h["engineer"])["id"]
    _lock(db, rid, 1)
    _lock(db, rid, 1)
    locks = [a for a in _audit(db) if a.action == "recipe.version.lock"]
    assert len(locks) == 1
    assert locks[0].before == {"recipe_id": rid, "version": 1, "locked": False}
    assert locks[0].after == {"recipe_id": rid, "version": 1, "locked": True}


# --- hard checks ------------------------------------------------------------------------------


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"force_n": 0.0}, "force_n"),
        ({"force_n": -5.0}, "force_n"),
        ({"force_n": 150.0}, "force_n"),  # above max_force_n 100
        ({"v_max_mm_per_s": 300.0}, "v_max_mm_per_s"),  # above max_speed 250
        ({"v_max_mm_per_s": 0.0}, "v_max_mm_per_s"),
        ({"t_acc_s": 0.0}, "t_acc_s"),
        ({"t_dec_s": -1.0}, "t_dec_s"),
        ({"abrasive_grit": 0}, "abrasive_grit"),
        ({"air_pressure_bar": 8.0}, "air_pressure_bar"),  # above 7
        ({"air_pressure_bar": 0.0}, "air_pressure_bar"),
        ({"tool_speed_rpm": 20000.0}, "tool_speed_rpm"),  # above 12000
        ({"ke_nominal_n_per_m": 0.0}, "ke_nominal_n_per_m"),
        ({"approach_speed_mm_per_s": 60.0}, "approach_speed_mm_per_s"),  # above 50
        ({"contact_threshold_n": 0.0}, "contact_threshold_n"),
        ({"force_ramp_s": 0.0}, "force_ramp_s"),
        ({"retract_mm": -1.0}, "retract_mm"),
        ({"retract_mm": 250.0}, "retract_mm"),  # above 200
        ({"passes": 0}, "passes"),
        ({"passes": 21}, "passes"),  # above 20
        ({"controller": "pid"}, "controller"),
        ({"controller_gains": {"bandwidth_rad_s": -1.0}}, "controller_gains"),
        ({"controller_gains": {"ke_min_n_per_m": 5e4}}, "controller_gains"),  # above ke_max
    ],
)
def test_each_hard_check_is_a_422_naming_the_field(
    client: TestClient, db: Engine, h: Headers, change: dict[str, Any], field: str
) -> None:
    rid = _create(client, h["engineer"], "base")["id"]
    before = _snapshot(db)
    body = _problem(
        client.post(
            RECIPES, json={"name": "x", "version": {**VERSION, **change}}, headers=h["engineer"]
        ),
        422,
    )
    assert _locs(body) == {("body", "version", field)}, body
    body = _problem(
        client.post(f"{RECIPES}/{rid}/versions", json={**VERSION, **change}, headers=h["engineer"]),
        422,
    )
    assert _locs(body) == {("body", field)}
    body = _problem(
        _patch(client, f"{RECIPES}/{rid}/versions/1", json=change, headers=h["engineer"]), 422
    )
    assert _locs(body) == {("body", field)}
    assert _snapshot(db) == before


def test_limit_refusals_name_the_limit(client: TestClient, h: Headers) -> None:
    body = _problem(
        client.post(
            RECIPES,
            json={"name": "x", "version": {**VERSION, "force_n": 150.0}},
            headers=h["engineer"],
        ),
        422,
    )
    assert "max_force_n of 100" in body["errors"][0]["msg"]


def test_speed_or_duration_exactly_one(client: TestClient, h: Headers) -> None:
    for change in ({"duration_s": 30.0}, {"v_max_mm_per_s": None}):
        body = _problem(
            client.post(
                RECIPES, json={"name": "x", "version": {**VERSION, **change}}, headers=h["engineer"]
            ),
            422,
        )
        assert _locs(body) == {
            ("body", "version", "v_max_mm_per_s"),
            ("body", "version", "duration_s"),
        }


def test_gains_must_belong_to_the_controller(client: TestClient, h: Headers) -> None:
    for gains, loc in (
        ({"kp": 0.002}, ("controller_gains", "kp")),
        ({"mass_kg": 1.0}, ("controller_gains", "mass_kg")),  # not a polishcell gain
    ):
        body = _problem(
            client.post(
                RECIPES,
                json={"name": "x", "version": {**VERSION, "controller_gains": gains}},
                headers=h["engineer"],
            ),
            422,
        )
        assert _locs(body) == {("body", "version", *loc)}
        assert "bandwidth_rad_s" in body["errors"][0]["msg"]
    # ABBIFC's K_e is the recipe's ke_nominal_n_per_m, not a second copy among the gains.
    body = _problem(
        client.post(
            RECIPES,
            json={
                "name": "x",
                "version": {
                    **VERSION,
                    "controller": "abbifc",
                    "controller_gains": {"ke_nominal_n_per_m": 1.0},
                },
            },
            headers=h["engineer"],
        ),
        422,
    )
    assert _locs(body) == {("body", "version", "controller_gains", "ke_nominal_n_per_m")}
    # A controller's own refusal (ValueError) is a 422 on controller_gains.
    body = _problem(
        client.post(
            RECIPES,
            json={
                "name": "x",
                "version": {
                    **VERSION,
                    "controller": "constant-relative",
                    "controller_gains": {"mass_kg": 0.0},
                },
            },
            headers=h["engineer"],
        ),
        422,
    )
    assert _locs(body) == {("body", "version", "controller_gains")}
    assert "mass_kg" in body["errors"][0]["msg"]
    r = client.post(
        RECIPES,
        json={"name": "ok", "version": {**VERSION, **PAPER_ABBIFC}},
        headers=h["engineer"],
    )
    assert r.status_code == 201, r.text
    # Stored complete: the gains sent, then every other default of the controller, but not
    # K_e, which is the recipe's own field.
    assert r.json()["version"]["controller_gains"] == {
        "mass_kg": 1.0,
        "damping_n_s_per_m": 40.0,
        "stiffness_max_n_per_m": 20000.0,
        "denominator_floor_n": 0.5,
    }


def test_a_new_controller_without_gains_starts_from_its_defaults(
    client: TestClient, h: dict[str, dict[str, str]]
) -> None:
    r = client.post(
        RECIPES,
        json={"name": "switch", "version": {**VERSION, **PAPER_ABBIFC}},
        headers=h["engineer"],
    )
    assert r.status_code == 201, r.text
    url = f"{RECIPES}/{r.json()['id']}/versions/1"
    r = _patch(client, url, json={"controller": "adaptive"}, headers=h["engineer"])
    assert r.status_code == 200, r.text
    assert r.json()["controller_gains"] == DEFAULT_GAINS["adaptive"]


@pytest.mark.parametrize(
    ("version", "loc"),
    [
        ({**VERSION, "force_n": "10"}, ("body", "version", "force_n")),
        ({**VERSION, "abrasive_grit": 240.5}, ("body", "version", "abrasive_grit")),
        ({**VERSION, "abrasive_grit": 2**40}, ("body", "version", "abrasive_grit")),
        ({**VERSION, "passes": True}, ("body", "version", "passes")),
        ({**VERSION, "surprise": 1}, ("body", "version", "surprise")),
        (
            {**VERSION, "controller_gains": {"bandwidth_rad_s": "12"}},
            ("body", "version", "controller_gains", "bandwidth_rad_s"),
        ),
        ({k: v for k, v in VERSION.items() if k != "force_n"}, ("body", "version", "force_n")),
    ],
)
def test_bad_types_are_422_with_the_path(
    client: TestClient, h: Headers, version: dict[str, Any], loc: tuple[Any, ...]
) -> None:
    body = _problem(
        client.post(RECIPES, json={"name": "x", "version": version}, headers=h["engineer"]), 422
    )
    assert loc in _locs(body)


def test_non_finite_numbers_are_422(client: TestClient, h: Headers) -> None:
    for bad in ("nan", "inf", "-inf"):
        # json.dumps writes NaN / Infinity, which Python's and pydantic's parsers read back.
        text = json.dumps({"name": "x", "version": {**VERSION, "force_n": float(bad)}})
        body = _problem(
            client.post(
                RECIPES, content=text, headers={**h["engineer"], "content-type": "application/json"}
            ),
            422,
        )
        assert ("body", "version", "force_n") in _locs(body)


def test_tighter_limits_refuse_a_previously_valid_force(
    client: TestClient, db: Engine, h: Headers
) -> None:
    rid = _create(client, h["engineer"], force_n=40.0)["id"]
    _set_limits(client, h["engineer"], max_force_n=30.0)
    body = _problem(
        client.post(
            f"{RECIPES}/{rid}/versions", json={**VERSION, "force_n": 40.0}, headers=h["engineer"]
        ),
        422,
    )
    assert _locs(body) == {("body", "force_n")}
    assert "max_force_n of 30" in body["errors"][0]["msg"]
    # The stored version is not changed, but it no longer validates nor runs.
    report = client.post(f"{RECIPES}/{rid}/versions/1/validate", headers=h["operator"]).json()
    assert report["ok"] is False
    assert [e["field"] for e in report["errors"]] == ["force_n"]
    with session_scope(db) as s:
        version = s.scalars(select(RecipeVersion).where(RecipeVersion.recipe_id == rid)).one()
        errors = svc.runnable_errors(s, version)
    assert [loc for loc, _ in errors] == [("force_n",)]
    r = client.post(
        f"{RECIPES}/{rid}/versions", json={**VERSION, "force_n": 30.0}, headers=h["engineer"]
    )
    assert r.status_code == 201


# --- validation report ------------------------------------------------------------------------


def test_validate_a_stable_recipe(client: TestClient, db: Engine, h: Headers) -> None:
    rid = _create(client, h["engineer"])["id"]
    n_audit = len(_audit(db))
    for role in READERS:
        r = client.post(f"{RECIPES}/{rid}/versions/1/validate", headers=h[role])
        assert r.status_code == 200, r.text
        report = r.json()
        assert report["ok"] is True, report
        assert report["errors"] == []
        s = report["stability"]
        assert s["stable"] is True
        assert s["ke_min_n_per_m"] == pytest.approx(2500.0)
        assert s["ke_max_n_per_m"] == pytest.approx(10000.0)
        assert s["ke_margin"] is None or s["ke_margin"] > 1
        assert report["plan"] is None
        assert "min_path_length" in {w["code"] for w in report["warnings"]}
    # Validation is a read: no audit row.
    assert len(_audit(db)) == n_audit
    with session_scope(db) as s:
        version = s.scalars(select(RecipeVersion)).one()
        assert svc.runnable_errors(s, version) == []


def test_the_papers_gains_behind_the_ur_servo_are_unstable(
    client: TestClient, db: Engine, h: Headers
) -> None:
    # The servo of the controller tests (34 ms + 10 ms): the paper's gains hold up to ≈ 1160 N/m.
    _set_limits(client, h["engineer"], servo_delay_s=0.034, servo_lag_s=0.010)
    rid = _create(client, h["engineer"], **PAPER_ABBIFC)["id"]
    report = client.post(f"{RECIPES}/{rid}/versions/1/validate", headers=h["operator"]).json()
    assert report["ok"] is False
    s = report["stability"]
    assert s["stable"] is False
    # Unstable already at the bottom of the range (2500 N/m): no stable K_e in it.
    assert s["ke_limit_n_per_m"] == 0.0
    assert s["worst_case"] == "K̂ = 0 N/m"
    assert [e["field"] for e in report["errors"]] == ["controller_gains"]
    assert "unstable" in report["errors"][0]["message"]
    # On a soft part the same gains are stable; the limit is the paper's ≈ 1160 N/m.
    soft = client.post(
        f"{RECIPES}/validate",
        json={**VERSION, **PAPER_ABBIFC, "ke_nominal_n_per_m": 400.0},
        headers=h["mes"],
    ).json()
    assert soft["ok"] is True, soft
    assert soft["stability"]["ke_limit_n_per_m"] == pytest.approx(1159.2, rel=2e-3)
    # runnable_errors refuses the stiff one for a job.
    with session_scope(db) as session:
        version = session.scalars(select(RecipeVersion)).one()
        errors = svc.runnable_errors(session, version)
    assert [loc for loc, _ in errors] == [("controller_gains",)]


def test_validate_unsaved_reports_instead_of_refusing(
    client: TestClient, db: Engine, h: Headers
) -> None:
    before = _snapshot(db)
    report = client.post(
        f"{RECIPES}/validate",
        json={**VERSION, "force_n": 500.0, "contact_threshold_n": 1.0},
        headers=h["operator"],
    ).json()
    assert report["ok"] is False
    assert [e["field"] for e in report["errors"]] == ["force_n"]
    assert "max_force_n" in report["errors"][0]["message"]
    # Huge stiffness gains are unstable: an error in the report, with the stability block.
    report = client.post(
        f"{RECIPES}/validate",
        json={
            **VERSION,
            "controller": "constant-absolute",
            "controller_gains": {"stiffness_n_per_m": 1e7},
        },
        headers=h["operator"],
    ).json()
    assert report["ok"] is False
    assert report["stability"]["stable"] is False
    assert report["stability"]["ke_limit_n_per_m"] == 0.0
    # Path-free feasibility: threshold at the force, approach above the guarded limit, ramps
    # longer than the duration.
    report = client.post(
        f"{RECIPES}/validate",
        json={
            **VERSION,
            "contact_threshold_n": 10.0,
            "approach_speed_mm_per_s": 20.0,
            "v_max_mm_per_s": None,
            "duration_s": 1.5,
        },
        headers=h["operator"],
    ).json()
    assert report["ok"] is False
    assert {e["field"] for e in report["errors"]} == {
        "contact_threshold_n",
        "approach_speed_mm_per_s",
        "duration_s",
    }
    assert report["stability"]["stable"] is True
    assert _snapshot(db) == before


def test_validate_with_the_table1_path(client: TestClient, h: Headers) -> None:
    pid = _table1_path(client, h["operator"])
    rid = _create(client, h["engineer"])["id"]
    r = client.post(
        f"{RECIPES}/{rid}/versions/1/validate", json={"path_id": pid}, headers=h["operator"]
    )
    assert r.status_code == 200, r.text
    report = r.json()
    assert report["ok"] is True, report
    plan = report["plan"]
    assert plan["points"] == 9
    # Table 1 spans several hundred millimetres; at 50 mm/s with 1 s ramps the profile
    # lasts length / v + 1 s.
    assert 300.0 < plan["length_mm"] < 2000.0
    assert plan["duration_s"] == pytest.approx(plan["length_mm"] / 50.0 + 1.0, rel=1e-6)
    assert plan["samples"] >= plan["duration_s"] * 500
    assert plan["peak_speed_mm_per_s"] == pytest.approx(50.0, rel=1e-3)
    # The same as an unsaved body, with a duration.
    report = client.post(
        f"{RECIPES}/validate",
        json={**VERSION, "v_max_mm_per_s": None, "duration_s": 40.0, "path_id": pid},
        headers=h["mes"],
    ).json()
    assert report["ok"] is True, report
    assert report["plan"]["duration_s"] == pytest.approx(40.0)
    # Too fast for the cell: the path in 1.5 s needs more than max_speed_mm_per_s.
    report = client.post(
        f"{RECIPES}/validate",
        json={**VERSION, "v_max_mm_per_s": None, "duration_s": 2.5, "path_id": pid},
        headers=h["mes"],
    ).json()
    assert report["ok"] is False
    assert [e["field"] for e in report["errors"]] == ["duration_s"]
    assert "max_speed_mm_per_s" in report["errors"][0]["message"]


def test_a_path_too_short_for_the_ramps_is_an_error(client: TestClient, h: Headers) -> None:
    pid = _table1_path(client, h["operator"], rows=2)
    report = client.post(
        f"{RECIPES}/validate",
        json={**VERSION, "v_max_mm_per_s": 200.0, "t_acc_s": 3.0, "t_dec_s": 3.0, "path_id": pid},
        headers=h["operator"],
    ).json()
    assert report["ok"] is False
    assert report["plan"] is None
    fields = {e["field"] for e in report["errors"]}
    assert "v_max_mm_per_s" in fields
    assert any("too short" in e["message"] for e in report["errors"])


def test_validate_with_an_unknown_path_is_422(client: TestClient, h: Headers) -> None:
    rid = _create(client, h["engineer"])["id"]
    for path_id in (999, 2**31 - 1):
        body = _problem(
            client.post(
                f"{RECIPES}/{rid}/versions/1/validate",
                json={"path_id": path_id},
                headers=h["operator"],
            ),
            422,
        )
        assert _locs(body) == {("body", "path_id")}
    body = _problem(
        client.post(
            f"{RECIPES}/validate", json={**VERSION, "path_id": 2**40}, headers=h["operator"]
        ),
        422,
    )
    assert _locs(body) == {("body", "path_id")}


# --- roles, authentication and the audit log --------------------------------------------------


def test_roles(client: TestClient, db: Engine, h: Headers) -> None:
    rid = _create(client, h["engineer"])["id"]
    for role in READERS:
        assert client.get(RECIPES, headers=h[role]).status_code == 200
        assert client.get(f"{RECIPES}/{rid}", headers=h[role]).status_code == 200
        assert client.get(f"{RECIPES}/{rid}/versions", headers=h[role]).status_code == 200
        assert client.get(f"{RECIPES}/{rid}/versions/1", headers=h[role]).status_code == 200
        assert client.post(f"{RECIPES}/validate", json=VERSION, headers=h[role]).status_code == 200
    before = _snapshot(db)
    for role in ("operator", "mes"):
        _problem(client.post(RECIPES, json={"name": "n", "version": VERSION}, headers=h[role]), 403)
        _problem(client.patch(f"{RECIPES}/{rid}", json={"name": "n"}, headers=h[role]), 403)
        _problem(client.post(f"{RECIPES}/{rid}/versions", json=VERSION, headers=h[role]), 403)
        _problem(
            client.patch(f"{RECIPES}/{rid}/versions/1", json={"force_n": 5.0}, headers=h[role]), 403
        )
    assert _snapshot(db) == before
    for i, role in enumerate(WRITERS):
        r = client.post(RECIPES, json={"name": f"w{i}", "version": VERSION}, headers=h[role])
        assert r.status_code == 201
    for method, url in (
        ("GET", RECIPES),
        ("GET", f"{RECIPES}/{rid}"),
        ("POST", f"{RECIPES}/{rid}/versions/1/validate"),
    ):
        _problem(client.request(method, url), 401)
    _problem(client.post(RECIPES, json={"name": "n", "version": VERSION}), 401)
    _problem(client.get(RECIPES, headers={"Authorization": "Bearer nope"}), 401)


def test_a_recipes_read_token_may_validate_but_not_plan_without_paths_read(
    client: TestClient, db: Engine, h: Headers
) -> None:
    rid = _create(client, h["engineer"])["id"]
    pid = _table1_path(client, h["operator"])
    with session_scope(db) as s:
        user = user_by_name(s, "ada")
        assert user is not None
        _row, token = create_token(s, user, "narrow", scopes=("recipes:read",))
    narrow = {"Authorization": f"Bearer {token}"}
    r = client.post(f"{RECIPES}/{rid}/versions/1/validate", headers=narrow)
    assert r.status_code == 200, r.text
    _problem(
        client.post(f"{RECIPES}/{rid}/versions/1/validate", json={"path_id": pid}, headers=narrow),
        403,
    )


def test_every_change_is_audited(client: TestClient, db: Engine, h: Headers) -> None:
    created = _create(client, h["engineer"])
    rid, vid = created["id"], created["version"]["id"]
    eng_id = created["version"]["created_by_id"]
    client.patch(f"{RECIPES}/{rid}", json={"description": "d"}, headers=h["engineer"])
    _patch(client, f"{RECIPES}/{rid}/versions/1", json={"force_n": 11.0}, headers=h["engineer"])
    v2 = client.post(f"{RECIPES}/{rid}/versions", json=VERSION, headers=h["admin"]).json()
    rows = [a for a in _audit(db) if a.object_type in ("recipe", "recipe_version")]
    assert [(a.action, a.object_type, a.object_id) for a in rows] == [
        ("recipe.create", "recipe", str(rid)),
        ("recipe.version.create", "recipe_version", str(vid)),
        ("recipe.update", "recipe", str(rid)),
        ("recipe.version.update", "recipe_version", str(vid)),
        ("recipe.version.create", "recipe_version", str(v2["id"])),
    ]
    assert rows[0].before is None and rows[0].after == {"name": "panel", "description": ""}
    assert rows[1].after is not None and rows[1].after["force_n"] == 10.0
    assert rows[1].after["controller"] == "polishcell" and rows[1].after["version"] == 1
    assert rows[2].before == {"name": "panel", "description": ""}
    assert rows[2].after == {"name": "panel", "description": "d"}
    assert rows[3].before is not None and rows[3].after is not None
    assert (rows[3].before["force_n"], rows[3].after["force_n"]) == (10.0, 11.0)
    assert rows[4].after is not None and rows[4].after["version"] == 2
    assert {a.actor_id for a in rows[:4]} == {eng_id}
    assert rows[4].actor_id != eng_id

    # Refused changes write nothing.
    n = len(_audit(db))
    client.post(
        RECIPES, json={"name": "x", "version": {**VERSION, "force_n": -1.0}}, headers=h["engineer"]
    )
    client.post(RECIPES, json={"name": "panel", "version": VERSION}, headers=h["engineer"])
    _patch(client, f"{RECIPES}/{rid}/versions/1", json={"passes": 0}, headers=h["engineer"])
    client.post(RECIPES, json={"name": "y", "version": VERSION}, headers=h["operator"])
    _lock(db, rid, 1)
    n += 1
    _patch(client, f"{RECIPES}/{rid}/versions/1", json={"force_n": 9.0}, headers=h["engineer"])
    assert len(_audit(db)) == n


def test_stored_values_round_trip(client: TestClient, db: Engine, h: Headers) -> None:
    created = _create(
        client,
        h["engineer"],
        controller="constant-relative",
        controller_gains={"mass_kg": 2, "damping_n_s_per_m": 400.0},
        ke_nominal_n_per_m=2000.0,
    )
    got = client.get(f"{RECIPES}/{created['id']}/versions/1", headers=h["operator"]).json()
    assert got["controller_gains"] == {
        "mass_kg": 2.0,
        "damping_n_s_per_m": 400.0,
        "stiffness_n_per_m": 0.0,
    }
    with session_scope(db) as s:
        v = s.scalars(select(RecipeVersion)).one()
        assert v.created_by_id is not None and v.locked is False
        assert isinstance(s.get(CellLimits, 1), CellLimits)


def test_what_the_database_or_the_model_cannot_take_is_not_a_500(
    client: TestClient, db: Engine, h: Headers
) -> None:
    before = _snapshot(db)
    body = _problem(
        client.post(RECIPES, json={"name": "a\x00b", "version": VERSION}, headers=h["engineer"]),
        422,
    )
    assert _locs(body) == {("body", "name")}
    body = _problem(
        client.post(
            RECIPES,
            json={"name": "n", "version": {**VERSION, "notes": "x\x00"}},
            headers=h["engineer"],
        ),
        422,
    )
    assert _locs(body) == {("body", "version", "notes")}
    assert _snapshot(db) == before
    # Finite but absurd gains overflow the stability model: a finding in the report.
    r = client.post(
        f"{RECIPES}/validate",
        json={**VERSION, "controller_gains": {"surface_filter_hz": 1e300}},
        headers=h["operator"],
    )
    assert r.status_code == 200, r.text
    assert r.json()["ok"] is False
    assert r.json()["stability"] is None
    assert [e["field"] for e in r.json()["errors"]] == ["controller_gains"]
    assert "cannot check stability" in r.json()["errors"][0]["message"]


def test_openapi_has_the_routes_and_examples(client: TestClient) -> None:
    spec = client.get("/openapi.json").json()
    routes = spec["paths"]
    for path, methods in (
        (RECIPES, {"get", "post"}),
        (f"{RECIPES}/validate", {"post"}),
        (f"{RECIPES}/{{recipe_id}}", {"get", "patch"}),
        (f"{RECIPES}/{{recipe_id}}/versions", {"get", "post"}),
        (f"{RECIPES}/{{recipe_id}}/versions/{{number}}", {"get", "patch"}),
        (f"{RECIPES}/{{recipe_id}}/versions/{{number}}/validate", {"post"}),
        (LIMITS, {"get", "put"}),
    ):
        assert methods <= set(routes[path]), path
    schemas = spec["components"]["schemas"]
    for name in ("RecipeCreate", "VersionCreate", "VersionUpdate", "LimitsUpdate"):
        assert schemas[name]["examples"], name
    assert "409" in routes[f"{RECIPES}/{{recipe_id}}/versions/{{number}}"]["patch"]["responses"]


def test_the_documented_examples_work(client: TestClient, h: Headers) -> None:
    spec = client.get("/openapi.json").json()["components"]["schemas"]
    (example,) = spec["RecipeCreate"]["examples"]
    r = client.post(RECIPES, json=example, headers=h["engineer"])
    assert r.status_code == 201, r.text
    report = client.post(f"{RECIPES}/validate", json=example["version"], headers=h["operator"])
    assert report.json()["ok"] is True, report.text
    (limits,) = spec["LimitsUpdate"]["examples"]
    assert client.put(LIMITS, json=limits, headers=h["engineer"]).status_code == 200
