"""The operator's pages as the server renders them (web/operator_pages.py): who may open which,
a 404 page for an unknown object, the 3D view only once the app has one, the comparison of two
recipe versions, the recipe form's fields, and nothing fetched from another site."""

from __future__ import annotations

import re
from typing import Any

import pytest
import trimesh
from fastapi.testclient import TestClient

from app.api.recipe_schemas import VERSION_EXAMPLE, VersionCreate
from app.main import API_PREFIX
from web import pages
from web.operator_pages import VERSION_FIELDS

Headers = dict[str, dict[str, str]]


@pytest.fixture
def objects(client: TestClient, h: Headers) -> dict[str, int]:
    """A workpiece, a path (with two waypoints), a recipe with two versions and a draft job."""
    box = trimesh.creation.box(extents=(40.0, 20.0, 10.0)).export(file_type="stl")
    r = client.post(
        f"{API_PREFIX}/workpieces",
        files={"file": ("box.stl", box, "model/stl")},
        headers=h["operator"],
    )
    assert r.status_code == 201, r.text
    workpiece_id = r.json()["id"]
    point = {"x": 400.0, "y": -100.0, "z": 290.0, "rx": 0.0, "ry": 3.14159, "rz": 0.0}
    r = client.post(
        f"{API_PREFIX}/paths",
        json={"name": "stroke <1>", "waypoints": [point, {**point, "x": 460.0}]},
        headers=h["operator"],
    )
    assert r.status_code == 201, r.text
    path_id = r.json()["id"]
    r = client.post(
        f"{API_PREFIX}/recipes",
        json={"name": "finish", "version": VERSION_EXAMPLE},
        headers=h["engineer"],
    )
    assert r.status_code == 201, r.text
    recipe_id = r.json()["id"]
    v1 = r.json()["version"]["id"]
    r = client.post(
        f"{API_PREFIX}/recipes/{recipe_id}/versions",
        json={**VERSION_EXAMPLE, "force_n": 12.0, "controller_gains": {"bandwidth_rad_s": 10.0}},
        headers=h["engineer"],
    )
    assert r.status_code == 201, r.text
    r = client.post(
        f"{API_PREFIX}/jobs",
        json={"path_id": path_id, "recipe_version_id": v1},
        headers=h["operator"],
    )
    assert r.status_code == 201, r.text
    return {
        "workpiece": workpiece_id,
        "path": path_id,
        "recipe": recipe_id,
        "version": v1,
        "job": r.json()["id"],
    }


def _pages(o: dict[str, int]) -> list[str]:
    return [
        "/workpieces",
        f"/workpieces/{o['workpiece']}",
        "/paths",
        f"/paths/{o['path']}",
        f"/paths/{o['path']}/preview",
        f"/paths/{o['path']}/preview?recipe_version={o['version']}",
        "/jobs",
        f"/jobs/{o['job']}",
        "/recipes",
        f"/recipes/{o['recipe']}",
        f"/recipes/{o['recipe']}?a=1&b=2",
    ]


def test_every_page_renders_for_an_operator(
    client: TestClient, h: Headers, objects: dict[str, int]
) -> None:
    for url in _pages(objects):
        r = client.get(url, headers=h["operator"])
        assert r.status_code == 200, (url, r.text)
        assert r.headers["content-type"].startswith("text/html")
        assert '<link rel="stylesheet" href="/static/css/pages.css">' in r.text
        # The name is escaped, never markup.
        assert "stroke <1>" not in r.text


def test_who_may_open_what(client: TestClient, h: Headers, objects: dict[str, int]) -> None:
    teach = f"/paths/{objects['path']}"
    for role in ("operator", "admin"):
        assert client.get(teach, headers=h[role]).status_code == 200
    for role in ("engineer", "mes"):
        r = client.get(teach, headers=h[role])
        assert r.status_code == 403, role
        assert "Not allowed" in r.text and "role" in r.text
    # Every other page is for anyone signed in.
    for url in _pages(objects):
        if url != teach:
            assert client.get(url, headers=h["engineer"]).status_code == 200, url
    r = client.get(teach, follow_redirects=False)
    assert (
        r.status_code == 303
        and r.headers["location"] == f"/login?next=%2Fpaths%2F{objects['path']}"
    )


def test_an_unknown_object_is_the_404_page(client: TestClient, h: Headers) -> None:
    for url in ("/workpieces/999", "/paths/999/preview", "/jobs/999", "/recipes/999"):
        r = client.get(url, headers=h["operator"])
        assert r.status_code == 404, url
        assert "Not found" in r.text
    r = client.get("/paths/999", headers=h["admin"])
    assert r.status_code == 404 and "no path 999" in r.text


def test_the_controls_follow_the_role(
    client: TestClient, h: Headers, objects: dict[str, int]
) -> None:
    recipe = f"/recipes/{objects['recipe']}"
    assert 'id="new-version"' not in client.get(recipe, headers=h["operator"]).text
    assert 'id="new-version"' in client.get(recipe, headers=h["engineer"]).text
    assert 'id="recipe-form"' not in client.get("/recipes", headers=h["operator"]).text
    assert 'id="recipe-form"' in client.get("/recipes", headers=h["admin"]).text
    job = f"/jobs/{objects['job']}"
    assert 'id="job-start"' in client.get(job, headers=h["operator"]).text
    assert 'id="job-start"' not in client.get(job, headers=h["engineer"]).text
    preview = f"/paths/{objects['path']}/preview"
    assert 'id="create-job"' in client.get(preview, headers=h["operator"]).text
    assert 'id="create-job"' not in client.get(preview, headers=h["engineer"]).text
    assert 'id="upload-form"' in client.get("/workpieces", headers=h["engineer"]).text
    assert 'id="upload-form"' not in client.get("/workpieces", headers=h["mes"]).text


def test_the_teach_page_caps_the_jog_speed_at_the_cells_limit(
    client: TestClient, h: Headers, objects: dict[str, int]
) -> None:
    text = client.get(f"/paths/{objects['path']}", headers=h["operator"]).text
    limit = client.app.state.cell.cell.limits.jog_max_speed_m_per_s * 1000  # type: ignore[attr-defined]
    assert f'data-jog-max="{limit:g}"' in text
    assert f'max="{limit:g}"' in text


def test_the_3d_view_is_embedded_when_the_app_has_a_scene(
    client: TestClient, h: Headers, objects: dict[str, int]
) -> None:
    o = objects
    urls = {
        f"/paths/{o['path']}": f"/scene/?path={o['path']}",
        f"/paths/{o['path']}/preview": f"/scene/?plan={o['path']}",
        f"/workpieces/{o['workpiece']}": f"/scene/?workpiece={o['workpiece']}",
        f"/jobs/{o['job']}": f"/scene/?job={o['job']}",
    }
    with_version = f"/paths/{o['path']}/preview?recipe_version={o['version']}"
    urls[with_version] = f"/scene/?path={o['path']}&amp;recipe_version={o['version']}"
    app: Any = client.app
    assert getattr(app.state, "scene", None) is not None  # the app has one: the iframes
    for url, src in urls.items():
        assert f'src="{src}"' in client.get(url, headers=h["operator"]).text, url
    # An app without a scene (as before it was there) shows none, and the page still works.
    scene = app.state.scene
    app.state.scene = None
    try:
        for url in urls:
            r = client.get(url, headers=h["operator"])
            assert r.status_code == 200 and "<iframe" not in r.text, url
    finally:
        app.state.scene = scene


def test_a_preview_link_names_the_recipe_of_its_version(
    client: TestClient, h: Headers, objects: dict[str, int]
) -> None:
    o = objects
    text = client.get(
        f"/paths/{o['path']}/preview?recipe_version={o['version']}", headers=h["operator"]
    ).text
    assert f'data-recipe-id="{o["recipe"]}"' in text
    assert f'data-recipe-version-id="{o["version"]}"' in text
    # An unknown version is no choice at all, not an error.
    text = client.get(f"/paths/{o['path']}/preview?recipe_version=9999", headers=h["operator"]).text
    assert 'data-recipe-version-id=""' in text


def test_two_versions_compared_field_by_field(
    client: TestClient, h: Headers, objects: dict[str, int]
) -> None:
    r = client.get(f"/recipes/{objects['recipe']}?a=1&b=2", headers=h["operator"])
    assert r.status_code == 200
    rows = re.findall(r'<tr class="(differs|)" data-field="([^"]+)"', r.text)
    assert {field for cls, field in rows if cls} == {"force_n", "controller_gains.bandwidth_rad_s"}
    assert "2 fields differ" in r.text
    assert {"v_max_mm_per_s", "passes", "notes", "controller"} <= {f for _c, f in rows}
    # A version that does not exist: the 404 page.
    r = client.get(f"/recipes/{objects['recipe']}?a=1&b=7", headers=h["operator"])
    assert r.status_code == 404


def test_the_recipe_form_has_every_field_of_a_version() -> None:
    assert [name for name, *_ in VERSION_FIELDS] == list(VersionCreate.model_fields)


def test_everything_comes_from_this_machine(
    client: TestClient, h: Headers, objects: dict[str, int]
) -> None:
    # No CDN, no web fonts: no page or script names another site.
    for url in _pages(objects):
        text = client.get(url, headers=h["operator"]).text
        assert not re.search(r'(src|href)="(https?:)?//', text), url
    for path in (pages.STATIC_DIR / "js").glob("*.js"):
        assert not re.search(r"https?://|@import|fonts\.", path.read_text()), path
    for path in (pages.STATIC_DIR / "css").glob("*.css"):
        assert not re.search(r"https?://|@import|url\(", path.read_text()), path
