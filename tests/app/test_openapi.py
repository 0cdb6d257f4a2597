"""The OpenAPI document is complete: every operation described, every request body with an
example, every error documented as a problem, the problem schema registered."""

from __future__ import annotations

from pathlib import Path
from typing import Any

import pytest

from app.api.problems import PROBLEM_JSON
from app.config.settings import Settings
from app.main import create_app


@pytest.fixture(scope="module")
def spec() -> dict[str, Any]:
    app = create_app(Settings(data_dir=Path("/nonexistent/polishcell-openapi-only")))
    out: dict[str, Any] = app.openapi()
    return out


def _operations(spec: dict[str, Any]) -> list[tuple[str, str, dict[str, Any]]]:
    return [
        (method.upper(), path, op)
        for path, item in spec["paths"].items()
        for method, op in item.items()
        if path.startswith("/api/v1/")
    ]


def _resolve(spec: dict[str, Any], schema: dict[str, Any]) -> dict[str, Any]:
    """The schema itself, or what its $ref names (also through an optional body's anyOf)."""
    options = [s for s in schema.get("anyOf", []) if "$ref" in s]
    if options:
        schema = options[0]
    ref = schema.get("$ref")
    if ref is None:
        return schema
    out: dict[str, Any] = spec["components"]["schemas"][ref.rsplit("/", 1)[1]]
    return out


def test_every_operation_is_described(spec: dict[str, Any]) -> None:
    missing = [f"{m} {p}" for m, p, op in _operations(spec) if not op.get("description")]
    assert missing == []


def test_every_request_body_has_an_example(spec: dict[str, Any]) -> None:
    missing = []
    for method, path, op in _operations(spec):
        content = op.get("requestBody", {}).get("content", {})
        for media_type, body in content.items():
            schema = _resolve(spec, body.get("schema", {}))
            has = "example" in body or "examples" in body or "examples" in schema
            # A file upload's example would be a file; its form fields are described.
            is_raw = media_type in ("text/csv", "multipart/form-data")
            if not has and not is_raw and schema.get("type") != "array":
                missing.append(f"{method} {path} {media_type}")
    assert missing == []


def test_errors_are_documented_as_problems(spec: dict[str, Any]) -> None:
    assert "Problem" in spec["components"]["schemas"]
    assert "HTTPValidationError" not in spec["components"]["schemas"]
    for method, path, op in _operations(spec):
        for status in ("401", "403", "422"):
            response = op["responses"].get(status)
            assert response is not None, (method, path, status)
            assert PROBLEM_JSON in response["content"], (method, path, status)
