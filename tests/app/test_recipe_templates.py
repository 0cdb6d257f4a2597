"""Recipe templates and the words of every name: each template is a whole version that
validates on the default cell limits, and every metric, field, gain and controller has a
plain label."""

from __future__ import annotations

import re

import pytest
from fastapi.testclient import TestClient

from app import labels
from app.api.recipe_schemas import VersionCreate
from app.main import API_PREFIX
from app.services.recipe_templates import TEMPLATES
from core.control import CONTROLLERS, GAIN_NAMES
from core.metrics import METRIC_NAMES

Headers = dict[str, dict[str, str]]


@pytest.mark.parametrize("template", TEMPLATES, ids=[t["key"] for t in TEMPLATES])
def test_each_template_is_a_whole_version_that_validates(
    client: TestClient, h: Headers, template: dict[str, object]
) -> None:
    version = template["version"]
    assert isinstance(version, dict)
    assert set(version) == set(VersionCreate.model_fields)
    r = client.post(f"{API_PREFIX}/recipes/validate", json=version, headers=h["engineer"])
    assert r.status_code == 200, r.text
    report = r.json()
    assert report["ok"] is True, report["errors"]
    assert report["stability"]["stable"] is True


def test_the_finish_pass_template_is_the_issues_example() -> None:
    first = TEMPLATES[0]
    assert first["name"] == "Finish pass, 10 N, 50 mm/s"
    version = first["version"]
    assert isinstance(version, dict)
    assert (version["force_n"], version["v_max_mm_per_s"]) == (10.0, 50.0)


def test_every_name_a_person_reads_has_words() -> None:
    assert set(METRIC_NAMES) <= set(labels.METRICS)
    assert set(VersionCreate.model_fields) <= set(labels.FIELDS)
    assert set(CONTROLLERS) <= set(labels.CONTROLLERS)
    assert {g for gains in GAIN_NAMES.values() for g in gains} <= set(labels.GAINS)
    # No code name among the words: the paper's symbols (K_e, d_z) are not code names.
    for table in (labels.METRICS, labels.FIELDS, labels.GAINS, labels.REMOVAL):
        for name, words in table.items():
            text = f"{words.text} {words.hint}".replace("K_e", "")
            assert re.search(r"[a-z]_[a-z]", text) is None, (name, text)
    assert labels.caption("force_rms_error_n") == "force error, RMS (N)"
    assert labels.field_hint("force_ramp_s").endswith("above 0 and at most 10 s")


def test_the_recipes_page_embeds_the_templates_and_words(client: TestClient, h: Headers) -> None:
    r = client.get("/recipes", headers=h["engineer"])
    assert r.status_code == 200, r.text
    assert 'id="recipe-templates"' in r.text and "Finish pass, 10 N, 50 mm/s" in r.text
    assert 'id="recipe-start"' in r.text
    assert "core.control.CONTROLLERS" not in r.text
    assert "Lowest surface stiffness expected (N/m)" in r.text or (
        "lowest surface stiffness expected (N/m)" in r.text
    )
