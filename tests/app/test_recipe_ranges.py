"""Every number of a recipe version has a physical range, declared once and used by the
service's check, the OpenAPI schema and docs/recipes.md; no recipe lets the tool dwell in
contact (``force_ramp_s: 1e9``) or stay on the part (``retract_mm: 0``)."""

from __future__ import annotations

import math
import re
import time
from dataclasses import fields
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient
from sqlalchemy import Engine, select

from app.db import session_scope
from app.main import API_PREFIX
from app.models import Recipe, RecipeVersion
from app.services import recipes as svc
from app.services.recipe_ranges import RANGES, range_error
from app.sim.scenario import load_scenario
from core import job
from tests.app.api_helpers import locs, problem
from tests.app.test_api_recipes import VERSION, _snapshot, _table1_path

RECIPES = f"{API_PREFIX}/recipes"
JOBS = f"{API_PREFIX}/jobs"
DOCS = Path(__file__).resolve().parents[2] / "docs" / "recipes.md"
SCENARIOS = Path(__file__).resolve().parents[2] / "app" / "scenarios"
Headers = dict[str, dict[str, str]]

NUMBERS = [
    f.name for f in fields(svc.VersionData) if f.name not in ("controller", "controller_gains")
]
NUMBERS.remove("notes")


def test_every_number_of_a_version_has_a_range() -> None:
    assert sorted(RANGES) == sorted(NUMBERS)


def _docs_table() -> dict[str, tuple[str, str]]:
    """Field → (unit, range) of the docs' version-field table."""
    text = DOCS.read_text(encoding="utf-8")
    section = text[text.index("## Version fields") :]
    section = section[: section.index("\n## ", 4)]
    rows = {}
    for line in section.splitlines():
        m = re.match(r"\| `(\w+)` \| ([^|]*) \| ([^|]*) \|", line)
        if m:
            rows[m.group(1)] = (m.group(2).strip(), m.group(3).strip())
    return rows


def test_the_docs_table_lists_every_field_with_its_range() -> None:
    table = _docs_table()
    assert set(table) >= set(svc.VERSION_FIELDS)
    for name, r in RANGES.items():
        assert table[name] == (r.unit, r.text), name


def test_the_openapi_schema_gives_every_range(client: TestClient) -> None:
    schemas = client.get("/openapi.json").json()["components"]["schemas"]
    for model in ("VersionCreate", "VersionUpdate"):
        properties = schemas[model]["properties"]
        for name, r in RANGES.items():
            low = "exclusiveMinimum" if r.low_open else "minimum"
            assert properties[name][low] == r.low, (model, name)
            assert properties[name]["maximum"] == r.high, (model, name)
            assert r.text in properties[name]["description"], (model, name)


def test_a_range_refusal_names_the_field_the_range_and_the_value() -> None:
    assert range_error("force_ramp_s", 1e9) == (
        "force_ramp_s: must be above 0 and at most 10 s (got 1e+09)"
    )
    assert range_error("retract_mm", 0.0) == (
        "retract_mm: must be at least 1 and at most 500 mm (got 0)"
    )
    assert range_error("force_ramp_s", 10.0) is None
    assert range_error("retract_mm", 1.0) is None


@pytest.mark.parametrize(
    ("change", "field", "words"),
    [
        ({"force_ramp_s": 1e9}, "force_ramp_s", "at most 10 s"),
        ({"force_ramp_s": 10.5}, "force_ramp_s", "at most 10 s"),
        ({"retract_mm": 0.0}, "retract_mm", "at least 1"),
        ({"retract_mm": 0.5}, "retract_mm", "at least 1"),
        ({"approach_speed_mm_per_s": 0.01}, "approach_speed_mm_per_s", "at least 1"),
        ({"v_max_mm_per_s": 0.001}, "v_max_mm_per_s", "at least 1"),
        ({"v_max_mm_per_s": None, "duration_s": 1e6}, "duration_s", "at most 3600 s"),
        ({"t_acc_s": 3600.0}, "t_acc_s", "at most 10 s"),
        ({"t_dec_s": 3600.0}, "t_dec_s", "at most 10 s"),
        ({"force_n": 5000.0}, "force_n", "at most 500 N"),
        ({"air_pressure_bar": 100.0}, "air_pressure_bar", "at most 10 bar"),
        ({"abrasive_grit": 10**6}, "abrasive_grit", "at most 10 000"),
        ({"ke_nominal_n_per_m": 1e12}, "ke_nominal_n_per_m", "at most 1e+07 N/m"),
    ],
)
def test_out_of_range_is_a_422_naming_the_field_and_the_range(
    client: TestClient,
    db: Engine,
    h: Headers,
    change: dict[str, Any],
    field: str,
    words: str,
) -> None:
    r = client.post(RECIPES, json={"name": "base", "version": VERSION}, headers=h["engineer"])
    assert r.status_code == 201, r.text
    rid = r.json()["id"]
    before = _snapshot(db)
    for method, url, body, where in (
        ("POST", RECIPES, {"name": "x", "version": {**VERSION, **change}}, ("body", "version")),
        ("POST", f"{RECIPES}/{rid}/versions", {**VERSION, **change}, ("body",)),
        ("PATCH", f"{RECIPES}/{rid}/versions/1", change, ("body",)),
    ):
        headers = h["engineer"]
        if method == "PATCH":
            etag = client.get(f"{RECIPES}/{rid}/versions/1", headers=headers).headers.get("ETag")
            headers = {**headers, **({"If-Match": etag} if etag else {})}
        out = problem(client.request(method, url, json=body, headers=headers), 422)
        assert locs(out) == {(*where, field)}, out
        assert words in out["detail"], out["detail"]
    # The validate route reports it (a draft is checked as it is typed) and it is not ok.
    report = client.post(f"{RECIPES}/validate", json={**VERSION, **change}, headers=h["mes"])
    assert report.status_code == 200, report.text
    assert report.json()["ok"] is False
    assert field in {e["field"] for e in report.json()["errors"]}
    assert _snapshot(db) == before


def _stored_version(db: Engine, **values: Any) -> int:
    """A version stored as an older service (or a hand-edited database) may have left it."""
    with session_scope(db) as s:
        data = {**VERSION, **values}
        rv = RecipeVersion(recipe=Recipe(name=f"old {time.monotonic_ns()}"), version=1, **data)
        s.add(rv)
        s.flush()
        return rv.id


@pytest.mark.parametrize(
    ("values", "field"),
    [({"force_ramp_s": 1e9}, "force_ramp_s"), ({"retract_mm": 0.0}, "retract_mm")],
)
def test_a_stored_version_out_of_range_does_not_run(
    client: TestClient, db: Engine, h: Headers, values: dict[str, Any], field: str
) -> None:
    rv = _stored_version(db, **values)
    with session_scope(db) as s:
        version = s.get(RecipeVersion, rv)
        assert version is not None
        assert [loc for loc, _ in svc.runnable_errors(s, version)] == [(field,)]
    r = client.post(
        f"{API_PREFIX}/paths",
        json={
            "name": "p",
            "waypoints": [
                {"x": 10.0 * i, "y": 0.0, "z": 0.0, "rx": 0.0, "ry": math.pi, "rz": 0.0}
                for i in range(3)
            ],
        },
        headers=h["operator"],
    )
    assert r.status_code == 201, r.text
    body = problem(
        client.post(
            JOBS, json={"path_id": r.json()["id"], "recipe_version_id": rv}, headers=h["operator"]
        ),
        422,
    )
    assert field in body["detail"]
    with session_scope(db) as s:
        assert s.scalars(select(RecipeVersion.locked).where(RecipeVersion.id == rv)).one() is False


def test_the_example_and_the_edge_of_every_range_are_runnable(
    client: TestClient, h: Headers
) -> None:
    report = client.post(f"{RECIPES}/validate", json=VERSION, headers=h["mes"]).json()
    assert report["ok"] is True, report
    # The longest ramp and the slowest approach the ranges allow pass core.job's own bounds.
    edge = {**VERSION, "force_ramp_s": 10.0, "approach_speed_mm_per_s": 1.0, "retract_mm": 1.0}
    report = client.post(f"{RECIPES}/validate", json=edge, headers=h["mes"]).json()
    assert report["ok"] is True, report
    recipe = svc.job_recipe(svc.VersionData(**edge))
    assert recipe.validate() == []


# --- core.job: the same bounds for every job, whatever made its recipe -----------------------


@pytest.mark.parametrize(
    ("kwargs", "head"),
    [
        ({"ramp_s": 1e9}, "ramp_s: at most 10 s"),
        ({"ramp_down_s": 1e9}, "ramp_down_s: at most 10 s"),
        ({"ramp_timeout_s": 1e9}, "ramp_timeout_s: at most 30 s"),
        ({"contact_confirm_s": 5.0}, "contact_confirm_s: at most 0.5 s"),
        ({"max_search_m": 0.2}, "max_search_m: at most 0.1 m"),
        ({"standoff_m": 5.0}, "standoff_m: at most 0.1 m"),
        ({"contact_speed_m_per_s": 1e-6}, "contact_speed_m_per_s: 1e-06 m/s searches"),
        ({"retract_speed_m_per_s": 1e-6}, "retract_speed_m_per_s: 1e-06 m/s retracts"),
        ({"retract_m": 0.0}, "retract_m: must be at least 0.001 m"),
        ({"ramp_tolerance": 1.5}, "ramp_tolerance: must be between 0 and 1"),
    ],
)
def test_job_recipe_bounds_every_dwell(kwargs: dict[str, float], head: str) -> None:
    errors = job.JobRecipe(force_n=10.0, **kwargs).validate()
    assert len(errors) == 1 and errors[0].startswith(head), errors


def test_job_recipe_defaults_are_within_the_bounds() -> None:
    assert job.JobRecipe(force_n=10.0).validate() == []


@pytest.mark.parametrize("path", sorted(SCENARIOS.glob("*.toml")), ids=lambda p: p.stem)
def test_every_built_in_scenario_stays_valid(path: Path) -> None:
    scenario = load_scenario(path)
    assert scenario.recipe.validate() == []


def test_a_duration_that_crawls_on_the_path_is_an_error(client: TestClient, h: Headers) -> None:
    # Table 1's path is several hundred millimetres: in an hour the tool would crawl below
    # 1 mm/s (at most 3600 s is in range, so only the path can tell).
    pid = _table1_path(client, h["operator"])
    slow = {**VERSION, "v_max_mm_per_s": None, "duration_s": 3600.0, "path_id": pid}
    report = client.post(f"{RECIPES}/validate", json=slow, headers=h["operator"]).json()
    assert report["ok"] is False
    (error,) = [e for e in report["errors"] if e["field"] == "duration_s"]
    assert "slower than 1 mm/s" in error["message"]
    assert report["plan"]["peak_speed_mm_per_s"] < 1.0
    fine = {**slow, "duration_s": 40.0}
    assert client.post(f"{RECIPES}/validate", json=fine, headers=h["operator"]).json()["ok"]
